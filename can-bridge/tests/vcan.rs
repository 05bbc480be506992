//! Tests on a real virtual CAN interface with independent peers (candump, cantools, python-canopen,
//! a python-can ODrive). They need `vcan0` (or $CAN_BRIDGE_TEST_IFACE) and root for `ip link`,
//! so they are ignored in a plain `cargo test`; run them with
//! `scripts/vcan/run-with-vcan.sh <this test binary> --include-ignored --test-threads=1`
//! (scripts/ci/40-can.sh does). Figures go to target/reports/can-bridge.json.

mod common;
use common::is_fault_reset;

use can_bridge::bridge::{Bridge, Event, Input, run, spawn_bus_reader};
use can_bridge::bus::{CanBus, Received};
use can_bridge::cia402::Cia402Master;
use can_bridge::config::Config;
use can_bridge::native::{self, CommandMode};
use can_bridge::{ACTION_TABLE, Drives, Frames, ProtocolKind, RawFrame, Side, TrackCommand, cia402, odrive};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const CRATE_DIR: &str = env!("CARGO_MANIFEST_DIR");
/// Peers start slowly in an emulated VM (python imports over 9p take 60-90 s under TCG): how
/// long to wait for their "ready".
const PEER_START_TIMEOUT: Duration = Duration::from_secs(240);
/// Sent until candump shows it is capturing; no protocol here uses it.
const CANDUMP_MARKER_ID: u16 = 0x7AB;
static BUS_LOCK: Mutex<()> = Mutex::new(());
/// The timing of the tests with python drives: python under QEMU's emulation handles a frame
/// tens of milliseconds late and falls behind 200 PDOs a second, so the tests command every
/// 50 ms, with 200 ms heartbeats and a 400 ms drive timeout: the same ratio of 2 heartbeats as
/// the defaults (a real drive's firmware reacts within a millisecond). A python drive's own
/// heartbeat may come late too: the bridge waits 2 s before it calls it lost.
const PYTHON_PEER_SAFETY: [(&str, &str); 4] = [
    ("command_period_ms = 10", "command_period_ms = 50"),
    ("bridge_heartbeat_ms = 100", "bridge_heartbeat_ms = 200"),
    ("drive_timeout_ms = 250", "drive_timeout_ms = 400"),
    ("heartbeat_timeout_ms = 500", "heartbeat_timeout_ms = 2000"),
];
/// How long a python drive may take to show what the bridge sent (it falls behind under emulation).
const PEER_REACTION_TIMEOUT: Duration = Duration::from_secs(20);

fn iface() -> String {
    std::env::var("CAN_BRIDGE_TEST_IFACE").unwrap_or_else(|_| "vcan0".to_string())
}

fn lock_bus() -> std::sync::MutexGuard<'static, ()> {
    BUS_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn scratch_dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("can-bridge-vcan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// An example config with the test interface, no UDP socket and the given replacements.
fn config_file(protocol: &str, replacements: &[(&str, &str)]) -> (PathBuf, Config) {
    let mut text = std::fs::read_to_string(format!("{CRATE_DIR}/config/{protocol}.toml")).unwrap();
    text = text.replace("interface = \"vcan0\"", &format!("interface = \"{}\"", iface()));
    text = text.lines().filter(|line| !line.starts_with("udp_listen")).collect::<Vec<_>>().join("\n");
    for (from, to) in replacements {
        assert!(text.contains(from), "{from} not in {protocol}.toml");
        text = text.replace(from, to);
    }
    let path = scratch_dir().join(format!("{protocol}-{}.toml", replacements.len()));
    std::fs::write(&path, text).unwrap();
    let config = Config::load(&path).unwrap();
    (path, config)
}

/// An example config for python drives: the replacements and [`PYTHON_PEER_SAFETY`].
fn python_peer_config(protocol: &str, replacements: &[(&str, &str)]) -> (PathBuf, Config) {
    config_file(protocol, &[replacements, &PYTHON_PEER_SAFETY].concat())
}

/// The drives' node ids, right then left.
fn node_ids(config: &Config) -> [u8; 2] {
    [config.right.node_id, config.left.node_id]
}

/// `--iface` and `--nodes` (right, left) for a python drive peer.
fn peer_args(config: &Config) -> Vec<String> {
    let [right, left] = node_ids(config);
    vec!["--iface".into(), iface(), "--nodes".into(), right.to_string(), left.to_string()]
}

fn signal(child: &Child, signal: i32) {
    // SAFETY: kill(2) on a child we own.
    unsafe { libc::kill(child.id() as i32, signal) };
}

fn wait_with_timeout(child: &mut Child, timeout: Duration) -> ExitStatus {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("process {} did not exit within {timeout:?}", child.id());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// `can-bridge run` with stdin piped and stderr kept in a file.
struct BridgeProcess {
    child: Child,
    stderr_path: PathBuf,
}

impl BridgeProcess {
    fn start(config: &Path, flags: &[&str]) -> BridgeProcess {
        let stderr_path = config.with_extension(format!("{}.stderr", flags.len()));
        let child = Command::new(env!("CARGO_BIN_EXE_can-bridge"))
            .args(["run", "--config"])
            .arg(config)
            .args(flags)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&stderr_path).unwrap())
            .spawn()
            .unwrap();
        let bridge = BridgeProcess { child, stderr_path };
        // Loading a binary over the VM's 9p share can take a second or more.
        let deadline = Instant::now() + Duration::from_secs(60);
        while !bridge.stderr().contains(" on ") {
            assert!(Instant::now() < deadline, "bridge did not start: {}", bridge.stderr());
            std::thread::sleep(Duration::from_millis(20));
        }
        bridge
    }

    fn send(&mut self, line: &str) {
        let stdin = self.child.stdin.as_mut().unwrap();
        writeln!(stdin, "{line}").unwrap();
        stdin.flush().unwrap();
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap()
    }

    /// Signals the bridge, waits for it, returns its status and the stats it printed.
    fn stop(mut self, signal_number: i32) -> (ExitStatus, String, Value) {
        signal(&self.child, signal_number);
        let status = wait_with_timeout(&mut self.child, Duration::from_secs(20));
        let stderr = self.stderr();
        (status, stderr.clone(), stats_of(&stderr))
    }
}

