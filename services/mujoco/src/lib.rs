//! skillspring-mujoco: two torque-controlled Franka Panda arms in MuJoCo behind joint-sim's
//! loop and process (`skillspring_joint_sim::service`). `scene` builds the model, `ik` the
//! start posture, `arm` is the control law of one arm, `plant` the two arms as joint-sim's
//! `Plant`, `config` the flags, `record` the joint positions written off the loop.

pub mod arm;
pub mod config;
pub mod ik;
pub mod plant;
pub mod record;
pub mod scene;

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
