//! The commands that work on files here (docs/formats.md): train on a demos file, reproduce a model
//! in a situation, select K by BIC, write synthetic demonstrations (the reach task, or one arm
//! of the paper's clapping, tracking and sweeping tasks).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use serde::Serialize;
use skillspring_model::bimanual::{bimanual_demos, bimanual_demos_oriented, Arm, BimanualTask};
use skillspring_model::gmr::CovarianceForm;
use skillspring_model::model::TrainedModel;
use skillspring_model::offline::{
    reproduce_with_relevance_axes, situation_from_file, stiffness_mismatch, ChoiceError,
    ReproduceChoices, ReproduceError,
};
use skillspring_model::select::{select, BicRow};
use skillspring_model::synthetic::{reach_demos, reach_demos_oriented, ReachTask};
use skillspring_model::train::train;
use skillspring_proto::{
    quat, DemosFile, FramesFile, InputKind, ReproFile, Rows, TrainingSettings,
};

use crate::error::CliError;
use crate::io::{read_json, read_model, write_json};
use crate::training::{KpRangeArgs, StiffnessArg, TrainingArgs, RANGE_WITHOUT_VARIABLE};

/// The Euclidean distance between two points of the same dimension.
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt()
}

/// `skill train DEMOS.json -o MODEL.json`: EM here, the log-likelihood of every iteration on
/// stderr with `verbose`.
pub fn train_here(
    demos: &Path,
    settings: &TrainingSettings,
    output: &Path,
    verbose: bool,
) -> Result<(), CliError> {
    let file: DemosFile = read_json(demos)?;
    let model = train(&file, settings, |p| {
        if verbose {
            eprintln!(
                "iteration {:>3}: mean log-likelihood {:.9}",
                p.iteration, p.log_likelihood
            );
        }
        ControlFlow::Continue(())
    })
    .map_err(|source| CliError::Train {
        path: demos.to_path_buf(),
        source,
    })?;
    write_json(output, &model.to_file())?;
    let converged = skillspring_model::train::converged(&model.info);
    eprintln!(
        "trained K={} on {} demos ({} frames, {}-D): {} EM iterations{}, mean log-likelihood {:.6}; wrote {}",
        model.gmm.components(),
        file.demos.len(),
        model.gmm.frames(),
        model.gmm.out_dim(),
        model.info.iterations,
        if converged { "" } else { ", not converged (EM stopped at max_iter)" },
        model.info.log_likelihood,
        output.display()
    );
    // Warnings the trainer's JobStatus carries too (the derivative noise one: `train.rs`).
    let few = skillspring_model::train::components_warning(file.demos.len(), settings);
    let capped = (!converged).then(|| skillspring_model::train::not_converged_warning(&model.info));
    for warning in few.iter().chain(&capped) {
        eprintln!("{warning}");
    }
    Ok(())
}

#[derive(Args)]
pub struct ReproduceArgs {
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
    /// The hand's start orientation, `x,y,z,w` (a unit quaternion within 1 %, Hamilton), at
    /// rest, for a model with orientation (docs/method.md, item 12) [default: the identity,
    /// 0,0,0,1].
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, num_args = 1)]
    q0: Option<Vec<f64>>,
    /// Time step (s); default: the demonstrations' dt.
    #[arg(long)]
    dt: Option<f64>,
    /// Number of steps; default: the length of the longest demonstration.
    #[arg(long)]
    steps: Option<usize>,
    /// Constant gains (kp, kv of the model) or stiffness from the attractor's variability.
    #[arg(long, value_enum, default_value_t = StiffnessArg::Constant)]
    stiffness: StiffnessArg,
    #[command(flatten)]
    range: KpRangeArgs,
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
}

/// What `skill reproduce` writes: the reproduction file of docs/formats.md with the relevance per
/// axis beside its `relevance` (docs/method.md, item 8b).
#[derive(Serialize)]
struct ReproOutput<'a> {
    #[serde(flatten)]
    reproduction: &'a ReproFile,
    /// r_jd (N x P x D), docs/method.md, item 8b.
    relevance_axes: &'a [Rows],
}

