//! SocketCAN transport: sends with bounded, backed-off retries (never a busy spin) and receives
//! with a timeout.

use crate::frame::RawFrame;
use embedded_can::Frame as _;
use socketcan::{CanFrame, CanSocket, Socket};
use std::fmt;
use std::io;
use std::time::Duration;

/// How sends that fail transiently (ENOBUFS: queue full, ENETDOWN: interface down) are retried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetryPolicy {
    /// Tries in all, the first included.
    pub attempts: u32,
    /// Wait after the first failure; doubles after each further one.
    pub first_delay: Duration,
    pub max_delay: Duration,
}

impl Default for RetryPolicy {
    /// 8 tries over about 127 ms: rides out a full queue, gives up on a bus that is down.
    fn default() -> Self {
        RetryPolicy { attempts: 8, first_delay: Duration::from_millis(1), max_delay: Duration::from_millis(64) }
    }
}

impl RetryPolicy {
    /// The waits between tries, in order.
    pub fn delays(&self) -> impl Iterator<Item = Duration> + '_ {
        (0..self.attempts.saturating_sub(1)).map(|n| self.first_delay.saturating_mul(1 << n.min(20)).min(self.max_delay))
    }
}

/// A CAN interface problem, naming the interface.
#[derive(Debug)]
pub enum BusError {
    Open { interface: String, source: io::Error },
    /// Sends kept failing transiently until the retries ran out.
    Unavailable { interface: String, cause: &'static str, attempts: u32, waited: Duration },
    Io { interface: String, source: io::Error },
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusError::Open { interface, source } => write!(f, "cannot open CAN interface {interface}: {source}"),
            BusError::Unavailable { interface, cause, attempts, waited } => write!(
                f,
                "CAN interface {interface}: {cause}; gave up after {attempts} attempts over {} ms",
                waited.as_millis()
            ),
            BusError::Io { interface, source } => write!(f, "CAN interface {interface}: {source}"),
        }
    }
}

impl std::error::Error for BusError {}

/// The name of a transient send failure worth retrying, or `None`.
fn transient_cause(error: &io::Error) -> Option<&'static str> {
    match error.raw_os_error() {
        Some(libc::ENOBUFS) => Some("transmit queue full (ENOBUFS)"),
        Some(libc::ENETDOWN) => Some("interface is down (ENETDOWN)"),
        Some(libc::EAGAIN) => Some("transmit would block (EAGAIN)"),
        _ => None,
    }
}

/// Runs `attempt` until it succeeds, fails for good, or the policy's tries run out, sleeping the
/// policy's delays between tries. `on_retry` sees each transient failure.
pub fn with_retries(
    policy: &RetryPolicy,
    interface: &str,
    mut attempt: impl FnMut() -> io::Result<()>,
    mut on_retry: impl FnMut(&io::Error),
) -> Result<(), BusError> {
    let mut delays = policy.delays();
    let mut waited = Duration::ZERO;
    let mut tries = 0;
    loop {
        tries += 1;
        let error = match attempt() {
            Ok(()) => return Ok(()),
            Err(error) => error,
        };
        let Some(cause) = transient_cause(&error) else {
            return Err(BusError::Io { interface: interface.to_string(), source: error });
        };
        match delays.next() {
            Some(delay) => {
                on_retry(&error);
                std::thread::sleep(delay);
                waited += delay;
            }
            None => {
                return Err(BusError::Unavailable { interface: interface.to_string(), cause, attempts: tries, waited });
            }
        }
    }
}

/// What arrived on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Received {
    Data(RawFrame),
    /// Remote or error frames: no protocol here uses them.
    Unsupported { id: u32 },
}

/// An open SocketCAN raw socket. Shareable between a sending and a receiving thread.
pub struct CanBus {
    socket: CanSocket,
    interface: String,
    retry: RetryPolicy,
}

impl CanBus {
    pub fn open(interface: &str) -> Result<CanBus, BusError> {
        let socket =
            CanSocket::open(interface).map_err(|source| BusError::Open { interface: interface.to_string(), source })?;
        Ok(CanBus { socket, interface: interface.to_string(), retry: RetryPolicy::default() })
    }

