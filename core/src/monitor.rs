//! The Latent-space Vision Monitor: lag + score + detector + predictor, one call per control step.

use core::fmt;

use crate::config::{ConfigError, DetectorConfig};
use crate::detector::{Detector, Event, Report, ScoreError};
use crate::lag::{LagDims, LatentLag, StorageError};
use crate::score::ShapeError;

/// The latent dynamics model `M(Z_t, a_t) = dZ_hat_{t+k}` the monitor checks execution against.
///
/// The corrector MLP implements it; so can any host model (a test replaying recorded predictions, a
/// linear model, a call into another runtime).
pub trait Predictor {
    /// Why a prediction failed.
    type Error;

    /// Writes the predicted latent change `dZ_hat` (`L * D` floats, row-major) for the latent `z`
    /// (`L * D`) and the executed action `a` (`A`) into `out`.
    ///
    /// # Errors
    /// Whatever the model reports; the monitor then fails the step and stays unchanged.
    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error>;
}

impl<P: Predictor + ?Sized> Predictor for &mut P {
    type Error = P::Error;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        (**self).predict(z, a, out)
    }
}

/// Why [`Monitor::new`] failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MonitorError {
    /// The detector configuration is invalid.
    Config(ConfigError),
    /// The storage is too short for the dimensions.
    Storage(StorageError),
}

impl fmt::Display for MonitorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Config(e) => write!(f, "invalid detector configuration: {e}"),
            Self::Storage(e) => e.fmt(f),
        }
    }
}

impl core::error::Error for MonitorError {}

/// Why a [`Monitor::step`] failed. The monitor is exactly as it was before the call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepError<E> {
    /// The latent or the action has the wrong length.
    Shape(ShapeError),
    /// `Z_t[index]` is NaN or infinite.
    NonFiniteLatent {
        /// Flat index into `Z_t`.
        index: usize,
    },
    /// `a_t[index]` is NaN or infinite.
    NonFiniteAction {
        /// Index into `a_t`.
        index: usize,
    },
    /// The predictor failed.
    Predictor(E),
    /// The storage no longer holds the slots its dimensions need. Cannot happen for storage checked by
    /// [`Monitor::new`]; reported instead of panicking, should it ever.
    Storage,
    /// The detector refused the score (cannot happen for scores this monitor computes, which lie in
    /// `[0, 2]`; kept so that no path can panic).
    Score(ScoreErrorKind),
}

/// [`ScoreError`] without its payload, so that [`StepError`] stays `Eq`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScoreErrorKind {
    /// See [`ScoreError::NotFinite`].
    NotFinite,
    /// See [`ScoreError::OutOfRange`].
    OutOfRange,
}

impl From<ScoreError> for ScoreErrorKind {
    fn from(e: ScoreError) -> Self {
        match e {
            ScoreError::NotFinite(_) => Self::NotFinite,
            ScoreError::OutOfRange(_) => Self::OutOfRange,
        }
    }
}

impl<E: fmt::Display> fmt::Display for StepError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shape(e) => e.fmt(f),
            Self::NonFiniteLatent { index } => write!(f, "latent value {index} is not finite"),
            Self::NonFiniteAction { index } => write!(f, "action value {index} is not finite"),
            Self::Predictor(e) => write!(f, "predictor failed: {e}"),
            Self::Score(kind) => write!(f, "the detector refused the score ({kind:?})"),
            Self::Storage => f.write_str("the monitor storage is shorter than its dimensions need"),
        }
    }
}

impl<E: fmt::Debug + fmt::Display> core::error::Error for StepError<E> {}

/// What Online Gradient Guidance needs after an Interrupt at step `t` (docs/design.md sections 4 and 6).
///
/// `target = dZ_exp - dZ_dev` is the latent change that would bring execution back on the predicted
/// course: the guided replan steers `M(Z_t, a_hat)` towards it.
#[derive(Clone, Copy, Debug)]
pub struct Guidance<'a> {
    /// `Z_t`, the latent at the Interrupt.
    pub latent: &'a [f32],
    /// `dZ_exp`: the prediction made at the last stable step `t - k` for step `t`.
    pub expected: &'a [f32],
    /// `dZ_dev = Z_t - Z_{t-k}` (f32).
    pub deviation: &'a [f32],
    /// `dZ_corr = dZ_exp - dZ_dev` (f32).
    pub target: &'a [f32],
}

