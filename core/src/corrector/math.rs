//! Row-wise `LayerNorm`, `SiLU` and their derivatives, written so LLVM vectorizes them.
//!
//! Each public function is compiled twice: for the build target and, on `x86_64`, with AVX-512 F
//! enabled (taken when [`simd_level`] reports it), since the default target has only SSE2. The two
//! give the same results (no reassociation, no contraction into FMA).
#![allow(clippy::inline_always)]

#[cfg(target_arch = "x86_64")]
use crate::kernels::{SimdLevel, simd_level};

/// Defines `pub(crate) fn $name` that runs `$body` (an `#[inline(always)]` function with the same
/// arguments) compiled with AVX-512 F when the CPU has it, else for the build target.
macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $body:ident) => {
        $(#[$m])*
        #[allow(unsafe_code, clippy::too_many_arguments)]
        pub(crate) fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if simd_level() == SimdLevel::Avx512 {
                #[target_feature(enable = "avx512f")]
                fn wide($($arg: $ty),*) {
                    $body($($arg),*);
                }
                // SAFETY: the CPU has AVX-512 F (`simd_level` checked cpuid and xgetbv).
                unsafe { wide($($arg),*) };
                return;
            }
            $body($($arg),*);
        }
    };
}

/// Accumulator lanes of the f64 row sums.
const LANES: usize = 8;

/// `Σ x` and `Σ (x - mean)²` in f64 lanes, for one row.
#[inline(always)]
fn mean_rstd(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f64;
    let (chunks, tail) = row.as_chunks::<LANES>();
    let mut s = [0.0f64; LANES];
    for c in chunks {
        for l in 0..LANES {
            s[l] += f64::from(c[l]);
        }
    }
    let mut sum: f64 = s.iter().sum();
    sum += tail.iter().map(|v| f64::from(*v)).sum::<f64>();
    let mean = sum / n;
    let mut q = [0.0f64; LANES];
    for c in chunks {
        for l in 0..LANES {
            let d = f64::from(c[l]) - mean;
            q[l] += d * d;
        }
    }
    let mut var: f64 = q.iter().sum();
    var += tail.iter().map(|v| (f64::from(*v) - mean) * (f64::from(*v) - mean)).sum::<f64>();
    var /= n;
    #[allow(clippy::cast_possible_truncation)]
    let rstd = (1.0 / libm::sqrt(var + f64::from(eps))) as f32;
    #[allow(clippy::cast_possible_truncation)]
    (mean as f32, rstd)
}

multiversion! {
    /// For each row `x` of width `w`: `x̂ = (x - mean) / sqrt(var + eps)` (biased variance,
    /// statistics in f64), `y = x̂ ⊙ gamma + beta`; saves `x̂` and `1/σ`.
    fn layer_norm_rows(x: &[f32], w: usize, gamma: &[f32], beta: &[f32], eps: f32, xhat: &mut [f32], rstd: &mut [f32], y: &mut [f32]) => layer_norm_rows_body
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn layer_norm_rows_body(
    x: &[f32],
    w: usize,
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    xhat: &mut [f32],
    rstd: &mut [f32],
    y: &mut [f32],
) {
    let rows = x.chunks_exact(w).zip(xhat.chunks_exact_mut(w)).zip(y.chunks_exact_mut(w)).zip(rstd.iter_mut());
    for (((xr, hr), yr), rs) in rows {
        let (mean, r) = mean_rstd(xr, eps);
        *rs = r;
        for ((((xv, hv), yv), g), b) in xr.iter().zip(hr.iter_mut()).zip(yr.iter_mut()).zip(gamma).zip(beta) {
            let h = (xv - mean) * r;
            *hv = h;
            *yv = h * g + b;
        }
    }
}

multiversion! {
    /// `LayerNorm` input gradient per row: with `ĝ = gy ⊙ gamma`,
    /// `gx = (1/σ) (ĝ - mean(ĝ) - x̂ mean(ĝ ⊙ x̂))`; written to `gx`, or added when `accumulate`.
    fn layer_norm_back_rows(gy: &[f32], w: usize, gamma: &[f32], xhat: &[f32], rstd: &[f32], gx: &mut [f32], accumulate: bool) => layer_norm_back_rows_body
}

#[inline(always)]
fn layer_norm_back_rows_body(
    gy: &[f32],
    w: usize,
    gamma: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    gx: &mut [f32],
    accumulate: bool,
) {
    let n = w as f32;
    let rows = gy.chunks_exact(w).zip(xhat.chunks_exact(w)).zip(gx.chunks_exact_mut(w)).zip(rstd);
    for (((gr, hr), or), r) in rows {
        let mut s1 = [0.0f32; LANES];
        let mut s2 = [0.0f32; LANES];
        let (gc, gt) = gr.as_chunks::<LANES>();
        let (hc, ht) = hr.as_chunks::<LANES>();
        let (yc, _) = gamma.as_chunks::<LANES>();
        for ((g, h), y) in gc.iter().zip(hc).zip(yc) {
            for l in 0..LANES {
                let v = g[l] * y[l];
                s1[l] += v;
                s2[l] += v * h[l];
            }
        }
        let mut m1: f32 = s1.iter().sum();
        let mut m2: f32 = s2.iter().sum();
        let off = gc.len() * LANES;
        for (j, (g, h)) in gt.iter().zip(ht).enumerate() {
            let v = g * gamma[off + j];
            m1 += v;
            m2 += v * h;
        }
        m1 /= n;
        m2 /= n;
        for (((o, g), h), y) in or.iter_mut().zip(gr).zip(hr).zip(gamma) {
            let v = r * (g * y - m1 - h * m2);
            *o = if accumulate { *o + v } else { v };
        }
    }
}

/// `e^x` for `f32`, branch-free so that loops over it vectorize: `2^n · p(r)` with
/// `x = n ln2 + r`, `|r| <= ln2/2`, `p` a degree-7 Taylor polynomial (error below 2 ulp on
/// `[-87, 88]`; below that the result flushes towards 0, above it saturates to `f32::MAX · 2`).
#[inline(always)]
#[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_possible_wrap)]
pub(crate) fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let x = x.clamp(-87.0, 88.0);
    // Round to nearest without calling a libm function.
    let n = (x * LOG2E + 12_582_912.0) - 12_582_912.0;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let bits = ((n as i32 + 127) as u32) << 23;
    p * f32::from_bits(bits)
}

/// `σ(u) = 1 / (1 + e^{-u})`.
#[inline(always)]
pub(crate) fn sigmoid(u: f32) -> f32 {
    1.0 / (1.0 + exp_f32(-u))
}

multiversion! {
    /// `y = SiLU(u) = u σ(u)` elementwise.
    fn silu_rows(u: &[f32], y: &mut [f32]) => silu_rows_body
}

#[inline(always)]
fn silu_rows_body(u: &[f32], y: &mut [f32]) {
    for (yv, uv) in y.iter_mut().zip(u) {
        *yv = uv * sigmoid(*uv);
    }
}

multiversion! {
    /// `g ← g ⊙ SiLU'(u)`, `SiLU'(u) = σ(u) (1 + u (1 - σ(u)))`.
    fn silu_back_in_place(g: &mut [f32], u: &[f32]) => silu_back_in_place_body
}

#[inline(always)]
fn silu_back_in_place_body(g: &mut [f32], u: &[f32]) {
    for (gv, uv) in g.iter_mut().zip(u) {
        let s = sigmoid(*uv);
        *gv *= s * (1.0 + uv * (1.0 - s));
    }
}
