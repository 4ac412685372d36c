//! Detector configuration (docs/design.md section 3) and its validation.

use core::fmt;

/// The largest magnitude accepted for any finite configuration number and for any score.
///
/// With every input bounded by `1e100`, every threshold the detector computes
/// (`M + lambda * MAD <= 1e100 + 1e100 * 2e100`) stays finite, so no step can overflow.
pub const MAX_MAGNITUDE: f64 = 1.0e100;

/// How the counter `c` behaves when a smoothed score is neither over `T_on` nor under `T_off`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CounterRule {
    /// `c` stays unchanged between `T_off` and `T_on`, and is reset only under `T_off`.
    Hysteresis,
    /// `c` is reset whenever the score is not over `T_on` (so only consecutive overs count).
    Consecutive,
}

/// When the smoothed score of a step enters the history its own thresholds are computed from.
///
/// The three variants are the three valid combinations of the options `window_includes_current` and
/// `clip_history_in_alert`; the fourth (clip while the current value is already in its own window)
/// is not representable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HistoryMode {
    /// `window_includes_current = true`: `e_t` is pushed before the thresholds are computed.
    IncludesCurrent,
    /// `window_includes_current = false`: `e_t` is pushed after the step.
    ExcludesCurrent,
    /// `window_includes_current = false`, `clip_history_in_alert = true`: after the step, push
    /// `min(e_t, T_on)` while the state is Alert and `e_t` otherwise.
    ExcludesCurrentClipInAlert,
}

impl HistoryMode {
    /// The option `window_includes_current` of docs/design.md section 3.
    #[must_use]
    pub const fn includes_current(self) -> bool {
        matches!(self, Self::IncludesCurrent)
    }

    /// The option `clip_history_in_alert` of docs/design.md section 3.
    #[must_use]
    pub const fn clips_in_alert(self) -> bool {
        matches!(self, Self::ExcludesCurrentClipInAlert)
    }
}

/// The hard retrigger rule: inside the cooldown, `steps` consecutive smoothed scores with
/// `e > T_on + margin` trigger an Interrupt.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HardRetrigger {
    /// Margin over `T_on`; finite, `0 <= margin <= MAX_MAGNITUDE`.
    pub margin: f64,
    /// Consecutive hard overs that trigger; at least 1.
    pub steps: u32,
}

/// Every option of the detector (docs/design.md section 3). Build one from a preset and adjust fields;
/// [`crate::Detector::new`] validates it ([`DetectorConfig::validate`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectorConfig {
    /// `w`: how many history values the thresholds are computed from; `1 ..= W` (the capacity).
    pub window: usize,
    /// Multiplier of the trigger threshold `T_on = max(floor, M + lambda_on * MAD)`.
    pub lambda_on: f64,
    /// Multiplier of the release threshold; `0 <= lambda_off <= lambda_on`.
    pub lambda_off: f64,
    /// `MAD = max(mad_min, mad_scale * median(|x - M|))` (1.4826 makes it a sigma).
    pub mad_scale: f64,
    /// Lower bound of the MAD.
    pub mad_min: f64,
    /// Lower bound of both thresholds.
    pub floor: f64,
    /// Defined scores that must come before one can trigger (the warm-up).
    pub min_scores: u32,
    /// `T_on` and `T_off` reported during the warm-up; `>= 0`, may be `+inf`.
    pub warmup_threshold: f64,
    /// Smoothing `e_t = alpha * E_t + (1 - alpha) * e_{t-1}`; `alpha` in `(0, 1]`, 1 = off.
    pub ewma_alpha: f64,
    /// When `e_t` enters the history.
    pub history: HistoryMode,
    /// Counter behaviour between the thresholds.
    pub counter_rule: CounterRule,
    /// "Over" means `e > T_on + trigger_margin`.
    pub trigger_margin: f64,
    /// `p`: the over-count that triggers; at least 1.
    pub patience: u32,
    /// Trigger at once when `|e_t - e_{t-1}| > jump` and `e > T_on`; `None` = off.
    pub jump_trigger: Option<f64>,
    /// `r`: consecutive `e < T_off` that end an Alert; at least 1.
    pub reset_steps: u32,
    /// Defined steps after a trigger in which only the hard rule can trigger.
    pub cooldown: u32,
    /// The hard retrigger rule inside the cooldown; `None` = off.
    pub hard_retrigger: Option<HardRetrigger>,
    /// The motion floor `m`: a step whose motion `|Z_t - Z_{t-k}|` and prediction `|dZ_hat|` are both
    /// `< m` has no score ([`crate::Undefined::Still`]); `None` = off, and `Some(0.0)` cuts nothing.
    /// Finite, `0 <= m <= MAX_MAGNITUDE`. The [`crate::Monitor`] applies it where it computes the
    /// norms; a [`crate::Detector`] fed scores directly has no norms to apply it to.
    pub motion_floor: Option<f64>,
}

