//! The real-time chunk executor: a fixed-rate loop that streams PiPER joint targets interpolated from
//! the current action chunk, reads feedback every tick, feeds the monitor once per policy step and
//! enforces the safety rules below.
//!
//! [`Executor::tick`] is one period of the loop: called by [`driver::Driver`] at `tick_hz` (default
//! 200 Hz) or by a test with a manual clock. A tick never blocks (every receive has a zero timeout,
//! at most `max_frames_per_tick` frames are drained) and never allocates (chunks live in fixed
//! `Chunk<N>` buffers, the latent buffer is allocated in [`Executor::new`], events go to a fixed
//! [`Events`] array; `tests/executor_alloc.rs` counts allocations with a global allocator).
//!
//! One tick, in order:
//!
//! 1. An [`EStopHandle`] trigger: 0x150 quick stop, `Stopped{EmergencyStop}`.
//! 2. Drain the bus: joints 0x2A5-0x2A7 assembled into a [`JointState`] ([`Feedback::take`]),
//!    status 0x2A1, gripper 0x2A8, stamped with this tick's `now`. Error frames, malformed and
//!    undecodable frames are counted and reported; an I/O failure is `Faulted{Transport}`.
//! 3. Faults (every active state): bus-off; 0x2A1 error bits ([`Fault::ArmErrors`]), arm
//!    e-stop, any other non-normal arm status; the mode leaving CAN + MOVE J while streaming
//!    ([`Fault::ModeLost`]); measured joints outside the limits by more than the margin.
//! 4. The feedback watchdog: no complete joint state (or no status) for `hold_after` (default
//!    25 ms, five 200 Hz feedback periods): `Holding{FeedbackLost}`, nothing is sent and the chunk
//!    is dropped; for `stop_after` (default 100 ms): `Stopped{FeedbackLost}` and the stop action.
//! 5. The state's work: the enable/mode sequence; a new chunk from the [`Replanner`]; the policy
//!    step (latent from the [`LatentSource`], monitor, Interrupt); the target (interpolated, or the
//!    hold pose), step-limited, limit-checked, tracking-checked, sent as 0x155-0x157 (+ 0x151 every
//!    `mode_refresh_ticks`).
//!
//! Safety, each behaviour enforced here and tested in `tests/executor_emulator.rs`:
//!
//! | rule | what happens |
//! |---|---|
//! | joint limits ([`Joint::limits`]) | a chunk with any action outside is refused whole ([`LoopEvent::ChunkRefused`], hold + replan; `refusals_before_stop` in a row: `Stopped{ChunksRefused}`); a target outside at send time: `Stopped{TargetOutsideLimits}`. Never clamped. |
//! | Cartesian workspace (`workspace`, default [`Workspace::DEFAULT`]: a cylinder r <= 700 mm, 0 <= z <= 800 mm in the base frame) | the flange position of every action ([`PiperKinematics`], `piper_sdk`'s FK) must lie inside: else the chunk is refused whole ([`LoopEvent::ChunkOutsideWorkspace`], counted with the joint-limit refusals); every target sent (interpolated, step-limited, hold pose) is checked too: outside, `Stopped{TargetOutsideWorkspace}`. Never clamped. |
//! | step limit (`max_step_deg` per tick, LeRobot's `max_relative_target`) | the commanded step of each joint is cut to the limit (rate-limited, so the target catches up over the next ticks) and reported ([`LoopEvent::StepLimited`], [`Stats::step_limited_ticks`]) |
//! | feedback watchdog | `hold_after`: hold, send nothing; `stop_after`: `Stopped{FeedbackLost}` + [`StopAction`] |
//! | arm error bits, arm e-stop, arm status | `Faulted{ArmErrors / ArmEmergencyStop / ArmStatus}` |
//! | mode lost while streaming | `Faulted{ModeLost}` |
//! | stalled / blocked joint | `Faulted{TrackingError}` after `tracking_error_for` above `tracking_error_deg` |
//! | refusal to start | no status / joints, or mode never confirmed within `start_timeout`: `Stopped{StartRefused}` |
//! | emergency stop call | [`Executor::emergency_stop`], [`EStopHandle::trigger`]: 0x150 now, `Stopped{EmergencyStop}` |
//! | bus-off, transport failure | `Faulted{BusOff}`, `Faulted{Transport}`; a silent bus shows as feedback loss (with the bus state in the reason) |

pub mod chunk;
pub mod driver;
pub mod feedback;
pub mod host;
pub mod state;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use core::fmt;

pub use chunk::{Action, Chunk, ChunkFull};
pub use feedback::{Feedback, JointState};
pub use host::{
    ChannelReplanner, ChunkMonitor, LatentContext, LatentSource, NoLatents, NoMonitor, OwnedReplanRequest,
    ReplanReason, ReplanRequest, ReplanServer, Replanner, replan_channel,
};
pub use state::{
    BusIssue, Events, Fault, HoldReason, LoopEvent, LoopState, StartRefusal, Stats, StopAction, StopReason, TickOutcome,
};

use vla_corrector_core::Event;

