//! CDR as rosidl, Fast-DDS and Cyclone DDS put it on the wire and into bags: the 4-byte
//! encapsulation header (`00 01 00 00` for little-endian CDR), then the message in classic CDR with
//! alignment counted from the end of that header, no trailing padding.
//!
//! The body is `cdr-encoding` (the crate `RustDDS` and ros2-client use), so these bytes are also what
//! the node sends and receives over DDS.
//!
//! Decoding is strict, the same for a DDS sample and a recorded message ([`decode`],
//! [`decode_parts`]); every sample it refuses is counted `undecodable_*` by the node:
//!
//! * the encapsulation must be classic CDR, `CDR_LE` or `CDR_BE`: a parameter list (`PL_CDR_*`), XCDR2
//!   or any other identifier is refused (a ROS 2 message is a final type, never a parameter list);
//! * every string's length counts its terminating NUL, and that last byte must be NUL, the others
//!   not ([`cdr_string`]; a length of 0, no NUL at all, is refused too);
//! * at most 3 bytes may follow the message: the padding of an RTPS payload to a multiple of 4;
//!   more is refused ([`CdrError::Trailing`]).
//!
//! Nothing else is tolerated, so there is no tolerance to count.

use std::fmt;

use byteorder::{BigEndian, LittleEndian};
use serde::de::{self, Deserialize, Deserializer, Visitor};

use crate::msg::RosMessage;

/// The encapsulation header of little-endian CDR (`CDR_LE`).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// The encapsulation header of big-endian CDR (`CDR_BE`), accepted when decoding.
pub const CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// Why bytes could not be encoded or decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CdrError {
    /// Fewer than the 4 bytes of the encapsulation header.
    Short(usize),
    /// An encapsulation other than classic CDR (`00 00` or `00 01`).
    Encapsulation([u8; 2]),
    /// The body does not decode as the message (truncated, invalid UTF-8, ...).
    Body(String),
    /// More than 3 bytes (alignment padding) follow the message.
    Trailing(usize),
    /// A string or sequence is longer than CDR's 32-bit length allows.
    TooLong(&'static str, usize),
}

impl fmt::Display for CdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Short(n) => write!(f, "CDR: {n} bytes, shorter than the 4-byte encapsulation header"),
            Self::Encapsulation(e) => write!(f, "CDR: encapsulation {:02x} {:02x} is not classic CDR", e[0], e[1]),
            Self::Body(e) => write!(f, "CDR: {e}"),
            Self::Trailing(n) => write!(f, "CDR: {n} bytes follow the message"),
            Self::TooLong(what, n) => write!(f, "CDR: {what} has {n} elements, more than a 32-bit length holds"),
        }
    }
}

impl std::error::Error for CdrError {}

/// The message as little-endian CDR with its encapsulation header.
///
/// # Errors
/// A string or sequence too long for CDR's 32-bit lengths ([`RosMessage::check_lengths`]), or a
/// serde error of the message type.
pub fn encode<M: RosMessage>(message: &M) -> Result<Vec<u8>, CdrError> {
    message.check_lengths()?;
    let body = cdr_encoding::to_vec::<M, LittleEndian>(message).map_err(|e| CdrError::Body(e.to_string()))?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Checks that a sequence of `len` elements (or a string of `len` bytes plus its NUL) fits CDR's
/// 32-bit length.
///
/// # Errors
/// [`CdrError::TooLong`].
pub fn check_len(what: &'static str, len: usize) -> Result<(), CdrError> {
    if u32::try_from(len).is_ok_and(|n| n < u32::MAX) { Ok(()) } else { Err(CdrError::TooLong(what, len)) }
}

/// Decodes CDR (either byte order) with its encapsulation header (see the module documentation).
///
/// # Errors
/// See [`CdrError`].
pub fn decode<M: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<M, CdrError> {
    let (header, body) = bytes.split_at_checked(4).ok_or(CdrError::Short(bytes.len()))?;
    decode_parts([header[0], header[1]], body)
}

/// Decodes a CDR body whose encapsulation identifier is `encapsulation` (a DDS sample's
/// representation identifier, or the first two bytes of [`decode`]'s input).
///
/// # Errors
/// An encapsulation other than `CDR_LE`/`CDR_BE`, a body that does not decode as `M`, more than 3
/// bytes after it.
pub fn decode_parts<M: for<'de> Deserialize<'de>>(encapsulation: [u8; 2], body: &[u8]) -> Result<M, CdrError> {
    let (message, used) = match encapsulation {
        [0x00, 0x01] => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<M, BigEndian>(body),
        other => return Err(CdrError::Encapsulation(other)),
    }
    .map_err(|e| CdrError::Body(e.to_string()))?;
    let rest = body.len().saturating_sub(used);
    if rest > 3 {
        return Err(CdrError::Trailing(rest));
    }
    Ok(message)
}

/// Deserializes a CDR `string` strictly (serde `deserialize_with`): CDR puts a string as its length
/// (bytes + 1), its UTF-8 bytes and a NUL, the same layout as a byte sequence, so it is read as bytes
/// and refused unless the last byte is the only NUL. (`cdr-encoding`'s own string decoder drops the
/// last byte whatever it is, so `"ep"` sent without its NUL would arrive as `"e"`.)
///
/// # Errors
/// No terminating NUL, a NUL inside, invalid UTF-8, or the deserializer's own error.
pub fn cdr_string<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    struct Strict;
    impl Visitor<'_> for Strict {
        type Value = String;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a CDR string: UTF-8 bytes and a terminating NUL")
        }

        fn visit_bytes<E: de::Error>(self, bytes: &[u8]) -> Result<String, E> {
            let Some((0, text)) = bytes.split_last() else {
                return Err(E::custom(format!("a string of {} bytes does not end with its NUL", bytes.len())));
            };
            if text.contains(&0) {
                return Err(E::custom("a string has a NUL before its end"));
            }
            std::str::from_utf8(text).map(str::to_owned).map_err(|e| E::custom(format!("a string is not UTF-8: {e}")))
        }
    }
    d.deserialize_bytes(Strict)
}
