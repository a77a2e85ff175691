//! The `skillspring-reproducer` binary: flags, logging, [`skillspring_reproducer::run`] until
//! SIGINT or SIGTERM, then the loop's statistics as one line of JSON on stdout. Refused
//! settings exit with code 2, a failed run with 1, each with its message.

use std::process::ExitCode;

use clap::Parser;
use skillspring_reproducer::{run, Args};
use skillspring_service::Shutdown;

// jemalloc, not glibc's malloc: its arenas grew the resident memory of a flat heap (docs/benchmarks.md, "Memory over time").
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn main() -> ExitCode {
    let args = Args::parse();
    skillspring_service::init_logging();
    skillspring_reproducer::guard::quiet_caught_panics();
    // The signals are taken first thing on the runtime, so that one during start-up also ends
    // with the statistics.
    let served = skillspring_service::serve(args.config(), 1, |config| async move {
        run(config, Shutdown::new()).await
    });
    match served {
        Ok(report) => {
            println!(
                "{}",
                serde_json::to_string(&report.stats).expect("plain data")
            );
            ExitCode::SUCCESS
        }
        Err(code) => code,
    }
}
