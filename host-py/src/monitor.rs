//! `Monitor`: the Latent-space Vision Monitor over a `Corrector` or any Python callable.

use numpy::{PyArray1, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vla_corrector_core::corrector::{CorrectorError, CorrectorPredictor};
use vla_corrector_core::{LagDims, Monitor, MonitorError, Predictor, StepError};

use crate::args;
use crate::arrays::{Axis, borrow_f32, latent_axes, non_finite, shape_str};
use crate::config::{CAPACITY, PyDetectorConfig};
use crate::corrector::{PyCorrector, SharedWeights, corrector_err};
use crate::report::PyReport;

/// The monitor's dynamics model: the corrector MLP, or a Python callable `(z, a) -> dZ_hat`.
#[derive(Debug)]
enum HostPredictor {
    /// The corrector with its own workspace.
    Corrector(CorrectorPredictor<SharedWeights, Vec<f32>>),
    /// A Python callable taking `z` `(L, D)` and `a` `(A,)` (float32 copies) and returning `(L, D)` float32.
    Callable {
        /// The callable.
        func: Py<PyAny>,
        /// `(L, D)`.
        shape: [usize; 2],
    },
}

/// Why a prediction failed.
#[derive(Debug)]
enum PredictError {
    /// The corrector refused.
    Corrector(CorrectorError),
    /// The callable raised, or returned something other than float32 `(L, D)`.
    Python(PyErr),
}

impl Predictor for HostPredictor {
    type Error = PredictError;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), PredictError> {
        match self {
            Self::Corrector(p) => p.predict(z, a, out).map_err(PredictError::Corrector),
            // Called with the GIL released (see `PyMonitor::step`): take it back for the call.
            Self::Callable { func, shape } => {
                Python::attach(|py| call_predictor(py, func, *shape, z, a, out)).map_err(PredictError::Python)
            }
        }
    }
}

/// Calls `func(z, a)` and copies its `(L, D)` float32 result into `out` (any memory layout).
fn call_predictor(
    py: Python<'_>,
    func: &Py<PyAny>,
    shape: [usize; 2],
    z: &[f32],
    a: &[f32],
    out: &mut [f32],
) -> PyResult<()> {
    let z = PyArray1::from_slice(py, z).reshape(shape)?;
    let a = PyArray1::from_slice(py, a);
    let result = func.bind(py).call1((z, a))?;
    let want = shape_str(&shape);
    let array = result.cast::<PyUntypedArray>().map_err(|_| {
        let given = result.get_type().name().map_or_else(|_| "?".to_owned(), |n| n.to_string());
        PyTypeError::new_err(format!(
            "predictor: expected it to return a numpy float32 array of shape {want}, got {given}"
        ))
    })?;
    let dtype = array.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        return Err(PyTypeError::new_err(format!(
            "predictor: expected it to return a numpy float32 array of shape {want}, got dtype {dtype}"
        )));
    }
    if array.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "predictor: expected it to return shape {want}, got shape {}",
            shape_str(array.shape())
        )));
    }
    let typed = array.cast::<PyArrayDyn<f32>>().map_err(|e| PyTypeError::new_err(format!("predictor: {e}")))?;
    let view = typed.try_readonly().map_err(|e| PyValueError::new_err(format!("predictor: {e}")))?;
    out.iter_mut().zip(view.as_array().iter()).for_each(|(o, v)| *o = *v);
    Ok(())
}

/// The Latent-space Vision Monitor (docs/design.md sections 1, 2 and 4): one `step(z, a)` per control step.
///
/// At step `t` it scores `E_t = 1 - cos(dZ_hat, Z_t - Z_{t-k})` over all `L * D` numbers, with
/// `dZ_hat` the prediction made at `t - k` (undefined for `t < k`), runs the detector on it, and asks
/// the predictor for `dZ_hat_{t+k} = M(Z_t, a_t)`. The predictor is a `Corrector`, or any callable
/// `predictor(z, a) -> dZ_hat` taking float32 `z` of shape `(L, D)` and `a` of shape `(A,)` and
/// returning float32 of shape `(L, D)` (a NaN in it makes the score `k` steps later undefined).
///
/// `z` is float32 C-contiguous of shape `(L, D)` (or flat, `(L*D,)`), `a` of shape `(A,)`; both are copied once per step, so
/// that the GIL can be released while the monitor runs. A wrong
/// dtype, shape or layout, a NaN or infinity, or a failing predictor raises and leaves the monitor
/// exactly as it was.
#[pyclass(name = "Monitor", module = "vla_corrector._native")]
#[derive(Debug)]
pub struct PyMonitor {
    /// The core monitor over owned storage.
    inner: Monitor<HostPredictor, Vec<f32>, CAPACITY>,
}

