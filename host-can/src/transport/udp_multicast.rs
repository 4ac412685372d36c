//! python-can 4.6's `udp_multicast` interface, wire-compatible: any python-can program (`piper_sdk`'s
//! `CreateCanBus(..., bustype="udp_multicast")` included) on the same group and port is a peer.
//!
//! The wire format, as python-can 4.6.1 writes it (`can/interfaces/udp_multicast/`):
//!
//! * One UDP datagram per frame, sent to the group (IPv4 default `239.74.163.2`, port 43113; the
//!   IPv6 default `ff15:7079:7468:6f6e:6465:6d6f:6d63:6173` fails inside a loopback-only network
//!   namespace) with the multicast TTL (hop limit) 1.
//! * The payload is `msgpack.packb(dict, use_bin_type=True)` of an 11-entry map, in this order:
//!   `timestamp` (float 64, the sender's `Message.timestamp`, seconds), `arbitration_id` (int),
//!   `is_extended_id`, `is_remote_frame`, `is_error_frame` (bool), `channel` (nil or the sender's
//!   channel), `dlc` (int), `data` (bin), `is_fd`, `bitrate_switch`, `error_state_indicator` (bool).
//! * The receiver replaces `timestamp` with its own kernel receive time, builds
//!   `can.Message(check=True, **map)` (an unknown key is an error there), and drops FD frames unless
//!   the bus was opened with `fd=True` (the default).
//! * python-can binds its one socket to the group port with `SO_REUSEADDR` and `SO_REUSEPORT`, sends
//!   from it, keeps `IP_MULTICAST_LOOP` on and filters nothing: a python-can bus receives its own
//!   frames (`receive_own_messages=True` is refused, but own frames arrive anyway).
//!
//! This transport receives on a socket bound like python-can's (so both share the port) and sends
//! from a second socket with its own ephemeral port; datagrams from that port are its own and are
//! skipped, so [`CanBus::recv`] never returns a frame this bus sent. Error frames (`is_error_frame`)
//! carry SocketCAN's error encoding ([`ErrorFrame`]) and move [`CanBus::state`]; a peer can thus
//! inject warning, passive or bus-off states, which refuse sends until an error frame reports the
//! controller active or restarted again.
//!
//! Use it only on loopback or inside a network namespace that holds nothing but loopback: multicast
//! on a real network reaches every host that joins the group.

use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use rmp::Marker;
use rmp::decode::RmpRead;
use socket2::{Domain, Protocol, Socket, Type};

use super::{BusError, BusState, CanBus, ControllerState, ErrorFrame, Unsupported};
use crate::frame::{Frame, MAX_STANDARD_ID};

/// python-can's IPv4 default group, `239.74.163.2`.
pub const DEFAULT_GROUP: Ipv4Addr = Ipv4Addr::new(239, 74, 163, 2);

/// python-can's default port, 43113.
pub const DEFAULT_PORT: u16 = 43113;

/// The longest datagram [`encode`] writes: 192 bytes covers an 8-byte frame with any id.
pub const MAX_ENCODED: usize = 192;

/// The largest datagram python-can reads (`max_buffer`), 4096 bytes.
pub const MAX_DATAGRAM: usize = 4096;

/// How a [`UdpMulticastBus`] is opened.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UdpMulticastConfig {
    /// The IPv4 multicast group (`224.0.0.0/4`).
    pub group: Ipv4Addr,
    /// The UDP port.
    pub port: u16,
    /// Multicast TTL, 1 (python-can's default) keeps datagrams on the local network.
    pub ttl: u32,
    /// The interface address to join and send on; `UNSPECIFIED` lets the routing table choose.
    pub interface: Ipv4Addr,
    /// Receive silence longer than this makes [`CanBus::state`] [`BusState::Silent`].
    pub silence_after: Duration,
}

impl Default for UdpMulticastConfig {
    /// python-can's IPv4 defaults, TTL 1, silence after 50 ms.
    fn default() -> Self {
        Self {
            group: DEFAULT_GROUP,
            port: DEFAULT_PORT,
            ttl: 1,
            interface: Ipv4Addr::UNSPECIFIED,
            silence_after: Duration::from_millis(50),
        }
    }
}

