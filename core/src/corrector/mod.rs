//! The corrector `M(Z, a) -> dZ` (docs/design.md section 5) and Online Gradient Guidance (OGG,
//! docs/design.md section 6), without allocation: weights come from a [`WeightSource`] (borrowed
//! views, [`CorrectorWeights`], or an owned `LoadedCorrector` with the feature `std`), every buffer
//! from a caller-provided workspace of [`Corrector::workspace_len`] floats.
//!
//! Per token `z_l` (`L` tokens of `D` dims), with the action `a` (`A` dims) broadcast:
//! ```text
//! e  = W_a a + b_a                                   action_proj, A -> Ea
//! x  = W_in [z_l; e] + b_in                          in_proj, D + Ea -> W0
//! for block i:  x = x + fc2_i(SiLU(fc1_i(LN_i(x))))
//!     if W_i != W_{i+1}:  x = SiLU(T_i(LNt_i(x)))    transitions.{i}.1 after transitions.{i}.0
//! dz_l = out_proj(out_norm(x))
//! ```
//! `LN(x) = (x - mean) / sqrt(var + eps) ⊙ weight + bias` (biased variance), `SiLU(u) = u σ(u)`.
//!
//! OGG (flow matching, time 1 = noise to 0 = data): `loss = 1 - cos(flat(M(Z, a)), flat(target))`
//! with each norm clamped at 1e-8; [`GuidedSession`] computes `Z W_in[:, :D]ᵀ` once and then, per
//! denoising step, the forward pass and `dloss/da` by a hand-written backward pass.
// Short names follow the formulas in the docs.
#![allow(clippy::many_single_char_names)]

mod backward;
mod config;
mod forward;
mod guidance;
mod held;
#[cfg(feature = "std")]
mod loader;
mod math;
mod predictor;
mod weights;
mod workspace;

use core::fmt;

pub use backward::COS_EPS;
pub use config::{CorrectorConfig, CorrectorConfigError, MAX_BLOCKS};
pub use guidance::{ChunkShape, GuideError, GuideStep, GuidedSession, OggSchedule, euler, euler_dt, euler_tau};
pub use held::HeldSession;
#[cfg(feature = "std")]
pub use loader::{LoadError, LoadedCorrector, parse_config};
pub use predictor::CorrectorPredictor;
pub use weights::{
    Block, CorrectorWeights, LayerNorm, Linear, TensorName, TensorSource, TensorView, Transition, WeightSource,
    WeightsError,
};

use crate::kernels::{Blocked, Matmul, MatmulError};
use crate::score::ShapeError;
use workspace::Buffers;

/// Why a corrector call failed. Outputs and caller state are unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CorrectorError {
    /// A slice has the wrong length.
    Shape(ShapeError),
    /// `z` is empty or its length is not a multiple of `D`.
    Tokens {
        /// `z.len()`.
        len: usize,
        /// `D`.
        token_dim: usize,
    },
    /// An input value is NaN or infinite.
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Flat index of the first such value.
        index: usize,
    },
    /// A scalar parameter is invalid (non-finite `tau` / `eta`, `apply_every` 0, ...).
    Param(&'static str),
    /// The result overflowed to a non-finite value (inputs of huge magnitude).
    NonFiniteResult(&'static str),
    /// The workspace is too short for this many tokens.
    Workspace {
        /// Floats needed (`usize::MAX` if the size overflows).
        needed: usize,
        /// Floats given.
        given: usize,
    },
    /// The matrix kernel refused a product (a bug in a custom [`Matmul`]).
    Kernel(MatmulError),
    /// The weight source could not give its views (a custom [`WeightSource`] that lost a tensor).
    Weights(WeightsError),
}

impl fmt::Display for CorrectorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shape(e) => e.fmt(f),
            Self::Tokens { len, token_dim } => {
                write!(f, "latent of {len} floats is not a positive number of tokens of {token_dim}")
            }
            Self::NonFinite { what, index } => write!(f, "{what} value {index} is not finite"),
            Self::Param(what) => write!(f, "invalid parameter: {what}"),
            Self::NonFiniteResult(what) => write!(f, "the {what} is not finite"),
            Self::Workspace { needed, given } => write!(f, "corrector workspace: needs {needed} floats, got {given}"),
            Self::Kernel(e) => write!(f, "matrix kernel: {e}"),
            Self::Weights(e) => write!(f, "weights: {e}"),
        }
    }
}

impl core::error::Error for CorrectorError {}

impl From<MatmulError> for CorrectorError {
    fn from(e: MatmulError) -> Self {
        Self::Kernel(e)
    }
}

