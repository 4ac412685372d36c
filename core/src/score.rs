//! The deviation score of docs/design.md section 2.

use core::fmt;

mod compensated;

pub use compensated::COMPENSATED_F32_BOUND;

/// How the score's three sums `dot(u, v)`, `|u|²`, `|v|²` are computed; the rest (square roots,
/// quotient, classification) is the same `f64` code for both.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arithmetic {
    /// `u = f64(current) - f64(lagged)`, products and sums in `f64`: within about `n 2^-53` of the
    /// exact score, the arithmetic of the references (golden traces at 1e-12).
    F64,
    /// `f32` differences and products with Kahan-compensated `f32` sums (scaled by powers of two
    /// where the norms are huge or tiny): within [`COMPENSATED_F32_BOUND`] (`9 · 2^-24` ≈ 5.4e-7,
    /// absolute) of the exact and of the `f64` score for up to `2^20` numbers, whatever the
    /// cancellation or the magnitudes; the same undefined cases. For cores with a single-precision
    /// FPU only (Cortex-M4F: 19.8 instead of 785 instructions per latent number, README).
    CompensatedF32,
}

impl Arithmetic {
    /// What [`deviation`], [`deviation_score`] and so the monitor use: [`Arithmetic::CompensatedF32`]
    /// with the cargo feature `score-f32`, else [`Arithmetic::F64`].
    pub const CONFIGURED: Self = if cfg!(feature = "score-f32") { Self::CompensatedF32 } else { Self::F64 };
}

/// `dot(u, v)`, `|u|²` and `|v|²` as an [`Arithmetic`] computed them.
#[derive(Clone, Copy, Debug)]
struct Sums {
    dot: f64,
    uu: f64,
    vv: f64,
}

/// A step's raw score `E_t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Score {
    /// `E_t = 1 - cos(dZ_hat, dZ_real)`, in `[0, 2]` up to rounding.
    Defined(f64),
    /// No score this step; it enters no window and changes no counter.
    Undefined(Undefined),
}

impl Score {
    /// The value of a defined score.
    #[must_use]
    pub const fn value(self) -> Option<f64> {
        match self {
            Self::Defined(v) => Some(v),
            Self::Undefined(_) => None,
        }
    }
}

/// Why a step has no score.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Undefined {
    /// `t < k`: no prediction for this step exists yet.
    BeforeLag,
    /// `|dZ_real| * |dZ_hat|` is 0: no motion, or a zero prediction.
    ZeroNorm,
    /// Stillness: a motion floor `m` is configured and both `|dZ_real| < m` and `|dZ_hat| < m`, so the
    /// two directions are noise (docs/design.md section 2).
    Still,
    /// `|dZ_real| * |dZ_hat|` is not finite.
    NotFinite,
    /// The host said so (for example, no latent this step).
    External,
}

/// The two norms a score comes from, both in f64 over all `L * D` numbers: what a host calibrates a
/// motion floor on (docs/design.md section 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Norms {
    /// `|u| = |Z_t - Z_{t-k}|`, the motion that happened.
    pub motion: f64,
    /// `|v| = |dZ_hat|`, the motion predicted at `t - k`.
    pub prediction: f64,
}

/// A step's score together with the norms it came from (`None` where no score was computed, e.g.
/// before `t = k`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deviation {
    /// `E_t`, or why it is undefined.
    pub score: Score,
    /// `|u|` and `|v|`.
    pub norms: Option<Norms>,
}

/// Slices that should have one length do not.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShapeError {
    /// What was being checked.
    pub what: &'static str,
    /// The length required.
    pub expected: usize,
    /// The length given.
    pub got: usize,
}

impl fmt::Display for ShapeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: expected {} floats, got {}", self.what, self.expected, self.got)
    }
}

impl core::error::Error for ShapeError {}

/// Independent f64 accumulator lanes: enough to keep the vector units busy, and the f64 sums stay
/// within about `n * 2^-53` of the exact value (1e-10 relative at `n = 2^19`).
const LANES: usize = 8;

