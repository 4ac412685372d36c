//! The OGG loss `1 - cos(flat(p), flat(t))` and its input gradient with respect to the action.
//!
//! Backward through each layer (no weight gradients), `g` the gradient with respect to a layer's
//! output:
//! * Linear `y = x Wᵀ + b`: `gx = g W` ([`Matmul::gemm_nn`]);
//! * `SiLU`: `gu = g ⊙ σ(u) (1 + u (1 - σ(u)))`;
//! * `LayerNorm`: `gx = (1/σ) (ĝ - mean(ĝ) - x̂ mean(ĝ ⊙ x̂))`, `ĝ = g ⊙ gamma`;
//! * residual block: `gx_in = gx_out + LN'(fc1'(SiLU'(fc2'(gx_out))))`;
//! * `in_proj` and `action_proj`: the action is broadcast, so only the column sum of the gradient
//!   of `x_0` is needed: `gsum = Σ_l gx0_l`, `ge = W_in[:, D:]ᵀ gsum`, `ga = W_aᵀ ge`.

use super::CorrectorError;
use super::math::{layer_norm_back_rows, rows, silu_back_in_place};
use super::weights::CorrectorWeights;
use super::workspace::{Buffers, head, head_of};
use crate::kernels::{GemmDims, Matmul};

/// The eps of `torch.nn.functional.cosine_similarity`: each norm is clamped to at least this.
pub const COS_EPS: f64 = 1e-8;

/// `<p, t>`, `|p|²`, `|t|²` in f64 lanes.
pub(crate) fn dots(p: &[f32], t: &[f32]) -> (f64, f64, f64) {
    const L: usize = 8;
    let (pc, pt) = p.as_chunks::<L>();
    let (tc, tt) = t.as_chunks::<L>();
    let (mut d, mut pp, mut qq) = ([0.0f64; L], [0.0f64; L], [0.0f64; L]);
    for (x, y) in pc.iter().zip(tc) {
        for l in 0..L {
            let (a, b) = (f64::from(x[l]), f64::from(y[l]));
            d[l] += a * b;
            pp[l] += a * a;
            qq[l] += b * b;
        }
    }
    let (mut d, mut pp, mut qq) = (d.iter().sum::<f64>(), pp.iter().sum::<f64>(), qq.iter().sum::<f64>());
    for (x, y) in pt.iter().zip(tt) {
        let (a, b) = (f64::from(*x), f64::from(*y));
        d += a * b;
        pp += a * a;
        qq += b * b;
    }
    (d, pp, qq)
}

/// `loss = 1 - <p, t> / (max(|p|, eps) max(|t|, eps))`, and writes `dloss/dp` into `gp`:
/// `-(t / (|p| |t|) - cos p / |p|²)` (the second term only where `|p| > eps`, as torch's clamp).
pub(crate) fn cosine_loss_grad(p: &[f32], t: &[f32], gp: &mut [f32]) -> f64 {
    let (d, pp, tt) = dots(p, t);
    let (np_raw, nt) = (libm::sqrt(pp), libm::sqrt(tt).max(COS_EPS));
    let np = np_raw.max(COS_EPS);
    let cos = d / (np * nt);
    #[allow(clippy::cast_possible_truncation)]
    let alpha = (-1.0 / (np * nt)) as f32;
    #[allow(clippy::cast_possible_truncation)]
    let beta = if np_raw > COS_EPS { (cos / (np * np)) as f32 } else { 0.0 };
    for ((g, pv), tv) in gp.iter_mut().zip(p).zip(t) {
        *g = alpha * tv + beta * pv;
    }
    1.0 - cos
}

/// What `forward` saved of one layer over `l` tokens.
struct Saved<'s> {
    /// `x̂`, `l × w`.
    xhat: &'s [f32],
    /// `1/σ`, `l`.
    rstd: &'s [f32],
    /// The pre-activation, `l × uw` (empty for `out_norm`).
    u: &'s [f32],
}