use crate::frame::Frame;
use crate::kinematics::{DhVariant, PiperKinematics, Workspace};
use crate::protocol::{
    ArmStatusCode, CtrlMode, EncodeError, GRIPPER_STROKE_MAX, GripperCode, GripperCtrl, GripperSetZero, Joint,
    JointTargets, Message, ModeCtrl, MotionCtrl1, MotorEnable, MoveMode,
};
use crate::transport::{BusError, BusState, CanBus};
use crate::units::{Length, Torque};

/// The executor's settings. Times are durations of the executor's clock (the `now` passed to
/// [`Executor::tick`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExecutorConfig {
    /// Loop rate in Hz (default 200): the driver's period. The tick itself only uses `now`.
    pub tick_hz: f64,
    /// Policy rate in Hz (default 10): one chunk action per `1 / policy_hz` seconds; `<= tick_hz`.
    pub policy_hz: f64,
    /// 0x151 byte 2, the arm's speed in percent, 0..=100 (default 50).
    pub speed_percent: u8,
    /// Re-send 0x151 (CAN + MOVE J) every this many streaming ticks, at least 1 (default 20: 10 Hz
    /// at 200 Hz), so an arm that dropped out of CAN mode is told again; the status check then
    /// reports `ModeLost` if it does not come back.
    pub mode_refresh_ticks: u32,
    /// The per-tick step limit, degrees (default 0.5: 100 deg/s at 200 Hz), every joint.
    pub max_step_deg: f64,
    /// No joint feedback for this long: hold (default 25 ms).
    pub hold_after: Duration,
    /// No joint feedback for this long: stop (default 100 ms); `> hold_after`.
    pub stop_after: Duration,
    /// What is sent on entering `Stopped` / `Faulted` (default [`StopAction::EmergencyStop`]).
    pub stop_action: StopAction,
    /// Enable + mode must be confirmed within this (default 500 ms), else the start is refused.
    pub start_timeout: Duration,
    /// Re-send 0x471 + 0x151 while enabling this often (default 50 ms).
    pub enable_retry: Duration,
    /// A joint lagging its command by more than this, degrees (default 15) ...
    pub tracking_error_deg: f64,
    /// ... for this long (default 150 ms) is `Faulted{TrackingError}`.
    pub tracking_error_for: Duration,
    /// Measured joints may exceed [`Joint::limits`] by this much, degrees, before the loop stops
    /// (default 2).
    pub feedback_limit_margin_deg: f64,
    /// Chunks refused in a row before `Stopped{ChunksRefused}`, at least 1 (default 3).
    pub refusals_before_stop: u32,
    /// The gripper effort sent with gripper actions, N*m, 0..=5 (default 1).
    pub gripper_effort_nm: f64,
    /// At most this many frames are drained per tick, at least 1 (default 64).
    pub max_frames_per_tick: u32,
    /// The region the flange must stay in (default [`Workspace::DEFAULT`]); `None` turns the check
    /// off.
    pub workspace: Option<Workspace>,
    /// The DH table the workspace check uses (default: `piper_sdk`'s default, [`DhVariant::Offset2Deg`]).
    pub dh: DhVariant,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        Self {
            tick_hz: 200.0,
            policy_hz: 10.0,
            speed_percent: 50,
            mode_refresh_ticks: 20,
            max_step_deg: 0.5,
            hold_after: Duration::from_millis(25),
            stop_after: Duration::from_millis(100),
            stop_action: StopAction::EmergencyStop,
            start_timeout: Duration::from_millis(500),
            enable_retry: Duration::from_millis(50),
            tracking_error_deg: 15.0,
            tracking_error_for: Duration::from_millis(150),
            feedback_limit_margin_deg: 2.0,
            refusals_before_stop: 3,
            gripper_effort_nm: 1.0,
            max_frames_per_tick: 64,
            workspace: Some(Workspace::DEFAULT),
            dh: DhVariant::Offset2Deg,
        }
    }
}

/// An invalid [`ExecutorConfig`] field, or a monitor the executor cannot feed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// The field.
    pub field: &'static str,
    /// What is wrong.
    pub why: &'static str,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "executor config: {} {}", self.field, self.why)
    }
}

impl std::error::Error for ConfigError {}

impl ExecutorConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |field, why| Err(ConfigError { field, why });
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.tick_hz) {
            return err("tick_hz", "must be finite and > 0");
        }
        if !pos(self.policy_hz) || self.policy_hz > self.tick_hz {
            return err("policy_hz", "must be finite, > 0 and <= tick_hz");
        }
        if self.speed_percent > 100 {
            return err("speed_percent", "must be 0..=100");
        }
        if self.mode_refresh_ticks == 0 {
            return err("mode_refresh_ticks", "must be >= 1");
        }
        if !pos(self.max_step_deg) {
            return err("max_step_deg", "must be finite and > 0");
        }
        if self.hold_after.is_zero() || self.stop_after <= self.hold_after {
            return err("stop_after", "must be > hold_after > 0");
        }
        if self.start_timeout.is_zero() {
            return err("start_timeout", "must be > 0");
        }
        if !pos(self.tracking_error_deg) {
            return err("tracking_error_deg", "must be finite and > 0");
        }
        if !(self.feedback_limit_margin_deg.is_finite() && self.feedback_limit_margin_deg >= 0.0) {
            return err("feedback_limit_margin_deg", "must be finite and >= 0");
        }
        if self.refusals_before_stop == 0 {
            return err("refusals_before_stop", "must be >= 1");
        }
        if !(self.gripper_effort_nm.is_finite() && (0.0..=5.0).contains(&self.gripper_effort_nm)) {
            return err("gripper_effort_nm", "must be 0..=5");
        }
        if self.max_frames_per_tick == 0 {
            return err("max_frames_per_tick", "must be >= 1");
        }
        if let Some(w) = self.workspace
            && let Err(e) = w.validate()
        {
            return err("workspace", e.0);
        }
        Ok(())
    }

    /// The tick period `1 / tick_hz`.
    #[must_use]
    pub fn tick_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.tick_hz)
    }
}

