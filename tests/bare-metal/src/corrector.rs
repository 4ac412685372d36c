//! The corrector workload of the firmware, shared word for word with its build script (like
//! `workload.rs`): the golden corrector cases of `fixtures/golden/corrector` (written by the torch
//! reference, `fixtures/gen_corrector_golden.py`) through every corrector call a guided replan makes:
//! forward, the OGG loss and its action gradient, a guided session's prediction (`M(z, a)` again, from
//! the session's cached half of `in_proj`), velocity and `x0` updates, and
//! the plain and guided Euler loops over the cases' synthetic velocity field
//! `v(x, tau) = (x - vf_c) + tau * vf_b`. The build script runs it on the host with the portable
//! kernel (the one the Cortex-M runs; the x86 SIMD paths use FMA and round differently) and checks the
//! host's results against the torch reference's tolerances; the firmware must then give the host's
//! results bit for bit.

use core::convert::Infallible;

use vla_corrector_core::corrector::euler;
use vla_corrector_core::{ChunkShape, Corrector, CorrectorConfig, CorrectorWeights, Matmul, OggSchedule, TensorView};

use crate::workload::{Failure, Stopwatch};

/// One golden case: the corrector's shape and weights and the inputs of every call.
#[derive(Clone, Copy, Debug)]
pub struct GoldenCase<'a> {
    /// The case's folder name.
    pub name: &'a str,
    /// `D`, `A`, `Ea`.
    pub dims: [usize; 3],
    /// The block widths.
    pub widths: &'a [usize],
    /// `LayerNorm` eps.
    pub eps: f32,
    /// The weights by tensor name (docs/design.md section 5).
    pub tensors: &'a [(&'a str, TensorView<'a>)],
    /// `z` (`L x D`), `a` (`A`), `target` (`L x D`).
    pub z: &'a [f32],
    /// The action of the forward pass.
    pub a: &'a [f32],
    /// `dZ_corr` of the loss and of the guided session.
    pub target: &'a [f32],
    /// The velocity and the point `x_tau` of the guided velocity update (`C x Ad`).
    pub v: &'a [f32],
    /// See [`GoldenCase::v`].
    pub x_tau: &'a [f32],
    /// The chunk of the guided `x0` update.
    pub x0: &'a [f32],
    /// The start of the Euler loops.
    pub euler_x1: &'a [f32],
    /// The synthetic field's `vf_c` and `vf_b`.
    pub vf_c: &'a [f32],
    /// See [`GoldenCase::vf_c`].
    pub vf_b: &'a [f32],
    /// `tau` of the velocity update.
    pub tau: f32,
    /// The guidance strength.
    pub eta: f32,
    /// `C x Ad`.
    pub chunk: ChunkShape,
    /// Euler steps.
    pub steps: usize,
    /// Guide every this many Euler steps.
    pub apply_every: usize,
}

/// Everything one case computes, every float as computed (no rounding, no tolerance).
pub struct Outputs<'o> {
    /// `M(z, a)`.
    pub forward: &'o mut [f32],
    /// `M(z, a)` by the guided session.
    pub predicted: &'o mut [f32],
    /// `dloss/da`.
    pub grad: &'o mut [f32],
    /// The velocity after the guided update.
    pub v_guided: &'o mut [f32],
    /// `x0` after the guided update.
    pub x0_guided: &'o mut [f32],
    /// The plain Euler loop's end point.
    pub euler_plain: &'o mut [f32],
    /// The guided Euler loop's end point.
    pub euler_guided: &'o mut [f32],
    /// The loss, the guided velocity update's loss and the guided `x0` update's loss.
    pub losses: [f32; 3],
}

impl GoldenCase<'_> {
    /// The corrector over the case's weights.
    pub fn corrector<K: Matmul>(&self, kernel: K) -> Result<Corrector<CorrectorWeights<'_>, K>, Failure> {
        let [d, a, ea] = self.dims;
        let config = CorrectorConfig::new(d, a, ea, self.widths)
            .and_then(|c| c.with_layer_norm_eps(self.eps))
            .map_err(|_| Failure::CorrectorCase)?;
        let weights = CorrectorWeights::from_tensors(config, self.tensors).map_err(|_| Failure::CorrectorCase)?;
        Ok(Corrector::with_kernel(weights, kernel))
    }
}

