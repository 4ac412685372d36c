//! C ABI of `vla-corrector-core`: the detector and the monitor as opaque handles that live in memory
//! the caller provides, so the library never allocates.
//!
//! Every function that can fail checks its pointers and lengths and returns a [`VlacStatus`]; on any
//! status other than [`VlacStatus::VlacOk`] nothing was changed. The `*_size` / `*_align` queries return
//! `size_t`, [`vlac_status_message`] a static string. No panic path is reachable from any exported
//! function (`tests/c_abi.rs` links the library with the feature `panic-never` to prove it). The header `include/vla_corrector.h` is generated
//! from this file by cbindgen.
//!
//! ```c
//! VlacConfig cfg;
//! vlac_config_paper(&cfg);
//! _Alignas(16) unsigned char mem[4096];            /* >= vlac_detector_size(), vlac_detector_align() */
//! VlacDetector *det;
//! if (vlac_detector_init(mem, sizeof mem, &cfg, &det) != VLAC_OK) abort();
//! VlacReport r;
//! vlac_detector_step(det, true, 0.12, &r);
//! if (r.event == VLAC_EVENT_INTERRUPT) { /* drop the action queue, replan guided */ }
//! ```
#![no_std]
#![deny(missing_docs)]
#![allow(non_camel_case_types)]

use core::ffi::{c_char, c_int, c_void};
use core::mem::{align_of, size_of};
use core::ptr;
use core::slice;

use vla_corrector_core::{
    CounterRule, Detector, DetectorConfig, Event, HardRetrigger, HistoryMode, LagDims, Monitor, MonitorError,
    Predictor, Report, Score, State, StepError, Undefined,
};

/// History capacity of the detectors behind this ABI: the largest `window` accepted.
pub const VLAC_DETECTOR_CAPACITY: u32 = 64;
const CAPACITY: usize = VLAC_DETECTOR_CAPACITY as usize;

/// `counter_rule`: the counter stays unchanged between `T_off` and `T_on`.
pub const VLAC_COUNTER_HYSTERESIS: u32 = 0;
/// `counter_rule`: the counter is reset whenever the score is not over `T_on`.
pub const VLAC_COUNTER_CONSECUTIVE: u32 = 1;

/// What a call did.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VlacStatus {
    /// Success.
    VlacOk = 0,
    /// A required pointer is null.
    VlacErrNull = 1,
    /// The handle memory is smaller than `*_size()`.
    VlacErrMemoryTooSmall = 2,
    /// The handle memory or the storage is not aligned as required.
    VlacErrMisaligned = 3,
    /// The configuration is invalid (see docs/design.md section 3).
    VlacErrConfig = 4,
    /// A dimension is zero or the sizes overflow.
    VlacErrDims = 5,
    /// The float storage is shorter than `vlac_monitor_storage_len`.
    VlacErrStorageTooSmall = 6,
    /// A latent or action has the wrong length.
    VlacErrLength = 7,
    /// A latent value is NaN or infinite.
    VlacErrNonfiniteLatent = 8,
    /// An action value is NaN or infinite.
    VlacErrNonfiniteAction = 9,
    /// The predictor callback returned non-zero.
    VlacErrPredictor = 10,
    /// A defined score is NaN, infinite, or larger in magnitude than 1e100.
    VlacErrScore = 11,
    /// No guidance: the last step did not fire an Interrupt.
    VlacNoGuidance = 12,
}

/// Detector state.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VlacState {
    /// Fewer than `min_scores` defined scores so far.
    VlacStateWarmup = 0,
    /// On track.
    VlacStateNormal = 1,
    /// After an Interrupt, until `reset_steps` scores under `T_off`.
    VlacStateAlert = 2,
}

/// Step event.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VlacEvent {
    /// Nothing happened.
    VlacEventNone = 0,
    /// Drop the remaining actions and replan (guided) now.
    VlacEventInterrupt = 1,
    /// The Alert ended.
    VlacEventRecovered = 2,
}

