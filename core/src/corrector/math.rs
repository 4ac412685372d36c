//! Row-wise `LayerNorm`, `SiLU` and their derivatives, written so LLVM vectorizes them.
//!
//! Each public function is compiled three times: for the build target and, on `x86_64`, with
//! AVX-512 F or with AVX2 + FMA enabled (the one [`simd_level`] reports is taken), since the default
//! target has only SSE2. All give the same bits (no reassociation, and Rust never contracts a
//! multiply and an add into an FMA); the tests below check it on this CPU's paths.
#![allow(clippy::inline_always)]

use crate::kernels::{SimdLevel, simd_level};

/// Defines `pub(crate) fn $name`, which runs `$body` (an `#[inline(always)]` function with the same
/// arguments) on this CPU's [`simd_level`], and `fn $at`, which runs it on a given level: compiled
/// with AVX-512 F or AVX2 + FMA enabled, or for the build target (`Portable`, and any level the CPU
/// lacks).
macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident / $at:ident($($arg:ident: $ty:ty),* $(,)?) => $body:ident) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        pub(crate) fn $name($($arg: $ty),*) {
            $at(simd_level(), $($arg),*);
        }

        #[allow(unsafe_code, clippy::too_many_arguments)]
        fn $at(level: SimdLevel, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if level == SimdLevel::Avx512 && simd_level() == SimdLevel::Avx512 {
                #[target_feature(enable = "avx512f")]
                fn wide($($arg: $ty),*) {
                    $body($($arg),*);
                }
                // SAFETY: the CPU has AVX-512 F (`simd_level` checked cpuid and xgetbv).
                unsafe { wide($($arg),*) };
                return;
            }
            #[cfg(target_arch = "x86_64")]
            if level == SimdLevel::Avx2 && simd_level() >= SimdLevel::Avx2 {
                #[target_feature(enable = "avx2,fma")]
                fn ymm($($arg: $ty),*) {
                    $body($($arg),*);
                }
                // SAFETY: the CPU has AVX2 and FMA (`simd_level` reports `Avx2` or `Avx512` only
                // when cpuid says both and xgetbv says the OS saves the YMM state).
                unsafe { ymm($($arg),*) };
                return;
            }
            let _ = level; // read only on x86_64
            $body($($arg),*);
        }
    };
}

/// Accumulator lanes of the f64 row sums.
const LANES: usize = 8;

/// The rows of a matrix `m` of width `w`: `chunks_exact(w)`, except that a width of 0 (whose matrix
/// has no floats) gives chunks of 1 instead of a panic.
#[inline(always)]
pub(crate) fn rows(m: &[f32], w: usize) -> core::slice::ChunksExact<'_, f32> {
    m.chunks_exact(w.max(1))
}

