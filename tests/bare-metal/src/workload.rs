//! The deterministic workload of the firmware, shared word for word with its build script
//! (`build.rs` includes this file): the build script runs it through the core on the host, and the
//! firmware checks that the target gives the same results, then times it.
//!
//! Every input comes from a 32-bit xorshift generator and exact integer-to-float conversions, and every
//! computation is IEEE-754 `f32`/`f64` arithmetic without fused operations, so host and target agree
//! bit for bit, not just approximately.

use core::convert::Infallible;

use vla_corrector_core::{
    Arithmetic, Detector, DetectorConfig, Event, LagDims, Monitor, Predictor, Report, Score, State, Undefined,
    deviation_with,
};

/// Scores each detector preset runs over.
pub const DETECTOR_STEPS: usize = 4000;
/// Detector history capacity (both presets use a window of 15).
pub const WINDOW: usize = 15;
/// Monitor steps.
pub const MONITOR_STEPS: usize = 1000;
/// Monitor prediction interval `k`.
pub const K: usize = 2;
/// Monitor latent tokens `L`.
pub const TOKENS: usize = 4;
/// Monitor latent token width `D`.
pub const DIM: usize = 16;
/// Monitor action dimension `A`.
pub const ACTION: usize = 3;
/// Floats of the monitor storage, `(2 (k + 1) + 3) L D` ([`LagDims::monitor_storage_len`]).
pub const MONITOR_STORAGE: usize = (2 * (K + 1) + 3) * TOKENS * DIM;
/// Floats of each input of the standalone score measurement (a `1 x 512` latent).
pub const SCORE_LEN: usize = 512;

/// How far one unit of action moves each latent number per step.
const GAIN: f32 = 0.05;

/// The 32-bit xorshift generator of Marsaglia (shifts 13, 17, 5): tiny, and the same on every target.
#[derive(Clone, Copy, Debug)]
struct Rng(u32);

impl Rng {
    /// The next 32 random bits.
    const fn next_u32(&mut self) -> u32 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.0 = x;
        x
    }

    /// Uniform in `[0, 1)`: 24 random bits, exact in `f32` and `f64`.
    const fn unit(&mut self) -> f64 {
        (self.next_u32() >> 8) as f64 / 16_777_216.0
    }

    /// Uniform in `[-1, 1)`, exact in `f32`.
    const fn signed_f32(&mut self) -> f32 {
        (self.unit() * 2.0 - 1.0) as f32
    }
}

/// The scores of [`SCORES`]: noise around 0.16 with rare spikes, a 40-step drift in every 500 steps
/// (that must raise an Interrupt and then a Recovered), and about 1% undefined steps.
const fn scores() -> [Score; DETECTOR_STEPS] {
    let mut out = [Score::Undefined(Undefined::External); DETECTOR_STEPS];
    let mut rng = Rng(0x9E37_79B9);
    let mut t = 0;
    while t < DETECTOR_STEPS {
        let base = 0.12 + 0.08 * rng.unit();
        let phase = t % 500;
        let score = if phase >= 300 && phase < 340 {
            base + 0.25 + 0.01 * (phase - 300) as f64
        } else if rng.next_u32().is_multiple_of(64) {
            base + 0.6
        } else {
            base
        };
        if !rng.next_u32().is_multiple_of(100) {
            out[t] = Score::Defined(score);
        }
        t += 1;
    }
    out
}

/// The scores both detector presets run over (in flash: computed at compile time).
pub static SCORES: [Score; DETECTOR_STEPS] = scores();

/// `(current, lagged, predicted)` for the standalone score: motion mostly along the prediction.
const fn score_inputs() -> [[f32; SCORE_LEN]; 3] {
    let mut out = [[0.0; SCORE_LEN]; 3];
    let mut rng = Rng(0x2545_F491);
    let mut i = 0;
    while i < SCORE_LEN {
        let lagged = rng.signed_f32();
        let predicted = 0.1 * rng.signed_f32();
        out[0][i] = lagged + predicted + 0.02 * rng.signed_f32();
        out[1][i] = lagged;
        out[2][i] = predicted;
        i += 1;
    }
    out
}