/// Cuts `n` floats off the front of `buf`.
fn take<'b>(buf: &mut &'b mut [f32], n: usize) -> Result<&'b mut [f32], Failure> {
    let (head, tail) = core::mem::take(buf).split_at_mut_checked(n).ok_or(Failure::CorrectorCase)?;
    *buf = tail;
    Ok(head)
}

/// FNV-1a style 64-bit digest of the bits of every output of a case.
pub fn digest(out: &Outputs<'_>) -> u64 {
    let mut h = 0xCBF2_9CE4_8422_2325_u64;
    let slices: [&[f32]; 8] = [
        out.forward,
        out.predicted,
        out.grad,
        out.v_guided,
        out.x0_guided,
        out.euler_plain,
        out.euler_guided,
        &out.losses,
    ];
    for x in slices.iter().flat_map(|s| s.iter()) {
        h = (h ^ u64::from(x.to_bits())).wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// Runs every call of `case` on `kernel` with the workspace and outputs cut from `buf` (at least
/// the corrector's workspace, `2 L D + A` and five chunks of floats); `watch` times the forward pass and the guided Euler loop.
///
/// # Errors
/// A call failed (none can for the golden cases), or `buf` is too short.
pub fn run<'b, K: Matmul>(
    case: &GoldenCase<'_>,
    kernel: K,
    buf: &'b mut [f32],
    forward_watch: &mut impl Stopwatch,
    euler_watch: &mut impl Stopwatch,
) -> Result<Outputs<'b>, Failure> {
    let corrector = case.corrector(kernel)?;
    let mut buf = buf;
    let tokens = case.z.len() / case.dims[0].max(1);
    let ws = take(&mut buf, corrector.workspace_len(tokens).ok_or(Failure::CorrectorCase)?)?;
    let n = case.chunk.numel();
    let out = Outputs {
        forward: take(&mut buf, case.z.len())?,
        predicted: take(&mut buf, case.z.len())?,
        grad: take(&mut buf, case.dims[1])?,
        v_guided: take(&mut buf, n)?,
        x0_guided: take(&mut buf, n)?,
        euler_plain: take(&mut buf, n)?,
        euler_guided: take(&mut buf, n)?,
        losses: [0.0; 3],
    };
    let scratch_v = take(&mut buf, n)?;
    let Outputs { forward, predicted, grad, v_guided, x0_guided, euler_plain, euler_guided, mut losses } = out;
    let failed = |_| Failure::CorrectorCase;
    forward_watch.time(|| corrector.forward(case.z, case.a, forward, ws)).map_err(failed)?;
    losses[0] = corrector.loss_and_grad(case.z, case.a, case.target, grad, ws).map_err(failed)?;
    let mut session = corrector.session(case.z, case.target, ws).map_err(failed)?;
    session.predict(case.a, predicted).map_err(failed)?;
    v_guided.copy_from_slice(case.v.get(..n).ok_or(Failure::CorrectorCase)?);
    losses[1] = session.guide_velocity(v_guided, case.x_tau, case.tau, case.eta, case.chunk).map_err(failed)?.loss;
    x0_guided.copy_from_slice(case.x0.get(..n).ok_or(Failure::CorrectorCase)?);
    losses[2] = session.guide_x0(x0_guided, case.eta, case.chunk).map_err(failed)?.loss;
    let field = |x: &[f32], tau: f32, v: &mut [f32]| -> Result<(), Infallible> {
        for (((v, x), c), b) in v.iter_mut().zip(x).zip(case.vf_c).zip(case.vf_b) {
            *v = (x - c) + tau * b;
        }
        Ok(())
    };
    euler(case.euler_x1, euler_plain, scratch_v, case.steps, field).map_err(|_| Failure::CorrectorCase)?;
    let schedule = OggSchedule { eta: case.eta, apply_every: case.apply_every };
    euler_watch
        .time(|| session.guided_euler(case.euler_x1, euler_guided, scratch_v, case.chunk, case.steps, schedule, field))
        .map_err(|_| Failure::CorrectorCase)?;
    Ok(Outputs { forward, predicted, grad, v_guided, x0_guided, euler_plain, euler_guided, losses })
}
