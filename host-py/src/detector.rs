//! `Detector` and `deviation_score`.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use vla_corrector_core::{Detector, Score, Undefined};

use crate::args;
use crate::arrays::{Axis, borrow_f32, non_finite, shape_str};
use crate::config::{CAPACITY, PyDetectorConfig};
use crate::report::PyReport;

/// The median/MAD hysteresis detector of docs/design.md section 3 (window capacity 64).
///
/// `step(E_t)` smooths the score (`e_t = alpha E_t + (1 - alpha) e_{t-1}`), computes
/// `T_on = max(floor, M + lambda_on MAD)` and `T_off = min(T_on, max(floor, M + lambda_off MAD))` from
/// the last `window` history values, counts `e_t > T_on + trigger_margin` towards `patience` and
/// reports an Interrupt; `step(None)` is an undefined score and changes nothing.
#[pyclass(name = "Detector", module = "vla_corrector._native")]
#[derive(Clone, Copy, Debug)]
pub struct PyDetector {
    /// The core detector.
    inner: Detector<CAPACITY>,
}

#[pymethods]
impl PyDetector {
    /// A fresh detector for `config` (a validated `DetectorConfig`).
    #[new]
    fn new(config: &PyDetectorConfig) -> PyResult<Self> {
        let inner = Detector::new(config.inner).map_err(|e| PyValueError::new_err(format!("{e}")))?;
        Ok(Self { inner })
    }

    /// One step with the raw score `E_t`, or `None` for an undefined score.
    ///
    /// A NaN, infinite or out-of-range score raises `ValueError` and leaves the detector unchanged.
    #[pyo3(signature = (score, /))]
    fn step(&mut self, #[pyo3(from_py_with = args::score)] score: Option<f64>) -> PyResult<PyReport> {
        let score = score.map_or(Score::Undefined(Undefined::External), Score::Defined);
        let report = self.inner.step(score).map_err(|e| PyValueError::new_err(format!("score: {e}")))?;
        Ok(report.into())
    }

    /// Episode start: a fresh detector with the same configuration.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// The configuration.
    #[getter]
    const fn config(&self) -> PyDetectorConfig {
        PyDetectorConfig { inner: *self.inner.config() }
    }
}

/// `E = 1 - dot(u, v) / (|u| |v|)` with `u = current - lagged` and `v = predicted`, over all numbers
/// flattened, accumulated in f64 (docs/design.md section 2). `None` when `|u| |v|` is 0 (the score is
/// undefined); a NaN or infinity in any input is a `ValueError` naming the input and the index.
///
/// The three arrays are float32, C-contiguous and of one shape (any number of dimensions); they are
/// read in place.
#[pyfunction]
pub fn deviation_score(
    current: &Bound<'_, PyAny>,
    lagged: &Bound<'_, PyAny>,
    predicted: &Bound<'_, PyAny>,
) -> PyResult<Option<f64>> {
    let shape = current.getattr("shape").and_then(|s| s.extract::<Vec<usize>>()).unwrap_or_default();
    let axes: Vec<Axis> = shape.iter().map(|&n| Axis::fixed("", n)).collect();
    // Not an array (or a 0-d one): `borrow_f32` reports it against "an array of any length".
    let axes = if axes.is_empty() { vec![Axis::any("N")] } else { axes };
    let current = borrow_f32(current, "current", &axes)?;
    let lagged = borrow_f32(lagged, "lagged", &axes)?;
    let predicted = borrow_f32(predicted, "predicted", &axes)?;
    let slices = (current.as_slice(), lagged.as_slice(), predicted.as_slice());
    let (Ok(c), Ok(l), Ok(p)) = slices else {
        return Err(PyValueError::new_err(format!("arrays of shape {} must be C-contiguous", shape_str(&shape))));
    };
    for (name, values) in [("current", c), ("lagged", l), ("predicted", p)] {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(non_finite(name, i, values.get(i).copied(), &shape));
        }
    }
    let score = vla_corrector_core::deviation_score(c, l, p).map_err(|e| PyValueError::new_err(format!("{e}")))?;
    Ok(score.value())
}