/// A failing test must not leave its processes on the bus for the next one.
impl Drop for BridgeProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn stats_of(stderr: &str) -> Value {
    let line = stderr.lines().find_map(|line| line.strip_prefix("can-bridge: stats ")).expect("no stats line");
    serde_json::from_str(line).unwrap()
}

/// candump -L capturing the interface into a log file.
struct Candump {
    child: Child,
    log: PathBuf,
}

impl Candump {
    fn start(name: &str) -> Candump {
        let log = scratch_dir().join(format!("{name}.candump.log"));
        let child = Command::new("candump")
            .args(["-L", &iface()])
            .stdout(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("candump (can-utils) is needed");
        // Capturing once a marker frame shows up in the log (startup is slow in an emulated VM).
        let marker = RawFrame::standard(CANDUMP_MARKER_ID, &[]);
        let injector = CanBus::open(&iface()).unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        while std::fs::metadata(&log).map_or(0, |m| m.len()) == 0 {
            assert!(Instant::now() < deadline, "candump captured nothing");
            injector.send(&marker).unwrap();
            std::thread::sleep(Duration::from_millis(50));
        }
        Candump { child, log }
    }

    /// Stops the capture; returns (timestamp [s], frame) in bus order.
    fn stop(mut self) -> (PathBuf, Vec<(f64, RawFrame)>) {
        std::thread::sleep(Duration::from_millis(200));
        signal(&self.child, libc::SIGINT);
        wait_with_timeout(&mut self.child, Duration::from_secs(10));
        let text = std::fs::read_to_string(&self.log).unwrap();
        let frames = text
            .lines()
            .filter_map(|line| {
                let mut parts = line.split_whitespace();
                let stamp: f64 = parts.next()?.trim_matches(|c| c == '(' || c == ')').parse().ok()?;
                let (id, data) = parts.nth(1)?.split_once('#')?;
                let bytes: Vec<u8> =
                    (0..data.len() / 2).map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).unwrap()).collect();
                let frame = if id.len() > 3 {
                    RawFrame::with_id(can_bridge::frame::extended_id(u32::from_str_radix(id, 16).ok()?), &bytes)
                } else {
                    RawFrame::standard(u16::from_str_radix(id, 16).ok()?, &bytes)
                };
                Some((stamp, frame))
            })
            .collect();
        (self.log, frames)
    }
}

/// A python peer printing JSON lines; waits for its {"event": "ready"}.
struct Peer {
    child: Child,
    lines: Arc<Mutex<Vec<Value>>>,
}

impl Peer {
    fn start(script: &str, args: &[String]) -> Peer {
        let mut child = Command::new("python3")
            .arg(format!("{CRATE_DIR}/peers/{script}"))
            .args(args)
            // The test ends it; its own time limit only guards against a test that forgets to.
            .args(["--seconds", "900"])
            .stdout(Stdio::piped())
            .spawn()
            .expect("python3 is needed");
        let stdout = child.stdout.take().unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Ok(value) = serde_json::from_str::<Value>(&line) {
                    sink.lock().unwrap().push(value);
                }
            }
        });
        let peer = Peer { child, lines };
        let deadline = Instant::now() + PEER_START_TIMEOUT;
        while !peer.events().iter().any(|e| e["event"] == "ready") {
            assert!(Instant::now() < deadline, "{script} did not get ready");
            std::thread::sleep(Duration::from_millis(50));
        }
        peer
    }

    fn events(&self) -> Vec<Value> {
        self.lines.lock().unwrap().clone()
    }

    /// Waits until an event from index `since` on, for each of `nodes`, satisfies `seen`.
    fn wait_for_each_node(&self, what: &str, since: usize, nodes: &[u8], seen: impl Fn(&Value) -> bool) {
        self.wait_until(what, |events| {
            let recent = &events[since.min(events.len())..];
            nodes.iter().all(|&node| recent.iter().any(|e| e["node"] == node && seen(e)))
        });
    }

    /// Waits until each node's latest `event` (the peers report a value when it changes)
    /// satisfies `want`.
    fn wait_until_each_node_reports(&self, what: &str, nodes: &[u8], event: &str, want: impl Fn(&Value) -> bool) {
        self.wait_until(what, |events| {
            nodes.iter().all(|&node| events.iter().rev().find(|e| e["node"] == node && e["event"] == event).is_some_and(&want))
        });
    }

    fn wait_until(&self, what: &str, done: impl Fn(&[Value]) -> bool) {
        wait_for(what, || if done(&self.events()) { Ok(()) } else { Err(self.last_events()) });
    }

    fn last_events(&self) -> String {
        let events = self.events();
        format!("the peer's last events: {:?}", &events[events.len().saturating_sub(20)..])
    }

    fn stop(mut self) -> Vec<Value> {
        signal(&self.child, libc::SIGTERM);
        let status = wait_with_timeout(&mut self.child, Duration::from_secs(30));
        assert!(status.success(), "peer exited with {status}");
        std::thread::sleep(Duration::from_millis(100));
        self.events()
    }
}

fn native_commands(frames: &[(f64, RawFrame)]) -> Vec<(f64, f32, f32, CommandMode, u8)> {
    frames
        .iter()
        .filter(|(_, frame)| frame.standard_id() == Some(native::COMMAND_ID))
        .map(|(t, frame)| match native::Message::decode(frame).expect("bridge sent an undecodable frame") {
            native::Message::Command { right_rad_s, left_rad_s, mode, counter } => (*t, right_rad_s, left_rad_s, mode, counter),
            other => panic!("not a command: {other:?}"),
        })
        .collect()
}

fn near(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance
}

