//! Host-in-the-loop: the simulated world against the real chain. The policy (in process or the
//! firmware in QEMU) picks actions; their track commands go through can-bridge onto a CAN
//! interface, where simulated drives decode the frames and set the simulated tracks' commanded
//! sprocket velocities (the simulator's motor model then lags them as a real drive does); the
//! drives' feedback frames go back to the bridge.
//!
//! Lockstep: the simulation waits for each decision and the bus runs on simulated time, so the
//! outcome equals `eval`'s for the same policy and seed whenever the protocol carries the action
//! table's speeds exactly. Real time: the simulation runs at wall-clock speed and the bus on the
//! wall clock, so the policy's and the bus's latencies delay the commands.

pub mod link;
pub mod runner;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use can_bridge::config::{Config, ConfigError};
use can_bridge::ProtocolKind;
use firmware_host::board::Board;
use firmware_host::client::BoardStatus;
use policy_core::{Observation, TRACK_SPEED_RAD_S, TrackCommand};
use serde::Serialize;

use host_trainer::env::{EndReason, Env, Segment, Start};
use host_trainer::cli::{CommandError, ScenarioArg, write_json};
use host_trainer::sim::motor::SprocketVelocities;
use host_trainer::trained::{PolicyFile, default_policy_path};
use link::{BusLatencies, CanLink, DriveSide, Faults, FrameCounts, LinkError};
use runner::{PolicyRunner, RunnerError, RunnerKind, RunnerThread};

/// After the policy runner is stopped the episode goes on this long, to watch the tracks stop.
pub const AFTER_STOP_S: f32 = 0.5;
/// The tracks count as stopped below this sprocket speed (5 % of the action table's speed).
pub const STOPPED_BELOW_RAD_S: f32 = 0.05 * TRACK_SPEED_RAD_S;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The simulation waits for each decision; the bus runs on simulated time.
    Lockstep,
    /// The simulation runs at wall-clock speed; late decisions take effect late.
    Realtime,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProtocolArg {
    Native,
    Odrive,
    Cia402,
}

impl ProtocolArg {
    pub fn kind(self) -> ProtocolKind {
        match self {
            ProtocolArg::Native => ProtocolKind::Native,
            ProtocolArg::Odrive => ProtocolKind::Odrive,
            ProtocolArg::Cia402 => ProtocolKind::Cia402,
        }
    }
}

/// can-bridge's shipped configuration for a protocol (interface vcan0, 10 ms resend, 100 ms watchdog).
pub fn default_bridge_config(protocol: ProtocolKind) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../can-bridge/config").join(format!("{}.toml", protocol.name()))
}

