//! The host end of the serial link: frames requests, reads replies, checks sequence numbers.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use policy_core::link::{self, BoardIdentity, FrameError, FrameReader, LinkStatus, Reply, Request};
use policy_core::{Action, Observation};

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("serial link I/O: {0}")]
    Io(#[from] io::Error),
    #[error("no reply within the reply timeout")]
    Timeout,
    #[error("the link closed")]
    Closed,
    #[error("reply frame refused: {0}")]
    BadReply(FrameError),
    #[error("the board refused our frame: {error} ({bad_frames} bad frames so far)")]
    Refused { error: FrameError, bad_frames: u32 },
    #[error("unexpected reply {got:?} to request {seq}")]
    Unexpected { seq: u16, got: Reply },
}

/// A board's answer to a status request: what it runs and what its link has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardStatus {
    pub identity: BoardIdentity,
    pub link: LinkStatus,
}

/// One board on one byte stream. Set a read timeout on the stream (`UnixStream::set_read_timeout`,
/// a serial port's timeout) so a silent board gives [`ClientError::Timeout`] instead of hanging.
pub struct LinkClient<S> {
    stream: S,
    reader: FrameReader,
    next_seq: u16,
    reply_timeout: Duration,
}

impl<S: Read + Write> LinkClient<S> {
    pub fn new(stream: S) -> Self {
        Self {
            stream,
            reader: FrameReader::new(),
            next_seq: 0,
            reply_timeout: Duration::ZERO,
        }
    }

    /// How long a reply may take: `read_reply` reads on through the stream's read timeouts until
    /// this long has passed. The default, zero, gives up at the first stream timeout. A slow
    /// board (QEMU emulated inside an emulated VM) needs seconds.
    pub fn set_reply_timeout(&mut self, reply_timeout: Duration) {
        self.reply_timeout = reply_timeout;
    }

    /// Writes raw bytes: for tests that send broken frames.
    pub fn send_raw(&mut self, bytes: &[u8]) -> Result<(), ClientError> {
        self.stream.write_all(bytes)?;
        self.stream.flush()?;
        Ok(())
    }

    pub fn send(&mut self, request: &Request) -> Result<(), ClientError> {
        let mut frame = [0u8; link::MAX_FRAME_LEN];
        // Every request fits a frame (policy-core tests the worst case).
        let len = link::encode(request, &mut frame)
            .map_err(|_| ClientError::BadReply(FrameError::Oversized))?;
        self.send_raw(&frame[..len])
    }

    /// The next complete reply frame, within the reply timeout.
    pub fn read_reply(&mut self) -> Result<Reply, ClientError> {
        self.read_reply_within(self.reply_timeout)
    }

    /// The next complete reply frame; gives up at the first stream timeout after `wait`.
    fn read_reply_within(&mut self, wait: Duration) -> Result<Reply, ClientError> {
        let started = Instant::now();
        let mut byte = [0u8; 1];
        loop {
            match self.stream.read(&mut byte) {
                Ok(0) => return Err(ClientError::Closed),
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    if started.elapsed() < wait {
                        continue;
                    }
                    return Err(ClientError::Timeout);
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            }
            if let Some(frame) = self.reader.push(byte[0]) {
                return frame
                    .and_then(link::decode::<Reply>)
                    .map_err(ClientError::BadReply);
            }
        }
    }

    fn seq(&mut self) -> u16 {
        self.next_seq = self.next_seq.wrapping_add(1);
        self.next_seq
    }

    /// Sends a request and waits for its reply; an error reply becomes [`ClientError::Refused`].
    pub fn call(&mut self, request: Request) -> Result<Reply, ClientError> {
        self.send(&request)?;
        match self.read_reply()? {
            Reply::Error { error, bad_frames } => Err(ClientError::Refused { error, bad_frames }),
            reply => Ok(reply),
        }
    }

    pub fn act(&mut self, observation: Observation) -> Result<Action, ClientError> {
        let seq = self.seq();
        match self.call(Request::Act { seq, observation })? {
            Reply::Action { seq: s, action } if s == seq => Ok(action),
            got => Err(ClientError::Unexpected { seq, got }),
        }
    }

    pub fn reset(&mut self) -> Result<(), ClientError> {
        let seq = self.seq();
        match self.call(Request::Reset { seq })? {
            Reply::ResetDone { seq: s } if s == seq => Ok(()),
            got => Err(ClientError::Unexpected { seq, got }),
        }
    }

    pub fn status(&mut self) -> Result<BoardStatus, ClientError> {
        let seq = self.seq();
        match self.call(Request::Status { seq })? {
            Reply::Status { seq: s, identity, status } if s == seq => Ok(BoardStatus { identity, link: status }),
            got => Err(ClientError::Unexpected { seq, got }),
        }
    }

    /// Waits until the board answers: bytes sent before its UART was enabled are lost, so the
    /// first frames may time out or be refused. Flushes with a delimiter, then asks for the
    /// status up to `attempts` times, one stream read timeout apart. A slow board's late replies
    /// to earlier attempts, and its refusals of boot-time garbage, are read past.
    pub fn handshake(&mut self, attempts: usize) -> Result<BoardStatus, ClientError> {
        let mut last = ClientError::Timeout;
        for _ in 0..attempts {
            self.send_raw(&[link::DELIMITER])?;
            let seq = self.seq();
            self.send(&Request::Status { seq })?;
            loop {
                match self.read_reply_within(Duration::ZERO) {
                    Ok(Reply::Status { seq: s, identity, status }) if s == seq => return Ok(BoardStatus { identity, link: status }),
                    Ok(Reply::Error { error, bad_frames }) => last = ClientError::Refused { error, bad_frames },
                    Ok(got) => last = ClientError::Unexpected { seq, got },
                    Err(e @ ClientError::BadReply(_)) => last = e,
                    Err(ClientError::Timeout) => break,
                    Err(e) => return Err(e),
                }
            }
        }
        Err(last)
    }

    pub fn into_inner(self) -> S {
        self.stream
    }
}