#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn native_frames_match_the_commands_in_candump_and_cantools() {
    let _bus = lock_bus();
    let (path, config) = config_file("native", &[("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 2000")]);
    let candump = Candump::start("native");
    let mut bridge = BridgeProcess::start(&path, &[]);
    std::thread::sleep(Duration::from_millis(300));
    let mut expected: Vec<TrackCommand> = ACTION_TABLE.to_vec();
    let lines: Vec<String> = (0..9).map(|a| a.to_string()).chain(["10 -10".to_string(), "-0.123 3.5".to_string()]).collect();
    expected.push(TrackCommand::new(4.0, -4.0));
    expected.push(TrackCommand::new(-0.123, 3.5));
    for line in &lines {
        bridge.send(line);
        std::thread::sleep(Duration::from_millis(60));
    }
    bridge.send("9"); // rejected with a clear message, nothing sent
    std::thread::sleep(Duration::from_millis(60));
    let (status, stderr, stats) = bridge.stop(libc::SIGINT);
    let (log, frames) = candump.stop();
    assert!(status.success(), "bridge exited {status}: {stderr}");
    assert!(stderr.contains("action must be 0-8"), "{stderr}");
    assert_eq!(stats["clamped_commands"], 1);

    let commands = native_commands(&frames);
    assert!(commands.len() > 20, "too few command frames: {}", commands.len());
    for pair in commands.windows(2) {
        assert_eq!(pair[1].4, pair[0].4.wrapping_add(1), "rolling counter skipped");
    }
    assert!(commands[0].3 == CommandMode::Idle && commands[0].1 == 0.0, "starts idle at zero");
    // The distinct run commands on the bus, in order, are exactly the commands (clamped, left sign -1).
    let mut seen: Vec<(f32, f32)> = commands.iter().filter(|c| c.3 == CommandMode::Run).map(|c| (c.1, c.2)).collect();
    seen.dedup();
    let want: Vec<(f32, f32)> = expected
        .iter()
        .map(|c| (config.right.signed(c.right_rad_s), config.left.signed(c.left_rad_s)))
        .collect();
    assert_eq!(seen.len(), want.len(), "seen {seen:?}");
    for (got, want) in seen.iter().zip(&want) {
        assert!(near(got.0.into(), want.0.into(), 5e-4) && near(got.1.into(), want.1.into(), 5e-4), "{got:?} vs {want:?}");
    }
    let tail = &commands[commands.len() - can_bridge::bridge::SHUTDOWN_STOP_FRAMES as usize..];
    assert!(tail.iter().all(|c| c.3 == CommandMode::ShutdownStop && c.1 == 0.0 && c.2 == 0.0), "shutdown zeros: {tail:?}");

    // cantools with the project's DBC decodes the same values; the peer checks the CRC itself.
    let output = Command::new("python3")
        .arg(format!("{CRATE_DIR}/peers/dbc_decode.py"))
        .arg(format!("{CRATE_DIR}/dbc/crawler.dbc"))
        .arg(&log)
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let decoded: Vec<Value> =
        String::from_utf8(output.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let decoded_commands: Vec<&Value> = decoded.iter().filter(|d| d["id"] == 0x100).collect();
    assert_eq!(decoded_commands.len(), commands.len());
    for (ours, theirs) in commands.iter().zip(&decoded_commands) {
        assert_eq!(theirs["crc_ok"], true, "{theirs}");
        let signals = &theirs["signals"];
        assert!(near(signals["RightSprocketVel"].as_f64().unwrap(), ours.1.into(), 1e-6), "{theirs}");
        assert!(near(signals["LeftSprocketVel"].as_f64().unwrap(), ours.2.into(), 1e-6), "{theirs}");
        assert_eq!(signals["Mode"].as_u64().unwrap(), ours.3 as u64);
        assert_eq!(signals["Counter"].as_u64().unwrap(), u64::from(ours.4));
    }
    reports::update("can-bridge", 
        "native",
        json!({"frames_checked_candump": commands.len(), "frames_checked_cantools": decoded_commands.len(), "commands_checked": want.len(), "clamped_commands": 1}),
    )
    .unwrap();
}

#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn watchdog_stops_the_tracks_on_the_bus_after_the_timeout() {
    let _bus = lock_bus();
    let (path, config) = config_file("native", &[]);
    let candump = Candump::start("watchdog");
    let mut bridge = BridgeProcess::start(&path, &[]);
    std::thread::sleep(Duration::from_millis(300));
    bridge.send("1.5 1.5");
    std::thread::sleep(Duration::from_millis(600));
    let (status, stderr, stats) = bridge.stop(libc::SIGTERM);
    let (_, frames) = candump.stop();
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("watchdog: no fresh command"), "{stderr}");
    assert_eq!(stats["watchdog_stops"], 1);
    let commands = native_commands(&frames);
    let fresh = commands.iter().find(|c| c.3 == CommandMode::Run).expect("no run frame");
    let stop = commands.iter().find(|c| c.3 == CommandMode::WatchdogStop).expect("no watchdog stop frame");
    let stop_ms = (stop.0 - fresh.0) * 1000.0;
    let timeout_ms = config.watchdog_timeout_ms as f64;
    // The watchdog counts from the command's arrival; the bus sees the first run frame a little
    // after that (seen 4 ms late once in the emulated VM), so the stop may seem early by up to a
    // command period, and late by a period plus scheduling slack.
    let period_ms = config.command_period_ms as f64;
    assert!(stop_ms >= timeout_ms - period_ms && stop_ms <= timeout_ms + period_ms + 100.0, "stop after {stop_ms} ms");
    let after: Vec<_> = commands.iter().filter(|c| c.0 >= stop.0).collect();
    assert!(after.iter().all(|c| c.1 == 0.0 && c.2 == 0.0 && c.3 != CommandMode::Run));
    reports::update("can-bridge", "watchdog", json!({"timeout_ms": timeout_ms, "stop_after_ms_on_bus": stop_ms, "frames_checked": commands.len()})).unwrap();
}

