//! The bridge loop: fresh commands go out at once, the last one is repeated every command period,
//! stale commands trigger the watchdog stop, feedback is decoded and drive heartbeats watched.

use crate::bus::{BusError, CanBus, Received};
use crate::config::Config;
use crate::frame::DecodeError;
use crate::drive::{DriveState, Setpoint, Side, StopReason};
use crate::master::Master;
use policy_core::TrackCommand;
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// Stop frames sent on shutdown, one command period apart, so a drive that drops one still stops.
pub const SHUTDOWN_STOP_FRAMES: u32 = 3;
/// How long the bus reader waits per read before checking whether to stop.
const READ_POLL: Duration = Duration::from_millis(50);

/// Counters of one bridge run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Stats {
    /// Fresh commands taken (stdin lines, datagrams, API calls).
    pub commands: u64,
    /// Commands that had to be clamped to max_abs_rad_s.
    pub clamped_commands: u64,
    pub frames_sent: u64,
    /// Times the watchdog replaced a stale command by a stop.
    pub watchdog_stops: u64,
    pub feedback_frames: u64,
    /// Frames of our protocol that did not decode (length, checksum, field).
    pub malformed_frames: u64,
    /// Frames with ids nobody here uses, remote and error frames.
    pub unknown_frames: u64,
    /// Transient send failures that were retried.
    pub send_retries: u64,
    /// Drive faults that stopped both tracks.
    pub drive_faults: u64,
    /// Operator requests to clear the faults (the only fault resets the bridge ever sends).
    pub fault_clears: u64,
}

/// Something the operator should hear about.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    WatchdogStop { stale_for: Duration },
    /// Fresh commands again after a watchdog stop.
    Resumed,
    HeartbeatLost { side: Side, node_id: u8, silent_for: Duration },
    HeartbeatBack { side: Side, node_id: u8 },
    DriveState { side: Side, state: DriveState },
    /// A drive reported a fault: both tracks are stopped until the operator clears it.
    DriveFault { side: Side, code: u32 },
    FaultsCleared,
    BadFrame(DecodeError),
    SendRetry { error: String },
}

impl std::fmt::Display for Event {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Event::WatchdogStop { stale_for } => {
                write!(f, "watchdog: no fresh command for {} ms, commanding stop", stale_for.as_millis())
            }
            Event::Resumed => write!(f, "fresh command: resuming"),
            Event::HeartbeatLost { side, node_id, silent_for } => write!(
                f,
                "heartbeat lost: {} drive (node {node_id}) silent for {} ms",
                side.name(),
                silent_for.as_millis()
            ),
            Event::HeartbeatBack { side, node_id } => write!(f, "heartbeat back: {} drive (node {node_id})", side.name()),
            Event::DriveState { side, state } => write!(f, "{} drive state: {state:?}", side.name()),
            Event::DriveFault { side, code } => write!(
                f,
                "{} drive fault (code 0x{code:X}): both tracks stopped; clear with `clear-faults` on stdin \
                 (or restart with --clear-faults) once the cause is fixed",
                side.name()
            ),
            Event::FaultsCleared => write!(f, "faults cleared on the operator's request; waiting for a fresh command"),
            Event::BadFrame(error) => write!(f, "ignored frame: {error}"),
            Event::SendRetry { error } => write!(f, "send failed ({error}), retrying"),
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct DriveWatch {
    last_seen: Option<Instant>,
    lost: bool,
    state: Option<DriveState>,
}

/// The bridge between track commands and the drives on one bus.
pub struct Bridge {
    config: Config,
    bus: Arc<CanBus>,
    master: Master,
    clock_origin: Instant,
    command: TrackCommand,
    last_fresh: Option<Instant>,
    watchdog_tripped: bool,
    last_sent: Option<Instant>,
    started: Instant,
    drives: [DriveWatch; 2],
    /// The latched fault that holds both tracks stopped.
    fault: Option<(Side, u32)>,
    /// `--clear-faults`, per side: the first fault a drive reports before the first fresh command
    /// is cleared instead of latched (a drive left faulted from before the bridge started).
    clear_first_fault: [bool; 2],
    stats: Stats,
}

impl Bridge {
    pub fn new(config: Config, bus: Arc<CanBus>) -> Bridge {
        let master = Master::new(&config.bus());
        let now = Instant::now();
        Bridge {
            config,
            bus,
            master,
            clock_origin: now,
            command: TrackCommand::STOP,
            last_fresh: None,
            watchdog_tripped: false,
            last_sent: None,
            started: now,
            drives: [DriveWatch::default(); 2],
            fault: None,
            clear_first_fault: [false; 2],
            stats: Stats::default(),
        }
    }

    /// The operator's `--clear-faults`: the first fault each drive reports before the first fresh
    /// command is cleared, once.
    pub fn clear_faults_at_start(&mut self) {
        self.clear_first_fault = [true; 2];
    }

