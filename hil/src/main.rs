//! `hil`: one episode of the simulated crawler driven through the real chain.

use std::process::ExitCode;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "hil", about = "Host-in-the-loop: one simulated episode with the policy (in process, the firmware in QEMU, or a board on a serial port) over can-bridge and a CAN interface")]
struct Cli {
    #[command(flatten)]
    args: hil::HilArgs,
}

fn main() -> ExitCode {
    match hil::run(&Cli::parse().args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