pub(crate) fn check_finite(what: &'static str, v: &[f32], expected: usize) -> Result<(), CorrectorError> {
    if v.len() != expected {
        return Err(CorrectorError::Shape(ShapeError { what, expected, got: v.len() }));
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(CorrectorError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// A corrector: a source of checked weights `Wt` ([`WeightSource`]: borrowed [`CorrectorWeights`], or
/// an owned `LoadedCorrector`, feature `std`) plus a matrix kernel `K` ([`Blocked`] by default).
#[derive(Clone, Copy, Debug)]
pub struct Corrector<Wt, K = Blocked> {
    source: Wt,
    kernel: K,
}

impl<Wt: WeightSource> Corrector<Wt, Blocked> {
    /// A corrector on the default kernel.
    #[must_use]
    pub const fn new(weights: Wt) -> Self {
        Self { source: weights, kernel: Blocked::new() }
    }
}

impl<Wt: WeightSource, K: Matmul> Corrector<Wt, K> {
    /// A corrector on the kernel `kernel`.
    pub const fn with_kernel(weights: Wt, kernel: K) -> Self {
        Self { source: weights, kernel }
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &CorrectorConfig {
        self.source.config()
    }

    /// The source of the weights.
    #[must_use]
    pub const fn source(&self) -> &Wt {
        &self.source
    }

    /// The weight views, from the source.
    fn weights(&self) -> Result<CorrectorWeights<'_>, CorrectorError> {
        self.source.weights().map_err(CorrectorError::Weights)
    }

    /// The kernel.
    pub const fn kernel(&self) -> &K {
        &self.kernel
    }

    /// Floats of workspace that every operation on up to `tokens` tokens needs (the forward
    /// buffers, the activations the backward pass reads, the gradients and the kernel's packing
    /// scratch; see the `workspace` layout). `None` if that overflows `usize`.
    #[must_use]
    pub fn workspace_len(&self, tokens: usize) -> Option<usize> {
        let cfg = self.config();
        let base = workspace::checked_len(cfg, tokens)?;
        let wide = cfg.max_width().max(cfg.token_dim());
        base.checked_add(self.kernel.scratch_len(tokens, wide, wide))?.checked_add(16)
    }

    /// Floats of storage a [`HeldSession`] over `tokens` tokens needs: `L D` for the target plus
    /// [`Corrector::workspace_len`]. `None` if that overflows `usize`.
    #[must_use]
    pub fn held_session_len(&self, tokens: usize) -> Option<usize> {
        tokens.checked_mul(self.config().token_dim())?.checked_add(self.workspace_len(tokens)?)
    }

    /// Validates `z` and cuts the workspace for its number of tokens.
    fn buffers<'a>(&self, z: &[f32], ws: &'a mut [f32]) -> Result<Buffers<'a>, CorrectorError> {
        let d = self.config().token_dim();
        if z.is_empty() || !z.len().is_multiple_of(d) {
            return Err(CorrectorError::Tokens { len: z.len(), token_dim: d });
        }
        let l = z.len() / d;
        let needed = self.workspace_len(l).unwrap_or(usize::MAX);
        if ws.len() < needed {
            return Err(CorrectorError::Workspace { needed, given: ws.len() });
        }
        check_finite("latent", z, l * d)?;
        Ok(Buffers::split(self.config(), l, ws))
    }

    /// `out = M(z, a)`: `z` is `L × D` (row-major, `L >= 1`), `a` has `A` values, `out` `L × D`.
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs, a short workspace, a non-finite result. `out` is written
    /// only on success.
    pub fn forward(&self, z: &[f32], a: &[f32], out: &mut [f32], workspace: &mut [f32]) -> Result<(), CorrectorError> {
        let mut b = self.buffers(z, workspace)?;
        check_finite("action", a, self.config().action_dim())?;
        let n = z.len();
        if out.len() != n {
            return Err(CorrectorError::Shape(ShapeError { what: "corrector output", expected: n, got: out.len() }));
        }
        let weights = self.weights()?;
        forward::z_terms(&self.kernel, &weights, &mut b, z)?;
        forward::forward(&self.kernel, &weights, &mut b, a)?;
        if b.p.iter().any(|v| !v.is_finite()) {
            return Err(CorrectorError::NonFiniteResult("prediction"));
        }
        out.copy_from_slice(workspace::head_of(b.p, n)?);
        Ok(())
    }

    /// `loss = 1 - cos(flat(M(z, a)), flat(target))` (norms clamped at [`COS_EPS`]) and
    /// `grad_a = dloss/da` (`A` values; `a` is broadcast to every token, so this sums the
    /// per-token gradients), by a forward and a hand-written backward pass (no weight gradients).
    ///
    /// # Errors
    /// As [`Corrector::forward`]; `grad_a` is written only on success.
    pub fn loss_and_grad(
        &self,
        z: &[f32],
        a: &[f32],
        target: &[f32],
        grad_a: &mut [f32],
        workspace: &mut [f32],
    ) -> Result<f32, CorrectorError> {
        let mut s = self.session(z, target, workspace)?;
        s.loss_and_grad(a, grad_a)
    }

    /// Starts a guided call: validates `z` (`L × D`) and `target` (`dZ_corr`, `L × D`) and computes
    /// the action-independent `Z W_in[:, :D]ᵀ` once, for every denoising step of the call.
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs, a short workspace.
    pub fn session<'s>(
        &'s self,
        z: &[f32],
        target: &'s [f32],
        workspace: &'s mut [f32],
    ) -> Result<GuidedSession<'s, K>, CorrectorError> {
        let mut b = self.buffers(z, workspace)?;
        check_finite("target", target, z.len())?;
        let weights = self.weights()?;
        forward::z_terms(&self.kernel, &weights, &mut b, z)?;
        Ok(GuidedSession::new(weights, &self.kernel, b, target))
    }
}
