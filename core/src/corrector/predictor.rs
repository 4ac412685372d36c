//! The corrector as the monitor's [`Predictor`]: `dZ_hat = M(Z_t, a_t)` with the executed action.

use super::{Corrector, CorrectorError, GuidedSession};
use crate::kernels::Matmul;
use crate::monitor::Predictor;

/// A [`Corrector`] bound to its workspace, so that `Monitor<CorrectorPredictor>` is the full
/// Latent-space Vision Monitor; the same workspace serves the guided replan after an Interrupt
/// ([`CorrectorPredictor::session`]).
#[derive(Debug)]
pub struct CorrectorPredictor<'w, 's, K = crate::kernels::Blocked> {
    corrector: Corrector<'w, K>,
    workspace: &'s mut [f32],
}

impl<'w, 's, K: Matmul> CorrectorPredictor<'w, 's, K> {
    /// Binds `corrector` to `workspace` (at least [`Corrector::workspace_len`] floats for the
    /// monitor's `L`; checked on every call).
    pub const fn new(corrector: Corrector<'w, K>, workspace: &'s mut [f32]) -> Self {
        Self { corrector, workspace }
    }

    /// The corrector.
    pub const fn corrector(&self) -> &Corrector<'w, K> {
        &self.corrector
    }

    /// A guided call on this predictor's workspace (see [`Corrector::session`]).
    ///
    /// # Errors
    /// As [`Corrector::session`].
    pub fn session<'a>(&'a mut self, z: &[f32], target: &'a [f32]) -> Result<GuidedSession<'a, 'w, K>, CorrectorError> {
        self.corrector.session(z, target, self.workspace)
    }
}

impl<K: Matmul> Predictor for CorrectorPredictor<'_, '_, K> {
    type Error = CorrectorError;

    /// `out = M(z, a)` ([`Corrector::forward`]).
    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        self.corrector.forward(z, a, out, self.workspace)
    }
}
