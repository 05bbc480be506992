//! `can-bridge run | monitor | bench`: see `can-bridge --help`.

use can_bridge::bench::run_bench;
use can_bridge::bridge::{Bridge, Input, run, spawn_bus_reader};
use can_bridge::bus::CanBus;
use can_bridge::command::{spawn_stdin_reader, spawn_udp_listener};
use can_bridge::config::Config;
use can_bridge::monitor::Monitor;
use can_bridge::ProtocolKind;
use clap::{Parser, Subcommand, ValueEnum};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(version, about = "Track commands to motor controllers over SocketCAN")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Bridge commands to the drives. Stdin lines: an action 0-8, `<right_rad_s> <left_rad_s>`
    /// or `clear-faults`; also postcard TrackCommand datagrams on the config's (or --udp)
    /// loopback address.
    Run {
        /// Bridge config (TOML), e.g. config/native.toml
        #[arg(long)]
        config: PathBuf,
        /// Loopback UDP address for postcard commands, overriding the config's udp_listen.
        #[arg(long)]
        udp: Option<String>,
        /// Clear the first fault each drive reports before the first command (a drive left
        /// faulted before the bridge started), once. Without it a faulted drive keeps both tracks stopped until
        /// `clear-faults` is sent on stdin.
        #[arg(long)]
        clear_faults: bool,
    },
    /// Print decoded bus traffic live.
    Monitor {
        /// SocketCAN interface to listen on (vcan0, can0).
        #[arg(long)]
        iface: String,
        /// Bridge config: its protocol decodes the frames and its drives' heartbeats are watched.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Protocol to decode with when there is no config.
        #[arg(long, value_enum, default_value = "native")]
        protocol: Protocol,
        /// Exit after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// Exit after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Measure sustained command rate and command-to-frame latency on IFACE.
    Bench {
        /// SocketCAN interface to send on (a vcan: the bench plays the drives itself).
        #[arg(long)]
        iface: String,
        /// Commands per second.
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        /// How long to run.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Also write the figures to target/reports/can-bridge.json (section "bench").
        #[arg(long)]
        report: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum Protocol {
    Native,
    Odrive,
    Cia402,
}

impl From<Protocol> for ProtocolKind {
    fn from(protocol: Protocol) -> ProtocolKind {
        match protocol {
            Protocol::Native => ProtocolKind::Native,
            Protocol::Odrive => ProtocolKind::Odrive,
            Protocol::Cia402 => ProtocolKind::Cia402,
        }
    }
}

/// Exit status when the bus fails (as opposed to 1: bad usage or config).
const EXIT_BUS_FAILED: u8 = 3;

fn stop_flag() -> Result<Arc<AtomicBool>, std::io::Error> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    Ok(stop)
}

fn run_bridge(config_path: PathBuf, udp: Option<String>, clear_faults: bool) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let mut config = Config::load(&config_path)?;
    if udp.is_some() {
        config.udp_listen = udp;
    }
    let stop = stop_flag()?;
    let bus = Arc::new(CanBus::open(&config.interface)?);
    let (inputs, receiver) = std::sync::mpsc::channel::<Input>();
    if let Some(address) = &config.udp_listen {
        let bound = spawn_udp_listener(address, inputs.clone(), |e| eprintln!("can-bridge: bad datagram: {e}"))
            .map_err(|e| format!("udp_listen {address}: {e}"))?;
        eprintln!("can-bridge: commands also on udp {bound}");
    }
    spawn_stdin_reader(inputs.clone(), |e| eprintln!("can-bridge: {e}"));
    let reader_stop = Arc::new(AtomicBool::new(false));
    spawn_bus_reader(bus.clone(), inputs, reader_stop.clone());
    eprintln!(
        "can-bridge: {} on {}, period {} ms, watchdog {} ms, drives stop by themselves after {} ms without the bridge, max {} rad/s",
        config.protocol.name(),
        config.interface,
        config.command_period_ms,
        config.watchdog_timeout_ms,
        config.drive_timeout_ms,
        config.max_abs_rad_s
    );
    let mut bridge = Bridge::new(config, bus);
    if clear_faults {
        bridge.clear_faults_at_start();
    }
    let result = run(&mut bridge, &receiver, &stop, |event| eprintln!("can-bridge: {event}"));
    reader_stop.store(true, Ordering::Relaxed);
    eprintln!("can-bridge: stats {}", serde_json::to_string(bridge.stats())?);
    match result {
        Ok(()) => {
            eprintln!("can-bridge: stopped, tracks commanded to zero");
            Ok(ExitCode::SUCCESS)
        }
        Err(error) => {
            eprintln!("can-bridge: error: {error}");
            Ok(ExitCode::from(EXIT_BUS_FAILED))
        }
    }
}

fn monitor(
    iface: String,
    config_path: Option<PathBuf>,
    protocol: Protocol,
    count: Option<u64>,
    seconds: Option<f64>,
) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let config = config_path.map(|path| Config::load(&path)).transpose()?;
    let protocol = config.as_ref().map_or(protocol.into(), |c| c.protocol);
    let stop = stop_flag()?;
    let bus = CanBus::open(&iface)?;
    let mut monitor = Monitor::new(protocol, config.as_ref().map(|c| (c.bus(), c.heartbeat_timeout())));
    let started = Instant::now();
    let deadline = seconds.map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let mut out = std::io::stdout().lock();
    // A closed pipe (`| head`) ends the monitor quietly.
    let print = |out: &mut std::io::StdoutLock, line: &str| match writeln!(out, "{line}") {
        Err(error) if error.kind() == std::io::ErrorKind::BrokenPipe => Ok(false),
        other => other.map(|()| true),
    };
    print(&mut out, &format!("monitoring {iface} as {}", protocol.name()))?;
    while !stop.load(Ordering::Relaxed)
        && count.is_none_or(|n| monitor.frames < n)
        && deadline.is_none_or(|at| Instant::now() < at)
    {
        if let Some(received) = bus.recv(Duration::from_millis(50))?
            && !print(&mut out, &monitor.frame_line(&received, Instant::now()))?
        {
            return Ok(ExitCode::SUCCESS);
        }
        for line in monitor.heartbeat_lines(Instant::now()) {
            if !print(&mut out, &line)? {
                return Ok(ExitCode::SUCCESS);
            }
        }
        out.flush()?;
    }
    print(&mut out, &monitor.summary())?;
    Ok(ExitCode::SUCCESS)
}

fn bench(iface: String, rate_hz: f64, seconds: f64, write_report: bool) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let result = run_bench(&iface, rate_hz, Duration::from_secs_f64(seconds))?;
    println!(
        "bench {}: {} commands at {:.0} Hz target, {:.1} Hz seen, {} drops; latency us mean {:.0} p50 {:.0} p99 {:.0} max {:.0}",
        result.interface,
        result.commands_sent,
        result.target_rate_hz,
        result.achieved_rate_hz,
        result.drops,
        result.latency_us_mean,
        result.latency_us_p50,
        result.latency_us_p99,
        result.latency_us_max
    );
    if write_report {
        let path = reports::update("can-bridge", "bench", serde_json::to_value(&result)?)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run { config, udp, clear_faults } => run_bridge(config, udp, clear_faults),
        Command::Monitor { iface, config, protocol, count, seconds } => monitor(iface, config, protocol, count, seconds),
        Command::Bench { iface, rate_hz, seconds, report } => bench(iface, rate_hz, seconds, report),
    };
    result.unwrap_or_else(|error| {
        eprintln!("can-bridge: error: {error}");
        ExitCode::FAILURE
    })
}
