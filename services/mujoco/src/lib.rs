//! skillspring-mujoco: two torque-controlled Franka Panda arms in MuJoCo behind joint-sim's
//! loop and process ([`skillspring_joint_sim::run`]). `config` the flags, [`prepare`] the
//! checked settings and the plant (before any thread starts), `scene` the model, `ik` the
//! start posture, `arm` the control law of one arm, `plant` the two arms as joint-sim's
//! `Plant`, `record` the joint positions written off the loop. The binary only parses flags,
//! starts logging and runs joint-sim's process on the prepared plant.

pub mod arm;
pub mod config;
pub mod ik;
pub mod plant;
pub mod record;
pub mod scene;

use skillspring_joint_sim::Settings;

use crate::config::MujocoArgs;
pub use crate::config::StartError;
use crate::plant::MujocoArms;

/// Joint-sim's settings and the arms made from them (the scene built, the start reached, the
/// recording started): all a run needs, checked once.
pub fn prepare(args: MujocoArgs) -> Result<(Settings, MujocoArms), StartError> {
    let (settings, arms, given) = config::settings(args);
    let settings = settings?;
    let arms_config = config::arms_config(&settings, &arms, given)?;
    let mut plant = MujocoArms::new(&arms_config)?;
    if let Some(path) = arms.record {
        plant
            .record_to(&path)
            .map_err(|source| StartError::Record { path, source })?;
    }
    Ok((settings, plant))
}

use std::ffi::c_char;

unsafe extern "C" fn ignore_warning(_message: *const c_char) {}

/// MuJoCo prints its warnings (to stdout and a log file) by default: from the loop, that
/// would be I/O on the real-time path and text in the statistics' stdout. The plant reads
/// the warning counters in `mjData` instead (`plant.rs`).
pub fn quiet_mujoco_warnings() {
    // SAFETY: a plain function pointer store, done before any simulation runs (at the
    // plant's construction, on the main thread).
    unsafe {
        *std::ptr::addr_of_mut!(mujoco_rs::mujoco_c::mju_user_warning) = Some(ignore_warning);
    }
}