/// [`rows`] of a matrix that is written.
#[inline(always)]
pub(crate) fn rows_mut(m: &mut [f32], w: usize) -> core::slice::ChunksExactMut<'_, f32> {
    m.chunks_exact_mut(w.max(1))
}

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
    fn layer_norm_rows / layer_norm_rows_at(x: &[f32], w: usize, gamma: &[f32], beta: &[f32], eps: f32, xhat: &mut [f32], rstd: &mut [f32], y: &mut [f32]) => layer_norm_rows_body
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
    let all = rows(x, w).zip(rows_mut(xhat, w)).zip(rows_mut(y, w)).zip(rstd.iter_mut());
    for (((xr, hr), yr), rs) in all {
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
    fn layer_norm_back_rows / layer_norm_back_rows_at(gy: &[f32], w: usize, gamma: &[f32], xhat: &[f32], rstd: &[f32], gx: &mut [f32], accumulate: bool) => layer_norm_back_rows_body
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
    let all = rows(gy, w).zip(rows(xhat, w)).zip(rows_mut(gx, w)).zip(rstd);
    for (((gr, hr), or), r) in all {
        let mut s1 = [0.0f32; LANES];
        let mut s2 = [0.0f32; LANES];
        let (gc, gt) = gr.as_chunks::<LANES>();
        let (hc, ht) = hr.as_chunks::<LANES>();
        let (yc, yt) = gamma.as_chunks::<LANES>();
        for ((g, h), y) in gc.iter().zip(hc).zip(yc) {
            for l in 0..LANES {
                let v = g[l] * y[l];
                s1[l] += v;
                s2[l] += v * h[l];
            }
        }
        let mut m1: f32 = s1.iter().sum();
        let mut m2: f32 = s2.iter().sum();
        for ((g, h), y) in gt.iter().zip(ht).zip(yt) {
            let v = g * y;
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
pub(crate) fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    /// `1.5 · 2^23`: adding it rounds to an integer and leaves that integer in the low mantissa
    /// bits (every float in `[2^23, 2^24)` has the same exponent; `|n| <= 127` is far inside).
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // `2^n` built from those mantissa bits: integer lanes, where `n as i32` (a saturating
    // conversion, NaN to 0) kept the whole loop scalar. A NaN `x` gives a NaN `p`, so a NaN result.
    let biased = shifted.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127);
    p * f32::from_bits(biased << 23)
}

/// `σ(u) = 1 / (1 + e^{-u})`.
#[inline(always)]
pub(crate) fn sigmoid(u: f32) -> f32 {
    1.0 / (1.0 + exp_f32(-u))
}

multiversion! {
    /// `y = SiLU(u) = u σ(u)` elementwise.
    fn silu_rows / silu_rows_at(u: &[f32], y: &mut [f32]) => silu_rows_body
}

#[inline(always)]
fn silu_rows_body(u: &[f32], y: &mut [f32]) {
    // On aarch64 the whole 4-lane chunks on NEON (the same bits), the rest here.
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    let (u, y) = {
        let done = crate::kernels::neon_elementwise::silu_rows(u, y);
        (&u[done..], &mut y[done..])
    };
    for (yv, uv) in y.iter_mut().zip(u) {
        *yv = uv * sigmoid(*uv);
    }
}

multiversion! {
    /// `g ← g ⊙ SiLU'(u)`, `SiLU'(u) = σ(u) (1 + u (1 - σ(u)))`.
    fn silu_back_in_place / silu_back_in_place_at(g: &mut [f32], u: &[f32]) => silu_back_in_place_body
}

#[inline(always)]
fn silu_back_in_place_body(g: &mut [f32], u: &[f32]) {
    // On aarch64 the whole 4-lane chunks on NEON (the same bits), the rest here.
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    let (g, u) = {
        let done = crate::kernels::neon_elementwise::silu_back_in_place(g, u);
        (&mut g[done..], &u[done..])
    };
    for (gv, uv) in g.iter_mut().zip(u) {
        let s = sigmoid(*uv);
        *gv *= s * (1.0 + uv * (1.0 - s));
    }
}

#[cfg(test)]
mod tests {
    use super::{
        SimdLevel, exp_f32, layer_norm_back_rows_at, layer_norm_rows_at, silu_back_in_place_at, silu_rows_at,
        simd_level,
    };

    /// `exp_f32` as it was written first, with `n as i32`: the bits must not have moved.
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_possible_wrap)]
    fn exp_f32_scalar_cast(x: f32) -> f32 {
        let x = x.clamp(-87.0, 88.0);
        let n = (x * core::f32::consts::LOG2_E + 12_582_912.0) - 12_582_912.0;
        let r = (x - n * 0.693_145_75) - n * 1.428_606_8e-6;
        let p = 1.0
            + r * (1.0
                + r * (0.5
                    + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
        p * f32::from_bits(((n as i32 + 127) as u32) << 23)
    }

    /// Every 64th float from -100 to 100 (about 2.6 million), the infinities and NaN: the same bits
    /// as the first version, and within 2 ulp of `libm::expf` on `[-87, 88]`, as its doc says.
    #[test]
    fn exp_keeps_its_bits_and_its_error_bound() {
        let ulps = |a: f32, b: f32| (i64::from(a.to_bits()) - i64::from(b.to_bits())).unsigned_abs();
        let mut worst = 0;
        let sweep = |from: f32, to: f32| (from.to_bits()..=to.to_bits()).step_by(64).map(f32::from_bits);
        for x in sweep(0.0, 100.0).chain(sweep(-0.0, -100.0)).chain([f32::INFINITY, f32::NEG_INFINITY]) {
            assert_eq!(exp_f32(x).to_bits(), exp_f32_scalar_cast(x).to_bits(), "exp({x})");
            if (-87.0..=88.0).contains(&x) {
                worst = worst.max(ulps(exp_f32(x), libm::expf(x)));
            }
        }
        assert!(exp_f32(f32::NAN).is_nan());
        assert!(worst <= 2, "worst error {worst} ulp");
    }

    /// `n` floats from a xorshift generator, uniform in `[-scale, scale)`.
    fn draw(seed: &mut u64, n: usize, scale: f32) -> [f32; 4096] {
        let mut out = [0.0f32; 4096];
        for v in &mut out[..n] {
            *seed ^= *seed << 13;
            *seed ^= *seed >> 7;
            *seed ^= *seed << 17;
            #[allow(clippy::cast_possible_truncation)]
            let unit = (*seed >> 40) as f32 / (1u64 << 24) as f32;
            *v = (2.0 * unit - 1.0) * scale;
        }
        out
    }

    /// The levels this CPU can run besides `Portable`, the reference.
    fn levels() -> impl Iterator<Item = SimdLevel> {
        [SimdLevel::Avx2, SimdLevel::Avx512].into_iter().filter(|l| *l <= simd_level())
    }

    fn bits(v: &[f32]) -> impl Iterator<Item = u32> + '_ {
        v.iter().map(|x| x.to_bits())
    }

    /// Widths with and without a tail past the 8-lane chunks; inputs wide enough to reach the
    /// clamps of `exp_f32` and offsets that make the variance small against the mean.
    const SHAPES: [(usize, usize); 4] = [(1, 8), (3, 37), (16, 256), (5, 100)];

    #[test]
    fn layer_norm_paths_agree_bit_for_bit() {
        let mut seed = 0x9E37_79B9_7F4A_7C15;
        for (rows, w) in SHAPES {
            for (scale, offset) in [(1.0, 0.0), (30.0, 5.0), (1e-3, 100.0)] {
                let n = rows * w;
                let mut x = draw(&mut seed, n, scale);
                x[..n].iter_mut().for_each(|v| *v += offset);
                let (gamma, beta) = (draw(&mut seed, w, 2.0), draw(&mut seed, w, 1.0));
                let run = |level| {
                    let (mut xhat, mut rstd, mut y) = ([0.0; 4096], [0.0; 16], [0.0; 4096]);
                    layer_norm_rows_at(
                        level,
                        &x[..n],
                        w,
                        &gamma[..w],
                        &beta[..w],
                        1e-5,
                        &mut xhat[..n],
                        &mut rstd[..rows],
                        &mut y[..n],
                    );
                    (xhat, rstd, y)
                };
                let reference = run(SimdLevel::Portable);
                for level in levels() {
                    let got = run(level);
                    assert!(bits(&got.0[..n]).eq(bits(&reference.0[..n])), "{level:?} x̂ {rows}x{w}");
                    assert!(bits(&got.1[..rows]).eq(bits(&reference.1[..rows])), "{level:?} 1/σ {rows}x{w}");
                    assert!(bits(&got.2[..n]).eq(bits(&reference.2[..n])), "{level:?} y {rows}x{w}");
                }
                let (gy, prior) = (draw(&mut seed, n, 3.0), draw(&mut seed, n, 1.0));
                for accumulate in [false, true] {
                    let back = |level| {
                        let mut gx = prior;
                        layer_norm_back_rows_at(
                            level,
                            &gy[..n],
                            w,
                            &gamma[..w],
                            &reference.0[..n],
                            &reference.1[..rows],
                            &mut gx[..n],
                            accumulate,
                        );
                        gx
                    };
                    let want = back(SimdLevel::Portable);
                    for level in levels() {
                        assert!(
                            bits(&back(level)[..n]).eq(bits(&want[..n])),
                            "{level:?} LayerNorm backward {rows}x{w}"
                        );
                    }
                }
            }
        }
    }

    /// The elementwise formulas one float at a time, `exp_f32` scalar (on aarch64 the passes run
    /// their whole 4-lane chunks on NEON): every level's `SiLU` and `SiLU'` must give these bits.
    fn silu_scalar(u: &[f32], y: &mut [f32], g: &mut [f32]) {
        for ((yv, gv), uv) in y.iter_mut().zip(g.iter_mut()).zip(u) {
            let s = super::sigmoid(*uv);
            *yv = uv * s;
            *gv *= s * (1.0 + uv * (1.0 - s));
        }
    }

    #[test]
    fn silu_paths_agree_bit_for_bit() {
        let mut seed = 0x2545_F491_4F6C_DD1D;
        for (rows, w) in SHAPES {
            let n = rows * w;
            for scale in [1.0, 8.0, 120.0] {
                let (u, g0) = (draw(&mut seed, n, scale), draw(&mut seed, n, 2.0));
                let run = |level| {
                    let (mut y, mut g) = ([0.0; 4096], g0);
                    silu_rows_at(level, &u[..n], &mut y[..n]);
                    silu_back_in_place_at(level, &mut g[..n], &u[..n]);
                    (y, g)
                };
                let reference = run(SimdLevel::Portable);
                let (mut y_scalar, mut g_scalar) = ([0.0; 4096], g0);
                silu_scalar(&u[..n], &mut y_scalar[..n], &mut g_scalar[..n]);
                assert!(bits(&reference.0[..n]).eq(bits(&y_scalar[..n])), "SiLU {rows}x{w} scale {scale}");
                assert!(bits(&reference.1[..n]).eq(bits(&g_scalar[..n])), "SiLU' {rows}x{w} scale {scale}");
                for level in levels() {
                    let got = run(level);
                    assert!(bits(&got.0[..n]).eq(bits(&reference.0[..n])), "{level:?} SiLU {rows}x{w} scale {scale}");
                    assert!(bits(&got.1[..n]).eq(bits(&reference.1[..n])), "{level:?} SiLU' {rows}x{w} scale {scale}");
                }
            }
        }
    }
}
