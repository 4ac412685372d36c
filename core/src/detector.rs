//! The event-triggered truncation state machine (docs/design.md section 3).

use core::fmt;

use crate::config::{ConfigError, CounterRule, DetectorConfig, MAX_MAGNITUDE};
use crate::score::{Norms, Score};
use crate::window::SortedWindow;

/// The detector's mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum State {
    /// Fewer than `min_scores` defined scores have been seen: no trigger is possible.
    Warmup,
    /// Execution is on track.
    Normal,
    /// An Interrupt fired and the score has not yet stayed under `T_off` for `reset_steps` steps.
    Alert,
}

/// What happened on a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    /// Nothing.
    None,
    /// The chunk is stale: drop the queue and replan (guided) now.
    Interrupt,
    /// The Alert ended: `reset_steps` consecutive scores were under `T_off`.
    Recovered,
}

/// Everything one step decided (docs/design.md section 3, "One step").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Report {
    /// The raw score `E_t`, or why it is undefined.
    pub score: Score,
    /// The smoothed score `e_t` (the last one on an undefined step); `None` before any defined score.
    pub smoothed: Option<f64>,
    /// Trigger threshold `T_on` (the last one on an undefined step; `warmup_threshold` in warm-up).
    pub t_on: f64,
    /// Release threshold `T_off <= T_on`.
    pub t_off: f64,
    /// The over-counter `c` after the step.
    pub counter: u32,
    /// The state after the step.
    pub state: State,
    /// The step's event.
    pub event: Event,
    /// `|Z_t - Z_{t-k}|` and `|dZ_hat|` of the score, as [`crate::Monitor::step`] computed them (the
    /// numbers a motion floor is calibrated on); `None` before `t = k` and from [`Detector::step`],
    /// which is given a score, not the latents.
    pub norms: Option<Norms>,
}

/// A defined score the detector cannot take; the detector is left unchanged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScoreError {
    /// The score is NaN or infinite.
    NotFinite(f64),
    /// `|score| > MAX_MAGNITUDE`.
    OutOfRange(f64),
}

impl fmt::Display for ScoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotFinite(v) => write!(f, "score {v} is not finite"),
            Self::OutOfRange(v) => write!(f, "score {v} exceeds the magnitude limit {MAX_MAGNITUDE:e}"),
        }
    }
}

impl core::error::Error for ScoreError {}

/// The median/MAD hysteresis detector with a history capacity of `W` values.
///
/// Each defined score `E_t` is smoothed (`e_t = alpha E_t + (1 - alpha) e_{t-1}`), compared against
/// `T_on = max(floor, M + lambda_on MAD)` and `T_off = min(T_on, max(floor, M + lambda_off MAD))`
/// from the median `M` and `MAD` of the last `window` history values, and counted towards `patience`;
/// see docs/design.md section 3 for the exact order of the eight sub-steps, which [`Detector::step`] follows.
///
/// Invariants: `T_off <= T_on` in every report; no Interrupt during the warm-up; inside the cooldown
/// only the hard rule triggers. The detector is `Copy` and holds no references: it can live anywhere.
#[derive(Clone, Copy, Debug)]
pub struct Detector<const W: usize> {
    config: DetectorConfig,
    history: SortedWindow<W>,
    /// Defined scores seen since the last reset (saturating).
    defined: u64,
    smoothed: Option<f64>,
    t_on: f64,
    t_off: f64,
    counter: u32,
    hard_counter: u32,
    safe: u32,
    cooldown_left: u32,
    state: State,
}

impl<const W: usize> Detector<W> {
    /// A fresh detector.
    ///
    /// # Errors
    /// The configuration breaks a rule of [`DetectorConfig::validate`] for capacity `W`.
    pub fn new(config: DetectorConfig) -> Result<Self, ConfigError> {
        config.validate(W)?;
        Ok(Self::fresh(config))
    }

    /// The state of a new detector (`config` already validated).
    fn fresh(config: DetectorConfig) -> Self {
        Self {
            config,
            history: SortedWindow::new(config.window),
            defined: 0,
            smoothed: None,
            t_on: config.warmup_threshold,
            t_off: config.warmup_threshold,
            counter: 0,
            hard_counter: 0,
            safe: 0,
            cooldown_left: 0,
            state: State::Warmup,
        }
    }