/// Why a score is undefined (`VLAC_SCORE_DEFINED` when it is not).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VlacScoreKind {
    /// The score is defined: `score` holds it.
    VlacScoreDefined = 0,
    /// `t < k`: no prediction for this step yet.
    VlacScoreBeforeLag = 1,
    /// No motion or a zero prediction.
    VlacScoreZeroNorm = 2,
    /// The norms are not finite.
    VlacScoreNotFinite = 3,
    /// The caller passed no score.
    VlacScoreExternal = 4,
    /// Stillness: both norms are under the configured `motion_floor`.
    VlacScoreStill = 5,
}

/// Every detector option of docs/design.md section 3. Fill it with `vlac_config_paper` or
/// `vlac_config_reference_eval` and adjust.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct VlacConfig {
    /// History values the thresholds use, `1 ..= VLAC_DETECTOR_CAPACITY`.
    pub window: u32,
    /// `T_on = max(floor, M + lambda_on * MAD)`.
    pub lambda_on: f64,
    /// `T_off = min(T_on, max(floor, M + lambda_off * MAD))`, `lambda_off <= lambda_on`.
    pub lambda_off: f64,
    /// `MAD = max(mad_min, mad_scale * median(|x - M|))`.
    pub mad_scale: f64,
    /// Lower bound of the MAD.
    pub mad_min: f64,
    /// Lower bound of both thresholds.
    pub floor: f64,
    /// Defined scores before the first one that can trigger.
    pub min_scores: u32,
    /// Thresholds reported in warm-up (may be `INFINITY`).
    pub warmup_threshold: f64,
    /// Smoothing factor in `(0, 1]`, 1 = off.
    pub ewma_alpha: f64,
    /// The current value is in its own window.
    pub window_includes_current: bool,
    /// Push `min(e, T_on)` while in Alert (needs `window_includes_current` false).
    pub clip_history_in_alert: bool,
    /// `VLAC_COUNTER_HYSTERESIS` or `VLAC_COUNTER_CONSECUTIVE`.
    pub counter_rule: u32,
    /// "Over" means `e > T_on + trigger_margin`.
    pub trigger_margin: f64,
    /// Over-count that triggers, at least 1.
    pub patience: u32,
    /// Jump rule threshold; `INFINITY` = off.
    pub jump_trigger: f64,
    /// Scores under `T_off` that end an Alert, at least 1.
    pub reset_steps: u32,
    /// Defined steps after a trigger in which only the hard rule triggers.
    pub cooldown: u32,
    /// Hard retrigger margin over `T_on` (ignored when `hard_steps` is 0).
    pub hard_margin: f64,
    /// Hard retrigger steps; 0 = off.
    pub hard_steps: u32,
    /// Motion floor `m`: a monitor step whose `motion_norm` and `prediction_norm` are both `< m` has
    /// no score (`VLAC_SCORE_STILL`); finite, `>= 0`; 0 = off (cuts nothing), the presets' value.
    pub motion_floor: f64,
}

/// What a step decided.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct VlacReport {
    /// Whether `score` holds a defined score, or why not.
    pub score_kind: VlacScoreKind,
    /// `E_t` when defined, NaN otherwise.
    pub score: f64,
    /// Smoothed score `e_t` (the last one on an undefined step); NaN before any defined score.
    pub smoothed: f64,
    /// Trigger threshold.
    pub t_on: f64,
    /// Release threshold, `<= t_on`.
    pub t_off: f64,
    /// Over-counter after the step.
    pub counter: u32,
    /// State after the step.
    pub state: VlacState,
    /// The step's event.
    pub event: VlacEvent,
    /// `|Z_t - Z_{t-k}|` of the score (monitor steps from `t = k` on); NaN when none was computed.
    pub motion_norm: f64,
    /// `|dZ_hat|` of the score (monitor steps from `t = k` on); NaN when none was computed.
    pub prediction_norm: f64,
}