#[derive(Debug, Clone, clap::Args)]
pub struct HilArgs {
    /// Policy weights file (default: the shipped f32 policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Who picks the actions: policy-core in this process, the firmware in QEMU, or a board.
    #[arg(long, value_enum, default_value = "host")]
    pub runner: RunnerKind,
    /// Firmware board (runners firmware and serial).
    #[arg(long, default_value = "stm32f405", value_parser = board_names())]
    pub board: Board,
    /// The flashed board's serial port (runner serial), e.g. /dev/ttyACM0.
    #[arg(long, required_if_eq("runner", "serial"))]
    pub port: Option<PathBuf>,
    /// The serial port's rate (runner serial).
    #[arg(long, default_value_t = firmware_host::serial::DEFAULT_BAUD)]
    pub baud: u32,
    /// Firmware link image (default firmware/target/images/<board>-<precision>/link); it must
    /// embed the policy file.
    #[arg(long)]
    pub firmware_image: Option<PathBuf>,
    /// A SocketCAN interface (vcan0, can0); without it the commands go straight to the
    /// simulated tracks.
    #[arg(long)]
    pub bus: Option<String>,
    /// The drives' CAN protocol (native DBC frames, ODrive CANSimple, CANopen CiA 402).
    #[arg(long, value_enum, default_value = "native")]
    pub protocol: ProtocolArg,
    /// can-bridge configuration (node ids, gears, timing); default can-bridge/config/<protocol>.toml.
    /// Its interface is replaced by --bus.
    #[arg(long)]
    pub bridge_config: Option<PathBuf>,
    /// Who answers the bridge: simulated drives, or the real drives on the bus (real time only;
    /// the simulated tracks then follow their measured velocities).
    #[arg(long, value_enum, default_value = "simulated")]
    pub drives: DriveSide,
    /// Lockstep (the simulation waits for each decision) or real time (late decisions act late).
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: Mode,
    /// Segment of the sphere's entry point p (D1-D5).
    #[arg(long, default_value = "D3")]
    pub segment: Segment,
    /// Seed of the reset (draws p in the segment), as eval's episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub scenario: ScenarioArg,
    /// Fault: fraction of frames lost to the drives and of feedback frames lost (0..1).
    #[arg(long, default_value_t = 0.0)]
    pub drop_fraction: f64,
    /// Fault: extra delay of every frame to the drives [ms of the bus clock].
    #[arg(long, default_value_t = 0)]
    pub delay_ms: u64,
    /// Fault: stop the policy runner (kill the firmware's QEMU) before this control step.
    #[arg(long)]
    pub stop_policy_at_step: Option<u32>,
    /// Where to write the JSON report.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum HilError {
    /// Loading the scenario or the policy, or writing the report.
    #[error(transparent)]
    Command(#[from] CommandError),
    #[error("policy runner: {0}")]
    Runner(#[from] RunnerError),
    #[error("the policy runner failed mid-episode: {0}")]
    RunnerFailed(String),
    #[error(transparent)]
    BridgeConfig(#[from] ConfigError),
    #[error("bridge config {path} is for {found}, not the requested {wanted}")]
    ProtocolMismatch { path: String, found: &'static str, wanted: &'static str },
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("--{0} needs a CAN bus (--bus IFACE): without one nothing would catch the fault")]
    FaultNeedsBus(&'static str),
    #[error("--drives real needs a CAN bus and --mode realtime (real drives do not wait for the simulation)")]
    RealDrivesNeedRealtimeBus,
    #[error("--runner serial needs the board's serial port (--port /dev/ttyACM0)")]
    SerialNeedsPort,
    #[error("--{0} acts on the simulated drives: it cannot be used with --drives real")]
    FaultNeedsSimulatedDrives(&'static str),
    #[error("--drop-fraction must be within 0..1, got {0}")]
    DropFraction(f64),
}

/// How the episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HilOutcome {
    pub segment: Segment,
    pub seed: u64,
    pub entry_p_m: f32,
    /// `None`: the policy runner was stopped and the episode cut AFTER_STOP_S later.
    pub end: Option<EndReason>,
    pub reached: bool,
    pub went_over: bool,
    pub steps: u32,
    pub episode_return: f32,
}

/// min / mean / percentiles of one link's latency [ms].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    pub count: usize,
    pub mean_ms: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

impl LatencySummary {
    pub fn of(samples: &[f64]) -> Option<Self> {
        if samples.is_empty() {
            return None;
        }
        let mut sorted = samples.to_vec();
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
        Some(LatencySummary {
            count: sorted.len(),
            mean_ms: sorted.iter().sum::<f64>() / sorted.len() as f64,
            p50_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: sorted[sorted.len() - 1],
        })
    }
}

/// Per-step latency of each link, wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latencies {
    /// Observation handed to the runner -> its action back.
    pub policy: Option<LatencySummary>,
    /// Fresh command to the bridge -> a command frame decoded by the drives.
    pub can_command_to_drive: Option<LatencySummary>,
    /// Drive frame (feedback, heartbeat, SDO reply) sent -> read by the bridge.
    pub feedback: Option<LatencySummary>,
}

/// Whether the drives followed the action table's speeds exactly (lockstep, no faults). A mirrored
/// drive turns 0 into -0.0, which equals 0 and moves the simulation identically.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct CommandFidelity {
    pub commands: u32,
    /// Commands the drives followed at a different speed than the action table's.
    pub inexact: u32,
    pub max_abs_error_rad_s: f32,
}

/// What happened after the policy runner was stopped (simulated time).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StopReport {
    pub stopped_at_step: u32,
    /// Simulated time of the last fresh command.
    pub last_command_s: f32,
    /// Last fresh command -> the drives' commanded velocity is zero [simulated ms].
    pub drives_commanded_zero_after_ms: Option<f32>,
    /// Last fresh command -> both sprockets below STOPPED_BELOW_RAD_S [simulated ms].
    pub sprockets_below_threshold_after_ms: Option<f32>,
    /// Largest sprocket speed 200 ms after the last fresh command [rad/s].
    pub sprocket_rad_s_at_200_ms: Option<f32>,
    pub stopped_below_rad_s: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RealtimeStats {
    /// Physics steps that started after their wall-clock time had passed by a whole step.
    pub overruns: u32,
    /// Decisions that arrived after the next control step had begun.
    pub late_decisions: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HilReport {
    pub policy: String,
    pub precision: &'static str,
    pub runner: RunnerKind,
    pub board: Option<BoardReport>,
    /// The CAN interface; `null`: straight to the simulated tracks.
    pub bus: Option<String>,
    pub protocol: Option<&'static str>,
    pub drives: DriveSide,
    pub mode: Mode,
    pub faults: Faults,
    pub outcome: HilOutcome,
    pub latencies: Latencies,
    pub frames: Option<FrameCounts>,
    pub command_fidelity: CommandFidelity,
    pub stop: Option<StopReport>,
    pub realtime: Option<RealtimeStats>,
    pub wall_s: f64,
}

/// The board a firmware or serial runner ran on, as it reported itself at the handshake.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoardReport {
    pub name: &'static str,
    /// The serial port (runner serial).
    pub port: Option<String>,
    pub firmware_version: String,
    /// The id of the weights it runs: the policy file's (checked before the episode).
    pub weights_id: String,
}

/// The command path: straight to the tracks, or over CAN.
enum Link {
    Direct(TrackCommand),
    Can(Box<CanLink>),
}

impl Link {
    fn command(&mut self, command: TrackCommand, now: Instant) -> Result<(), LinkError> {
        match self {
            Link::Direct(current) => {
                *current = command;
                Ok(())
            }
            Link::Can(link) => link.command(command, now),
        }
    }