    /// The validated configuration.
    #[must_use]
    pub const fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// The current state.
    #[must_use]
    pub const fn state(&self) -> State {
        self.state
    }

    /// Back to the state of [`Detector::new`] with the same configuration (call at episode start).
    pub fn reset(&mut self) {
        *self = Self::fresh(self.config);
    }

    /// One control step. An undefined score changes nothing and reports the last thresholds.
    ///
    /// # Errors
    /// A defined score that is not finite or exceeds [`MAX_MAGNITUDE`]; the detector is unchanged.
    pub fn step(&mut self, score: Score) -> Result<Report, ScoreError> {
        let raw = match score {
            Score::Defined(raw) => raw,
            Score::Undefined(_) => return Ok(self.report(score, Event::None)),
        };
        if !raw.is_finite() {
            return Err(ScoreError::NotFinite(raw));
        }
        if raw.abs() > MAX_MAGNITUDE {
            return Err(ScoreError::OutOfRange(raw));
        }
        let cfg = self.config;

        // 1. Smoothing and jump.
        let (e, jump) = match self.smoothed {
            None => (raw, 0.0),
            Some(prev) => {
                let e = cfg.ewma_alpha * raw + (1.0 - cfg.ewma_alpha) * prev;
                (e, (e - prev).abs())
            }
        };
        self.smoothed = Some(e);
        let before = self.defined;
        self.defined = self.defined.saturating_add(1);

        // 2. Warm-up.
        if before < u64::from(cfg.min_scores) {
            self.history.push(e);
            self.t_on = cfg.warmup_threshold;
            self.t_off = cfg.warmup_threshold;
            self.state = State::Warmup;
            return Ok(self.report(score, Event::None));
        }
        if self.state == State::Warmup {
            self.state = State::Normal;
        }

        // 3. The current value in its own window.
        if cfg.history.includes_current() {
            self.history.push(e);
        }

        // 4. Thresholds. The window is never empty here (validation rules out the one case).
        if let Some((median, mad)) = self.history.median_and_mad() {
            let mad = cfg.mad_min.max(cfg.mad_scale * mad);
            self.t_on = cfg.floor.max(median + cfg.lambda_on * mad);
            self.t_off = self.t_on.min(cfg.floor.max(median + cfg.lambda_off * mad));
        }
        let (t_on, t_off) = (self.t_on, self.t_off);

        // 5. Counters.
        let over = e > t_on + cfg.trigger_margin;
        let under = e < t_off;
        let hard = cfg.hard_retrigger.is_some_and(|h| e > t_on + h.margin);
        let jumped = cfg.jump_trigger.is_some_and(|j| jump > j) && e > t_on;
        self.counter = if over {
            self.counter.saturating_add(1)
        } else if under || cfg.counter_rule == CounterRule::Consecutive {
            0
        } else {
            self.counter
        };
        self.hard_counter = if hard { self.hard_counter.saturating_add(1) } else { 0 };
        self.safe = if under { self.safe.saturating_add(1) } else { 0 };

        // 6. Recovery.
        let mut event = Event::None;
        if self.state == State::Alert && self.safe >= cfg.reset_steps {
            self.state = State::Normal;
            self.counter = 0;
            self.hard_counter = 0;
            event = Event::Recovered;
        }

        // 7. Trigger.
        let trigger = if self.cooldown_left > 0 {
            self.cooldown_left -= 1;
            cfg.hard_retrigger.is_some_and(|h| self.hard_counter >= h.steps)
        } else {
            self.counter >= cfg.patience || jumped
        };
        if trigger {
            event = Event::Interrupt;
            self.state = State::Alert;
            self.cooldown_left = cfg.cooldown;
            self.counter = 0;
            self.hard_counter = 0;
            self.safe = 0;
        }

        // 8. The current value after the step.
        if !cfg.history.includes_current() {
            let clip = cfg.history.clips_in_alert() && self.state == State::Alert;
            self.history.push(if clip { e.min(t_on) } else { e });
        }
        Ok(self.report(score, event))
    }

    fn report(&self, score: Score, event: Event) -> Report {
        Report {
            score,
            smoothed: self.smoothed,
            t_on: self.t_on,
            t_off: self.t_off,
            counter: self.counter,
            state: self.state,
            event,
            norms: None,
        }
    }
}