/// The Online Gradient Guidance payload after an Interrupt; the pointers stay valid until the next
/// call on the monitor.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct VlacGuidance {
    /// `Z_t`.
    pub latent: *const f32,
    /// `dZ_exp`, the prediction made at `t - k` for `t`.
    pub expected: *const f32,
    /// `dZ_dev = Z_t - Z_{t-k}`.
    pub deviation: *const f32,
    /// `dZ_exp - dZ_dev`.
    pub target: *const f32,
    /// Floats in each array (`L * D`).
    pub len: usize,
}

/// The predictor callback: write `M(z, a)` (`out_len = L * D` floats) and return 0, or return non-zero
/// to fail the step.
pub type VlacPredictFn = Option<
    unsafe extern "C" fn(
        ctx: *mut c_void,
        z: *const f32,
        z_len: usize,
        a: *const f32,
        a_len: usize,
        out: *mut f32,
        out_len: usize,
    ) -> c_int,
>;

/// Opaque detector handle.
pub struct VlacDetector(Detector<CAPACITY>);

/// Opaque monitor handle.
pub struct VlacMonitor(Monitor<CallbackPredictor, &'static mut [f32], CAPACITY>);

/// A predictor that calls back into C.
struct CallbackPredictor {
    predict: unsafe extern "C" fn(*mut c_void, *const f32, usize, *const f32, usize, *mut f32, usize) -> c_int,
    ctx: *mut c_void,
}

impl Predictor for CallbackPredictor {
    type Error = c_int;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), c_int> {
        // SAFETY: the pointers and lengths come from live slices; the caller of `vlac_monitor_init`
        // promised that the callback reads at most `*_len` floats and writes at most `out_len`.
        let code =
            unsafe { (self.predict)(self.ctx, z.as_ptr(), z.len(), a.as_ptr(), a.len(), out.as_mut_ptr(), out.len()) };
        if code == 0 { Ok(()) } else { Err(code) }
    }
}

fn to_config(c: &VlacConfig) -> Result<DetectorConfig, VlacStatus> {
    let history = match (c.window_includes_current, c.clip_history_in_alert) {
        (true, false) => HistoryMode::IncludesCurrent,
        (false, false) => HistoryMode::ExcludesCurrent,
        (false, true) => HistoryMode::ExcludesCurrentClipInAlert,
        (true, true) => return Err(VlacStatus::VlacErrConfig),
    };
    let counter_rule = match c.counter_rule {
        VLAC_COUNTER_HYSTERESIS => CounterRule::Hysteresis,
        VLAC_COUNTER_CONSECUTIVE => CounterRule::Consecutive,
        _ => return Err(VlacStatus::VlacErrConfig),
    };
    let jump_trigger = if c.jump_trigger == f64::INFINITY { None } else { Some(c.jump_trigger) };
    let hard_retrigger = (c.hard_steps > 0).then_some(HardRetrigger { margin: c.hard_margin, steps: c.hard_steps });
    let config = DetectorConfig {
        window: c.window as usize,
        lambda_on: c.lambda_on,
        lambda_off: c.lambda_off,
        mad_scale: c.mad_scale,
        mad_min: c.mad_min,
        floor: c.floor,
        min_scores: c.min_scores,
        warmup_threshold: c.warmup_threshold,
        ewma_alpha: c.ewma_alpha,
        history,
        counter_rule,
        trigger_margin: c.trigger_margin,
        patience: c.patience,
        jump_trigger,
        reset_steps: c.reset_steps,
        cooldown: c.cooldown,
        hard_retrigger,
        // 0 cuts nothing (`|u| < 0` never holds): it is the floor off.
        motion_floor: (c.motion_floor != 0.0).then_some(c.motion_floor),
    };
    config.validate(CAPACITY).map_err(|_| VlacStatus::VlacErrConfig)?;
    Ok(config)
}

