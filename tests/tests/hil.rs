//! Host-in-the-loop end to end: the simulator against the policy (in process or the firmware in
//! QEMU), can-bridge, a CAN interface and simulated drives. Tests that need `vcan0` or firmware
//! images are ignored by default; scripts/ci/60-hil.sh runs them all in one vcan VM boot.
//! Every chain's outcome and latencies go to `<repo>/target/reports/hil.json`.

use std::path::{Path, PathBuf};

use clap::Parser;
use firmware_host::fixtures::{TEST_NETWORK_SEED, WeightsOrigin, select_weights, test_network_file};
use firmware_host::board::Board;
use firmware_host::qemu::{QemuPty, image_path};
use host_trainer::env::{Env, Segment, Start};
use host_trainer::episodes::{EpisodeOutcome, run_episode};
use hil::{HilArgs, HilReport, run_hil};
use host_trainer::scenario::Scenario;
use host_trainer::trained::PolicyFile;
use policy_core::weights::weights_id;
use policy_core::{Precision, TRACK_SPEED_RAD_S};
use serde_json::{Value, json};

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
/// 40-step episodes for the hil-versus-eval comparisons (the VM emulates the host's CPU slowly).
const SHORT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/short.toml");
/// Seeds whose lockstep episodes must equal eval's.
const SEEDS: [u64; 2] = [1, 2];
/// The stop test stops the runner before this step: well into the approach.
const STOP_AT_STEP: u32 = 10;
/// The acceptance limit: tracks commanded to zero within this long after commands stop.
const STOP_LIMIT_MS: f32 = 200.0;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    hil: HilArgs,
}

/// The `hil` binary with these flags, parsed by its own argument parser.
fn hil(flags: &[&str]) -> HilReport {
    let cli = Cli::try_parse_from(std::iter::once("hil").chain(flags.iter().copied())).expect("hil flags");
    run_hil(&cli.hil).unwrap_or_else(|e| panic!("hil {flags:?}: {e}"))
}

/// The weights the firmware images embed (the shipped policy, else firmware-host's generated
/// test network), written to a file hil and eval can load.
fn image_weights(precision: Precision) -> (PathBuf, WeightsOrigin) {
    let weights = select_weights(Path::new(REPO), precision).expect("firmware weights");
    let path = std::env::temp_dir().join(format!("hil-weights-{}-{}.postcard", precision.name(), std::process::id()));
    std::fs::write(&path, &weights.bytes).expect("write weights");
    (path, weights.origin)
}

/// eval's episode in the scenario `report` ran (SHORT, or the default).
fn eval_episode(policy: &Path, scenario: Option<&str>, segment: Segment, seed: u64) -> EpisodeOutcome {
    let scenario = scenario.map_or_else(Scenario::default, |path| Scenario::from_file(Path::new(path)).expect("scenario"));
    let mut env = Env::new(scenario).expect("scenario");
    let mut controller = PolicyFile::load(policy).expect("policy").controller();
    run_episode(&mut env, &mut controller, segment, seed, Start::Segment(segment))
}

/// Asserts hil's outcome is eval's, bit for bit down to the return.
fn assert_same_as_eval(report: &HilReport, policy: &Path, scenario: Option<&str>) {
    let o = &report.outcome;
    let e = eval_episode(policy, scenario, o.segment, o.seed);
    assert_eq!(
        (o.end, o.went_over, o.steps, o.episode_return.to_bits()),
        (Some(e.end), e.went_over, e.steps, e.episode_return.to_bits()),
        "{} {} seed {}: hil {o:?} vs eval {e:?}",
        chain(report),
        o.segment,
        o.seed
    );
}

fn chain(report: &HilReport) -> String {
    format!("{:?}/{}/{}", report.runner, report.bus.as_deref().unwrap_or("none"), report.protocol.unwrap_or("-"))
}

/// Sets `section` of hil.json.
fn record(section: &str, value: Value) {
    reports::update("hil", section, value).unwrap();
}

