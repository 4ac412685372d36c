//! Online Gradient Guidance (docs/design.md section 6) over a [`GuidedSession`].
//!
//! Flow matching, time from `tau = 1` (noise) to `0` (data), `N` Euler steps, `dt = -1/N`,
//! `x <- x + dt v`. At a guided step, with `a_hat = x0_hat[0, :A]`, `x0_hat = x_tau - tau v`:
//! `g = dloss/dv = -tau dloss/da_hat` on row 0, columns `:A` (zero elsewhere) and `v <- v - eta g`.
//! For samplers that predict `x0` directly: `a_hat <- a_hat - eta dloss/da_hat`.

use core::fmt;

use super::backward::{backward, cosine_loss_grad};
use super::forward::forward;
use super::workspace::{Buffers, head, head_of};
use super::{CorrectorError, CorrectorWeights, check_finite};
use crate::kernels::Matmul;
use crate::score::ShapeError;

/// The shape of an action chunk `[C, Ad]` (row-major), `Ad >= A`: only row 0, columns `:A` are
/// guided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkShape {
    /// `C`, actions in the chunk.
    pub len: usize,
    /// `Ad`, the sampler's action-space dims.
    pub dim: usize,
}

impl ChunkShape {
    /// `C × Ad`.
    #[must_use]
    pub const fn numel(self) -> usize {
        self.len.saturating_mul(self.dim)
    }
}

/// When and how strongly to guide: at steps `s` with `s % apply_every == 0`, strength `eta`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OggSchedule {
    /// Guidance strength (the paper's best: 1.0).
    pub eta: f32,
    /// Guide every this many steps, from step 0 (at least 1).
    pub apply_every: usize,
}

impl Default for OggSchedule {
    /// `eta = 1`, every step (the paper's setting).
    fn default() -> Self {
        Self { eta: 1.0, apply_every: 1 }
    }
}

/// What one guided update saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuideStep {
    /// `1 - cos(M(Z, a_hat), target)` before the update.
    pub loss: f32,
}

/// A guided replan failed: the corrector refused, or the host's velocity callback did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GuideError<E> {
    /// The corrector (or an input check) failed.
    Corrector(CorrectorError),
    /// The velocity callback failed.
    Velocity(E),
}

impl<E: fmt::Display> fmt::Display for GuideError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Corrector(e) => e.fmt(f),
            Self::Velocity(e) => write!(f, "velocity callback failed: {e}"),
        }
    }
}

impl<E: fmt::Debug + fmt::Display> core::error::Error for GuideError<E> {}

impl<E> From<CorrectorError> for GuideError<E> {
    fn from(e: CorrectorError) -> Self {
        Self::Corrector(e)
    }
}

/// `tau` of Euler step `s` of `n`: `1 + s dt` with `dt = -1/n`, computed in f64 and rounded to f32
/// (as `LeRobot` computes it in Python floats).
#[must_use]
#[allow(clippy::cast_possible_truncation)]
pub fn euler_tau(s: usize, n: usize) -> f32 {
    (1.0 + s as f64 * (-1.0 / n as f64)) as f32
}

/// `dt = -1/n` rounded to f32.
#[must_use]
#[allow(clippy::cast_possible_truncation)]
pub fn euler_dt(n: usize) -> f32 {
    (-1.0 / n as f64) as f32
}

/// One guided call's state: the corrector's weights and kernel, the workspace with `Z W_in[:, :D]ᵀ`
/// already computed (it does not depend on the action), and the target `dZ_corr`. Made by
/// [`Corrector::session`](super::Corrector::session).
pub struct GuidedSession<'s, K> {
    weights: CorrectorWeights<'s>,
    kernel: &'s K,
    b: Buffers<'s>,
    target: &'s [f32],
}

impl<K> fmt::Debug for GuidedSession<'_, K> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GuidedSession").field("tokens", &self.b.l).finish_non_exhaustive()
    }
}

impl<'s, K: Matmul> GuidedSession<'s, K> {
    #[allow(clippy::large_types_passed_by_value, reason = "moved into the session, which owns it")]
    pub(crate) fn new(weights: CorrectorWeights<'s>, kernel: &'s K, b: Buffers<'s>, target: &'s [f32]) -> Self {
        Self { weights, kernel, b, target }
    }

    /// `L`, the tokens of this call.
    #[must_use]
    pub fn tokens(&self) -> usize {
        self.b.l
    }

    fn a_dim(&self) -> usize {
        self.weights.config.action_dim()
    }