/// A decoded datagram.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WireFrame {
    /// A classic data frame with an 11-bit identifier.
    Data(Frame),
    /// An error frame.
    Error(ErrorFrame),
}

/// A CAN bus over python-can's `udp_multicast` wire format.
#[derive(Debug)]
pub struct UdpMulticastBus {
    rx: UdpSocket,
    tx: UdpSocket,
    tx_port: u16,
    dest: SocketAddrV4,
    controller: ControllerState,
    silence_after: Duration,
    last_rx: Instant,
    buf: Box<[u8; MAX_DATAGRAM]>,
}

fn open_err(config: &UdpMulticastConfig, e: &io::Error) -> BusError {
    BusError::open(format!("udp_multicast {}:{}", config.group, config.port), e)
}

impl UdpMulticastBus {
    /// Joins `config.group` on `config.port`.
    ///
    /// # Errors
    /// [`BusError::Open`] when the group is not multicast or a socket call fails (no multicast
    /// route, for one).
    pub fn open(config: &UdpMulticastConfig) -> Result<Self, BusError> {
        if !config.group.is_multicast() {
            return Err(open_err(config, &io::Error::new(io::ErrorKind::InvalidInput, "not a multicast group")));
        }
        let err = |e: io::Error| open_err(config, &e);
        let rx = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)).map_err(err)?;
        rx.set_reuse_address(true).map_err(err)?;
        rx.set_reuse_port(true).map_err(err)?;
        rx.bind(&SocketAddr::from((Ipv4Addr::UNSPECIFIED, config.port)).into()).map_err(err)?;
        rx.join_multicast_v4(&config.group, &config.interface).map_err(err)?;
        rx.set_multicast_loop_v4(true).map_err(err)?;
        // The send socket's ephemeral port tells our own looped-back datagrams apart; it must differ
        // from the group port every python-can peer sends from.
        let mut attempt = 0;
        let (tx, tx_port) = loop {
            let tx = Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)).map_err(err)?;
            tx.bind(&SocketAddr::from((Ipv4Addr::UNSPECIFIED, 0)).into()).map_err(err)?;
            let port = tx.local_addr().map_err(err)?.as_socket().map_or(0, |a| a.port());
            attempt += 1;
            if port != config.port && port != 0 {
                break (tx, port);
            }
            if attempt > 8 {
                return Err(err(io::Error::new(io::ErrorKind::AddrInUse, "no send port apart from the group port")));
            }
        };
        tx.set_multicast_ttl_v4(config.ttl).map_err(err)?;
        tx.set_multicast_loop_v4(true).map_err(err)?;
        if !config.interface.is_unspecified() {
            tx.set_multicast_if_v4(&config.interface).map_err(err)?;
        }
        Ok(Self {
            rx: rx.into(),
            tx: tx.into(),
            tx_port,
            dest: SocketAddrV4::new(config.group, config.port),
            controller: ControllerState::Active,
            silence_after: config.silence_after,
            last_rx: Instant::now(),
            buf: Box::new([0; MAX_DATAGRAM]),
        })
    }

    /// The local port this bus sends from (datagrams from it are its own).
    #[must_use]
    pub const fn send_port(&self) -> u16 {
        self.tx_port
    }

    /// Sends an error frame, as an emulator injecting bus faults does.
    ///
    /// # Errors
    /// [`BusError::Io`] when the socket fails.
    pub fn send_error_frame(&mut self, frame: &ErrorFrame) -> Result<(), BusError> {
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&WireFrame::Error(*frame), unix_now(), &mut out);
        self.tx.send_to(&out[..n], self.dest).map_err(|e| BusError::io("send", &e))?;
        Ok(())
    }

    fn set_wait(&self, remaining: Duration) -> io::Result<()> {
        if remaining.is_zero() {
            self.rx.set_nonblocking(true)
        } else {
            self.rx.set_nonblocking(false)?;
            self.rx.set_read_timeout(Some(remaining))
        }
    }
}

