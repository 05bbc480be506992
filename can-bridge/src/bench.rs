//! Sustained command rate and command-to-frame latency, seen by an independent socket on the bus.
//!
//! Commands travel the whole path: postcard datagram -> the bridge's UDP socket -> bridge loop ->
//! native command frame on the interface -> a second raw CAN socket (the peer). Each command
//! carries a unique value, so every frame seen is matched to the command that caused it.

use crate::bridge::{Bridge, run, spawn_bus_reader};
use crate::bus::{CanBus, Received};
use crate::command::{UdpCommandSender, spawn_udp_listener};
use crate::config::{Config, DriveSafety, ProtocolKind, SideConfig};
use crate::native::{self, CommandMode, RAD_S_PER_LSB};
use policy_core::TrackCommand;
use serde::Serialize;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Distinct right-track values per left-track step of the command encoding.
const KEYS_PER_LEFT_STEP: u32 = 4000;
/// The peer keeps listening this long after the last command.
const DRAIN: Duration = Duration::from_millis(300);

#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    pub interface: String,
    pub target_rate_hz: f64,
    pub duration_s: f64,
    pub commands_sent: u64,
    /// Commands whose frame the peer saw.
    pub commands_seen: u64,
    pub drops: u64,
    /// Commands seen per second of sending.
    pub achieved_rate_hz: f64,
    pub latency_us_mean: f64,
    pub latency_us_p50: f64,
    pub latency_us_p99: f64,
    pub latency_us_max: f64,
}

/// The command with sequence number `n` (unique for n < 16 million within +-4 rad/s).
fn command_for(n: u32) -> TrackCommand {
    let right_counts = n % KEYS_PER_LEFT_STEP;
    let left_counts = n / KEYS_PER_LEFT_STEP;
    TrackCommand::new(right_counts as f32 * RAD_S_PER_LSB, left_counts as f32 * RAD_S_PER_LSB)
}

fn sequence_of(right_rad_s: f32, left_rad_s: f32) -> u32 {
    let counts = |value: f32| (value / RAD_S_PER_LSB).round() as u32;
    counts(left_rad_s) * KEYS_PER_LEFT_STEP + counts(right_rad_s)
}

fn bench_config(interface: &str) -> Config {
    let side = SideConfig { node_id: 0, gear_ratio: 1.0, sign: 1 };
    Config {
        interface: interface.to_string(),
        protocol: ProtocolKind::Native,
        max_abs_rad_s: native::MAX_ABS_RAD_S,
        command_period_ms: 10,
        watchdog_timeout_ms: 100,
        heartbeat_timeout_ms: 60_000,
        udp_listen: Some("127.0.0.1:0".to_string()),
        cia402_velocity_units_per_rev_s: crate::config::CIA402_RPM_UNITS_PER_REV_S,
        bridge_heartbeat_ms: DriveSafety::DEFAULT.bridge_heartbeat_ms,
        drive_timeout_ms: DriveSafety::DEFAULT.drive_timeout_ms,
        bridge_node_id: DriveSafety::DEFAULT.bridge_node_id,
        right: side,
        left: side,
    }
}

fn percentile(sorted: &[f64], fraction: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let index = ((sorted.len() - 1) as f64 * fraction).round() as usize;
    sorted[index]
}

pub fn run_bench(interface: &str, rate_hz: f64, duration: Duration) -> Result<BenchResult, Box<dyn std::error::Error>> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(format!("rate {rate_hz} Hz must be a positive number").into());
    }
    let config = bench_config(interface);
    let bus = Arc::new(CanBus::open(interface)?);
    let peer = CanBus::open(interface)?;
    let stop = Arc::new(AtomicBool::new(false));
    let (inputs, receiver) = std::sync::mpsc::channel();
    let address = spawn_udp_listener(config.udp_listen.as_deref().unwrap_or("127.0.0.1:0"), inputs.clone(), |_| {})
        .map_err(|e| e.to_string())?;
    let reader = spawn_bus_reader(bus.clone(), inputs, stop.clone());
    let bridge_stop = stop.clone();
    let bridge_thread = std::thread::spawn(move || {
        let mut bridge = Bridge::new(config, bus);
        run(&mut bridge, &receiver, &bridge_stop, |_| {}).map_err(|e| e.to_string())
    });
    let peer_stop = stop.clone();
    let peer_thread = std::thread::spawn(move || -> Result<HashMap<u32, Instant>, String> {
        let mut first_seen = HashMap::new();
        while !peer_stop.load(Ordering::Relaxed) {
            let Some(Received::Data(frame)) = peer.recv(Duration::from_millis(20)).map_err(|e| e.to_string())? else {
                continue;
            };
            if let Ok(native::Message::Command { right_rad_s, left_rad_s, mode: CommandMode::Run, .. }) =
                native::Message::decode(&frame)
            {
                first_seen.entry(sequence_of(right_rad_s, left_rad_s)).or_insert_with(Instant::now);
            }
        }
        Ok(first_seen)
    });

    let sender = UdpCommandSender::connect(address)?;
    // Let the bridge and the peer settle before timing.
    std::thread::sleep(Duration::from_millis(100));
    let count = (rate_hz * duration.as_secs_f64()).round() as u32;
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut sent_at = Vec::with_capacity(count as usize);
    let started = Instant::now();
    for n in 0..count {
        let due = started + period * n;
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        sent_at.push(Instant::now());
        sender.send(&command_for(n))?;
    }
    let sending_time = started.elapsed();
    std::thread::sleep(DRAIN);
    stop.store(true, Ordering::Relaxed);
    let first_seen = peer_thread.join().map_err(|_| "peer thread panicked")??;
    bridge_thread.join().map_err(|_| "bridge thread panicked")??;
    let _ = reader.join();

    let mut latencies_us: Vec<f64> = (0..count)
        .filter_map(|n| first_seen.get(&n).map(|seen| seen.duration_since(sent_at[n as usize]).as_secs_f64() * 1e6))
        .collect();
    latencies_us.sort_by(f64::total_cmp);
    let seen = latencies_us.len() as u64;
    Ok(BenchResult {
        interface: interface.to_string(),
        target_rate_hz: rate_hz,
        duration_s: sending_time.as_secs_f64(),
        commands_sent: count.into(),
        commands_seen: seen,
        drops: u64::from(count) - seen,
        achieved_rate_hz: seen as f64 / sending_time.as_secs_f64(),
        latency_us_mean: latencies_us.iter().sum::<f64>() / seen.max(1) as f64,
        latency_us_p50: percentile(&latencies_us, 0.5),
        latency_us_p99: percentile(&latencies_us, 0.99),
        latency_us_max: latencies_us.last().copied().unwrap_or(f64::NAN),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_values_identify_their_sequence_number() {
        for n in [0, 1, 3999, 4000, 4001, 123_456] {
            let command = command_for(n);
            let frame = native::Message::Command {
                right_rad_s: command.right_rad_s,
                left_rad_s: command.left_rad_s,
                mode: CommandMode::Run,
                counter: 0,
            }
            .encode();
            let native::Message::Command { right_rad_s, left_rad_s, .. } = native::Message::decode(&frame).unwrap() else {
                panic!("not a command")
            };
            assert_eq!(sequence_of(right_rad_s, left_rad_s), n);
        }
    }
}
