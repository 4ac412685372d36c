//! The executor against the emulated arm on the in-memory bus (manual clock, deterministic): the
//! normal run and every fault, each reaching its safe state.

mod rig;

use std::time::Duration;

use rig::{HOME, N, ScriptedReplanner, TICK, chunk, home_plus, rig, rig_with};
use vla_corrector_can::emulator::EmulatorConfig;
use vla_corrector_can::executor::{
    Action, Chunk, ExecutorConfig, Fault, HoldReason, LoopEvent, LoopState, NoLatents, NoMonitor, ReplanReason,
    StartRefusal, StopAction, StopReason,
};
use vla_corrector_can::protocol::{ArmErrors, ArmStatusCode, CtrlMode, Joint, MoveMode};
use vla_corrector_can::transport::ErrorFrame;
use vla_corrector_can::transport::memory::Side;
use vla_corrector_can::{BusState, ControllerState};

const fn waiting(reason: ReplanReason) -> impl Fn(&LoopState) -> bool {
    move |s| matches!(s, LoopState::Holding { reason: HoldReason::WaitingForChunk(r), .. } if *r == reason)
}

/// A slow sweep of J1 from HOME: +1 degree per action.
fn sweep(len: usize) -> Chunk<N> {
    chunk(len, |i| home_plus(0, 1.0 + i as f64))
}

#[test]
fn start_stream_interpolate_and_hold_the_end() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(20)]));
    r.emu.step(r.clock.now()).unwrap();
    r.exec.start().unwrap();
    assert_eq!(r.exec.start(), Ok(()), "a second start before the first tick is harmless");
    let first = r.tick();
    assert!(matches!(first.state, LoopState::Enabling { .. }));
    assert_eq!(first.frames_out, 2, "0x471 enable + 0x151 CAN/MOVE J");
    let out = r.until(20, "streaming", |o| o.state == LoopState::Streaming);
    let t0 = r.clock.now() - TICK; // the tick that installed the chunk
    assert!(r.states().iter().any(waiting(ReplanReason::Start)));
    assert_eq!(r.exec.replanner_mut().requests[0].reason, ReplanReason::Start);
    // The first target starts from the held (measured) pose: no jump.
    let target = out.target_deg.unwrap();
    assert!((target[0] - HOME[0]).abs() < 1e-9, "{target:?}");
    r.until(400, "chunk done", |o| o.events.iter().any(|e| *e == LoopEvent::ChunkDone));
    let done_at = r.clock.now() - TICK;
    assert_eq!(done_at - t0, Duration::from_millis(2000), "20 actions at 10 Hz");
    assert!(waiting(ReplanReason::ChunkDone)(&r.exec.state()));
    r.ticks(60);
    let j1 = r.emu.state().position_deg[0];
    assert!((j1 - 20.0).abs() < 0.01, "the arm holds the last action, J1 = {j1}");
    let stats = *r.exec.stats();
    assert_eq!(stats.policy_steps, 20);
    assert_eq!(stats.step_limited_ticks, 0);
    assert!(r.emu.stats().mode_frames >= stats.ticks / 20, "0x151 refreshed every 20 ticks");
    assert_eq!(r.emu.stats().joint_targets_ignored, 0);
}

#[test]
fn time_mapping_is_exact() {
    // Separate from the test above: ticks land exactly on 5 ms multiples.
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(4)]));
    r.start_streaming();
    let t0 = r.clock.now() - TICK;
    let mut seen = Vec::new();
    for _ in 0..80 {
        let now = r.clock.now();
        let out = r.tick();
        if let Some(t) = out.target_deg {
            seen.push(((now - t0).as_millis(), t[0]));
        }
    }
    let at = |ms: u128| seen.iter().find(|(t, _)| *t == ms).map(|(_, v)| *v).unwrap();
    assert!((at(50) - 0.5).abs() < 1e-9); // half way from the start pose (0) to a_0 (1)
    assert!((at(100) - 1.0).abs() < 1e-9); // a_0 reached at t0 + P
    assert!((at(250) - 2.5).abs() < 1e-9); // between a_1 and a_2
    assert!((at(400) - 4.0).abs() < 1e-9); // done: holds a_3
    assert!((at(395) - 3.95).abs() < 1e-9);
}

