//! The deviation score's three sums in compensated `f32` arithmetic ([`Arithmetic::CompensatedF32`]):
//! for cores with a single-precision FPU only (Cortex-M4F, thumbv7em-none-eabihf), where every `f64`
//! operation is a software routine.
//!
//! `u_i = fl32(c_i - l_i)`, `v_i = p_i`, and `dot = Σ u_i v_i`, `uu = Σ u_i²`, `vv = Σ v_i²`, each an
//! `f32` Kahan sum (Kahan 1965; Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed.,
//! section 4.3). The sums leave as `f64` (exactly), and the score is finished in `f64` as the `f64`
//! arithmetic finishes it.
//!
//! # Error bound
//!
//! With `ε = 2^-24` (the `f32` unit roundoff): `u_i = (c_i - l_i)(1 + δ)`, every product has one more
//! factor `(1 + δ)`, `|δ| ≤ ε`, and Kahan's sum of `x_i` is `Σ x_i (1 + μ_i)` with
//! `|μ_i| ≤ 2ε + O(n ε²)`. So `|dot~ - dot| ≤ (4ε + O(n ε²)) Σ |u_i v_i| ≤ (4ε + O(n ε²)) |u| |v|`
//! (Cauchy-Schwarz: cancellation in the dot costs nothing in absolute terms), `uu~` and `vv~` are
//! within `5ε` and `3ε` (relative) of `uu` and `vv`, so `|u~| |v~|` is within `4ε` of `|u| |v|`, and
//! with the `f64` finish (`2^-53` per operation):
//!
//! ```text
//! |E~ - E| ≤ 4ε + 4ε |cos| + O(n ε²) + 2^-51 ≤ 8ε + O(n ε²)
//! ```
//!
//! an *absolute* bound, whatever the cancellation, `|u|` and `|v|`: [`COMPENSATED_F32_BOUND`] =
//! `9ε` ≈ 5.4e-7 covers the second-order terms for `n ≤ 2^20` numbers. Against the `f64` score, whose
//! own error is below `(n / 8 + 16) 2^-52` (about 1e-10 at `n = 2^20`), the difference stays under
//! 5.4e-7. The norms (and so a motion floor's comparisons) are within `3ε` (relative) of the `f64` ones.
//!
//! # Range
//!
//! The bound assumes no overflow and no harmful underflow, so the unscaled pass is kept only when
//! `uu~` and `vv~` lie in `[2^-60, 2^120]`: then no partial sum can overflow (`|Σ u_i v_i| ≤ |u| |v|`)
//! and the products that underflow (an absolute error of at most `2^-150` each, gradual underflow) add
//! at most `n 2^-90` relative to `|u| |v|`. Otherwise (huge or tiny norms, a zero vector, a difference
//! beyond `f32::MAX`, a non-finite input) a second pass finds `max |u_i|` and `max |v_i|`; unless one
//! vector is zero and the other's sum was in range, a third one repeats the sums on `u` and `v` scaled
//! by powers of two into `[1, 2)` (where `c_i - l_i` overflows,
//! as `0.5 c_i - 0.5 l_i`), which changes no bit except where a component underflows, at most `2^-150`
//! against a scaled norm of at least 1; the sums are scaled back exactly in `f64`. Non-finite inputs are
//! handed to the `f64` sums ([`sums`] returns `None`), so those steps report exactly the `f64` norms.
//! Flush-to-zero (not the default on Cortex-M, `FPSCR.FZ = 0`, nor anywhere Rust runs) would only add
//! `n 2^-126` to the underflow terms, except that it turns subnormal-only motion into zero motion.

use super::Sums;

/// Kept unscaled when `uu~` and `vv~` are at least this (`2^-60`).
const LOW: f32 = f32::from_bits((127 - 60) << 23);
/// Kept unscaled when `uu~` and `vv~` are at most this (`2^120`).
const HIGH: f32 = f32::from_bits((127 + 120) << 23);

/// `|E~ - E|` for [`Arithmetic::CompensatedF32`](super::Arithmetic::CompensatedF32) against the exact
/// score (and the `f64` one) for at most `2^20` numbers: `9 · 2^-24` (module documentation).
pub const COMPENSATED_F32_BOUND: f64 = 9.0 / 16_777_216.0;

/// A Kahan (compensated) `f32` sum: `sum + carry` tracks the exact sum of the terms added within
/// `2ε Σ |x_i|` (to first order).
#[derive(Clone, Copy, Debug)]
struct Kahan {
    sum: f32,
    /// Minus the rounding error of the last addition, subtracted from the next term.
    carry: f32,
}

impl Kahan {
    const ZERO: Self = Self { sum: 0.0, carry: 0.0 };

    /// `sum += x`, carrying the rounding error to the next addition.
    #[inline]
    fn add(&mut self, x: f32) {
        let y = x - self.carry;
        let t = self.sum + y;
        self.carry = (t - self.sum) - y;
        self.sum = t;
    }
}

/// `[Σ u_i v_i, Σ u_i², Σ v_i²]` over the pairs `(u_i, v_i)`, three Kahan sums in one pass.
#[inline]
fn kahan_sums(pairs: impl Iterator<Item = (f32, f32)>) -> [f32; 3] {
    let (mut dot, mut uu, mut vv) = (Kahan::ZERO, Kahan::ZERO, Kahan::ZERO);
    for (u, v) in pairs {
        dot.add(u * v);
        uu.add(u * u);
        vv.add(v * v);
    }
    [dot.sum, uu.sum, vv.sum]
}

