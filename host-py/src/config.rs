//! `DetectorConfig`: every option of docs/design.md section 3, validated at construction.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use vla_corrector_core::{CounterRule, DetectorConfig, HardRetrigger, HistoryMode};

use crate::args;

/// The detector window capacity of every detector and monitor made from Python.
pub const CAPACITY: usize = 64;

/// The detector configuration (docs/design.md section 3); immutable once made.
///
/// Each defined score `E_t` is smoothed, `e_t = alpha E_t + (1 - alpha) e_{t-1}`, and compared against
/// `T_on = max(floor, M + lambda_on MAD)` and `T_off = min(T_on, max(floor, M + lambda_off MAD))`, with
/// `M` the median of the last `window` history values and `MAD = max(mad_min, mad_scale median|x - M|)`.
/// With `motion_floor = m` a monitor step whose `|Z_t - Z_{t-k}|` and `|dZ_hat|` are both `< m` has no
/// score (docs/design.md section 2).
#[pyclass(name = "DetectorConfig", module = "vla_corrector._native", frozen, from_py_object)]
#[derive(Clone, Copy, Debug)]
pub struct PyDetectorConfig {
    /// The validated core configuration.
    pub inner: DetectorConfig,
}

/// A count option from Python: non-negative and within `u32`, else a `ValueError` naming it.
fn count(option: &str, value: i64) -> PyResult<u32> {
    u32::try_from(value).map_err(|_| {
        let why = if value < 0 { "must not be negative" } else { "is out of range" };
        PyValueError::new_err(format!("{option} {why} (got {value})"))
    })
}

/// Checks `inner` against the capacity; the core's `ConfigError` message names the option.
fn validated(inner: DetectorConfig) -> PyResult<PyDetectorConfig> {
    inner.validate(CAPACITY).map_err(|e| PyValueError::new_err(format!("invalid detector configuration: {e}")))?;
    Ok(PyDetectorConfig { inner })
}

