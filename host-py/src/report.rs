//! `Report`: what one detector or monitor step decided.

use pyo3::prelude::*;
use vla_corrector_core::{Event, Report, Score, State};

use crate::config::py_float;

/// What one step decided (docs/design.md section 3): the raw score `E_t` (`None` when undefined), the smoothed
/// score `e_t = alpha E_t + (1 - alpha) e_{t-1}` (`None` before any defined score), the thresholds
/// `T_on >= T_off`, the over-counter `c` after the step, the state (`"warmup"`, `"normal"`,
/// `"alert"`) and the event (`"none"`, `"interrupt"`, `"recovered"`); from a monitor also the norms
/// `|Z_t - Z_{t-k}|` and `|dZ_hat|` its score came from (what a motion floor is calibrated on).
#[pyclass(name = "Report", module = "vla_corrector._native", frozen)]
#[derive(Clone, Copy, Debug)]
pub struct PyReport {
    /// `E_t`, or `None` when the score is undefined.
    #[pyo3(get)]
    score: Option<f64>,
    /// `e_t`, or `None` before the first defined score.
    #[pyo3(get)]
    smoothed: Option<f64>,
    /// The trigger threshold `T_on`.
    #[pyo3(get)]
    t_on: f64,
    /// The release threshold `T_off <= T_on`.
    #[pyo3(get)]
    t_off: f64,
    /// The over-counter `c` after the step.
    #[pyo3(get)]
    counter: u32,
    /// `"warmup"`, `"normal"` or `"alert"`.
    #[pyo3(get)]
    state: &'static str,
    /// `"none"`, `"interrupt"` or `"recovered"`.
    #[pyo3(get)]
    event: &'static str,
    /// `|Z_t - Z_{t-k}|` (f64, over all `L * D` numbers); `None` before `t = k` and from a `Detector`.
    #[pyo3(get)]
    motion_norm: Option<f64>,
    /// `|dZ_hat|`, the prediction made at `t - k`; `None` before `t = k` and from a `Detector`.
    #[pyo3(get)]
    prediction_norm: Option<f64>,
}

impl From<Report> for PyReport {
    fn from(r: Report) -> Self {
        Self {
            score: match r.score {
                Score::Defined(v) => Some(v),
                Score::Undefined(_) => None,
            },
            smoothed: r.smoothed,
            t_on: r.t_on,
            t_off: r.t_off,
            counter: r.counter,
            state: match r.state {
                State::Warmup => "warmup",
                State::Normal => "normal",
                State::Alert => "alert",
            },
            event: match r.event {
                Event::None => "none",
                Event::Interrupt => "interrupt",
                Event::Recovered => "recovered",
            },
            motion_norm: r.norms.map(|n| n.motion),
            prediction_norm: r.norms.map(|n| n.prediction),
        }
    }
}

#[pymethods]
impl PyReport {
    /// `True` when this step fired an Interrupt: drop the rest of the chunk and replan (guided).
    #[getter]
    fn interrupt(&self) -> bool {
        self.event == "interrupt"
    }

    /// `Report(score=0.12, smoothed=0.12, t_on=0.31, t_off=0.25, counter=0, state='normal', event='none',
    /// motion_norm=0.8, prediction_norm=0.7)`.
    fn __repr__(&self) -> String {
        let opt = |v: Option<f64>| v.map_or_else(|| "None".to_owned(), py_float);
        format!(
            "Report(score={}, smoothed={}, t_on={}, t_off={}, counter={}, state='{}', event='{}', motion_norm={}, \
             prediction_norm={})",
            opt(self.score),
            opt(self.smoothed),
            py_float(self.t_on),
            py_float(self.t_off),
            self.counter,
            self.state,
            self.event,
            opt(self.motion_norm),
            opt(self.prediction_norm),
        )
    }
}