    /// Loss at `self.b.act`, `dloss/da` into `self.b.act_grad`; both checked finite.
    fn eval_act(&mut self) -> Result<f32, CorrectorError> {
        let (k, w) = (self.kernel, &self.weights);
        let act = core::mem::take(&mut self.b.act);
        let mut grad = core::mem::take(&mut self.b.act_grad);
        let r = forward(k, w, &mut self.b, act).and_then(|()| {
            let n = self.b.l * w.config.token_dim();
            let loss = cosine_loss_grad(head_of(self.b.p, n)?, self.target, head(self.b.gp, n)?);
            backward(k, w, &mut self.b, grad)?;
            Ok(loss)
        });
        let ok_grad = grad.iter().all(|v| v.is_finite());
        self.b.act = act;
        self.b.act_grad = core::mem::take(&mut grad);
        let loss = r?;
        #[allow(clippy::cast_possible_truncation)]
        let loss32 = loss as f32;
        if !loss32.is_finite() {
            return Err(CorrectorError::NonFiniteResult("loss"));
        }
        if !ok_grad {
            return Err(CorrectorError::NonFiniteResult("gradient"));
        }
        Ok(loss32)
    }

    /// `M(Z, a)` into `out` (`L × D`), reusing the cached `Z` half of `in_proj`.
    ///
    /// # Errors
    /// Wrong lengths, a non-finite `a` or result; `out` is written only on success.
    pub fn predict(&mut self, a: &[f32], out: &mut [f32]) -> Result<(), CorrectorError> {
        let n = self.b.l * self.weights.config.token_dim();
        check_finite("action", a, self.a_dim())?;
        if out.len() != n {
            return Err(CorrectorError::Shape(ShapeError { what: "corrector output", expected: n, got: out.len() }));
        }
        head(self.b.act, a.len())?.copy_from_slice(a);
        let act = core::mem::take(&mut self.b.act);
        let r = forward(self.kernel, &self.weights, &mut self.b, act);
        self.b.act = act;
        r?;
        let p = head_of(self.b.p, out.len())?;
        if p.iter().any(|v| !v.is_finite()) {
            return Err(CorrectorError::NonFiniteResult("prediction"));
        }
        out.copy_from_slice(p);
        Ok(())
    }

    /// `loss = 1 - cos(flat(M(Z, a)), flat(target))` and `grad_a = dloss/da` (`A` values).
    ///
    /// # Errors
    /// Wrong lengths, a non-finite `a` or result; `grad_a` is written only on success.
    pub fn loss_and_grad(&mut self, a: &[f32], grad_a: &mut [f32]) -> Result<f32, CorrectorError> {
        let na = self.a_dim();
        check_finite("action", a, na)?;
        if grad_a.len() != na {
            return Err(CorrectorError::Shape(ShapeError { what: "action gradient", expected: na, got: grad_a.len() }));
        }
        head(self.b.act, a.len())?.copy_from_slice(a);
        let loss = self.eval_act()?;
        grad_a.copy_from_slice(head_of(self.b.act_grad, grad_a.len())?);
        Ok(loss)
    }

    fn check_chunk(&self, what: &'static str, x: &[f32], chunk: ChunkShape) -> Result<(), CorrectorError> {
        if chunk.len == 0 || chunk.dim < self.a_dim() {
            return Err(CorrectorError::Param("chunk shape: need C >= 1 and Ad >= A"));
        }
        check_finite(what, x, chunk.numel())
    }

    /// One OGG velocity update: `x0_hat = x_tau - tau v`, `a_hat = x0_hat[0, :A]`,
    /// `g = -tau dloss/da_hat` on row 0, columns `:A`, `v <- v - eta g` (the rest of `v` unchanged).
    /// `v` and `x_tau` are `[C, Ad]` row-major.
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs, `tau` or `eta`, a non-finite result; `v` is unchanged then.
    pub fn guide_velocity(
        &mut self,
        v: &mut [f32],
        x_tau: &[f32],
        tau: f32,
        eta: f32,
        chunk: ChunkShape,
    ) -> Result<GuideStep, CorrectorError> {
        if !tau.is_finite() || !eta.is_finite() {
            return Err(CorrectorError::Param("tau and eta must be finite"));
        }
        self.check_chunk("velocity", v, chunk)?;
        self.check_chunk("x_tau", x_tau, chunk)?;
        // `act` and `act_grad` hold `A <= Ad` values: the zips below stop at row 0, column `A`.
        for ((o, x), vv) in self.b.act.iter_mut().zip(x_tau).zip(v.iter()) {
            *o = x - tau * vv;
        }
        let loss = self.eval_act()?;
        // Check before writing so that a non-finite update leaves v as it was.
        if self.b.act_grad.iter().zip(v.iter()).any(|(g, vv)| !(vv - eta * (-tau * g)).is_finite()) {
            return Err(CorrectorError::NonFiniteResult("guided velocity"));
        }
        for (vv, g) in v.iter_mut().zip(self.b.act_grad.iter()) {
            let gv = -tau * g;
            *vv -= eta * gv;
        }
        Ok(GuideStep { loss })
    }

