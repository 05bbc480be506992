//! The serial link between a host and a microcontroller running the policy.
//!
//! One frame on the wire is `COBS(postcard(message) ++ CRC-32 little-endian) ++ 0x00`: COBS
//! removes every zero byte from the body, so `0x00` marks the end of a frame and a receiver that
//! lost bytes resynchronises at the next one. The host sends a [`Request`], the board answers
//! every frame with exactly one [`Reply`]. A frame that is oversized, badly stuffed, corrupted
//! or does not decode is answered with [`Reply::Error`], counted, and never reaches the policy:
//! it produces no motor command.

use serde::{Deserialize, Serialize};

use crate::action::Action;
use crate::checksum::{self, CRC_LEN, CRC32};
use crate::observation::Observation;
use crate::policy::Policy;

/// Longest postcard-encoded message: `Request::Act` is 1 tag + at most 3 bytes of sequence
/// number + 13 f32 = 56 bytes; the rest is headroom for replies.
pub const MAX_MESSAGE_LEN: usize = 64;
/// Longest frame on the wire between delimiters, COBS overhead included.
pub const MAX_ENCODED_LEN: usize = cobs::max_encoding_length(MAX_MESSAGE_LEN + CRC_LEN);
/// Longest frame including its `0x00` delimiter: the size of a transmit buffer.
pub const MAX_FRAME_LEN: usize = MAX_ENCODED_LEN + 1;
/// Ends every frame.
pub const DELIMITER: u8 = 0x00;

/// Host to board.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Request {
    /// Push one observation onto the state stack and answer with the greedy action.
    Act { seq: u16, observation: Observation },
    /// Start a new episode: clear the state stack.
    Reset { seq: u16 },
    /// Ask who the board is and for its counters.
    Status { seq: u16 },
}

/// Board to host.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Reply {
    /// The action to drive (a non-finite observation yields `Stop` and counts as rejected).
    Action { seq: u16, action: Action },
    ResetDone { seq: u16 },
    Status { seq: u16, identity: BoardIdentity, status: LinkStatus },
    /// The frame was refused; nothing was acted upon. Its sequence number is unknown because
    /// the frame could not be trusted.
    Error { error: FrameError, bad_frames: u32 },
}

/// What a board runs: the host checks it before it trusts the board's actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BoardIdentity {
    /// The firmware's version (major, minor, patch).
    pub firmware_version: [u8; 3],
    /// [`weights_id`](crate::weights::weights_id) of the weights file the board runs.
    pub weights_id: u32,
}

/// What the board has seen since it started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LinkStatus {
    /// Frames that decoded and were answered.
    pub good_frames: u32,
    /// Frames answered with [`Reply::Error`].
    pub bad_frames: u32,
    /// Observations holding NaN or infinity, answered with `Stop`.
    pub rejected_observations: u32,
}

/// Why a received frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FrameError {
    /// More than [`MAX_ENCODED_LEN`] bytes arrived before a delimiter; they were dropped.
    Oversized,
    /// The COBS stuffing is invalid (a code byte points past the end of the frame).
    BadStuffing,
    /// Too short to hold a message and its CRC.
    Short { len: u16 },
    /// The CRC does not match: the frame was corrupted on the wire.
    CrcMismatch { stored: u32, computed: u32 },
    /// The CRC matched but the bytes are not a message of this protocol.
    Malformed,
    /// A valid message followed by extra bytes.
    TrailingBytes { count: u16 },
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Oversized => write!(f, "frame longer than {MAX_ENCODED_LEN} bytes"),
            Self::BadStuffing => write!(f, "frame has invalid COBS stuffing"),
            Self::Short { len } => write!(f, "frame of {len} bytes is too short for a message and its CRC"),
            Self::CrcMismatch { stored, computed } => write!(f, "frame CRC-32 {stored:#010x} does not match {computed:#010x}"),
            Self::Malformed => write!(f, "frame does not decode as a message"),
            Self::TrailingBytes { count } => write!(f, "frame has {count} bytes after its message"),
        }
    }
}

impl core::error::Error for FrameError {}

/// The message does not fit [`MAX_MESSAGE_LEN`] or the output buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncodeError;

impl core::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "message does not fit a {MAX_FRAME_LEN}-byte frame")
    }
}

impl core::error::Error for EncodeError {}