/// Triggers an emergency stop from any thread: the next tick sends 0x150 and stops.
#[derive(Clone, Debug, Default)]
pub struct EStopHandle(Arc<AtomicBool>);

impl EStopHandle {
    /// Requests the emergency stop.
    pub fn trigger(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
}

/// The chunk executor over a bus `B`, a monitor `M`, a latent source `L` and a replanner `R`, with
/// chunks of at most `N` actions.
#[derive(Debug)]
pub struct Executor<B, M, L, R, const N: usize> {
    bus: B,
    monitor: M,
    latents: L,
    replanner: R,
    config: ExecutorConfig,
    state: LoopState,
    start_requested: bool,
    feedback: Feedback,
    chunk: Chunk<N>,
    staging: Chunk<N>,
    chunk_t0: Duration,
    chunk_start_deg: [f64; 6],
    next_index: usize,
    policy_step: u64,
    hold_deg: [f64; 6],
    last_cmd: Option<[f64; 6]>,
    latent: Box<[f32]>,
    action: [f32; 7],
    last_enable_sent: Option<Duration>,
    ticks_since_mode: u32,
    tracking_since: [Option<Duration>; 6],
    refusals_in_row: u32,
    last_bus: BusState,
    estop: EStopHandle,
    pending: Events,
    stats: Stats,
    kinematics: PiperKinematics,
}

impl<B: CanBus, M: ChunkMonitor, L: LatentSource, R: Replanner<N>, const N: usize> Executor<B, M, L, R, N> {
    /// An idle executor. Allocates the latent buffer (`monitor.latent_len()` floats); nothing after.
    ///
    /// # Errors
    /// An invalid `config`, or a monitor whose action length is above 7.
    pub fn new(bus: B, monitor: M, latents: L, replanner: R, config: ExecutorConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        if monitor.action_len() > 7 {
            return Err(ConfigError { field: "monitor", why: "takes more than 7 action values (J1..J6, gripper)" });
        }
        if N == 0 {
            return Err(ConfigError { field: "N", why: "chunk capacity must be >= 1" });
        }
        let latent = vec![0.0f32; monitor.latent_len()].into_boxed_slice();
        Ok(Self {
            bus,
            monitor,
            latents,
            replanner,
            config,
            state: LoopState::Idle,
            start_requested: false,
            feedback: Feedback::default(),
            chunk: Chunk::new(),
            staging: Chunk::new(),
            chunk_t0: Duration::ZERO,
            chunk_start_deg: [0.0; 6],
            next_index: 0,
            policy_step: 0,
            hold_deg: [0.0; 6],
            last_cmd: None,
            latent,
            action: [0.0; 7],
            last_enable_sent: None,
            ticks_since_mode: 0,
            tracking_since: [None; 6],
            refusals_in_row: 0,
            last_bus: BusState::Active,
            estop: EStopHandle::default(),
            pending: Events::default(),
            stats: Stats::default(),
            kinematics: PiperKinematics::new(config.dh),
        })
    }

    /// The state.
    #[must_use]
    pub const fn state(&self) -> LoopState {
        self.state
    }

