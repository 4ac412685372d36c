//! `Corrector`: the corrector MLP `M(Z, a) = dZ_hat` loaded from disk, its forward pass and the OGG
//! loss with its input gradient.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyImportError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::pybacked::PyBackedBytes;
use pyo3::types::{PyDict, PyType};
use vla_corrector_core::corrector::{
    Corrector, CorrectorConfig, CorrectorError, CorrectorWeights, LoadError, LoadedCorrector, WeightSource,
    WeightsError, parse_config,
};
use vla_corrector_core::kernels::{Blocked, KernelChoice, SimdLevel};

use crate::arrays::{Axis, borrow_f32, latent_axes, non_finite, same_latent_shape};
use crate::session::PyGuidedSession;

/// Loaded weights shared by a Python `Corrector` and every `Monitor` it predicts for.
#[derive(Clone, Debug)]
pub struct SharedWeights(Arc<LoadedCorrector>);

impl WeightSource for SharedWeights {
    fn config(&self) -> &CorrectorConfig {
        self.0.config()
    }

    fn weights(&self) -> Result<CorrectorWeights<'_>, WeightsError> {
        self.0.weights()
    }
}

/// The corrector MLP of docs/design.md section 5, applied to each of the `L` tokens of `Z` with the action `a`
/// broadcast: `dZ_hat = M(Z, a)`, the latent change `k` steps ahead.
///
/// `loss_and_grad` is the Online Gradient Guidance objective `loss = 1 - cos(flat(M(Z, a)),
/// flat(target))` (each norm clamped at 1e-8) and `dloss/da` (summed over tokens). Arrays are float32,
/// C-contiguous: `z` and `target` of shape `(L, D)`, `a` of shape `(A,)`. The GIL is released while
/// the corrector runs. `z` may also be flat, `(L*D,)`; outputs then have the shape of `z`.
#[pyclass(name = "Corrector", module = "vla_corrector._native", frozen, from_py_object)]
#[derive(Clone, Debug)]
pub struct PyCorrector {
    /// The corrector over the shared weights, on the default kernel.
    pub inner: Corrector<SharedWeights>,
    /// A workspace kept between calls (grown to the largest `L` seen). A call that finds it in use
    /// by another thread allocates its own.
    workspace: Arc<Mutex<Vec<f32>>>,
}

/// A corrector error as a Python exception; `NonFinite` names the Python argument and its index.
/// `z_shape` is the shape of `z` (and `target`), `a_len` the length of `a`.
pub fn corrector_err(e: CorrectorError, z_shape: &[usize], a_len: usize) -> PyErr {
    match e {
        CorrectorError::NonFinite { what, index } => {
            let name = match what {
                "latent" => "z",
                "action" => "a",
                other => other,
            };
            if name == "a" { non_finite(name, index, None, &[a_len]) } else { non_finite(name, index, None, z_shape) }
        }
        other => PyValueError::new_err(format!("corrector: {other}")),
    }
}

impl PyCorrector {
    /// The expected shape of `a`.
    fn action_axes(&self) -> [Axis; 1] {
        [Axis::fixed("A", self.inner.config().action_dim())]
    }

    /// Checks `z` (`(L, D)` or `(L*D,)`) and copies it, with its shape and `L`: the copy is what the
    /// corrector reads once the GIL is released (another Python thread could write `z` meanwhile).
    fn latent(&self, z: &Bound<'_, PyAny>) -> PyResult<(Vec<f32>, Vec<usize>, usize)> {
        let d = self.inner.config().token_dim();
        let view = borrow_f32(z, "z", &latent_axes(z, None, d))?;
        let shape = view.shape().to_vec();
        let data = view.as_slice()?.to_vec();
        let tokens = data.len() / d;
        Ok((data, shape, tokens))
    }

    /// Runs `f` with a workspace for `tokens` tokens: the cached one when no other thread holds it.
    fn with_workspace<T>(&self, tokens: usize, f: impl FnOnce(&mut [f32]) -> T) -> PyResult<T> {
        let len = self
            .inner
            .workspace_len(tokens)
            .ok_or_else(|| PyValueError::new_err(format!("z: {tokens} tokens need a workspace larger than memory")))?;
        if let Ok(mut cached) = self.workspace.try_lock() {
            if cached.len() < len {
                cached.resize(len, 0.0);
            }
            return Ok(f(&mut cached[..len]));
        }
        Ok(f(&mut vec![0.0; len]))
    }
}

