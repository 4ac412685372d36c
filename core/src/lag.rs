//! `Z_{t-k} ..= Z_t` and the predictions still waiting for their step, over caller-provided storage.

use core::fmt;
use core::num::NonZeroU64;

use crate::score::{Score, Undefined, deviation_score};

/// The shapes of one monitor: prediction interval `k`, `L` latent tokens of `D` dims, `A` action dims.
///
/// Invariant: every field is at least 1 and `(2 (k + 1) + 3) L D` fits in `usize`, so every size
/// derived from it is exact.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LagDims {
    k: usize,
    tokens: usize,
    dim: usize,
    action: usize,
}

/// A [`LagDims`] that cannot exist.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DimsError {
    /// A dimension is 0 (names it).
    Zero(&'static str),
    /// The storage size overflows `usize`.
    TooLarge,
}

impl fmt::Display for DimsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Zero(what) => write!(f, "{what} must be at least 1"),
            Self::TooLarge => f.write_str("the storage these dimensions need overflows usize"),
        }
    }
}

impl core::error::Error for DimsError {}

impl LagDims {
    /// Checks and builds the dimensions.
    ///
    /// # Errors
    /// A zero dimension, or sizes that overflow `usize`.
    pub const fn new(k: usize, tokens: usize, dim: usize, action: usize) -> Result<Self, DimsError> {
        let checks = [(k, "k"), (tokens, "tokens (L)"), (dim, "dim (D)"), (action, "action dims (A)")];
        let mut i = 0;
        while i < checks.len() {
            if checks[i].0 == 0 {
                return Err(DimsError::Zero(checks[i].1));
            }
            i += 1;
        }
        let dims = Self { k, tokens, dim, action };
        match dims.checked_monitor_len() {
            Some(_) => Ok(dims),
            None => Err(DimsError::TooLarge),
        }
    }

    /// `(2 (k + 1) + 3) L D`, if it fits.
    const fn checked_monitor_len(&self) -> Option<usize> {
        let Some(latent) = self.tokens.checked_mul(self.dim) else { return None };
        let Some(slots) = self.k.checked_add(1) else { return None };
        let Some(slots) = slots.checked_mul(2) else { return None };
        let Some(slots) = slots.checked_add(3) else { return None };
        latent.checked_mul(slots)
    }

    /// The prediction interval `k`.
    #[must_use]
    pub const fn k(&self) -> usize {
        self.k
    }

    /// `L`, latent tokens.
    #[must_use]
    pub const fn tokens(&self) -> usize {
        self.tokens
    }

    /// `D`, dims of one token.
    #[must_use]
    pub const fn dim(&self) -> usize {
        self.dim
    }

    /// `A`, action dims the predictor takes.
    #[must_use]
    pub const fn action(&self) -> usize {
        self.action
    }

    /// `L * D`, the floats of one latent.
    #[must_use]
    pub const fn latent_len(&self) -> usize {
        self.tokens * self.dim
    }

    /// The ring slot of `step`: `step mod (k + 1)`. The divisor is never zero (`k + 1` fits in `usize`,
    /// an invariant of [`LagDims::new`]), which the `NonZero` type states to the compiler too.
    #[allow(clippy::cast_possible_truncation)] // the remainder is below k + 1, a usize
    fn slot_index(&self, step: u64) -> usize {
        (step % NonZeroU64::MIN.saturating_add(self.k as u64)) as usize
    }

    /// Floats a [`LatentLag`] needs: `2 (k + 1) L D` (`k + 1` latent slots and `k + 1` prediction
    /// slots, one of each free to stage the current step without touching live data).
    #[must_use]
    pub const fn lag_storage_len(&self) -> usize {
        2 * (self.k + 1) * self.latent_len()
    }

    /// Floats a [`crate::Monitor`] needs: the lag plus `3 L D` for the guidance payload
    /// (`dZ_exp`, `dZ_dev`, target).
    #[must_use]
    pub const fn monitor_storage_len(&self) -> usize {
        self.lag_storage_len() + 3 * self.latent_len()
    }
}

/// Storage handed to a lag or monitor is shorter than its dimensions need.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StorageError {
    /// Floats needed.
    pub needed: usize,
    /// Floats given.
    pub given: usize,
}

impl fmt::Display for StorageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "storage too small: {} floats needed, {} given", self.needed, self.given)
    }
}

impl core::error::Error for StorageError {}

/// The latents `Z_{t-k} ..= Z_{t-1}` and the predictions for steps `t ..= t+k-1`, in rings of `k + 1`
/// slots over borrowed storage.
///
/// `Z_s` and the prediction made at step `s` (for `s + k`) both live in slot `s mod (k+1)` of their
/// ring. At step `t` the slots `t mod (k+1)` hold dead data (`Z_{t-k-1}` and the prediction made at
/// `t-k-1`, consumed at `t-1`), so staging the current step there and committing only on success
/// leaves the logical state untouched by a failed step. After the commit, the data of `t` and `t-k`
/// stay readable until the next staging overwrites slot `(t+1) mod (k+1)`.
#[derive(Debug)]
pub struct LatentLag<'s> {
    dims: LagDims,
    latents: &'s mut [f32],
    predictions: &'s mut [f32],
    /// Committed steps since the last reset.
    steps: u64,
}