/// The Latent-space Vision Monitor over storage of type `S`, with a detector window capacity `W`.
///
/// `S` is `&mut [f32]` or a `static` buffer for a controller with no allocator, or an owned
/// `Vec<f32>` / `Box<[f32]>` for a host that holds one plain struct (any `AsRef<[f32]> + AsMut<[f32]>`
/// of at least [`LagDims::monitor_storage_len`] floats): the lag rings, then `dZ_exp`, `dZ_dev` and the
/// target of the guidance payload.
///
/// Each [`Monitor::step`] validates `(Z_t, a_t)`, scores `Z_t` against the prediction made at `t - k`
/// (applying the configuration's `motion_floor`: a still step has no score), runs the detector, asks
/// the predictor for `dZ_hat_{t+k}` and commits; a failed step changes nothing. Its report carries the
/// score's norms `|Z_t - Z_{t-k}|` and `|dZ_hat|` from step `k` on.
///
/// ```
/// use vla_corrector_core::{DetectorConfig, Event, LagDims, Monitor, Predictor};
///
/// /// A dynamics model: `dZ_hat` for step `t + k` from `(Z_t, a_t)`.
/// struct Model;
/// impl Predictor for Model {
///     type Error = core::convert::Infallible;
///     fn predict(&mut self, _z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
///         out.iter_mut().enumerate().for_each(|(i, o)| *o = a[i % a.len()]);
///         Ok(())
///     }
/// }
///
/// let dims = LagDims::new(2, 4, 8, 2).unwrap(); // k, L, D, A
/// let mut storage = [0.0f32; 288];               // dims.monitor_storage_len() = (2 (k + 1) + 3) L D
/// assert_eq!(storage.len(), dims.monitor_storage_len());
/// let mut monitor = Monitor::<_, _, 15>::new(dims, DetectorConfig::paper(), Model, &mut storage).unwrap();
///
/// let mut z = [0.0f32; 32];
/// for t in 0..40 {
///     let a = [1.0, -1.0];
///     let report = monitor.step(&z, &a).unwrap();
///     if report.event == Event::Interrupt {
///         let g = monitor.guidance().unwrap(); // replan guided towards g.target
///         assert_eq!(g.target.len(), 32);
///     }
///     // The world follows the model until step 30, then moves the other way.
///     let sign = if t < 30 { 1.0 } else { -1.0 };
///     z.iter_mut().enumerate().for_each(|(i, v)| *v += sign * 0.5 * a[i % 2] + 0.01 * ((i * t) % 3) as f32);
/// }
/// assert_eq!(monitor.steps(), 40);
/// // Wrong lengths and NaN are errors that leave the monitor untouched.
/// assert!(monitor.step(&z[..31], &[0.0, 0.0]).is_err());
/// assert!(monitor.step(&z, &[f32::NAN, 0.0]).is_err());
/// assert_eq!(monitor.steps(), 40);
/// ```
#[derive(Clone, Debug)]
pub struct Monitor<P, S, const W: usize> {
    lag: LatentLag<S>,
    detector: Detector<W>,
    predictor: P,
    /// The last successful step fired an Interrupt, so the guidance buffers are current.
    guidance_ready: bool,
}

impl<P: Predictor, S: AsRef<[f32]> + AsMut<[f32]>, const W: usize> Monitor<P, S, W> {
    /// A monitor with no steps, over the first [`LagDims::monitor_storage_len`] floats of `storage`.
    ///
    /// # Errors
    /// Invalid detector configuration, or `storage` too short.
    pub fn new(dims: LagDims, config: DetectorConfig, predictor: P, storage: S) -> Result<Self, MonitorError> {
        let detector = Detector::new(config).map_err(MonitorError::Config)?;
        let (needed, given) = (dims.monitor_storage_len(), storage.as_ref().len());
        if given < needed {
            return Err(MonitorError::Storage(StorageError { needed, given }));
        }
        let lag = LatentLag::new(dims, storage).map_err(MonitorError::Storage)?;
        Ok(Self { lag, detector, predictor, guidance_ready: false })
    }

    /// The predictor and the storage back, for reuse.
    pub fn into_parts(self) -> (P, S) {
        (self.predictor, self.lag.into_storage())
    }

    /// The dimensions.
    #[must_use]
    pub const fn dims(&self) -> LagDims {
        self.lag.dims()
    }

    /// The detector (its configuration and state).
    #[must_use]
    pub const fn detector(&self) -> &Detector<W> {
        &self.detector
    }

    /// The predictor.
    pub const fn predictor(&self) -> &P {
        &self.predictor
    }

    /// The predictor, mutably (for example to run the guided replan with the same corrector).
    pub const fn predictor_mut(&mut self) -> &mut P {
        &mut self.predictor
    }

    /// Successful steps since the last reset: the index `t` of the next step.
    #[must_use]
    pub const fn steps(&self) -> u64 {
        self.lag.steps()
    }

