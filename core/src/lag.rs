//! `Z_{t-k} ..= Z_t` and the predictions still waiting for their step, over storage of the caller's type.

use core::fmt;
use core::num::NonZeroU64;

use crate::score::{Deviation, Score, Undefined, deviation};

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
/// slots over storage of type `S`.
///
/// `S` is anything that derefs to floats: `&mut [f32]` or a `static` buffer for an embedded controller
/// with no allocator, `Vec<f32>` or `Box<[f32]>` for a host that wants one plain, owning struct. The
/// lag uses the first [`LagDims::lag_storage_len`] floats: the latent ring, then the prediction ring.
///
/// `Z_s` and the prediction made at step `s` (for `s + k`) both live in slot `s mod (k+1)` of their
/// ring. At step `t` the slots `t mod (k+1)` hold dead data (`Z_{t-k-1}` and the prediction made at
/// `t-k-1`, consumed at `t-1`), so staging the current step there and committing only on success
/// leaves the logical state untouched by a failed step. After the commit, the data of `t` and `t-k`
/// stay readable until the next staging overwrites slot `(t+1) mod (k+1)`.
#[derive(Clone, Debug)]
pub struct LatentLag<S> {
    dims: LagDims,
    storage: S,
    /// Committed steps since the last reset.
    steps: u64,
}

impl<S> LatentLag<S> {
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

    /// Makes the staged latent `Z_t` and prediction for `t + k` live: `t <- t + 1`.
    pub fn commit(&mut self) {
        self.steps = self.steps.saturating_add(1);
    }

    /// The storage back, for reuse.
    pub fn into_storage(self) -> S {
        self.storage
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
}

impl<S: AsRef<[f32]>> LatentLag<S> {
    /// A lag with no steps yet, over the first [`LagDims::lag_storage_len`] floats of `storage`.
    ///
    /// # Errors
    /// `storage` is too short.
    pub fn new(dims: LagDims, storage: S) -> Result<Self, StorageError> {
        let (needed, given) = (dims.lag_storage_len(), storage.as_ref().len());
        if given < needed {
            return Err(StorageError { needed, given });
        }
        Ok(Self { dims, storage, steps: 0 })
    }

    /// `(latent ring, prediction ring)`, each `(k + 1) L D` floats; empty should `S` have shrunk since
    /// construction (a misbehaving `AsRef`), so that every read is `None` rather than a panic.
    fn rings(&self) -> (&[f32], &[f32]) {
        let half = self.dims.lag_storage_len() / 2;
        let storage = self.storage.as_ref();
        let latents = storage.get(..half).unwrap_or_default();
        let predictions = storage.get(half..2 * half).unwrap_or_default();
        (latents, predictions)
    }

    /// The floats after the lag's own: the rest of the storage.
    pub(crate) fn spare(&self) -> &[f32] {
        self.storage.as_ref().get(self.dims.lag_storage_len()..).unwrap_or_default()
    }

    /// `Z_{t-k}` for the next step `t`, once `t >= k`.
    #[must_use]
    pub fn lagged(&self) -> Option<&[f32]> {
        let t = self.steps.checked_sub(self.dims.k as u64)?;
        Self::slot(self.rings().0, self.dims, t)
    }

    /// The prediction made at `t - k` for the next step `t`, once `t >= k`.
    #[must_use]
    pub fn expected(&self) -> Option<&[f32]> {
        let made = self.steps.checked_sub(self.dims.k as u64)?;
        Self::slot(self.rings().1, self.dims, made)
    }

    /// The score of the next step for the latent `current` and its norms (docs/design.md section 2),
    /// with the motion floor `motion_floor` ([`deviation`]): undefined, with no norms, before `t = k`.
    ///
    /// # Errors
    /// `current` is not `L * D` floats long.
    pub fn score(&self, current: &[f32], motion_floor: Option<f64>) -> Result<Deviation, crate::ShapeError> {
        let n = self.dims.latent_len();
        if current.len() != n {
            return Err(crate::ShapeError { what: "latent", expected: n, got: current.len() });
        }
        match (self.lagged(), self.expected()) {
            (Some(lagged), Some(expected)) => deviation(current, lagged, expected, motion_floor),
            _ => Ok(Deviation { score: Score::Undefined(Undefined::BeforeLag), norms: None }),
        }
    }

    /// `Z_t` of the last committed step, and `Z_{t-k}` if it exists: both stay readable until the next
    /// staging.
    pub(crate) fn last(&self) -> Option<(&[f32], Option<&[f32]>)> {
        let t = self.steps.checked_sub(1)?;
        let latents = self.rings().0;
        let lagged = t.checked_sub(self.dims.k as u64).and_then(|s| Self::slot(latents, self.dims, s));
        Some((Self::slot(latents, self.dims, t)?, lagged))
    }

    /// The prediction consumed by the last committed step (made at `t - k` for `t`), if any.
    pub(crate) fn last_expected(&self) -> Option<&[f32]> {
        let made = self.steps.checked_sub(1)?.checked_sub(self.dims.k as u64)?;
        Self::slot(self.rings().1, self.dims, made)
    }
}

impl<S: AsRef<[f32]> + AsMut<[f32]>> LatentLag<S> {
    /// The free slots of the next step: `(latent slot, prediction slot)`, both `L * D` floats. Writing
    /// them does not change the logical state; [`LatentLag::commit`] makes them live.
    ///
    /// `None` only if `S` has shrunk since [`LatentLag::new`] checked it (a misbehaving `AsMut`); the
    /// `Option` keeps the access panic-free without `unsafe`.
    pub fn staging(&mut self) -> Option<(&mut [f32], &mut [f32])> {
        let (dims, t) = (self.dims, self.steps);
        let half = dims.lag_storage_len() / 2;
        let (latents, rest) = self.storage.as_mut().split_at_mut_checked(half)?;
        Some((Self::slot_mut(latents, dims, t)?, Self::slot_mut(rest.get_mut(..half)?, dims, t)?))
    }

    /// A read-only view of the lag and the spare floats after it, mutably, at once.
    pub(crate) fn split_spare_mut(&mut self) -> (LatentLag<&[f32]>, &mut [f32]) {
        let (dims, steps) = (self.dims, self.steps);
        let storage = self.storage.as_mut();
        let (lag, spare) = storage.split_at_mut_checked(dims.lag_storage_len()).unwrap_or_default();
        (LatentLag { dims, storage: &*lag, steps }, spare)
    }
}
