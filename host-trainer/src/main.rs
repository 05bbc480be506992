//! host-trainer command line: one module per subcommand, this file only dispatches.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use host_trainer::{bench, eval, golden, hil, quantise, replay, train};

#[derive(Debug, Parser)]
#[command(name = "host-trainer", about = "Crawler-over-sphere simulation: evaluation, replay, benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a policy over many seeded starts per segment and report goal and went-over rates.
    Eval(eval::EvalArgs),
    /// Run one episode and write its trajectory CSV and pictures.
    Replay(replay::ReplayArgs),
    /// Measure the simulation's speed on 1 and 2 threads.
    Bench(bench::BenchArgs),
    /// Train a DQN policy (one network over D1-D5, or one per segment).
    Train(train::TrainArgs),
    /// Write the int8 file of an f32 policy, calibrated on states it visits in simulation.
    Quantise(quantise::QuantiseArgs),
    /// Record simulated episodes of a policy as a golden file for the firmware self-test.
    Golden(golden::GoldenArgs),
    /// Host-in-the-loop: one episode with the policy (in process or firmware in QEMU) over CAN.
    Hil(hil::HilArgs),
}

fn main() -> ExitCode {
    let result: Result<(), Box<dyn std::error::Error>> = match Cli::parse().command {
        Command::Eval(args) => eval::run(&args).map_err(Into::into),
        Command::Replay(args) => replay::run(&args).map_err(Into::into),
        Command::Bench(args) => bench::run(&args).map_err(Into::into),
        Command::Train(args) => train::run(&args).map_err(Into::into),
        Command::Golden(args) => golden::run(&args),
        Command::Quantise(args) => quantise::run(&args),
        Command::Hil(args) => hil::run(&args).map_err(Into::into),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