#[test]
fn refuses_to_start_without_feedback() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(5)]));
    r.emu.faults.silent = true;
    r.exec.start().unwrap();
    let out = r.until(200, "refusal", |o| o.state.is_terminal());
    assert_eq!(
        out.state,
        LoopState::Stopped {
            reason: StopReason::StartRefused(StartRefusal::NoFeedback { status_seen: false, joints_seen: false })
        }
    );
    assert_eq!(r.log.len(), 101, "after start_timeout (500 ms)");
    assert_eq!(r.emu.stats().joint_targets + r.emu.stats().joint_targets_ignored, 0, "no target ever sent");
    assert_eq!(r.emu.stats().emergency_stops, 0, "a refused start sends no stop action");
    assert!(r.emu.stats().enable_frames >= 10, "enable retried every 50 ms");
}

#[test]
fn refuses_to_start_when_the_mode_is_not_confirmed() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(5)]));
    r.emu.faults.refuse_mode = true;
    r.exec.start().unwrap();
    let out = r.until(200, "refusal", |o| o.state.is_terminal());
    assert_eq!(
        out.state,
        LoopState::Stopped {
            reason: StopReason::StartRefused(StartRefusal::ModeMismatch {
                ctrl_mode: CtrlMode::Standby,
                move_mode: MoveMode::P
            })
        }
    );
    assert_eq!(r.emu.stats().joint_targets + r.emu.stats().joint_targets_ignored, 0);
}

#[test]
fn refuses_to_start_outside_the_limits() {
    let mut r = rig(ScriptedReplanner::new());
    r.emu.state_mut().position_deg[4] = 75.0; // J5 limit 70, margin 2
    r.exec.start().unwrap();
    let out = r.until(50, "refusal", |o| o.state.is_terminal());
    assert_eq!(
        out.state,
        LoopState::Stopped { reason: StopReason::StartRefused(StartRefusal::OutsideLimits { joint: Joint::J5 }) }
    );
}

#[test]
fn feedback_loss_holds_then_stops() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.ticks(40);
    let sent_before = r.emu.stats().joint_targets;
    r.emu.faults.silent = true;
    let lost_at = r.clock.now();
    let out =
        r.until(20, "hold", |o| matches!(o.state, LoopState::Holding { reason: HoldReason::FeedbackLost { .. }, .. }));
    let held_at = r.clock.now() - TICK;
    assert!(
        held_at - lost_at <= Duration::from_millis(35),
        "hold after hold_after = 25 ms (+ a period): {:?}",
        held_at - lost_at
    );
    assert_eq!(out.target_deg, None, "nothing is streamed while feedback is lost");
    let sent_at_hold = r.emu.stats().joint_targets;
    let out = r.until(40, "stop", |o| o.state.is_terminal());
    let LoopState::Stopped { reason: StopReason::FeedbackLost { age: Some(age), bus } } = out.state else {
        panic!("{:?}", out.state)
    };
    assert!(age > Duration::from_millis(100) && age <= Duration::from_millis(110), "{age:?}");
    assert!(matches!(bus, BusState::Silent { .. }), "{bus:?}");
    assert_eq!(r.emu.stats().joint_targets, sent_at_hold, "no target during the hold");
    assert!(sent_at_hold >= sent_before);
    assert!(out.events.iter().any(|e| *e == LoopEvent::StopActionSent { action: StopAction::EmergencyStop, ok: true }));
    r.ticks(2);
    assert!(r.emu.state().estopped, "the stop action (0x150) reached the arm");
    // Terminal: nothing more is sent; reset returns to Idle.
    let n = r.emu.stats().received;
    r.ticks(10);
    assert_eq!(r.emu.stats().received, n);
    r.exec.reset();
    assert_eq!(r.exec.state(), LoopState::Idle);
}

