//! The corrector as the monitor's [`Predictor`]: `dZ_hat = M(Z_t, a_t)` with the executed action.

use super::{Corrector, CorrectorError, GuidedSession, WeightSource};
use crate::kernels::Matmul;
use crate::monitor::Predictor;

/// A [`Corrector`] bound to its workspace, so that `Monitor<CorrectorPredictor>` is the full
/// Latent-space Vision Monitor; the same workspace serves the guided replan after an Interrupt
/// ([`CorrectorPredictor::session`]).
///
/// The workspace `S` is `&mut [f32]` or a `static` buffer for a controller with no allocator, or an
/// owned `Vec<f32>` / `Box<[f32]>`: with an owned [`WeightSource`] too, a host holds one plain struct.
#[derive(Clone, Debug)]
pub struct CorrectorPredictor<Wt, S, K = crate::kernels::Blocked> {
    corrector: Corrector<Wt, K>,
    workspace: S,
}

impl<Wt: WeightSource, S: AsMut<[f32]>, K: Matmul> CorrectorPredictor<Wt, S, K> {
    /// Binds `corrector` to `workspace` (at least [`Corrector::workspace_len`] floats for the
    /// monitor's `L`; checked on every call).
    pub const fn new(corrector: Corrector<Wt, K>, workspace: S) -> Self {
        Self { corrector, workspace }
    }

    /// The corrector.
    pub const fn corrector(&self) -> &Corrector<Wt, K> {
        &self.corrector
    }

    /// The corrector and the workspace back.
    pub fn into_parts(self) -> (Corrector<Wt, K>, S) {
        (self.corrector, self.workspace)
    }

    /// A guided call on this predictor's workspace (see [`Corrector::session`]).
    ///
    /// # Errors
    /// As [`Corrector::session`].
    pub fn session<'a>(&'a mut self, z: &[f32], target: &'a [f32]) -> Result<GuidedSession<'a, K>, CorrectorError> {
        self.corrector.session(z, target, self.workspace.as_mut())
    }
}

impl<Wt: WeightSource, S: AsMut<[f32]>, K: Matmul> Predictor for CorrectorPredictor<Wt, S, K> {
    type Error = CorrectorError;

    /// `out = M(z, a)` ([`Corrector::forward`]).
    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        self.corrector.forward(z, a, out, self.workspace.as_mut())
    }
}
