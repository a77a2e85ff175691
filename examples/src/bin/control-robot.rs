//! Sends one control command to a robot's reproducer (`ReproducerControl`) and prints the
//! status it replies with; an error reply is printed as an error (exit code 1).
//! `control-robot --robot arm1 start`, `... select pour`, `... time-scale 0.5`, `... status`
use std::time::Duration;

use clap::{Parser, Subcommand};
use skillspring_examples::Robot;
use skillspring_proto::link::ask;
use skillspring_proto::wire::{ControlCommand, ReproducerControl, ReproducerStatus};

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    robot: Robot,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    Start,
    Stop,
    Reset,
    Status,
    /// Follow another skill (its latest model).
    Select {
        skill: String,
    },
    /// The skill's clock runs this many times as fast as the wall clock (0..100).
    TimeScale {
        scale: f64,
    },
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    match control(Args::parse()).await {
        Ok(s) => {
            let (robot, skill, state, version) = (&s.robot, &s.skill, s.state, s.model_version);
            let (running, t, scale) = (s.running, s.t, s.time_scale);
            let (m, p, e) = (s.refused_models, s.refused_poses, s.tick_errors);
            println!(
                "{robot} {skill}: {state} model_version={version} running={running} t={t:.3} \
                 time_scale={scale} refused_models={m} refused_poses={p} tick_errors={e}"
            );
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// One request, one reply: an error reply comes back as `LinkError::Service`.
async fn control(args: Args) -> zenoh::Result<ReproducerStatus> {
    let (command, time_scale, skill) = match args.command {
        Cmd::Start => (ControlCommand::Start, 0.0, String::new()),
        Cmd::Stop => (ControlCommand::Stop, 0.0, String::new()),
        Cmd::Reset => (ControlCommand::Reset, 0.0, String::new()),
        Cmd::Status => (ControlCommand::Status, 0.0, String::new()),
        Cmd::Select { skill } => (ControlCommand::SelectSkill, 0.0, skill),
        Cmd::TimeScale { scale } => (ControlCommand::SetTimeScale, scale, String::new()),
    };
    let request = ReproducerControl {
        command,
        time_scale,
        skill,
    };
    let session = args.robot.peer.open().await?;
    let key = args.robot.peer.keys()?.reproducer_control(&args.robot.name);
    Ok(ask(&session, &key, "", Some(&request), Duration::from_secs(5)).await?)
}