fn from_config(c: &DetectorConfig) -> VlacConfig {
    VlacConfig {
        // Presets have small windows; saturate rather than wrap for any other.
        window: u32::try_from(c.window).unwrap_or(u32::MAX),
        lambda_on: c.lambda_on,
        lambda_off: c.lambda_off,
        mad_scale: c.mad_scale,
        mad_min: c.mad_min,
        floor: c.floor,
        min_scores: c.min_scores,
        warmup_threshold: c.warmup_threshold,
        ewma_alpha: c.ewma_alpha,
        window_includes_current: c.history.includes_current(),
        clip_history_in_alert: c.history.clips_in_alert(),
        counter_rule: match c.counter_rule {
            CounterRule::Hysteresis => VLAC_COUNTER_HYSTERESIS,
            CounterRule::Consecutive => VLAC_COUNTER_CONSECUTIVE,
        },
        trigger_margin: c.trigger_margin,
        patience: c.patience,
        jump_trigger: c.jump_trigger.unwrap_or(f64::INFINITY),
        reset_steps: c.reset_steps,
        cooldown: c.cooldown,
        hard_margin: c.hard_retrigger.map_or(f64::INFINITY, |h| h.margin),
        hard_steps: c.hard_retrigger.map_or(0, |h| h.steps),
        motion_floor: c.motion_floor.unwrap_or(0.0),
    }
}

fn to_report(r: &Report) -> VlacReport {
    let (score_kind, score) = match r.score {
        Score::Defined(v) => (VlacScoreKind::VlacScoreDefined, v),
        Score::Undefined(Undefined::BeforeLag) => (VlacScoreKind::VlacScoreBeforeLag, f64::NAN),
        Score::Undefined(Undefined::ZeroNorm) => (VlacScoreKind::VlacScoreZeroNorm, f64::NAN),
        Score::Undefined(Undefined::NotFinite) => (VlacScoreKind::VlacScoreNotFinite, f64::NAN),
        Score::Undefined(Undefined::External) => (VlacScoreKind::VlacScoreExternal, f64::NAN),
        Score::Undefined(Undefined::Still) => (VlacScoreKind::VlacScoreStill, f64::NAN),
    };
    VlacReport {
        score_kind,
        score,
        smoothed: r.smoothed.unwrap_or(f64::NAN),
        t_on: r.t_on,
        t_off: r.t_off,
        counter: r.counter,
        state: match r.state {
            State::Warmup => VlacState::VlacStateWarmup,
            State::Normal => VlacState::VlacStateNormal,
            State::Alert => VlacState::VlacStateAlert,
        },
        event: match r.event {
            Event::None => VlacEvent::VlacEventNone,
            Event::Interrupt => VlacEvent::VlacEventInterrupt,
            Event::Recovered => VlacEvent::VlacEventRecovered,
        },
        motion_norm: r.norms.map_or(f64::NAN, |n| n.motion),
        prediction_norm: r.norms.map_or(f64::NAN, |n| n.prediction),
    }
}

/// Checks that `mem` can hold a `T`.
fn check_memory<T>(mem: *mut c_void, mem_len: usize) -> Result<*mut T, VlacStatus> {
    if mem.is_null() {
        Err(VlacStatus::VlacErrNull)
    } else if mem_len < size_of::<T>() {
        Err(VlacStatus::VlacErrMemoryTooSmall)
    } else if !mem.cast::<T>().is_aligned() {
        Err(VlacStatus::VlacErrMisaligned)
    } else {
        Ok(mem.cast())
    }
}