    fn advance(&mut self, now: Instant, measured: TrackCommand) -> Result<TrackCommand, LinkError> {
        match self {
            Link::Direct(current) => Ok(*current),
            Link::Can(link) => link.advance(now, measured),
        }
    }

    fn setpoint(&self) -> TrackCommand {
        match self {
            Link::Direct(current) => *current,
            Link::Can(link) => link.setpoint(),
        }
    }
}

/// Maps simulated time to the bus clock: lockstep runs it on simulated time from a fixed origin,
/// real time paces the simulation to the wall clock and reads it.
struct Clock {
    mode: Mode,
    origin: Instant,
    overruns: u32,
}

impl Clock {
    fn at(&mut self, time_s: f32, step_s: f32) -> Instant {
        let scheduled = self.origin + Duration::from_secs_f64(f64::from(time_s));
        match self.mode {
            Mode::Lockstep => scheduled,
            Mode::Realtime => {
                let now = Instant::now();
                if now < scheduled {
                    std::thread::sleep(scheduled - now);
                } else if now.duration_since(scheduled).as_secs_f32() > step_s {
                    self.overruns += 1;
                }
                Instant::now()
            }
        }
    }
}

fn pace_realtime(mode: Mode) -> impl FnMut(Instant) {
    move |at: Instant| {
        if mode == Mode::Realtime {
            let now = Instant::now();
            if now < at {
                std::thread::sleep(at - now);
            }
        }
    }
}

/// Runs one host-in-the-loop episode.
pub fn run_hil(args: &HilArgs) -> Result<HilReport, HilError> {
    let wall_start = Instant::now();
    check_args(args)?;
    let scenario = args.scenario.load().map_err(CommandError::from)?;
    let physics_dt_s = 1.0 / scenario.physics.rate_hz;
    let policy = PolicyFile::load(&args.policy.clone().unwrap_or_else(|| default_policy_path(false))).map_err(CommandError::from)?;
    let mut env = Env::new(scenario).map_err(CommandError::from)?;
    let (runner, board_status) = start_runner(args, &policy)?;
    let faults = Faults { drop_fraction: args.drop_fraction, delay_ms: args.delay_ms };
    let (link, bus_ready_at) = open_link(args, faults)?;
    let origin = match args.mode {
        Mode::Lockstep => bus_ready_at,
        Mode::Realtime => Instant::now(),
    };
    let mut episode = Episode {
        args,
        faults,
        physics_dt_s,
        runner,
        link,
        clock: Clock { mode: args.mode, origin, overruns: 0 },
        policy_ms: Vec::new(),
        fidelity: CommandFidelity::default(),
        realtime: RealtimeStats::default(),
        outstanding: 0,
        stop: None,
        last_command_s: 0.0,
        failure: None,
    };
    let first = env.reset(args.seed, Start::Segment(args.segment));
    let outcome = episode.play(&mut env, first)?;
    episode.runner.stop();
    let frames = episode.shut_down_link(env.world().time_s())?;
    let bus_latencies = match &episode.link {
        Link::Can(can) => can.latencies().clone(),
        Link::Direct(_) => BusLatencies::default(),
    };
    let board = board_status.map(|status| BoardReport {
        name: args.board.name(),
        port: args.port.as_ref().filter(|_| args.runner == RunnerKind::Serial).map(|port| port.display().to_string()),
        firmware_version: status.identity.firmware_version.map(|part| part.to_string()).join("."),
        weights_id: format!("{:#010x}", status.identity.weights_id),
    });
    Ok(HilReport {
        policy: policy.path().display().to_string(),
        precision: policy.precision().name(),
        runner: args.runner,
        board,
        bus: args.bus.clone(),
        protocol: args.bus.is_some().then(|| args.protocol.kind().name()),
        drives: args.drives,
        mode: args.mode,
        faults,
        outcome,
        latencies: Latencies {
            policy: LatencySummary::of(&episode.policy_ms),
            can_command_to_drive: LatencySummary::of(&bus_latencies.command_to_drive_ms),
            feedback: LatencySummary::of(&bus_latencies.drive_to_bridge_ms),
        },
        frames,
        command_fidelity: episode.fidelity,
        stop: episode.stop,
        realtime: (args.mode == Mode::Realtime).then_some(RealtimeStats { overruns: episode.clock.overruns, ..episode.realtime }),
        wall_s: wall_start.elapsed().as_secs_f64(),
    })
}

/// Refuses flag combinations that cannot run: faults without a bus, real drives in lockstep.
fn check_args(args: &HilArgs) -> Result<(), HilError> {
    if !(0.0..=1.0).contains(&args.drop_fraction) {
        return Err(HilError::DropFraction(args.drop_fraction));
    }
    let on_bus = args.bus.is_some();
    for (name, set) in [
        ("drop-fraction", args.drop_fraction > 0.0),
        ("delay-ms", args.delay_ms > 0),
        ("stop-policy-at-step", args.stop_policy_at_step.is_some()),
    ] {
        if set && !on_bus {
            return Err(HilError::FaultNeedsBus(name));
        }
    }
    if args.drives == DriveSide::Real {
        if !on_bus || args.mode != Mode::Realtime {
            return Err(HilError::RealDrivesNeedRealtimeBus);
        }
        for (name, set) in [("drop-fraction", args.drop_fraction > 0.0), ("delay-ms", args.delay_ms > 0)] {
            if set {
                return Err(HilError::FaultNeedsSimulatedDrives(name));
            }
        }
    }
    Ok(())
}

/// The policy runner on its own thread, reset for a new episode, and what a board said of itself.
fn start_runner(args: &HilArgs, policy: &PolicyFile) -> Result<(RunnerThread, Option<BoardStatus>), HilError> {
    let (mut runner, board_status) = match args.runner {
        RunnerKind::Host => (PolicyRunner::host(policy), None),
        RunnerKind::Firmware => {
            let (runner, status) = PolicyRunner::firmware(policy, args.board, args.firmware_image.as_deref())?;
            (runner, Some(status))
        }
        RunnerKind::Serial => {
            let port = args.port.as_deref().ok_or(HilError::SerialNeedsPort)?;
            let (runner, status) = PolicyRunner::serial(policy, args.board, port, args.baud)?;
            (runner, Some(status))
        }
    };
    runner.reset()?;
    Ok((RunnerThread::spawn(runner), board_status))
}

/// The command path and the instant the bus is ready: the bridge and drives on `--bus`, or
/// straight to the simulated tracks.
fn open_link(args: &HilArgs, faults: Faults) -> Result<(Link, Instant), HilError> {
    let Some(interface) = &args.bus else {
        return Ok((Link::Direct(TrackCommand::STOP), Instant::now()));
    };
    let protocol = args.protocol.kind();
    let path = args.bridge_config.clone().unwrap_or_else(|| default_bridge_config(protocol));
    let mut config = Config::load(&path)?;
    if config.protocol != protocol {
        return Err(HilError::ProtocolMismatch { path: path.display().to_string(), found: config.protocol.name(), wanted: protocol.name() });
    }
    config.interface = interface.clone();
    let (link, ready_at) = CanLink::open(config, args.drives, faults, args.seed, Instant::now(), pace_realtime(args.mode))?;
    Ok((Link::Can(Box::new(link)), ready_at))
}

/// One episode in progress: the runner's decisions go over the link to the simulated tracks.
struct Episode<'a> {
    args: &'a HilArgs,
    faults: Faults,
    physics_dt_s: f32,
    runner: RunnerThread,
    link: Link,
    clock: Clock,
    policy_ms: Vec<f64>,
    fidelity: CommandFidelity,
    realtime: RealtimeStats,
    /// Real time: decisions requested and not yet applied.
    outstanding: u32,
    stop: Option<StopReport>,
    last_command_s: f32,
    /// A link or runner failure inside a physics step, returned once the step is over.
    failure: Option<HilError>,
}