    /// The operator's request to clear the drives' faults; the tracks stay stopped until the
    /// next fresh command.
    pub fn clear_faults(&mut self, now: Instant, events: &mut Vec<Event>) -> Result<(), BusError> {
        self.fault = None;
        self.last_fresh = None;
        self.stats.fault_clears += 1;
        self.master.clear_faults();
        events.push(Event::FaultsCleared);
        self.send(self.setpoint(now), now, events)
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    pub fn master(&self) -> &Master {
        &self.master
    }

    /// Takes a fresh command: clamped, sent at once, repeated until the next or the watchdog.
    pub fn command(&mut self, command: TrackCommand, now: Instant, events: &mut Vec<Event>) -> Result<(), BusError> {
        let clamped = command.clamped(self.config.max_abs_rad_s);
        self.stats.commands += 1;
        if clamped != command {
            self.stats.clamped_commands += 1;
        }
        self.command = clamped;
        self.last_fresh = Some(now);
        // --clear-faults is for faults present at start-up: once operating, every fault latches.
        self.clear_first_fault = [false; 2];
        if self.watchdog_tripped {
            self.watchdog_tripped = false;
            events.push(Event::Resumed);
        }
        self.send(Setpoint::Run(clamped), now, events)
    }

    /// What the drives should do at `now`.
    pub fn setpoint(&self, now: Instant) -> Setpoint {
        if self.fault.is_some() {
            return Setpoint::Stop(StopReason::Fault);
        }
        match self.last_fresh {
            None => Setpoint::Stop(StopReason::Idle),
            Some(at) if now.duration_since(at) >= self.config.watchdog_timeout() => Setpoint::Stop(StopReason::Watchdog),
            Some(_) => Setpoint::Run(self.command),
        }
    }

    /// When [`Bridge::tick`] next has something to do.
    pub fn next_deadline(&self) -> Instant {
        let resend = self.last_sent.map_or(self.started, |at| at + self.config.command_period());
        match self.last_fresh {
            Some(at) if !self.watchdog_tripped => resend.min(at + self.config.watchdog_timeout()),
            _ => resend,
        }
    }

    /// Periodic work: watchdog, repeat of the setpoint, heartbeat watch.
    pub fn tick(&mut self, now: Instant, events: &mut Vec<Event>) -> Result<(), BusError> {
        let setpoint = self.setpoint(now);
        if setpoint == Setpoint::Stop(StopReason::Watchdog) && !self.watchdog_tripped {
            self.watchdog_tripped = true;
            self.stats.watchdog_stops += 1;
            let stale_for = self.last_fresh.map_or(Duration::ZERO, |at| now.duration_since(at));
            events.push(Event::WatchdogStop { stale_for });
            self.send(setpoint, now, events)?;
        } else if self.last_sent.is_none_or(|at| now.duration_since(at) >= self.config.command_period()) {
            self.send(setpoint, now, events)?;
        }
        self.watch_heartbeats(now, events);
        Ok(())
    }

    /// Decodes a frame from the bus, counting what is not understood.
    pub fn receive(&mut self, received: &Received, now: Instant, events: &mut Vec<Event>) {
        let frame = match received {
            Received::Data(frame) => frame,
            Received::Unsupported { .. } => {
                self.stats.unknown_frames += 1;
                return;
            }
        };
        match self.master.receive(frame) {
            Ok(Some(feedback)) => {
                self.stats.feedback_frames += 1;
                let watch = &mut self.drives[feedback.side.index()];
                watch.last_seen = Some(now);
                if watch.lost {
                    watch.lost = false;
                    events.push(Event::HeartbeatBack {
                        side: feedback.side,
                        node_id: self.config.bus().side(feedback.side).node_id,
                    });
                }
                let was_fault = matches!(watch.state, Some(DriveState::Fault(_)));
                if let Some(state) = feedback.state.filter(|&state| watch.state != Some(state)) {
                    watch.state = Some(state);
                    events.push(Event::DriveState { side: feedback.side, state });
                    // A drive entering fault stops both sides; a fault still reported after a
                    // clear (the reset takes a moment) is not a new one.
                    if let (DriveState::Fault(code), false) = (state, was_fault) {
                        self.on_fault(feedback.side, code, now, events);
                    }
                }
            }
            Ok(None) => {}
            Err(error) => {
                if error.is_unknown() {
                    self.stats.unknown_frames += 1;
                } else {
                    self.stats.malformed_frames += 1;
                    events.push(Event::BadFrame(error));
                }
            }
        }
    }

    fn on_fault(&mut self, side: Side, code: u32, now: Instant, events: &mut Vec<Event>) {
        if std::mem::take(&mut self.clear_first_fault[side.index()]) {
            // The operator's --clear-faults; errors of this send surface at the next tick.
            let _ = self.clear_faults(now, events);
            return;
        }
        if self.fault.is_none() {
            self.fault = Some((side, code));
            self.stats.drive_faults += 1;
            events.push(Event::DriveFault { side, code });
            // Send the fault stop at the next tick, without waiting for the command period.
            self.last_sent = None;
        }
    }

    /// Commands stop [`SHUTDOWN_STOP_FRAMES`] times (CiA 402: quick stop), a command period apart.
    pub fn shutdown(&mut self, events: &mut Vec<Event>) -> Result<(), BusError> {
        for repeat in 0..SHUTDOWN_STOP_FRAMES {
            if repeat > 0 {
                std::thread::sleep(self.config.command_period().min(Duration::from_millis(20)));
            }
            self.send(Setpoint::Stop(StopReason::Shutdown), Instant::now(), events)?;
        }
        Ok(())
    }

    fn send(&mut self, setpoint: Setpoint, now: Instant, events: &mut Vec<Event>) -> Result<(), BusError> {
        let now_ms = now.duration_since(self.clock_origin).as_millis() as u64;
        for frame in self.master.step(setpoint, now_ms) {
            let mut retries = 0;
            let result = self.bus.send_with(&frame, |error| {
                retries += 1;
                events.push(Event::SendRetry { error: error.to_string() });
            });
            self.stats.send_retries += retries;
            result?;
            self.stats.frames_sent += 1;
        }
        self.last_sent = Some(now);
        Ok(())
    }

    fn watch_heartbeats(&mut self, now: Instant, events: &mut Vec<Event>) {
        let timeout = self.config.heartbeat_timeout();
        for side in Side::BOTH {
            let watch = &mut self.drives[side.index()];
            // A drive never heard from counts from the bridge's start.
            let silent_for = now.duration_since(watch.last_seen.unwrap_or(self.started));
            if !watch.lost && silent_for >= timeout {
                watch.lost = true;
                watch.state = None;
                events.push(Event::HeartbeatLost { side, node_id: self.config.bus().side(side).node_id, silent_for });
            }
        }
    }
}

/// What feeds the bridge loop.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    Command(TrackCommand),
    /// The operator's request to clear the drives' faults.
    ClearFaults,
    Bus(Received),
    /// The bus reader failed.
    BusFailed(String),
}

/// Reads the bus into `inputs` until `stop` is set.
pub fn spawn_bus_reader(bus: Arc<CanBus>, inputs: Sender<Input>, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            let message = match bus.recv(READ_POLL) {
                Ok(Some(received)) => Input::Bus(received),
                Ok(None) => continue,
                Err(error) => Input::BusFailed(error.to_string()),
            };
            let failed = matches!(message, Input::BusFailed(_));
            if inputs.send(message).is_err() || failed {
                return;
            }
        }
    })
}

