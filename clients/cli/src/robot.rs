//! `skill robot`: control of robots' reproducers over zenoh (`proto::control`: every
//! reproducer of a robot, counted by its liveliness tokens, gets the request and every reply is
//! read). `skill robot stop --all` stops every robot of the site.

use std::time::Duration;

use clap::{Args, Subcommand};
use skillspring_proto::control::{self, ControlError};
use skillspring_proto::keys::{check_name, Keys};
use skillspring_proto::wire::{ControlCommand, ReproducerControl, ReproducerStatus};

use crate::connection::LinkArgs;
use crate::error::CliError;

/// How long to wait for the reproducers' tokens and replies unless --timeout says.
const DEFAULT_TIMEOUT: Duration = Duration::from_secs(5);

/// Which robot's reproducers, and how to reach them.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct RobotTarget {
    /// The robot (the reproducers' --robot); with `stop`, --all instead stops every robot.
    #[arg(long, required_unless_present = "all")]
    pub robot: Option<String>,
    /// Only the reproducer of this effector (default: every reproducer of the robot).
    #[arg(long)]
    pub effector: Option<u64>,
    /// Every robot of the site (only with `stop`).
    #[arg(long, conflicts_with_all = ["robot", "effector"])]
    pub all: bool,
    #[command(flatten)]
    pub link: LinkArgs,
}

#[derive(Subcommand, Clone, Debug, PartialEq)]
pub enum RobotCommand {
    /// Each reproducer's status, changing nothing.
    Status(RobotTarget),
    /// Start, or resume, the skill: refused while a reproducer has no model (Idle); after the
    /// motion's end (Done) it replays from the beginning.
    Start(RobotTarget),
    /// Stop: succeeds only when every reproducer answers holding (Stopped, or Idle without a
    /// model). `--all`: every robot of the site.
    Stop(RobotTarget),
    /// Back to the skill's start, stopped (a Start runs it).
    Reset(RobotTarget),
    /// Follow another skill (its latest model); with --effector, that arm only.
    Select {
        skill: String,
        #[command(flatten)]
        target: RobotTarget,
    },
    /// The skill's clock runs SCALE times as fast as the wall clock (0..100).
    TimeScale {
        scale: f64,
        #[command(flatten)]
        target: RobotTarget,
    },
}

impl RobotCommand {
    pub fn run(self) -> Result<(), CliError> {
        let (command, target, time_scale, skill) = match self {
            RobotCommand::Status(t) => (ControlCommand::Status, t, 0.0, String::new()),
            RobotCommand::Start(t) => (ControlCommand::Start, t, 0.0, String::new()),
            RobotCommand::Stop(t) => (ControlCommand::Stop, t, 0.0, String::new()),
            RobotCommand::Reset(t) => (ControlCommand::Reset, t, 0.0, String::new()),
            RobotCommand::Select { skill, target } => {
                check_name("skill", &skill).map_err(|e| CliError::Usage(e.to_string()))?;
                (ControlCommand::SelectSkill, target, 0.0, skill)
            }
            RobotCommand::TimeScale { scale, target } => {
                (ControlCommand::SetTimeScale, target, scale, String::new())
            }
        };
        if target.all && command != ControlCommand::Stop {
            return Err(CliError::Usage(
                "--all goes with `skill robot stop` only".into(),
            ));
        }
        if let Some(robot) = &target.robot {
            check_name("robot", robot).map_err(|e| CliError::Usage(e.to_string()))?;
        }
        let request = ReproducerControl {
            time_scale,
            skill,
            effector: target.effector,
            ..ReproducerControl::new(command)
        };
        let keys = Keys::new(target.link.prefix()).map_err(|e| CliError::Usage(e.to_string()))?;
        let timeout = target.link.timeout.unwrap_or(DEFAULT_TIMEOUT);
        let runtime = skillspring_service::runtime(2)
            .map_err(|e| CliError::Usage(format!("cannot start the async runtime: {e}")))?;
        runtime.block_on(async {
            let session = target.link.open().await?;
            let result = match &target.robot {
                Some(robot) => control::control(&session, &keys, robot, &request, timeout)
                    .await
                    .map(|statuses| statuses.iter().for_each(print_status)),
                None => stop_all(&session, &keys, &request, timeout).await,
            };
            let _ = session.close().await;
            Ok(result?)
        })
    }
}

/// Stops every robot with a reproducer; every robot is asked before a failure is returned.
async fn stop_all(
    session: &zenoh::Session,
    keys: &Keys,
    request: &ReproducerControl,
    timeout: Duration,
) -> Result<(), ControlError> {
    let robots = control::robots(session, keys, timeout).await?;
    let mut first_error = None;
    for robot in robots.keys() {
        match control::control(session, keys, robot, request, timeout).await {
            Ok(statuses) => statuses.iter().for_each(print_status),
            Err(e) => {
                eprintln!("error: {e}");
                first_error.get_or_insert(e);
            }
        }
    }
    first_error.map_or(Ok(()), Err)
}

/// One line per reproducer.
fn print_status(s: &ReproducerStatus) {
    let stale: Vec<String> = s
        .stale
        .iter()
        .map(|f| match f.age_s {
            Some(age) => format!("{} ({age:.3} s old)", f.name),
            None => format!("{} (no pose yet)", f.name),
        })
        .collect();
    println!(
        "{}/{} {}: {} model_version={} running={} t={:.3} time_scale={} stale=[{}] refused_models={} refused_poses={} tick_errors={}",
        s.robot,
        s.effector,
        s.skill,
        s.state,
        s.model_version,
        s.running,
        s.t,
        s.time_scale,
        stale.join(", "),
        s.refused_models,
        s.refused_poses,
        s.tick_errors
    );
}
