//! The loop's state machine, its reasons, and what each tick reports.

use std::io;
use std::time::Duration;

use vla_corrector_core::Event;

use super::feedback::JointState;
use super::host::ReplanReason;
use crate::protocol::{ArmErrors, ArmStatusCode, CtrlMode, DecodeError, Joint, MoveMode};
use crate::transport::ErrorFrame;
use crate::{BusError, BusState};

/// The executor's state. Transitions (every one is reported as [`LoopEvent::StateChanged`]):
///
/// ```text
/// Idle --start()--> Enabling --mode confirmed + joint feedback--> Holding{WaitingForChunk(Start)}
/// Enabling --start_timeout--> Stopped{StartRefused(NoFeedback | ModeMismatch)}
/// Holding{WaitingForChunk} --valid chunk--> Streaming
/// Streaming --Interrupt / chunk done / chunk refused--> Holding{WaitingForChunk(..)}
/// Streaming | Holding{WaitingForChunk} --no joint feedback for hold_after--> Holding{FeedbackLost}
/// Holding{FeedbackLost} --feedback back--> Holding{WaitingForChunk(FeedbackRecovered)}
/// Holding{FeedbackLost} --no joint feedback for stop_after--> Stopped{FeedbackLost}
/// any active state --arm error bits / arm e-stop / bad arm status / mode lost / tracking error /
///                    bus-off / transport failure--> Faulted{..}
/// any state --emergency_stop() or EStopHandle::trigger()--> Stopped{EmergencyStop}
/// Stopped | Faulted --reset()--> Idle
/// ```
///
/// `Stopped` and `Faulted` are terminal until [`super::Executor::reset`]: the loop sends nothing
/// there (after the one configured [`StopAction`] on entry).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LoopState {
    /// Not started: nothing is sent; feedback is still read.
    Idle,
    /// Motor enable (0x471) and mode (0x151, CAN + MOVE J) sent, waiting for 0x2A1 to confirm the
    /// mode and for joint feedback.
    Enabling {
        /// When [`super::Executor::start`] was called (executor clock).
        since: Duration,
    },
    /// Streaming joint targets interpolated from the current chunk.
    Streaming,
    /// Not following a chunk.
    Holding {
        /// Why.
        reason: HoldReason,
        /// Since when (executor clock).
        since: Duration,
    },
    /// Stopped by the loop itself or by a call; terminal until reset.
    Stopped {
        /// Why.
        reason: StopReason,
    },
    /// The arm or the bus reported a fault; terminal until reset.
    Faulted {
        /// What.
        fault: Fault,
    },
}

impl LoopState {
    /// `true` in `Stopped` and `Faulted`.
    #[must_use]
    pub const fn is_terminal(&self) -> bool {
        matches!(self, Self::Stopped { .. } | Self::Faulted { .. })
    }

    /// `true` where the loop sends joint targets: `Streaming`, and `Holding` while waiting for a
    /// chunk (it streams the hold pose). Not in `Holding{FeedbackLost}`.
    #[must_use]
    pub const fn streams_targets(&self) -> bool {
        matches!(self, Self::Streaming | Self::Holding { reason: HoldReason::WaitingForChunk(_), .. })
    }
}

/// Why the loop holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HoldReason {
    /// Streaming the hold pose (measured pose, or the last action of a finished chunk) until the
    /// replanner delivers a chunk.
    WaitingForChunk(ReplanReason),
    /// No complete joint feedback for longer than `hold_after`: nothing is sent (the arm's own
    /// position controller keeps the last target) and the chunk is dropped.
    FeedbackLost {
        /// The feedback age when the hold began.
        age: Duration,
    },
}

/// Why the loop stopped.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StopReason {
    /// [`super::Executor::emergency_stop`] or an [`super::EStopHandle`]: 0x150 quick stop sent.
    EmergencyStop,
    /// The start was refused.
    StartRefused(StartRefusal),
    /// No complete joint feedback for longer than `stop_after`.
    FeedbackLost {
        /// The feedback age, `None` if none ever arrived since the start.
        age: Option<Duration>,
        /// The bus state at the stop (`Silent` when nothing at all arrived).
        bus: BusState,
    },
    /// A target the loop was about to send lies outside [`Joint::limits`]: refused, nothing
    /// clamped. (Chunks are checked when they arrive; this catches a hold pose outside the limits.)
    TargetOutsideLimits {
        /// The joint.
        joint: Joint,
        /// The refused target, degrees.
        value_deg: f64,
    },
    /// A target the loop was about to send puts the flange outside the configured workspace
    /// (`ExecutorConfig::workspace`): refused, nothing clamped. (Chunks are checked when they arrive;
    /// this catches the interpolation between two actions, which is linear in joint space, not in
    /// Cartesian space, and a hold pose outside.)
    TargetOutsideWorkspace {
        /// The flange position of the refused target, mm, base frame.
        position_mm: [f64; 3],
    },
    /// `refusals_before_stop` chunks in a row were refused (joint limits or workspace).
    ChunksRefused {
        /// How many in a row.
        count: u32,
    },
    /// Measured joint feedback outside [`Joint::limits`] by more than `feedback_limit_margin_deg`.
    MeasuredOutsideLimits {
        /// The joint.
        joint: Joint,
        /// The measured angle, degrees.
        value_deg: f64,
    },
    /// [`super::Executor::stop`]: an orderly stop requested by the caller.
    Requested,
}

