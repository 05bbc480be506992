//! Human-readable decoding of bus traffic for `can-bridge monitor`.

use crate::bus::Received;
use crate::config::{BusConfig, ProtocolKind};
use crate::drive::Side;
use crate::frame::RawFrame;
use crate::master::Master;
use crate::{cia402, native, odrive};
use std::time::{Duration, Instant};

/// One frame of `protocol` in words, or why it does not decode.
pub fn describe(frame: &RawFrame, protocol: ProtocolKind) -> Result<String, crate::frame::DecodeError> {
    Ok(match protocol {
        ProtocolKind::Native => format!("{:?}", native::Message::decode(frame)?),
        ProtocolKind::Odrive => format!("{:?}", odrive::Message::decode(frame)?),
        ProtocolKind::Cia402 => {
            let message = cia402::Message::decode(frame)?;
            match message {
                cia402::Message::Tpdo1 { statusword, .. } => {
                    format!("{message:?} state {:?}", cia402::PowerState::from_statusword(statusword))
                }
                _ => format!("{message:?}"),
            }
        }
    })
}

/// Counts and heartbeat watch over a monitoring session.
pub struct Monitor {
    protocol: ProtocolKind,
    /// With a config: decodes feedback of the configured nodes to watch their heartbeats.
    watch: Option<(Master, BusConfig, Duration)>,
    last_seen: [Option<Instant>; 2],
    lost: [bool; 2],
    started: Instant,
    pub frames: u64,
    pub malformed: u64,
    pub unknown: u64,
}

impl Monitor {
    pub fn new(protocol: ProtocolKind, watch: Option<(BusConfig, Duration)>) -> Monitor {
        Monitor {
            protocol,
            watch: watch.map(|(bus, timeout)| (Master::new(&bus), bus, timeout)),
            last_seen: [None; 2],
            lost: [false; 2],
            started: Instant::now(),
            frames: 0,
            malformed: 0,
            unknown: 0,
        }
    }

    /// The line to print for a received frame.
    pub fn frame_line(&mut self, received: &Received, now: Instant) -> String {
        self.frames += 1;
        let elapsed_s = now.duration_since(self.started).as_secs_f64();
        let frame = match received {
            Received::Data(frame) => frame,
            Received::Unsupported { id } => {
                self.unknown += 1;
                return format!("{elapsed_s:10.6}  {id:03X}  remote or error frame");
            }
        };
        if let Some((master, _, _)) = &mut self.watch
            && let Ok(Some(feedback)) = master.receive(frame)
        {
            self.last_seen[feedback.side.index()] = Some(now);
        }
        let text = match describe(frame, self.protocol) {
            Ok(text) => text,
            Err(error) => {
                if error.is_unknown() {
                    self.unknown += 1;
                } else {
                    self.malformed += 1;
                }
                format!("! {error}")
            }
        };
        format!("{elapsed_s:10.6}  {frame:<24?} {text}")
    }

    /// Lines for drives whose heartbeat was lost or came back since the last call.
    pub fn heartbeat_lines(&mut self, now: Instant) -> Vec<String> {
        let Some((_, bus, timeout)) = &self.watch else { return Vec::new() };
        let mut lines = Vec::new();
        for side in Side::BOTH {
            let i = side.index();
            let silent = now.duration_since(self.last_seen[i].unwrap_or(self.started)) >= *timeout;
            if silent != self.lost[i] {
                self.lost[i] = silent;
                let node_id = bus.side(side).node_id;
                lines.push(if silent {
                    format!("heartbeat lost: {} drive (node {node_id})", side.name())
                } else {
                    format!("heartbeat back: {} drive (node {node_id})", side.name())
                });
            }
        }
        lines
    }

    pub fn summary(&self) -> String {
        format!("{} frames, {} malformed, {} unknown", self.frames, self.malformed, self.unknown)
    }
}
