//! `skillspring-mujoco`: two torque-controlled Franka Panda arms in MuJoCo (`plant::MujocoArms`)
//! in joint-sim's process (`skillspring_joint_sim::service`).

use std::process::ExitCode;

use skillspring_mujoco::config;
use skillspring_mujoco::plant::MujocoArms;

fn main() -> ExitCode {
    let args = match config::parse_from(std::env::args_os()) {
        Ok(args) => args,
        Err(e) => e.exit(),
    };
    let (settings, arms, given) = config::settings(args);
    skillspring_joint_sim::service::main("mujoco", settings, |s| {
        let config = config::arms_config(s, &arms, given).map_err(|e| e.to_string())?;
        let mut plant = MujocoArms::new(&config).map_err(|e| e.to_string())?;
        if let Some(file) = &arms.record {
            plant
                .record_to(file)
                .map_err(|e| format!("--record {}: {e}", file.display()))?;
        }
        Ok::<_, String>(plant)
    })
}
