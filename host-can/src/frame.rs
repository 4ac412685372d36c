//! A classic CAN 2.0 data frame with an 11-bit identifier, independent of any transport.

use core::fmt;

/// The largest standard (11-bit) CAN identifier, `0x7FF`.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// The number of data bytes a classic CAN frame carries at most.
pub const MAX_LEN: u8 = 8;

/// A classic CAN data frame: an 11-bit identifier (`0..=0x7FF`) and `0..=8` data bytes.
///
/// The fields are private so that every `Frame` holds those invariants; bytes past `len` are always
/// zero, so two frames with the same identifier and payload compare equal.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u16,
    data: [u8; 8],
    len: u8,
}

/// Why a [`Frame`] could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameError {
    /// The identifier does not fit 11 bits (it is above `0x7FF`).
    IdTooLarge(u32),
    /// More than 8 data bytes were given.
    TooLong(usize),
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::IdTooLarge(id) => write!(f, "CAN id {id:#x} does not fit 11 bits (max 0x7FF)"),
            Self::TooLong(n) => write!(f, "{n} data bytes given, a classic CAN frame carries at most 8"),
        }
    }
}

impl std::error::Error for FrameError {}

impl Frame {
    /// A frame with identifier `id` (`0..=0x7FF`) and payload `data` (`0..=8` bytes).
    ///
    /// # Errors
    /// [`FrameError::IdTooLarge`] above `0x7FF`, [`FrameError::TooLong`] for more than 8 bytes.
    pub fn new(id: u32, data: &[u8]) -> Result<Self, FrameError> {
        let id16 = u16::try_from(id).ok().filter(|&i| i <= MAX_STANDARD_ID).ok_or(FrameError::IdTooLarge(id))?;
        let len = u8::try_from(data.len()).ok().filter(|&n| n <= MAX_LEN).ok_or(FrameError::TooLong(data.len()))?;
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(Self { id: id16, data: bytes, len })
    }

    /// An 8-byte frame; `const` and infallible for identifiers the caller knows are 11-bit (the id is
    /// masked to `0x7FF`).
    #[must_use]
    pub const fn from_array(id: u16, data: [u8; 8]) -> Self {
        Self { id: id & MAX_STANDARD_ID, data, len: 8 }
    }

    /// The 11-bit identifier, `0..=0x7FF`.
    #[must_use]
    pub const fn id(&self) -> u16 {
        self.id
    }

    /// The data length code, `0..=8` bytes.
    #[must_use]
    pub const fn len(&self) -> u8 {
        self.len
    }

    /// `true` for a frame without data bytes.
    #[must_use]
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The payload, `len()` bytes.
    #[must_use]
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// All 8 data bytes; those past `len()` are zero.
    #[must_use]
    pub const fn raw_data(&self) -> [u8; 8] {
        self.data
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Frame({:#05x} [{}]", self.id, self.len)?;
        for b in self.data() {
            write!(f, " {b:02x}")?;
        }
        write!(f, ")")
    }
}