/// A shared slice from a C pointer and length; an empty slice for length 0 (any pointer).
///
/// # Safety
/// Unless `len` is 0, `p` must point to `len` readable floats that stay valid for `'a`.
unsafe fn floats<'a>(p: *const f32, len: usize) -> Result<&'a [f32], VlacStatus> {
    if len == 0 {
        Ok(&[])
    } else if p.is_null() {
        Err(VlacStatus::VlacErrNull)
    } else if !p.is_aligned() {
        Err(VlacStatus::VlacErrMisaligned)
    } else {
        // SAFETY: non-null and aligned, and the caller promised `len` readable floats.
        Ok(unsafe { slice::from_raw_parts(p, len) })
    }
}

/// Writes the `paper` preset (docs/design.md section 3) into `out`.
///
/// # Safety
/// `out` is null or points to a writable `VlacConfig`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_config_paper(out: *mut VlacConfig) -> VlacStatus {
    // SAFETY: `as_mut` checks null; the caller promised a writable config otherwise.
    match unsafe { out.as_mut() } {
        Some(out) => {
            *out = from_config(&DetectorConfig::paper());
            VlacStatus::VlacOk
        }
        None => VlacStatus::VlacErrNull,
    }
}

/// Writes the `reference_eval` preset (docs/design.md section 3) into `out`.
///
/// # Safety
/// `out` is null or points to a writable `VlacConfig`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_config_reference_eval(out: *mut VlacConfig) -> VlacStatus {
    // SAFETY: as in `vlac_config_paper`.
    match unsafe { out.as_mut() } {
        Some(out) => {
            *out = from_config(&DetectorConfig::reference_eval());
            VlacStatus::VlacOk
        }
        None => VlacStatus::VlacErrNull,
    }
}

/// Bytes of memory a detector handle needs.
#[unsafe(no_mangle)]
pub extern "C" fn vlac_detector_size() -> usize {
    size_of::<VlacDetector>()
}

/// Alignment in bytes the memory of a detector handle needs.
#[unsafe(no_mangle)]
pub extern "C" fn vlac_detector_align() -> usize {
    align_of::<VlacDetector>()
}

/// Builds a detector in `mem` (`mem_len >= vlac_detector_size()`, aligned to `vlac_detector_align()`)
/// and points `*out` at it. The handle owns no resources: to dispose of it, stop using the memory.
///
/// # Safety
/// `mem` must be writable for `mem_len` bytes and stay valid while the handle is used; `config` and
/// `out` must be null or valid.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_detector_init(
    mem: *mut c_void,
    mem_len: usize,
    config: *const VlacConfig,
    out: *mut *mut VlacDetector,
) -> VlacStatus {
    // SAFETY: null-checked by `as_ref`; the caller promised a valid config otherwise.
    let (Some(config), false) = (unsafe { config.as_ref() }, out.is_null()) else {
        return VlacStatus::VlacErrNull;
    };
    let place = match check_memory::<VlacDetector>(mem, mem_len) {
        Ok(place) => place,
        Err(status) => return status,
    };
    let detector = match to_config(config).map(Detector::new) {
        Ok(Ok(detector)) => detector,
        _ => return VlacStatus::VlacErrConfig,
    };
    // SAFETY: `place` is non-null, aligned and large enough (checked), and writable (caller); `out`
    // is non-null and writable.
    unsafe {
        ptr::write(place, VlacDetector(detector));
        *out = place;
    }
    VlacStatus::VlacOk
}

/// One detector step with a defined score (`defined` true) or an undefined one; writes the report.
///
/// # Safety
/// `detector` must come from `vlac_detector_init`; `out` must be null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_detector_step(
    detector: *mut VlacDetector,
    defined: bool,
    score: f64,
    out: *mut VlacReport,
) -> VlacStatus {
    // SAFETY: null-checked; otherwise valid by the caller's promise.
    let (Some(detector), Some(out)) = (unsafe { detector.as_mut() }, unsafe { out.as_mut() }) else {
        return VlacStatus::VlacErrNull;
    };
    let score = if defined { Score::Defined(score) } else { Score::Undefined(Undefined::External) };
    match detector.0.step(score) {
        Ok(report) => {
            *out = to_report(&report);
            VlacStatus::VlacOk
        }
        Err(_) => VlacStatus::VlacErrScore,
    }
}