#[test]
fn a_short_feedback_gap_holds_then_replans() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40), sweep(10)]));
    r.start_streaming();
    r.ticks(30);
    r.emu.faults.silent = true;
    r.until(20, "hold", |o| matches!(o.state, LoopState::Holding { reason: HoldReason::FeedbackLost { .. }, .. }));
    r.ticks(4);
    r.emu.faults.silent = false;
    r.until(10, "recovered", |o| o.state == LoopState::Streaming);
    let reasons: Vec<_> = r.exec.replanner_mut().requests.iter().map(|q| q.reason).collect();
    assert_eq!(reasons, [ReplanReason::Start, ReplanReason::FeedbackRecovered]);
    assert!(r.states().iter().any(waiting(ReplanReason::FeedbackRecovered)));
}

#[test]
fn dropped_and_delayed_feedback_is_tolerated() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(30)]));
    r.emu.faults.drop_every = 7;
    r.emu.faults.delay = Duration::from_millis(8);
    r.faults.drop_every(Side::A, 50); // and every 50th command frame
    r.start_streaming();
    r.until(800, "done", |o| o.events.iter().any(|e| *e == LoopEvent::ChunkDone));
    assert!(!r.exec.state().is_terminal());
    assert!(
        r.exec.feedback().discarded_partials > 10,
        "incomplete triples discarded: {}",
        r.exec.feedback().discarded_partials
    );
    r.ticks(60);
    assert!((r.emu.state().position_deg[0] - 30.0).abs() < 0.05);
}

#[test]
fn arm_error_bits_fault() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.ticks(20);
    r.emu.faults.errors = ArmErrors::COMM_J3;
    let out = r.until(5, "fault", |o| o.state.is_terminal());
    assert_eq!(out.state, LoopState::Faulted { fault: Fault::ArmErrors(ArmErrors::COMM_J3) });
    assert!(
        out.events
            .iter()
            .any(|e| matches!(e, LoopEvent::StopActionSent { action: StopAction::EmergencyStop, ok: true }))
    );
    r.ticks(2);
    assert!(r.emu.state().estopped);
}

#[test]
fn arm_status_and_arm_emergency_stop_fault() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.emu.faults.arm_status = ArmStatusCode::Collision;
    let out = r.until(5, "fault", |o| o.state.is_terminal());
    assert_eq!(out.state, LoopState::Faulted { fault: Fault::ArmStatus(ArmStatusCode::Collision) });

    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.emu.state_mut().estopped = true; // someone pressed the arm's e-stop
    let out = r.until(5, "fault", |o| o.state.is_terminal());
    assert_eq!(out.state, LoopState::Faulted { fault: Fault::ArmEmergencyStop });
    assert!(!out.events.iter().any(|e| matches!(e, LoopEvent::StopActionSent { .. })), "the arm is stopped already");
}

#[test]
fn mode_lost_while_streaming_faults() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.emu.state_mut().ctrl_mode = CtrlMode::Teaching;
    r.emu.faults.refuse_mode = true; // and it does not come back on the 0x151 refresh
    let out = r.until(5, "fault", |o| o.state.is_terminal());
    assert_eq!(
        out.state,
        LoopState::Faulted { fault: Fault::ModeLost { ctrl_mode: CtrlMode::Teaching, move_mode: MoveMode::J } }
    );
}

#[test]
fn a_stalled_joint_is_a_tracking_fault() {
    // J2 from 30 to 70 degrees over 2 s; stalled from the start.
    let mut r = rig(ScriptedReplanner::with_chunks([chunk(20, |i| home_plus(1, 2.0 * (i + 1) as f64))]));
    r.emu.faults.stalled[1] = true;
    r.start_streaming();
    let out = r.until(400, "fault", |o| o.state.is_terminal());
    let LoopState::Faulted { fault: Fault::TrackingError { joint: Joint::J2, error_millideg } } = out.state else {
        panic!("{:?}", out.state)
    };
    assert!(error_millideg > 15_000, "{error_millideg}");
    // 15 degrees reached at 20 deg/s after about 0.75 s (+ 150 ms persistence).
    let t = r.log.len();
    assert!((150..=220).contains(&t), "faulted after {t} ticks");
    assert!(r.emu.state().position_deg[1] == 30.0);
}