#[pymethods]
impl PyMonitor {
    /// A monitor with prediction interval `k`, latents of `tokens x dim`, actions of `action` values,
    /// the detector `config` and the `predictor` (a `Corrector` or a callable).
    #[new]
    fn new(
        #[pyo3(from_py_with = args::k)] k: usize,
        #[pyo3(from_py_with = args::tokens)] tokens: usize,
        #[pyo3(from_py_with = args::dim)] dim: usize,
        #[pyo3(from_py_with = args::action)] action: usize,
        config: &PyDetectorConfig,
        predictor: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let dims = LagDims::new(k, tokens, dim, action).map_err(|e| PyValueError::new_err(format!("{e}")))?;
        let predictor = if let Ok(c) = predictor.cast::<PyCorrector>() {
            let corrector = c.get().inner.clone();
            let cfg = *corrector.config();
            if (cfg.token_dim(), cfg.action_dim()) != (dim, action) {
                return Err(PyValueError::new_err(format!(
                    "predictor: the corrector has token_dim {} and action_dim {}, the monitor dim {dim} and action {action}",
                    cfg.token_dim(),
                    cfg.action_dim()
                )));
            }
            let len = corrector
                .workspace_len(tokens)
                .ok_or_else(|| PyValueError::new_err("tokens: the corrector workspace would overflow"))?;
            HostPredictor::Corrector(CorrectorPredictor::new(corrector, vec![0.0; len]))
        } else if predictor.is_callable() {
            HostPredictor::Callable { func: predictor.clone().unbind(), shape: [tokens, dim] }
        } else {
            return Err(PyTypeError::new_err("predictor: expected a Corrector or a callable (z, a) -> dZ_hat"));
        };
        let storage = vec![0.0; dims.monitor_storage_len()];
        let inner = Monitor::new(dims, config.inner, predictor, storage).map_err(|e| match e {
            MonitorError::Config(e) => PyValueError::new_err(format!("invalid detector configuration: {e}")),
            MonitorError::Storage(e) => PyValueError::new_err(format!("{e}")),
        })?;
        Ok(Self { inner })
    }

    /// One control step with the latent `z` (`Z_t`, shape `(L, D)` or flat `(L*D,)`) and the executed
    /// action `a` (`a_t`, shape `(A,)`). Both are copied once and the GIL is released while the monitor runs.
    fn step(&mut self, py: Python<'_>, z: &Bound<'_, PyAny>, a: &Bound<'_, PyAny>) -> PyResult<PyReport> {
        let dims = self.inner.dims();
        let z_shape = [dims.tokens(), dims.dim()];
        let z = borrow_f32(z, "z", &latent_axes(z, Some(z_shape[0]), z_shape[1]))?;
        let given_shape = z.shape().to_vec();
        let a = borrow_f32(a, "a", &[Axis::fixed("A", dims.action())])?;
        // Copied before the GIL is released: another Python thread could write the arrays meanwhile.
        let (zs, as_) = (z.as_slice()?.to_vec(), a.as_slice()?.to_vec());
        let monitor = &mut self.inner;
        let result = py.detach(|| monitor.step(&zs, &as_));
        result.map(PyReport::from).map_err(|e| match e {
            StepError::NonFiniteLatent { index } => non_finite("z", index, zs.get(index).copied(), &given_shape),
            StepError::NonFiniteAction { index } => non_finite("a", index, as_.get(index).copied(), &[dims.action()]),
            StepError::Predictor(PredictError::Python(e)) => e,
            StepError::Predictor(PredictError::Corrector(e)) => corrector_err(e, &z_shape, dims.action()),
            other => PyValueError::new_err(format!("monitor: {other:?}")),
        })
    }

    /// After a step that fired an Interrupt at `t`: the OGG payload as float32 arrays of shape `(L, D)`,
    /// `{"latent": Z_t, "expected": dZ_exp, "deviation": dZ_dev = Z_t - Z_{t-k}, "target": dZ_exp -
    /// dZ_dev}` (copies); `None` after any other step.
    fn guidance<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(g) = self.inner.guidance() else { return Ok(None) };
        let dims = self.inner.dims();
        let shape = [dims.tokens(), dims.dim()];
        let dict = PyDict::new(py);
        for (key, values) in
            [("latent", g.latent), ("expected", g.expected), ("deviation", g.deviation), ("target", g.target)]
        {
            dict.set_item(key, PyArray1::from_slice(py, values).reshape(shape)?)?;
        }
        Ok(Some(dict))
    }

    /// Episode start: no steps, a fresh detector, no guidance.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Successful steps since the last reset: the index `t` of the next step.
    #[getter]
    const fn steps(&self) -> u64 {
        self.inner.steps()
    }

    /// `k`, the prediction interval.
    #[getter]
    const fn k(&self) -> usize {
        self.inner.dims().k()
    }

    /// `L`, the latent tokens.
    #[getter]
    const fn tokens(&self) -> usize {
        self.inner.dims().tokens()
    }

    /// `D`, the dimension of a token.
    #[getter]
    const fn dim(&self) -> usize {
        self.inner.dims().dim()
    }

    /// `A`, the action values the monitor takes.
    #[getter]
    const fn action(&self) -> usize {
        self.inner.dims().action()
    }

    /// The detector configuration.
    #[getter]
    const fn config(&self) -> PyDetectorConfig {
        PyDetectorConfig { inner: *self.inner.detector().config() }
    }
}
