//! The TP-GMM learned from demos of "reach the goal frame along its x axis" reproduces, in new
//! goal poses, a path that ends at the new goal, arriving along the goal's x axis, and stays
//! there when run past the demos' duration; and a frame that moves at random across the demos
//! gets a low relevance.

use std::ops::ControlFlow;

use nalgebra::DVector;
use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachSituation, ReachTask};
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::{ReproFile, TrainingSettings};

const START: usize = 0;
const GOAL: usize = 1;
const DISTRACTOR: usize = 2;

fn trained(dim: usize) -> (ReachTask, TrainedModel) {
    let task = ReachTask {
        dim,
        demos: 8,
        samples: 200,
        dt: 0.01,
        distractor: true,
        seed: 1,
    };
    let demos = reach_demos(&task);
    let settings = TrainingSettings::with_components(6);
    let model = train(&demos, &settings, |_| ControlFlow::Continue(())).unwrap();
    println!(
        "{dim}-D: EM {} iterations, mean log-likelihood {:.3}",
        model.info.iterations, model.info.log_likelihood
    );
    (task, model)
}

/// What one reproduction achieved.
struct Outcome {
    /// |x_end - b_goal| (m).
    final_distance: f64,
    /// |x_end - x| at 1.5 times the demos' duration (m): motion once settled.
    late_drift: f64,
    /// cos of the angle between the last 5 cm of the path and the goal's x axis.
    approach_cosine: f64,
    /// |dx_end| (m/s).
    final_speed: f64,
    /// Mean relevance of each frame over the first 10% of the demos' duration.
    early_relevance: Vec<f64>,
    /// Mean relevance of each frame over the last 20% of the demos' duration.
    late_relevance: Vec<f64>,
    /// Mean relevance of each frame over the demos' duration.
    mean_relevance: Vec<f64>,
}

fn outcome(situation: &ReachSituation, repro: &ReproFile, demo_steps: usize) -> Outcome {
    let goal = &situation.goal;
    let x: Vec<DVector<f64>> = repro
        .x
        .iter()
        .map(|r| DVector::from_column_slice(r))
        .collect();
    let end = x.last().unwrap();
    let final_distance = (end - &goal.b).norm();
    // The last point 5 cm or more from the end: the direction of arrival.
    let from = x
        .iter()
        .rev()
        .find(|p| (*p - end).norm() >= 0.05)
        .expect("the path is longer than 5 cm");
    let arrival = (end - from).normalize();
    let approach_cosine = arrival.dot(&goal.a.column(0));
    let late_drift = (end - &x[demo_steps * 3 / 2 - 1]).norm();
    let steps = demo_steps;
    let mean = |rows: &[Vec<f64>]| {
        (0..rows[0].len())
            .map(|j| rows.iter().map(|r| r[j]).sum::<f64>() / rows.len() as f64)
            .collect()
    };
    Outcome {
        final_distance,
        late_drift,
        final_speed: DVector::from_column_slice(repro.dx.last().unwrap()).norm(),
        early_relevance: mean(&repro.relevance[..steps / 10]),
        approach_cosine,
        late_relevance: mean(&repro.relevance[steps - steps / 5..steps]),
        mean_relevance: mean(&repro.relevance[..steps]),
    }
}

fn sci(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.1e}")).collect();
    format!("[{}]", parts.join(", "))
}

fn reproduce_in_new_situations(dim: usize) -> Vec<Outcome> {
    let (task, model) = trained(dim);
    let mut settings = ReproduceSettings::for_model(&model);
    assert_eq!(settings.steps, task.samples);
    // Twice the demos' duration: the spring settles on the last attractor, and past the demos
    // the input is held at the end of their range, so the motion must stay there.
    settings.steps = task.samples * 2;
    // A seed the demos were not drawn with: goal poses EM never saw.
    let mut rng = Rng::seed(1000 + dim as u64);
    (0..8)
        .map(|_| {
            let situation = random_situation(dim, true, &mut rng);
            let x0: Vec<f64> = situation.start.b.iter().copied().collect();
            let repro = reproduce(
                &model,
                &Situation::fixed(situation.frames()),
                &x0,
                &settings,
            )
            .unwrap();
            for r in &repro.relevance {
                assert!((r.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            }
            let o = outcome(&situation, &repro, task.samples);
            println!(
                "{dim}-D: goal at {:.3?}: final distance {:.2} mm, drift since 1.5x {:.1e} mm, \
                 speed {:.1e} mm/s, approach cosine {:.4}, relevance (start, goal, distractor) \
                 mean {}, first 10% {}, last 20% {}",
                situation.goal.b.as_slice(),
                o.final_distance * 1e3,
                o.late_drift * 1e3,
                o.final_speed * 1e3,
                o.approach_cosine,
                sci(&o.mean_relevance),
                sci(&o.early_relevance),
                sci(&o.late_relevance)
            );
            o
        })
        .collect()
}

/// Measured (8 situations each): final distance 1.15-1.18 mm in 3-D and 1.26-1.27 mm in 2-D
/// (the regression's estimate at the end of the demos), 0.7 um of motion between 1.5 and 2
/// demo durations and 4e-6 mm/s left at the end, approach cosine >= 0.9966.
fn check_reaching(outcomes: &[Outcome]) {
    for (k, o) in outcomes.iter().enumerate() {
        assert!(
            o.final_distance < 3e-3,
            "situation {k}: ends {:.2} mm from the goal",
            o.final_distance * 1e3
        );
        assert!(
            o.late_drift < 1e-5,
            "situation {k}: moved {:.2} mm after 1.5 demo durations",
            o.late_drift * 1e3
        );
        assert!(
            o.final_speed < 1e-4,
            "situation {k}: still moving at {:.2} mm/s",
            o.final_speed * 1e3
        );
        assert!(
            o.approach_cosine > 0.98,
            "situation {k}: approach cosine {:.4}",
            o.approach_cosine
        );
    }
}

/// Measured over the demos' duration: the distractor's mean relevance is 9e-5 (2-D) and 3e-7
/// (3-D); the start frame holds over 0.99 of it in the first 10% of the motion, the goal frame
/// over 0.99 in the last 20%, where the distractor is below 1e-10.
fn check_relevance(outcomes: &[Outcome]) {
    for (k, o) in outcomes.iter().enumerate() {
        let (early, late) = (&o.early_relevance, &o.late_relevance);
        assert!(
            o.mean_relevance[DISTRACTOR] < 0.01,
            "situation {k}: distractor relevance {:.2e}",
            o.mean_relevance[DISTRACTOR]
        );
        assert!(
            early[START] > 0.9,
            "situation {k}: start relevance early {:.3}",
            early[START]
        );
        assert!(
            late[GOAL] > 0.9,
            "situation {k}: goal relevance late {:.3}",
            late[GOAL]
        );
        assert!(
            late[DISTRACTOR] < 1e-3 * late[GOAL],
            "situation {k}: distractor late {:.2e}",
            late[DISTRACTOR]
        );
    }
}

#[test]
fn reaching_in_new_3d_goal_poses_ends_at_the_goal_along_its_x_axis() {
    check_reaching(&reproduce_in_new_situations(3));
}

#[test]
fn reaching_in_new_2d_goal_poses_ends_at_the_goal_along_its_x_axis() {
    check_reaching(&reproduce_in_new_situations(2));
}

#[test]
fn a_frame_that_moves_randomly_across_demos_gets_low_relevance() {
    for dim in [2, 3] {
        check_relevance(&reproduce_in_new_situations(dim));
    }
}
