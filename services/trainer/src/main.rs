//! The `skillspring-trainer` binary: flags, logging, [`skillspring_trainer::run`] until SIGINT
//! or SIGTERM. Refused settings exit with code 2, a failed run with 1, each with its message.

use std::process::ExitCode;

use clap::Parser;
use skillspring_service::Shutdown;
use skillspring_trainer::{run, Args, Config};

// jemalloc, as the reproducer: it returns freed pages, where glibc's arenas kept them (docs/benchmarks.md, "Memory over time").
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn main() -> ExitCode {
    let args = Args::parse();
    skillspring_service::init_logging();
    // The signals are taken first thing on the runtime, so that one during start-up also ends
    // the trainer cleanly.
    let served = skillspring_service::serve(Config::from_args(args), 2, |config| async move {
        run(config, Shutdown::new()).await
    });
    match served {
        Ok(_report) => ExitCode::SUCCESS,
        Err(code) => code,
    }
}
