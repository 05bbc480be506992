//! Where track commands come from: text lines (stdin) and postcard datagrams on a loopback socket.

use crate::bridge::Input;
use policy_core::{Action, TrackCommand};
use std::fmt;
use std::io::BufRead;
use std::net::{SocketAddr, UdpSocket};
use std::sync::mpsc::Sender;

/// A command line that means nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandLineError {
    pub line: String,
    pub reason: &'static str,
}

impl fmt::Display for CommandLineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "bad command line {:?}: {} (expected an action 0-8, `<right_rad_s> <left_rad_s>` or `{CLEAR_FAULTS_LINE}`)",
            self.line, self.reason
        )
    }
}

impl std::error::Error for CommandLineError {}

/// The stdin line that clears the drives' faults.
pub const CLEAR_FAULTS_LINE: &str = "clear-faults";

/// Parses one line: an action number 0-8, `<right_rad_s> <left_rad_s>`, or `clear-faults`.
/// Blank lines and `#` comments give `None`.
pub fn parse_line(line: &str) -> Result<Option<Input>, CommandLineError> {
    let text = line.split('#').next().unwrap_or("").trim();
    let error = |reason| CommandLineError { line: line.trim_end().to_string(), reason };
    let words: Vec<&str> = text.split_whitespace().collect();
    let command = match words.as_slice() {
        [] => return Ok(None),
        [CLEAR_FAULTS_LINE] => return Ok(Some(Input::ClearFaults)),
        [action] => {
            let index: usize = action.parse().map_err(|_| error("not an action number"))?;
            Action::from_index(index).map(|a| a.track_command()).ok_or_else(|| error("action must be 0-8"))?
        }
        [right, left] => {
            let parse = |word: &str| -> Result<f32, CommandLineError> {
                let value: f32 = word.parse().map_err(|_| error("not a number"))?;
                if value.is_finite() { Ok(value) } else { Err(error("not a finite number")) }
            };
            TrackCommand::new(parse(right)?, parse(left)?)
        }
        _ => return Err(error("too many words")),
    };
    Ok(Some(Input::Command(command)))
}

/// Reads stdin lines into `inputs` until EOF; bad lines are reported to `on_error` and skipped.
pub fn spawn_stdin_reader(inputs: Sender<Input>, on_error: fn(&CommandLineError)) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { return };
            match parse_line(&line) {
                Ok(Some(input)) => {
                    if inputs.send(input).is_err() {
                        return;
                    }
                }
                Ok(None) => {}
                Err(error) => on_error(&error),
            }
        }
    })
}

/// The datagram for a command: postcard, as the bridge's socket expects.
pub fn encode_command(command: &TrackCommand) -> Vec<u8> {
    // Serialising two f32 into a growable buffer cannot fail.
    postcard::to_allocvec(command).unwrap_or_default()
}

pub fn decode_command(datagram: &[u8]) -> Result<TrackCommand, postcard::Error> {
    postcard::from_bytes(datagram)
}

/// A UDP listen address that is not loopback: the bridge takes commands from this machine only.
#[derive(Debug)]
pub struct NotLoopback(pub SocketAddr);

impl fmt::Display for NotLoopback {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "udp_listen {} is not a loopback address (use 127.0.0.1 or ::1)", self.0)
    }
}

impl std::error::Error for NotLoopback {}

/// Binds `address` (loopback only) and forwards decoded datagrams; bad ones go to `on_error`.
/// Returns the bound address (port 0 picks a free one).
pub fn spawn_udp_listener(
    address: &str,
    inputs: Sender<Input>,
    on_error: fn(&postcard::Error),
) -> Result<SocketAddr, Box<dyn std::error::Error + Send + Sync>> {
    let address: SocketAddr = address.parse()?;
    if !address.ip().is_loopback() {
        return Err(Box::new(NotLoopback(address)));
    }
    let socket = UdpSocket::bind(address)?;
    let bound = socket.local_addr()?;
    std::thread::spawn(move || {
        let mut buffer = [0u8; 64];
        while let Ok(length) = socket.recv(&mut buffer) {
            match decode_command(&buffer[..length]) {
                Ok(command) => {
                    if inputs.send(Input::Command(command)).is_err() {
                        return;
                    }
                }
                Err(error) => on_error(&error),
            }
        }
    });
    Ok(bound)
}

/// Sends commands to a running bridge's UDP socket (what a simulator or policy runner uses).
pub struct UdpCommandSender {
    socket: UdpSocket,
}

impl UdpCommandSender {
    pub fn connect(bridge: SocketAddr) -> std::io::Result<UdpCommandSender> {
        let local: SocketAddr = if bridge.is_ipv4() { "127.0.0.1:0" } else { "[::1]:0" }.parse().map_err(std::io::Error::other)?;
        let socket = UdpSocket::bind(local)?;
        socket.connect(bridge)?;
        Ok(UdpCommandSender { socket })
    }

    pub fn send(&self, command: &TrackCommand) -> std::io::Result<()> {
        self.socket.send(&encode_command(command)).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use policy_core::ACTION_TABLE;

    #[test]
    fn lines_parse_to_actions_and_pairs() {
        for (index, expected) in ACTION_TABLE.iter().enumerate() {
            assert_eq!(parse_line(&format!("{index}\n")).unwrap(), Some(Input::Command(*expected)));
        }
        assert_eq!(parse_line(" 1.5 -0.25 ").unwrap(), Some(Input::Command(TrackCommand::new(1.5, -0.25))));
        assert_eq!(parse_line("clear-faults\n").unwrap(), Some(Input::ClearFaults));
        assert_eq!(parse_line("# comment").unwrap(), None);
        assert_eq!(parse_line("").unwrap(), None);
    }

    #[test]
    fn bad_lines_say_why() {
        assert_eq!(parse_line("9").unwrap_err().reason, "action must be 0-8");
        assert_eq!(parse_line("go").unwrap_err().reason, "not an action number");
        assert_eq!(parse_line("1 x").unwrap_err().reason, "not a number");
        assert_eq!(parse_line("nan 1").unwrap_err().reason, "not a finite number");
        assert_eq!(parse_line("1 2 3").unwrap_err().reason, "too many words");
        assert!(parse_line("-1").unwrap_err().to_string().contains("\"-1\""));
    }

    #[test]
    fn datagrams_round_trip() {
        let command = TrackCommand::new(1.25, -2.0);
        assert_eq!(decode_command(&encode_command(&command)).unwrap(), command);
        assert!(decode_command(&[1, 2]).is_err());
    }

    #[test]
    fn udp_listener_refuses_non_loopback_and_forwards_commands() {
        let (sender, receiver) = std::sync::mpsc::channel();
        let error = spawn_udp_listener("0.0.0.0:0", sender.clone(), |_| {}).unwrap_err();
        assert!(error.to_string().contains("not a loopback"));
        let bound = spawn_udp_listener("127.0.0.1:0", sender, |_| {}).unwrap();
        let client = UdpCommandSender::connect(bound).unwrap();
        client.send(&TrackCommand::new(0.5, 0.75)).unwrap();
        let received = receiver.recv_timeout(std::time::Duration::from_secs(5)).unwrap();
        assert_eq!(received, Input::Command(TrackCommand::new(0.5, 0.75)));
    }
}
