//! `skill`: learn a skill from demonstrations and reproduce it in new situations, on files
//! (docs/formats.md), plus the benchmark and model selection; and the same skills kept by a
//! skillspring-trainer over zenoh (`remote`).
//!
//! This file is the command line and its dispatch; each command lives in its module:
//! `offline` (files here), `train` (here or on the trainer), `remote` (the trainer's demos,
//! jobs and models), `bench`, `loop_bench`, `example`.

mod bench;
mod connection;
mod error;
mod example;
mod io;
mod loop_bench;
mod offline;
mod record;
mod remote;
mod replay;
mod robot;
mod train;
mod training;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::error::CliError;
use crate::remote::demos::DemoCommand;
use crate::remote::jobs::JobCommand;
use crate::remote::models::ModelCommand;

#[derive(Parser)]
#[command(name = "skill", version, about = "Learn a robot skill from a few demonstrations and reproduce it in new situations (DS-GMR with a task-parameterized GMM, Calinon et al. 2012).", long_about = None,
    after_help = "Remote commands (demo, job, model, train --skill) talk to skillspring-trainer over zenoh: --connect tcp/HOST:7447 (default tcp/127.0.0.1:7447), --zenoh-config FILE, --prefix (default skill), --timeout SECONDS (default 10).")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a TP-GMM (EM, pbdlib-compatible defaults) on a demos file here, or on the trainer
    /// on a skill's stored demos (--skill).
    ///
    /// Here: `skill train DEMOS.json --components K -o MODEL.json`.
    /// On the trainer: `skill train --skill S --components K [--wait [-o MODEL.json]]` prints
    /// the job's id; --wait shows its progress on stderr and ends with the model version (exit
    /// code 2 if the job fails or is cancelled), -o then writes the new model. `skill job ls`
    /// lists jobs, `skill job cancel --skill S JOB` stops one.
    Train(train::TrainArgs),
    /// Demonstrations stored by the trainer: add, ls, get, rm, restore (from the trash).
    Demo {
        #[command(subcommand)]
        command: DemoCommand,
    },
    /// Training jobs on the trainer: ls, cancel (start one with `skill train --skill`).
    Job {
        #[command(subcommand)]
        command: JobCommand,
    },
    /// Models trained by the trainer: get.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
    },
    /// Robots' reproducers: status, start, stop, reset, select, time-scale (`--robot R`,
    /// optionally `--effector N`; `skill robot stop --all` stops every robot of the site).
    ///
    /// Every reproducer of the robot (one per effector, counted by its liveliness token) gets
    /// the request and every reply is read; two for one effector is reported as a
    /// misconfiguration, and a Stop succeeds only when every one holds (Stopped, or Idle).
    Robot {
        #[command(subcommand)]
        command: robot::RobotCommand,
    },
    /// Reproduce a model in a situation (frames file) from a start position, writing the motion.
    Reproduce(offline::ReproduceArgs),
    /// Time EM and the real-time tick on a demos file; prints one JSON object.
    Bench(bench::BenchArgs),
    /// Train for a range of K and print the BIC table (lower is better).
    Select(offline::SelectArgs),
    /// Write synthetic demonstrations: "reach the goal frame along its x axis" (default), or
    /// one arm of the paper's bimanual tasks (--task clap|track|sweep).
    ///
    /// The bimanual tasks (Section III, Figs. 5-7) are 3-D; each arm has three candidate frames,
    /// box, torso and other_hand (A the rotation, b the position, per sample), and one file
    /// holds one arm (--arm, default right): `skill synth --task clap --arm left -o l.json` and
    /// `--arm right -o r.json` with the same --seed are the two halves of one recording.
    /// clap: the right hand's motion is fixed in the left hand's frame (train with K = 4);
    /// track: one continuous demonstration, the box position is the input (`skill train
    /// --input task --init kmeans --components 3`), a hand points at the box on its side and in
    /// the centre and rests in the torso frame otherwise; sweep: the hands' heights are fixed
    /// in the torso frame, their horizontal motion is coordinated (K = 6). The box moves on an
    /// S path from the robot's right to its left and is irrelevant in clap and sweep.
    /// --orientation adds the hand's orientation (q) and changes nothing else: the tool axis
    /// (local z) points at the box while tracking, lies along the broom while sweeping.
    Synth(offline::SynthArgs),
    /// Run trainer, reproducer and joint-sim (spawned here, on loopback) for S seconds at 1 kHz and
    /// print the loop's latency and miss figures as one JSON object (--robot mujoco: also on
    /// skillspring-mujoco, side by side).
    LoopBench {
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// 2: two effectors and a reproducer per arm, each using the other arm's effector as a
        /// frame (it moves every tick); both arms' figures are reported.
        #[arg(long, default_value_t = 1)]
        arms: usize,
        /// The joint side: joint-sim (point masses), or mujoco: then the benchmark runs twice,
        /// one run after the other with the same trainer and model, first on joint-sim, then on
        /// skillspring-mujoco (two Franka Panda arms), and the JSON holds both runs by plant
        /// name, with a table of both on stderr. The task is the same on both, sized for the
        /// arms: the generated reaches (0.6-1 m, beyond a Panda's workspace in front of it)
        /// scaled by 0.4 and moved in front of the right arm (a clamped period is counted in
        /// the JSON: `joint_limited_periods`, the arms' figures under `mujoco`).
        #[arg(long, value_enum, default_value_t = loop_bench::Plant::JointSim)]
        robot: loop_bench::Plant,
        /// Keep the processes' logs and statistics in this folder (with --robot mujoco, each
        /// run's in a subfolder named by its plant).
        #[arg(long)]
        keep: Option<PathBuf>,
    },
    /// The whole job on generated data: demonstrations, training, reproduction in a new
    /// situation; prints what happened and writes every file into a folder.
    Example {
        #[arg(long, default_value = "example-out")]
        out: PathBuf,
        #[arg(long, default_value_t = 3)]
        dim: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Send the samples of an MCAP log (`skill record`) again over zenoh, each on its key with
    /// its encoding, at the recorded pace (--speed divides it).
    ///
    /// Capture times (FramePose `captured_ns`, ROS 2 header stamps) move by one offset, replay
    /// start - first sample's log time, so that a reproducer finds the poses as fresh as they
    /// were; --keep-stamps sends them as logged. --key-prefix-from A --key-prefix-to B sends
    /// keys under A under B. Waits up to --timeout (3 s) for a subscriber of every key, then
    /// replays to the end of the log or SIGINT and prints the samples sent per key.
    Replay(replay::ReplayArgs),
    /// Record one demonstration from live pose sources: a mocap bridge's named streams
    /// (stream:NAME), ROS 2 topics over rmw_zenoh (ros2:/TOPIC[#CHILD]), a robot's effector
    /// under kinesthetic teaching (robot:ROBOT/N), fixed poses (fixed:X,Y,Z[,QX,QY,QZ,QW]).
    ///
    /// `skill record --hand SRC [--frame NAME=SRC]... [--input SRC] --seconds T [--rate HZ]
    /// [--smooth S] (-o DEMOS.json [--append] | --json) [--mcap RAW.mcap] [--skill S --to-trainer]`.
    /// Every sample is kept with its capture time; at the end every source is interpolated onto
    /// one clock at --rate over the span all of them cover (slerp for orientations), and a gap
    /// longer than --max-gap-ms refuses the recording. One line per source every second: the
    /// rate seen, the newest pose's age, gaps, refusals. Without --seconds, Enter (in a
    /// terminal) or Ctrl-C ends it; Ctrl-C keeps the demo. --json prints the recording as one
    /// JSON object on stdout (-o is then optional; docs/recording.md), for programs.
    Record(record::RecordArgs),
}

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Train(args) => args.run(),
        Command::Demo { command } => command.run(),
        Command::Job { command } => command.run(),
        Command::Model { command } => command.run(),
        Command::Robot { command } => command.run(),
        Command::Reproduce(args) => args.run(),
        Command::Bench(args) => args.run(),
        Command::Select(args) => args.run(),
        Command::Synth(args) => args.run(),
        Command::LoopBench {
            seconds,
            arms,
            robot,
            keep,
        } => loop_bench::run(seconds, arms, robot, keep.as_deref()),
        Command::Example { out, dim, seed } => example::run(&out, dim, seed),
        Command::Replay(args) => replay::run(&args),
        Command::Record(args) => args.run(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.one_line());
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether the command line `line` (words split on spaces) parses.
    fn parses(line: &str) -> bool {
        Cli::try_parse_from(line.split(' ')).is_ok()
    }

    #[test]
    fn every_remote_command_parses() {
        for line in [
            "skill demo add --skill pour d.json",
            "skill demo ls --skill pour --connect tcp/10.0.0.1:7447",
            "skill demo list --skill pour",
            "skill demo get --skill pour 3 -o d3.json",
            "skill demo rm --skill pour 3",
            "skill job ls --skill pour",
            "skill job cancel --skill pour 7 --timeout 1",
            "skill model get --skill pour -o m.json",
            "skill model get --skill pour --version 2 -o m.json --zenoh-config z.json5",
        ] {
            assert!(parses(line), "{line}");
        }
        assert!(Cli::try_parse_from(["skill", "demo", "ls"]).is_err());
        assert!(Cli::try_parse_from(["skill", "demo", "rm", "--skill", "pour", "x"]).is_err());
    }

    #[test]
    fn loop_bench_runs_on_joint_sim_unless_told_mujoco() {
        use loop_bench::Plant::{JointSim, Mujoco};
        let plant = |line: &str| match Cli::try_parse_from(line.split(' ')).map(|c| c.command) {
            Ok(Command::LoopBench { robot, .. }) => Some(robot),
            _ => None,
        };
        assert_eq!(plant("skill loop-bench --seconds 20"), Some(JointSim));
        assert_eq!(plant("skill loop-bench --robot joint-sim"), Some(JointSim));
        assert_eq!(
            plant("skill loop-bench --robot mujoco --arms 2 --seconds 20"),
            Some(Mujoco)
        );
        assert_eq!(plant("skill loop-bench --robot gazebo"), None);
        assert_eq!(JointSim.runs(), [JointSim]);
        assert_eq!(
            Mujoco.runs(),
            [JointSim, Mujoco],
            "side by side: joint-sim first"
        );
    }

    #[test]
    fn robot_commands_parse_and_all_excludes_a_robot() {
        for line in [
            "skill robot status --robot arm1",
            "skill robot stop --all",
            "skill robot stop --robot arm1 --effector 1",
            "skill robot select pour --robot arm1 --effector 0",
            "skill robot time-scale 0.5 --robot arm1 --timeout 2",
        ] {
            assert!(parses(line), "{line}");
        }
        for bad in [
            "skill robot stop",
            "skill robot stop --all --robot arm1",
            "skill robot start --all --effector 0",
        ] {
            assert!(!parses(bad), "{bad}");
        }
    }
}