#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn odrive_peer_is_put_in_closed_loop_and_follows_and_its_heartbeat_is_watched() {
    let _bus = lock_bus();
    let (path, config) = python_peer_config("odrive", &[("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 3000")]);
    let nodes = node_ids(&config);
    let candump = Candump::start("odrive");
    let peer = Peer::start("odrive_peer.py", &peer_args(&config));
    let mut bridge = BridgeProcess::start(&path, &[]);
    wait_for("drives reported enabled", || bridge_said(&bridge, &["left drive state: Enabled", "right drive state: Enabled"]));
    let commands = [ACTION_TABLE[0], ACTION_TABLE[3], TrackCommand::new(4.0, -4.0)];
    for (line, command) in ["0", "3", "10 -10"].into_iter().zip(commands) {
        bridge.send(line);
        peer.wait_until_each_node_reports(&format!("both axes following {line}"), &nodes, "input_vel", |e| {
            let side = if e["node"] == nodes[0] { Side::Right } else { Side::Left };
            let want = f64::from(config.bus().side(side).motor_rev_s(side.of(command)));
            e["state"] == odrive::AXIS_STATE_CLOSED_LOOP_CONTROL && e["value"].as_f64().is_some_and(|v| near(v, want, 1e-4))
        });
    }
    let events = peer.stop();
    // Heartbeats stop with the peer: the bridge must say so.
    wait_for("the heartbeat loss report", || bridge_said(&bridge, &["heartbeat lost: right drive (node 3)"]));
    let (status, stderr, stats) = bridge.stop(libc::SIGTERM);
    let (_, frames) = candump.stop();
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("heartbeat lost: left drive (node 4)"), "{stderr}");
    assert!(stats["feedback_frames"].as_u64().unwrap() > 10);

    for node in nodes {
        let of_node = |kind: &'static str| events.iter().filter(move |e| e["event"] == kind && e["node"] == node);
        assert!(of_node("axis_state").any(|e| e["value"] == odrive::AXIS_STATE_CLOSED_LOOP_CONTROL), "node {node}: {events:?}");
        assert!(of_node("controller_mode").any(|e| e["control_mode"] == 2 && e["input_mode"] == 1));
        let velocities: Vec<f64> = of_node("input_vel").filter(|e| e["state"] == 8).map(|e| e["value"].as_f64().unwrap()).collect();
        let side = if node == nodes[0] { Side::Right } else { Side::Left };
        for command in commands {
            let sprocket = side.of(command);
            let want = f64::from(config.bus().side(side).motor_rev_s(sprocket));
            assert!(velocities.iter().any(|v| near(*v, want, 1e-4)), "node {node}: {want} rev/s not in {velocities:?}");
        }
    }
    // Shutdown: the last Set_Input_Vel of each node on the bus is zero.
    for node in nodes {
        let last = frames
            .iter()
            .rev()
            .find_map(|(_, f)| match odrive::Message::decode(f) {
                Ok(odrive::Message::SetInputVel { node_id, vel_rev_s, .. }) if node_id == node => Some(vel_rev_s),
                _ => None,
            });
        assert_eq!(last, Some(0.0), "node {node}");
    }
    reports::update("can-bridge", "odrive", json!({"frames_checked": frames.len(), "peer_events": events.len()})).unwrap();
}

#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn canopen_cia402_drive_is_started_enabled_follows_and_quick_stops() {
    let _bus = lock_bus();
    let (path, config) = python_peer_config("cia402", &[("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 1000")]);
    let bus = config.bus();
    let nodes = node_ids(&config);
    let peer = Peer::start("cia402_drive.py", &peer_args(&config));
    let mut bridge = BridgeProcess::start(&path, &[]);
    let enabled = |e: &Value| e["event"] == "controlword" && e["state"] == "OPERATION ENABLED";
    peer.wait_for_each_node("both drives enabled", 0, &nodes, enabled);
    let commands = [TrackCommand::new(1.0, 1.0), TrackCommand::new(2.0, -1.0)];
    for (line, command) in ["1 1", "2 -1"].into_iter().zip(commands) {
        bridge.send(line);
        peer.wait_until_each_node_reports(&format!("both drives following {line}"), &nodes, "velocity", |e| {
            let side = if e["node"] == nodes[0] { Side::Right } else { Side::Left };
            let want = i64::from(Cia402Master::drive_units(&bus, side, side.of(command)));
            e["state"] == "OPERATION ENABLED" && e["value"] == want
        });
    }
    // Then silence: the bridge's watchdog quick-stops both drives.
    wait_for("the bridge's watchdog", || bridge_said(&bridge, &["watchdog: no fresh command"]));
    let quick_stopped = |e: &Value| e["event"] == "controlword" && e["state"] == "QUICK STOP ACTIVE";
    peer.wait_for_each_node("both drives quick-stopped", 0, &nodes, quick_stopped);
    let (status, stderr, stats) = bridge.stop(libc::SIGINT);
    let events = peer.stop();
    assert!(status.success(), "{stderr}");
    assert!(stats["watchdog_stops"].as_u64().unwrap() >= 1);
    for (index, node) in nodes.into_iter().enumerate() {
        let side = Side::BOTH[index];
        let of_node: Vec<&Value> = events.iter().filter(|e| e["node"] == node).collect();
        assert!(of_node.iter().any(|e| e["event"] == "nmt" && e["state"] == "OPERATIONAL"), "node {node}: {of_node:?}");
        assert!(of_node.iter().any(|e| e["event"] == "mode_of_operation" && e["value"] == 3));
        let mut controlwords: Vec<u64> =
            of_node.iter().filter(|e| e["event"] == "controlword").map(|e| e["value"].as_u64().unwrap()).collect();
        controlwords.dedup();
        let enable_at = controlwords.windows(3).position(|w| w == [0x06, 0x07, 0x0F]);
        assert!(enable_at.is_some(), "node {node}: controlwords {controlwords:?}");
        assert!(controlwords.contains(&0x02), "node {node}: no quick stop in {controlwords:?}");
        let velocities: Vec<i64> = of_node
            .iter()
            .filter(|e| e["event"] == "velocity" && e["state"] == "OPERATION ENABLED")
            .map(|e| e["value"].as_i64().unwrap())
            .collect();
        for command in commands {
            let sprocket = side.of(command);
            let want = i64::from(Cia402Master::drive_units(&bus, side, sprocket));
            assert!(velocities.contains(&want), "node {node}: {want} not in {velocities:?}");
        }
        let last_velocity = of_node.iter().rev().find(|e| e["event"] == "velocity").unwrap();
        assert_eq!(last_velocity["value"], 0, "node {node} not stopped");
    }
    reports::update("can-bridge", "cia402", json!({"peer_events": events.len(), "nodes": nodes, "velocities_checked": commands.len() * 2})).unwrap();
}