/// `(model.safetensors bytes, config.json text)` of the checkpoint `path`, by the package's converter.
fn convert_pt(
    py: Python<'_>,
    path: &Path,
    k_step: Option<usize>,
    unsafe_full_load: bool,
) -> PyResult<(PyBackedBytes, String)> {
    let convert = py.import("vla_corrector.convert").map_err(|e| {
        if e.is_instance_of::<PyImportError>(py) {
            PyImportError::new_err(format!(
                "{}: loading a .pt checkpoint needs torch (`python -m pip install torch` in this package's \
                 virtual environment), or convert it once with \
                 `vlac convert` where torch is installed: {e}",
                path.display()
            ))
        } else {
            e
        }
    })?;
    let overrides = PyDict::new(py);
    overrides.set_item("k_step", k_step)?;
    let (bytes, config): (PyBackedBytes, String) =
        convert.call_method1("to_safetensors", (path, overrides, unsafe_full_load))?.extract()?;
    Ok((bytes, config))
}

impl PyCorrector {
    /// A corrector over `loaded` on `kernel`, with an empty workspace cache.
    pub fn from_loaded(loaded: LoadedCorrector, kernel: Blocked) -> Self {
        Self { inner: Corrector::with_kernel(SharedWeights(Arc::new(loaded)), kernel), workspace: Arc::default() }
    }
}

/// The names of the kernel paths, as `Corrector.load(kernel=...)` takes them.
const KERNELS: [(&str, KernelChoice); 5] = [
    ("auto", KernelChoice::Auto),
    ("avx512", KernelChoice::Avx512),
    ("avx2", KernelChoice::Avx2),
    ("neon", KernelChoice::Neon),
    ("portable", KernelChoice::Portable),
];

/// The kernel named `name` (one of [`KERNELS`]), if this CPU runs it.
fn kernel_named(name: &str) -> PyResult<Blocked> {
    let choice = KERNELS.iter().find(|(n, _)| *n == name).map(|(_, c)| *c).ok_or_else(|| {
        let names: Vec<&str> = KERNELS.iter().map(|(n, _)| *n).collect();
        PyValueError::new_err(format!("kernel {name:?}: expected one of {}", names.join(", ")))
    })?;
    Blocked::with_choice(choice).map_err(|e| PyValueError::new_err(format!("kernel {name:?}: {e}")))
}

/// The name of a [`SimdLevel`] as [`KERNELS`] spells it.
const fn level_name(level: SimdLevel) -> &'static str {
    match level {
        SimdLevel::Avx512 => "avx512",
        SimdLevel::Avx2 => "avx2",
        SimdLevel::Neon => "neon",
        SimdLevel::Portable => "portable",
    }
}

#[pymethods]
impl PyCorrector {
    /// Loads a corrector: a folder with `model.safetensors` and `config.json` (the format of
    /// `fixtures/CORRECTOR_GOLDEN.md`), or the authors' checkpoint `best_*.pt`, converted in memory by
    /// `vla_corrector.convert` (needs torch; `k_step` supplies or overrides its `k_step`,
    /// `unsafe_full_load` allows pickled objects from a trusted file). Raises `OSError` for an
    /// unreadable file, `ValueError` for invalid contents (naming the key or tensor), `ImportError`
    /// for a `.pt` without torch.
    ///
    /// `kernel` picks the matrix-product path: `"auto"` (the fastest this CPU runs), or `"avx512"`,
    /// `"avx2"`, `"portable"` to force one (a `ValueError` if the CPU lacks it). Every path computes
    /// in exact fp32.
    #[classmethod]
    #[pyo3(signature = (path, *, k_step = None, unsafe_full_load = false, kernel = "auto"))]
    fn load(
        _cls: &Bound<'_, PyType>,
        py: Python<'_>,
        path: PathBuf,
        k_step: Option<usize>,
        unsafe_full_load: bool,
        kernel: &str,
    ) -> PyResult<Self> {
        let kernel = kernel_named(kernel)?;
        let io_or_value = |e: LoadError| match e {
            LoadError::Io { .. } => PyOSError::new_err(e.to_string()),
            other => PyValueError::new_err(other.to_string()),
        };
        if path.is_file() && path.extension().is_some_and(|x| x == "pt" || x == "pth") {
            let (bytes, config) = convert_pt(py, &path, k_step, unsafe_full_load)?;
            let config = parse_config(&config).map_err(io_or_value)?;
            let loaded = py.detach(|| LoadedCorrector::from_bytes(config, &bytes)).map_err(io_or_value)?;
            return Ok(Self::from_loaded(loaded, kernel));
        }
        if k_step.is_some() || unsafe_full_load {
            return Err(PyValueError::new_err(
                "k_step / unsafe_full_load apply to a .pt checkpoint only; a folder's config.json has its k_step",
            ));
        }
        let loaded = py.detach(move || LoadedCorrector::from_dir(path)).map_err(io_or_value)?;
        Ok(Self::from_loaded(loaded, kernel))
    }