/// Resets the detector to its state after `vlac_detector_init` (episode start).
///
/// # Safety
/// `detector` must be null or come from `vlac_detector_init`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_detector_reset(detector: *mut VlacDetector) -> VlacStatus {
    // SAFETY: null-checked; otherwise valid by the caller's promise.
    match unsafe { detector.as_mut() } {
        Some(d) => {
            d.0.reset();
            VlacStatus::VlacOk
        }
        None => VlacStatus::VlacErrNull,
    }
}

/// Bytes of memory a monitor handle needs.
#[unsafe(no_mangle)]
pub extern "C" fn vlac_monitor_size() -> usize {
    size_of::<VlacMonitor>()
}

/// Alignment in bytes the memory of a monitor handle needs.
#[unsafe(no_mangle)]
pub extern "C" fn vlac_monitor_align() -> usize {
    align_of::<VlacMonitor>()
}

/// Floats of storage a monitor with prediction interval `k`, `tokens x dim` latents and `action`
/// action dims needs: `(2 (k + 1) + 3) tokens dim`.
///
/// # Safety
/// `out` must be null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_monitor_storage_len(
    k: usize,
    tokens: usize,
    dim: usize,
    action: usize,
    out: *mut usize,
) -> VlacStatus {
    // SAFETY: null-checked; otherwise writable by the caller's promise.
    let Some(out) = (unsafe { out.as_mut() }) else { return VlacStatus::VlacErrNull };
    match LagDims::new(k, tokens, dim, action) {
        Ok(dims) => {
            *out = dims.monitor_storage_len();
            VlacStatus::VlacOk
        }
        Err(_) => VlacStatus::VlacErrDims,
    }
}

/// Builds a monitor in `mem` over the float `storage` and points `*out` at it. `predict(ctx, ...)` is
/// called once per successful step with `Z_t` and `a_t`.
///
/// # Safety
/// `mem` must be writable for `mem_len` bytes, `storage` for `storage_len` floats; both must stay valid
/// and untouched by the caller while the handle is used. `predict` must read and write only within
/// the lengths it is given. `config` and `out` must be null or valid.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_monitor_init(
    mem: *mut c_void,
    mem_len: usize,
    storage: *mut f32,
    storage_len: usize,
    k: usize,
    tokens: usize,
    dim: usize,
    action: usize,
    config: *const VlacConfig,
    predict: VlacPredictFn,
    ctx: *mut c_void,
    out: *mut *mut VlacMonitor,
) -> VlacStatus {
    // SAFETY: null-checked by `as_ref`; otherwise valid by the caller's promise.
    let (Some(config), Some(predict), false, false) =
        (unsafe { config.as_ref() }, predict, out.is_null(), storage.is_null())
    else {
        return VlacStatus::VlacErrNull;
    };
    if !storage.is_aligned() {
        return VlacStatus::VlacErrMisaligned;
    }
    let place = match check_memory::<VlacMonitor>(mem, mem_len) {
        Ok(place) => place,
        Err(status) => return status,
    };
    let Ok(dims) = LagDims::new(k, tokens, dim, action) else { return VlacStatus::VlacErrDims };
    let config = match to_config(config) {
        Ok(config) => config,
        Err(status) => return status,
    };
    // SAFETY: non-null and aligned (checked); the caller promised `storage_len` writable floats that
    // outlive the handle and that nothing else touches, which is what `'static` stands for here.
    let storage: &'static mut [f32] = unsafe { slice::from_raw_parts_mut(storage, storage_len) };
    let monitor = match Monitor::new(dims, config, CallbackPredictor { predict, ctx }, storage) {
        Ok(monitor) => monitor,
        Err(MonitorError::Config(_)) => return VlacStatus::VlacErrConfig,
        Err(MonitorError::Storage(_)) => return VlacStatus::VlacErrStorageTooSmall,
    };
    // SAFETY: `place` is non-null, aligned and large enough (checked) and writable (caller); `out` is
    // non-null and writable.
    unsafe {
        ptr::write(place, VlacMonitor(monitor));
        *out = place;
    }
    VlacStatus::VlacOk
}

