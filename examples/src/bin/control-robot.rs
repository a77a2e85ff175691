//! Sends one control command to a robot's reproducers (`ReproducerControl`, every reproducer of
//! the robot, or one effector's with `--effector`) and prints each one's status; an error reply,
//! a reproducer that does not answer or a Stop that does not hold is printed as an error (exit
//! code 1). `control-robot --robot arm1 start`, `... select pour --effector 1`,
//! `... time-scale 0.5`, `... status`
use std::time::Duration;

use clap::{Parser, Subcommand};
use skillspring_examples::Robot;
use skillspring_proto::control::control;
use skillspring_proto::wire::{ControlCommand, ReproducerControl, ReproducerStatus};

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    robot: Robot,
    /// Only the reproducer of this effector (default: every reproducer of the robot).
    #[arg(long)]
    effector: Option<u64>,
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
    match run(Args::parse()).await {
        Ok(statuses) => {
            for s in &statuses {
                print_status(s);
            }
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn print_status(s: &ReproducerStatus) {
    let (robot, effector, skill, state, version) =
        (&s.robot, s.effector, &s.skill, s.state, s.model_version);
    let (running, t, scale) = (s.running, s.t, s.time_scale);
    let (m, p, e) = (s.refused_models, s.refused_poses, s.tick_errors);
    println!(
        "{robot}/{effector} {skill}: {state} model_version={version} running={running} t={t:.3} \
         time_scale={scale} refused_models={m} refused_poses={p} tick_errors={e}"
    );
}

/// One request to every addressed reproducer, each one's reply (`proto::control`).
async fn run(args: Args) -> Result<Vec<ReproducerStatus>, Box<dyn std::error::Error>> {
    let (command, time_scale, skill) = match args.command {
        Cmd::Start => (ControlCommand::Start, 0.0, String::new()),
        Cmd::Stop => (ControlCommand::Stop, 0.0, String::new()),
        Cmd::Reset => (ControlCommand::Reset, 0.0, String::new()),
        Cmd::Status => (ControlCommand::Status, 0.0, String::new()),
        Cmd::Select { skill } => (ControlCommand::SelectSkill, 0.0, skill),
        Cmd::TimeScale { scale } => (ControlCommand::SetTimeScale, scale, String::new()),
    };
    let request = ReproducerControl {
        time_scale,
        skill,
        effector: args.effector,
        ..ReproducerControl::new(command)
    };
    let session = args.robot.peer.open().await?;
    let keys = args.robot.peer.keys()?;
    let result = control(
        &session,
        &keys,
        &args.robot.name,
        &request,
        Duration::from_secs(5),
    )
    .await;
    let _ = session.close().await;
    Ok(result?)
}
