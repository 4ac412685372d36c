//! `GuidedSession`: one guided policy call (docs/design.md section 6), held by Python across the denoising loop.

use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use vla_corrector_core::corrector::{ChunkShape, Corrector, CorrectorError, HeldSession};

use crate::arrays::{Axis, borrow_f32, borrow_f32_mut};
use crate::corrector::{SharedWeights, corrector_err};

/// One guided replan: `Z_t` and the target `dZ_corr = dZ_exp - dZ_dev` fixed, the action-free half of
/// `in_proj` (`Z W_in[:, :D]^T`) computed once by `Corrector.session(z, target)`.
///
/// Flow matching runs from `tau = 1` (noise) to `0` (data), `x <- x + dt v` with `dt = -1/N`. At a
/// guided step `guide_velocity(v, x_tau, tau, eta)` sets `x0_hat = x_tau - tau v`, `a_hat = x0_hat[0,
/// :A]`, `loss = 1 - cos(flat(M(Z, a_hat)), flat(target))`, `g = -tau dloss/da_hat` and updates
/// `v[0, :A] -= eta g` in place; `guide_x0(x0, eta)` (samplers that predict the clean chunk) updates
/// `x0[0, :A] -= eta dloss/dx0[0, :A]`. Chunks are float32 C-contiguous `(C, Ad)` arrays (or CPU
/// tensors) with `Ad >= A`; only row 0, columns `:A` change. The loss before the update is returned.
/// The GIL is released during each update; a failed update leaves the chunk unchanged.
#[pyclass(name = "GuidedSession", module = "vla_corrector._native")]
#[derive(Debug)]
pub struct PyGuidedSession {
    /// The held session: corrector, target and cached `Z` half.
    inner: HeldSession<SharedWeights, vla_corrector_core::kernels::Blocked, Vec<f32>>,
    /// The shape of `z` as given (`(L, D)` or `(L*D,)`).
    shape: Vec<usize>,
}

impl PyGuidedSession {
    /// Builds the session (the `Z` half computed with the GIL released).
    pub fn new(
        py: Python<'_>,
        corrector: Corrector<SharedWeights>,
        z: &[f32],
        target: &[f32],
        shape: Vec<usize>,
    ) -> PyResult<Self> {
        let tokens = z.len() / corrector.config().token_dim().max(1);
        let len = corrector
            .held_session_len(tokens)
            .ok_or_else(|| PyValueError::new_err(format!("z: {tokens} tokens need a workspace larger than memory")))?;
        let a_len = corrector.config().action_dim();
        let inner = py
            .detach(|| HeldSession::new(corrector, z, target, vec![0.0; len]))
            .map_err(|e| corrector_err(e, &shape, a_len))?;
        Ok(Self { inner, shape })
    }

    /// `A`.
    fn action_dim(&self) -> usize {
        self.inner.corrector().config().action_dim()
    }

    /// The chunk axes: `(C, Ad)` with `Ad >= A` checked by the core.
    fn chunk_axes() -> [Axis; 2] {
        [Axis::any("C"), Axis::any("Ad")]
    }

    /// A corrector error from a chunk update as a Python exception.
    fn chunk_err(&self, e: CorrectorError, chunk: ChunkShape) -> PyErr {
        match e {
            CorrectorError::Param("chunk shape: need C >= 1 and Ad >= A") => PyValueError::new_err(format!(
                "chunk: expected shape (C, Ad) with Ad >= A = {}, got ({}, {})",
                self.action_dim(),
                chunk.len,
                chunk.dim
            )),
            CorrectorError::NonFinite { what: "velocity", index } => corrector_err(
                CorrectorError::NonFinite { what: "v", index },
                &[chunk.len, chunk.dim],
                self.action_dim(),
            ),
            other => corrector_err(other, &[chunk.len, chunk.dim], self.action_dim()),
        }
    }

