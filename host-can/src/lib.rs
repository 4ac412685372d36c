//! # vla-corrector-can
//!
//! The CAN layer under VLA-Corrector's AgileX PiPER loop: the arm's protocol and the buses it runs on.
//!
//! * [`protocol`]: typed, allocation-free encode/decode of every PiPER frame the loop uses (commands
//!   0x150-0x159, 0x471; feedback 0x2A1-0x2A8, 0x251-0x256) in physical units ([`units`]), range
//!   checked on encode (joint limits included: an error, never a clamp), total on decode (any frame
//!   gives a message or a typed error, never a panic). Checked frame for frame against AgileX's
//!   `piper_sdk` 0.6.2 (`tests/piper_sdk/`).
//! * [`transport`]: one non-blocking [`CanBus`] trait over an in-memory bus with fault injection
//!   ([`transport::memory`]), python-can's `udp_multicast` wire format ([`transport::udp_multicast`])
//!   and SocketCAN (`transport::socketcan`, feature `socketcan`). Bus errors, bus-off and silence are
//!   [`BusState`]s and [`BusError`]s the caller sees, never swallowed.
//! * [`executor`]: the real-time chunk executor: [`executor::Executor::tick`] streams joint targets
//!   interpolated from the current action chunk at a fixed rate (driver: [`executor::driver`]),
//!   feeds a core `Monitor` once per policy step, drops the stale rest and replans on an Interrupt,
//!   and enforces the safety rules (joint limits, step limit, feedback watchdog, arm faults,
//!   emergency stop) as the typed states of [`executor::LoopState`]; no allocation, no blocking.
//! * [`kinematics`]: the PiPER's forward kinematics (`piper_sdk`'s DH table, checked against its FK
//!   to 1e-6) and the Cartesian [`kinematics::Workspace`] the executor enforces.
//! * [`emulator`]: an emulated PiPER over any [`CanBus`] (first-order joints, 200 Hz feedback, fault
//!   injection); binary `piper-emulator` runs it on `udp_multicast`.
//! * [`Frame`]: a classic CAN frame (11-bit id, 0..=8 bytes) independent of any transport.
//!
//! ```
//! use vla_corrector_can::protocol::{JointTargets, Message};
//!
//! let targets = JointTargets::from_degrees([10.0, 45.0, -30.0, 0.0, 20.5, -90.0]).unwrap();
//! let frames = targets.frames(); // 0x155, 0x156, 0x157
//! assert_eq!(frames[0].id(), 0x155);
//! assert_eq!(frames[0].data(), &[0x00, 0x00, 0x27, 0x10, 0x00, 0x00, 0xAF, 0xC8]);
//! let Ok(Message::JointTarget(pair)) = Message::decode(&frames[2]) else { unreachable!() };
//! assert_eq!(pair.first.degrees(), 20.5);
//! // Outside J2's 0..=180 degrees: an error value, nothing is clamped.
//! assert!(JointTargets::from_degrees([0.0, 181.0, 0.0, 0.0, 0.0, 0.0]).is_err());
//! ```
#![forbid(unsafe_code)]
#![deny(missing_docs)]
#![warn(clippy::pedantic)]
#![allow(clippy::module_name_repetitions)]

pub mod emulator;
pub mod executor;
mod frame;
pub mod kinematics;
pub mod protocol;
pub mod transport;
pub mod units;

pub use frame::{Frame, FrameError, MAX_LEN, MAX_STANDARD_ID};
pub use transport::{BusError, BusState, CanBus, ControllerState};