impl<'s> LatentLag<'s> {
    /// A lag with no steps yet, over the first [`LagDims::lag_storage_len`] floats of `storage`.
    ///
    /// # Errors
    /// `storage` is too short.
    pub fn new(dims: LagDims, storage: &'s mut [f32]) -> Result<Self, StorageError> {
        let (needed, given) = (dims.lag_storage_len(), storage.len());
        let Some(storage) = storage.get_mut(..needed) else {
            return Err(StorageError { needed, given });
        };
        let (latents, predictions) = storage.split_at_mut_checked(needed / 2).ok_or(StorageError { needed, given })?;
        Ok(Self { dims, latents, predictions, steps: 0 })
    }

    /// The dimensions.
    #[must_use]
    pub const fn dims(&self) -> LagDims {
        self.dims
    }

    /// Committed steps since the last reset: the index `t` of the next step.
    #[must_use]
    pub const fn steps(&self) -> u64 {
        self.steps
    }

    /// Forgets every step (episode start). The storage is not cleared: nothing reads it before it is
    /// written again.
    pub fn reset(&mut self) {
        self.steps = 0;
    }

    /// The floats of ring slot `step mod (k + 1)`. `k + 1` cannot overflow (a [`LagDims`] invariant), and
    /// a slot past the storage, which construction rules out, reads as absent rather than panicking.
    fn slot(ring: &[f32], dims: LagDims, step: u64) -> Option<&[f32]> {
        let n = dims.latent_len();
        ring.get(dims.slot_index(step).checked_mul(n)?..)?.get(..n)
    }

    /// [`LatentLag::slot`], mutably.
    fn slot_mut(ring: &mut [f32], dims: LagDims, step: u64) -> Option<&mut [f32]> {
        let n = dims.latent_len();
        ring.get_mut(dims.slot_index(step).checked_mul(n)?..)?.get_mut(..n)
    }

    /// `Z_{t-k}` for the next step `t`, once `t >= k`.
    #[must_use]
    pub fn lagged(&self) -> Option<&[f32]> {
        let t = self.steps.checked_sub(self.dims.k as u64)?;
        Self::slot(self.latents, self.dims, t)
    }

    /// The prediction made at `t - k` for the next step `t`, once `t >= k`.
    #[must_use]
    pub fn expected(&self) -> Option<&[f32]> {
        let made = self.steps.checked_sub(self.dims.k as u64)?;
        Self::slot(self.predictions, self.dims, made)
    }

    /// The score of the next step for the latent `current` (SPEC section 2): undefined before `t = k`.
    ///
    /// # Errors
    /// `current` is not `L * D` floats long.
    pub fn score(&self, current: &[f32]) -> Result<Score, crate::ShapeError> {
        let n = self.dims.latent_len();
        if current.len() != n {
            return Err(crate::ShapeError { what: "latent", expected: n, got: current.len() });
        }
        match (self.lagged(), self.expected()) {
            (Some(lagged), Some(expected)) => deviation_score(current, lagged, expected),
            _ => Ok(Score::Undefined(Undefined::BeforeLag)),
        }
    }

    /// The free slots of the next step: `(latent slot, prediction slot)`, both `L * D` floats. Writing
    /// them does not change the logical state; [`LatentLag::commit`] makes them live.
    ///
    /// Always `Some` for a lag built by [`LatentLag::new`] (the storage was checked then); the `Option`
    /// keeps the access panic-free without `unsafe`.
    pub fn staging(&mut self) -> Option<(&mut [f32], &mut [f32])> {
        let (dims, t) = (self.dims, self.steps);
        Some((Self::slot_mut(self.latents, dims, t)?, Self::slot_mut(self.predictions, dims, t)?))
    }

    /// Makes the staged latent `Z_t` and prediction for `t + k` live: `t <- t + 1`.
    pub fn commit(&mut self) {
        self.steps = self.steps.saturating_add(1);
    }

    /// `Z_t` of the last committed step, and `Z_{t-k}` if it exists: both stay readable until the next
    /// staging.
    pub(crate) fn last(&self) -> Option<(&[f32], Option<&[f32]>)> {
        let t = self.steps.checked_sub(1)?;
        let lagged = t.checked_sub(self.dims.k as u64).and_then(|s| Self::slot(self.latents, self.dims, s));
        Some((Self::slot(self.latents, self.dims, t)?, lagged))
    }

    /// The prediction consumed by the last committed step (made at `t - k` for `t`), if any.
    pub(crate) fn last_expected(&self) -> Option<&[f32]> {
        let made = self.steps.checked_sub(1)?.checked_sub(self.dims.k as u64)?;
        Self::slot(self.predictions, self.dims, made)
    }
}
