//! The deviation score of docs/design.md section 2.

use core::fmt;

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
    /// `|dZ_real| * |dZ_hat|` is not finite.
    NotFinite,
    /// The host said so (for example, no latent this step).
    External,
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

/// `E = 1 - dot(u, v) / (|u| |v|)` with `u = current - lagged` (in f64) and `v = predicted`, all
/// `L * D` numbers flattened (docs/design.md section 2). Products and sums are in f64.
///
/// The score is [`Score::Undefined`] when `|u| |v|` is 0 or not finite; it is not clamped.
///
/// # Errors
/// `lagged` or `predicted` differ in length from `current`.
pub fn deviation_score(current: &[f32], lagged: &[f32], predicted: &[f32]) -> Result<Score, ShapeError> {
    let n = current.len();
    for (what, got) in [("lagged latent", lagged.len()), ("prediction", predicted.len())] {
        if got != n {
            return Err(ShapeError { what, expected: n, got });
        }
    }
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
    let denom = libm::sqrt(uu.iter().sum()) * libm::sqrt(vv.iter().sum());
    let dot: f64 = dot.iter().sum();
    Ok(if denom == 0.0 {
        Score::Undefined(Undefined::ZeroNorm)
    } else if !denom.is_finite() || !dot.is_finite() {
        Score::Undefined(Undefined::NotFinite)
    } else {
        Score::Defined(1.0 - dot / denom)
    })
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
    fn length_mismatch_is_an_error() {
        let err = deviation_score(&[0.0; 4], &[0.0; 3], &[0.0; 4]).unwrap_err();
        assert_eq!(err, ShapeError { what: "lagged latent", expected: 4, got: 3 });
    }
}