/// The inputs of the standalone score measurement (in flash).
pub static SCORE_INPUTS: [[f32; SCORE_LEN]; 3] = score_inputs();

/// What a run produced: counts, and a digest of every report (thresholds and smoothed scores to the bit,
/// counters, states, events), so that any difference between host and target shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tally {
    /// Steps run.
    pub steps: u32,
    /// Steps with an undefined score.
    pub undefined: u32,
    /// Interrupt events.
    pub interrupts: u32,
    /// Recovered events.
    pub recoveries: u32,
    /// FNV-1a style 64-bit hash over the reports' fields.
    pub digest: u64,
}

impl Tally {
    /// No steps yet.
    pub const EMPTY: Self =
        Self { steps: 0, undefined: 0, interrupts: 0, recoveries: 0, digest: 0xCBF2_9CE4_8422_2325 };

    /// Adds one step's report.
    pub fn add(&mut self, report: &Report) {
        self.steps += 1;
        self.undefined += u32::from(matches!(report.score, Score::Undefined(_)));
        self.count(report.event);
        let state = match report.state {
            State::Warmup => 0,
            State::Normal => 1,
            State::Alert => 2,
        };
        let words = [
            report.score.value().map_or(u64::MAX, f64::to_bits),
            report.smoothed.map_or(u64::MAX, f64::to_bits),
            report.t_on.to_bits(),
            report.t_off.to_bits(),
            u64::from(report.counter),
            state,
            report.event as u64,
        ];
        for word in words {
            self.digest = (self.digest ^ word).wrapping_mul(0x0000_0100_0000_01B3);
        }
    }

    /// Counts an event (the cheap part of [`Tally::add`], for timed loops).
    pub fn count(&mut self, event: Event) {
        match event {
            Event::None => {}
            Event::Interrupt => self.interrupts += 1,
            Event::Recovered => self.recoveries += 1,
        }
    }
}

/// Why a run failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failure {
    /// A detector configuration was refused.
    DetectorConfig,
    /// The detector refused a score.
    DetectorStep,
    /// The monitor dimensions or storage were refused.
    MonitorNew,
    /// A monitor step failed.
    MonitorStep,
    /// The score of the standalone measurement was an error.
    Score,
    /// A call of a golden corrector case failed, or its buffer was too short.
    #[cfg_attr(not(feature = "corrector"), allow(dead_code, reason = "only the corrector workload fails so"))]
    CorrectorCase,
}

impl Failure {
    /// What failed, for the firmware's output.
    pub const fn message(self) -> &'static str {
        match self {
            Self::DetectorConfig => "Detector::new refused the configuration",
            Self::DetectorStep => "Detector::step returned an error",
            Self::MonitorNew => "Monitor::new refused the dimensions or the storage",
            Self::MonitorStep => "Monitor::step returned an error",
            Self::Score => "deviation_with gave an error",
            Self::CorrectorCase => "a corrector call of a golden case failed",
        }
    }
}

/// Runs timed calls: the firmware's clocks implement it; `()` runs the call untimed (the host).
pub trait Stopwatch {
    /// Runs `f`, timing it.
    fn time<R>(&mut self, f: impl FnOnce() -> R) -> R;
}

impl Stopwatch for () {
    fn time<R>(&mut self, f: impl FnOnce() -> R) -> R {
        f()
    }
}

/// Every score of [`SCORES`] through a fresh `Detector::<WINDOW>` with `config`, each step timed.
///
/// # Errors
/// The configuration or a step was refused.
pub fn detector_run(config: DetectorConfig, watch: &mut impl Stopwatch) -> Result<Tally, Failure> {
    let mut detector = Detector::<WINDOW>::new(config).map_err(|_| Failure::DetectorConfig)?;
    let mut tally = Tally::EMPTY;
    for score in &SCORES {
        let report = watch.time(|| detector.step(*score)).map_err(|_| Failure::DetectorStep)?;
        tally.add(&report);
    }
    Ok(tally)
}

