//! `Corrector`: the corrector MLP `M(Z, a) = dZ_hat` loaded from disk, its forward pass and the OGG
//! loss with its input gradient.

use std::path::PathBuf;
use std::sync::Arc;

use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyType;
use vla_corrector_core::corrector::{
    Corrector, CorrectorConfig, CorrectorError, CorrectorWeights, LoadError, LoadedCorrector, WeightSource,
    WeightsError,
};

use crate::arrays::{Axis, borrow_f32, non_finite};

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

/// The corrector MLP of SPEC section 4, applied to each of the `L` tokens of `Z` with the action `a`
/// broadcast: `dZ_hat = M(Z, a)`, the latent change `k` steps ahead.
///
/// `loss_and_grad` is the Online Gradient Guidance objective `loss = 1 - cos(flat(M(Z, a)),
/// flat(target))` (each norm clamped at 1e-8) and `dloss/da` (summed over tokens). Arrays are float32,
/// C-contiguous: `z` and `target` of shape `(L, D)`, `a` of shape `(A,)`. The GIL is released while
/// the corrector runs.
#[pyclass(name = "Corrector", module = "vla_corrector._native", frozen, from_py_object)]
#[derive(Clone, Debug)]
pub struct PyCorrector {
    /// The corrector over the shared weights, on the default kernel.
    pub inner: Corrector<SharedWeights>,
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
    /// The expected shape of `z` / `target`: any `L`, `D` fixed.
    fn latent_axes(&self) -> [Axis; 2] {
        [Axis::any("L"), Axis::fixed("D", self.inner.config().token_dim())]
    }

    /// The expected shape of `a`.
    fn action_axes(&self) -> [Axis; 1] {
        [Axis::fixed("A", self.inner.config().action_dim())]
    }

    /// A zeroed workspace for `tokens` tokens.
    fn workspace(&self, tokens: usize) -> PyResult<Vec<f32>> {
        let len = self
            .inner
            .workspace_len(tokens)
            .ok_or_else(|| PyValueError::new_err(format!("z: {tokens} tokens need a workspace larger than memory")))?;
        Ok(vec![0.0; len])
    }
}

#[pymethods]
impl PyCorrector {
    /// Loads `path/model.safetensors` and `path/config.json` (the format of
    /// `fixtures/CORRECTOR_GOLDEN.md`). Raises `OSError` for an unreadable file, `ValueError` for
    /// invalid contents (naming the key or tensor).
    #[classmethod]
    fn load(_cls: &Bound<'_, PyType>, py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let loaded = py.detach(move || LoadedCorrector::from_dir(path)).map_err(|e| match e {
            LoadError::Io { .. } => PyOSError::new_err(e.to_string()),
            other => PyValueError::new_err(other.to_string()),
        })?;
        Ok(Self { inner: Corrector::new(SharedWeights(Arc::new(loaded))) })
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

    /// `dZ_hat = M(z, a)`: float32 of shape `(L, D)` for `z` of shape `(L, D)` and `a` of shape `(A,)`.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        z: &Bound<'py, PyAny>,
        a: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, numpy::PyArray2<f32>>> {
        let z = borrow_f32(z, "z", &self.latent_axes())?;
        let a = borrow_f32(a, "a", &self.action_axes())?;
        let shape = z.shape().to_vec();
        let mut workspace = self.workspace(shape[0])?;
        // Copied before the GIL is released: another Python thread could write the arrays meanwhile.
        let (zs, as_) = (z.as_slice()?.to_vec(), a.as_slice()?.to_vec());
        let mut out = vec![0.0f32; zs.len()];
        py.detach(|| self.inner.forward(&zs, &as_, &mut out, &mut workspace))
            .map_err(|e| corrector_err(e, &shape, as_.len()))?;
        PyArray1::from_vec(py, out).reshape([shape[0], shape[1]])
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
        let z = borrow_f32(z, "z", &self.latent_axes())?;
        let a = borrow_f32(a, "a", &self.action_axes())?;
        let shape = z.shape().to_vec();
        let target = borrow_f32(target, "target", &[Axis::fixed("L", shape[0]), Axis::fixed("D", shape[1])])?;
        let mut workspace = self.workspace(shape[0])?;
        // Copied before the GIL is released: another Python thread could write the arrays meanwhile.
        let (zs, as_, ts) = (z.as_slice()?.to_vec(), a.as_slice()?.to_vec(), target.as_slice()?.to_vec());
        let mut grad = vec![0.0f32; as_.len()];
        let loss = py
            .detach(|| self.inner.loss_and_grad(&zs, &as_, &ts, &mut grad, &mut workspace))
            .map_err(|e| corrector_err(e, &shape, as_.len()))?;
        Ok((loss, PyArray1::from_vec(py, grad)))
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