/// `E = 1 - dot(u, v) / (|u| |v|)` with `u = current - lagged` and `v = predicted`, all `L * D`
/// numbers flattened (docs/design.md section 2), in the [`Arithmetic::CONFIGURED`] arithmetic (`f64`
/// products and sums unless the feature `score-f32` is on).
///
/// The score is [`Score::Undefined`] when `|u| |v|` is 0 or not finite; it is not clamped. This is
/// [`deviation`] with no motion floor, without the norms.
///
/// # Errors
/// `lagged` or `predicted` differ in length from `current`.
pub fn deviation_score(current: &[f32], lagged: &[f32], predicted: &[f32]) -> Result<Score, ShapeError> {
    deviation(current, lagged, predicted, None).map(|d| d.score)
}

/// The score of [`deviation_score`] and the norms `|u|`, `|v|` it divides by, from one pass over the
/// data, with an optional motion floor `m`: [`deviation_with`] in [`Arithmetic::CONFIGURED`].
///
/// # Errors
/// `lagged` or `predicted` differ in length from `current`.
pub fn deviation(
    current: &[f32],
    lagged: &[f32],
    predicted: &[f32],
    motion_floor: Option<f64>,
) -> Result<Deviation, ShapeError> {
    deviation_with(Arithmetic::CONFIGURED, current, lagged, predicted, motion_floor)
}

/// [`deviation`] with the sums computed in `arithmetic`.
///
/// In this order: `|u| < m` and `|v| < m` (strictly; `m` given) is [`Undefined::Still`]; then
/// `|u| |v| = 0` is [`Undefined::ZeroNorm`]; `|u| |v|` or the dot product not finite is
/// [`Undefined::NotFinite`]; else `E = 1 - dot / (|u| |v|)`. A NaN norm (a NaN prediction) is never
/// under the floor, and `m = 0` cuts nothing. The norms are always reported (as computed, possibly
/// infinite or NaN).
///
/// # Errors
/// `lagged` or `predicted` differ in length from `current`.
pub fn deviation_with(
    arithmetic: Arithmetic,
    current: &[f32],
    lagged: &[f32],
    predicted: &[f32],
    motion_floor: Option<f64>,
) -> Result<Deviation, ShapeError> {
    let n = current.len();
    for (what, got) in [("lagged latent", lagged.len()), ("prediction", predicted.len())] {
        if got != n {
            return Err(ShapeError { what, expected: n, got });
        }
    }
    let sums = match arithmetic {
        Arithmetic::F64 => f64_sums(current, lagged, predicted),
        // Non-finite inputs: the f64 sums, so that the norms are reported exactly as there.
        Arithmetic::CompensatedF32 => {
            compensated::sums(current, lagged, predicted).unwrap_or_else(|| f64_sums(current, lagged, predicted))
        }
    };
    let norms = Norms { motion: libm::sqrt(sums.uu), prediction: libm::sqrt(sums.vv) };
    let denom = norms.motion * norms.prediction;
    let dot = sums.dot;
    let still = motion_floor.is_some_and(|m| norms.motion < m && norms.prediction < m);
    let score = if still {
        Score::Undefined(Undefined::Still)
    } else if denom == 0.0 {
        Score::Undefined(Undefined::ZeroNorm)
    } else if !denom.is_finite() || !dot.is_finite() {
        Score::Undefined(Undefined::NotFinite)
    } else {
        Score::Defined(1.0 - dot / denom)
    };
    Ok(Deviation { score, norms: Some(norms) })
}