impl Episode<'_> {
    /// Control steps until the episode ends, or until AFTER_STOP_S after the runner was stopped.
    fn play(&mut self, env: &mut Env, mut observation: Observation) -> Result<HilOutcome, HilError> {
        let mut episode_return = 0.0;
        loop {
            let step_index = env.info().step;
            let step_start_s = env.world().time_s();
            if self.args.stop_policy_at_step == Some(step_index) && self.runner.is_running() {
                self.runner.stop();
                self.stop = Some(StopReport {
                    stopped_at_step: step_index,
                    last_command_s: self.last_command_s,
                    drives_commanded_zero_after_ms: None,
                    sprockets_below_threshold_after_ms: None,
                    sprocket_rad_s_at_200_ms: None,
                    stopped_below_rad_s: STOPPED_BELOW_RAD_S,
                });
            }
            if self.runner.is_running() {
                self.request_decision(observation, step_start_s)?;
            }
            let result = env.step_with(|time_s, drive| self.physics_step(time_s, drive));
            if let Some(e) = self.failure.take() {
                return Err(e);
            }
            episode_return += result.reward;
            observation = result.observation;
            let stopped_long_enough = self.stop.is_some_and(|s| result.info.time_s - s.last_command_s >= AFTER_STOP_S);
            if result.done || stopped_long_enough {
                let end = result.info.end;
                return Ok(HilOutcome {
                    segment: self.args.segment,
                    seed: self.args.seed,
                    entry_p_m: env.entry_p_m(),
                    end,
                    reached: end == Some(EndReason::ReachedGoal),
                    went_over: result.info.went_over,
                    steps: result.info.step,
                    episode_return,
                });
            }
        }
    }

    /// Hands the observation to the runner; in lockstep waits for the action and commands it.
    fn request_decision(&mut self, observation: Observation, step_start_s: f32) -> Result<(), HilError> {
        if self.outstanding > 0 {
            self.realtime.late_decisions += 1;
        }
        self.runner.request(observation);
        self.outstanding += 1;
        if self.args.mode != Mode::Lockstep {
            return Ok(());
        }
        let decision = self.runner.wait().ok_or_else(|| HilError::RunnerFailed("the runner thread ended".into()))?;
        self.outstanding -= 1;
        let action = decision.action.map_err(HilError::RunnerFailed)?;
        self.policy_ms.push(decision.latency.as_secs_f64() * 1e3);
        let command = action.track_command();
        let now = self.clock.at(step_start_s, self.physics_dt_s);
        self.link.command(command, now)?;
        self.last_command_s = step_start_s;
        self.fidelity.commands += 1;
        let followed = self.link.setpoint();
        if self.faults == Faults::default() && followed != command {
            self.fidelity.inexact += 1;
        }
        self.fidelity.max_abs_error_rad_s = self
            .fidelity
            .max_abs_error_rad_s
            .max((followed.right_rad_s - command.right_rad_s).abs())
            .max((followed.left_rad_s - command.left_rad_s).abs());
        Ok(())
    }

    /// One physics step: a real-time decision that has arrived is commanded, the link advances
    /// to this instant, and its setpoint drives the simulated tracks.
    fn physics_step(&mut self, time_s: f32, drive: SprocketVelocities) -> TrackCommand {
        if self.failure.is_some() {
            return TrackCommand::STOP;
        }
        let now = self.clock.at(time_s, self.physics_dt_s);
        if self.args.mode == Mode::Realtime
            && self.outstanding > 0
            && let Some(decision) = self.runner.try_take()
        {
            self.outstanding -= 1;
            self.policy_ms.push(decision.latency.as_secs_f64() * 1e3);
            match decision.action {
                Ok(action) => {
                    self.last_command_s = time_s;
                    self.fidelity.commands += 1;
                    if let Err(e) = self.link.command(action.track_command(), now) {
                        self.failure = Some(e.into());
                    }
                }
                Err(e) => self.failure = Some(HilError::RunnerFailed(e)),
            }
        }
        let measured = TrackCommand::new(drive.right_rad_s, drive.left_rad_s);
        let setpoint = self.link.advance(now, measured).unwrap_or_else(|e| {
            self.failure = Some(e.into());
            TrackCommand::STOP
        });
        if let Some(stop) = &mut self.stop {
            stop.observe(time_s, setpoint, drive);
        }
        setpoint
    }

    /// Stops the bridge (stop frames) and returns the frame counts, on a bus.
    fn shut_down_link(&mut self, time_s: f32) -> Result<Option<FrameCounts>, HilError> {
        match &mut self.link {
            Link::Can(can) => {
                can.shutdown(self.clock.at(time_s, f32::INFINITY))?;
                Ok(Some(can.counts()))
            }
            Link::Direct(_) => Ok(None),
        }
    }
}