    /// The counters.
    #[must_use]
    pub const fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The feedback read so far.
    #[must_use]
    pub const fn feedback(&self) -> &Feedback {
        &self.feedback
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &ExecutorConfig {
        &self.config
    }

    /// The kinematic model of the workspace check.
    #[must_use]
    pub const fn kinematics(&self) -> &PiperKinematics {
        &self.kinematics
    }

    /// The joint target held while not streaming a chunk, degrees.
    #[must_use]
    pub const fn hold_pose(&self) -> [f64; 6] {
        self.hold_deg
    }

    /// The last joint target sent, degrees.
    #[must_use]
    pub const fn last_command(&self) -> Option<[f64; 6]> {
        self.last_cmd
    }

    /// The current chunk (empty after an Interrupt or when done).
    #[must_use]
    pub const fn chunk(&self) -> &Chunk<N> {
        &self.chunk
    }

    /// Policy steps begun so far.
    #[must_use]
    pub const fn policy_step(&self) -> u64 {
        self.policy_step
    }

    /// The bus.
    pub const fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// The monitor.
    #[must_use]
    pub const fn monitor(&self) -> &M {
        &self.monitor
    }

    /// The latent source.
    pub const fn latents_mut(&mut self) -> &mut L {
        &mut self.latents
    }

    /// The replanner.
    pub const fn replanner_mut(&mut self) -> &mut R {
        &mut self.replanner
    }

    /// A handle that stops the loop from another thread (see [`EStopHandle`]).
    #[must_use]
    pub fn estop_handle(&self) -> EStopHandle {
        self.estop.clone()
    }

    /// The parts back.
    pub fn into_parts(self) -> (B, M, L, R) {
        (self.bus, self.monitor, self.latents, self.replanner)
    }

    /// Asks the next tick to begin the enable/mode sequence (`Idle` -> `Enabling`).
    ///
    /// # Errors
    /// [`StartRefusal::NotIdle`] unless `Idle`.
    pub fn start(&mut self) -> Result<(), StartRefusal> {
        if self.state != LoopState::Idle {
            return Err(StartRefusal::NotIdle);
        }
        self.start_requested = true;
        Ok(())
    }

    /// An orderly stop: `Stopped{Requested}`, nothing more is sent (the arm keeps the last target).
    pub fn stop(&mut self) {
        let mut ev = self.pending;
        self.enter(LoopState::Stopped { reason: StopReason::Requested }, &mut ev);
        self.pending = ev;
    }

    /// Sends 0x150 quick emergency stop now (from any state) and enters `Stopped{EmergencyStop}`.
    ///
    /// # Errors
    /// The bus refused the frame (the state is `Stopped` all the same).
    pub fn emergency_stop(&mut self) -> Result<(), BusError> {
        let frame = Self::command(Message::MotionCtrl1(MotionCtrl1::emergency_stop()));
        let sent = self.bus.send(&frame);
        if sent.is_ok() {
            self.stats.frames_sent += 1;
        }
        let mut ev = self.pending;
        ev.push(LoopEvent::StopActionSent { action: StopAction::EmergencyStop, ok: sent.is_ok() });
        self.enter(LoopState::Stopped { reason: StopReason::EmergencyStop }, &mut ev);
        self.pending = ev;
        sent
    }

    /// From `Stopped` / `Faulted` back to `Idle` (the chunk is dropped, the monitor reset); the
    /// caller has dealt with the cause. No effect in other states.
    pub fn reset(&mut self) {
        if !self.state.is_terminal() {
            return;
        }
        let mut ev = self.pending;
        self.enter(LoopState::Idle, &mut ev);
        self.pending = ev;
        self.chunk.clear();
        self.last_cmd = None;
        self.tracking_since = [None; 6];
        self.refusals_in_row = 0;
        self.start_requested = false;
        self.monitor.reset();
    }

    /// One loop period at time `now` (the executor's clock: any monotonic origin, e.g. the driver's
    /// start). Never blocks, never allocates.
    pub fn tick(&mut self, now: Duration) -> TickOutcome {
        let mut ev = core::mem::take(&mut self.pending);
        let (mut frames_in, mut frames_out) = (0u32, 0u32);
        self.stats.ticks += 1;
        let mut target_sent = None;

        if self.estop.0.swap(false, Ordering::SeqCst) {
            let _ = self.emergency_stop();
            ev = merge(ev, &core::mem::take(&mut self.pending));
            frames_out += 1;
        }
        if self.start_requested && self.state == LoopState::Idle {
            self.start_requested = false;
            self.last_enable_sent = None;
            self.enter(LoopState::Enabling { since: now }, &mut ev);
        }

        let transport = self.drain(now, &mut ev, &mut frames_in);
        let bus = self.bus.state();
        if bus != self.last_bus {
            if matches!(bus, BusState::Warning | BusState::Passive) {
                ev.push(LoopEvent::BusDegraded(bus));
            }
            self.last_bus = bus;
        }

        if self.is_active()
            && let Some(next) = self.check_faults(now, bus, transport)
        {
            self.enter(next, &mut ev);
        }
        match self.state {
            LoopState::Enabling { since } => self.enabling(now, since, &mut ev, &mut frames_out),
            LoopState::Streaming | LoopState::Holding { .. } => {
                target_sent = self.active(now, bus, &mut ev, &mut frames_out);
            }
            LoopState::Idle | LoopState::Stopped { .. } | LoopState::Faulted { .. } => {}
        }

        if ev.overflow > 0 {
            self.stats.event_overflows += 1;
        }
        TickOutcome {
            state: self.state,
            events: ev,
            target_deg: target_sent,
            measured: self.feedback.joints,
            feedback_age: self.feedback.joint_age(now),
            bus,
            frames_in,
            frames_out,
        }
    }

    const fn is_active(&self) -> bool {
        matches!(self.state, LoopState::Enabling { .. } | LoopState::Streaming | LoopState::Holding { .. })
    }

    fn command(message: Message) -> Frame {
        // Every command built here is in range by construction (fixed codes, checked values).
        message.encode().unwrap_or_else(|_| Frame::from_array(message.id(), [0; 8]))
    }

    /// Reads every frame waiting (at most `max_frames_per_tick`); `Some` on a transport failure.
    fn drain(&mut self, now: Duration, ev: &mut Events, frames_in: &mut u32) -> Option<Fault> {
        for _ in 0..self.config.max_frames_per_tick {
            match self.bus.recv(Duration::ZERO) {
                Ok(None) => return None,
                Ok(Some(frame)) => {
                    *frames_in += 1;
                    self.stats.frames_received += 1;
                    match Message::decode(&frame) {
                        Ok(m) => {
                            self.feedback.take(&m, now);
                        }
                        Err(e) => {
                            self.stats.decode_errors += 1;
                            ev.push(LoopEvent::Decode(e));
                        }
                    }
                }
                Err(e) => {
                    let issue = BusIssue::from(&e);
                    if let BusIssue::ErrorFrame(_) = issue {
                        self.stats.error_frames += 1;
                    }
                    if !e.is_recoverable() {
                        return Some(Fault::Transport(issue));
                    }
                    ev.push(LoopEvent::Bus(issue));
                }
            }
        }
        self.stats.drain_limit_hits += 1;
        None
    }

    /// Bus and arm faults, limit violations of the measured pose; the state to enter, if any.
    fn check_faults(&self, now: Duration, bus: BusState, transport: Option<Fault>) -> Option<LoopState> {
        if let Some(fault) = transport {
            return Some(LoopState::Faulted { fault });
        }
        if bus == BusState::BusOff {
            return Some(LoopState::Faulted { fault: Fault::BusOff });
        }
        let enabling_since = match self.state {
            LoopState::Enabling { since } => Some(since),
            _ => None,
        };
        if let Some((s, at)) = self.feedback.status {
            // While enabling, only status that arrived after the start counts.
            if enabling_since.is_none_or(|since| at > since) {
                if !s.errors.is_empty() {
                    return Some(LoopState::Faulted { fault: Fault::ArmErrors(s.errors) });
                }
                match s.arm_status {
                    ArmStatusCode::Normal => {}
                    ArmStatusCode::EmergencyStop => return Some(LoopState::Faulted { fault: Fault::ArmEmergencyStop }),
                    code => return Some(LoopState::Faulted { fault: Fault::ArmStatus(code) }),
                }
                let in_mode = s.ctrl_mode == CtrlMode::CanCommand && s.mode_feedback == MoveMode::J;
                if enabling_since.is_none() && !in_mode {
                    return Some(LoopState::Faulted {
                        fault: Fault::ModeLost { ctrl_mode: s.ctrl_mode, move_mode: s.mode_feedback },
                    });
                }
            }
        }
        if let Some(j) = self.feedback.joints {
            let fresh = j.at + self.config.hold_after >= now;
            if fresh && let Some((joint, value_deg)) = outside_limits(&j.degrees, self.config.feedback_limit_margin_deg)
            {
                return Some(match self.state {
                    LoopState::Enabling { .. } => {
                        LoopState::Stopped { reason: StopReason::StartRefused(StartRefusal::OutsideLimits { joint }) }
                    }
                    _ => LoopState::Stopped { reason: StopReason::MeasuredOutsideLimits { joint, value_deg } },
                });
            }
        }
        None
    }

    fn enabling(&mut self, now: Duration, since: Duration, ev: &mut Events, frames_out: &mut u32) {
        let due = self.last_enable_sent.is_none_or(|t| now.saturating_sub(t) >= self.config.enable_retry);
        if due {
            self.last_enable_sent = Some(now);
            for m in [Message::MotorEnable(MotorEnable::ENABLE_ALL), Message::ModeCtrl(self.mode())] {
                match self.send(&Self::command(m), ev) {
                    Ok(()) => *frames_out += 1,
                    Err(fault) => return self.enter(LoopState::Faulted { fault }, ev),
                }
            }
        }
        let status = self.feedback.status.filter(|&(_, at)| at > since);
        let joints = self.feedback.joints.filter(|j| j.at > since);
        let confirmed =
            status.is_some_and(|(s, _)| s.ctrl_mode == CtrlMode::CanCommand && s.mode_feedback == MoveMode::J);
        if let (true, Some(j)) = (confirmed, joints) {
            self.hold_deg = j.degrees;
            self.last_cmd = None;
            self.ticks_since_mode = 0;
            self.tracking_since = [None; 6];
            self.enter(LoopState::Holding { reason: HoldReason::WaitingForChunk(ReplanReason::Start), since: now }, ev);
            self.request_replan(ReplanReason::Start, now, ev, false);
            return;
        }
        if now.saturating_sub(since) >= self.config.start_timeout {
            let refusal = match (status, joints) {
                (Some((s, _)), Some(_)) => {
                    StartRefusal::ModeMismatch { ctrl_mode: s.ctrl_mode, move_mode: s.mode_feedback }
                }
                (s, j) => StartRefusal::NoFeedback { status_seen: s.is_some(), joints_seen: j.is_some() },
            };
            self.enter(LoopState::Stopped { reason: StopReason::StartRefused(refusal) }, ev);
        }
    }

    fn mode(&self) -> ModeCtrl {
        ModeCtrl::can_joint(self.config.speed_percent)
    }

    /// Streaming and holding; returns the target sent.
    fn active(&mut self, now: Duration, bus: BusState, ev: &mut Events, frames_out: &mut u32) -> Option<[f64; 6]> {
        // The watchdog.
        let joint_age = self.feedback.joint_age(now);
        let status_age = self.feedback.status_age(now);
        let worst = match (joint_age, status_age) {
            (Some(j), Some(s)) => Some(j.max(s)),
            _ => None,
        };
        let lost = worst.is_none_or(|a| a > self.config.hold_after);
        if worst.is_none_or(|a| a > self.config.stop_after) {
            self.enter(LoopState::Stopped { reason: StopReason::FeedbackLost { age: worst, bus } }, ev);
            return None;
        }
        let in_feedback_hold = matches!(self.state, LoopState::Holding { reason: HoldReason::FeedbackLost { .. }, .. });
        if lost && !in_feedback_hold {
            self.chunk.clear();
            let age = worst.unwrap_or_default();
            self.enter(LoopState::Holding { reason: HoldReason::FeedbackLost { age }, since: now }, ev);
            return None;
        }
        if in_feedback_hold {
            if lost {
                return None;
            }
            self.hold_deg = self.feedback.joints.map_or(self.hold_deg, |j| j.degrees);
            let reason = ReplanReason::FeedbackRecovered;
            self.enter(LoopState::Holding { reason: HoldReason::WaitingForChunk(reason), since: now }, ev);
            self.request_replan(reason, now, ev, false);
        }

        // A new chunk?
        let mut staging = core::mem::take(&mut self.staging);
        if self.replanner.poll(&mut staging) {
            self.install(&staging, now, ev);
        }
        self.staging = staging;
        if self.state.is_terminal() {
            return None;
        }

        if self.state == LoopState::Streaming {
            self.advance(now, ev, frames_out);
            if self.state.is_terminal() {
                return None;
            }
        }
        let planned = if self.state == LoopState::Streaming { self.interpolate(now) } else { self.hold_deg };
        self.command_target(planned, now, ev, frames_out)
    }

    /// Checks and installs `chunk` (refusing it whole if any action is outside the limits).
    fn install(&mut self, chunk: &Chunk<N>, now: Duration, ev: &mut Events) {
        let refusal =
            refuse(chunk).map(|(index, joint, value)| LoopEvent::ChunkRefused { index, joint, value }).or_else(|| {
                let w = self.config.workspace?;
                chunk.actions().iter().enumerate().find_map(|(index, a)| {
                    let p = self.kinematics.flange_position_deg(&a.joints_deg);
                    (!w.contains(&p))
                        .then_some(LoopEvent::ChunkOutsideWorkspace { index, position_mm: [p.x, p.y, p.z] })
                })
            });
        if let Some(event) = refusal {
            self.stats.chunks_refused += 1;
            self.refusals_in_row += 1;
            ev.push(event);
            if self.refusals_in_row >= self.config.refusals_before_stop {
                let count = self.refusals_in_row;
                self.enter(LoopState::Stopped { reason: StopReason::ChunksRefused { count } }, ev);
                return;
            }
            if self.state == LoopState::Streaming {
                self.hold_deg = self.last_cmd.unwrap_or(self.hold_deg);
                self.chunk.clear();
            }
            let reason = ReplanReason::ChunkRefused;
            self.enter(LoopState::Holding { reason: HoldReason::WaitingForChunk(reason), since: now }, ev);
            self.request_replan(reason, now, ev, false);
            return;
        }
        self.refusals_in_row = 0;
        self.chunk = *chunk;
        self.chunk_t0 = now;
        self.chunk_start_deg = self.last_cmd.unwrap_or(self.hold_deg);
        self.next_index = 0;
        self.stats.chunks += 1;
        ev.push(LoopEvent::ChunkStarted { len: chunk.len() });
        self.enter(LoopState::Streaming, ev);
    }

    /// `(now - t0) * policy_hz`, the chunk position in policy steps.
    fn chunk_position(&self, now: Duration) -> f64 {
        now.saturating_sub(self.chunk_t0).as_secs_f64() * self.config.policy_hz
    }

    /// Policy steps: the monitor, Interrupts, gripper commands, the chunk's end.
    fn advance(&mut self, now: Duration, ev: &mut Events, frames_out: &mut u32) {
        let u = self.chunk_position(now);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // u >= 0; saturates
        let index = u.floor() as usize;
        if index >= self.chunk.len() {
            self.hold_deg = self.chunk.actions().last().map_or(self.hold_deg, |a| a.joints_deg);
            self.chunk.clear();
            ev.push(LoopEvent::ChunkDone);
            let reason = ReplanReason::ChunkDone;
            self.enter(LoopState::Holding { reason: HoldReason::WaitingForChunk(reason), since: now }, ev);
            self.request_replan(reason, now, ev, false);
            return;
        }
        if index < self.next_index {
            return;
        }
        let skipped = (index - self.next_index) as u64;
        if skipped > 0 {
            self.stats.skipped_policy_steps += skipped;
            ev.push(LoopEvent::PolicyStepsSkipped(skipped));
        }
        self.next_index = index + 1;
        self.policy_step += skipped;
        let step = self.policy_step;
        self.policy_step += 1;
        self.stats.policy_steps += 1;
        let action = self.chunk.get(index).copied().unwrap_or_default();

        let ctx = LatentContext {
            policy_step: step,
            chunk_index: index,
            action: &action,
            measured: self.feedback.joints,
            at: now,
        };
        if self.monitor.latent_len() == 0 {
            // No monitor (NoMonitor): nothing to feed.
        } else if self.latents.latent(&ctx, &mut self.latent) {
            let n = self.monitor.action_len();
            for (slot, v) in
                self.action.iter_mut().zip(action.joints_deg.iter().chain([&action.gripper_mm.unwrap_or(0.0)]))
            {
                #[allow(clippy::cast_possible_truncation)] // f32 is the monitor's type
                let x = *v as f32;
                *slot = x;
            }
            if let Some((event, score)) = self.monitor.observe(&self.latent, &self.action[..n]) {
                self.stats.monitor_steps += 1;
                ev.push(LoopEvent::PolicyStep { index: step, chunk_index: index, event, score });
                if event == Event::Interrupt {
                    let dropped = self.chunk.len() - index;
                    self.stats.interrupts += 1;
                    ev.push(LoopEvent::Interrupt { policy_step: step, dropped });
                    self.chunk.clear();
                    self.hold_deg = self.feedback.joints.map_or(self.last_cmd.unwrap_or(self.hold_deg), |j| j.degrees);
                    let reason = ReplanReason::Interrupt;
                    self.enter(LoopState::Holding { reason: HoldReason::WaitingForChunk(reason), since: now }, ev);
                    self.request_replan(reason, now, ev, true);
                    return;
                }
            } else {
                self.stats.monitor_refused += 1;
                ev.push(LoopEvent::MonitorRefused);
            }
        } else {
            self.stats.latent_unavailable += 1;
            ev.push(LoopEvent::LatentUnavailable);
        }
        if let Some(mm) = action.gripper_mm {
            let g = GripperCtrl {
                stroke: Length::from_millimeters(mm).unwrap_or(Length::ZERO),
                effort: Torque::from_newton_meters(self.config.gripper_effort_nm).unwrap_or(Torque::ZERO),
                code: GripperCode::Enable,
                set_zero: GripperSetZero::No,
            };
            if let Ok(frame) = Message::GripperCtrl(g).encode() {
                match self.send(&frame, ev) {
                    Ok(()) => *frames_out += 1,
                    Err(fault) => self.enter(LoopState::Faulted { fault }, ev),
                }
            }
        }
    }

    /// The planned target at `now`: linear between `a_{i-1}` and `a_i` (see [`Chunk`]).
    fn interpolate(&self, now: Duration) -> [f64; 6] {
        let u = self.chunk_position(now);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
        let (index, frac) = {
            let i = u.floor() as usize;
            (i, u - i as f64)
        };
        let Some(to) = self.chunk.get(index) else {
            return self.chunk.actions().last().map_or(self.hold_deg, |a| a.joints_deg);
        };
        let from = if index == 0 { self.chunk_start_deg } else { self.chunk.actions()[index - 1].joints_deg };
        let mut out = [0.0; 6];
        for (o, (a, b)) in out.iter_mut().zip(from.iter().zip(&to.joints_deg)) {
            *o = a + (b - a) * frac;
        }
        out
    }

    /// Step limit, limits, tracking check, send; returns the target sent.
    fn command_target(
        &mut self,
        planned: [f64; 6],
        now: Duration,
        ev: &mut Events,
        frames_out: &mut u32,
    ) -> Option<[f64; 6]> {
        let reference = self.last_cmd.or_else(|| self.feedback.joints.map(|j| j.degrees)).unwrap_or(planned);
        let max = self.config.max_step_deg;
        let mut target = planned;
        let (mut mask, mut largest) = (0u8, 0.0f64);
        for (i, (t, r)) in target.iter_mut().zip(reference).enumerate() {
            let step = *t - r;
            if step.abs() > max {
                mask |= 1 << i;
                largest = largest.max(step.abs());
                *t = r + max.copysign(step);
            }
        }
        if mask != 0 {
            self.stats.step_limited_ticks += 1;
            ev.push(LoopEvent::StepLimited { joints: mask, requested_deg: largest });
        }
        let targets = match JointTargets::from_degrees(target) {
            Ok(t) => t,
            Err(e) => {
                let (joint, value_deg) = violation(&target, e);
                self.enter(LoopState::Stopped { reason: StopReason::TargetOutsideLimits { joint, value_deg } }, ev);
                return None;
            }
        };
        if let Some(w) = self.config.workspace {
            let p = self.kinematics.flange_position_deg(&target);
            if !w.contains(&p) {
                let position_mm = [p.x, p.y, p.z];
                self.enter(LoopState::Stopped { reason: StopReason::TargetOutsideWorkspace { position_mm } }, ev);
                return None;
            }
        }
        // Tracking: the previous command against the measured pose.
        if let (Some(cmd), Some(j)) = (self.last_cmd, self.feedback.joints) {
            for (i, since) in self.tracking_since.iter_mut().enumerate() {
                let error = (cmd[i] - j.degrees[i]).abs();
                if error > self.config.tracking_error_deg {
                    let t0 = *since.get_or_insert(now);
                    if now.saturating_sub(t0) >= self.config.tracking_error_for {
                        #[allow(clippy::cast_possible_truncation)] // degrees within +-2e6
                        let error_millideg = (error * 1000.0).round() as i64;
                        let joint = Joint::from_index(i).unwrap_or(Joint::J1);
                        self.enter(LoopState::Faulted { fault: Fault::TrackingError { joint, error_millideg } }, ev);
                        return None;
                    }
                } else {
                    *since = None;
                }
            }
        }
        for frame in targets.frames() {
            if let Err(fault) = self.send(&frame, ev) {
                self.enter(LoopState::Faulted { fault }, ev);
                return None;
            }
            *frames_out += 1;
        }
        self.last_cmd = Some(target);
        self.ticks_since_mode += 1;
        if self.ticks_since_mode >= self.config.mode_refresh_ticks {
            self.ticks_since_mode = 0;
            if let Err(fault) = self.send(&Self::command(Message::ModeCtrl(self.mode())), ev) {
                self.enter(LoopState::Faulted { fault }, ev);
                return Some(target);
            }
            *frames_out += 1;
        }
        Some(target)
    }

    fn request_replan(&mut self, reason: ReplanReason, now: Duration, ev: &mut Events, with_guidance: bool) {
        self.stats.replans += 1;
        ev.push(LoopEvent::ReplanRequested(reason));
        let request = ReplanRequest {
            reason,
            policy_step: self.policy_step,
            at: now,
            measured: self.feedback.joints,
            hold_deg: self.hold_deg,
            guidance: if with_guidance { self.monitor.guidance() } else { None },
        };
        self.replanner.request(&request);
    }

    /// Sends one frame; `Err` with the fault for bus-off and transport failures (a full queue is
    /// counted and reported, not fatal).
    fn send(&mut self, frame: &Frame, ev: &mut Events) -> Result<(), Fault> {
        match self.bus.send(frame) {
            Ok(()) => {
                self.stats.frames_sent += 1;
                Ok(())
            }
            Err(BusError::TxQueueFull) => {
                self.stats.tx_queue_full += 1;
                ev.push(LoopEvent::Bus(BusIssue::TxQueueFull));
                Ok(())
            }
            Err(BusError::BusOff) => Err(Fault::BusOff),
            Err(e) => Err(Fault::Transport(BusIssue::from(&e))),
        }
    }

    /// Enters `to` (reported), with the stop action where it applies.
    fn enter(&mut self, to: LoopState, ev: &mut Events) {
        let from = self.state;
        if from == to {
            return;
        }
        self.state = to;
        ev.push(LoopEvent::StateChanged { from, to });
        if to.is_terminal() {
            self.chunk.clear();
            let act = match to {
                LoopState::Stopped {
                    reason:
                        StopReason::FeedbackLost { .. }
                        | StopReason::TargetOutsideLimits { .. }
                        | StopReason::TargetOutsideWorkspace { .. }
                        | StopReason::ChunksRefused { .. }
                        | StopReason::MeasuredOutsideLimits { .. },
                }
                | LoopState::Faulted {
                    fault:
                        Fault::ArmErrors(_) | Fault::ArmStatus(_) | Fault::ModeLost { .. } | Fault::TrackingError { .. },
                } => self.config.stop_action,
                _ => StopAction::None,
            };
            let message = match act {
                StopAction::None => return,
                StopAction::EmergencyStop => Message::MotionCtrl1(MotionCtrl1::emergency_stop()),
                StopAction::Disable => Message::MotorEnable(MotorEnable::DISABLE_ALL),
            };
            let ok = self.bus.send(&Self::command(message)).is_ok();
            if ok {
                self.stats.frames_sent += 1;
            }
            ev.push(LoopEvent::StopActionSent { action: act, ok });
        }
    }
}

fn merge(mut a: Events, b: &Events) -> Events {
    for e in b.iter() {
        a.push(*e);
    }
    a.overflow += b.overflow;
    a
}

/// The joint and value behind a [`JointTargets::from_degrees`] refusal of `deg`.
fn violation(deg: &[f64; 6], e: EncodeError) -> (Joint, f64) {
    if let EncodeError::JointLimit { joint, value, .. } = e {
        return (joint, value.degrees());
    }
    let i = deg.iter().position(|v| !v.is_finite()).unwrap_or(0);
    (Joint::from_index(i).unwrap_or(Joint::J1), deg[i])
}

/// The first joint outside its limits by more than `margin` degrees.
fn outside_limits(deg: &[f64; 6], margin: f64) -> Option<(Joint, f64)> {
    Joint::ALL.into_iter().zip(deg).find_map(|(j, &v)| {
        let (lo, hi) = j.limits();
        (v < lo.degrees() - margin || v > hi.degrees() + margin).then_some((j, v))
    })
}

/// Why a chunk is refused: the first action with a joint outside its limits or a non-finite value,
/// or a gripper stroke outside 0..=70 mm; an empty chunk is refused at index 0.
fn refuse<const N: usize>(chunk: &Chunk<N>) -> Option<(usize, Option<Joint>, f64)> {
    if chunk.is_empty() {
        return Some((0, None, f64::NAN));
    }
    for (i, a) in chunk.actions().iter().enumerate() {
        if let Err(e) = JointTargets::from_degrees(a.joints_deg) {
            let (joint, v) = violation(&a.joints_deg, e);
            return Some((i, Some(joint), v));
        }
        if let Some(mm) = a.gripper_mm
            && !(mm.is_finite() && (0.0..=GRIPPER_STROKE_MAX.millimeters()).contains(&mm))
        {
            return Some((i, None, mm));
        }
    }
    None
}
