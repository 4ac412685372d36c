//! A perturbation run: the emulated arm is pushed mid-chunk, the core monitor (latents = the measured
//! joint angles, a predictor that expects motion towards the commanded action) fires an Interrupt,
//! the executor drops the stale rest of the chunk, holds the measured pose, asks for a guided
//! replan, and resumes with the new chunk.

mod rig;

use std::time::Duration;

use rig::{HOME, ScriptedReplanner, chunk, rig_with};
use vla_corrector_can::emulator::EmulatorConfig;
use vla_corrector_can::executor::{ExecutorConfig, LatentContext, LatentSource, LoopEvent, LoopState, ReplanReason};
use vla_corrector_core::{DetectorConfig, Event, LagDims, Monitor, Predictor};

/// `dZ_hat = a_t - Z_t`: the arm heads for the commanded action (only the direction matters for
/// the cosine score).
struct TowardsAction;

impl Predictor for TowardsAction {
    type Error = core::convert::Infallible;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        for ((o, z), a) in out.iter_mut().zip(z).zip(a) {
            *o = a - z;
        }
        Ok(())
    }
}

/// `Z_t` = the measured joint angles, degrees.
struct MeasuredJoints;

impl LatentSource for MeasuredJoints {
    fn latent(&mut self, context: &LatentContext<'_>, out: &mut [f32]) -> bool {
        let Some(m) = context.measured else { return false };
        for (o, d) in out.iter_mut().zip(m.degrees) {
            *o = d as f32;
        }
        true
    }
}

/// J1 +0.8 and J2 +0.5 degrees per action from `from`.
fn sweep_from(from: [f64; 6], len: usize) -> rig::TestChunk {
    chunk(len, move |i| {
        let mut p = from;
        p[0] += 0.8 * (i + 1) as f64;
        p[1] += 0.5 * (i + 1) as f64;
        p
    })
}

#[test]
fn a_push_mid_chunk_interrupts_and_a_replan_resumes() {
    let dims = LagDims::new(2, 1, 6, 6).unwrap();
    let monitor = Monitor::<_, _, 15>::new(
        dims,
        DetectorConfig::reference_eval(),
        TowardsAction,
        vec![0.0; dims.monitor_storage_len()],
    )
    .unwrap();
    let mut replanner = ScriptedReplanner::with_chunks([sweep_from(HOME, 50)]);
    replanner.generate = Some(Box::new(|q| (q.reason == ReplanReason::Interrupt).then(|| sweep_from(q.hold_deg, 30))));
    replanner.latency = 4; // 20 ms to replan
    let mut r = rig_with(ExecutorConfig::default(), EmulatorConfig::default(), monitor, MeasuredJoints, replanner);
    r.start_streaming();
    let streaming_at = r.clock.now();

    // 3 s into the chunk (policy step 30 of 50), J4 is pushed 10 degrees.
    let mut interrupts = Vec::new();
    let mut scores = Vec::new();
    for _ in 0..1200 {
        let since = r.clock.now() - streaming_at;
        if since == Duration::from_millis(3000) {
            r.emu.faults.push_deg[3] = -10.0;
        }
        let out = r.tick();
        for e in out.events.iter() {
            match *e {
                LoopEvent::Interrupt { policy_step, dropped } => {
                    interrupts.push((since, policy_step, dropped));
                    r.emu.faults.push_deg[3] = 0.0; // the push ends
                }
                LoopEvent::PolicyStep { index, score, event, .. } => scores.push((index, score, event)),
                _ => {}
            }
        }
    }
    eprintln!("policy steps (index, E_t, event): {scores:?}");
    eprintln!("states: {:?}", r.states());
    eprintln!("interrupts (time since streaming, policy step, actions dropped): {interrupts:?}");
    assert!(!interrupts.is_empty(), "the push was not detected");
    let (at, step, dropped) = interrupts[0];
    assert!(at >= Duration::from_millis(3000), "no Interrupt before the push: {at:?}");
    assert!(at <= Duration::from_millis(3500), "detected within 5 policy steps: {at:?}");
    assert!(dropped > 0 && dropped <= 20, "the stale rest was dropped: {dropped}");
    assert!(step >= 30);
    let requests = &r.exec.replanner_mut().requests;
    let i = requests.iter().position(|q| q.reason == ReplanReason::Interrupt).unwrap();
    assert!(r.exec.replanner_mut().guidance_seen[i], "the replan request carries the guidance payload");
    let hold = r.exec.replanner_mut().requests[i].hold_deg;
    assert!((hold[3] + 10.0).abs() < 0.01, "the loop held the measured (pushed) pose: {hold:?}");
    // The replanned chunk was installed and streamed after the hold.
    let states = r.states();
    let k = states.iter().position(|s| matches!(s, LoopState::Holding { .. }) && *s != states[0]).unwrap();
    assert!(states[k..].contains(&LoopState::Streaming), "{states:?}");
    assert!(r.exec.stats().chunks >= 2);
    assert!(scores.iter().any(|s| s.2 == Event::Interrupt));
}