#[test]
fn step_limit_cuts_and_reports() {
    // a_0 is 20 degrees away on J1, reached in 100 ms: 1 degree per tick asked, 0.5 allowed.
    let mut r = rig(ScriptedReplanner::with_chunks([chunk(10, |_| home_plus(0, 20.0))]));
    r.start_streaming();
    r.until(400, "done", |o| o.events.iter().any(|e| *e == LoopEvent::ChunkDone));
    let mut prev: Option<[f64; 6]> = None;
    for o in &r.log {
        if let (Some(p), Some(t)) = (prev, o.target_deg) {
            for j in 0..6 {
                assert!((t[j] - p[j]).abs() <= 0.5 + 1e-9, "step {} > 0.5 deg", t[j] - p[j]);
            }
        }
        prev = o.target_deg.or(prev);
    }
    let limited: Vec<_> = r.events().into_iter().filter(|e| matches!(e, LoopEvent::StepLimited { .. })).collect();
    assert_eq!(limited.len() as u64, r.exec.stats().step_limited_ticks);
    assert!(limited.len() >= 20, "{}", limited.len());
    assert!(matches!(limited[0], LoopEvent::StepLimited { joints: 1, requested_deg } if requested_deg > 0.9));
    assert_eq!(r.exec.last_command().unwrap()[0], 20.0, "the limited target catches up");
    assert!(!r.exec.state().is_terminal(), "limited and reported, not a fault");
}

#[test]
fn joint_limits_refuse_chunks_never_clamp() {
    let bad = |v: f64| chunk(5, move |i| if i == 3 { [0.0, 30.0, -45.0, 0.0, v, 0.0] } else { HOME });
    let mut r = rig(ScriptedReplanner::with_chunks([bad(75.0), sweep(5), bad(71.0), bad(70.5), bad(90.0)]));
    r.start_streaming_or_refusal();
    let events = r.events();
    assert!(events.contains(&LoopEvent::ChunkRefused { index: 3, joint: Some(Joint::J5), value: 75.0 }));
    r.until(400, "stop", |o| o.state.is_terminal());
    assert_eq!(r.exec.state(), LoopState::Stopped { reason: StopReason::ChunksRefused { count: 3 } });
    assert_eq!(r.exec.stats().chunks_refused, 4);
    assert_eq!(r.exec.stats().chunks, 1);
    let reasons: Vec<_> = r.exec.replanner_mut().requests.iter().map(|q| q.reason).collect();
    assert_eq!(reasons[..2], [ReplanReason::Start, ReplanReason::ChunkRefused]);
    // Nothing outside the limits ever went out.
    for o in &r.log {
        if let Some(t) = o.target_deg {
            assert!(t[4] <= 70.0, "{t:?}");
        }
    }
    assert_eq!(r.emu.state().limit_bits, ArmErrors::empty());
}

#[test]
fn measured_pose_outside_the_limits_stops() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.emu.faults.push_deg[3] = 103.0; // J4 reported at 103 deg, limit 100 + margin 2
    let out = r.until(5, "stop", |o| o.state.is_terminal());
    assert_eq!(
        out.state,
        LoopState::Stopped { reason: StopReason::MeasuredOutsideLimits { joint: Joint::J4, value_deg: 103.0 } }
    );
}

#[test]
fn emergency_stop_call_and_handle() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.ticks(10);
    r.exec.emergency_stop().unwrap();
    assert_eq!(r.exec.state(), LoopState::Stopped { reason: StopReason::EmergencyStop });
    let out = r.tick();
    assert!(out.events.iter().any(|e| matches!(e, LoopEvent::StateChanged { to: LoopState::Stopped { .. }, .. })));
    assert!(r.emu.state().estopped);
    assert_eq!(out.target_deg, None);

    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    let handle = r.exec.estop_handle();
    std::thread::spawn(move || handle.trigger()).join().unwrap();
    let out = r.tick();
    assert_eq!(out.state, LoopState::Stopped { reason: StopReason::EmergencyStop });
    assert_eq!(out.target_deg, None);
    r.tick();
    assert!(r.emu.state().estopped);
    assert_eq!(r.emu.stats().emergency_stops, 1);
}