/// Why the loop refused to start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StartRefusal {
    /// No status or no joint feedback arrived within `start_timeout`.
    NoFeedback {
        /// Whether any 0x2A1 status arrived.
        status_seen: bool,
        /// Whether a complete joint state arrived.
        joints_seen: bool,
    },
    /// Status arrived but never reported CAN command mode with MOVE J within `start_timeout`.
    ModeMismatch {
        /// The reported control mode (0x2A1 byte 0).
        ctrl_mode: CtrlMode,
        /// The reported move mode (0x2A1 byte 2).
        move_mode: MoveMode,
    },
    /// The measured pose was outside the joint limits (by more than the margin) at start.
    OutsideLimits {
        /// The joint.
        joint: Joint,
    },
    /// The loop was not `Idle` when `start()` was called.
    NotIdle,
}

/// A fault the arm or the bus reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// 0x2A1 bytes 6-7 had error bits set (communication or angle-limit bits per joint).
    ArmErrors(ArmErrors),
    /// 0x2A1 reported the arm in emergency stop.
    ArmEmergencyStop,
    /// 0x2A1 reported another non-normal arm status (collision, over temperature, ...).
    ArmStatus(ArmStatusCode),
    /// While streaming, 0x2A1 reported a mode other than CAN command + MOVE J (someone switched the
    /// arm to teaching, or it dropped to standby).
    ModeLost {
        /// The reported control mode.
        ctrl_mode: CtrlMode,
        /// The reported move mode.
        move_mode: MoveMode,
    },
    /// A joint did not follow: `|commanded - measured|` above `tracking_error_deg` for longer than
    /// `tracking_error_for` (a stalled or blocked joint).
    TrackingError {
        /// The joint.
        joint: Joint,
        /// The error when the fault was raised, in 0.001 degree.
        error_millideg: i64,
    },
    /// The bus is bus-off.
    BusOff,
    /// The transport failed (I/O error or the other end gone).
    Transport(BusIssue),
}

/// A [`BusError`] reduced to a `Copy` value (what a tick can report without allocating).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BusIssue {
    /// An error frame arrived.
    ErrorFrame(ErrorFrame),
    /// The transmit queue was full.
    TxQueueFull,
    /// A send was refused: bus-off.
    BusOff,
    /// A datagram or frame that is not a classic frame.
    Malformed,
    /// A frame type this crate does not carry.
    Unsupported,
    /// The transport's I/O failed.
    Io(io::ErrorKind),
    /// The other end is gone.
    Disconnected,
}

impl From<&BusError> for BusIssue {
    fn from(e: &BusError) -> Self {
        match e {
            BusError::ErrorFrame(f) => Self::ErrorFrame(*f),
            BusError::TxQueueFull => Self::TxQueueFull,
            BusError::BusOff => Self::BusOff,
            BusError::Malformed(_) => Self::Malformed,
            BusError::Unsupported(_) => Self::Unsupported,
            BusError::Io { kind, .. } | BusError::Open { kind, .. } => Self::Io(*kind),
            BusError::Disconnected => Self::Disconnected,
        }
    }
}

/// What the loop does once when it enters `Stopped` or `Faulted` (not for a refused start, an
/// arm-reported emergency stop, bus-off or a transport failure, where it sends nothing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopAction {
    /// Send nothing more: the arm's position controller keeps the last target.
    None,
    /// 0x150 quick emergency stop (the default).
    EmergencyStop,
    /// 0x471 disable all motors. The PiPER has no brakes on every joint: a disabled arm can fall.
    Disable,
}