impl DetectorConfig {
    /// The paper's preset (docs/design.md section 3, column `paper`).
    #[must_use]
    pub const fn paper() -> Self {
        Self {
            window: 15,
            lambda_on: 3.0,
            lambda_off: 2.0,
            mad_scale: 1.0,
            mad_min: 0.0,
            floor: 0.0,
            min_scores: 15,
            warmup_threshold: f64::INFINITY,
            ewma_alpha: 1.0,
            history: HistoryMode::IncludesCurrent,
            counter_rule: CounterRule::Hysteresis,
            trigger_margin: 0.0,
            patience: 5,
            jump_trigger: None,
            reset_steps: 5,
            cooldown: 10,
            hard_retrigger: None,
            motion_floor: None,
        }
    }

    /// The preset of the authors' evaluation code (docs/design.md section 3, column `reference_eval`).
    #[must_use]
    pub const fn reference_eval() -> Self {
        Self {
            window: 15,
            lambda_on: 3.0,
            lambda_off: 2.0,
            mad_scale: 1.0,
            mad_min: 1e-6,
            floor: 0.25,
            min_scores: 15,
            warmup_threshold: 10.0,
            ewma_alpha: 0.35,
            history: HistoryMode::ExcludesCurrentClipInAlert,
            counter_rule: CounterRule::Consecutive,
            trigger_margin: 0.02,
            patience: 5,
            jump_trigger: Some(0.06),
            reset_steps: 5,
            cooldown: 10,
            hard_retrigger: Some(HardRetrigger { margin: 0.08, steps: 3 }),
            motion_floor: None,
        }
    }

    /// Checks every rule of docs/design.md section 3 for a detector whose window capacity is `capacity`.
    ///
    /// # Errors
    /// The first rule broken, naming the option.
    pub fn validate(&self, capacity: usize) -> Result<(), ConfigError> {
        if self.window == 0 {
            return Err(ConfigError::ZeroCount("window"));
        }
        if self.window > capacity {
            return Err(ConfigError::WindowOverCapacity { window: self.window, capacity });
        }
        bounded("lambda_on", self.lambda_on)?;
        bounded("lambda_off", self.lambda_off)?;
        bounded("mad_scale", self.mad_scale)?;
        bounded("mad_min", self.mad_min)?;
        bounded("floor", self.floor)?;
        bounded("trigger_margin", self.trigger_margin)?;
        if self.warmup_threshold.is_nan() || self.warmup_threshold < 0.0 {
            return Err(ConfigError::OutOfRange("warmup_threshold"));
        }
        if self.lambda_off > self.lambda_on {
            return Err(ConfigError::LambdaOrder);
        }
        if !(self.ewma_alpha > 0.0 && self.ewma_alpha <= 1.0) {
            return Err(ConfigError::OutOfRange("ewma_alpha"));
        }
        if self.patience == 0 {
            return Err(ConfigError::ZeroCount("patience"));
        }
        if self.reset_steps == 0 {
            return Err(ConfigError::ZeroCount("reset_steps"));
        }
        if let Some(jump) = self.jump_trigger {
            bounded("jump_trigger", jump)?;
        }
        if let Some(hard) = self.hard_retrigger {
            bounded("hard_retrigger.margin", hard.margin)?;
            if hard.steps == 0 {
                return Err(ConfigError::ZeroCount("hard_retrigger.steps"));
            }
        }
        if let Some(floor) = self.motion_floor {
            bounded("motion_floor", floor)?;
        }
        if self.min_scores == 0 && !self.history.includes_current() {
            return Err(ConfigError::EmptyWindow);
        }
        Ok(())
    }
}

/// `value` must be finite, non-negative and at most [`MAX_MAGNITUDE`].
fn bounded(field: &'static str, value: f64) -> Result<(), ConfigError> {
    if !value.is_finite() {
        Err(ConfigError::NotFinite(field))
    } else if value < 0.0 {
        Err(ConfigError::Negative(field))
    } else if value > MAX_MAGNITUDE {
        Err(ConfigError::OutOfRange(field))
    } else {
        Ok(())
    }
}

/// Why a [`DetectorConfig`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// `window` is larger than the detector's compile-time capacity `W`.
    WindowOverCapacity {
        /// The configured window.
        window: usize,
        /// The capacity `W`.
        capacity: usize,
    },
    /// A count that must be at least 1 is 0.
    ZeroCount(&'static str),
    /// A number that must be finite is NaN or infinite.
    NotFinite(&'static str),
    /// A number that must be non-negative is negative.
    Negative(&'static str),
    /// A number is outside its range (`ewma_alpha` in `(0, 1]`, magnitudes up to [`MAX_MAGNITUDE`],
    /// `warmup_threshold >= 0`).
    OutOfRange(&'static str),
    /// `lambda_off > lambda_on`.
    LambdaOrder,
    /// `min_scores = 0` with the current value outside its window: the first window would be empty.
    EmptyWindow,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::WindowOverCapacity { window, capacity } => {
                write!(f, "window {window} exceeds the detector capacity {capacity}")
            }
            Self::ZeroCount(field) => write!(f, "{field} must be at least 1"),
            Self::NotFinite(field) => write!(f, "{field} must be finite"),
            Self::Negative(field) => write!(f, "{field} must not be negative"),
            Self::OutOfRange(field) => write!(f, "{field} is out of range"),
            Self::LambdaOrder => f.write_str("lambda_off must not exceed lambda_on"),
            Self::EmptyWindow => {
                f.write_str("min_scores 0 needs the current value in its own window (the first window would be empty)")
            }
        }
    }
}

impl core::error::Error for ConfigError {}