#[derive(Clone, Copy, ValueEnum)]
enum CovarianceArg {
    Moment,
    Paper,
}

impl ReproduceArgs {
    fn choices(&self) -> ReproduceChoices {
        ReproduceChoices {
            dt: self.dt,
            steps: self.steps,
            variable_stiffness: self.stiffness == StiffnessArg::Variable,
            kp_min: self.range.kp_min,
            kp_max: self.range.kp_max,
            covariance: match self.covariance {
                CovarianceArg::Moment => CovarianceForm::MomentMatched,
                CovarianceArg::Paper => CovarianceForm::Paper,
            },
            samples: self.samples,
            seed: self.seed,
            noise_correlation: self.noise_correlation,
        }
    }

    /// Reproduces the model in the situation from x0 and writes the motion.
    pub fn run(self) -> Result<(), CliError> {
        let trained = read_model(&self.model)?;
        let frames_file: FramesFile = read_json(&self.frames)?;
        let mut settings = self.choices().settings(&trained).map_err(|e| {
            CliError::Usage(match e {
                ChoiceError::RangeWithoutVariable => RANGE_WITHOUT_VARIABLE.into(),
                ChoiceError::Invalid(e) => e.to_string(),
            })
        })?;
        if let Some(warning) = stiffness_mismatch(&trained.info.settings, settings.stiffness) {
            eprintln!("warning: {warning}");
        }
        let d = trained.gmm.out_dim();
        if self.x0.len() != d {
            return Err(CliError::Usage(format!(
                "--x0 has {} numbers but the model is {d}-D",
                self.x0.len()
            )));
        }
        settings.q0 = self.start_orientation(&trained)?;
        let frames_error = |source| CliError::Reproduce {
            path: self.frames.clone(),
            source,
        };
        let situation =
            situation_from_file(&frames_file, &trained, settings.steps).map_err(frames_error)?;
        let reproduction = reproduce_with_relevance_axes(&trained, &situation, &self.x0, &settings)
            .map_err(|source| match source {
                // Settings from the command line, not the frames file.
                ReproduceError::Steps | ReproduceError::Samples | ReproduceError::Dt(_) => {
                    CliError::Usage(source.to_string())
                }
                source => frames_error(source),
            })?;
        let repro = &reproduction.file;
        write_json(
            &self.output,
            &ReproOutput {
                reproduction: repro,
                relevance_axes: &reproduction.relevance_axes,
            },
        )?;
        let last = repro.x.last().expect("steps >= 1");
        let goal = repro.attractor.last().expect("steps >= 1");
        eprintln!(
            "reproduced {} steps of {} s from x0 = {:?}: ends at {:?}, {:.4} from the attractor's end; wrote {}",
            settings.steps,
            settings.dt,
            self.x0,
            last.iter().map(|v| (v * 1e4).round() / 1e4).collect::<Vec<_>>(),
            distance(last, goal),
            self.output.display()
        );
        if let Some(warning) = far_start_warning(&self.x0, &repro.attractor, &repro.x) {
            eprintln!("{warning}");
        }
        Ok(())
    }
}

impl ReproduceArgs {
    /// `--q0`, checked: four numbers within 1 % of unit norm, for a model with orientation.
    fn start_orientation(&self, trained: &TrainedModel) -> Result<Option<[f64; 4]>, CliError> {
        let Some(q0) = &self.q0 else {
            return Ok(None);
        };
        if !trained.gmm.has_orientation() {
            return Err(CliError::Usage(format!(
                "--q0: the model {} has no orientation (its demos carried no q)",
                self.model.display()
            )));
        }
        quat::given_quaternion(q0)
            .map(Some)
            .map_err(|e| CliError::Usage(format!("--q0 {e}")))
    }
}

