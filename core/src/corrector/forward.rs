//! The forward pass, saving what the backward pass needs.
//!
//! Per token (row) `z_l`: `e = W_a a + b_a`; `x = W_in [z_l; e] + b_in`, computed as
//! `zc_l + c` with `zc = Z W_in[:, :D]ᵀ` (independent of the action, cached across a guided replan)
//! and `c = W_in[:, D:] e + b_in`; then the blocks, transitions and `out_proj(out_norm(x))`.

use super::CorrectorError;
use super::math::{layer_norm_rows, rows, rows_mut, silu_rows};
use super::weights::{CorrectorWeights, Linear};
use super::workspace::{Buffers, head, head_of, take};
use crate::kernels::{GemmDims, Matmul};

/// `y[r] = b` for every row `r` of the `rows × b.len()` matrix `y`.
pub(crate) fn fill_bias(y: &mut [f32], bias: &[f32]) {
    for row in rows_mut(y, bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v = *b;
        }
    }
}

/// `y[r] += b` for every row.
pub(crate) fn add_bias(y: &mut [f32], bias: &[f32]) {
    for row in rows_mut(y, bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// `y = x Wᵀ + b` for `l` rows (`y` overwritten).
fn linear_fwd<K: Matmul>(
    k: &K,
    lin: &Linear<'_>,
    l: usize,
    x: &[f32],
    y: &mut [f32],
    scratch: &mut [f32],
) -> Result<(), CorrectorError> {
    let y = head(y, l * lin.out)?;
    fill_bias(y, lin.bias);
    Ok(k.gemm_nt(GemmDims::new(l, lin.out, lin.inp), x, lin.inp, lin.weight, lin.inp, y, lin.out, scratch)?)
}

/// `e = W_a a + b_a` and `c = W_in[:, D:] e + b_in` (the per-call action terms). The second is a
/// `1 × Ea` by `Ea × W0` product (`W_in[:, D:]` read in place, stride `D + Ea`) on the kernel: as
/// a scalar loop it was a chain of dependent adds, most of a one-token forward's time.
pub(crate) fn action_terms<K: Matmul>(
    k: &K,
    w: &CorrectorWeights<'_>,
    a: &[f32],
    e: &mut [f32],
    c: &mut [f32],
    scratch: &mut [f32],
) -> Result<(), CorrectorError> {
    let ap = &w.action_proj;
    for ((ej, row), b) in e.iter_mut().zip(rows(ap.weight, ap.inp)).zip(ap.bias) {
        *ej = b + row.iter().zip(a).map(|(x, y)| x * y).sum::<f32>();
    }
    let ip = &w.in_proj;
    let d = w.config.token_dim();
    let c = head(c, ip.bias.len())?;
    c.copy_from_slice(ip.bias);
    // An `in_proj` weight shorter than `D` (no checked weights are) leaves an empty right factor,
    // which the kernel refuses.
    let w_e = ip.weight.get(d..).unwrap_or_default();
    Ok(k.gemm_nt(GemmDims::new(1, ip.out, ip.inp.saturating_sub(d)), e, e.len(), w_e, ip.inp, c, ip.out, scratch)?)
}

/// `zc = Z W_in[:, :D]ᵀ` (no bias), the action-independent half of `in_proj`.
pub(crate) fn z_terms<K: Matmul>(
    k: &K,
    w: &CorrectorWeights<'_>,
    b: &mut Buffers<'_>,
    z: &[f32],
) -> Result<(), CorrectorError> {
    let ip = &w.in_proj;
    let d = w.config.token_dim();
    let zc = head(b.zc, b.l * ip.out)?;
    zc.fill(0.0);
    Ok(k.gemm_nt(GemmDims::new(b.l, ip.out, d), z, d, ip.weight, ip.inp, zc, ip.out, b.scratch)?)
}

/// Runs the network from the cached `zc` and the action `a` into `b.p`, saving per layer `x̂`,
/// `1/σ` and the pre-activations in `b.saves`.
pub(crate) fn forward<K: Matmul>(
    k: &K,
    w: &CorrectorWeights<'_>,
    b: &mut Buffers<'_>,
    a: &[f32],
) -> Result<(), CorrectorError> {
    let cfg = &w.config;
    let eps = cfg.layer_norm_eps();
    let l = b.l;
    action_terms(k, w, a, b.e, b.c, b.scratch)?;
    let w0 = cfg.first_width();
    for (xr, zr) in rows_mut(head(b.x, l * w0)?, w0).zip(rows(b.zc, w0)) {
        for ((xv, zv), cv) in xr.iter_mut().zip(zr).zip(b.c.iter()) {
            *xv = zv + cv;
        }
    }
    let mut saves: &mut [f32] = b.saves;
    for ((&wi, block), transition) in cfg.widths().iter().zip(&w.blocks).zip(&w.transitions) {
        let Some(block) = block else { continue };
        let xhat = take(&mut saves, l * wi);
        let rstd = take(&mut saves, l);
        let u = take(&mut saves, l * wi);
        let x = head(b.x, l * wi)?;
        let h = head(b.h, l * wi)?;
        layer_norm_rows(x, wi, block.norm.weight, block.norm.bias, eps, xhat, rstd, h);
        linear_fwd(k, &block.fc1, l, h, u, b.scratch)?;
        silu_rows(u, h);
        add_bias(x, block.fc2.bias);
        k.gemm_nt(GemmDims::new(l, wi, wi), h, wi, block.fc2.weight, wi, x, wi, b.scratch)?;
        if let Some(t) = transition {
            let wn = t.linear.out;
            let xhat = take(&mut saves, l * wi);
            let rstd = take(&mut saves, l);
            let u = take(&mut saves, l * wn);
            let h = head(b.h, l * wi)?;
            layer_norm_rows(head_of(b.x, l * wi)?, wi, t.norm.weight, t.norm.bias, eps, xhat, rstd, h);
            linear_fwd(k, &t.linear, l, h, u, b.scratch)?;
            silu_rows(u, head(b.x, l * wn)?);
        }
    }
    let last = cfg.last_width();
    let xhat = take(&mut saves, l * last);
    let rstd = take(&mut saves, l);
    let h = head(b.h, l * last)?;
    layer_norm_rows(head_of(b.x, l * last)?, last, w.out_norm.weight, w.out_norm.bias, eps, xhat, rstd, h);
    linear_fwd(k, &w.out_proj, l, h, b.p, b.scratch)
}
