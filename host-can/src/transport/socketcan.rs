//! SocketCAN (Linux), through the `socketcan` crate: `can0` on a real PiPER at 1 Mbit/s (bring the
//! interface up first: `ip link set can0 up type can bitrate 1000000`).
//!
//! The socket is non-blocking (a full transmit queue is [`BusError::TxQueueFull`], never a stall)
//! and accepts every error frame, so controller warnings, error-passive, bus-off and restarts reach
//! [`CanBus::recv`] as [`BusError::ErrorFrame`] and [`CanBus::state`]. While bus-off, `send` is
//! refused with [`BusError::BusOff`] until the kernel reports a restart (`ip link set can0 type can
//! restart-ms 100` makes it restart by itself).

use std::time::{Duration, Instant};

use socketcan::{CanDataFrame, CanFrame, CanSocket, EmbeddedFrame, Frame as _, Socket, SocketOptions, StandardId};

use super::{BusError, BusState, CanBus, ControllerState, ErrorFrame, Unsupported};
use crate::frame::Frame;

/// A CAN bus on a SocketCAN interface.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    controller: ControllerState,
    silence_after: Duration,
    last_rx: Instant,
}

impl SocketCanBus {
    /// Opens `interface` (e.g. `"can0"`); silence longer than `silence_after` makes
    /// [`CanBus::state`] [`BusState::Silent`].
    ///
    /// # Errors
    /// [`BusError::Open`] when the interface does not exist (os error 19, ENODEV, "No such device"),
    /// the kernel has no CAN support, or a socket option fails.
    pub fn open(interface: &str, silence_after: Duration) -> Result<Self, BusError> {
        let err = |e: std::io::Error| BusError::open(format!("socketcan {interface}"), &e);
        let socket = CanSocket::open(interface).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        socket.set_error_filter_accept_all().map_err(err)?;
        Ok(Self { socket, controller: ControllerState::Active, silence_after, last_rx: Instant::now() })
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if self.controller == ControllerState::BusOff {
            return Err(BusError::BusOff);
        }
        let id = StandardId::new(frame.id()).ok_or(BusError::Malformed("standard id above 0x7FF"))?;
        let data = CanDataFrame::new(id, frame.data()).ok_or(BusError::Malformed("more than 8 data bytes"))?;
        match self.socket.write_frame(&CanFrame::Data(data)) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Err(BusError::TxQueueFull),
            Err(e) => Err(BusError::io("send", &e)),
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let got = match self.socket.read_frame_timeout(timeout) {
            Ok(f) => f,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                return Ok(None);
            }
            Err(e) => return Err(BusError::io("recv", &e)),
        };
        self.last_rx = Instant::now();
        match got {
            CanFrame::Data(d) => {
                if d.is_extended() {
                    return Err(BusError::Unsupported(Unsupported::ExtendedId(d.raw_id())));
                }
                Frame::new(d.raw_id(), d.data()).map(Some).map_err(|_| BusError::Malformed("bad classic frame"))
            }
            CanFrame::Remote(r) => Err(BusError::Unsupported(Unsupported::Remote(r.raw_id()))),
            CanFrame::Error(e) => {
                let mut data = [0u8; 8];
                let src = e.data();
                let n = src.len().min(8);
                data[..n].copy_from_slice(&src[..n]);
                let frame = ErrorFrame::new(e.error_bits(), data);
                if let Some(state) = frame.controller_effect() {
                    self.controller = state;
                }
                Err(BusError::ErrorFrame(frame))
            }
        }
    }

    fn state(&self) -> BusState {
        BusState::from_parts(self.controller, self.last_rx.elapsed(), self.silence_after)
    }
}