/// Writes one complete frame, delimiter included, into `out` and returns its length.
pub fn encode<T: Serialize>(message: &T, out: &mut [u8]) -> Result<usize, EncodeError> {
    let mut body = [0u8; MAX_MESSAGE_LEN + CRC_LEN];
    let len = postcard::to_slice(message, &mut body[..MAX_MESSAGE_LEN]).map_err(|_| EncodeError)?.len();
    let crc = CRC32.checksum(&body[..len]);
    body[len..len + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
    let encoded = cobs::try_encode(&body[..len + CRC_LEN], out).map_err(|_| EncodeError)?;
    *out.get_mut(encoded).ok_or(EncodeError)? = DELIMITER;
    Ok(encoded + 1)
}

/// Decodes one frame (without its delimiter) in place and checks its CRC.
pub fn decode<'a, T: Deserialize<'a>>(frame: &'a mut [u8]) -> Result<T, FrameError> {
    let len = cobs::decode_in_place(frame).map_err(|_| FrameError::BadStuffing)?;
    if len <= CRC_LEN {
        return Err(FrameError::Short { len: len as u16 });
    }
    let body = &frame[..len - CRC_LEN];
    let stored = checksum::stored(&frame[..len]);
    let computed = CRC32.checksum(body);
    if stored != computed {
        return Err(FrameError::CrcMismatch { stored, computed });
    }
    let (message, rest) = postcard::take_from_bytes(body).map_err(|_| FrameError::Malformed)?;
    if !rest.is_empty() {
        return Err(FrameError::TrailingBytes { count: rest.len() as u16 });
    }
    Ok(message)
}

/// Collects bytes from a serial port into frames.
#[derive(Debug)]
pub struct FrameReader {
    buffer: [u8; MAX_ENCODED_LEN],
    len: usize,
    overflowed: bool,
}

impl Default for FrameReader {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameReader {
    pub const fn new() -> Self {
        Self { buffer: [0; MAX_ENCODED_LEN], len: 0, overflowed: false }
    }

    /// Feeds one received byte. At a delimiter it returns the frame (still COBS-encoded, for
    /// [`decode`]) or `Oversized` if too many bytes came before it. Empty frames (two
    /// delimiters in a row, as a sender may use to flush a line) are skipped.
    pub fn push(&mut self, byte: u8) -> Option<Result<&mut [u8], FrameError>> {
        if byte != DELIMITER {
            match self.buffer.get_mut(self.len) {
                Some(slot) => {
                    *slot = byte;
                    self.len += 1;
                }
                None => self.overflowed = true,
            }
            return None;
        }
        let len = core::mem::take(&mut self.len);
        if core::mem::take(&mut self.overflowed) {
            return Some(Err(FrameError::Oversized));
        }
        (len > 0).then(|| Ok(&mut self.buffer[..len]))
    }
}

/// The board's side of the protocol: answers each frame, drives the policy with good ones.
#[derive(Debug)]
pub struct Responder<'a, const M: usize> {
    policy: Policy<'a, M>,
    identity: BoardIdentity,
    status: LinkStatus,
}

impl<'a, const M: usize> Responder<'a, M> {
    pub fn new(policy: Policy<'a, M>, identity: BoardIdentity) -> Self {
        Self { policy, identity, status: LinkStatus::default() }
    }

    /// The reply to one frame as [`FrameReader::push`] returned it.
    pub fn respond(&mut self, frame: Result<&mut [u8], FrameError>) -> Reply {
        match frame.and_then(decode::<Request>) {
            Ok(request) => {
                self.status.good_frames = self.status.good_frames.saturating_add(1);
                match request {
                    Request::Act { seq, observation } => {
                        let action = self.policy.act(&observation);
                        self.status.rejected_observations = self.policy.rejected_observations();
                        Reply::Action { seq, action }
                    }
                    Request::Reset { seq } => {
                        self.policy.reset();
                        Reply::ResetDone { seq }
                    }
                    Request::Status { seq } => Reply::Status { seq, identity: self.identity, status: self.status },
                }
            }
            Err(error) => {
                self.status.bad_frames = self.status.bad_frames.saturating_add(1);
                Reply::Error { error, bad_frames: self.status.bad_frames }
            }
        }
    }

    pub fn status(&self) -> LinkStatus {
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn observation(k: f32) -> Observation {
        Observation::from_array(core::array::from_fn(|i| k + i as f32 * 0.5))
    }

    fn frames(bytes: &[u8]) -> ([Option<Result<Request, FrameError>>; 4], usize) {
        let mut reader = FrameReader::new();
        let mut out = [None; 4];
        let mut n = 0;
        for &b in bytes {
            if let Some(frame) = reader.push(b) {
                out[n] = Some(frame.and_then(decode::<Request>));
                n += 1;
            }
        }
        (out, n)
    }

    #[test]
    fn round_trip_through_the_reader() {
        let request = Request::Act { seq: 65_535, observation: observation(-3.0) };
        let mut wire = [0u8; MAX_FRAME_LEN];
        let len = encode(&request, &mut wire).unwrap();
        assert!(wire[..len - 1].iter().all(|&b| b != 0), "COBS must remove zeros");
        let (got, n) = frames(&wire[..len]);
        assert_eq!((n, got[0]), (1, Some(Ok(request))));
    }

    #[test]
    fn every_single_bit_flip_is_refused() {
        let request = Request::Act { seq: 7, observation: observation(1.0) };
        let mut wire = [0u8; MAX_FRAME_LEN];
        let len = encode(&request, &mut wire).unwrap();
        for bit in 0..(len - 1) * 8 {
            let mut bad = wire;
            bad[bit / 8] ^= 1 << (bit % 8);
            let (got, n) = frames(&bad[..len]);
            // A flip to zero splits the frame in two; every piece must be refused.
            assert!(n >= 1);
            for g in &got[..n] {
                assert!(matches!(g, Some(Err(_))), "bit {bit}: {g:?}");
            }
        }
    }

    #[test]
    fn oversized_frame_is_reported_and_the_next_one_decodes() {
        let mut wire = [0x55u8; MAX_ENCODED_LEN + 40 + MAX_FRAME_LEN];
        wire[MAX_ENCODED_LEN + 39] = DELIMITER;
        let request = Request::Status { seq: 3 };
        encode(&request, &mut wire[MAX_ENCODED_LEN + 40..]).unwrap();
        let (got, n) = frames(&wire);
        assert_eq!(n, 2);
        assert_eq!(got[0], Some(Err(FrameError::Oversized)));
        assert_eq!(got[1], Some(Ok(request)));
    }

    #[test]
    fn short_and_trailing_frames_have_their_own_errors() {
        let mut short = [0u8; 8];
        let n = cobs::encode(&[1, 2, 3], &mut short);
        assert_eq!(decode::<Request>(&mut short[..n]), Err(FrameError::Short { len: 3 }));

        let mut body = [0u8; 16];
        let len = postcard::to_slice(&Request::Reset { seq: 1 }, &mut body).unwrap().len();
        body[len] = 9;
        let crc = CRC32.checksum(&body[..len + 1]);
        body[len + 1..len + 5].copy_from_slice(&crc.to_le_bytes());
        let mut wire = [0u8; 32];
        let n = cobs::encode(&body[..len + 5], &mut wire);
        assert_eq!(decode::<Request>(&mut wire[..n]), Err(FrameError::TrailingBytes { count: 1 }));
    }

    /// The board says who it is: its firmware version and the id of the weights it runs.
    #[cfg(feature = "alloc")]
    #[test]
    fn status_reports_the_board_identity_and_counts_frames() {
        use crate::encode::FloatNetwork;
        use crate::network::Network;
        use crate::observation::OBS_LEN;
        use crate::stack::STACK_LEN;
        let file = FloatNetwork::stand_in(3, &[OBS_LEN * STACK_LEN, 16, 9]).encode().unwrap();
        let policy = Policy::<STACK_LEN>::new(Network::from_bytes(&file).unwrap()).unwrap();
        let identity = BoardIdentity { firmware_version: [0, 1, 0], weights_id: crate::weights::weights_id(&file) };
        let mut responder = Responder::new(policy, identity);
        let mut wire = [0u8; MAX_FRAME_LEN];
        let mut ask = |request: &Request, responder: &mut Responder<'_, STACK_LEN>| {
            let len = encode(request, &mut wire).unwrap();
            responder.respond(Ok(&mut wire[..len - 1]))
        };
        ask(&Request::Reset { seq: 1 }, &mut responder);
        let reply = ask(&Request::Status { seq: 2 }, &mut responder);
        let status = LinkStatus { good_frames: 2, bad_frames: 0, rejected_observations: 0 };
        assert_eq!(reply, Reply::Status { seq: 2, identity, status });
    }

    #[test]
    fn every_message_fits_the_frame_buffer() {
        let worst = [
            Request::Act { seq: u16::MAX, observation: Observation::from_array([f32::MAX; 13]) },
            Request::Reset { seq: u16::MAX },
        ];
        let mut wire = [0u8; MAX_FRAME_LEN];
        for r in worst {
            encode(&r, &mut wire).unwrap();
        }
        let status = LinkStatus { good_frames: u32::MAX, bad_frames: u32::MAX, rejected_observations: u32::MAX };
        let identity = BoardIdentity { firmware_version: [u8::MAX; 3], weights_id: u32::MAX };
        encode(&Reply::Status { seq: u16::MAX, identity, status }, &mut wire).unwrap();
        encode(&Reply::Error { error: FrameError::CrcMismatch { stored: u32::MAX, computed: u32::MAX }, bad_frames: u32::MAX }, &mut wire)
            .unwrap();
    }
}
