//! The simulated episode: a latent world that responds linearly to actions, a predictor that knows
//! that response, and a disturbance (the world responds another way) the predictor cannot know about.
//!
//! [`simulate`] returns one [`Row`] per step and [`Episode::summary`] relates the Interrupts to the
//! disturbance; the printer and the tests read the same rows.

use std::convert::Infallible;
use std::fmt;
use std::ops::{Range, RangeInclusive};

use vla_corrector_core::{DetectorConfig, Event, LagDims, Monitor, MonitorError, Predictor, Report, StepError};

/// The prediction interval `k`: the predictor looks this many steps ahead.
pub const K: usize = 2;
/// Latent tokens `L`.
pub const TOKENS: usize = 4;
/// Dims `D` of one latent token.
pub const DIM: usize = 16;
/// Action dims `A`.
pub const ACTION: usize = 3;
/// Per-element latent noise per step (camera noise, encoder jitter): uniform in `[-NOISE, NOISE]`.
const NOISE: f32 = 0.3;
/// The detector's history capacity (both presets use a window of 15).
const WINDOW: usize = 15;
/// The monitor's shapes, checked at compile time.
const DIMS: LagDims = match LagDims::new(K, TOKENS, DIM, ACTION) {
    Ok(dims) => dims,
    Err(_) => panic!("the demo's shapes are valid"),
};

/// Steps an Interrupt may trail the last score that sees the disturbance and still count as caused
/// by it: `reference_eval` smooths with `alpha = 0.35`, so a mismatch of about 1 keeps `e_t` over its
/// floor `T_on = 0.25` (+ margin 0.02) for 3 more steps (`0.65^3 = 0.27`), and every trigger rule
/// needs `e_t > T_on`.
pub const DETECTION_LAG: usize = 3;

/// A detector preset of docs/design.md section 3.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// [`DetectorConfig::paper`]: no threshold floor, no smoothing.
    Paper,
    /// [`DetectorConfig::reference_eval`]: threshold floor 0.25, smoothing, jump and hard rules.
    ReferenceEval,
}

impl Preset {
    /// The name used on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::ReferenceEval => "reference_eval",
        }
    }

    /// The preset's detector configuration.
    pub const fn config(self) -> DetectorConfig {
        match self {
            Self::Paper => DetectorConfig::paper(),
            Self::ReferenceEval => DetectorConfig::reference_eval(),
        }
    }

    /// The first step at which an Interrupt is possible: scores start at `t = k`, and the detector
    /// needs `min_scores` of them before it can trigger.
    pub const fn first_trigger_step(self) -> usize {
        K + self.config().min_scores as usize
    }
}

/// What one episode runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Setup {
    /// The detector preset.
    pub preset: Preset,
    /// The steps whose action is disturbed: the move from step `t` to `t + 1` is not the predicted one.
    pub disturbance: Range<usize>,
    /// The seed of the world's responses and noise.
    pub seed: u64,
    /// Episode length.
    pub steps: usize,
}

impl Setup {
    /// The default episode: `reference_eval`, a disturbance on steps 60..75 of 120, seed 7.
    pub const DEFAULT: Self = Self { preset: Preset::ReferenceEval, disturbance: 60..75, seed: 7, steps: 120 };

    /// Steps whose score sees the disturbance: `Z_t - Z_{t-k}` spans the moves `t-k .. t`, so a
    /// disturbance on `start..end` shows in the scores of `start + 1 ..= end + k - 1`.
    pub const fn scored(&self) -> RangeInclusive<usize> {
        self.disturbance.start + 1..=self.disturbance.end + K - 1
    }

    /// Where an Interrupt is caused by the disturbance: [`Setup::scored`] plus [`DETECTION_LAG`].
    /// Any other Interrupt is a false alarm.
    pub const fn explained(&self) -> RangeInclusive<usize> {
        let scored = self.scored();
        *scored.start()..=*scored.end() + DETECTION_LAG
    }
}

/// One step of the episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// The step index `t`.
    pub t: usize,
    /// The action executed at this step is disturbed.
    pub disturbed: bool,
    /// What the monitor reported.
    pub report: Report,
    /// On an Interrupt: the norm of the guidance target `dZ_exp - dZ_dev` handed to the replan.
    pub guidance: Option<f32>,
}

