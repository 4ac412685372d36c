//! `SiLU` and its derivative on NEON, four lanes at a time, for `corrector::math` on `aarch64`
//! (LLVM compiles the portable loops to scalar code there). Each lane does exactly the operations of
//! the scalar `exp_f32`, `sigmoid`, `SiLU` and `SiLU'`, in the same order (separate multiplies and
//! adds, never fused; an IEEE division), so the results are the same bits; `math.rs`'s tests check it.

use core::arch::aarch64::{
    float32x4_t, vaddq_f32, vaddq_u32, vbslq_f32, vcgtq_f32, vcltq_f32, vdivq_f32, vdupq_n_f32, vdupq_n_u32, vld1q_f32,
    vmulq_f32, vnegq_f32, vreinterpretq_f32_u32, vreinterpretq_u32_f32, vshlq_n_u32, vst1q_f32, vsubq_f32, vsubq_u32,
};

/// `exp_f32` on each lane: `x` clamped to `[-87, 88]` as `f32::clamp` does (a NaN stays NaN),
/// `x = n ln2 + r`, `2^n · p(r)` with the same degree-7 Taylor polynomial, evaluated in the same
/// Horner order, and `2^n` from the mantissa bits of `x log2(e) + 1.5 · 2^23`.
#[inline]
#[target_feature(enable = "neon")]
fn exp4(x: float32x4_t) -> float32x4_t {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const ROUND: f32 = 12_582_912.0;
    let (lo, hi) = (vdupq_n_f32(-87.0), vdupq_n_f32(88.0));
    let x = vbslq_f32(vcltq_f32(x, lo), lo, x);
    let x = vbslq_f32(vcgtq_f32(x, hi), hi, x);
    let round = vdupq_n_f32(ROUND);
    let shifted = vaddq_f32(vmulq_f32(x, vdupq_n_f32(LOG2E)), round);
    let n = vsubq_f32(shifted, round);
    let r = vsubq_f32(vsubq_f32(x, vmulq_f32(n, vdupq_n_f32(LN2_HI))), vmulq_f32(n, vdupq_n_f32(LN2_LO)));
    // 1 + r (1 + r (1/2 + r (1/6 + r (1/24 + r (1/120 + r (1/720 + r / 5040)))))), innermost first.
    let mut p = vdupq_n_f32(1.0 / 5040.0);
    for c in [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
        p = vaddq_f32(vdupq_n_f32(c), vmulq_f32(r, p));
    }
    let biased = vaddq_u32(vsubq_u32(vreinterpretq_u32_f32(shifted), vdupq_n_u32(ROUND.to_bits())), vdupq_n_u32(127));
    vmulq_f32(p, vreinterpretq_f32_u32(vshlq_n_u32::<23>(biased)))
}

/// `σ(u) = 1 / (1 + e^{-u})` on each lane.
#[inline]
#[target_feature(enable = "neon")]
fn sigmoid4(u: float32x4_t) -> float32x4_t {
    let one = vdupq_n_f32(1.0);
    vdivq_f32(one, vaddq_f32(one, exp4(vnegq_f32(u))))
}

/// `y = u σ(u)` for the whole 4-lane chunks of `u` and `y` (their common length rounded down to a
/// multiple of 4); returns how many it wrote.
pub(crate) fn silu_rows(u: &[f32], y: &mut [f32]) -> usize {
    let (uc, yc) = (u.as_chunks::<4>().0, y.as_chunks_mut::<4>().0);
    for (uv, yv) in uc.iter().zip(yc.iter_mut()) {
        // SAFETY: NEON is present (this module is compiled only for targets with it); 4 floats each.
        unsafe {
            let x = vld1q_f32(uv.as_ptr());
            vst1q_f32(yv.as_mut_ptr(), vmulq_f32(x, sigmoid4(x)));
        }
    }
    4 * uc.len().min(yc.len())
}

/// `g ← g ⊙ σ(u) (1 + u (1 - σ(u)))` for the whole 4-lane chunks of `g` and `u`; returns how many
/// it updated.
pub(crate) fn silu_back_in_place(g: &mut [f32], u: &[f32]) -> usize {
    let (gc, uc) = (g.as_chunks_mut::<4>().0, u.as_chunks::<4>().0);
    let done = 4 * gc.len().min(uc.len());
    for (gv, uv) in gc.iter_mut().zip(uc) {
        // SAFETY: NEON is present (as above); 4 floats each.
        unsafe {
            let (x, gx) = (vld1q_f32(uv.as_ptr()), vld1q_f32(gv.as_ptr()));
            let s = sigmoid4(x);
            let one = vdupq_n_f32(1.0);
            let d = vmulq_f32(s, vaddq_f32(one, vmulq_f32(x, vsubq_f32(one, s))));
            vst1q_f32(gv.as_mut_ptr(), vmulq_f32(gx, d));
        }
    }
    done
}
