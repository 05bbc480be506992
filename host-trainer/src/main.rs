//! host-trainer command line: one module per subcommand, this file only dispatches.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use host_trainer::{bench, estimation, eval, feasibility, golden, quantise, replay, robustness, train};

/// mimalloc keeps freed memory for reuse per thread. On this machine, alternating runs: `bench`'s
/// batch-64 update 0.70-0.71 ms against 0.80-0.91 ms with glibc's malloc (three each); a
/// 500-episode training run 0.98x the wall time (0.96-1.01, three pairs), peak memory 397 MiB
/// against 222 MiB.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Debug, Parser)]
#[command(name = "host-trainer", about = "Crawler-over-sphere simulation: training, evaluation, robustness, replay, feasibility, quantisation, golden files, benchmarks (host-in-the-loop: the hil binary)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a policy over many seeded starts per segment and report goal and went-over rates.
    Eval(eval::EvalArgs),
    /// Measure the robot's state estimate against the simulator's state, per component, on the nominal and randomised worlds.
    Estimation(estimation::EstimationArgs),
    /// Run a policy on each single-parameter extreme of a randomised scenario's ranges.
    Robustness(robustness::RobustnessArgs),
    /// Run one episode per listed segment: trajectory CSV, pictures and a 3D page.
    Replay(replay::ReplayArgs),
    /// Search action sequences for one that goes over the sphere: is this world climbable at all? (The scenario's nominal world: ranges are not drawn.)
    Feasibility(feasibility::FeasibilityArgs),
    /// Measure the simulation's speed on 1 and 2 threads (and beside MuJoCo on the same scene: --peer mujoco).
    Bench(bench::BenchArgs),
    /// Train a DQN policy (one network over D1-D5, or one per segment).
    Train(train::TrainArgs),
    /// Write the int8 file of an f32 policy, calibrated on states it visits in simulation.
    Quantise(quantise::QuantiseArgs),
    /// Record simulated episodes of a policy as a golden file for the firmware self-test.
    Golden(golden::GoldenArgs),
}

/// The exit status when the reader of our output went away (`host-trainer eval | head`): that of
/// a Unix tool ended by SIGPIPE, so a pipeline with `pipefail` still sees the command was cut short.
const OUTPUT_CLOSED_EXIT: u8 = 128 + libc::SIGPIPE as u8;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Rust ignores SIGPIPE, so println! to a closed pipe panics. Unwinding from that panic runs
    // every destructor (a firmware runner's QEMU is killed) and ends the process quietly here;
    // SIGPIPE stays ignored so a write to a dead QEMU's socket is an error, not a silent death.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !output_reader_gone() {
            default_hook(info);
        }
    }));
    let result = std::panic::catch_unwind(|| run(cli.command)).unwrap_or_else(|panic| {
        if output_reader_gone() {
            std::process::exit(OUTPUT_CLOSED_EXIT.into());
        }
        std::panic::resume_unwind(panic)
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<(), Box<dyn std::error::Error>> {
    match command {
        Command::Eval(args) => eval::run(&args).map_err(Into::into),
        Command::Robustness(args) => robustness::run(&args),
        Command::Estimation(args) => estimation::run(&args).map_err(Into::into),
        Command::Replay(args) => replay::run(&args).map_err(Into::into),
        Command::Feasibility(args) => feasibility::run(&args),
        Command::Bench(args) => bench::run(&args).map_err(Into::into),
        Command::Train(args) => train::run(&args).map_err(Into::into),
        Command::Golden(args) => golden::run(&args),
        Command::Quantise(args) => quantise::run(&args),
    }
}

/// Whether the reader of our stdout or stderr pipe has gone: poll reports POLLERR on a pipe's
/// write end once its read end is closed (never on a terminal or a file).
fn output_reader_gone() -> bool {
    let mut outputs = [libc::STDOUT_FILENO, libc::STDERR_FILENO].map(|fd| libc::pollfd { fd, events: 0, revents: 0 });
    // SAFETY: `outputs` is a valid pollfd array for the duration of the call; timeout 0 never blocks.
    let ready = unsafe { libc::poll(outputs.as_mut_ptr(), outputs.len() as libc::nfds_t, 0) };
    ready > 0 && outputs.iter().any(|output| output.revents & libc::POLLERR != 0)
}
