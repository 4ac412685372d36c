//! The Cartesian workspace limit, enforced against the emulator (in-memory bus, manual clock): a chunk
//! with an action whose flange position (forward kinematics) leaves the workspace is refused whole
//! like a joint-limit violation; a target about to be sent outside it (a hold pose, or the joint-space
//! interpolation between two actions that are inside) stops the loop. Nothing outside is ever sent.

mod rig;

use rig::{HOME, ScriptedReplanner, chunk, rig_with};
use vla_corrector_can::emulator::EmulatorConfig;
use vla_corrector_can::executor::{
    ExecutorConfig, LoopEvent, LoopState, NoLatents, NoMonitor, ReplanReason, StopAction, StopReason,
};
use vla_corrector_can::kinematics::{PiperKinematics, Workspace};

/// Around the emulator's home pose (flange at about (93.5, 0, 412) mm).
const BOX: Workspace = Workspace::Box { min_mm: [0.0, -100.0, 300.0], max_mm: [150.0, 100.0, 500.0] };

fn config(w: Workspace) -> ExecutorConfig {
    ExecutorConfig { workspace: Some(w), ..ExecutorConfig::default() }
}

fn inside(w: &Workspace, deg: &[f64; 6]) -> bool {
    w.contains(&PiperKinematics::default().flange_position_deg(deg))
}

#[test]
fn a_chunk_leaving_the_workspace_is_refused_whole() {
    // J2 30 -> 60 degrees: the flange moves out to x = 225 mm, past the box's 150.
    let reach = chunk(10, |i| {
        let mut p = HOME;
        p[1] += 3.0 * (i + 1) as f64;
        p
    });
    let sweep = chunk(10, |i| {
        let mut p = HOME;
        p[0] += (i + 1) as f64;
        p
    });
    assert!(!inside(&BOX, &reach.actions()[9].joints_deg) && inside(&BOX, &reach.actions()[0].joints_deg));
    let mut r = rig_with(config(BOX), EmulatorConfig::default(), NoMonitor, NoLatents, {
        ScriptedReplanner::with_chunks([reach, sweep])
    });
    r.emu.step(r.clock.now()).unwrap();
    r.exec.start().unwrap();
    r.until(200, "refusal", |o| o.events.iter().any(|e| matches!(e, LoopEvent::ChunkOutsideWorkspace { .. })));
    let refusal = r.events().into_iter().find(|e| matches!(e, LoopEvent::ChunkOutsideWorkspace { .. })).unwrap();
    let LoopEvent::ChunkOutsideWorkspace { index, position_mm } = refusal else { unreachable!() };
    assert!(index > 0 && position_mm[0] > 150.0, "{refusal:?}");
    r.until(400, "the second chunk done", |o| o.events.iter().any(|e| *e == LoopEvent::ChunkDone));
    assert_eq!(r.exec.stats().chunks_refused, 1);
    assert_eq!(r.exec.stats().chunks, 1);
    let reasons: Vec<_> = r.exec.replanner_mut().requests.iter().map(|q| q.reason).collect();
    assert_eq!(reasons[..3], [ReplanReason::Start, ReplanReason::ChunkRefused, ReplanReason::ChunkDone]);
    for o in &r.log {
        if let Some(t) = o.target_deg {
            assert!(inside(&BOX, &t), "sent {t:?} outside the workspace");
        }
    }
    assert!(inside(&BOX, &r.emu.state().target_deg));
    assert!((r.emu.state().position_deg[0] - 10.0).abs() < 1.0, "the valid chunk ran: {:?}", r.emu.state());
}

#[test]
fn refusals_in_a_row_stop_the_loop() {
    let far = || chunk(3, |_| [0.0, 60.0, -45.0, 0.0, 15.0, 0.0]);
    let mut r = rig_with(config(BOX), EmulatorConfig::default(), NoMonitor, NoLatents, {
        ScriptedReplanner::with_chunks([far(), far(), far()])
    });
    r.emu.step(r.clock.now()).unwrap();
    r.exec.start().unwrap();
    r.until(400, "stop", |o| o.state.is_terminal());
    assert_eq!(r.exec.state(), LoopState::Stopped { reason: StopReason::ChunksRefused { count: 3 } });
}

