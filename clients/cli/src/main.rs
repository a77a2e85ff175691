//! `skill`: learn a skill from demonstrations and reproduce it in new situations, on files
//! (FORMATS.md), plus the benchmark and model selection; and the same skills kept by a
//! skillspring-trainer over zenoh (`remote`).

mod bench;
mod example;
mod io;
mod loop_bench;
mod remote;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};
use skillspring_model::gmr::CovarianceForm;
use skillspring_model::offline::{
    reproduce, situation_from_file, ChoiceError, ReproduceChoices, ReproduceError,
};
use skillspring_model::select::select;
use skillspring_model::train::{train, TrainError};
use skillspring_model::{model::ModelError, TrainedModel};
use skillspring_proto::{
    DemosFile, FramesFile, InitKind, InputKind, ModelFile, TrainingSettings, DEFAULT_INIT_REG,
    DEFAULT_KP, DEFAULT_MAX_ITER, DEFAULT_MIN_ITER, DEFAULT_REG, DEFAULT_TOL,
};

use crate::io::{read_json, write_json};
use crate::remote::{DemoCommand, JobCommand, LinkArgs, ModelCommand, RemoteError, Target, Wait};

/// Errors of the CLI: each is one line for the user, exit code 2.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Parse {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{}: non-finite number at line {line} column {column}: every number must be finite (JSON has no NaN or Infinity)", path.display())]
    NonFinite {
        path: PathBuf,
        line: usize,
        column: usize,
    },
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Train { path: PathBuf, source: TrainError },
    #[error("{}: {source}", path.display())]
    Model { path: PathBuf, source: ModelError },
    #[error("{}: {source}", path.display())]
    Reproduce {
        path: PathBuf,
        source: ReproduceError,
    },
    /// Boxed: a remote error carries the service's reply and would make every `Result` large.
    #[error(transparent)]
    Remote(Box<RemoteError>),
    #[error("{0}")]
    Usage(String),
}

impl From<RemoteError> for CliError {
    fn from(e: RemoteError) -> Self {
        CliError::Remote(Box::new(e))
    }
}

