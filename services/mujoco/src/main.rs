//! `skillspring-mujoco`: two torque-controlled Franka Panda arms in MuJoCo
//! ([`skillspring_mujoco::prepare`]) in joint-sim's process ([`skillspring_joint_sim::run`]).
//! The statistics go to stdout; refused settings, a scene that does not load and an
//! unreachable start exit with code 2, a failed run with 1, each with its message.

use std::process::ExitCode;

use skillspring_joint_sim::{init_logging, run};
use skillspring_mujoco::{config, prepare};
use skillspring_service::Shutdown;

fn main() -> ExitCode {
    let args = match config::parse_from(std::env::args_os()) {
        Ok(args) => args,
        Err(e) => e.exit(),
    };
    init_logging();
    let served = skillspring_service::serve(prepare(args), 2, |(settings, plant)| async move {
        run("mujoco", settings, plant, Shutdown::new()).await
    });
    match served {
        Ok(report) => report.print(),
        Err(code) => code,
    }
}
