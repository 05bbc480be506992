//! The path of a track command from the policy to the simulated tracks: straight through
//! (without `--bus`), or through can-bridge onto a CAN interface where simulated drives of the
//! configured protocol decode the frames and answer with feedback, with optional faults.
//!
//! The bridge and the drives run on the clock the caller passes: simulated time in lockstep (so
//! the watchdog and resend periods are simulated milliseconds), the wall clock in real time.
//! After each send the link waits until every frame sent has been read by the other side
//! (vcan delivers in the write call, so this costs nothing there), which makes a lockstep run
//! independent of scheduling.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use can_bridge::bridge::{Bridge, Event, Stats};
use can_bridge::bus::{BusError, CanBus, Received};
use can_bridge::config::Config;
use can_bridge::{Drives, Frames, Master, RawFrame};
use policy_core::TrackCommand;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// How often the simulated drives report their measured velocity.
pub const FEEDBACK_PERIOD: Duration = Duration::from_millis(20);
/// Longest wait for a frame already sent to show up on the other socket.
const DELIVERY_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest (link-clock) time the bridge gets to bring the drives up before the episode.
const BRING_UP_LIMIT: Duration = Duration::from_secs(3);
/// Bring-up advances in these steps.
const BRING_UP_STEP: Duration = Duration::from_millis(4);

/// Faults injected between the bus and the simulated drives.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Faults {
    /// Fraction of frames lost on the way to the drives and of feedback frames lost on the way back.
    pub drop_fraction: f64,
    /// Extra time every frame to the drives takes [link-clock ms].
    pub delay_ms: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("frame sent on {interface} did not arrive within {DELIVERY_TIMEOUT:?} ({side})")]
    Lost { interface: String, side: &'static str },
    #[error("the drives on {interface} did not become ready within {BRING_UP_LIMIT:?}")]
    DrivesNotReady { interface: String },
}

/// Frame counts of one run, for the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FrameCounts {
    pub bridge: Stats,
    /// Frames the drives' socket read (before faults).
    pub read_by_drives: u64,
    /// Of those, dropped by fault injection.
    pub dropped_to_drives: u64,
    /// Command frames the drives decoded.
    pub commands_decoded_by_drives: u64,
    /// Frames the drives sent (feedback, heartbeats, SDO replies).
    pub sent_by_drives: u64,
    /// Feedback frames dropped by fault injection before sending.
    pub dropped_feedback: u64,
    pub read_by_bridge: u64,
    /// Bridge events (watchdog stops, heartbeat loss, bad frames), in order.
    pub events: Vec<String>,
}

/// Wall-clock latencies measured on the bus [ms].
#[derive(Debug, Clone, Default)]
pub struct BusLatencies {
    /// Fresh command handed to the bridge -> the drives decoded a command frame.
    pub command_to_drive_ms: Vec<f64>,
    /// A drive frame sent -> the bridge read it.
    pub drive_to_bridge_ms: Vec<f64>,
}

/// Who answers the bridge on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DriveSide {
    /// Simulated drives in this process, on their own socket.
    Simulated,
    /// The real drives on the bus: the simulated tracks follow their measured velocities.
    Real,
}

pub struct CanLink {
    bridge: Bridge,
    bridge_bus: Arc<CanBus>,
    /// The simulated drives' socket; `None` with real drives.
    drive_bus: Option<CanBus>,
    drives: Drives,
    /// Decodes the real drives' feedback (the bridge keeps only counts).
    feedback_decoder: Master,
    /// Latest measured sprocket velocities of the real drives.
    measured: TrackCommand,
    faults: Faults,
    rng: ChaCha8Rng,
    /// Frames read by the drives' socket and not yet delivered (delay), with their due time.
    in_flight: VecDeque<(Instant, RawFrame)>,
    /// Wall time each drive frame was sent, until the bridge reads it.
    drive_frames_sent_at: VecDeque<Instant>,
    next_feedback: Instant,
    /// Wall time of the fresh command whose arrival at the drives is not yet measured.
    command_sent_at: Option<Instant>,
    events: Vec<Event>,
    counts: FrameCounts,
    latencies: BusLatencies,
}