fn unix_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

impl CanBus for UdpMulticastBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        if self.controller == ControllerState::BusOff {
            return Err(BusError::BusOff);
        }
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&WireFrame::Data(*frame), unix_now(), &mut out);
        let sent = self.tx.send_to(&out[..n], self.dest).map_err(|e| BusError::io("send", &e))?;
        if sent < n {
            return Err(BusError::TxQueueFull);
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            self.set_wait(remaining).map_err(|e| BusError::io("recv", &e))?;
            let (n, from) = match self.rx.recv_from(&mut self.buf[..]) {
                Ok(r) => r,
                Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => return Ok(None),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(BusError::io("recv", &e)),
            };
            if from.port() == self.tx_port {
                continue; // our own frame, looped back
            }
            self.last_rx = Instant::now();
            return match decode(&self.buf[..n])? {
                WireFrame::Data(f) => Ok(Some(f)),
                WireFrame::Error(e) => {
                    if let Some(state) = e.controller_effect() {
                        self.controller = state;
                    }
                    Err(BusError::ErrorFrame(e))
                }
            };
        }
    }

    fn state(&self) -> BusState {
        BusState::from_parts(self.controller, self.last_rx.elapsed(), self.silence_after)
    }
}

/// A `&mut [u8]` writer that counts; overflow cannot happen for the fixed-size maps written here.
struct Out<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl io::Write for Out<'_> {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let end = self.at + data.len();
        let dst = self.buf.get_mut(self.at..end).ok_or(io::ErrorKind::WriteZero)?;
        dst.copy_from_slice(data);
        self.at = end;
        Ok(data.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Encodes `frame` as python-can 4.6 does, with sender timestamp `timestamp` (seconds); returns the
/// datagram length. `out` must hold [`MAX_ENCODED`] bytes (an 8-byte frame takes 162); a shorter
/// buffer yields 0.
pub fn encode(frame: &WireFrame, timestamp: f64, out: &mut [u8]) -> usize {
    let (id, extended, error, data): (u32, bool, bool, &[u8]) = match frame {
        WireFrame::Data(f) => (u32::from(f.id()), false, false, f.data()),
        WireFrame::Error(e) => (e.class, e.class > u32::from(MAX_STANDARD_ID), true, &e.data),
    };
    let mut w = Out { buf: out, at: 0 };
    let ok = (|| -> Result<(), rmp::encode::ValueWriteError> {
        use rmp::encode::{write_bin, write_bool, write_f64, write_map_len, write_nil, write_str, write_uint};
        write_map_len(&mut w, 11)?;
        write_str(&mut w, "timestamp")?;
        write_f64(&mut w, timestamp)?;
        write_str(&mut w, "arbitration_id")?;
        write_uint(&mut w, u64::from(id))?;
        write_str(&mut w, "is_extended_id")?;
        write_bool(&mut w, extended).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        write_str(&mut w, "is_remote_frame")?;
        write_bool(&mut w, false).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        write_str(&mut w, "is_error_frame")?;
        write_bool(&mut w, error).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        write_str(&mut w, "channel")?;
        write_nil(&mut w).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        write_str(&mut w, "dlc")?;
        write_uint(&mut w, data.len() as u64)?;
        write_str(&mut w, "data")?;
        write_bin(&mut w, data)?;
        write_str(&mut w, "is_fd")?;
        write_bool(&mut w, false).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        write_str(&mut w, "bitrate_switch")?;
        write_bool(&mut w, false).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        write_str(&mut w, "error_state_indicator")?;
        write_bool(&mut w, false).map_err(rmp::encode::ValueWriteError::InvalidMarkerWrite)?;
        Ok(())
    })();
    if ok.is_ok() { w.at } else { 0 }
}

/// One msgpack value, borrowed from the datagram.
enum Val<'a> {
    Nil,
    Bool(bool),
    Int(i128),
    Float,
    Str(&'a [u8]),
    Bin(&'a [u8]),
    Array(u32),
    Map(u32),
    Ext,
}

const MALFORMED: BusError = BusError::Malformed("not a python-can udp_multicast msgpack map");

fn take<'a>(rd: &mut &'a [u8], n: usize) -> Result<&'a [u8], BusError> {
    if rd.len() < n {
        return Err(BusError::Malformed("msgpack value runs past the datagram"));
    }
    let (head, tail) = rd.split_at(n);
    *rd = tail;
    Ok(head)
}