/// A whole simulated episode.
#[derive(Clone, Debug)]
pub struct Episode {
    /// What ran.
    pub setup: Setup,
    /// One row per step.
    pub rows: Vec<Row>,
}

/// How the events of an episode relate to the disturbance.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Summary {
    /// Steps of every Interrupt.
    pub interrupts: Vec<usize>,
    /// Interrupts outside [`Setup::explained`]: false alarms.
    pub false_alarms: usize,
    /// Steps from the disturbance's start to the first Interrupt it explains.
    pub latency: Option<usize>,
    /// Steps of every Recovered event.
    pub recoveries: Vec<usize>,
}

impl Episode {
    /// Steps at which `event` happened.
    fn steps_with(&self, event: Event) -> Vec<usize> {
        self.rows.iter().filter(|row| row.report.event == event).map(|row| row.t).collect()
    }

    /// Interrupts and recoveries against the disturbance.
    pub fn summary(&self) -> Summary {
        let interrupts = self.steps_with(Event::Interrupt);
        let explained = self.setup.explained();
        let false_alarms = interrupts.iter().filter(|t| !explained.contains(t)).count();
        let latency = interrupts.iter().find(|t| explained.contains(t)).map(|t| t - self.setup.disturbance.start);
        Summary { interrupts, false_alarms, latency, recoveries: self.steps_with(Event::Recovered) }
    }
}

/// The simulation could not run.
#[derive(Debug)]
pub enum SimError {
    /// The monitor rejected its configuration or storage.
    Monitor(MonitorError),
    /// The monitor rejected a step.
    Step {
        /// The step.
        t: usize,
        /// Why.
        error: StepError<Infallible>,
    },
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Monitor(e) => write!(f, "cannot build the monitor: {e}"),
            Self::Step { t, error } => write!(f, "step {t}: {error}"),
        }
    }
}

impl std::error::Error for SimError {}

/// Runs one episode through a [`Monitor`] and records every step.
///
/// # Errors
/// The monitor refused its configuration or a step (neither happens with the presets and the
/// episode lengths the command line allows).
pub fn simulate(setup: &Setup) -> Result<Episode, SimError> {
    let mut rng = Rng(setup.seed);
    let nominal = Response::random(&mut rng);
    let disturbed = Response::random(&mut rng);
    let mut storage = vec![0.0f32; DIMS.monitor_storage_len()];
    let mut monitor =
        Monitor::<_, _, WINDOW>::new(DIMS, setup.preset.config(), nominal, &mut storage).map_err(SimError::Monitor)?;
    let mut z = vec![0.0f32; DIMS.latent_len()];
    let mut rows = Vec::with_capacity(setup.steps);
    for t in 0..setup.steps {
        let a = action(t);
        let report = monitor.step(&z, &a).map_err(|error| SimError::Step { t, error })?;
        let guidance = monitor.guidance().map(|g| norm(g.target));
        let is_disturbed = setup.disturbance.contains(&t);
        rows.push(Row { t, disturbed: is_disturbed, report, guidance });
        let world = if is_disturbed { &disturbed } else { monitor.predictor() };
        world.advance(&a, &mut z, &mut rng);
    }
    Ok(Episode { setup: setup.clone(), rows })
}

/// The action executed at step `t`: a smooth trajectory, as an action-chunked policy emits.
#[expect(clippy::cast_precision_loss, reason = "t <= 100_000 < 2^24 is exact in f32")]
fn action(t: usize) -> [f32; ACTION] {
    let phase = t as f32 * 0.15;
    [phase.sin(), (0.7 * phase).cos(), 0.5 * (1.3 * phase).sin()]
}

/// The Euclidean norm.
fn norm(v: &[f32]) -> f32 {
    v.iter().map(|x| x * x).sum::<f32>().sqrt()
}

/// How the latent moves under an action: `dZ = B a`, one row of `B` per latent element.
struct Response([[f32; ACTION]; TOKENS * DIM]);

impl Response {
    /// A response with entries uniform in `[-1, 1)`.
    fn random(rng: &mut Rng) -> Self {
        Self(std::array::from_fn(|_| std::array::from_fn(|_| rng.uniform())))
    }