/// `floor(log2 x)` for a finite `x > 0` (subnormals included); 0 for `x = 0`.
fn exponent(x: f32) -> i32 {
    let bits = x.to_bits();
    // An 8-bit field: no sign to lose.
    let biased = ((bits >> 23) & 0xFF).cast_signed();
    match (biased, bits) {
        (_, 0) => 0,
        // Subnormal: x = bits * 2^-149.
        (0, _) => 31 - bits.leading_zeros().cast_signed() - 149,
        _ => biased - 127,
    }
}

/// `2^k` as an `f32`, `-126 ≤ k ≤ 127` (a normal number, exact).
fn pow2_f32(k: i32) -> f32 {
    f32::from_bits(((k + 127).clamp(1, 254)).cast_unsigned() << 23)
}

/// `2^k` as an `f64`, `-1022 ≤ k ≤ 1023` (exact).
fn pow2_f64(k: i32) -> f64 {
    f64::from_bits(u64::from(((k + 1023).clamp(1, 2046)).cast_unsigned()) << 52)
}

/// Two normal `f32` factors whose product is `2^k`, for `-252 ≤ k ≤ 254`: `x * a * b` scales `x` by
/// `2^k` where no single `f32` can.
fn pow2_pair(k: i32) -> (f32, f32) {
    let half = k / 2;
    (pow2_f32(half), pow2_f32(k - half))
}

/// The sums of the module documentation, or `None` when an input is not finite (the caller then takes
/// the `f64` sums). `current`, `lagged` and `predicted` have one length (checked by the caller).
pub(super) fn sums(current: &[f32], lagged: &[f32], predicted: &[f32]) -> Option<Sums> {
    let triples = || current.iter().zip(lagged).zip(predicted).map(|((c, l), p)| (*c, *l, *p));
    let [dot, uu, vv] = kahan_sums(triples().map(|(c, l, p)| (c - l, p)));
    let in_range = |x: f32| (LOW..=HIGH).contains(&x);
    if in_range(uu) && in_range(vv) {
        return Some(Sums { dot: f64::from(dot), uu: f64::from(uu), vv: f64::from(vv) });
    }
    let (mut finite, mut max_u, mut max_v) = (true, 0.0f32, 0.0f32);
    for (c, l, p) in triples() {
        finite &= c.is_finite() & l.is_finite() & p.is_finite();
        // Comparisons, not `f32::max` (a libm call on thumbv7em); a NaN only comes with `finite` false.
        let (du, dv) = ((c - l).abs(), p.abs());
        max_u = if du > max_u { du } else { max_u };
        max_v = if dv > max_v { dv } else { max_v };
    }
    if !finite {
        return None;
    }
    // A zero vector (exactly: differences of distinct floats are never 0 under gradual underflow) makes
    // the dot 0 and its own sum 0 in the unscaled pass too; the other sum is kept if it was in range.
    if (max_u == 0.0 && in_range(vv)) || (max_v == 0.0 && in_range(uu)) {
        return Some(Sums { dot: f64::from(dot), uu: f64::from(uu), vv: f64::from(vv) });
    }
    // u' = u 2^-ku and v' = v 2^-kv, both with a largest entry in [1, 2) (or all zero).
    let overflow = max_u.is_infinite();
    let (half, ku) = if overflow { (0.5, 128) } else { (1.0, exponent(max_u)) };
    let kv = exponent(max_v);
    // With `half`, the difference already carries a factor 2^-1.
    let (u1, u2) = pow2_pair(-ku + i32::from(overflow));
    let (v1, v2) = pow2_pair(-kv);
    let [dot, uu, vv] = kahan_sums(triples().map(|(c, l, p)| ((half * c - half * l) * u1 * u2, p * v1 * v2)));
    Some(Sums {
        dot: f64::from(dot) * pow2_f64(ku + kv),
        uu: f64::from(uu) * pow2_f64(2 * ku),
        vv: f64::from(vv) * pow2_f64(2 * kv),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_constants_are_the_powers_of_two_they_name() {
        assert_eq!(LOW.to_bits(), pow2_f32(-60).to_bits());
        assert_eq!(HIGH.to_bits(), pow2_f32(120).to_bits());
        assert_eq!(COMPENSATED_F32_BOUND.to_bits(), (9.0 * f64::from(f32::EPSILON) / 2.0).to_bits());
    }

    #[test]
    fn exponent_is_floor_log2() {
        for (x, e) in [(1.0f32, 0), (1.999, 0), (2.0, 1), (0.75, -1), (f32::MAX, 127), (f32::MIN_POSITIVE, -126)] {
            assert_eq!(exponent(x), e, "{x}");
        }
        assert_eq!(exponent(f32::from_bits(1)), -149);
        assert_eq!(exponent(f32::from_bits(0x0040_0000)), -127);
        for k in -252..=254 {
            let (a, b) = pow2_pair(k);
            assert_eq!((f64::from(a) * f64::from(b)).to_bits(), pow2_f64(k).to_bits(), "{k}");
        }
    }

    #[test]
    fn kahan_keeps_what_a_plain_sum_drops() {
        // 1, then 1000 terms of half an ulp of 1: a plain f32 sum rounds each one away.
        let mut k = Kahan::ZERO;
        let mut plain = 0.0f32;
        for x in core::iter::once(1.0f32).chain(core::iter::repeat_n(f32::EPSILON / 2.0, 1000)) {
            k.add(x);
            plain += x;
        }
        assert_eq!(plain.to_bits(), 1.0f32.to_bits());
        let exact = 1.0 + 1000.0 * f64::from(f32::EPSILON) / 2.0;
        assert!((f64::from(k.sum) - exact).abs() <= f64::from(f32::EPSILON) * exact);
    }
}