/// Why the loop ended badly.
#[derive(Debug)]
pub enum RunError {
    Bus(BusError),
    Reader(String),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RunError::Bus(error) => write!(f, "{error}"),
            RunError::Reader(error) => write!(f, "reading the bus: {error}"),
        }
    }
}

impl std::error::Error for RunError {}

/// Runs the bridge until `stop` is set (then sends the shutdown stops) or the bus fails
/// (then tries the stops once and returns the error). `on_event` hears every [`Event`].
pub fn run(
    bridge: &mut Bridge,
    inputs: &Receiver<Input>,
    stop: &AtomicBool,
    mut on_event: impl FnMut(&Event),
) -> Result<(), RunError> {
    let mut events = Vec::new();
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        let now = Instant::now();
        let wait = bridge.next_deadline().saturating_duration_since(now).min(READ_POLL);
        let step = match inputs.recv_timeout(wait) {
            Ok(Input::Command(command)) => bridge.command(command, Instant::now(), &mut events),
            Ok(Input::ClearFaults) => bridge.clear_faults(Instant::now(), &mut events),
            Ok(Input::Bus(received)) => {
                bridge.receive(&received, Instant::now(), &mut events);
                Ok(())
            }
            Ok(Input::BusFailed(error)) => break Err(RunError::Reader(error)),
            Err(RecvTimeoutError::Timeout) => Ok(()),
            // Every source has gone: keep the watchdog and repeats running until stopped.
            Err(RecvTimeoutError::Disconnected) => {
                std::thread::sleep(wait);
                Ok(())
            }
        };
        let step = step.and_then(|()| {
            let now = Instant::now();
            if now >= bridge.next_deadline() { bridge.tick(now, &mut events) } else { Ok(()) }
        });
        events.drain(..).for_each(|event| on_event(&event));
        if let Err(error) = step {
            break Err(RunError::Bus(error));
        }
    };
    // Stop the tracks whatever happened; a dead bus makes this fail fast after its retries.
    let stopped = bridge.shutdown(&mut events);
    events.drain(..).for_each(|event| on_event(&event));
    match (result, stopped) {
        (Err(error), _) => Err(error),
        (Ok(()), Err(error)) => Err(RunError::Bus(error)),
        (Ok(()), Ok(())) => Ok(()),
    }
}