/// One control step with `Z_t` (`z_len = L * D` floats) and the executed action `a_t` (`a_len = A`);
/// writes the report. On an error status the monitor is unchanged and `out` is not written.
///
/// # Safety
/// `monitor` must come from `vlac_monitor_init`; `z` and `a` must point to `z_len` and `a_len` floats;
/// `out` must be null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_monitor_step(
    monitor: *mut VlacMonitor,
    z: *const f32,
    z_len: usize,
    a: *const f32,
    a_len: usize,
    out: *mut VlacReport,
) -> VlacStatus {
    // SAFETY: null-checked; otherwise valid by the caller's promise.
    let (Some(monitor), Some(out)) = (unsafe { monitor.as_mut() }, unsafe { out.as_mut() }) else {
        return VlacStatus::VlacErrNull;
    };
    // SAFETY: the caller promised `z_len` and `a_len` readable floats.
    let (z, a) = match (unsafe { floats(z, z_len) }, unsafe { floats(a, a_len) }) {
        (Ok(z), Ok(a)) => (z, a),
        (Err(status), _) | (_, Err(status)) => return status,
    };
    match monitor.0.step(z, a) {
        Ok(report) => {
            *out = to_report(&report);
            VlacStatus::VlacOk
        }
        Err(StepError::Shape(_)) => VlacStatus::VlacErrLength,
        Err(StepError::NonFiniteLatent { .. }) => VlacStatus::VlacErrNonfiniteLatent,
        Err(StepError::NonFiniteAction { .. }) => VlacStatus::VlacErrNonfiniteAction,
        Err(StepError::Predictor(_)) => VlacStatus::VlacErrPredictor,
        Err(StepError::Score(_)) => VlacStatus::VlacErrScore,
        Err(StepError::Storage) => VlacStatus::VlacErrStorageTooSmall,
    }
}

/// Resets the monitor (episode start): no steps, a fresh detector, no guidance.
///
/// # Safety
/// `monitor` must be null or come from `vlac_monitor_init`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_monitor_reset(monitor: *mut VlacMonitor) -> VlacStatus {
    // SAFETY: null-checked; otherwise valid by the caller's promise.
    match unsafe { monitor.as_mut() } {
        Some(m) => {
            m.0.reset();
            VlacStatus::VlacOk
        }
        None => VlacStatus::VlacErrNull,
    }
}

/// Writes the guidance payload of the last step into `out`, or returns `VLAC_NO_GUIDANCE` when that
/// step fired no Interrupt.
///
/// # Safety
/// `monitor` must come from `vlac_monitor_init`; `out` must be null or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn vlac_monitor_guidance(monitor: *const VlacMonitor, out: *mut VlacGuidance) -> VlacStatus {
    // SAFETY: null-checked; otherwise valid by the caller's promise.
    let (Some(monitor), Some(out)) = (unsafe { monitor.as_ref() }, unsafe { out.as_mut() }) else {
        return VlacStatus::VlacErrNull;
    };
    match monitor.0.guidance() {
        Some(g) => {
            *out = VlacGuidance {
                latent: g.latent.as_ptr(),
                expected: g.expected.as_ptr(),
                deviation: g.deviation.as_ptr(),
                target: g.target.as_ptr(),
                len: g.target.len(),
            };
            VlacStatus::VlacOk
        }
        None => VlacStatus::VlacNoGuidance,
    }
}