fn read_val<'a>(rd: &mut &'a [u8]) -> Result<Val<'a>, BusError> {
    let m = rmp::decode::read_marker(rd).map_err(|_| MALFORMED)?;
    let e = |_| MALFORMED;
    Ok(match m {
        Marker::Null => Val::Nil,
        Marker::True => Val::Bool(true),
        Marker::False => Val::Bool(false),
        Marker::FixPos(v) => Val::Int(i128::from(v)),
        Marker::FixNeg(v) => Val::Int(i128::from(v)),
        Marker::U8 => Val::Int(i128::from(rd.read_data_u8().map_err(e)?)),
        Marker::U16 => Val::Int(i128::from(rd.read_data_u16().map_err(e)?)),
        Marker::U32 => Val::Int(i128::from(rd.read_data_u32().map_err(e)?)),
        Marker::U64 => Val::Int(i128::from(rd.read_data_u64().map_err(e)?)),
        Marker::I8 => Val::Int(i128::from(rd.read_data_i8().map_err(e)?)),
        Marker::I16 => Val::Int(i128::from(rd.read_data_i16().map_err(e)?)),
        Marker::I32 => Val::Int(i128::from(rd.read_data_i32().map_err(e)?)),
        Marker::I64 => Val::Int(i128::from(rd.read_data_i64().map_err(e)?)),
        Marker::F32 => {
            rd.read_data_f32().map_err(e)?;
            Val::Float
        }
        Marker::F64 => {
            rd.read_data_f64().map_err(e)?;
            Val::Float
        }
        Marker::FixStr(n) => Val::Str(take(rd, usize::from(n))?),
        Marker::Str8 => {
            let n = rd.read_data_u8().map_err(e)?;
            Val::Str(take(rd, usize::from(n))?)
        }
        Marker::Str16 => {
            let n = rd.read_data_u16().map_err(e)?;
            Val::Str(take(rd, usize::from(n))?)
        }
        Marker::Str32 => {
            let n = rd.read_data_u32().map_err(e)?;
            Val::Str(take(rd, usize::try_from(n).map_err(|_| MALFORMED)?)?)
        }
        Marker::Bin8 => {
            let n = rd.read_data_u8().map_err(e)?;
            Val::Bin(take(rd, usize::from(n))?)
        }
        Marker::Bin16 => {
            let n = rd.read_data_u16().map_err(e)?;
            Val::Bin(take(rd, usize::from(n))?)
        }
        Marker::Bin32 => {
            let n = rd.read_data_u32().map_err(e)?;
            Val::Bin(take(rd, usize::try_from(n).map_err(|_| MALFORMED)?)?)
        }
        Marker::FixArray(n) => Val::Array(u32::from(n)),
        Marker::Array16 => Val::Array(u32::from(rd.read_data_u16().map_err(e)?)),
        Marker::Array32 => Val::Array(rd.read_data_u32().map_err(e)?),
        Marker::FixMap(n) => Val::Map(u32::from(n)),
        Marker::Map16 => Val::Map(u32::from(rd.read_data_u16().map_err(e)?)),
        Marker::Map32 => Val::Map(rd.read_data_u32().map_err(e)?),
        Marker::FixExt1 | Marker::FixExt2 | Marker::FixExt4 | Marker::FixExt8 | Marker::FixExt16 => {
            let n = match m {
                Marker::FixExt1 => 1,
                Marker::FixExt2 => 2,
                Marker::FixExt4 => 4,
                Marker::FixExt8 => 8,
                _ => 16,
            };
            take(rd, n + 1)?;
            Val::Ext
        }
        Marker::Ext8 | Marker::Ext16 | Marker::Ext32 => {
            let n = match m {
                Marker::Ext8 => u32::from(rd.read_data_u8().map_err(e)?),
                Marker::Ext16 => u32::from(rd.read_data_u16().map_err(e)?),
                _ => rd.read_data_u32().map_err(e)?,
            };
            take(rd, usize::try_from(n).map_err(|_| MALFORMED)? + 1)?;
            Val::Ext
        }
        Marker::Reserved => return Err(MALFORMED),
    })
}

