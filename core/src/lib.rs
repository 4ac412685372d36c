//! # vla-corrector-core
//!
//! VLA-Corrector's detect-and-correct core as a `#![no_std]`, allocation-free library: it watches how
//! a policy's visual latents `Z_t` evolve against what a dynamics predictor expected, says when an
//! action chunk has gone stale, and guides the replan that follows with the corrector MLP's gradient
//! (Online Gradient Guidance).
//!
//! One control step `t` (docs/design.md section 1):
//!
//! ```text
//! Z_t, a_t ──► LatentLag: Z_{t-k}, dZ_hat made at t-k ──► E_t = 1 - cos(dZ_hat, Z_t - Z_{t-k})
//!          ──► Detector (median/MAD window, hysteresis, cooldown) ──► Report { event: Interrupt? }
//!          ──► Predictor M(Z_t, a_t) = dZ_hat for t+k ──► LatentLag
//! ```
//!
//! * [`Detector`]: the event-triggered truncation state machine of docs/design.md section 3, with a window
//!   capacity fixed at compile time and every option validated at construction ([`DetectorConfig`]).
//! * [`deviation_score`]: the cosine deviation score of docs/design.md section 2, accumulated in f64
//!   (in compensated f32 with the feature `score-f32`: [`Arithmetic`]); [`deviation`]: the same with
//!   its norms and the optional motion floor ([`Undefined::Still`]).
//! * [`LatentLag`]: `Z_{t-k} ..= Z_t` and the pending predictions over storage of the caller's type
//!   (`&mut [f32]`, a `static` buffer, a `Vec<f32>`: any `AsRef<[f32]> + AsMut<[f32]>`).
//! * [`Monitor`]: lag + detector + a [`Predictor`], one [`Monitor::step`] per control step, and the
//!   [`Guidance`] payload for Online Gradient Guidance after an Interrupt.
//! * [`corrector`]: the corrector MLP `M(Z, a) = dZ_hat` of docs/design.md section 5 ([`Corrector`]: forward,
//!   the input gradient of the OGG loss, guided sessions and Euler loops) over borrowed or owned
//!   weights ([`WeightSource`]), and as a [`Predictor`] ([`CorrectorPredictor`]); [`kernels`]: its
//!   matrix products (run-time AVX-512).
//!
//! Nothing here allocates, performs I/O or panics on any input: every failure is an error value, and a
//! call that fails leaves the state exactly as it was. No panic path is reachable from the C ABI or
//! from a bare-metal build: the workspace's tests check both at link time.
//!
//! ```
//! use vla_corrector_core::{Detector, DetectorConfig, Score, Event};
//!
//! let mut detector = Detector::<15>::new(DetectorConfig::paper()).unwrap();
//! let mut interrupts = 0;
//! for t in 0..60 {
//!     // On track: small scores; from step 40 on the execution drifts.
//!     let score = if t < 40 { 0.10 + 0.01 * ((t * 7) % 5) as f64 } else { 0.9 };
//!     let report = detector.step(Score::Defined(score)).unwrap();
//!     if report.event == Event::Interrupt {
//!         interrupts += 1;
//!     }
//! }
//! assert_eq!(interrupts, 1);
//! ```
#![no_std]
#![deny(missing_docs, unsafe_code)]
#![warn(clippy::pedantic)]
#![allow(clippy::module_name_repetitions, clippy::cast_precision_loss)]

#[cfg(feature = "std")]
extern crate std;

mod config;
pub mod corrector;
mod detector;
mod lag;
mod monitor;
mod score;
mod window;
// The SIMD kernels need `unsafe` (raw-pointer loads behind run-time CPU detection); every block
// there carries a `// SAFETY:` comment.
#[allow(unsafe_code)]
pub mod kernels;

pub use config::{ConfigError, CounterRule, DetectorConfig, HardRetrigger, HistoryMode, MAX_MAGNITUDE};
pub use corrector::{
    ChunkShape, Corrector, CorrectorConfig, CorrectorConfigError, CorrectorError, CorrectorPredictor, CorrectorWeights,
    GuideError, GuideStep, GuidedSession, OggSchedule, TensorSource, TensorView, WeightSource, WeightsError,
};
#[cfg(feature = "std")]
pub use corrector::{LoadError, LoadedCorrector};
pub use detector::{Detector, Event, Report, ScoreError, State};
pub use kernels::{Blocked, Matmul};
pub use lag::{DimsError, LagDims, LatentLag, StorageError};
pub use monitor::{Guidance, Monitor, MonitorError, Predictor, ScoreErrorKind, StepError};
pub use score::{
    Arithmetic, COMPENSATED_F32_BOUND, Deviation, Norms, Score, ShapeError, Undefined, deviation, deviation_score,
    deviation_with,
};