#[test]
#[ignore = "needs vcan and root: scripts/vcan/run-with-vcan.sh"]
fn bus_going_down_ends_the_bridge_with_a_clear_error_after_backoff() {
    let _bus = lock_bus();
    let (path, _) = config_file("native", &[]);
    let mut bridge = BridgeProcess::start(&path, &[]);
    std::thread::sleep(Duration::from_millis(300));
    bridge.send("1 1");
    std::thread::sleep(Duration::from_millis(50));
    let down_at = Instant::now();
    let ip = |state: &str| Command::new("ip").args(["link", "set", &iface(), state]).status().unwrap();
    assert!(ip("down").success());
    let status = wait_with_timeout(&mut bridge.child, Duration::from_secs(10));
    let exit_after = down_at.elapsed();
    assert!(ip("up").success());
    let stderr = bridge.stderr();
    assert_eq!(status.code(), Some(3), "{status:?} after {exit_after:?}; stderr:\n{stderr}");
    assert!(stderr.contains("interface is down (ENETDOWN)") && stderr.contains("gave up after 8 attempts"), "{stderr}");
    let policy = can_bridge::bus::RetryPolicy::default();
    // Not a busy spin: it waited out the backoff before giving up.
    assert!(exit_after >= policy.delays().sum::<Duration>(), "gave up after {exit_after:?}");
    reports::update("can-bridge", "bus_down", json!({"exit_after_ms": exit_after.as_secs_f64() * 1e3, "exit_code": 3})).unwrap();
}

#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn garbage_frames_are_counted_and_ignored_while_commands_flow() {
    let _bus = lock_bus();
    let (path, _) = config_file("native", &[("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 5000")]);
    let candump = Candump::start("garbage");
    let mut bridge = BridgeProcess::start(&path, &[]);
    std::thread::sleep(Duration::from_millis(300));
    bridge.send("1 1");
    let injector = CanBus::open(&iface()).unwrap();
    let good = native::Message::Feedback {
        side: Side::Right,
        sprocket_rad_s: 1.0,
        current_a: 0.5,
        state: native::NativeDriveState::Running,
        fault_code: 0,
        counter: 0,
    }
    .encode();
    let mut bad_checksum = good.data().to_vec();
    bad_checksum[7] ^= 0xFF;
    let malformed = [
        RawFrame::standard(native::FEEDBACK_RIGHT_ID, &good.data()[..5]),
        RawFrame::standard(native::FEEDBACK_LEFT_ID, &bad_checksum),
        RawFrame::standard(native::FEEDBACK_RIGHT_ID, &[]),
    ];
    let unknown = [
        RawFrame::standard(0x555, &[1, 2, 3]),
        RawFrame::standard(0x7FF, &[0; 8]),
        RawFrame::with_id(can_bridge::frame::extended_id(0x1234_5678), &[9; 8]),
    ];
    for frame in malformed.iter().chain(&unknown) {
        injector.send(frame).unwrap();
    }
    injector.send(&good).unwrap();
    let random_frames = 200;
    // Extended (29-bit) random ids: a random standard id would hit the bridge's own command id
    // 0x100 about once in ten runs and be mistaken for a frame the bridge sent.
    let cangen = Command::new("cangen")
        .args([iface().as_str(), "-n", &random_frames.to_string(), "-g", "1", "-e", "-I", "r", "-L", "r", "-D", "r"])
        .status()
        .expect("cangen (can-utils) is needed");
    assert!(cangen.success());
    std::thread::sleep(Duration::from_millis(200));
    bridge.send("0.5 0.5");
    std::thread::sleep(Duration::from_millis(200));
    let (status, stderr, stats) = bridge.stop(libc::SIGINT);
    let (_, frames) = candump.stop();
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("checksum"), "{stderr}");
    let counted = ["malformed_frames", "unknown_frames", "feedback_frames"].map(|k| stats[k].as_u64().unwrap());
    // Every frame from the bus was looked at and classified (our good feedback frame counts as
    // feedback). A random frame passing as a valid native command would not be counted: with a
    // CRC-8 and a 2-bit mode out of 8 bits that is a chance of about 1e-8 per run.
    let sent = (malformed.len() + unknown.len() + 1 + random_frames) as u64;
    assert!(counted[0] >= malformed.len() as u64 && counted[2] >= 1, "{stats}");
    assert_eq!(counted.iter().sum::<u64>(), sent, "{stats}");
    // Commands kept flowing: the second command reached the bus after the garbage.
    let commands = native_commands(&frames);
    assert!(commands.iter().any(|c| c.3 == CommandMode::Run && near(c.1.into(), 0.5, 1e-3)));
    reports::update("can-bridge", "garbage", json!({"frames_injected": sent, "malformed": counted[0], "unknown": counted[1]})).unwrap();
}

/// The library API a host-in-the-loop simulator uses: Bridge on one socket, Drives on another.
#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn library_bridge_drives_simulated_drives_for_every_protocol() {
    let _bus = lock_bus();
    let mut figures = serde_json::Map::new();
    for protocol in ProtocolKind::ALL {
        let (_, config) = config_file(protocol.name(), &[("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 5000")]);
        let bus = config.bus();
        let stop = Arc::new(AtomicBool::new(false));
        // Drive side: its own socket, decoding what the bridge sends and answering.
        let drive_bus = CanBus::open(&config.interface).unwrap();
        let drive_stop = stop.clone();
        let command = TrackCommand::new(1.25, -0.75);
        let drive_thread = std::thread::spawn(move || {
            let mut drives = Drives::new(&bus);
            let mut followed = false;
            let mut frames_decoded = 0u64;
            let mut last_feedback = Instant::now();
            while !drive_stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Some(Received::Data(frame)) = drive_bus.recv(Duration::from_millis(5)).unwrap() {
                    let mut replies = Frames::new();
                    if drives.receive(&frame, &mut replies).unwrap_or(false) {
                        frames_decoded += 1;
                    }
                    replies.iter().for_each(|reply| drive_bus.send(reply).unwrap());
                }
                if last_feedback.elapsed() >= Duration::from_millis(20) {
                    last_feedback = Instant::now();
                    let setpoint = drives.setpoint();
                    followed |= (setpoint.right_rad_s - command.right_rad_s).abs() < 0.01
                        && (setpoint.left_rad_s - command.left_rad_s).abs() < 0.01;
                    drives.feedback(setpoint, 0.02).iter().for_each(|frame| drive_bus.send(frame).unwrap());
                }
            }
            (drives.setpoint(), frames_decoded, followed)
        });
        let (inputs, receiver) = std::sync::mpsc::channel();
        let bridge_bus = Arc::new(CanBus::open(&config.interface).unwrap());
        spawn_bus_reader(bridge_bus.clone(), inputs.clone(), stop.clone());
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(1500));
            inputs.send(Input::Command(command)).unwrap();
        });
        let bridge_stop = Arc::new(AtomicBool::new(false));
        let stopper = bridge_stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(3000));
            stopper.store(true, std::sync::atomic::Ordering::Relaxed);
        });
        let mut bridge = Bridge::new(config.clone(), bridge_bus);
        let mut events = Vec::new();
        run(&mut bridge, &receiver, &bridge_stop, |event| events.push(event.clone())).unwrap();
        sender.join().unwrap();
        // The drives' thread may still be reading the shutdown frames (slow in an emulated VM).
        std::thread::sleep(Duration::from_millis(500));
        assert!(bridge.master().drives_ready(), "{protocol:?}: drives not ready; events {events:?}");
        assert!(!events.iter().any(|e| matches!(e, Event::BadFrame(_))), "{events:?}");
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let (final_setpoint, frames_decoded, followed) = drive_thread.join().unwrap();
        assert!(followed, "{protocol:?}: the simulated drives never followed {command:?}");
        // After shutdown the simulated drives stand still.
        assert_eq!(final_setpoint, TrackCommand::STOP, "{protocol:?}");
        assert!(bridge.stats().feedback_frames > 10, "{protocol:?}: {:?}", bridge.stats());
        assert!(frames_decoded > 100, "{protocol:?}: {frames_decoded}");
        figures.insert(protocol.name().to_string(), json!({"frames_decoded_by_drives": frames_decoded, "feedback_frames": bridge.stats().feedback_frames}));
    }
    reports::update("can-bridge", "drives_api", Value::Object(figures)).unwrap();
}