impl StopReport {
    /// Notes, once each, when the drives were commanded to zero, when the sprockets fell below
    /// the threshold and how fast they turned 200 ms after the last command.
    fn observe(&mut self, time_s: f32, setpoint: TrackCommand, drive: SprocketVelocities) {
        let since_ms = (time_s - self.last_command_s) * 1e3;
        if self.drives_commanded_zero_after_ms.is_none() && setpoint == TrackCommand::STOP {
            self.drives_commanded_zero_after_ms = Some(since_ms);
        }
        let fastest = drive.right_rad_s.abs().max(drive.left_rad_s.abs());
        if self.sprockets_below_threshold_after_ms.is_none() && fastest < STOPPED_BELOW_RAD_S {
            self.sprockets_below_threshold_after_ms = Some(since_ms);
        }
        if self.sprocket_rad_s_at_200_ms.is_none() && since_ms >= 200.0 {
            self.sprocket_rad_s_at_200_ms = Some(fastest);
        }
    }
}

/// The board table's names, as the values `--board` accepts.
fn board_names() -> impl clap::builder::TypedValueParser<Value = Board> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(Board::ALL.map(Board::name)).map(|name| name.parse::<Board>().expect("a name from the board table"))
}

/// How a value is spelled on the command line.
fn value_name(value: &impl clap::ValueEnum) -> String {
    value.to_possible_value().map_or_else(String::new, |v| v.get_name().to_string())
}