fn summary(report: &HilReport) -> Value {
    json!({
        "outcome": report.outcome,
        "latencies": report.latencies,
        "command_fidelity": report.command_fidelity,
        "frames": report.frames.as_ref().map(|f| json!({
            "bridge_frames_sent": f.bridge.frames_sent,
            "commands_decoded_by_drives": f.commands_decoded_by_drives,
            "dropped_to_drives": f.dropped_to_drives,
            "dropped_feedback": f.dropped_feedback,
            "feedback_frames": f.bridge.feedback_frames,
            "watchdog_stops": f.bridge.watchdog_stops,
            "malformed_frames": f.bridge.malformed_frames,
        })),
        "stop": report.stop,
        "realtime": report.realtime,
        "wall_s": report.wall_s,
    })
}

#[test]
fn lockstep_without_bus_matches_eval() {
    let (policy, _) = image_weights(Precision::F32);
    let policy_arg = policy.to_str().unwrap();
    let mut runs = Vec::new();
    for seed in SEEDS {
        let seed = seed.to_string();
        let report = hil(&["--policy", policy_arg, "--scenario", SHORT, "--segment", "D2", "--seed", &seed]);
        assert_same_as_eval(&report, &policy, Some(SHORT));
        runs.push(summary(&report));
    }
    record("host_no_bus", Value::Array(runs));
}

#[test]
fn faults_without_a_bus_are_refused() {
    let (policy, _) = image_weights(Precision::F32);
    let cli = Cli::try_parse_from(["hil", "--policy", policy.to_str().unwrap(), "--drop-fraction", "0.1"]).unwrap();
    let error = run_hil(&cli.hil).expect_err("a fault without a bus must be refused").to_string();
    assert!(error.contains("drop-fraction") && error.contains("--bus"), "{error}");
    let cli = Cli::try_parse_from(["hil", "--policy", policy.to_str().unwrap(), "--bus", "vcan0", "--drop-fraction", "1.5"]).unwrap();
    let error = run_hil(&cli.hil).expect_err("a fraction above 1 must be refused").to_string();
    assert!(error.contains("1.5"), "{error}");
}

#[test]
#[ignore = "needs vcan0: scripts/ci/60-hil.sh"]
fn lockstep_host_runner_over_vcan_matches_eval_for_every_protocol() {
    let (policy, _) = image_weights(Precision::F32);
    let policy_arg = policy.to_str().unwrap();
    let mut figures = serde_json::Map::new();
    for protocol in ["native", "odrive", "cia402"] {
        // Native is the reference chain: every seed; the others one seed each.
        let seeds: &[u64] = if protocol == "native" { &SEEDS } else { &SEEDS[..1] };
        let mut runs = Vec::new();
        for &seed in seeds {
            let seed = seed.to_string();
            let report = hil(&["--policy", policy_arg, "--scenario", SHORT, "--bus", "vcan0", "--protocol", protocol, "--segment", "D3", "--seed", &seed]);
            let fidelity = report.command_fidelity;
            eprintln!("{protocol} seed {seed}: {fidelity:?}");
            let mut run = summary(&report);
            if fidelity.inexact == 0 {
                assert_same_as_eval(&report, &policy, Some(SHORT));
            } else {
                // CiA 402 carries whole rpm at the motor: 2 rad/s x 20 / 2 pi x 60 = 381.97 rpm
                // goes out as 382, so the drives run 1.5e-4 rad/s fast. Recorded, not asserted.
                let (o, e) = (&report.outcome, eval_episode(&policy, Some(SHORT), Segment::D3, report.outcome.seed));
                run["same_end_as_eval"] = json!(o.end == Some(e.end) && o.went_over == e.went_over);
                run["eval_steps"] = json!(e.steps);
            }
            let frames = report.frames.as_ref().expect("frames over vcan");
            assert!(frames.commands_decoded_by_drives >= u64::from(fidelity.commands), "{protocol}: {frames:?}");
            assert_eq!(frames.bridge.malformed_frames, 0, "{protocol}: {frames:?}");
            runs.push(run);
        }
        figures.insert(protocol.into(), Value::Array(runs));
    }
    // The native protocol carries rad/s x 1000 as i16: the action table's speeds are exact.
    let native = &figures["native"][0]["command_fidelity"];
    assert_eq!(native["inexact"], 0, "{native}");
    record("host_vcan_lockstep", Value::Object(figures));
}