/// A warning when the plan's first attractor is far from `x0`: the motion starts with a pull
/// of kp times that distance, as when a poor model (few demos per component, EM at the cap)
/// or a start unlike the demos' puts the attractor elsewhere. Far: more than
/// `FAR_START_SHARE` (proto's `files`) of the largest distance of the planned path `x` from `x0`.
pub fn far_start_warning(x0: &[f64], attractor: &Rows, x: &Rows) -> Option<String> {
    let first = distance(attractor.first()?, x0);
    let extent = x.iter().map(|p| distance(p, x0)).fold(0.0, f64::max);
    let share = skillspring_proto::FAR_START_SHARE;
    (first > share * extent && first > 0.0).then(|| {
        format!(
            "warning: the plan's first attractor is {first:.4} from x0, more than {}% of how far \
             the motion goes ({extent:.4}): it starts with a pull toward a point away from x0; \
             start nearer the demos' starts in this situation, or check the model (few demos per \
             component, EM not converged)",
            share * 100.0
        )
    })
}

#[derive(Args)]
pub struct SelectArgs {
    demos: PathBuf,
    /// Range of K, `FROM..TO` (inclusive) or a single K.
    #[arg(long, value_parser = parse_range)]
    components: (usize, usize),
    #[command(flatten)]
    training: TrainingArgs,
    /// Print JSON rows instead of a table.
    #[arg(long)]
    json: bool,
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

impl SelectArgs {
    /// Trains every K of the range and prints the BIC table, or JSON rows.
    pub fn run(self) -> Result<(), CliError> {
        let file: DemosFile = read_json(&self.demos)?;
        let (from, to) = self.components;
        let rows = select(&file, &self.training.settings(from)?, from..=to);
        let best = rows
            .iter()
            .filter_map(|r| r.result.as_ref().ok().map(|f| (r.components, f.bic)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if self.json {
            print_json_rows(&rows);
        } else {
            print_table(&rows, best.map(|b| b.0));
        }
        if best.is_none() {
            return Err(CliError::Usage(format!(
                "{}: no K in the range could be trained",
                self.demos.display()
            )));
        }
        Ok(())
    }
}

fn print_json_rows(rows: &[BicRow]) {
    for r in rows {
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
}

/// The BIC table, the lowest BIC (`best`, a K) marked.
fn print_table(rows: &[BicRow], best: Option<usize>) {
    println!(
        "{:>3}  {:>14}  {:>6}  {:>10}  {:>14}",
        "K", "mean LL", "iters", "params", "BIC"
    );
    for r in rows {
        match &r.result {
            Ok(f) => println!(
                "{:>3}  {:>14.6}  {:>6}  {:>10}  {:>14.3}{}",
                r.components,
                f.log_likelihood,
                f.iterations,
                f.parameters,
                f.bic,
                if best == Some(r.components) {
                    "  <- lowest"
                } else {
                    ""
                }
            ),
            Err(e) => println!("{:>3}  {e}", r.components),
        }
    }
}

#[derive(Args)]
pub struct SynthArgs {
    /// reach: "reach the goal frame along its x axis" (frames start, goal, distractor).
    /// clap, track, sweep: one arm of the paper's bimanual tasks (Section III; frames box,
    /// torso, other_hand).
    #[arg(long, value_enum, default_value_t = TaskArg::Reach)]
    task: TaskArg,
    /// clap, track, sweep: the arm whose hand the file holds (its third frame is the other
    /// hand) [default: right]. The same --seed gives the same scenes for both arms.
    #[arg(long, value_enum)]
    arm: Option<ArmArg>,
    /// reach: D, 2 or 3 [default: 3]. The bimanual tasks are 3-D.
    #[arg(long)]
    dim: Option<usize>,
    /// Number of demonstrations [default: reach 6, clap 5, track 1 (one continuous
    /// demonstration of 40 s), sweep 6].
    #[arg(long)]
    demos: Option<usize>,
    /// reach: samples per demo [default: 200]. The bimanual tasks have their own length
    /// (clap 2 s, track 40 s, sweep 6 s).
    #[arg(long)]
    samples: Option<usize>,
    /// reach: leave out the third, irrelevant frame.
    #[arg(long)]
    no_distractor: bool,
    /// Also write the hand's orientation (`q`, unit quaternions x y z w; the positions and
    /// frames are the same as without, but for the other hand's frame, which turns with that
    /// hand's q, as a robot measures its other wrist): track, the tool axis (the hand's local z) points at
    /// the box while the hand points, a rest orientation otherwise; sweep, along the broom;
    /// clap, along the fingers; reach (3-D), from the start frame's orientation to the goal's.
    #[arg(long)]
    orientation: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(short = 'o', long = "output")]
    output: PathBuf,
}

#[derive(Clone, Copy, ValueEnum, PartialEq)]
enum TaskArg {
    Reach,
    Clap,
    Track,
    Sweep,
}

#[derive(Clone, Copy, ValueEnum)]
enum ArmArg {
    Left,
    Right,
}

impl SynthArgs {
    /// Writes the synthetic demonstrations.
    pub fn run(self) -> Result<(), CliError> {
        let task = match self.task {
            TaskArg::Reach => return self.run_reach(),
            TaskArg::Clap => BimanualTask::Clap,
            TaskArg::Track => BimanualTask::Track,
            TaskArg::Sweep => BimanualTask::Sweep,
        };
        let mut reach_only = vec![];
        if self.dim.is_some_and(|d| d != 3) {
            reach_only.push("--dim");
        }
        if self.samples.is_some() {
            reach_only.push("--samples");
        }
        if self.no_distractor {
            reach_only.push("--no-distractor");
        }
        if !reach_only.is_empty() {
            return Err(CliError::Usage(format!(
                "only --task reach takes {}",
                reach_only.join(", ")
            )));
        }
        let demos = self.demos.unwrap_or(task.default_demos());
        if demos == 0 {
            return Err(CliError::Usage("synth needs --demos >= 1".into()));
        }
        let (arm, arm_name) = match self.arm.unwrap_or(ArmArg::Right) {
            ArmArg::Left => (Arm::Left, "left"),
            ArmArg::Right => (Arm::Right, "right"),
        };
        let file = if self.orientation {
            bimanual_demos_oriented(task, arm, demos, self.seed)
        } else {
            bimanual_demos(task, arm, demos, self.seed)
        };
        write_json(&self.output, &file)?;
        let input = if task.input() == InputKind::Task {
            " --input task --init kmeans"
        } else {
            ""
        };
        eprintln!(
            "wrote {demos} demonstrations of the {arm_name} arm ({} samples each, frames {}) to {}; train with `skill train {} --components {}{input}`",
            file.demos[0].x.len(),
            file.frames.join(", "),
            self.output.display(),
            self.output.display(),
            task.components(),
        );
        Ok(())
    }

    fn run_reach(self) -> Result<(), CliError> {
        let dim = self.dim.unwrap_or(3);
        let demos = self.demos.unwrap_or(6);
        let samples = self.samples.unwrap_or(200);
        if self.arm.is_some() {
            return Err(CliError::Usage(
                "--arm applies to the bimanual tasks (--task clap|track|sweep)".into(),
            ));
        }
        if !(2..=3).contains(&dim) || demos == 0 || samples < 2 {
            return Err(CliError::Usage(
                "synth needs --dim 2 or 3, --demos >= 1 and --samples >= 2".into(),
            ));
        }
        let task = ReachTask {
            dim,
            demos,
            samples,
            dt: 0.01,
            distractor: !self.no_distractor,
            seed: self.seed,
        };
        let file = if self.orientation {
            reach_demos_oriented(&task).ok_or_else(|| {
                CliError::Usage(
                    "--orientation needs --dim 3 (quaternions are 3-D rotations)".into(),
                )
            })?
        } else {
            reach_demos(&task)
        };
        write_json(&self.output, &file)?;
        eprintln!(
            "wrote {demos} synthetic {dim}-D demonstrations of {samples} samples to {}",
            self.output.display()
        );
        Ok(())
    }
}
