//! A classic CAN 2.0 frame independent of any transport, and the decode error every protocol uses.

use core::fmt;
use embedded_can::{ExtendedId, Id, StandardId};

/// Largest number of frames one protocol step puts on the bus (CiA 402 start-up: 3 per drive).
pub const MAX_FRAMES_PER_STEP: usize = 8;

/// Frames produced by one protocol step, in send order.
pub type Frames = heapless::Vec<RawFrame, MAX_FRAMES_PER_STEP>;

/// A classic CAN data frame: identifier and 0-8 data bytes.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct RawFrame {
    id: Id,
    len: u8,
    data: [u8; 8],
}

impl RawFrame {
    /// A standard (11-bit) frame. Protocol code builds ids from validated node ids, so the id
    /// always fits; it is masked to 11 bits regardless and at most 8 bytes are kept.
    pub fn standard(id: u16, data: &[u8]) -> RawFrame {
        let id = StandardId::new(id & 0x7FF).unwrap_or(StandardId::ZERO);
        Self::with_id(Id::Standard(id), data)
    }

    /// A frame with any identifier; at most 8 bytes of `data` are kept.
    pub fn with_id(id: Id, data: &[u8]) -> RawFrame {
        let len = data.len().min(8);
        let mut bytes = [0u8; 8];
        bytes[..len].copy_from_slice(&data[..len]);
        RawFrame { id, len: len as u8, data: bytes }
    }

    pub fn id(&self) -> Id {
        self.id
    }

    /// The 11-bit identifier, or `None` for an extended frame.
    pub fn standard_id(&self) -> Option<u16> {
        match self.id {
            Id::Standard(id) => Some(id.as_raw()),
            Id::Extended(_) => None,
        }
    }

    /// The identifier as a number (11 or 29 bits).
    pub fn raw_id(&self) -> u32 {
        match self.id {
            Id::Standard(id) => id.as_raw().into(),
            Id::Extended(id) => id.as_raw(),
        }
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// The data as exactly `N` bytes, or a length error naming the frame.
    pub fn exact<const N: usize>(&self) -> Result<[u8; N], DecodeError> {
        self.data().try_into().map_err(|_| DecodeError::WrongLength {
            id: self.raw_id(),
            expected: N as u8,
            got: self.len,
        })
    }

    /// The first `N` bytes, or a length error if the frame is shorter.
    pub fn at_least<const N: usize>(&self) -> Result<[u8; N], DecodeError> {
        self.data()
            .get(..N)
            .and_then(|bytes| bytes.try_into().ok())
            .ok_or(DecodeError::WrongLength { id: self.raw_id(), expected: N as u8, got: self.len })
    }
}

impl fmt::Debug for RawFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.id {
            Id::Standard(id) => write!(f, "{:03X}#", id.as_raw())?,
            Id::Extended(id) => write!(f, "{:08X}#", id.as_raw())?,
        }
        for byte in self.data() {
            write!(f, "{byte:02X}")?;
        }
        Ok(())
    }
}

impl embedded_can::Frame for RawFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        (data.len() <= 8).then(|| Self::with_id(id.into(), data))
    }

    /// Remote frames carry no data and no protocol here uses them.
    fn new_remote(_id: impl Into<Id>, _dlc: usize) -> Option<Self> {
        None
    }

    fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    fn is_remote_frame(&self) -> bool {
        false
    }

    fn id(&self) -> Id {
        self.id
    }

    fn dlc(&self) -> usize {
        self.len as usize
    }

    fn data(&self) -> &[u8] {
        RawFrame::data(self)
    }
}

/// Why a received frame was not understood. The bridge counts these and ignores the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    /// The identifier belongs to no message of the protocol (or to a node not configured).
    UnknownId { id: u32 },
    /// The data length is not what the message's layout says.
    WrongLength { id: u32, expected: u8, got: u8 },
    /// The checksum byte does not match the data.
    BadChecksum { id: u32, expected: u8, got: u8 },
    /// A field holds a value the layout does not define.
    BadField { id: u32, field: &'static str, value: u32 },
    /// A 29-bit identifier where the protocol only uses 11-bit ones.
    Extended { id: u32 },
}

impl DecodeError {
    /// An unknown frame (someone else's traffic) rather than a malformed one of ours.
    pub fn is_unknown(&self) -> bool {
        matches!(self, DecodeError::UnknownId { .. } | DecodeError::Extended { .. })
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            DecodeError::UnknownId { id } => write!(f, "unknown frame id 0x{id:03X}"),
            DecodeError::WrongLength { id, expected, got } => {
                write!(f, "frame 0x{id:03X} has {got} data bytes, its layout has {expected}")
            }
            DecodeError::BadChecksum { id, expected, got } => {
                write!(f, "frame 0x{id:03X} checksum 0x{got:02X}, data gives 0x{expected:02X}")
            }
            DecodeError::BadField { id, field, value } => {
                write!(f, "frame 0x{id:03X} field {field} has undefined value {value}")
            }
            DecodeError::Extended { id } => write!(f, "unexpected extended frame id 0x{id:08X}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for DecodeError {}

/// The 11-bit id of `frame`, or the error for an extended frame.
pub(crate) fn require_standard(frame: &RawFrame) -> Result<u16, DecodeError> {
    frame.standard_id().ok_or(DecodeError::Extended { id: frame.raw_id() })
}

/// Builds an extended id, masking to 29 bits (used by tests and the fuzzers' garbage).
pub fn extended_id(raw: u32) -> Id {
    Id::Extended(ExtendedId::new(raw & 0x1FFF_FFFF).unwrap_or(ExtendedId::ZERO))
}