/// Ids of the frames the bridge sends in `protocol` (what keeps a drive's watchdog fed).
fn sent_by_bridge(protocol: ProtocolKind, config: &Config, frame: &RawFrame) -> bool {
    let Some(id) = frame.standard_id() else { return false };
    let drive_nodes = [config.right.node_id, config.left.node_id];
    match protocol {
        ProtocolKind::Native => id == native::COMMAND_ID,
        ProtocolKind::Odrive => {
            drive_nodes.contains(&((id >> 5) as u8))
                && [odrive::CMD_ESTOP, odrive::CMD_SET_AXIS_STATE, odrive::CMD_SET_CONTROLLER_MODE, odrive::CMD_SET_INPUT_VEL, odrive::CMD_CLEAR_ERRORS]
                    .contains(&((id & 0x1F) as u8))
        }
        ProtocolKind::Cia402 => {
            let node = (id & 0x7F) as u8;
            id == cia402::NMT_ID
                || (id & !0x7F == cia402::HEARTBEAT_BASE && node == config.bridge_node_id)
                || ([cia402::RPDO1_BASE, cia402::SDO_REQUEST_BASE].contains(&(id & !0x7F)) && drive_nodes.contains(&node))
        }
    }
}

/// The drive on `frame`'s node, if the frame reports it standing still after stopping itself.
fn stopped_by_itself(protocol: ProtocolKind, frame: &RawFrame) -> Option<u8> {
    match protocol {
        ProtocolKind::Native => match native::Message::decode(frame) {
            Ok(native::Message::Feedback { side, state: native::NativeDriveState::TimedOut, sprocket_rad_s, .. }) if sprocket_rad_s == 0.0 => {
                Some(side.index() as u8)
            }
            _ => None,
        },
        ProtocolKind::Odrive => match odrive::Message::decode(frame) {
            Ok(odrive::Message::Heartbeat { node_id, axis_error, axis_state, .. })
                if axis_error & odrive::AXIS_ERROR_WATCHDOG_TIMER_EXPIRED != 0 && u32::from(axis_state) == odrive::AXIS_STATE_IDLE =>
            {
                Some(node_id)
            }
            _ => None,
        },
        ProtocolKind::Cia402 => match cia402::Message::decode(frame) {
            Ok(cia402::Message::Tpdo1 { node_id, statusword, velocity_actual: 0 })
                if cia402::PowerState::from_statusword(statusword) == Some(cia402::PowerState::QuickStopActive) =>
            {
                Some(node_id)
            }
            _ => None,
        },
    }
}

/// The project's simulated drives on their own socket (the native protocol's drive side),
/// reporting every 20 ms with the real elapsed time, so their drive timeout runs on the wall clock.
struct SimulatedDrives {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
    setpoint: Arc<Mutex<TrackCommand>>,
}

impl SimulatedDrives {
    fn start(config: &Config) -> SimulatedDrives {
        let stop = Arc::new(AtomicBool::new(false));
        let setpoint = Arc::new(Mutex::new(TrackCommand::STOP));
        let (bus, drive_bus) = (config.bus(), CanBus::open(&config.interface).unwrap());
        let (thread_stop, thread_setpoint) = (stop.clone(), setpoint.clone());
        let thread = std::thread::spawn(move || {
            let mut drives = Drives::new(&bus);
            let mut last_feedback = Instant::now();
            while !thread_stop.load(std::sync::atomic::Ordering::Relaxed) {
                if let Some(Received::Data(frame)) = drive_bus.recv(Duration::from_millis(2)).unwrap() {
                    let mut replies = Frames::new();
                    let _ = drives.receive(&frame, &mut replies);
                    replies.iter().for_each(|reply| drive_bus.send(reply).unwrap());
                }
                let elapsed = last_feedback.elapsed();
                if elapsed >= Duration::from_millis(20) {
                    last_feedback = Instant::now();
                    let now = drives.setpoint();
                    *thread_setpoint.lock().unwrap() = now;
                    drives.feedback(now, elapsed.as_secs_f32()).iter().for_each(|frame| drive_bus.send(frame).unwrap());
                }
            }
        });
        SimulatedDrives { stop, thread, setpoint }
    }

    fn following(&self) -> bool {
        *self.setpoint.lock().unwrap() != TrackCommand::STOP
    }

    fn stop(self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap();
    }
}

/// Each protocol's independent drive: the python-canopen drive, the python-can ODrive (watchdog
/// enabled with the config's drive timeout), or the project's simulated native drives.
enum DrivePeer {
    Python(Peer),
    Simulated(SimulatedDrives),
}

