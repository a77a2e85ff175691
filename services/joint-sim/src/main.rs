//! `skillspring-joint-sim`: the reference joint-control process, one point mass per effector
//! (`plant::PointMasses`), run by [`skillspring_joint_sim::run`] until SIGINT, SIGTERM or
//! `--seconds`. The statistics go to stdout; refused settings exit with code 2, a failed run
//! with 1, each with its message.

use std::process::ExitCode;

use clap::Parser;
use skillspring_joint_sim::config::{Args, Settings};
use skillspring_joint_sim::plant::PointMasses;
use skillspring_joint_sim::{init_logging, run};
use skillspring_service::Shutdown;

fn main() -> ExitCode {
    let args = Args::parse();
    init_logging();
    let ready = Settings::from_args(args).map(|settings| {
        let plant = PointMasses::at_rest(&settings.start, settings.mass);
        (settings, plant)
    });
    // The signals are taken first thing on the runtime, so that one during start-up also ends
    // the loop with its statistics.
    let served = skillspring_service::serve(ready, 2, |(settings, plant)| async move {
        run("joint-sim", settings, plant, Shutdown::new()).await
    });
    match served {
        Ok(report) => report.print(),
        Err(code) => code,
    }
}
