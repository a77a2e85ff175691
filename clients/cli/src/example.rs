//! `skill example`: the whole job on generated data, told as it happens.

use std::fs;
use std::ops::ControlFlow;
use std::path::Path;

use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachTask};
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::TrainingSettings;

use crate::error::CliError;
use crate::io::write_json;
use crate::offline::distance;

fn fmt(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.3}")).collect();
    format!("[{}]", parts.join(", "))
}

pub fn run(out: &Path, dim: usize, seed: u64) -> Result<(), CliError> {
    if !(2..=3).contains(&dim) {
        return Err(CliError::Usage(format!("--dim must be 2 or 3, got {dim}")));
    }
    fs::create_dir_all(out).map_err(|source| CliError::Write {
        path: out.to_path_buf(),
        source,
    })?;
    let task = ReachTask {
        dim,
        seed,
        ..ReachTask::default()
    };
    let demos = reach_demos(&task);
    let demos_path = out.join("reach.demos.json");
    write_json(&demos_path, &demos)?;
    println!("1. {} demonstrations of reaching a goal along its x axis ({dim}-D, {} samples each, frames: {}) -> {}", task.demos, task.samples, demos.frames.join(", "), demos_path.display());

    let settings = TrainingSettings::with_components(5);
    let model = train(&demos, &settings, |_| ControlFlow::Continue(())).map_err(|source| {
        CliError::Train {
            path: demos_path.clone(),
            source,
        }
    })?;
    let model_path = out.join("reach.model.json");
    write_json(&model_path, &model.to_file())?;
    println!(
        "2. trained a TP-GMM with K = 5 in {} EM iterations (mean log-likelihood {:.3}) -> {}",
        model.info.iterations,
        model.info.log_likelihood,
        model_path.display()
    );

    let mut rng = Rng::seed(seed.wrapping_add(1000));
    let situation = random_situation(dim, true, &mut rng);
    let frames_path = out.join("new.frames.json");
    write_json(&frames_path, &situation.frames_file())?;
    let goal: Vec<f64> = situation.goal.b.iter().copied().collect();
    println!(
        "3. a new situation: start at {}, goal at {} facing {} -> {}",
        fmt(situation.start.b.as_slice()),
        fmt(&goal),
        fmt(situation.goal.a.column(0).into_owned().as_slice()),
        frames_path.display()
    );

    let mut repro_settings = ReproduceSettings::for_model(&model);
    repro_settings.steps = model.info.steps + 100;
    repro_settings.samples = 3;
    let x0: Vec<f64> = situation.start.b.iter().map(|v| v + 0.05).collect();
    let repro = reproduce(
        &model,
        &Situation::fixed(situation.frames()),
        &x0,
        &repro_settings,
    )
    .map_err(|source| CliError::Reproduce {
        path: frames_path.clone(),
        source,
    })?;
    let repro_path = out.join("new.repro.json");
    write_json(&repro_path, &repro)?;
    let end = repro.x.last().expect("steps >= 1");
    let miss = distance(end, &goal);
    println!("4. reproduced {} steps from {} (5 cm off the start): ends at {}, {:.1} mm from the new goal -> {}", repro_settings.steps, fmt(&x0), fmt(end), miss * 1e3, repro_path.display());
    print_relevance(&model, &repro.relevance);
    println!(
        "   plus {} stochastic reproductions in the same file (`samples`)",
        repro.samples.len()
    );
    Ok(())
}

/// Step 5: the mean relevance of every frame over the first and the last third of the motion.
fn print_relevance(model: &TrainedModel, relevance: &[Vec<f64>]) {
    let mean_relevance = |range: std::ops::Range<usize>| -> Vec<f64> {
        let n = range.len() as f64;
        (0..model.gmm.frames())
            .map(|j| range.clone().map(|s| relevance[s][j]).sum::<f64>() / n)
            .collect()
    };
    let third = model.info.steps / 3;
    println!(
        "5. frame relevance ({}): first third {}, last third {}",
        model.info.frame_names.join(", "),
        fmt(&mean_relevance(0..third)),
        fmt(&mean_relevance(2 * third..model.info.steps))
    );
}