/// The sums of [`Arithmetic::F64`] (`current`, `lagged`, `predicted` of one length).
fn f64_sums(current: &[f32], lagged: &[f32], predicted: &[f32]) -> Sums {
    let n = current.len();
    let mut dot = [0.0f64; LANES];
    let mut uu = [0.0f64; LANES];
    let mut vv = [0.0f64; LANES];
    let chunks = current.chunks_exact(LANES).zip(lagged.chunks_exact(LANES)).zip(predicted.chunks_exact(LANES));
    for ((c, l), p) in chunks {
        for i in 0..LANES {
            let u = f64::from(c[i]) - f64::from(l[i]);
            let v = f64::from(p[i]);
            dot[i] += u * v;
            uu[i] += u * u;
            vv[i] += v * v;
        }
    }
    let split = n - n % LANES;
    let [cur, lag, pred] = [current, lagged, predicted].map(|s| s.get(split..).unwrap_or_default());
    for ((c, l), p) in cur.iter().zip(lag).zip(pred) {
        let u = f64::from(*c) - f64::from(*l);
        let v = f64::from(*p);
        dot[0] += u * v;
        uu[0] += u * u;
        vv[0] += v * v;
    }
    Sums { dot: dot.iter().sum(), uu: uu.iter().sum(), vv: vv.iter().sum() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opposite_and_aligned_motion() {
        let lagged = [0.0f32; 9];
        let current = [1.0f32, -2.0, 3.0, 0.5, 0.0, 1.0, 2.0, -1.0, 4.0];
        let neg: [f32; 9] = core::array::from_fn(|i| -current[i]);
        assert_eq!(deviation_score(&current, &lagged, &current), Ok(Score::Defined(0.0)));
        assert_eq!(deviation_score(&current, &lagged, &neg), Ok(Score::Defined(2.0)));
    }

    #[test]
    fn zero_motion_is_undefined() {
        let z = [0.5f32; 4];
        assert_eq!(deviation_score(&z, &z, &[1.0; 4]), Ok(Score::Undefined(Undefined::ZeroNorm)));
    }

    #[test]
    fn non_finite_is_undefined() {
        let z = [0.5f32; 4];
        let p = [f32::NAN, 0.0, 0.0, 1.0];
        assert_eq!(deviation_score(&[1.0; 4], &z, &p), Ok(Score::Undefined(Undefined::NotFinite)));
    }

    #[test]
    fn the_motion_floor_cuts_only_when_both_norms_are_under_it() {
        // |u| = 5, |v| = 3 (exact in f64): under a floor of 6 the step is still; at 5 (|u| not
        // strictly under) or with the floor off it is scored.
        let (lagged, current, predicted) = ([0.0f32; 3], [3.0f32, 4.0, 0.0], [0.0f32, 0.0, 3.0]);
        let norms = Some(Norms { motion: 5.0, prediction: 3.0 });
        let at = |m| deviation(&current, &lagged, &predicted, m).unwrap();
        assert_eq!(at(Some(6.0)), Deviation { score: Score::Undefined(Undefined::Still), norms });
        assert_eq!(at(Some(5.0)), Deviation { score: Score::Defined(1.0), norms });
        assert_eq!(at(None), at(Some(0.0)));
        assert_eq!(at(None).score, deviation_score(&current, &lagged, &predicted).unwrap());
        // Both zero: still under any positive floor, a zero norm without one.
        assert_eq!(deviation(&lagged, &lagged, &lagged, Some(1e-9)).unwrap().score, Score::Undefined(Undefined::Still));
        assert_eq!(
            deviation(&lagged, &lagged, &lagged, Some(0.0)).unwrap().score,
            Score::Undefined(Undefined::ZeroNorm)
        );
        // A NaN prediction is never under the floor.
        let nan = [f32::NAN, 0.0, 0.0];
        assert_eq!(deviation(&lagged, &lagged, &nan, Some(1e9)).unwrap().score, Score::Undefined(Undefined::NotFinite));
    }

    #[test]
    fn length_mismatch_is_an_error() {
        let err = deviation_score(&[0.0; 4], &[0.0; 3], &[0.0; 4]).unwrap_err();
        assert_eq!(err, ShapeError { what: "lagged latent", expected: 4, got: 3 });
    }
}