/// Every status, in discriminant order.
const STATUSES: [VlacStatus; 13] = [
    VlacStatus::VlacOk,
    VlacStatus::VlacErrNull,
    VlacStatus::VlacErrMemoryTooSmall,
    VlacStatus::VlacErrMisaligned,
    VlacStatus::VlacErrConfig,
    VlacStatus::VlacErrDims,
    VlacStatus::VlacErrStorageTooSmall,
    VlacStatus::VlacErrLength,
    VlacStatus::VlacErrNonfiniteLatent,
    VlacStatus::VlacErrNonfiniteAction,
    VlacStatus::VlacErrPredictor,
    VlacStatus::VlacErrScore,
    VlacStatus::VlacNoGuidance,
];

/// A static, NUL-terminated English description of a status code (any `int`: unknown codes are said
/// to be unknown).
#[unsafe(no_mangle)]
pub extern "C" fn vlac_status_message(status: c_int) -> *const c_char {
    let known = STATUSES.iter().find(|s| **s as c_int == status);
    let text: &'static [u8] = match known.copied().unwrap_or(VlacStatus::VlacOk) {
        _ if known.is_none() => b"unknown status code\0",
        VlacStatus::VlacOk => b"ok\0",
        VlacStatus::VlacErrNull => b"a required pointer is null\0",
        VlacStatus::VlacErrMemoryTooSmall => b"handle memory is smaller than the *_size() function reports\0",
        VlacStatus::VlacErrMisaligned => b"memory or storage is not aligned as required\0",
        VlacStatus::VlacErrConfig => b"invalid detector configuration\0",
        VlacStatus::VlacErrDims => b"a dimension is zero or the sizes overflow\0",
        VlacStatus::VlacErrStorageTooSmall => b"storage is shorter than vlac_monitor_storage_len reports\0",
        VlacStatus::VlacErrLength => b"a latent or action has the wrong length\0",
        VlacStatus::VlacErrNonfiniteLatent => b"a latent value is NaN or infinite\0",
        VlacStatus::VlacErrNonfiniteAction => b"an action value is NaN or infinite\0",
        VlacStatus::VlacErrPredictor => b"the predictor callback failed\0",
        VlacStatus::VlacErrScore => b"the score is NaN, infinite or larger than 1e100 in magnitude\0",
        VlacStatus::VlacNoGuidance => b"no guidance: the last step fired no interrupt\0",
    };
    text.as_ptr().cast()
}

/// Check build only (feature `panic-probe`): an exported function with a reachable panic (an index
/// the compiler cannot prove in bounds), the control that shows the `panic-never` link check fails
/// when it should. Not in the header; never ship this build.
#[cfg(feature = "panic-probe")]
#[unsafe(no_mangle)]
pub extern "C" fn vlac_panic_probe(index: usize) -> u8 {
    b"probe"[index]
}

/// The panic handler of a `no_std` build. The core returns errors as values and no panic path is
/// reachable from an exported function (`tests/c_abi.rs` proves it at link time with the feature
/// `panic-never`); should one be reached anyway, the process stops the way C stops, never unwinding
/// into C frames. Builds in which the core links `std` (its feature `std`, however it was enabled) use
/// std's handler instead: the build script sets `vlac_core_std` then.
#[cfg(all(not(test), not(vlac_core_std), not(feature = "panic-never")))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    unsafe extern "C" {
        fn abort() -> !;
    }
    // SAFETY: `abort` is the C library's, which every program linking this library has.
    unsafe { abort() }
}

/// The panic handler of the `panic-never` check: it calls a symbol that exists nowhere, so a program
/// linked with `--gc-sections` against this library fails to link exactly when some exported function
/// can reach a panic (the `no-panic` / `panic-never` technique). Never ship this build.
#[cfg(all(not(test), not(vlac_core_std), feature = "panic-never"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    unsafe extern "C" {
        /// Deliberately undefined: see above.
        fn vlac_error_a_panic_path_is_reachable() -> !;
    }
    // SAFETY: never executed; a program that could reach this call does not link.
    unsafe { vlac_error_a_panic_path_is_reachable() }
}
