//! CAN transports behind one trait, [`CanBus`]: non-blocking or bounded by a timeout, so a fixed-rate
//! loop can poll them every tick.
//!
//! * [`memory`]: an in-memory pair of endpoints with fault injection (drop, delay, silence, error
//!   frames, controller states) and a manual clock for deterministic tests.
//! * [`udp_multicast`]: python-can 4.6's `udp_multicast` wire format (one msgpack map per datagram),
//!   so any python-can tool, `piper_sdk` included, can be the peer.
//! * `socketcan` (feature `socketcan`, Linux): `can0` on a real arm, through the `socketcan` crate.
//!
//! What the caller sees, never swallowed: a refused send is a [`BusError`]; an error frame is returned
//! by [`CanBus::recv`] as [`BusError::ErrorFrame`] and moves [`CanBus::state`] as the frame says
//! (warning, passive, bus-off, back to active); a bus that stays quiet longer than the transport's
//! silence threshold is [`BusState::Silent`].

pub mod memory;
#[cfg(all(feature = "socketcan", target_os = "linux"))]
pub mod socketcan;
pub mod udp_multicast;

use core::fmt;
use std::io;
use std::time::Duration;

use crate::frame::Frame;

/// One CAN bus endpoint.
pub trait CanBus {
    /// Queues `frame` for transmission without waiting for the bus.
    ///
    /// # Errors
    /// [`BusError::BusOff`] while the controller is bus-off, [`BusError::TxQueueFull`] when the
    /// transmit queue is full, [`BusError::Io`] / [`BusError::Disconnected`] when the transport failed.
    fn send(&mut self, frame: &Frame) -> Result<(), BusError>;

    /// The next received frame, waiting at most `timeout` (`Duration::ZERO` polls); `Ok(None)` when
    /// nothing arrived in time.
    ///
    /// # Errors
    /// [`BusError::ErrorFrame`] when an error frame arrived (and [`CanBus::state`] has taken in its
    /// effect), [`BusError::Malformed`] / [`BusError::Unsupported`] for a frame that is no classic
    /// 11-bit data frame (the bus stays usable), [`BusError::Io`] / [`BusError::Disconnected`] when
    /// the transport failed.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError>;

    /// The bus state now, by precedence: `BusOff`, then `Silent`, then `Passive`, `Warning`, `Active`.
    fn state(&self) -> BusState;
}

/// The CAN controller's fault-confinement state (ISO 11898-1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ControllerState {
    /// Error active: normal operation.
    #[default]
    Active,
    /// An error counter reached the warning level (96).
    Warning,
    /// Error passive (a counter at 128 or above).
    Passive,
    /// Bus-off (transmit error counter above 255): the controller takes no part in the bus until it
    /// is restarted.
    BusOff,
}

/// What the caller sees of a bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BusState {
    /// Error active and frames arriving.
    Active,
    /// Error warning.
    Warning,
    /// Error passive.
    Passive,
    /// Bus-off: nothing can be sent.
    BusOff,
    /// No frame received for `silent_for`, longer than the transport's silence threshold.
    Silent {
        /// Time since the last received frame (or since the bus was opened).
        silent_for: Duration,
    },
}

impl BusState {
    /// Combines a controller state with the time since the last frame, by the precedence of
    /// [`CanBus::state`].
    #[must_use]
    pub fn from_parts(controller: ControllerState, since_last_rx: Duration, silence_after: Duration) -> Self {
        match controller {
            ControllerState::BusOff => Self::BusOff,
            _ if since_last_rx > silence_after => Self::Silent { silent_for: since_last_rx },
            ControllerState::Passive => Self::Passive,
            ControllerState::Warning => Self::Warning,
            ControllerState::Active => Self::Active,
        }
    }
}

/// A CAN error frame in SocketCAN's encoding (`linux/can/error.h`), the encoding python-can's
/// `is_error_frame` messages carry too: the error class bits in the identifier, details in the data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ErrorFrame {
    /// Error class bits (`CAN_ERR_*`, the identifier without the error flag).
    pub class: u32,
    /// Details: byte 1 holds the controller state bits for [`ErrorFrame::CONTROLLER`].
    pub data: [u8; 8],
}

impl ErrorFrame {
    /// `CAN_ERR_TX_TIMEOUT`: transmit timeout.
    pub const TX_TIMEOUT: u32 = 0x001;
    /// `CAN_ERR_LOSTARB`: lost arbitration.
    pub const LOST_ARBITRATION: u32 = 0x002;
    /// `CAN_ERR_CRTL`: controller problem, details in `data[1]`.
    pub const CONTROLLER: u32 = 0x004;
    /// `CAN_ERR_PROT`: protocol violation.
    pub const PROTOCOL: u32 = 0x008;
    /// `CAN_ERR_TRX`: transceiver status.
    pub const TRANSCEIVER: u32 = 0x010;
    /// `CAN_ERR_ACK`: no acknowledgement (nobody else on the bus, or the arm is unpowered).
    pub const NO_ACK: u32 = 0x020;
    /// `CAN_ERR_BUSOFF`: the controller went bus-off.
    pub const BUS_OFF: u32 = 0x040;
    /// `CAN_ERR_BUSERROR`: bus error.
    pub const BUS_ERROR: u32 = 0x080;
    /// `CAN_ERR_RESTARTED`: the controller restarted (back to error active).
    pub const RESTARTED: u32 = 0x100;

