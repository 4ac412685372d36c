//! [`HeldSession`]: a guided call that owns its corrector and its storage, for hosts that keep a
//! session across calls (a Python object, a policy server's request state).

use core::fmt;

use super::guidance::GuidedSession;
use super::workspace::Buffers;
use super::{Corrector, CorrectorError, WeightSource, check_finite, forward};
use crate::kernels::Matmul;
use crate::score::ShapeError;

/// One guided call held by value: the corrector, and storage `S` (at least [`Corrector::held_session_len`] floats) holding `target` (`L × D`) followed
/// by the workspace, with `Z W_in[:, :D]ᵀ` computed once by [`HeldSession::new`].
///
/// [`HeldSession::session`] hands out the [`GuidedSession`] of every update without recomputing
/// the `Z` half: the cache lives in `S` and only this value, which owns the corrector that
/// computed it, can read it. `S` is `&mut [f32]` or a `static` buffer on a controller, a `Vec<f32>`
/// on a host.
pub struct HeldSession<Wt, K, S> {
    corrector: Corrector<Wt, K>,
    storage: S,
    tokens: usize,
}

impl<Wt, K, S> fmt::Debug for HeldSession<Wt, K, S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("HeldSession").field("tokens", &self.tokens).finish_non_exhaustive()
    }
}

impl<Wt: WeightSource, K: Matmul, S: AsRef<[f32]> + AsMut<[f32]>> HeldSession<Wt, K, S> {
    /// Validates `z` (`L × D`, `L >= 1`) and `target` (`dZ_corr`, `L × D`), copies the target into
    /// `storage` and computes the action-independent half of `in_proj` there.
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs, `storage` shorter than [`Corrector::held_session_len`].
    pub fn new(corrector: Corrector<Wt, K>, z: &[f32], target: &[f32], mut storage: S) -> Result<Self, CorrectorError> {
        let d = corrector.config().token_dim();
        if z.is_empty() || !z.len().is_multiple_of(d) {
            return Err(CorrectorError::Tokens { len: z.len(), token_dim: d });
        }
        let tokens = z.len() / d;
        check_finite("latent", z, z.len())?;
        check_finite("target", target, z.len())?;
        let needed = corrector.held_session_len(tokens).unwrap_or(usize::MAX);
        let slots = storage.as_mut();
        let given = slots.len();
        if given < needed {
            return Err(CorrectorError::Workspace { needed, given });
        }
        let (target_slot, ws) =
            slots.split_at_mut_checked(z.len()).ok_or(CorrectorError::Workspace { needed, given })?;
        target_slot.copy_from_slice(target);
        let weights = corrector.weights()?;
        let mut b = Buffers::split(corrector.config(), tokens, ws);
        forward::z_terms(corrector.kernel(), &weights, &mut b, z)?;
        Ok(Self { corrector, storage, tokens })
    }

    /// `L`, the tokens of this call.
    #[must_use]
    pub const fn tokens(&self) -> usize {
        self.tokens
    }

    /// The corrector.
    #[must_use]
    pub const fn corrector(&self) -> &Corrector<Wt, K> {
        &self.corrector
    }

    /// The session over the cached `Z` half, for [`GuidedSession::guide_velocity`],
    /// [`GuidedSession::guide_x0`], [`GuidedSession::predict`] and [`GuidedSession::loss_and_grad`].
    ///
    /// # Errors
    /// The weight source failed to hand out its views, or the storage shrank since
    /// [`HeldSession::new`] (a misbehaving `AsMut`).
    pub fn session(&mut self) -> Result<GuidedSession<'_, K>, CorrectorError> {
        let n = self.tokens * self.corrector.config().token_dim();
        let needed = self.corrector.held_session_len(self.tokens).unwrap_or(usize::MAX);
        let storage = self.storage.as_mut();
        let given = storage.len();
        let shrunk = CorrectorError::Shape(ShapeError { what: "session storage", expected: needed, got: given });
        if given < needed {
            return Err(shrunk);
        }
        let (target, ws) = storage.split_at_mut_checked(n).ok_or(shrunk)?;
        let weights = self.corrector.weights()?;
        let b = Buffers::split(self.corrector.config(), self.tokens, ws);
        Ok(GuidedSession::new(weights, self.corrector.kernel(), b, &*target))
    }

    /// The corrector and the storage back, for reuse.
    pub fn into_parts(self) -> (Corrector<Wt, K>, S) {
        (self.corrector, self.storage)
    }
}
