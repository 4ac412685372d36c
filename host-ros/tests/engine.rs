//! The pairing rules of `engine`: every late, duplicate, missing, invalid or overflowing input is a
//! counted verdict, the engine keeps running, and a dropped input changes no report.

use vla_corrector_core::LagDims;
use vla_corrector_ros::config::DetectorSettings;
use vla_corrector_ros::engine::{Engine, Model, Rejected};
use vla_corrector_ros::msg::{EpisodeReset, ExecutedAction, Header, LatentFrame, StepReport, Time};

fn engine(max_pending: usize) -> Engine {
    let dims = LagDims::new(1, 2, 3, 2).unwrap();
    Engine::new(dims, DetectorSettings::default().resolve(), Model::ActionTiled { gain: 1.0 }, max_pending).unwrap()
}

fn h(t: i32) -> Header {
    Header { stamp: Time { sec: t, nanosec: 0 }, frame_id: "f".into() }
}

fn lat(t: i32) -> LatentFrame {
    LatentFrame { header: h(t), tokens: 2, dim: 3, data: (0..6).map(|i| (i * t) as f32).collect() }
}

fn act(t: i32) -> ExecutedAction {
    ExecutedAction { header: h(t), data: vec![1.0, t as f32] }
}

#[test]
fn pairs_in_either_order_and_counts_every_drop() {
    let mut e = engine(4);
    assert_eq!(e.on_latent(lat(1)).unwrap(), None);
    assert_eq!(e.on_action(act(1)).unwrap().unwrap().report.step, 0);
    assert_eq!(e.on_action(act(2)).unwrap(), None);
    let r = e.on_latent(lat(2)).unwrap().unwrap();
    assert_eq!((r.report.step, r.report.header.stamp.sec, r.report.header.frame_id.as_str()), (1, 2, "f"));
    // Late: a stamp not after the last step's, from either input.
    assert!(matches!(e.on_latent(lat(2)), Err(Rejected::Late { .. })));
    assert!(matches!(e.on_action(act(1)), Err(Rejected::Late { .. })));
    // Duplicate while pending: the first is kept.
    e.on_latent(lat(3)).unwrap();
    assert!(matches!(e.on_latent(lat(3)), Err(Rejected::Duplicate(_))));
    // Missing partner: step 4 completes, the pending latent 3 is dropped as unpaired.
    e.on_latent(lat(4)).unwrap();
    assert_eq!(e.on_action(act(4)).unwrap().unwrap().report.step, 2);
    assert!(matches!(e.on_action(act(3)), Err(Rejected::Late { .. })));
    // Invalid: wrong sizes, NaN, infinity, bad nanosec.
    assert!(matches!(e.on_latent(LatentFrame { tokens: 3, ..lat(5) }), Err(Rejected::Invalid(_))));
    assert!(matches!(e.on_latent(LatentFrame { data: vec![0.0; 5], ..lat(5) }), Err(Rejected::Invalid(_))));
    assert!(matches!(e.on_latent(LatentFrame { data: vec![f32::NAN; 6], ..lat(5) }), Err(Rejected::Invalid(_))));
    assert!(matches!(e.on_action(ExecutedAction { data: vec![1.0], ..act(5) }), Err(Rejected::Invalid(_))));
    assert!(matches!(
        e.on_action(ExecutedAction { data: vec![f32::INFINITY, 0.0], ..act(5) }),
        Err(Rejected::Invalid(_))
    ));
    let bad_stamp = Header { stamp: Time { sec: 9, nanosec: 1_000_000_000 }, frame_id: String::new() };
    assert!(matches!(
        e.on_action(ExecutedAction { header: bad_stamp, data: vec![0.0, 0.0] }),
        Err(Rejected::Invalid(_))
    ));
    // Still running: step 5 works after all of that.
    e.on_latent(lat(5)).unwrap();
    assert_eq!(e.on_action(act(5)).unwrap().unwrap().report.step, 3);
    let c = *e.counters();
    assert_eq!((c.steps, c.late, c.duplicate, c.invalid, c.unpaired_latents), (4, 3, 1, 6, 1));
    // Overflow: more than max_pending unpaired latents.
    for t in 10..20 {
        e.on_latent(lat(t)).unwrap();
    }
    assert_eq!(e.counters().overflow, 6);
    assert_eq!(e.on_action(act(19)).unwrap().unwrap().report.step, 4);
    assert_eq!(e.counters().unpaired_latents, 1 + 3);
    balanced(&e);
}

/// Every input has exactly one verdict: processed, dropped with a reason, or still pending.
fn balanced(e: &Engine) {
    let c = e.counters();
    let (l, a) = e.pending();
    assert_eq!(c.accounted() + (l + a) as u64, c.latents + c.actions, "{c}");
}

fn reports(e: &mut Engine, stamps: std::ops::Range<i32>) -> Vec<Vec<u8>> {
    stamps
        .map(|t| {
            assert!(e.on_latent(lat(t)).unwrap().is_none());
            vla_corrector_ros::cdr::encode(&e.on_action(act(t)).unwrap().unwrap().report).unwrap()
        })
        .collect()
}