#[test]
fn a_hold_pose_outside_the_workspace_stops_with_the_stop_action() {
    // The home pose's flange is at x = 93.5 mm: outside a box that ends at x = 80.
    let w = Workspace::Box { min_mm: [0.0, -100.0, 300.0], max_mm: [80.0, 100.0, 500.0] };
    let mut r = rig_with(config(w), EmulatorConfig::default(), NoMonitor, NoLatents, ScriptedReplanner::new());
    r.emu.step(r.clock.now()).unwrap();
    r.exec.start().unwrap();
    r.until(200, "stop", |o| o.state.is_terminal());
    let LoopState::Stopped { reason: StopReason::TargetOutsideWorkspace { position_mm } } = r.exec.state() else {
        panic!("{:?}", r.exec.state());
    };
    assert!((position_mm[0] - 93.49).abs() < 0.01, "{position_mm:?}");
    assert!(r.events().contains(&LoopEvent::StopActionSent { action: StopAction::EmergencyStop, ok: true }));
    r.ticks(5);
    assert!(r.emu.state().estopped, "the emulated arm got the 0x150 quick stop");
    assert!(r.log.iter().all(|o| o.target_deg.is_none()), "no target was sent");
}

#[test]
fn interpolating_out_of_the_workspace_between_two_inside_actions_stops() {
    // J1 -30 -> +30 degrees: both ends have the flange at x = 81 mm, inside x <= 88; the joint-space
    // path between passes J1 = 0, where x = 93.5.
    let w = Workspace::Box { min_mm: [0.0, -100.0, 300.0], max_mm: [88.0, 100.0, 500.0] };
    let mut start = HOME;
    start[0] = -30.0;
    let mut end = HOME;
    end[0] = 30.0;
    assert!(inside(&w, &start) && inside(&w, &end));
    let emu = EmulatorConfig { initial_deg: start, ..EmulatorConfig::default() };
    let mut r = rig_with(config(w), emu, NoMonitor, NoLatents, ScriptedReplanner::with_chunks([chunk(1, |_| end)]));
    r.emu.step(r.clock.now()).unwrap();
    r.exec.start().unwrap();
    r.until(400, "stop", |o| o.state.is_terminal());
    let LoopState::Stopped { reason: StopReason::TargetOutsideWorkspace { position_mm } } = r.exec.state() else {
        panic!("{:?}", r.exec.state());
    };
    assert!(position_mm[0] > 88.0, "{position_mm:?}");
    let sent: Vec<[f64; 6]> = r.log.iter().filter_map(|o| o.target_deg).collect();
    assert!(sent.len() > 10, "it streamed before the stop");
    assert!(sent.iter().all(|t| inside(&w, t)), "every target sent was inside");
    assert!(r.exec.last_command().unwrap()[0] < -19.0, "stopped at the boundary (x = 88 at |J1| = 19.7)");
}

#[test]
fn the_default_workspace_is_on_and_none_turns_it_off() {
    assert_eq!(ExecutorConfig::default().workspace, Some(Workspace::DEFAULT));
    let bad = ExecutorConfig { workspace: Some(Workspace::Box { min_mm: [1.0; 3], max_mm: [0.0; 3] }), ..config(BOX) };
    assert_eq!(bad.validate().unwrap_err().field, "workspace");
    // Flange below the mounting plane (z = -137 mm): J2 at 170, J3 at -60 reaches down in front of the base.
    let low = [0.0, 170.0, -60.0, 0.0, 60.0, 0.0];
    assert!(PiperKinematics::default().flange_position_deg(&low).z < 0.0);
    assert!(!inside(&Workspace::DEFAULT, &low));
}