/// The standalone score measurements: an arithmetic, whether the latent stood still
/// (`current = lagged`: no motion, the compensated score's scaled passes), and what the firmware says.
pub const SCORE_RUNS: [(Arithmetic, bool, &str); 3] = [
    (Arithmetic::F64, false, "f64 sums"),
    (Arithmetic::CompensatedF32, false, "compensated f32"),
    (Arithmetic::CompensatedF32, true, "compensated f32, zero motion: two passes"),
];

/// The bits of the score of [`SCORE_INPUTS`] in `arithmetic` (`u64::MAX` when undefined), with
/// `current = lagged` when `still`.
///
/// # Errors
/// The score was an error (cannot happen for these inputs).
pub fn standalone_score(arithmetic: Arithmetic, still: bool) -> Result<u64, Failure> {
    let [current, lagged, predicted] = &SCORE_INPUTS;
    let current = if still { lagged } else { current };
    match deviation_with(arithmetic, current, lagged, predicted, None) {
        Ok(deviation) => Ok(deviation.score.value().map_or(u64::MAX, f64::to_bits)),
        Err(_) => Err(Failure::Score),
    }
}

/// The dynamics model the monitor checks against: it knows how actions move the latent and assumes
/// the action is held for the `k` steps it predicts over.
#[derive(Clone, Copy, Debug)]
struct Model;

impl Predictor for Model {
    type Error = Infallible;

    fn predict(&mut self, _z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Infallible> {
        for (o, a) in out.iter_mut().zip(a.iter().cycle()) {
            *o = K as f32 * GAIN * a;
        }
        Ok(())
    }
}

/// A latent world that follows [`Model`] up to slowly varying actions and noise, except for a 30-step
/// disturbance in every 250 steps that pushes it sideways (the monitor must interrupt, then recover).
#[derive(Clone, Copy, Debug)]
struct World {
    z: [f32; TOKENS * DIM],
    a: [f32; ACTION],
    rng: Rng,
    t: usize,
}

impl World {
    /// The latent at step 0 and the first action.
    fn new() -> Self {
        let mut rng = Rng(0x6A09_E667);
        let z = core::array::from_fn(|_| rng.signed_f32());
        let a = core::array::from_fn(|_| rng.signed_f32());
        Self { z, a, rng, t: 0 }
    }

    /// Executes the current action and draws the next one.
    fn advance(&mut self) {
        let push = if self.t % 250 >= 150 && self.t % 250 < 180 { 0.03 } else { 0.0 };
        for ((i, z), a) in self.z.iter_mut().enumerate().zip(self.a.iter().cycle()) {
            let side = if i % 2 == 0 { push } else { -push };
            *z += GAIN * a + side + 0.002 * self.rng.signed_f32();
        }
        for a in &mut self.a {
            *a = 0.8 * *a + 0.2 * self.rng.signed_f32();
        }
        self.t += 1;
    }
}

/// [`MONITOR_STEPS`] steps of a `Monitor::<_, _, WINDOW>` with the `paper` preset over `storage` (at least
/// [`MONITOR_STORAGE`] floats), each `Monitor::step` timed.
///
/// # Errors
/// The monitor refused its dimensions or storage, or a step.
pub fn monitor_run(storage: &mut [f32], watch: &mut impl Stopwatch) -> Result<Tally, Failure> {
    let dims = LagDims::new(K, TOKENS, DIM, ACTION).map_err(|_| Failure::MonitorNew)?;
    let mut monitor =
        Monitor::<_, _, WINDOW>::new(dims, DetectorConfig::paper(), Model, storage).map_err(|_| Failure::MonitorNew)?;
    let mut world = World::new();
    let mut tally = Tally::EMPTY;
    for _ in 0..MONITOR_STEPS {
        let report = watch.time(|| monitor.step(&world.z, &world.a)).map_err(|_| Failure::MonitorStep)?;
        tally.add(&report);
        world.advance();
    }
    Ok(tally)
}