#[test]
fn bus_off_faults() {
    let mut r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    r.start_streaming();
    r.faults.inject_error(Side::A, ErrorFrame::controller(ControllerState::Passive));
    let out = r.tick();
    assert!(out.events.iter().any(|e| *e == LoopEvent::BusDegraded(BusState::Passive)));
    assert_eq!(out.state, LoopState::Streaming, "error passive: reported, streaming goes on");
    r.faults.inject_error(Side::A, ErrorFrame::controller(ControllerState::BusOff));
    let out = r.tick();
    assert_eq!(out.state, LoopState::Faulted { fault: Fault::BusOff });
    assert_eq!(out.bus, BusState::BusOff);
    assert_eq!(r.exec.stats().error_frames, 2);
}

#[test]
fn a_vanished_bus_is_a_transport_fault() {
    let r = rig(ScriptedReplanner::with_chunks([sweep(40)]));
    let mut r = r;
    r.start_streaming();
    let rig::Rig { mut exec, emu, clock, .. } = r;
    drop(emu); // the other end of the bus is gone
    let out = exec.tick(clock.now());
    assert!(matches!(out.state, LoopState::Faulted { fault: Fault::Transport(_) }), "{:?}", out.state);
}

#[test]
fn gripper_actions_are_sent_once_per_policy_step() {
    let mut c = Chunk::<N>::new();
    for i in 0..5 {
        c.push(Action { joints_deg: HOME, gripper_mm: Some(10.0 * (i + 1) as f64) }).unwrap();
    }
    let mut r = rig(ScriptedReplanner::with_chunks([c]));
    r.emu.faults = Default::default();
    r.start_streaming();
    r.until(200, "done", |o| o.events.iter().any(|e| *e == LoopEvent::ChunkDone));
    r.ticks(60);
    assert!((r.emu.state().gripper_mm - 50.0).abs() < 0.1, "{}", r.emu.state().gripper_mm);
    // A stroke above 70 mm refuses the chunk.
    let mut bad = Chunk::<N>::new();
    bad.push(Action { joints_deg: HOME, gripper_mm: Some(80.0) }).unwrap();
    r.exec.replanner_mut().ready.push_back(bad);
    r.until(5, "refused", |o| o.events.iter().any(|e| matches!(e, LoopEvent::ChunkRefused { joint: None, .. })));
}

#[test]
fn config_is_validated() {
    let bad = [
        ExecutorConfig { tick_hz: 0.0, ..ExecutorConfig::default() },
        ExecutorConfig { policy_hz: 300.0, ..ExecutorConfig::default() },
        ExecutorConfig { stop_after: Duration::from_millis(10), ..ExecutorConfig::default() },
        ExecutorConfig { max_step_deg: f64::NAN, ..ExecutorConfig::default() },
        ExecutorConfig { speed_percent: 101, ..ExecutorConfig::default() },
    ];
    for c in bad {
        assert!(c.validate().is_err(), "{c:?}");
    }
    assert!(ExecutorConfig::default().validate().is_ok());
    let _ = rig_with(
        ExecutorConfig { policy_hz: 30.0, ..ExecutorConfig::default() },
        EmulatorConfig::default(),
        NoMonitor,
        NoLatents,
        ScriptedReplanner::new(),
    );
}

trait StartOrRefusal {
    fn start_streaming_or_refusal(&mut self);
}

impl StartOrRefusal for rig::Rig<NoMonitor, NoLatents> {
    fn start_streaming_or_refusal(&mut self) {
        self.emu.step(self.clock.now()).unwrap();
        self.exec.start().unwrap();
        self.until(200, "refusal", |o| o.events.iter().any(|e| matches!(e, LoopEvent::ChunkRefused { .. })));
    }
}