    /// `D`, the token dimension.
    #[getter]
    fn token_dim(&self) -> usize {
        self.inner.config().token_dim()
    }

    /// `A`, the action dimension.
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.config().action_dim()
    }

    /// `Ea`, the action embedding dimension.
    #[getter]
    fn action_embed_dim(&self) -> usize {
        self.inner.config().action_embed_dim()
    }

    /// The block widths `W_i`.
    #[getter]
    fn widths(&self) -> Vec<usize> {
        self.inner.config().widths().to_vec()
    }

    /// `k`, the prediction interval the corrector was trained for.
    #[getter]
    fn k_step(&self) -> usize {
        self.inner.config().k_step()
    }

    /// The kernel path this corrector runs: `"avx512"`, `"avx2"`, `"neon"` or `"portable"`.
    #[getter]
    fn kernel(&self) -> &'static str {
        level_name(self.inner.kernel().path())
    }

    /// `dZ_hat = M(z, a)`: float32 of the shape of `z` (`(L, D)`, or `(L*D,)` flat) for `a` of shape
    /// `(A,)`.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        z: &Bound<'py, PyAny>,
        a: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (zs, shape, tokens) = self.latent(z)?;
        let as_ = borrow_f32(a, "a", &self.action_axes())?.as_slice()?.to_vec();
        let mut out = vec![0.0f32; zs.len()];
        py.detach(|| self.with_workspace(tokens, |ws| self.inner.forward(&zs, &as_, &mut out, ws)))?
            .map_err(|e| corrector_err(e, &shape, as_.len()))?;
        Ok(PyArray1::from_vec(py, out).reshape(shape)?.into_any())
    }

    /// `(loss, grad_a)`: `loss = 1 - cos(flat(M(z, a)), flat(target))` (norms clamped at 1e-8) and
    /// `grad_a = dloss/da`, float32 of shape `(A,)` (`a` is broadcast to every token, so the per-token
    /// gradients are summed). `target` (`dZ_corr = dZ_exp - dZ_dev`) has the shape of `z`.
    fn loss_and_grad<'py>(
        &self,
        py: Python<'py>,
        z: &Bound<'py, PyAny>,
        a: &Bound<'py, PyAny>,
        target: &Bound<'py, PyAny>,
    ) -> PyResult<(f32, Bound<'py, PyArray1<f32>>)> {
        let (zs, shape, tokens) = self.latent(z)?;
        let as_ = borrow_f32(a, "a", &self.action_axes())?.as_slice()?.to_vec();
        let ts = borrow_f32(target, "target", &same_latent_shape(&shape))?.as_slice()?.to_vec();
        let mut grad = vec![0.0f32; as_.len()];
        let loss = py
            .detach(|| self.with_workspace(tokens, |ws| self.inner.loss_and_grad(&zs, &as_, &ts, &mut grad, ws)))?
            .map_err(|e| corrector_err(e, &shape, as_.len()))?;
        Ok((loss, PyArray1::from_vec(py, grad)))
    }

    /// A guided call's session: `z` (`Z_t`) and `target` (`dZ_corr`) of one shape, the action-free
    /// half of `in_proj` computed once here, then one update per denoising step
    /// (`GuidedSession.guide_velocity` / `guide_x0`) without recomputing it.
    fn session(&self, py: Python<'_>, z: &Bound<'_, PyAny>, target: &Bound<'_, PyAny>) -> PyResult<PyGuidedSession> {
        let (zs, shape, _) = self.latent(z)?;
        let ts = borrow_f32(target, "target", &same_latent_shape(&shape))?.as_slice()?.to_vec();
        PyGuidedSession::new(py, self.inner.clone(), &zs, &ts, shape)
    }

    /// `Corrector(D=.., A=.., Ea=.., widths=[..], k_step=..)`.
    fn __repr__(&self) -> String {
        let c = self.inner.config();
        format!(
            "Corrector(token_dim={}, action_dim={}, action_embed_dim={}, widths={:?}, k_step={})",
            c.token_dim(),
            c.action_dim(),
            c.action_embed_dim(),
            c.widths(),
            c.k_step()
        )
    }
}