#[test]
fn an_episode_reset_restarts_the_monitor_and_may_restart_the_stamps() {
    let fresh = reports(&mut engine(8), 1..40);
    let mut e = engine(8);
    assert_eq!(reports(&mut e, 1..40), fresh);
    // The clock restarts at 0: the old episode's pending latent is dropped, the new episode's reports
    // are a fresh engine's.
    e.on_latent(lat(45)).unwrap();
    e.reset(&EpisodeReset { header: h(0) }).unwrap();
    assert_eq!(e.pending(), (0, 0));
    assert_eq!(reports(&mut e, 1..40), fresh);
    // A reset that moves forward keeps what is pending from its start on; older stamps are late.
    e.on_latent(lat(100)).unwrap();
    e.on_action(act(60)).unwrap();
    e.reset(&EpisodeReset { header: h(80) }).unwrap();
    assert_eq!(e.pending(), (1, 0));
    assert!(matches!(e.on_action(act(79)), Err(Rejected::BeforeEpisode { .. })));
    assert_eq!(e.on_action(act(100)).unwrap().unwrap().report.step, 0);
    let bad =
        EpisodeReset { header: Header { stamp: Time { sec: 1, nanosec: 2_000_000_000 }, frame_id: String::new() } };
    assert!(matches!(e.reset(&bad), Err(Rejected::Invalid(_))));
    let c = *e.counters();
    assert_eq!((c.resets, c.reset_dropped, c.late, c.invalid_resets, c.steps), (2, 2, 1, 1, 79));
    balanced(&e);
}

#[test]
fn a_dropped_input_changes_no_report() {
    let (mut clean, mut noisy) = (engine(8), engine(8));
    for t in 1..60 {
        let a = clean.on_latent(lat(t)).unwrap();
        assert!(a.is_none());
        let a = clean.on_action(act(t)).unwrap().unwrap();
        let _ = noisy.on_latent(LatentFrame { data: vec![f32::NAN; 6], ..lat(t) });
        let _ = noisy.on_action(ExecutedAction { data: vec![0.0; 3], ..act(t) });
        noisy.on_latent(lat(t)).unwrap();
        let b = noisy.on_action(act(t)).unwrap().unwrap();
        let _ = noisy.on_latent(lat(t));
        assert_eq!(
            vla_corrector_ros::cdr::encode(&a.report).unwrap(),
            vla_corrector_ros::cdr::encode(&b.report).unwrap()
        );
    }
}

#[test]
fn future_stamps_do_not_stay_pending_forever() {
    // At most 2 pending per input, and nothing more than 10 s after the newest step.
    let mut e = engine(2).with_max_ahead(Some(10.0)).unwrap();
    e.on_latent(lat(1)).unwrap();
    e.on_action(act(1)).unwrap().unwrap();
    // A latent from far in the future waits (no step has passed it yet) ...
    e.on_latent(lat(1_000_000)).unwrap();
    assert_eq!(e.pending(), (1, 0));
    // ... until the next step, which is more than 10 s before it: evicted, counted.
    e.on_latent(lat(2)).unwrap();
    e.on_action(act(2)).unwrap().unwrap();
    assert_eq!((e.pending(), e.counters().evicted_ahead), ((0, 0), 1));
    balanced(&e);
    // Within the horizon a pending message stays.
    e.on_latent(lat(11)).unwrap();
    e.on_latent(lat(3)).unwrap();
    e.on_action(act(3)).unwrap().unwrap();
    assert_eq!((e.pending(), e.counters().evicted_ahead), ((1, 0), 1));
    // Future stamps filling the pending set between steps do not push out the step being paired:
    // over the count, the one farthest ahead of the newest step goes first.
    e.on_latent(lat(500)).unwrap();
    e.on_latent(lat(600)).unwrap();
    assert_eq!(e.pending(), (2, 0));
    e.on_latent(lat(4)).unwrap();
    assert_eq!(e.on_action(act(4)).unwrap().unwrap().report.step, 3, "step 4 ran");
    balanced(&e);
    assert_eq!(e.counters().overflow, 0, "{}", e.counters());
    assert_eq!(e.pending(), (1, 0), "only latent 11 (within 10 s of step 4) is left");
    // Without the horizon (the default) the old behaviour: a future stamp waits.
    let mut plain = engine(2);
    plain.on_latent(lat(1)).unwrap();
    plain.on_action(act(1)).unwrap().unwrap();
    plain.on_latent(lat(1_000_000)).unwrap();
    plain.on_latent(lat(2)).unwrap();
    plain.on_action(act(2)).unwrap().unwrap();
    assert_eq!((plain.pending(), plain.counters().evicted_ahead), ((1, 0), 0));
    // A horizon must be a positive, finite number of seconds.
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(engine(2).with_max_ahead(Some(bad)).is_err(), "{bad}");
    }
}

#[test]
fn a_step_under_the_motion_floor_reports_still() {
    let dims = LagDims::new(1, 2, 3, 2).unwrap();
    let settings: DetectorSettings = serde_yaml::from_str("motion_floor: 1.0e9").unwrap();
    let mut e = Engine::new(dims, settings.resolve(), Model::ActionTiled { gain: 1.0 }, 4).unwrap();
    let statuses: Vec<u8> = (1..4)
        .map(|t| {
            e.on_latent(lat(t)).unwrap();
            e.on_action(act(t)).unwrap().unwrap().report.score_status
        })
        .collect();
    assert_eq!(statuses, [StepReport::SCORE_BEFORE_LAG, StepReport::SCORE_STILL, StepReport::SCORE_STILL]);
}