#[pymethods]
impl PyDetectorConfig {
    /// Builds a configuration from keywords; the defaults are the `paper` preset.
    ///
    /// `jump_trigger=None` (or `inf`) and `hard_retrigger=None` turn those rules off;
    /// `hard_retrigger=(margin, steps)` turns the hard rule on; `motion_floor=None` is no floor (a
    /// number: finite, `>= 0`; 0 cuts nothing). `counter_rule` is `"hysteresis"` or
    /// `"consecutive"`. Raises `ValueError` naming the option for any invalid value.
    #[new]
    #[pyo3(signature = (
        *,
        window = 15,
        lambda_on = 3.0,
        lambda_off = 2.0,
        mad_scale = 1.0,
        mad_min = 0.0,
        floor = 0.0,
        min_scores = 15,
        warmup_threshold = f64::INFINITY,
        ewma_alpha = 1.0,
        window_includes_current = true,
        clip_history_in_alert = false,
        counter_rule = "hysteresis",
        trigger_margin = 0.0,
        patience = 5,
        jump_trigger = None,
        reset_steps = 5,
        cooldown = 10,
        hard_retrigger = None,
        motion_floor = None,
    ))]
    #[allow(clippy::too_many_arguments, clippy::fn_params_excessive_bools)]
    fn new(
        #[pyo3(from_py_with = args::window)] window: i64,
        #[pyo3(from_py_with = args::lambda_on)] lambda_on: f64,
        #[pyo3(from_py_with = args::lambda_off)] lambda_off: f64,
        #[pyo3(from_py_with = args::mad_scale)] mad_scale: f64,
        #[pyo3(from_py_with = args::mad_min)] mad_min: f64,
        #[pyo3(from_py_with = args::floor)] floor: f64,
        #[pyo3(from_py_with = args::min_scores)] min_scores: i64,
        #[pyo3(from_py_with = args::warmup_threshold)] warmup_threshold: f64,
        #[pyo3(from_py_with = args::ewma_alpha)] ewma_alpha: f64,
        #[pyo3(from_py_with = args::window_includes_current)] window_includes_current: bool,
        #[pyo3(from_py_with = args::clip_history_in_alert)] clip_history_in_alert: bool,
        counter_rule: &str,
        #[pyo3(from_py_with = args::trigger_margin)] trigger_margin: f64,
        #[pyo3(from_py_with = args::patience)] patience: i64,
        #[pyo3(from_py_with = args::jump_trigger)] jump_trigger: Option<f64>,
        #[pyo3(from_py_with = args::reset_steps)] reset_steps: i64,
        #[pyo3(from_py_with = args::cooldown)] cooldown: i64,
        hard_retrigger: Option<(f64, i64)>,
        #[pyo3(from_py_with = args::motion_floor)] motion_floor: Option<f64>,
    ) -> PyResult<Self> {
        let history = match (window_includes_current, clip_history_in_alert) {
            (true, false) => HistoryMode::IncludesCurrent,
            (false, false) => HistoryMode::ExcludesCurrent,
            (false, true) => HistoryMode::ExcludesCurrentClipInAlert,
            (true, true) => {
                return Err(PyValueError::new_err(
                    "invalid detector configuration: clip_history_in_alert needs window_includes_current=False",
                ));
            }
        };
        let counter_rule = match counter_rule {
            "hysteresis" => CounterRule::Hysteresis,
            "consecutive" => CounterRule::Consecutive,
            other => {
                return Err(PyValueError::new_err(format!(
                    "counter_rule must be \"hysteresis\" or \"consecutive\" (got {other:?})"
                )));
            }
        };
        let hard_retrigger = match hard_retrigger {
            None => None,
            Some((margin, steps)) => Some(HardRetrigger { margin, steps: count("hard_retrigger.steps", steps)? }),
        };
        let window =
            usize::try_from(count("window", window)?).map_err(|_| PyValueError::new_err("window is out of range"))?;
        validated(DetectorConfig {
            window,
            lambda_on,
            lambda_off,
            mad_scale,
            mad_min,
            floor,
            min_scores: count("min_scores", min_scores)?,
            warmup_threshold,
            ewma_alpha,
            history,
            counter_rule,
            trigger_margin,
            patience: count("patience", patience)?,
            // +inf is "off", as in the golden traces.
            jump_trigger: jump_trigger.filter(|j| *j != f64::INFINITY),
            reset_steps: count("reset_steps", reset_steps)?,
            cooldown: count("cooldown", cooldown)?,
            hard_retrigger,
            motion_floor,
        })
    }

    /// The paper's preset (docs/design.md section 3, column `paper`).
    #[classmethod]
    fn paper(_cls: &Bound<'_, pyo3::types::PyType>) -> Self {
        Self { inner: DetectorConfig::paper() }
    }

    /// The preset of the authors' evaluation code (docs/design.md section 3, column `reference_eval`).
    #[classmethod]
    fn reference_eval(_cls: &Bound<'_, pyo3::types::PyType>) -> Self {
        Self { inner: DetectorConfig::reference_eval() }
    }

    /// `w`: history values the thresholds are computed from.
    #[getter]
    const fn window(&self) -> usize {
        self.inner.window
    }

    /// Multiplier of `T_on = max(floor, M + lambda_on MAD)`.
    #[getter]
    const fn lambda_on(&self) -> f64 {
        self.inner.lambda_on
    }

    /// Multiplier of `T_off = min(T_on, max(floor, M + lambda_off MAD))`.
    #[getter]
    const fn lambda_off(&self) -> f64 {
        self.inner.lambda_off
    }

    /// `MAD = max(mad_min, mad_scale median|x - M|)`.
    #[getter]
    const fn mad_scale(&self) -> f64 {
        self.inner.mad_scale
    }

    /// Lower bound of the MAD.
    #[getter]
    const fn mad_min(&self) -> f64 {
        self.inner.mad_min
    }

    /// Lower bound of both thresholds.
    #[getter]
    const fn floor(&self) -> f64 {
        self.inner.floor
    }

    /// Defined scores that must come before one can trigger (the warm-up).
    #[getter]
    const fn min_scores(&self) -> u32 {
        self.inner.min_scores
    }

    /// `T_on` and `T_off` reported during the warm-up.
    #[getter]
    const fn warmup_threshold(&self) -> f64 {
        self.inner.warmup_threshold
    }

    /// Smoothing `e_t = alpha E_t + (1 - alpha) e_{t-1}`; 1.0 = off.
    #[getter]
    const fn ewma_alpha(&self) -> f64 {
        self.inner.ewma_alpha
    }

    /// Whether `e_t` is in its own window.
    #[getter]
    const fn window_includes_current(&self) -> bool {
        self.inner.history.includes_current()
    }

    /// Whether `min(e_t, T_on)` is pushed while in Alert.
    #[getter]
    const fn clip_history_in_alert(&self) -> bool {
        self.inner.history.clips_in_alert()
    }

    /// `"hysteresis"` or `"consecutive"`.
    #[getter]
    const fn counter_rule(&self) -> &'static str {
        match self.inner.counter_rule {
            CounterRule::Hysteresis => "hysteresis",
            CounterRule::Consecutive => "consecutive",
        }
    }

    /// "Over" means `e > T_on + trigger_margin`.
    #[getter]
    const fn trigger_margin(&self) -> f64 {
        self.inner.trigger_margin
    }

    /// `p`: the over-count that triggers.
    #[getter]
    const fn patience(&self) -> u32 {
        self.inner.patience
    }

    /// Trigger at once when `|e_t - e_{t-1}| > jump_trigger` and `e > T_on`; `None` = off.
    #[getter]
    const fn jump_trigger(&self) -> Option<f64> {
        self.inner.jump_trigger
    }

    /// `r`: consecutive `e < T_off` that end an Alert.
    #[getter]
    const fn reset_steps(&self) -> u32 {
        self.inner.reset_steps
    }

    /// Defined steps after a trigger in which only the hard rule can trigger.
    #[getter]
    const fn cooldown(&self) -> u32 {
        self.inner.cooldown
    }

    /// `(margin, steps)` of the hard retrigger rule, or `None` when it is off.
    #[getter]
    fn hard_retrigger(&self) -> Option<(f64, u32)> {
        self.inner.hard_retrigger.map(|h| (h.margin, h.steps))
    }

    /// The motion floor `m` (a monitor step with both norms `< m` has no score), or `None` when off.
    #[getter]
    const fn motion_floor(&self) -> Option<f64> {
        self.inner.motion_floor
    }

    /// Two configurations are equal when every option is.
    fn __eq__(&self, other: &Self) -> bool {
        self.inner == other.inner
    }

    /// Every option, as keywords of the constructor.
    fn __repr__(&self) -> String {
        let c = &self.inner;
        let hard = self.hard_retrigger().map_or_else(|| "None".to_owned(), |(m, s)| format!("({m:?}, {s})"));
        let jump = c.jump_trigger.map_or_else(|| "None".to_owned(), |j| format!("{j:?}"));
        let motion_floor = c.motion_floor.map_or_else(|| "None".to_owned(), |m| format!("{m:?}"));
        format!(
            "DetectorConfig(window={}, lambda_on={:?}, lambda_off={:?}, mad_scale={:?}, mad_min={:?}, floor={:?}, \
             min_scores={}, warmup_threshold={}, ewma_alpha={:?}, window_includes_current={}, \
             clip_history_in_alert={}, counter_rule='{}', trigger_margin={:?}, patience={}, jump_trigger={jump}, \
             reset_steps={}, cooldown={}, hard_retrigger={hard}, motion_floor={motion_floor})",
            c.window,
            c.lambda_on,
            c.lambda_off,
            c.mad_scale,
            c.mad_min,
            c.floor,
            c.min_scores,
            py_float(c.warmup_threshold),
            c.ewma_alpha,
            py_bool(c.history.includes_current()),
            py_bool(c.history.clips_in_alert()),
            self.counter_rule(),
            c.trigger_margin,
            c.patience,
            c.reset_steps,
            c.cooldown,
        )
    }
}

/// A float as Python writes it (`inf` becomes `float('inf')`).
pub fn py_float(v: f64) -> String {
    if v.is_infinite() {
        if v > 0.0 { "float('inf')".to_owned() } else { "float('-inf')".to_owned() }
    } else if v.is_nan() {
        "float('nan')".to_owned()
    } else {
        format!("{v:?}")
    }
}

/// `True` / `False`.
const fn py_bool(b: bool) -> &'static str {
    if b { "True" } else { "False" }
}