/// One thing that happened in a tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LoopEvent {
    /// The state changed.
    StateChanged {
        /// Before.
        from: LoopState,
        /// After.
        to: LoopState,
    },
    /// A policy step began and the monitor was fed.
    PolicyStep {
        /// The policy step index.
        index: u64,
        /// The action index inside the chunk.
        chunk_index: usize,
        /// The monitor's event.
        event: Event,
        /// The raw score `E_t`, when defined.
        score: Option<f64>,
    },
    /// The monitor interrupted: the rest of the chunk was dropped.
    Interrupt {
        /// The policy step index.
        policy_step: u64,
        /// Actions dropped.
        dropped: usize,
    },
    /// A chunk was asked for.
    ReplanRequested(ReplanReason),
    /// A chunk was installed.
    ChunkStarted {
        /// Its length.
        len: usize,
    },
    /// A chunk was refused whole: action `index` has a joint outside [`Joint::limits`] or a
    /// non-finite value (`joint` names it, `value` in degrees), or a gripper stroke outside
    /// 0..=70 mm (`joint` `None`, `value` in mm); an empty chunk is `index` 0, `None`, NaN.
    ChunkRefused {
        /// The action index.
        index: usize,
        /// The joint, `None` for the gripper or an empty chunk.
        joint: Option<Joint>,
        /// The refused value: degrees for a joint, millimetres for the gripper.
        value: f64,
    },
    /// A chunk was refused whole: action `index` puts the flange outside the configured workspace
    /// (forward kinematics of its joints). Counted with [`LoopEvent::ChunkRefused`]
    /// (`refusals_before_stop`, [`Stats::chunks_refused`]); the loop holds and asks for a replan.
    ChunkOutsideWorkspace {
        /// The action index.
        index: usize,
        /// That action's flange position, mm, base frame.
        position_mm: [f64; 3],
    },
    /// The chunk ran to its end.
    ChunkDone,
    /// The per-tick step limit cut this tick's target.
    StepLimited {
        /// Bit `i` set: joint `i` was limited.
        joints: u8,
        /// The largest requested step, degrees.
        requested_deg: f64,
    },
    /// Policy steps that passed without being fed (a tick came later than a whole policy period).
    PolicyStepsSkipped(u64),
    /// No latent for this policy step.
    LatentUnavailable,
    /// The monitor refused the step's input.
    MonitorRefused,
    /// A bus problem that did not stop the loop (error frame, full queue, malformed frame).
    Bus(BusIssue),
    /// A frame that did not decode.
    Decode(DecodeError),
    /// The bus state is warning or passive (reported when it changes).
    BusDegraded(BusState),
    /// The stop action on entering `Stopped` / `Faulted` was sent (`ok`) or failed.
    StopActionSent {
        /// The action.
        action: StopAction,
        /// Whether every frame was accepted by the bus.
        ok: bool,
    },
}

/// The events of one tick: at most [`Events::CAPACITY`], the rest counted in `overflow`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Events {
    items: [Option<LoopEvent>; Events::CAPACITY],
    len: usize,
    /// Events that did not fit.
    pub overflow: u32,
}

impl Events {
    /// How many events one tick keeps.
    pub const CAPACITY: usize = 12;

    pub(crate) fn push(&mut self, e: LoopEvent) {
        if let Some(slot) = self.items.get_mut(self.len) {
            *slot = Some(e);
            self.len += 1;
        } else {
            self.overflow += 1;
        }
    }

    /// The events in order.
    pub fn iter(&self) -> impl Iterator<Item = &LoopEvent> {
        self.items[..self.len].iter().flatten()
    }

    /// The number of events kept.
    #[must_use]
    pub const fn len(&self) -> usize {
        self.len
    }

    /// `true` when nothing happened.
    #[must_use]
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// What one [`super::Executor::tick`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickOutcome {
    /// The state after the tick.
    pub state: LoopState,
    /// What happened.
    pub events: Events,
    /// The joint target sent this tick (degrees, after the step limit), if one was sent.
    pub target_deg: Option<[f64; 6]>,
    /// The latest complete joint feedback.
    pub measured: Option<JointState>,
    /// Its age at this tick.
    pub feedback_age: Option<Duration>,
    /// The bus state at this tick.
    pub bus: BusState,
    /// Frames received this tick.
    pub frames_in: u32,
    /// Frames sent this tick.
    pub frames_out: u32,
}

/// Counters over the executor's life (since construction or [`super::Executor::reset`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Ticks run.
    pub ticks: u64,
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames received (decodable or not).
    pub frames_received: u64,
    /// Ticks whose target the step limit cut.
    pub step_limited_ticks: u64,
    /// Policy steps begun.
    pub policy_steps: u64,
    /// Policy steps fed to the monitor.
    pub monitor_steps: u64,
    /// Policy steps skipped by late ticks.
    pub skipped_policy_steps: u64,
    /// Policy steps without a latent.
    pub latent_unavailable: u64,
    /// Policy steps the monitor refused.
    pub monitor_refused: u64,
    /// Interrupts.
    pub interrupts: u64,
    /// Replan requests.
    pub replans: u64,
    /// Chunks installed.
    pub chunks: u64,
    /// Chunks refused.
    pub chunks_refused: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// Sends refused with a full queue.
    pub tx_queue_full: u64,
    /// Frames that did not decode (ids of no PiPER message, wrong lengths).
    pub decode_errors: u64,
    /// Ticks whose event list overflowed.
    pub event_overflows: u64,
    /// Ticks that hit `max_frames_per_tick` while draining.
    pub drain_limit_hits: u64,
}