    /// `data[1]` bit: receive error counter reached the warning level.
    pub const CTRL_RX_WARNING: u8 = 0x04;
    /// `data[1]` bit: transmit error counter reached the warning level.
    pub const CTRL_TX_WARNING: u8 = 0x08;
    /// `data[1]` bit: receiver error passive.
    pub const CTRL_RX_PASSIVE: u8 = 0x10;
    /// `data[1]` bit: transmitter error passive.
    pub const CTRL_TX_PASSIVE: u8 = 0x20;
    /// `data[1]` bit: back to error active.
    pub const CTRL_ACTIVE: u8 = 0x40;

    /// An error frame with class bits `class` and detail bytes `data`.
    #[must_use]
    pub const fn new(class: u32, data: [u8; 8]) -> Self {
        Self { class, data }
    }

    /// An error frame reporting the controller state `state`.
    #[must_use]
    pub const fn controller(state: ControllerState) -> Self {
        let (class, ctrl) = match state {
            ControllerState::Active => (Self::CONTROLLER, Self::CTRL_ACTIVE),
            ControllerState::Warning => (Self::CONTROLLER, Self::CTRL_TX_WARNING),
            ControllerState::Passive => (Self::CONTROLLER, Self::CTRL_TX_PASSIVE),
            ControllerState::BusOff => (Self::BUS_OFF, 0),
        };
        Self { class, data: [0, ctrl, 0, 0, 0, 0, 0, 0] }
    }

    /// The controller state this frame reports, if it reports one: bus-off, restarted (active), or
    /// the `CAN_ERR_CRTL` warning / passive / active bits (the most severe wins).
    #[must_use]
    pub const fn controller_effect(&self) -> Option<ControllerState> {
        if self.class & Self::BUS_OFF != 0 {
            return Some(ControllerState::BusOff);
        }
        if self.class & Self::CONTROLLER != 0 {
            let c = self.data[1];
            if c & (Self::CTRL_RX_PASSIVE | Self::CTRL_TX_PASSIVE) != 0 {
                return Some(ControllerState::Passive);
            }
            if c & (Self::CTRL_RX_WARNING | Self::CTRL_TX_WARNING) != 0 {
                return Some(ControllerState::Warning);
            }
            if c & Self::CTRL_ACTIVE != 0 {
                return Some(ControllerState::Active);
            }
        }
        if self.class & Self::RESTARTED != 0 {
            return Some(ControllerState::Active);
        }
        None
    }
}

/// A frame the transport received but this crate does not carry: the bus stays usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unsupported {
    /// A 29-bit identifier (PiPER uses 11-bit ones only).
    ExtendedId(u32),
    /// A remote (RTR) frame.
    Remote(u32),
    /// A CAN FD frame.
    Fd(u32),
}

/// What went wrong on a bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BusError {
    /// The transport could not be opened (e.g. `can0` does not exist: `NotFound` / ENODEV).
    Open {
        /// What was opened (interface name, or group and port).
        target: String,
        /// The I/O error's kind.
        kind: io::ErrorKind,
        /// The OS error number, when there is one (19 = ENODEV, "No such device").
        os_code: Option<i32>,
    },
    /// An I/O call failed.
    Io {
        /// The call (`"send"`, `"recv"`, ...).
        op: &'static str,
        /// The I/O error's kind.
        kind: io::ErrorKind,
        /// The OS error number, when there is one.
        os_code: Option<i32>,
    },
    /// The controller is bus-off: nothing can be sent until it restarts.
    BusOff,
    /// The transmit queue is full (ENOBUFS on SocketCAN).
    TxQueueFull,
    /// An error frame arrived; [`CanBus::state`] reflects its [`ErrorFrame::controller_effect`].
    ErrorFrame(ErrorFrame),
    /// A received datagram that is not a valid frame of the wire format.
    Malformed(&'static str),
    /// A received frame this crate does not carry.
    Unsupported(Unsupported),
    /// The other end of an in-memory bus is gone.
    Disconnected,
}

impl BusError {
    pub(crate) fn io(op: &'static str, e: &io::Error) -> Self {
        if e.raw_os_error() == Some(105) {
            // ENOBUFS: the interface's transmit queue is full.
            return Self::TxQueueFull;
        }
        Self::Io { op, kind: e.kind(), os_code: e.raw_os_error() }
    }

    pub(crate) fn open(target: String, e: &io::Error) -> Self {
        Self::Open { target, kind: e.kind(), os_code: e.raw_os_error() }
    }

    /// `true` for errors after which the bus can still be used (error frames, frames this crate does
    /// not carry, a full queue, bus-off that may recover); `false` when the transport itself failed.
    #[must_use]
    pub const fn is_recoverable(&self) -> bool {
        matches!(
            self,
            Self::BusOff | Self::TxQueueFull | Self::ErrorFrame(_) | Self::Malformed(_) | Self::Unsupported(_)
        )
    }
}

/// The OS's text for an I/O error, `No such device (os error 19)`, or the kind's when there is no OS
/// error number.
fn os_text(kind: io::ErrorKind, os_code: Option<i32>) -> String {
    os_code.map_or_else(|| kind.to_string(), |code| io::Error::from_raw_os_error(code).to_string())
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Open { target, kind, os_code } => write!(f, "cannot open {target}: {}", os_text(*kind, *os_code)),
            Self::Io { op, kind, os_code } => write!(f, "{op} failed: {}", os_text(*kind, *os_code)),
            Self::BusOff => write!(f, "the CAN controller is bus-off"),
            Self::TxQueueFull => write!(f, "the transmit queue is full"),
            Self::ErrorFrame(e) => write!(f, "error frame: class {:#05x}, data {:02x?}", e.class, e.data),
            Self::Malformed(why) => write!(f, "malformed frame: {why}"),
            Self::Unsupported(u) => write!(f, "unsupported frame: {u:?}"),
            Self::Disconnected => write!(f, "the other end of the bus is gone"),
        }
    }
}

impl std::error::Error for BusError {}
