//! `skillspring-joint-sim`: the reference joint-control process, one point mass per effector
//! (`plant::PointMasses`) in the process of `service.rs`.

use std::process::ExitCode;

use clap::Parser;
use skillspring_joint_sim::config::{Args, Settings};
use skillspring_joint_sim::plant::PointMasses;

fn main() -> ExitCode {
    let settings = Settings::from_args(Args::parse());
    skillspring_joint_sim::service::main("joint-sim", settings, |s| {
        Ok::<_, std::convert::Infallible>(PointMasses::at_rest(&s.start, s.mass))
    })
}