    pub fn interface(&self) -> &str {
        &self.interface
    }

    /// Sends one frame; `on_retry` is told about each transient failure before its backoff.
    pub fn send_with(&self, frame: &RawFrame, on_retry: impl FnMut(&io::Error)) -> Result<(), BusError> {
        let can_frame = CanFrame::new(frame.id(), frame.data())
            .ok_or_else(|| BusError::Io { interface: self.interface.clone(), source: io::ErrorKind::InvalidInput.into() })?;
        with_retries(&self.retry, &self.interface, || self.socket.write_frame(&can_frame), on_retry)
    }

    pub fn send(&self, frame: &RawFrame) -> Result<(), BusError> {
        self.send_with(frame, |_| {})
    }

    /// The next frame, or `None` if none arrived within `timeout` (or the interface is down).
    pub fn recv(&self, timeout: Duration) -> Result<Option<Received>, BusError> {
        match self.socket.read_frame_timeout(timeout) {
            Ok(CanFrame::Data(frame)) => Ok(Some(Received::Data(RawFrame::with_id(frame.id(), frame.data())))),
            Ok(other) => Ok(Some(Received::Unsupported { id: RawFrame::with_id(other.id(), &[]).raw_id() })),
            Err(error) if matches!(error.kind(), io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock) => Ok(None),
            Err(error) if error.kind() == io::ErrorKind::Interrupted => Ok(None),
            // A down interface is the send path's to judge (bounded retries, then a clear error):
            // the reader waits out the timeout rather than ending the bridge first.
            Err(error) if transient_cause(&error).is_some() => {
                std::thread::sleep(timeout);
                Ok(None)
            }
            Err(source) => Err(BusError::Io { interface: self.interface.clone(), source }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn os_error(code: i32) -> io::Error {
        io::Error::from_raw_os_error(code)
    }

    #[test]
    fn delays_double_up_to_the_cap() {
        let policy = RetryPolicy { attempts: 5, first_delay: Duration::from_millis(10), max_delay: Duration::from_millis(25) };
        let delays: Vec<_> = policy.delays().map(|d| d.as_millis()).collect();
        assert_eq!(delays, [10, 20, 25, 25]);
    }

    #[test]
    fn transient_errors_are_retried_then_succeed() {
        let mut failures_left = 3;
        let mut retries_seen = 0;
        let result = with_retries(
            &RetryPolicy::default(),
            "test0",
            || {
                if failures_left > 0 {
                    failures_left -= 1;
                    Err(os_error(libc::ENOBUFS))
                } else {
                    Ok(())
                }
            },
            |_| retries_seen += 1,
        );
        assert!(result.is_ok());
        assert_eq!(retries_seen, 3);
    }

    #[test]
    fn persistent_enobufs_gives_up_after_the_backoff_not_a_spin() {
        let policy = RetryPolicy::default();
        let mut calls = 0;
        let started = Instant::now();
        let error = with_retries(&policy, "test0", || { calls += 1; Err(os_error(libc::ENOBUFS)) }, |_| {}).unwrap_err();
        let expected_wait: Duration = policy.delays().sum();
        assert_eq!(calls, policy.attempts);
        assert!(started.elapsed() >= expected_wait);
        match error {
            BusError::Unavailable { interface, cause, attempts, waited } => {
                assert_eq!(interface, "test0");
                assert!(cause.contains("ENOBUFS"));
                assert_eq!(attempts, policy.attempts);
                assert_eq!(waited, expected_wait);
            }
            other => panic!("expected Unavailable, got {other}"),
        }
    }

    #[test]
    fn other_errors_fail_at_once() {
        let mut calls = 0;
        let error =
            with_retries(&RetryPolicy::default(), "test0", || { calls += 1; Err(os_error(libc::EINVAL)) }, |_| {})
                .unwrap_err();
        assert_eq!(calls, 1);
        assert!(matches!(error, BusError::Io { .. }));
    }
}