impl CanLink {
    /// Opens the bridge's socket and the drives' socket on `config.interface`, then runs the
    /// bridge from `start` until the drives are ready; returns the link and the link-clock time
    /// the episode may begin.
    pub fn open(
        config: Config,
        drive_side: DriveSide,
        faults: Faults,
        seed: u64,
        start: Instant,
        mut pace: impl FnMut(Instant),
    ) -> Result<(CanLink, Instant), LinkError> {
        let bridge_bus = Arc::new(CanBus::open(&config.interface)?);
        let drive_bus = match drive_side {
            DriveSide::Simulated => Some(CanBus::open(&config.interface)?),
            DriveSide::Real => None,
        };
        let drives = Drives::new(&config.bus());
        let feedback_decoder = Master::new(&config.bus());
        let interface = config.interface.clone();
        let mut link = CanLink {
            bridge: Bridge::new(config, bridge_bus.clone()),
            bridge_bus,
            drive_bus,
            drives,
            feedback_decoder,
            measured: TrackCommand::STOP,
            faults,
            rng: ChaCha8Rng::seed_from_u64(seed),
            in_flight: VecDeque::new(),
            drive_frames_sent_at: VecDeque::new(),
            next_feedback: start,
            command_sent_at: None,
            events: Vec::new(),
            counts: FrameCounts::default(),
            latencies: BusLatencies::default(),
        };
        let mut now = start;
        while !link.bridge.master().drives_ready() {
            if now.duration_since(start) > BRING_UP_LIMIT {
                return Err(LinkError::DrivesNotReady { interface });
            }
            pace(now);
            link.advance(now, TrackCommand::STOP)?;
            now += BRING_UP_STEP;
        }
        Ok((link, now))
    }

    /// A fresh track command from the policy at link-clock time `now`.
    pub fn command(&mut self, command: TrackCommand, now: Instant) -> Result<(), LinkError> {
        self.command_sent_at = Some(Instant::now());
        self.bridge.command(command, now, &mut self.events)?;
        self.pump(now)
    }

    /// The link at `now`: bridge periodic work (resend, watchdog), drive feedback reporting
    /// `measured`, delivery of due frames. Returns what the drives are commanded to follow.
    /// With real drives it returns their latest measured velocities instead.
    pub fn advance(&mut self, now: Instant, measured: TrackCommand) -> Result<TrackCommand, LinkError> {
        if now >= self.bridge.next_deadline() {
            self.bridge.tick(now, &mut self.events)?;
        }
        if self.drive_bus.is_none() {
            self.pump_real_drives(now)?;
            return Ok(self.measured);
        }
        if now >= self.next_feedback {
            let frames = self.drives.feedback(measured, FEEDBACK_PERIOD.as_secs_f32());
            for frame in &frames {
                if self.dropped() {
                    self.counts.dropped_feedback += 1;
                } else {
                    self.send_from_drives(frame)?;
                }
            }
            while self.next_feedback <= now {
                self.next_feedback += FEEDBACK_PERIOD;
            }
        }
        self.pump(now)?;
        Ok(self.drives.setpoint())
    }

    /// What the simulated drives follow now (real drives: their last measured velocities).
    pub fn setpoint(&self) -> TrackCommand {
        match self.drive_bus {
            Some(_) => self.drives.setpoint(),
            None => self.measured,
        }
    }

    /// The bridge's shutdown stops (wall-clock spaced), delivered to the drives.
    pub fn shutdown(&mut self, now: Instant) -> Result<(), LinkError> {
        self.bridge.shutdown(&mut self.events)?;
        self.pump(now + Duration::from_secs(3600))
    }