    /// Episode start: no steps, a fresh detector, no guidance.
    pub fn reset(&mut self) {
        self.lag.reset();
        self.detector.reset();
        self.guidance_ready = false;
    }

    /// One control step with the latent `z` (`Z_t`, `L * D`) and the executed action `a` (`a_t`, `A`).
    ///
    /// # Errors
    /// Wrong lengths, non-finite inputs, a failed prediction. The monitor is unchanged.
    pub fn step(&mut self, z: &[f32], a: &[f32]) -> Result<Report, StepError<P::Error>> {
        let dims = self.lag.dims();
        check("latent", z, dims.latent_len()).map_err(|e| match e {
            Check::Shape(s) => StepError::Shape(s),
            Check::NonFinite(index) => StepError::NonFiniteLatent { index },
        })?;
        check("action", a, dims.action()).map_err(|e| match e {
            Check::Shape(s) => StepError::Shape(s),
            Check::NonFinite(index) => StepError::NonFiniteAction { index },
        })?;
        let deviation = self.lag.score(z, self.detector.config().motion_floor).map_err(StepError::Shape)?;
        let mut detector = self.detector;
        let mut report = detector.step(deviation.score).map_err(|e| StepError::Score(e.into()))?;
        report.norms = deviation.norms;

        let (latent_slot, prediction_slot) = self.lag.staging().ok_or(StepError::Storage)?;
        latent_slot.iter_mut().zip(z).for_each(|(slot, z)| *slot = *z); // same length: checked above
        // A non-finite prediction is kept: the score it meets `k` steps later is undefined
        // (docs/design.md section 2).
        self.predictor.predict(z, a, prediction_slot).map_err(StepError::Predictor)?;

        // Everything that can fail has run: commit.
        self.detector = detector;
        self.lag.commit();
        self.guidance_ready = report.event == Event::Interrupt;
        if self.guidance_ready {
            self.write_guidance();
        }
        Ok(report)
    }

    /// Copies `dZ_exp` and fills `deviation = Z_t - Z_{t-k}`, `target = dZ_exp - deviation` for the
    /// step just committed, into the spare floats after the lag, which no staging touches.
    fn write_guidance(&mut self) {
        let n = self.lag.dims().latent_len();
        let (lag, spare) = self.lag.split_spare_mut();
        let (expected_out, rest) = spare.split_at_mut_checked(n).unwrap_or_default();
        let (deviation_out, rest) = rest.split_at_mut_checked(n).unwrap_or_default();
        let target_out = rest.get_mut(..n).unwrap_or_default();
        // An Interrupt needs a defined score, so `Z_{t-k}` and `dZ_exp` exist.
        if let (Some((current, Some(lagged))), Some(expected)) = (lag.last(), lag.last_expected()) {
            let out = expected_out.iter_mut().zip(deviation_out.iter_mut()).zip(target_out.iter_mut());
            for (((exp, dev), tgt), ((c, l), e)) in out.zip(current.iter().zip(lagged).zip(expected)) {
                *exp = *e;
                *dev = c - l;
                *tgt = e - *dev;
            }
        }
    }

    /// The guidance payload of the last step, if it fired an Interrupt; valid until the next step.
    #[must_use]
    pub fn guidance(&self) -> Option<Guidance<'_>> {
        self.guidance_ready.then(|| payload(&self.lag)).flatten()
    }

    /// The guidance payload together with the predictor, mutably: what a guided replan needs at once
    /// (for the corrector, `predictor.session(g.latent, g.target)`), without copying the payload.
    /// `None` when the last step fired no Interrupt.
    pub fn guided(&mut self) -> Option<(Guidance<'_>, &mut P)> {
        let guidance = self.guidance_ready.then(|| payload(&self.lag)).flatten()?;
        Some((guidance, &mut self.predictor))
    }
}

/// `Z_t` of the last step and the payload buffers `(dZ_exp, dZ_dev, target)` in the spare floats.
fn payload<S: AsRef<[f32]>>(lag: &LatentLag<S>) -> Option<Guidance<'_>> {
    let n = lag.dims().latent_len();
    let (latent, _) = lag.last()?;
    let (expected, rest) = lag.spare().split_at_checked(n)?;
    let (deviation, rest) = rest.split_at_checked(n)?;
    Some(Guidance { latent, expected, deviation, target: rest.get(..n)? })
}

enum Check {
    Shape(ShapeError),
    NonFinite(usize),
}

fn check(what: &'static str, values: &[f32], expected: usize) -> Result<(), Check> {
    if values.len() != expected {
        return Err(Check::Shape(ShapeError { what, expected, got: values.len() }));
    }
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Check::NonFinite(index)),
        None => Ok(()),
    }
}