/// A python drive's report that it follows a non-zero command.
fn python_drive_moving(protocol: ProtocolKind, e: &Value) -> bool {
    match protocol {
        ProtocolKind::Odrive => e["event"] == "input_vel" && e["state"] == odrive::AXIS_STATE_CLOSED_LOOP_CONTROL && e["value"] != 0.0,
        _ => e["event"] == "velocity" && e["state"] == "OPERATION ENABLED" && e["value"] != 0,
    }
}

/// A python drive's report that it stopped because the bridge went silent.
fn python_drive_stopped_by_itself(protocol: ProtocolKind, e: &Value) -> bool {
    match protocol {
        ProtocolKind::Odrive => e["event"] == "watchdog_expired",
        _ => e["event"] == "heartbeat_lost",
    }
}

impl DrivePeer {
    fn start(protocol: ProtocolKind, config: &Config) -> DrivePeer {
        match protocol {
            ProtocolKind::Native => DrivePeer::Simulated(SimulatedDrives::start(config)),
            ProtocolKind::Odrive => {
                let watchdog = ["--watchdog-timeout-ms".to_string(), config.drive_timeout_ms.to_string()];
                DrivePeer::Python(Peer::start("odrive_peer.py", &[peer_args(config), watchdog.to_vec()].concat()))
            }
            ProtocolKind::Cia402 => DrivePeer::Python(Peer::start("cia402_drive.py", &peer_args(config))),
        }
    }

    /// Waits until both drives follow a non-zero command.
    fn wait_following(&self, protocol: ProtocolKind, config: &Config) {
        self.wait_until(&format!("{protocol:?} drives to follow"), config, true, |e| python_drive_moving(protocol, e));
    }

    /// Waits until both drives stopped by themselves.
    fn wait_stopped_by_themselves(&self, protocol: ProtocolKind, config: &Config) {
        let stopped = |e: &Value| python_drive_stopped_by_itself(protocol, e);
        self.wait_until(&format!("{protocol:?} drives to stop by themselves"), config, false, stopped);
    }

    /// Waits until the simulated drives' `following` is `following`, or each python drive reported `seen`.
    fn wait_until(&self, what: &str, config: &Config, following: bool, seen: impl Fn(&Value) -> bool) {
        match self {
            DrivePeer::Simulated(drives) => wait_for(what, || {
                if drives.following() == following { Ok(()) } else { Err(format!("the simulated drives' following: {}", !following)) }
            }),
            DrivePeer::Python(peer) => peer.wait_for_each_node(what, 0, &node_ids(config), seen),
        }
    }

    fn stop(self) -> Vec<Value> {
        match self {
            DrivePeer::Simulated(drives) => {
                drives.stop();
                Vec::new()
            }
            DrivePeer::Python(peer) => peer.stop(),
        }
    }
}

/// Polls `seen` for up to `PEER_REACTION_TIMEOUT`; on a timeout the panic shows what it last saw.
fn wait_for(what: &str, mut seen: impl FnMut() -> Result<(), String>) {
    let deadline = Instant::now() + PEER_REACTION_TIMEOUT;
    while let Err(last_seen) = seen() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}; {last_seen}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `Ok` once the bridge's stderr holds every one of `lines`.
fn bridge_said(bridge: &BridgeProcess, lines: &[&str]) -> Result<(), String> {
    let stderr = bridge.stderr();
    if lines.iter().all(|line| stderr.contains(line)) {
        return Ok(());
    }
    let mut tail: Vec<&str> = stderr.lines().rev().take(20).collect();
    tail.reverse();
    Err(format!("the bridge's last lines:\n{}", tail.join("\n")))
}


/// On each protocol, with one independent drive peer (python starts slowly in the VM):
/// 1. kill -9 of the bridge while both tracks run: no stop frame ever comes, and each drive stops
///    by itself within 3 of the bridge's heartbeat periods (measured on the bus, by candump);
/// 2. a new bridge (`--clear-faults`: the operator restarts it knowing the drives timed out) runs
///    them again; then a drive faults: the bridge reports it and stops the other side too, never
///    resets the fault by itself, and runs again only after `clear-faults` and a fresh command.
#[test]
#[ignore = "needs vcan: scripts/vcan/run-with-vcan.sh"]
fn drives_stop_when_the_bridge_dies_and_a_fault_waits_for_the_operator() {
    let _bus = lock_bus();
    let (mut stop_figures, mut fault_figures) = (serde_json::Map::new(), serde_json::Map::new());
    for protocol in ProtocolKind::ALL {
        let (path, config) = python_peer_config(protocol.name(), &[("watchdog_timeout_ms = 100", "watchdog_timeout_ms = 60000")]);
        let candump = Candump::start(&format!("dies-{}", protocol.name()));
        let drives = DrivePeer::start(protocol, &config);
        let mut bridge = BridgeProcess::start(&path, &[]);
        bridge.send("1.5 1.5");
        drives.wait_following(protocol, &config);
        std::thread::sleep(Duration::from_millis(300));
        signal(&bridge.child, libc::SIGKILL);
        wait_with_timeout(&mut bridge.child, Duration::from_secs(10));
        drives.wait_stopped_by_themselves(protocol, &config);
        // The stop reports reach candump.
        std::thread::sleep(Duration::from_millis(300));
        let marker = CanBus::open(&iface()).unwrap();
        marker.send(&RawFrame::standard(CANDUMP_MARKER_ID, &[1])).unwrap();
        if let DrivePeer::Python(peer) = &drives {
            fault_figures.insert(protocol.name().into(), fault_waits_for_the_operator(protocol, &config, &path, peer, &marker));
        }
        let events = drives.stop();
        let (_, frames) = candump.stop();
        let killed_phase = frames.iter().position(|(_, f)| f.standard_id() == Some(CANDUMP_MARKER_ID) && f.data() == [1]).expect("marker 1");
        stop_figures.insert(protocol.name().into(), stop_after_bridge_death(protocol, &config, &frames[..killed_phase], &events));
        if protocol != ProtocolKind::Native {
            let cleared_at = frames.iter().position(|(_, f)| f.standard_id() == Some(CANDUMP_MARKER_ID) && f.data() == [2]).expect("marker 2");
            let faulted_at = frames.iter().position(|(_, f)| faulted(protocol, f)).expect("no fault on the bus");
            let resets_before = frames[faulted_at..cleared_at].iter().filter(|(_, f)| is_fault_reset(protocol, f)).count();
            let resets_after = frames[cleared_at..].iter().filter(|(_, f)| is_fault_reset(protocol, f)).count();
            assert!(faulted_at < cleared_at, "{protocol:?}: the fault came after the clear");
            assert_eq!(resets_before, 0, "{protocol:?}: fault resets sent before the operator asked");
            assert!(resets_after >= 1, "{protocol:?}: no fault reset after clear-faults");
            let figures = fault_figures.get_mut(protocol.name()).and_then(Value::as_object_mut).unwrap();
            figures.insert("automatic_fault_resets".into(), json!(resets_before));
            figures.insert("resets_after_clear".into(), json!(resets_after));
        }
    }
    reports::update("can-bridge", "drive_stop_after_bridge_killed", Value::Object(stop_figures)).unwrap();
    reports::update("can-bridge", "drive_faults", Value::Object(fault_figures)).unwrap();
}