#[test]
#[ignore = "needs vcan0 and firmware images: scripts/ci/60-hil.sh"]
fn lockstep_firmware_runner_over_vcan_matches_eval() {
    let mut figures = serde_json::Map::new();
    for precision in [Precision::Int8, Precision::F32] {
        let (policy, origin) = image_weights(precision);
        let policy_arg = policy.to_str().unwrap();
        let seeds: &[u64] = if precision == Precision::Int8 { &SEEDS[..2] } else { &SEEDS[..1] };
        let mut runs = Vec::new();
        for &seed in seeds {
            let seed = seed.to_string();
            let report = hil(&["--policy", policy_arg, "--scenario", SHORT, "--runner", "firmware", "--bus", "vcan0", "--segment", "D3", "--seed", &seed]);
            assert_eq!(report.command_fidelity.inexact, 0);
            assert_same_as_eval(&report, &policy, Some(SHORT));
            runs.push(summary(&report));
        }
        figures.insert(precision.name().into(), json!({ "weights": origin.to_string(), "runs": runs }));
    }
    record("firmware_vcan_lockstep", Value::Object(figures));
}

#[test]
#[ignore = "needs vcan0 and firmware images built with the shipped policy: scripts/ci/60-hil.sh"]
fn full_d3_episode_through_firmware_can_and_drives_reaches_the_goal() {
    let shipped = Path::new(REPO).join(Precision::Int8.shipped_policy_path());
    assert!(shipped.exists(), "the full D3 chain needs the shipped policy {}", shipped.display());
    // A seed the policy solves in simulation: the chain must solve it too.
    let seed = (0..20u64)
        .find(|&seed| eval_episode(&shipped, None, Segment::D3, seed).reached_goal())
        .expect("the shipped policy reaches the goal in none of 20 D3 episodes");
    let seed = seed.to_string();
    let report = hil(&["--policy", shipped.to_str().unwrap(), "--runner", "firmware", "--bus", "vcan0", "--segment", "D3", "--seed", &seed]);
    assert!(report.outcome.reached, "{:?}", report.outcome);
    assert_same_as_eval(&report, &shipped, None);
    record("full_d3_chain", summary(&report));
}

#[test]
#[ignore = "needs vcan0 and firmware images: scripts/ci/60-hil.sh"]
fn killing_the_policy_runner_stops_the_tracks_within_200_ms() {
    let (policy, _) = image_weights(Precision::Int8);
    let at = STOP_AT_STEP.to_string();
    let mut figures = serde_json::Map::new();
    for protocol in ["native", "cia402"] {
        let report = hil(&[
            "--policy", policy.to_str().unwrap(), "--runner", "firmware", "--bus", "vcan0", "--protocol", protocol,
            "--segment", "D3", "--seed", "1", "--stop-policy-at-step", &at,
        ]);
        let stop = report.stop.expect("stop report");
        let frames = report.frames.as_ref().unwrap();
        assert_eq!(report.outcome.end, None, "the episode should outlive the runner: {:?}", report.outcome);
        assert!(frames.bridge.watchdog_stops >= 1, "{protocol}: {frames:?}");
        let zero_after = stop.drives_commanded_zero_after_ms.expect("drives never commanded to zero");
        assert!(zero_after <= STOP_LIMIT_MS, "{protocol}: drives commanded zero {zero_after} ms after the last command");
        // From the zero command on, the simulated sprockets decay with the motor's lag.
        let tau_s = Scenario::default().robot.motor_time_constant_s;
        let bound_rad_s = TRACK_SPEED_RAD_S * (-(STOP_LIMIT_MS - zero_after) / 1e3 / tau_s).exp();
        let at_200_ms = stop.sprocket_rad_s_at_200_ms.expect("the episode ran past 200 ms after the stop");
        assert!(at_200_ms <= bound_rad_s * 1.05, "{protocol}: sprockets at {at_200_ms} rad/s 200 ms after the last command (bound {bound_rad_s})");
        figures.insert(protocol.into(), summary(&report));
    }
    record("policy_killed", Value::Object(figures));
}