    pub fn counts(&self) -> FrameCounts {
        let mut counts = self.counts.clone();
        counts.bridge = self.bridge.stats().clone();
        counts.events = self.events.iter().map(ToString::to_string).collect();
        counts
    }

    pub fn latencies(&self) -> &BusLatencies {
        &self.latencies
    }

    fn dropped(&mut self) -> bool {
        self.faults.drop_fraction > 0.0 && self.rng.random_bool(self.faults.drop_fraction.min(1.0))
    }

    fn send_from_drives(&mut self, frame: &RawFrame) -> Result<(), LinkError> {
        let Some(drive_bus) = &self.drive_bus else { return Ok(()) };
        drive_bus.send(frame)?;
        self.counts.sent_by_drives += 1;
        self.drive_frames_sent_at.push_back(Instant::now());
        Ok(())
    }

    /// Real drives: reads whatever they sent, without waiting.
    fn pump_real_drives(&mut self, now: Instant) -> Result<(), LinkError> {
        while let Some(received) = self.bridge_bus.recv(Duration::ZERO)? {
            self.counts.read_by_bridge += 1;
            if let Received::Data(frame) = &received
                && let Ok(Some(feedback)) = self.feedback_decoder.receive(frame)
                && let Some(rad_s) = feedback.sprocket_rad_s
            {
                match feedback.side {
                    can_bridge::Side::Right => self.measured.right_rad_s = rad_s,
                    can_bridge::Side::Left => self.measured.left_rad_s = rad_s,
                }
            }
            self.bridge.receive(&received, now, &mut self.events);
        }
        Ok(())
    }

    /// Moves every frame sent so far to the other side and delivers the due ones.
    fn pump(&mut self, now: Instant) -> Result<(), LinkError> {
        if self.drive_bus.is_none() {
            return self.pump_real_drives(now);
        }
        loop {
            while self.counts.read_by_drives < self.bridge.stats().frames_sent {
                let read = self.drive_bus.as_ref().map(|bus| bus.recv(DELIVERY_TIMEOUT)).transpose()?;
                let Some(received) = read.flatten() else {
                    return Err(self.lost("bridge -> drives"));
                };
                self.counts.read_by_drives += 1;
                if let Received::Data(frame) = received {
                    if self.dropped() {
                        self.counts.dropped_to_drives += 1;
                    } else {
                        self.in_flight.push_back((now + Duration::from_millis(self.faults.delay_ms), frame));
                    }
                }
            }
            let mut replies = Frames::new();
            while self.in_flight.front().is_some_and(|(due, _)| *due <= now) {
                let (_, frame) = self.in_flight.pop_front().expect("front checked");
                // Frames of other nodes or protocols are not the drives' business.
                if self.drives.receive(&frame, &mut replies).unwrap_or(false) {
                    self.counts.commands_decoded_by_drives += 1;
                    if let Some(sent_at) = self.command_sent_at.take() {
                        self.latencies.command_to_drive_ms.push(sent_at.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
            for reply in &replies {
                self.send_from_drives(reply)?;
            }
            while self.counts.read_by_bridge < self.counts.sent_by_drives {
                let Some(received) = self.bridge_bus.recv(DELIVERY_TIMEOUT)? else {
                    return Err(self.lost("drives -> bridge"));
                };
                self.counts.read_by_bridge += 1;
                if let Some(sent_at) = self.drive_frames_sent_at.pop_front() {
                    self.latencies.drive_to_bridge_ms.push(sent_at.elapsed().as_secs_f64() * 1e3);
                }
                self.bridge.receive(&received, now, &mut self.events);
            }
            // Receiving does not make the bridge send, so one pass settles unless a reply was due.
            if self.counts.read_by_drives >= self.bridge.stats().frames_sent && replies.is_empty() {
                return Ok(());
            }
        }
    }

    fn lost(&self, side: &'static str) -> LinkError {
        LinkError::Lost { interface: self.bridge.config().interface.clone(), side }
    }
}