/// The `hil` subcommand: runs the episode, writes the JSON, prints a summary (the JSON first, so
/// it is written even when the summary's reader has gone: `hil ... | head -1`).
pub fn run(args: &HilArgs) -> Result<(), HilError> {
    let report = run_hil(args)?;
    if let Some(path) = &args.json {
        write_json(path, &report).map_err(CommandError::from)?;
    }
    let o = &report.outcome;
    println!(
        "hil {} runner, bus {}, {}: {} seed {} -> {}, reached {}, went over {}, {} steps",
        value_name(&report.runner),
        report.bus.as_deref().unwrap_or("none (straight to the simulated tracks)"),
        value_name(&report.mode),
        o.segment,
        o.seed,
        o.end.map_or("still running", EndReason::name),
        o.reached,
        o.went_over,
        o.steps
    );
    for (name, summary) in [
        ("policy", report.latencies.policy),
        ("CAN command->drive", report.latencies.can_command_to_drive),
        ("feedback", report.latencies.feedback),
    ] {
        if let Some(s) = summary {
            println!("  {name:<20} {:>6} samples  p50 {:.3} ms  p99 {:.3} ms  max {:.3} ms", s.count, s.p50_ms, s.p99_ms, s.max_ms);
        }
    }
    if let Some(frames) = &report.frames {
        println!(
            "  frames: bridge sent {}, drives decoded {} commands, dropped {} to drives and {} feedback, watchdog stops {}",
            frames.bridge.frames_sent, frames.commands_decoded_by_drives, frames.dropped_to_drives, frames.dropped_feedback, frames.bridge.watchdog_stops
        );
    }
    if let Some(stop) = &report.stop {
        let after = |ms: Option<f32>| ms.map_or("never (within the episode)".to_string(), |ms| format!("{ms:.1} ms"));
        println!(
            "  policy stopped at step {}: drives commanded zero after {}, sprockets below {} rad/s after {}",
            stop.stopped_at_step,
            after(stop.drives_commanded_zero_after_ms),
            stop.stopped_below_rad_s,
            after(stop.sprockets_below_threshold_after_ms)
        );
    }
    Ok(())
}