impl<'s> Saved<'s> {
    /// The layer's activations at the start of `s` (they are stored in this order).
    fn at(s: &'s [f32], l: usize, w: usize, uw: usize) -> Result<Self, CorrectorError> {
        let short = CorrectorError::Workspace { needed: l * (w + 1 + uw), given: s.len() };
        let (xhat, rest) = s.split_at_checked(l * w).ok_or(short)?;
        let (rstd, rest) = rest.split_at_checked(l).ok_or(short)?;
        Ok(Self { xhat, rstd, u: head_of(rest, l * uw)? })
    }
}

/// From `b.gp = dloss/dp` back to `grad_a = dloss/da`, using the activations `forward` saved.
pub(crate) fn backward<K: Matmul>(
    k: &K,
    w: &CorrectorWeights<'_>,
    b: &mut Buffers<'_>,
    grad_a: &mut [f32],
) -> Result<(), CorrectorError> {
    let cfg = &w.config;
    let widths = cfg.widths();
    let l = b.l;
    let d = cfg.token_dim();
    let saves: &[f32] = b.saves;
    let (mut gx, mut tmp): (&mut [f32], &mut [f32]) = (&mut *b.g1, &mut *b.g2);
    let gh: &mut [f32] = &mut *b.h;

    // out_proj, out_norm.
    let last = cfg.last_width();
    let op = &w.out_proj;
    let tmp_l = head(tmp, l * last)?;
    tmp_l.fill(0.0);
    k.gemm_nn(GemmDims::new(l, last, d), b.gp, d, op.weight, last, tmp_l, last, b.scratch)?;
    let s = Saved::at(b.offsets.of(saves, 2 * widths.len())?, l, last, 0)?;
    layer_norm_back_rows(tmp_l, last, w.out_norm.weight, s.xhat, s.rstd, head(gx, l * last)?, false);

    let layers = widths.iter().zip(&w.blocks).zip(&w.transitions).enumerate().rev();
    for (i, ((&wi, block), transition)) in layers {
        if let Some(t) = transition {
            // gx is the gradient of the transition's output (width W{i+1}).
            let wn = t.linear.out;
            let s = Saved::at(b.offsets.of(saves, 2 * i + 1)?, l, wi, wn)?;
            let g = head(gx, l * wn)?;
            silu_back_in_place(g, s.u);
            let ghl = head(gh, l * wi)?;
            ghl.fill(0.0);
            k.gemm_nn(GemmDims::new(l, wi, wn), g, wn, t.linear.weight, wi, ghl, wi, b.scratch)?;
            layer_norm_back_rows(ghl, wi, t.norm.weight, s.xhat, s.rstd, head(tmp, l * wi)?, false);
            core::mem::swap(&mut gx, &mut tmp);
        }
        let Some(block) = block else { continue };
        let s = Saved::at(b.offsets.of(saves, 2 * i)?, l, wi, wi)?;
        let g = head(gx, l * wi)?;
        let gs = head(tmp, l * wi)?;
        gs.fill(0.0);
        k.gemm_nn(GemmDims::new(l, wi, wi), g, wi, block.fc2.weight, wi, gs, wi, b.scratch)?;
        silu_back_in_place(gs, s.u);
        let ghl = head(gh, l * wi)?;
        ghl.fill(0.0);
        k.gemm_nn(GemmDims::new(l, wi, wi), gs, wi, block.fc1.weight, wi, ghl, wi, b.scratch)?;
        layer_norm_back_rows(ghl, wi, block.norm.weight, s.xhat, s.rstd, g, true);
    }

    // in_proj (action columns only) and action_proj.
    let w0 = cfg.first_width();
    let gsum = head(b.gsum, w0)?;
    gsum.fill(0.0);
    for row in rows(head_of(gx, l * w0)?, w0) {
        for (s, v) in gsum.iter_mut().zip(row) {
            *s += v;
        }
    }
    let ip = &w.in_proj;
    let ge = &mut *b.ge;
    ge.fill(0.0);
    for (row, g) in rows(ip.weight, ip.inp).zip(gsum.iter()) {
        for (e, wv) in ge.iter_mut().zip(row.iter().skip(d)) {
            *e += g * wv;
        }
    }
    let ap = &w.action_proj;
    grad_a.fill(0.0);
    for (row, g) in rows(ap.weight, ap.inp).zip(ge.iter()) {
        for (o, wv) in grad_a.iter_mut().zip(row) {
            *o += g * wv;
        }
    }
    Ok(())
}