/// The time from the bridge's last frame to the later of the two drives' reports that it stands still.
fn stop_after_bridge_death(protocol: ProtocolKind, config: &Config, frames: &[(f64, RawFrame)], events: &[Value]) -> Value {
    let last_bridge_s = frames.iter().filter(|(_, f)| sent_by_bridge(protocol, config, f)).map(|(t, _)| *t).fold(f64::NAN, f64::max);
    let mut stopped_at: Vec<(u8, f64)> = Vec::new();
    for (t, frame) in frames.iter().filter(|(t, _)| *t >= last_bridge_s) {
        if let Some(drive) = stopped_by_itself(protocol, frame).filter(|d| !stopped_at.iter().any(|(seen, _)| seen == d)) {
            stopped_at.push((drive, (t - last_bridge_s) * 1e3));
        }
    }
    assert_eq!(stopped_at.len(), 2, "{protocol:?}: drives that stopped by themselves {stopped_at:?}; peer {events:?}");
    let stop_after_ms = stopped_at.iter().map(|(_, ms)| *ms).fold(0.0, f64::max);
    let heartbeat_ms = f64::from(config.bridge_heartbeat_ms);
    let timeout_ms = f64::from(config.drive_timeout_ms);
    // It counts from the last frame that fed it: a command (every period) or a heartbeat.
    let fed_every_ms = if protocol == ProtocolKind::Cia402 { heartbeat_ms } else { config.command_period_ms as f64 };
    assert!(stop_after_ms >= timeout_ms - fed_every_ms - 1.0, "{protocol:?}: stopped {stop_after_ms} ms after the bridge, before its timeout");
    assert!(stop_after_ms <= 3.0 * heartbeat_ms, "{protocol:?}: stopped {stop_after_ms} ms after the bridge (3 heartbeat periods: {})", 3.0 * heartbeat_ms);
    eprintln!("{protocol:?}: drives stopped {stop_after_ms:.1} ms after the bridge's last frame");
    json!({"bridge_heartbeat_ms": heartbeat_ms, "drive_timeout_ms": timeout_ms, "stop_after_bridge_death_ms": stop_after_ms, "heartbeat_periods": stop_after_ms / heartbeat_ms})
}

/// Phase 2 on a python peer whose drives stopped by themselves: a new bridge, a fault, the clear.
fn fault_waits_for_the_operator(protocol: ProtocolKind, config: &Config, path: &Path, peer: &Peer, marker: &CanBus) -> Value {
    let mut bridge = BridgeProcess::start(path, &["--clear-faults"]);
    let nodes = node_ids(config);
    let restarted_at = peer.events().len();
    // --clear-faults acts on faults reported before the first command: wait until it has.
    let enabled = Side::BOTH.map(|side| format!("{} drive state: Enabled", side.name()));
    wait_for("the restarted bridge to enable both drives", || {
        bridge_said(&bridge, &enabled.each_ref().map(String::as_str)).map_err(|bridge| format!("{bridge}\n{}", peer.last_events()))
    });
    bridge.send("1.5 1.5");
    let moving = |e: &Value| python_drive_moving(protocol, e);
    peer.wait_for_each_node(&format!("{protocol:?} drives to follow a restarted bridge"), restarted_at, &nodes, moving);
    signal(&peer.child, libc::SIGUSR1);
    wait_for("the fault report", || bridge_said(&bridge, &["right drive fault"]));
    let other = config.left.node_id;
    let other_stopped = |e: &Value| match protocol {
        ProtocolKind::Odrive => e["event"] == "estop",
        _ => e["event"] == "controlword" && e["state"] == "QUICK STOP ACTIVE",
    };
    peer.wait_for_each_node(&format!("{protocol:?}: the healthy drive stopped"), restarted_at, &[other], other_stopped);
    // Commands while faulted change nothing; the fault holds for as long as nobody clears it.
    for _ in 0..3 {
        bridge.send("1.5 1.5");
        std::thread::sleep(Duration::from_millis(300));
    }
    marker.send(&RawFrame::standard(CANDUMP_MARKER_ID, &[2])).unwrap();
    let cleared_at = peer.events().len();
    bridge.send("clear-faults");
    std::thread::sleep(Duration::from_millis(300));
    bridge.send("1 1");
    peer.wait_for_each_node(&format!("{protocol:?} drives to follow after the clear"), cleared_at, &nodes, moving);
    let (status, stderr, stats) = bridge.stop(libc::SIGTERM);
    assert!(status.success(), "{stderr}");
    assert!(stderr.contains("faults cleared on the operator's request"), "{stderr}");
    // One fault, and two clears: --clear-faults of the drives' timeout error (ODrive) or none
    // (CiA 402 quick stop is no fault), and the operator's.
    assert_eq!(stats["drive_faults"].as_u64(), Some(1), "{stats}");
    json!({"drive_faults": 1, "fault_clears": stats["fault_clears"]})
}

/// A drive's own report of a fault on the bus (ODrive axis error, CiA 402 emergency).
fn faulted(protocol: ProtocolKind, frame: &RawFrame) -> bool {
    match protocol {
        ProtocolKind::Odrive => {
            matches!(odrive::Message::decode(frame), Ok(odrive::Message::Heartbeat { axis_error, .. }) if axis_error & odrive::AXIS_ERROR_MOTOR_FAILED != 0)
        }
        _ => matches!(cia402::Message::decode(frame), Ok(cia402::Message::Emergency { error_code: cia402::EMCY_OVER_CURRENT, .. })),
    }
}