    /// One OGG update for samplers that predict the clean chunk: `a_hat = x0[0, :A]`,
    /// `x0[0, :A] <- a_hat - eta dloss/da_hat` (the rest of `x0` unchanged).
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs or `eta`, a non-finite result; `x0` is unchanged then.
    pub fn guide_x0(&mut self, x0: &mut [f32], eta: f32, chunk: ChunkShape) -> Result<GuideStep, CorrectorError> {
        if !eta.is_finite() {
            return Err(CorrectorError::Param("eta must be finite"));
        }
        self.check_chunk("x0", x0, chunk)?;
        // `act` and `act_grad` hold `A <= Ad` values: the zips below stop at row 0, column `A`.
        for (o, x) in self.b.act.iter_mut().zip(x0.iter()) {
            *o = *x;
        }
        let loss = self.eval_act()?;
        if self.b.act_grad.iter().zip(x0.iter()).any(|(g, a)| !(a - eta * g).is_finite()) {
            return Err(CorrectorError::NonFiniteResult("guided x0"));
        }
        for (a, g) in x0.iter_mut().zip(self.b.act_grad.iter()) {
            *a -= eta * g;
        }
        Ok(GuideStep { loss })
    }

    /// A whole guided Euler replan: `x = x1`; for `s in 0..steps`: `tau = 1 + s dt` ([`euler_tau`]),
    /// `velocity(x, tau, v)`, if `s % apply_every == 0` [`GuidedSession::guide_velocity`] with
    /// `eta`, then `x <- x + dt v` (`dt = -1/steps`); the final `x` (tau = 0) goes to `out`.
    /// `x1`, `out` and the scratch `v` are `[C, Ad]`.
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs, `steps` or `apply_every` 0, a failing callback or a
    /// non-finite velocity. `x1` is never written; `out` is meaningful only on success.
    #[allow(clippy::too_many_arguments)]
    pub fn guided_euler<E, F>(
        &mut self,
        x1: &[f32],
        out: &mut [f32],
        v: &mut [f32],
        chunk: ChunkShape,
        steps: usize,
        schedule: OggSchedule,
        velocity: F,
    ) -> Result<(), GuideError<E>>
    where
        F: FnMut(&[f32], f32, &mut [f32]) -> Result<(), E>,
    {
        if schedule.apply_every == 0 || !schedule.eta.is_finite() {
            return Err(CorrectorError::Param("apply_every must be >= 1, eta finite").into());
        }
        self.check_chunk("x1", x1, chunk)?;
        integrate(x1, out, v, steps, velocity, |s, tau, v, x| {
            if s % schedule.apply_every == 0 {
                self.guide_velocity(v, x, tau, schedule.eta, chunk)?;
            }
            Ok(())
        })
    }
}

/// The unguided Euler loop with the same conventions as [`GuidedSession::guided_euler`].
///
/// # Errors
/// Wrong lengths, `steps` 0, a failing callback or a non-finite velocity.
pub fn euler<E, F>(x1: &[f32], out: &mut [f32], v: &mut [f32], steps: usize, velocity: F) -> Result<(), GuideError<E>>
where
    F: FnMut(&[f32], f32, &mut [f32]) -> Result<(), E>,
{
    integrate(x1, out, v, steps, velocity, |_, _, _, _| Ok(()))
}

/// `x = x1`; for `s in 0..steps`: `velocity(x, tau_s, v)`, `adjust(s, tau_s, v, x)`, `x <- x + dt v`;
/// the final `x` in `out`. `x1`, `out` and `v` have one length.
fn integrate<E, F, G>(
    x1: &[f32],
    out: &mut [f32],
    v: &mut [f32],
    steps: usize,
    mut velocity: F,
    mut adjust: G,
) -> Result<(), GuideError<E>>
where
    F: FnMut(&[f32], f32, &mut [f32]) -> Result<(), E>,
    G: FnMut(usize, f32, &mut [f32], &[f32]) -> Result<(), CorrectorError>,
{
    if steps == 0 {
        return Err(CorrectorError::Param("steps must be >= 1").into());
    }
    let n = x1.len();
    for (what, len) in [("euler output", out.len()), ("velocity scratch", v.len())] {
        if len != n {
            return Err(CorrectorError::Shape(ShapeError { what, expected: n, got: len }).into());
        }
    }
    out.copy_from_slice(x1);
    let dt = euler_dt(steps);
    for s in 0..steps {
        let tau = euler_tau(s, steps);
        velocity(out, tau, v).map_err(GuideError::Velocity)?;
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(CorrectorError::NonFinite { what: "velocity", index }.into());
        }
        adjust(s, tau, v, out)?;
        for (x, vv) in out.iter_mut().zip(v.iter()) {
            *x += dt * vv;
        }
    }
    Ok(())
}