    /// Element `i` of `B a`.
    fn moved(&self, i: usize, a: &[f32]) -> f32 {
        self.0[i].iter().zip(a).map(|(b, a)| b * a).sum()
    }

    /// One step of the world: `z += B a + noise`.
    fn advance(&self, a: &[f32], z: &mut [f32], rng: &mut Rng) {
        for (i, zi) in z.iter_mut().enumerate() {
            *zi += self.moved(i, a) + NOISE * rng.uniform();
        }
    }
}

/// The predictor: `k` steps of the nominal response to the executed action, `dZ_hat = k B a`.
impl Predictor for Response {
    type Error = Infallible;

    #[expect(clippy::cast_precision_loss, reason = "K = 2 is exact in f32")]
    fn predict(&mut self, _z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        for (i, o) in out.iter_mut().enumerate() {
            *o = K as f32 * self.moved(i, a);
        }
        Ok(())
    }
}

/// A small deterministic generator (SplitMix64): one seed, one episode, on every machine.
struct Rng(u64);

impl Rng {
    /// The next number, uniform in `[-1, 1)`.
    #[expect(clippy::cast_precision_loss, reason = "24-bit integers are exact in f32")]
    fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
}

#[cfg(test)]
mod tests {
    use vla_corrector_core::State;

    use super::*;

    /// Seeds the sweep covers.
    const SEEDS: RangeInclusive<u64> = 0..=499;

    /// The default episode of `seed`.
    fn default_episode(seed: u64) -> Episode {
        simulate(&Setup { seed, ..Setup::DEFAULT }).expect("the default episode runs")
    }

    /// The claim of the README: with the default preset and disturbance, every Interrupt is caused
    /// by the disturbance, at least one fires, none on the clean part, and the Alert ends only
    /// after the disturbance did.
    #[test]
    fn default_episode_interrupts_only_for_the_disturbance() {
        let setup = Setup::DEFAULT;
        let patience = setup.preset.config().patience as usize;
        for seed in SEEDS {
            let episode = default_episode(seed);
            let summary = episode.summary();
            assert_eq!(summary.false_alarms, 0, "seed {seed}: {summary:?}");
            assert!(summary.latency.is_some_and(|l| l <= patience), "seed {seed}: {summary:?}");
            assert!(!summary.recoveries.is_empty(), "seed {seed}: {summary:?}");
            assert!(summary.recoveries.iter().all(|&t| t >= setup.disturbance.end), "seed {seed}: {summary:?}");
            assert_eq!(episode.rows.last().map(|row| row.report.state), Some(State::Normal), "seed {seed}");
        }
    }

    /// Every Interrupt carries the guidance payload, and only Interrupts do.
    #[test]
    fn guidance_comes_with_every_interrupt() {
        for row in default_episode(7).rows {
            assert_eq!(row.guidance.is_some(), row.report.event == Event::Interrupt, "step {}", row.t);
        }
    }

    /// [`Setup::scored`] is exactly where the scores differ from an undisturbed run of the same
    /// seed: the predictor ignores `Z` and the noise is drawn identically, so elsewhere they differ
    /// only by the rounding of `Z_t - Z_{t-k}` on a different `Z`.
    #[test]
    fn disturbance_shows_exactly_in_the_scored_steps() {
        let disturbed = default_episode(7);
        let clean = simulate(&Setup { disturbance: 0..0, ..Setup::DEFAULT }).expect("the clean episode runs");
        for (d, c) in disturbed.rows.iter().zip(&clean.rows) {
            let gap = match (d.report.score.value(), c.report.score.value()) {
                (Some(d), Some(c)) => (d - c).abs(),
                (None, None) => 0.0,
                _ => f64::INFINITY,
            };
            assert_eq!(gap > 0.01, Setup::DEFAULT.scored().contains(&d.t), "step {}: gap {gap}", d.t);
        }
    }

    /// One row per step, in order, and the same seed gives the same episode.
    #[test]
    fn rows_are_the_steps_in_order_and_reproducible() {
        let episode = default_episode(3);
        assert!(episode.rows.iter().map(|row| row.t).eq(0..Setup::DEFAULT.steps));
        assert_eq!(episode.rows, default_episode(3).rows);
    }
}