#[test]
#[ignore = "needs vcan0: scripts/ci/60-hil.sh"]
fn dropped_and_delayed_frames_are_counted_and_the_episode_still_ends() {
    let (policy, _) = image_weights(Precision::F32);
    let report = hil(&["--policy", policy.to_str().unwrap(), "--scenario", SHORT, "--bus", "vcan0", "--segment", "D3", "--seed", "1", "--drop-fraction", "0.3", "--delay-ms", "8"]);
    let frames = report.frames.as_ref().unwrap();
    assert!(frames.dropped_to_drives > 0 && frames.dropped_feedback > 0, "{frames:?}");
    assert!(report.outcome.end.is_some(), "{:?}", report.outcome);
    record("faults_drop_0.3_delay_8ms", summary(&report));
}

#[test]
#[ignore = "needs vcan0: scripts/ci/60-hil.sh"]
fn realtime_host_runner_over_vcan_reports_latencies() {
    let (policy, _) = image_weights(Precision::F32);
    let report = hil(&["--policy", policy.to_str().unwrap(), "--scenario", SHORT, "--bus", "vcan0", "--mode", "realtime", "--segment", "D3", "--seed", "1"]);
    assert!(report.outcome.end.is_some(), "{:?}", report.outcome);
    let latencies = report.latencies;
    assert!(latencies.policy.is_some() && latencies.can_command_to_drive.is_some() && latencies.feedback.is_some(), "{latencies:?}");
    record("host_vcan_realtime", summary(&report));
}

/// The serial runner on a real tty: the int8 link image in QEMU with its UART on a pseudo-terminal,
/// opened by path like a flashed board's /dev/ttyACM0.
fn board_on_a_pty() -> QemuPty {
    let image = image_path(Board::Stm32f405, Precision::Int8, "link");
    QemuPty::start(&image).unwrap_or_else(|e| panic!("QEMU on a pty: {e}"))
}

#[test]
#[ignore = "needs firmware images: scripts/ci/60-hil.sh"]
fn lockstep_serial_runner_on_a_pseudo_terminal_matches_eval() {
    let (policy, origin) = image_weights(Precision::Int8);
    let board = board_on_a_pty();
    let port = board.port.to_str().unwrap();
    let mut runs = Vec::new();
    for seed in SEEDS {
        let seed = seed.to_string();
        let report = hil(&["--policy", policy.to_str().unwrap(), "--scenario", SHORT, "--runner", "serial", "--port", port, "--segment", "D3", "--seed", &seed]);
        assert_same_as_eval(&report, &policy, Some(SHORT));
        let reported = report.board.as_ref().expect("the serial runner reports its board");
        let file = std::fs::read(&policy).unwrap();
        assert_eq!(reported.weights_id, format!("{:#010x}", weights_id(&file)));
        assert_eq!(reported.port.as_deref(), Some(port));
        runs.push(json!({"board": reported, "summary": summary(&report)}));
    }
    record("serial_pty_lockstep", json!({ "weights": origin.to_string(), "runs": runs }));
}

/// A board with other weights than --policy is refused before any step, and told how to flash.
#[test]
#[ignore = "needs firmware images: scripts/ci/60-hil.sh"]
fn a_board_running_other_weights_is_refused_with_the_flash_command() {
    let board = board_on_a_pty();
    let other = std::env::temp_dir().join(format!("hil-other-weights-{}.postcard", std::process::id()));
    std::fs::write(&other, test_network_file(Precision::Int8, TEST_NETWORK_SEED + 1).unwrap()).unwrap();
    let cli = Cli::try_parse_from(["hil", "--policy", other.to_str().unwrap(), "--runner", "serial", "--port", board.port.to_str().unwrap()]).unwrap();
    let message = run_hil(&cli.hil).err().expect("a board with other weights must be refused").to_string();
    let (image_policy, _) = image_weights(Precision::Int8);
    let board_weights = format!("{:#010x}", weights_id(&std::fs::read(&image_policy).unwrap()));
    for part in [board_weights.as_str(), other.to_str().unwrap(), "CRAWLER_WEIGHTS=", "--features stm32f405,int8 --bin link"] {
        assert!(message.contains(part), "{part:?} not in: {message}");
    }
    record("serial_refusal", json!({ "message": message }));
}