    /// Runs `update` on a copy of `chunk` with the GIL released, then writes the copy back.
    fn update_in_place(
        &mut self,
        py: Python<'_>,
        chunk: &Bound<'_, PyAny>,
        name: &str,
        update: impl FnOnce(
            &mut HeldSession<SharedWeights, vla_corrector_core::kernels::Blocked, Vec<f32>>,
            &mut [f32],
            ChunkShape,
        ) -> Result<f32, CorrectorError>
        + Send,
    ) -> PyResult<f32> {
        let mut view = borrow_f32_mut(chunk, name, &Self::chunk_axes())?;
        let shape = ChunkShape { len: view.shape()[0], dim: view.shape()[1] };
        let mut values = view.as_slice()?.to_vec();
        let inner = &mut self.inner;
        let loss = py.detach(|| update(inner, &mut values, shape)).map_err(|e| self.chunk_err(e, shape))?;
        view.as_slice_mut()?.copy_from_slice(&values);
        Ok(loss)
    }
}

#[pymethods]
impl PyGuidedSession {
    /// `L`, the tokens of this call.
    #[getter]
    const fn tokens(&self) -> usize {
        self.inner.tokens()
    }

    /// `M(Z, a)` for this call's `Z`, in the shape `z` was given.
    fn predict<'py>(&mut self, py: Python<'py>, a: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let na = self.action_dim();
        let a = borrow_f32(a, "a", &[Axis::fixed("A", na)])?.as_slice()?.to_vec();
        let mut out = vec![0.0f32; self.shape.iter().product()];
        let inner = &mut self.inner;
        py.detach(|| inner.session().and_then(|mut s| s.predict(&a, &mut out)))
            .map_err(|e| corrector_err(e, &self.shape, na))?;
        Ok(PyArray1::from_vec(py, out).reshape(self.shape.clone())?.into_any())
    }

    /// `(loss, grad_a)` at the action `a` (shape `(A,)`) against this call's target.
    fn loss_and_grad<'py>(
        &mut self,
        py: Python<'py>,
        a: &Bound<'py, PyAny>,
    ) -> PyResult<(f32, Bound<'py, PyArray1<f32>>)> {
        let na = self.action_dim();
        let a = borrow_f32(a, "a", &[Axis::fixed("A", na)])?.as_slice()?.to_vec();
        let mut grad = vec![0.0f32; na];
        let inner = &mut self.inner;
        let loss = py
            .detach(|| inner.session().and_then(|mut s| s.loss_and_grad(&a, &mut grad)))
            .map_err(|e| corrector_err(e, &self.shape, na))?;
        Ok((loss, PyArray1::from_vec(py, grad)))
    }

    /// One OGG velocity update at time `tau`, in place: `v[0, :A] -= eta * (-tau * dloss/da_hat)` with
    /// `a_hat = (x_tau - tau v)[0, :A]`. Returns the loss at `a_hat` (before the update).
    #[pyo3(signature = (v, x_tau, tau, eta = 1.0))]
    fn guide_velocity(
        &mut self,
        py: Python<'_>,
        v: &Bound<'_, PyAny>,
        x_tau: &Bound<'_, PyAny>,
        tau: f32,
        eta: f32,
    ) -> PyResult<f32> {
        let shape = borrow_f32(v, "v", &Self::chunk_axes())?.shape().to_vec();
        let x_axes = [Axis::fixed("C", shape[0]), Axis::fixed("Ad", shape[1])];
        let x = borrow_f32(x_tau, "x_tau", &x_axes)?.as_slice()?.to_vec();
        self.update_in_place(py, v, "v", move |held, v, chunk| {
            held.session()?.guide_velocity(v, &x, tau, eta, chunk).map(|s| s.loss)
        })
    }

    /// One OGG update of a clean-chunk prediction, in place: `x0[0, :A] -= eta * dloss/da_hat` with
    /// `a_hat = x0[0, :A]`. Returns the loss at `a_hat` (before the update).
    #[pyo3(signature = (x0, eta = 1.0))]
    fn guide_x0(&mut self, py: Python<'_>, x0: &Bound<'_, PyAny>, eta: f32) -> PyResult<f32> {
        self.update_in_place(py, x0, "x0", move |held, x0, chunk| {
            held.session()?.guide_x0(x0, eta, chunk).map(|s| s.loss)
        })
    }

    /// `GuidedSession(tokens=.., shape=..)`.
    fn __repr__(&self) -> String {
        format!("GuidedSession(tokens={}, z_shape={:?})", self.inner.tokens(), self.shape)
    }
}