impl From<skillspring_proto::link::LinkError> for CliError {
    fn from(e: skillspring_proto::link::LinkError) -> Self {
        RemoteError::from(e).into()
    }
}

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
    Train {
        /// Demonstrations (`*.demos.json`, see FORMATS.md) to train on here.
        demos: Option<PathBuf>,
        /// Train on the trainer, on the stored demonstrations of this skill.
        #[arg(long)]
        skill: Option<String>,
        /// K, the number of Gaussians.
        #[arg(long)]
        components: usize,
        #[command(flatten)]
        training: TrainingArgs,
        /// Where to write the model (`*.model.json`); with --skill, needs --wait.
        #[arg(short = 'o', long = "output")]
        output: Option<PathBuf>,
        /// Print the log-likelihood of every EM iteration to stderr (training here).
        #[arg(long)]
        verbose: bool,
        /// With --skill: follow the job until it ends (progress on stderr).
        #[arg(long)]
        wait: bool,
        /// With --wait: give up waiting after this many seconds [default: 600].
        #[arg(long, value_name = "SECONDS", value_parser = remote::parse_seconds)]
        wait_timeout: Option<Duration>,
        #[command(flatten)]
        link: LinkArgs,
    },
    /// Demonstrations stored by the trainer: add, ls, get, rm.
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
    /// Reproduce a model in a situation (frames file) from a start position, writing the motion.
    Reproduce {
        /// A model written by `skill train`.
        model: PathBuf,
        /// The situation: one pose per candidate frame (`*.frames.json`).
        #[arg(long)]
        frames: PathBuf,
        /// Start position, comma-separated (D numbers), at rest.
        #[arg(
            long,
            value_delimiter = ',',
            allow_hyphen_values = true,
            num_args = 1,
            required = true
        )]
        x0: Vec<f64>,
        /// Time step (s); default: the demonstrations' dt.
        #[arg(long)]
        dt: Option<f64>,
        /// Number of steps; default: the length of the longest demonstration.
        #[arg(long)]
        steps: Option<usize>,
        /// Constant gains (kp, kv of the model) or stiffness from the attractor's variability.
        #[arg(long, value_enum, default_value_t = StiffnessArg::Constant)]
        stiffness: StiffnessArg,
        /// Variable stiffness range, lower bound (default kp / 2).
        #[arg(long)]
        kp_min: Option<f64>,
        /// Variable stiffness range, upper bound (default 2 kp).
        #[arg(long)]
        kp_max: Option<f64>,
        /// Covariance of the GMR estimate: moment-matched (pbdlib) or the paper's sum h_i^2 S_i.
        #[arg(long, value_enum, default_value_t = CovarianceArg::Moment)]
        covariance: CovarianceArg,
        /// Stochastic reproductions to add (attractor sampled with temporal smoothness).
        #[arg(long, default_value_t = 0)]
        samples: usize,
        /// Seed of the stochastic reproductions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Correlation time (s) of the sampled attractor noise; default a tenth of the motion.
        #[arg(long)]
        noise_correlation: Option<f64>,
        /// Where to write the reproduction (`*.repro.json`).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
    /// Time EM and the real-time tick on a demos file; prints one JSON object.
    Bench {
        demos: PathBuf,
        #[arg(long)]
        components: usize,
        #[arg(long, default_value_t = DEFAULT_KP)]
        kp: f64,
        /// Full EM fits to time (the median is reported).
        #[arg(long, default_value_t = 20)]
        repeat: usize,
        /// Real-time ticks to time, every frame changed before each.
        #[arg(long, default_value_t = 20_000)]
        ticks: usize,
    },
    /// Train for a range of K and print the BIC table (lower is better).
    Select {
        demos: PathBuf,
        /// Range of K, `FROM..TO` (inclusive) or a single K.
        #[arg(long, value_parser = parse_range)]
        components: (usize, usize),
        #[command(flatten)]
        training: TrainingArgs,
        /// Print JSON rows instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Write synthetic demonstrations of "reach the goal frame along its x axis".
    Synth {
        #[arg(long, default_value_t = 3)]
        dim: usize,
        #[arg(long, default_value_t = 6)]
        demos: usize,
        #[arg(long, default_value_t = 200)]
        samples: usize,
        /// Leave out the third, irrelevant frame.
        #[arg(long)]
        no_distractor: bool,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
    /// Run trainer, reproducer and joint-sim (spawned here, on loopback) for S seconds at 1 kHz and
    /// print the loop's latency and miss figures as one JSON object.
    LoopBench {
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Keep the processes' logs and statistics in this folder.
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
}

#[derive(Args, Clone)]
struct TrainingArgs {
    /// Stiffness used to turn demonstrations into attractor samples.
    #[arg(long, default_value_t = DEFAULT_KP)]
    kp: f64,
    /// Damping; default sqrt(2 kp).
    #[arg(long)]
    kv: Option<f64>,
    /// What drives the skill: time, the decaying phase s, or task variables in the demos.
    #[arg(long, value_enum, default_value_t = InputArg::Time)]
    input: InputArg,
    /// EM start: equal time bins (pbdlib) or seeded k-means++.
    #[arg(long, value_enum, default_value_t = InitArg::Time)]
    init: InitArg,
    /// Added to every covariance in the M-step.
    #[arg(long, default_value_t = DEFAULT_REG)]
    reg: f64,
    /// Added to every covariance of the initial model.
    #[arg(long, default_value_t = DEFAULT_INIT_REG)]
    init_reg: f64,
    /// Stop when the mean log-likelihood gains less than this.
    #[arg(long, default_value_t = DEFAULT_TOL)]
    tol: f64,
    #[arg(long, default_value_t = DEFAULT_MIN_ITER)]
    min_iter: usize,
    #[arg(long, default_value_t = DEFAULT_MAX_ITER)]
    max_iter: usize,
    /// Seed of the k-means++ start.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// alpha of the phase system tau ds/dt = -alpha s (default ln 100: s = 0.01 at the end).
    #[arg(long)]
    phase_alpha: Option<f64>,
}

#[derive(Clone, Copy, ValueEnum)]
enum InputArg {
    Time,
    Phase,
    Task,
}

#[derive(Clone, Copy, ValueEnum)]
enum InitArg {
    Time,
    Kmeans,
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum StiffnessArg {
    Constant,
    Variable,
}

#[derive(Clone, Copy, ValueEnum)]
enum CovarianceArg {
    Moment,
    Paper,
}

fn parse_range(s: &str) -> Result<(usize, usize), String> {
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("`{s}` is not a range FROM..TO of integers"))
    };
    let (lo, hi) = match s.split_once("..") {
        Some((a, b)) => (parse(a)?, parse(b.trim_start_matches('='))?),
        None => {
            let k = parse(s)?;
            (k, k)
        }
    };
    if lo == 0 || lo > hi {
        return Err(format!("`{s}`: need 1 <= FROM <= TO"));
    }
    Ok((lo, hi))
}

impl TrainingArgs {
    fn settings(&self, components: usize) -> TrainingSettings {
        let mut s = TrainingSettings::with_components(components);
        s.kp = self.kp;
        s.kv = self.kv;
        s.input = match self.input {
            InputArg::Time => InputKind::Time,
            InputArg::Phase => InputKind::Phase,
            InputArg::Task => InputKind::Task,
        };
        s.init = match self.init {
            InitArg::Time => InitKind::Time,
            InitArg::Kmeans => InitKind::Kmeans,
        };
        s.reg = self.reg;
        s.init_reg = self.init_reg;
        s.tol = self.tol;
        s.min_iter = self.min_iter;
        s.max_iter = self.max_iter;
        s.seed = self.seed;
        if let Some(a) = self.phase_alpha {
            s.phase_alpha = a;
        }
        s
    }
}

/// Where `skill train` trains, from its arguments.
#[derive(Debug, PartialEq)]
enum TrainPlace {
    Here { demos: PathBuf, output: PathBuf },
    Trainer { target: Target, wait: Option<Wait> },
}

/// Exactly one of DEMOS (here) or --skill (on the trainer), each with the flags that apply.
fn train_place(
    demos: Option<PathBuf>,
    skill: Option<String>,
    output: Option<PathBuf>,
    verbose: bool,
    wait: bool,
    wait_timeout: Option<Duration>,
    link: LinkArgs,
) -> Result<TrainPlace, CliError> {
    let usage = |m: &str| Err(CliError::Usage(m.to_string()));
    if wait_timeout.is_some() && !wait {
        return usage("--wait-timeout needs --wait");
    }
    match (demos, skill) {
        (None, None) => usage("train needs a demos file (`skill train DEMOS.json --components K -o MODEL.json`) or a skill on the trainer (`skill train --skill S --components K`)"),
        (Some(_), Some(_)) => usage("give either DEMOS.json (train here) or --skill S (train on the trainer), not both"),
        (Some(demos), None) => {
            let mut remote_only = link.given();
            if wait {
                remote_only.push("--wait");
            }
            if !remote_only.is_empty() {
                return Err(CliError::Usage(format!(
                    "{} only apply with --skill (training on the trainer)",
                    remote_only.join(", ")
                )));
            }
            match output {
                Some(output) => Ok(TrainPlace::Here { demos, output }),
                None => usage("training on a demos file needs -o MODEL.json"),
            }
        }
        (None, Some(skill)) => {
            if verbose {
                return usage("--verbose applies to training on a demos file; with --skill, --wait shows the progress");
            }
            if output.is_some() && !wait {
                return usage("-o with --skill needs --wait (the model is written when the job is done), or fetch it later with `skill model get`");
            }
            let wait = wait.then(|| Wait {
                timeout: wait_timeout.unwrap_or(remote::DEFAULT_WAIT_TIMEOUT),
                output,
            });
            Ok(TrainPlace::Trainer { target: Target { skill, link }, wait })
        }
    }
}

/// Reads and checks a model file.
pub fn read_model(path: &Path) -> Result<TrainedModel, CliError> {
    let file: ModelFile = read_json(path)?;
    TrainedModel::from_file(&file).map_err(|source| CliError::Model {
        path: path.to_path_buf(),
        source,
    })
}

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Train {
            demos,
            skill,
            components,
            training,
            output,
            verbose,
            wait,
            wait_timeout,
            link,
        } => {
            let settings = training.settings(components);
            let (demos, output) =
                match train_place(demos, skill, output, verbose, wait, wait_timeout, link)? {
                    TrainPlace::Here { demos, output } => (demos, output),
                    TrainPlace::Trainer { target, wait } => {
                        return remote::run(&target, remote::Action::Train { settings, wait })
                    }
                };
            let file: DemosFile = read_json(&demos)?;
            let model = train(&file, &settings, |p| {
                if verbose {
                    eprintln!(
                        "iteration {:>3}: mean log-likelihood {:.9}",
                        p.iteration, p.log_likelihood
                    );
                }
                ControlFlow::Continue(())
            })
            .map_err(|source| CliError::Train {
                path: demos.clone(),
                source,
            })?;
            write_json(&output, &model.to_file())?;
            eprintln!(
                "trained K={} on {} demos ({} frames, {}-D): {} EM iterations, mean log-likelihood {:.6}; wrote {}",
                model.gmm.components(),
                file.demos.len(),
                model.gmm.frames(),
                model.gmm.out_dim(),
                model.iterations,
                model.log_likelihood,
                output.display()
            );
            Ok(())
        }
        Command::Reproduce {
            model,
            frames,
            x0,
            dt,
            steps,
            stiffness,
            kp_min,
            kp_max,
            covariance,
            samples,
            seed,
            noise_correlation,
            output,
        } => {
            let trained = read_model(&model)?;
            let frames_file: FramesFile = read_json(&frames)?;
            let choices = ReproduceChoices {
                dt,
                steps,
                variable_stiffness: stiffness == StiffnessArg::Variable,
                kp_min,
                kp_max,
                covariance: match covariance {
                    CovarianceArg::Moment => CovarianceForm::MomentMatched,
                    CovarianceArg::Paper => CovarianceForm::Paper,
                },
                samples,
                seed,
                noise_correlation,
            };
            let settings = choices.settings(&trained).map_err(|e| {
                CliError::Usage(match e {
                    ChoiceError::RangeWithoutVariable => {
                        "--kp-min/--kp-max need --stiffness variable".into()
                    }
                    ChoiceError::Invalid(e) => e.to_string(),
                })
            })?;
            let d = trained.gmm.out_dim();
            if x0.len() != d {
                return Err(CliError::Usage(format!(
                    "--x0 has {} numbers but the model is {d}-D",
                    x0.len()
                )));
            }
            let situation =
                situation_from_file(&frames_file, &trained, settings.steps).map_err(|source| {
                    CliError::Reproduce {
                        path: frames.clone(),
                        source,
                    }
                })?;
            let repro =
                reproduce(&trained, &situation, &x0, &settings).map_err(|source| match source {
                    // Settings from the command line, not the frames file.
                    ReproduceError::Steps | ReproduceError::Samples | ReproduceError::Dt(_) => {
                        CliError::Usage(source.to_string())
                    }
                    source => CliError::Reproduce {
                        path: frames.clone(),
                        source,
                    },
                })?;
            write_json(&output, &repro)?;
            let last = repro.x.last().expect("steps >= 1");
            let goal = repro.attractor.last().expect("steps >= 1");
            let gap: f64 = last
                .iter()
                .zip(goal)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            eprintln!(
                "reproduced {} steps of {} s from x0 = {:?}: ends at {:?}, {:.4} from the attractor's end; wrote {}",
                settings.steps,
                settings.dt,
                x0,
                last.iter().map(|v| (v * 1e4).round() / 1e4).collect::<Vec<_>>(),
                gap,
                output.display()
            );
            Ok(())
        }
        Command::Bench {
            demos,
            components,
            kp,
            repeat,
            ticks,
        } => bench::run(&demos, components, kp, repeat, ticks),
        Command::Select {
            demos,
            components,
            training,
            json,
        } => {
            let file: DemosFile = read_json(&demos)?;
            let rows = select(
                &file,
                &training.settings(components.0),
                components.0..=components.1,
            );
            let best = rows
                .iter()
                .filter_map(|r| r.result.as_ref().ok().map(|f| (r.components, f.bic)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if json {
                for r in &rows {
                    let line = match &r.result {
                        Ok(f) => {
                            serde_json::json!({"components": r.components, "log_likelihood": f.log_likelihood, "iterations": f.iterations, "parameters": f.parameters, "bic": f.bic})
                        }
                        Err(e) => {
                            serde_json::json!({"components": r.components, "error": e.to_string()})
                        }
                    };
                    println!("{line}");
                }
            } else {
                println!(
                    "{:>3}  {:>14}  {:>6}  {:>10}  {:>14}",
                    "K", "mean LL", "iters", "params", "BIC"
                );
                for r in &rows {
                    match &r.result {
                        Ok(f) => println!(
                            "{:>3}  {:>14.6}  {:>6}  {:>10}  {:>14.3}{}",
                            r.components,
                            f.log_likelihood,
                            f.iterations,
                            f.parameters,
                            f.bic,
                            if best.map(|b| b.0) == Some(r.components) {
                                "  <- lowest"
                            } else {
                                ""
                            }
                        ),
                        Err(e) => println!("{:>3}  {e}", r.components),
                    }
                }
            }
            if best.is_none() {
                return Err(CliError::Usage(format!(
                    "{}: no K in the range could be trained",
                    demos.display()
                )));
            }
            Ok(())
        }
        Command::Synth {
            dim,
            demos,
            samples,
            no_distractor,
            seed,
            output,
        } => {
            if !(2..=3).contains(&dim) || demos == 0 || samples < 2 {
                return Err(CliError::Usage(
                    "synth needs --dim 2 or 3, --demos >= 1 and --samples >= 2".into(),
                ));
            }
            let task = skillspring_model::synthetic::ReachTask {
                dim,
                demos,
                samples,
                dt: 0.01,
                distractor: !no_distractor,
                seed,
            };
            write_json(&output, &skillspring_model::synthetic::reach_demos(&task))?;
            eprintln!(
                "wrote {demos} synthetic {dim}-D demonstrations of {samples} samples to {}",
                output.display()
            );
            Ok(())
        }
        Command::Example { out, dim, seed } => example::run(&out, dim, seed),
        Command::LoopBench { seconds, keep } => loop_bench::run(seconds, keep.as_deref()),
        Command::Demo { command } => command.run(),
        Command::Job { command } => command.run(),
        Command::Model { command } => command.run(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line, whatever a library's message holds.
            let message = e.to_string();
            let lines: Vec<&str> = message
                .lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .collect();
            eprintln!("error: {}", lines.join(" "));
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses a `skill train ...` line and decides where it trains.
    fn place(args: &[&str]) -> Result<TrainPlace, String> {
        let cli = Cli::try_parse_from(["skill", "train"].iter().chain(args))
            .map_err(|e| e.to_string())?;
        match cli.command {
            Command::Train {
                demos,
                skill,
                output,
                verbose,
                wait,
                wait_timeout,
                link,
                ..
            } => train_place(demos, skill, output, verbose, wait, wait_timeout, link)
                .map_err(|e| e.to_string()),
            _ => unreachable!("parsed a train command"),
        }
    }

    #[test]
    fn train_here_needs_demos_and_output_and_no_remote_flags() {
        assert_eq!(
            place(&["d.json", "--components", "3", "-o", "m.json"]),
            Ok(TrainPlace::Here {
                demos: "d.json".into(),
                output: "m.json".into()
            })
        );
        let err = place(&["d.json", "--components", "3"]).unwrap_err();
        assert!(err.contains("needs -o MODEL.json"), "{err}");
        let err = place(&[
            "d.json",
            "--components",
            "3",
            "-o",
            "m.json",
            "--connect",
            "tcp/1.2.3.4:7447",
            "--wait",
        ])
        .unwrap_err();
        assert!(
            err.contains("--connect, --wait only apply with --skill"),
            "{err}"
        );
    }

    #[test]
    fn train_on_the_trainer_takes_a_skill_and_link_flags() {
        let got = place(&[
            "--skill",
            "pour",
            "--components",
            "4",
            "--connect",
            "tcp/10.0.0.1:7447",
            "--connect",
            "tcp/10.0.0.2:7447",
            "--prefix",
            "lab",
            "--timeout",
            "2.5",
            "--wait",
            "-o",
            "m.json",
        ])
        .unwrap();
        let TrainPlace::Trainer { target, wait } = got else {
            panic!("not remote: {got:?}")
        };
        assert_eq!(target.skill, "pour");
        assert_eq!(target.link.connect.len(), 2);
        assert_eq!(target.link.prefix.as_deref(), Some("lab"));
        assert_eq!(target.link.timeout, Some(Duration::from_millis(2500)));
        assert_eq!(
            wait,
            Some(Wait {
                timeout: Duration::from_secs(600),
                output: Some("m.json".into())
            })
        );
        let TrainPlace::Trainer { wait, .. } =
            place(&["--skill", "pour", "--components", "4"]).unwrap()
        else {
            panic!()
        };
        assert_eq!(wait, None);
    }

    #[test]
    fn train_refuses_ambiguous_or_incomplete_requests() {
        for (args, expected) in [
            (&["--components", "3"][..], "train needs a demos file"),
            (
                &["d.json", "--skill", "pour", "--components", "3"][..],
                "not both",
            ),
            (
                &["--skill", "pour", "--components", "3", "-o", "m.json"][..],
                "-o with --skill needs --wait",
            ),
            (
                &["--skill", "pour", "--components", "3", "--verbose"][..],
                "--verbose applies to training on a demos file",
            ),
            (
                &[
                    "--skill",
                    "pour",
                    "--components",
                    "3",
                    "--wait-timeout",
                    "5",
                ][..],
                "--wait-timeout needs --wait",
            ),
            (
                &["--skill", "pour", "--components", "3", "--timeout", "0"][..],
                "need a number of seconds above 0",
            ),
        ] {
            let err = place(args).unwrap_err();
            assert!(err.contains(expected), "{args:?}: {err}");
        }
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
            let args: Vec<&str> = line.split(' ').collect();
            assert!(Cli::try_parse_from(&args).is_ok(), "{line}");
        }
        assert!(Cli::try_parse_from(["skill", "demo", "ls"]).is_err());
        assert!(Cli::try_parse_from(["skill", "demo", "rm", "--skill", "pour", "x"]).is_err());
    }
}