/// Skips the rest of a value whose head `v` was read (nested arrays and maps, bounded depth).
fn skip(rd: &mut &[u8], v: &Val<'_>, depth: u8) -> Result<(), BusError> {
    let items = match *v {
        Val::Array(n) => u64::from(n),
        Val::Map(n) => 2 * u64::from(n),
        _ => return Ok(()),
    };
    if depth > 8 {
        return Err(BusError::Malformed("msgpack nested too deeply"));
    }
    for _ in 0..items {
        let inner = read_val(rd)?;
        skip(rd, &inner, depth + 1)?;
    }
    Ok(())
}

fn as_bool(v: &Val<'_>) -> Result<bool, BusError> {
    match *v {
        Val::Bool(b) => Ok(b),
        Val::Int(i) => Ok(i != 0),
        Val::Nil => Ok(false),
        _ => Err(BusError::Malformed("a flag is not a bool")),
    }
}

/// Decodes one python-can `udp_multicast` datagram.
///
/// Keys may come in any order; unknown keys are skipped; `data` may be bin (what python-can sends)
/// or an array of integers; a str is refused (python-can's `can.Message` takes no text as data). A missing `is_extended_id` means extended, as `can.Message` defaults.
///
/// # Errors
/// [`BusError::Malformed`] for anything that is no such map (or more than 8 data bytes),
/// [`BusError::Unsupported`] for remote, FD and 29-bit data frames.
pub fn decode(datagram: &[u8]) -> Result<WireFrame, BusError> {
    let mut rd = datagram;
    let Val::Map(entries) = read_val(&mut rd)? else { return Err(MALFORMED) };
    let mut id: Option<i128> = None;
    let (mut extended, mut remote, mut error, mut fd) = (true, false, false, false);
    let mut data = [0u8; 8];
    let mut len: Option<usize> = None;
    for _ in 0..entries {
        let Val::Str(key) = read_val(&mut rd)? else { return Err(MALFORMED) };
        let v = read_val(&mut rd)?;
        match key {
            b"arbitration_id" => {
                let Val::Int(i) = v else { return Err(BusError::Malformed("arbitration_id is not an int")) };
                id = Some(i);
            }
            b"is_extended_id" => extended = as_bool(&v)?,
            b"is_remote_frame" => remote = as_bool(&v)?,
            b"is_error_frame" => error = as_bool(&v)?,
            b"is_fd" => fd = as_bool(&v)?,
            b"data" => match v {
                Val::Bin(b) => {
                    let dst = data.get_mut(..b.len()).ok_or(BusError::Malformed("more than 8 data bytes"))?;
                    dst.copy_from_slice(b);
                    len = Some(b.len());
                }
                Val::Array(n) => {
                    let n = usize::try_from(n).map_err(|_| MALFORMED)?;
                    if n > 8 {
                        return Err(BusError::Malformed("more than 8 data bytes"));
                    }
                    for slot in data.iter_mut().take(n) {
                        let Val::Int(b) = read_val(&mut rd)? else { return Err(MALFORMED) };
                        *slot = u8::try_from(b).map_err(|_| BusError::Malformed("a data byte is not 0..=255"))?;
                    }
                    len = Some(n);
                }
                Val::Nil => len = Some(0),
                _ => return Err(BusError::Malformed("data is not bytes")),
            },
            _ => skip(&mut rd, &v, 0)?,
        }
    }
    let id = id.ok_or(BusError::Malformed("no arbitration_id"))?;
    let id = u32::try_from(id).map_err(|_| BusError::Malformed("arbitration_id out of range"))?;
    let n = len.unwrap_or(0);
    if error {
        return Ok(WireFrame::Error(ErrorFrame::new(id, data)));
    }
    if fd {
        return Err(BusError::Unsupported(Unsupported::Fd(id)));
    }
    if remote {
        return Err(BusError::Unsupported(Unsupported::Remote(id)));
    }
    if extended {
        return Err(BusError::Unsupported(Unsupported::ExtendedId(id)));
    }
    Frame::new(id, &data[..n]).map(WireFrame::Data).map_err(|_| BusError::Malformed("standard id above 0x7FF"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `pack_message(can.Message(arbitration_id=0x123, data=[1, 2, 3], is_extended_id=False))` from
    /// python-can 4.6.1 (timestamp 0.0).
    const PYTHON_CAN_0X123: &str = concat!(
        "8ba974696d657374616d70cb0000000000000000ae6172626974726174696f6e5f6964cd0123ae69735f657874656e",
        "6465645f6964c2af69735f72656d6f74655f6672616d65c2ae69735f6572726f725f6672616d65c2a76368616e6e65",
        "6cc0a3646c6303a464617461c403010203a569735f6664c2ae626974726174655f737769746368c2b56572726f725f",
        "73746174655f696e64696361746f72c2"
    );

    fn unhex(s: &str) -> Vec<u8> {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
    }

    #[test]
    fn byte_identical_to_python_can() {
        let frame = Frame::new(0x123, &[1, 2, 3]).unwrap();
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&WireFrame::Data(frame), 0.0, &mut out);
        assert_eq!(out[..n], unhex(PYTHON_CAN_0X123)[..]);
        assert_eq!(decode(&out[..n]).unwrap(), WireFrame::Data(frame));
    }

    #[test]
    fn eight_bytes_fit_and_round_trip() {
        let frame = Frame::new(0x7FF, &[0xFF; 8]).unwrap();
        let mut out = [0u8; MAX_ENCODED];
        let n = encode(&WireFrame::Data(frame), 1.7e9, &mut out);
        assert_eq!(n, 162);
        assert_eq!(decode(&out[..n]).unwrap(), WireFrame::Data(frame));
        let err = ErrorFrame::controller(ControllerState::BusOff);
        let n = encode(&WireFrame::Error(err), 0.0, &mut out);
        assert_eq!(decode(&out[..n]).unwrap(), WireFrame::Error(err));
        assert_eq!(encode(&WireFrame::Data(frame), 0.0, &mut out[..20]), 0);
    }

    #[test]
    fn refuses_what_is_not_a_classic_frame() {
        let base = unhex(PYTHON_CAN_0X123);
        // is_extended_id: c2 -> c3
        let mut ext = base.clone();
        let at = base.windows(15).position(|w| w == b"\xaeis_extended_id").unwrap() + 15;
        ext[at] = 0xC3;
        assert_eq!(decode(&ext), Err(BusError::Unsupported(Unsupported::ExtendedId(0x123))));
        for cut in 0..base.len() {
            assert!(decode(&base[..cut]).is_err(), "truncated at {cut}");
        }
        assert!(decode(&[0x90]).is_err());
        assert!(decode(&[]).is_err());
    }

    #[test]
    fn data_as_a_string_is_a_receive_error() {
        // python-can builds `can.Message(data=...)` from bytes; a msgpack str there (`a3 01 02 03`
        // in place of bin `c4 03 01 02 03`) is no frame of the wire format.
        let base = unhex(PYTHON_CAN_0X123);
        let at = base.windows(5).position(|w| w == b"\xc4\x03\x01\x02\x03").unwrap();
        let mut text = base[..at].to_vec();
        text.extend_from_slice(b"\xa3\x01\x02\x03");
        text.extend_from_slice(&base[at + 5..]);
        assert_eq!(decode(&text), Err(BusError::Malformed("data is not bytes")));
        // A str8 of the same bytes likewise.
        let mut text8 = base[..at].to_vec();
        text8.extend_from_slice(b"\xd9\x03\x01\x02\x03");
        text8.extend_from_slice(&base[at + 5..]);
        assert_eq!(decode(&text8), Err(BusError::Malformed("data is not bytes")));
    }
}
