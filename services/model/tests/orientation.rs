//! Skills with orientation on generated data (docs/method.md, item 12): reach and turn to a goal
//! frame, learnt from demos with 2 frames (start, goal) and K = 4, reproduced in new situations
//! where both frames are rotated; the reproduction moves with its frames; and q ↔ −q in the data
//! changes nothing.

// k indexes x, y, z of several arrays at once.
#![allow(clippy::needless_range_loop)]

use std::ops::ControlFlow;

use skillspring_model::frame::Frame;
use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::rng::Rng;
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::{quat, Demo, DemosFile, FrameMatrix, FrameOffset, FrameSpec, InitKind};
use skillspring_proto::{ReproFile, TrainingSettings};

const SAMPLES: usize = 200;
const DT: f64 = 0.01;
const DEMOS: usize = 16;

/// A frame: rotation (quaternion) and origin.
#[derive(Clone, Copy, Debug)]
struct Pose {
    q: [f64; 4],
    b: [f64; 3],
}

impl Pose {
    fn random(rng: &mut Rng, spread: f64, centre: [f64; 3]) -> Pose {
        let axis = [rng.normal(), rng.normal(), rng.normal()];
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let angle = spread * (rng.uniform() - 0.5) * 2.0;
        Pose {
            q: quat::exp(axis.map(|a| a / n * angle / 2.0)),
            b: [0, 1, 2].map(|k| centre[k] + 0.1 * (rng.uniform() - 0.5)),
        }
    }
    fn spec(&self) -> FrameSpec {
        let m = quat::rotation_matrix(self.q);
        FrameSpec {
            a: FrameMatrix::Constant((0..3).map(|r| m[3 * r..3 * r + 3].to_vec()).collect()),
            b: FrameOffset::Constant(self.b.to_vec()),
        }
    }
    fn frame(&self) -> Frame {
        let m = quat::rotation_matrix(self.q);
        Frame {
            a: nalgebra::DMatrix::from_row_slice(3, 3, &m),
            b: nalgebra::DVector::from_column_slice(&self.b),
        }
    }
    /// `motion ∘ self`.
    fn moved_by(&self, motion: &Pose) -> Pose {
        let b = quat::rotate(motion.q, self.b);
        Pose {
            q: quat::mul(motion.q, self.q),
            b: [0, 1, 2].map(|k| b[k] + motion.b[k]),
        }
    }
}

/// Minimum jerk from 0 to 1.
fn blend(s: f64) -> f64 {
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// The hand's rest orientation in the start frame, and its orientation in the goal frame at
/// the end: the hand ends aligned with the goal frame.
const START_LOCAL: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// A demo from the start frame's origin to the goal frame's, turning from the start frame's
/// orientation to the goal's; `noise` m on positions and rad on orientations, and the sign of
/// q flipped at random samples when `flips`.
fn demo(rng: &mut Rng, start: &Pose, goal: &Pose, noise: f64, flips: bool) -> Demo {
    let q_start = quat::mul(start.q, START_LOCAL);
    let (mut x, mut q) = (Vec::new(), Vec::new());
    for n in 1..=SAMPLES {
        let s = blend(n as f64 / SAMPLES as f64);
        x.push(
            (0..3)
                .map(|k| start.b[k] + s * (goal.b[k] - start.b[k]) + noise * rng.normal())
                .collect(),
        );
        let turn = quat::slerp(q_start, goal.q, s);
        let wobble = quat::exp([0, 1, 2].map(|_| 0.5 * noise * rng.normal()));
        let mut sample = quat::mul(turn, wobble);
        // Every third sample, without drawing: the same random numbers as without flips.
        if flips && n % 3 == 0 {
            sample = sample.map(|v| -v);
        }
        q.push(sample.to_vec());
    }
    Demo {
        t: None,
        x,
        dx: None,
        ddx: None,
        input: None,
        q: Some(q),
        frames: vec![start.spec(), goal.spec()],
    }
}

fn demos(noise: f64, flips: bool) -> DemosFile {
    let mut rng = Rng::seed(7);
    let demos = (0..DEMOS)
        .map(|_| {
            let start = Pose::random(&mut rng, 0.8, [0.0, 0.0, 0.0]);
            let goal = Pose::random(&mut rng, 1.2, [0.4, 0.2, 0.1]);
            demo(&mut rng, &start, &goal, noise, flips)
        })
        .collect();
    DemosFile {
        dt: DT,
        frames: vec!["start".into(), "goal".into()],
        demos,
    }
}

fn settings(noise: f64) -> TrainingSettings {
    TrainingSettings {
        init: InitKind::Kbins,
        // Noisy positions need their derivatives smoothed (forward differences of 2 mm swing
        // ddx/kp by decimetres): without, the position-only skill ends 55 mm off, with a
        // 0.05 s window 37 mm, with 0.1 s 4 mm.
        smooth: (noise > 0.0).then_some(0.1),
        ..TrainingSettings::with_components(4)
    }
}

fn trained(noise: f64, flips: bool) -> TrainedModel {
    let file = demos(noise, flips);
    let model = train(&file, &settings(noise), |_| ControlFlow::Continue(())).unwrap();
    println!(
        "noise {noise}: EM {} iterations, mean log-likelihood {:.3}",
        model.info.iterations, model.info.log_likelihood
    );
    model
}

fn run(model: &TrainedModel, start: &Pose, goal: &Pose) -> ReproFile {
    let situation = Situation::fixed([start.frame(), goal.frame()]);
    let settings = ReproduceSettings {
        steps: SAMPLES + 100,
        q0: Some(quat::mul(start.q, START_LOCAL)),
        ..ReproduceSettings::for_model(model)
    };
    reproduce(model, &situation, &start.b, &settings).unwrap()
}

fn q_of(row: &[f64]) -> [f64; 4] {
    [row[0], row[1], row[2], row[3]]
}

/// The angle (rad) between two rotations.
fn angle(a: [f64; 4], b: [f64; 4]) -> f64 {
    let l = quat::logmap(a, b);
    2.0 * (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt()
}

/// Reach and turn: in new situations with both frames rotated, the hand ends within 3° of the
/// goal frame's orientation (and `reach` m of its origin), along smooth paths.
fn reaches_and_turns(noise: f64, reach: f64) {
    let model = trained(noise, false);
    let mut rng = Rng::seed(99);
    for case in 0..4 {
        let start = Pose::random(&mut rng, 0.8, [0.05, -0.05, 0.0]);
        let goal = Pose::random(&mut rng, 1.2, [0.35, 0.25, 0.15]);
        let r = run(&model, &start, &goal);
        let q = r.q.as_ref().unwrap();
        let end = q_of(q.last().unwrap());
        let turned = angle(end, goal.q);
        let x = r.x.last().unwrap();
        let dist = (0..3)
            .map(|k| (x[k] - goal.b[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        let attractor = r.q_attractor.as_ref().unwrap();
        let jump = attractor
            .windows(2)
            .map(|w| angle(q_of(&w[0]), q_of(&w[1])))
            .fold(0.0, f64::max);
        let step = q
            .windows(2)
            .map(|w| angle(q_of(&w[0]), q_of(&w[1])))
            .fold(0.0, f64::max);
        let at = attractor
            .windows(2)
            .position(|w| angle(q_of(&w[0]), q_of(&w[1])) == jump)
            .unwrap_or(0);
        println!(
            "noise {noise}, case {case}: q̂ jumps most at step {at}; end {:.2}° from the goal's orientation, {:.1} mm from its origin; largest step of q̂ {:.2}°, of q {:.2}°",
            turned.to_degrees(),
            dist * 1e3,
            jump.to_degrees(),
            step.to_degrees()
        );
        // The orientation's relevance: the start frame's at the start, the goal's at the end.
        let relevance = r.q_relevance.as_ref().unwrap();
        let (first, last) = (&relevance[0], relevance.last().unwrap());
        println!(
            "  orientation relevance (start, goal): first step {:.2} {:.2}, last {:.2} {:.2}",
            first[0], first[1], last[0], last[1]
        );
        assert!(
            first[0] > 0.5 && last[1] > 0.9,
            "case {case}: {first:?} {last:?}"
        );
        assert!(
            turned < 3f64.to_radians(),
            "case {case}: {}°",
            turned.to_degrees()
        );
        assert!(dist < reach, "case {case}: {dist} m");
        // Smooth: the hand turns at most ~1.1° a step (a turn of up to ~2 rad over 200 steps
        // at minimum jerk), its attractor leads it at up to a few degrees a step (as the
        // position's attractor leads the hand by centimetres), and neither path's components
        // change sign between steps (q and −q are one rotation, but a plot would jump).
        assert!(jump < 5f64.to_radians() && step < 1.5f64.to_radians());
        for path in [q, attractor] {
            assert!(path
                .windows(2)
                .all(|w| (0..4).map(|k| w[0][k] * w[1][k]).sum::<f64>() > 0.0));
        }
    }
}

#[test]
fn reaches_and_turns_to_rotated_goals() {
    reaches_and_turns(0.0, 0.005);
}

#[test]
/// 2 mm of noise on the positions and 1 mrad on the orientations: the orientation is as good,
/// the position within 2.5 cm.
fn reaches_and_turns_from_noisy_demos() {
    reaches_and_turns(0.002, 0.025);
}

/// Rotating and translating every frame, x0 and q0 rotates and translates the reproduction,
/// to 1e-9.
#[test]
fn the_reproduction_moves_with_its_situation() {
    let model = trained(0.0, false);
    let mut rng = Rng::seed(5);
    let start = Pose::random(&mut rng, 1.0, [0.0, 0.0, 0.0]);
    let goal = Pose::random(&mut rng, 1.0, [0.4, 0.2, 0.1]);
    let motion = Pose {
        q: quat::exp([0.4, -0.9, 0.3]),
        b: [0.7, -0.3, 1.1],
    };
    let a = run(&model, &start, &goal);
    let b = run(&model, &start.moved_by(&motion), &goal.moved_by(&motion));
    let mut worst: f64 = 0.0;
    for n in 0..a.x.len() {
        let x = quat::rotate(motion.q, [a.x[n][0], a.x[n][1], a.x[n][2]]);
        for k in 0..3 {
            worst = worst.max((x[k] + motion.b[k] - b.x[n][k]).abs());
        }
        let qa = quat::mul(motion.q, q_of(&a.q.as_ref().unwrap()[n]));
        worst = worst.max(angle(qa, q_of(&b.q.as_ref().unwrap()[n])));
        let ha = quat::mul(motion.q, q_of(&a.q_attractor.as_ref().unwrap()[n]));
        worst = worst.max(angle(ha, q_of(&b.q_attractor.as_ref().unwrap()[n])));
        // The tangent covariance is in body coordinates: unchanged.
        for (ra, rb) in a.q_cov.as_ref().unwrap()[n]
            .iter()
            .zip(&b.q_cov.as_ref().unwrap()[n])
        {
            for (va, vb) in ra.iter().zip(rb) {
                worst = worst.max((va - vb).abs());
            }
        }
    }
    println!("moved situation: largest difference {worst:.1e}");
    assert!(worst < 1e-9, "{worst}");
}

/// Flipping the sign of quaternions in the data (q and −q are one rotation) gives the same
/// model, up to q ↔ −q, and the same reproduction.
#[test]
fn the_sign_of_the_data_quaternions_changes_nothing() {
    let plain = trained(0.0, false);
    let flipped = trained(0.0, true);
    let (a, b) = (&plain.gmm, &flipped.gmm);
    let mut worst: f64 = 0.0;
    for i in 0..a.components() {
        worst = worst.max((a.priors[i] - b.priors[i]).abs());
        for j in 0..a.frames() {
            let (qa, qb) = (
                a.mu_q.as_ref().unwrap()[i][j],
                b.mu_q.as_ref().unwrap()[i][j],
            );
            worst = worst.max(angle(qa, qb));
            worst = worst.max((&a.mu[i][j] - &b.mu[i][j]).amax());
            worst = worst.max((&a.sigma[i][j] - &b.sigma[i][j]).amax());
        }
    }
    let mut rng = Rng::seed(3);
    let start = Pose::random(&mut rng, 1.0, [0.0, 0.0, 0.0]);
    let goal = Pose::random(&mut rng, 1.0, [0.4, 0.2, 0.1]);
    let (ra, rb) = (run(&plain, &start, &goal), run(&flipped, &start, &goal));
    for n in 0..ra.x.len() {
        worst = worst.max(angle(
            q_of(&ra.q.as_ref().unwrap()[n]),
            q_of(&rb.q.as_ref().unwrap()[n]),
        ));
        for k in 0..3 {
            worst = worst.max((ra.x[n][k] - rb.x[n][k]).abs());
        }
    }
    println!("flipped signs: largest difference {worst:.1e}");
    assert!(worst < 1e-9, "{worst}");
}

/// A model with orientation survives its file: the same Gaussians after JSON and back.
#[test]
fn a_model_with_orientation_round_trips_through_its_file() {
    let model = trained(0.0, false);
    let json = serde_json::to_string(&model.to_file()).unwrap();
    let back = TrainedModel::from_file(&serde_json::from_str(&json).unwrap()).unwrap();
    assert!(
        back.gmm == model.gmm,
        "the model changed on its way through the file"
    );
    // A file whose sigma lacks the orientation block, or whose mu_q is not unit, is refused.
    let mut file = model.to_file();
    file.sigma[0][0].pop();
    let err = TrainedModel::from_file(&file).unwrap_err().to_string();
    assert!(err.contains("sigma[i][j]"), "{err}");
    let mut file = model.to_file();
    file.mu_q.as_mut().unwrap()[1][0] = [0.0, 0.0, 0.0, 1.2];
    let err = TrainedModel::from_file(&file).unwrap_err().to_string();
    assert!(err.contains("mu_q of component 1, frame 0"), "{err}");
    let mut file = model.to_file();
    file.mu_q.as_mut().unwrap()[0][1] = [f64::NAN, 0.0, 0.0, 1.0];
    let err = TrainedModel::from_file(&file).unwrap_err().to_string();
    assert!(err.contains("mu_q of component 0, frame 1"), "{err}");
}

fn refusal(edit: impl FnOnce(&mut DemosFile)) -> String {
    let mut file = demos(0.0, false);
    edit(&mut file);
    train(&file, &settings(0.0), |_| ControlFlow::Continue(()))
        .unwrap_err()
        .to_string()
}

/// Bad orientations are refused, naming the demo and sample; so are demos that mix with and
/// without q, and frames that scale or reflect.
#[test]
fn bad_orientations_are_refused_with_where_and_why() {
    fn q(f: &mut DemosFile, demo: usize) -> &mut [Vec<f64>] {
        f.demos[demo].q.as_mut().unwrap()
    }
    let err = refusal(|f| q(f, 2)[17] = vec![0.0, 0.0, 0.0, 1.02]);
    assert!(
        err.contains("demo 2") && err.contains("q sample 17") && err.contains("norm"),
        "{err}"
    );
    let err = refusal(|f| q(f, 1)[3][0] = f64::NAN);
    assert!(
        err.contains("demo 1") && err.contains("q sample 3"),
        "{err}"
    );
    let err = refusal(|f| q(f, 0)[5] = vec![0.0; 4]);
    assert!(err.contains("q sample 5") && err.contains("zero"), "{err}");
    let err = refusal(|f| q(f, 0)[5] = vec![0.0, 1.0]);
    assert!(err.contains("q sample 5 has 2 entries"), "{err}");
    let err = refusal(|f| f.demos[3].q = None);
    assert!(
        err.contains("demo 0 carries q") && err.contains("demo 3 does not"),
        "{err}"
    );
    let err = refusal(|f| {
        f.demos[4].frames[1].a = FrameMatrix::Constant(vec![
            vec![2.0, 0.0, 0.0],
            vec![0.0, 2.0, 0.0],
            vec![0.0, 0.0, 2.0],
        ])
    });
    assert!(
        err.contains("demo 4") && err.contains("frame 1 (goal)") && err.contains("rotation"),
        "{err}"
    );
    let err = refusal(|f| {
        f.demos[4].frames[0].a = FrameMatrix::Constant(vec![
            vec![-1.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ])
    });
    assert!(err.contains("reflects"), "{err}");
}

/// Variable rotational stiffness follows the orientation's precision (docs/method.md, items 7
/// and 12): K_o^P within [kp_min, kp_max], stiffer where q̂'s covariance is smaller.
#[test]
fn rotational_stiffness_follows_the_orientations_precision() {
    use skillspring_model::stiffness::Stiffness;
    use skillspring_model::{Reproducer, ReproducerOptions};
    let model = trained(0.0, false);
    let (kp_min, kp_max) = (50.0, 400.0);
    let options = ReproducerOptions {
        stiffness: Stiffness::Variable { kp_min, kp_max },
        ..ReproducerOptions::constant(model.info.kp, model.info.kv)
    };
    let mut reproducer = Reproducer::new(&model.gmm, options).unwrap();
    let mut rng = Rng::seed(99);
    let start = Pose::random(&mut rng, 0.8, [0.05, -0.05, 0.0]);
    let goal = Pose::random(&mut rng, 1.2, [0.35, 0.25, 0.15]);
    reproducer.set_frame(0, &start.frame()).unwrap();
    reproducer.set_frame(1, &goal.frame()).unwrap();
    let mut figures = Vec::new();
    for t in [0.3, 1.0, 1.9] {
        reproducer
            .tick_oriented(&[t], &start.b, &[0.0; 3], start.q, [0.0; 3])
            .unwrap();
        let o = reproducer.orientation_command().unwrap();
        let k = o.kp.clone().symmetric_eigen().eigenvalues;
        let spread = o.cov.clone().symmetric_eigen().eigenvalues.max();
        println!(
            "t = {t}: K_o^P eigenvalues {:.0} .. {:.0}, largest q̂ variance {spread:.1e} rad²",
            k.min(),
            k.max()
        );
        assert!(k.min() >= kp_min - 1e-9 && k.max() <= kp_max + 1e-9);
        figures.push((spread, k.max()));
    }
    // Where q̂ is surest (the end, at the goal), the spring is stiffest.
    let surest = figures.iter().min_by(|a, b| a.0.total_cmp(&b.0)).unwrap();
    let stiffest = figures.iter().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    assert_eq!(surest, stiffest, "{figures:?}");
}

/// Variable stiffness (docs/method.md, item 7) trains with orientation too: the refits solve the
/// position's attractor for the gains of the position's marginal, and EM refits position and
/// orientation together. Reproduced with those gains in each demo's own situation, the skill
/// follows the demo more closely than the model trained for constant gains does with them, and
/// still ends within 3° of the demo's last orientation.
#[test]
fn variable_stiffness_trains_with_orientation_and_follows_the_demos() {
    use skillspring_model::stiffness::Stiffness;
    use skillspring_proto::KpRange;
    let (kp_min, kp_max) = (50.0, 200.0);
    let variable = TrainingSettings {
        variable_stiffness: Some(KpRange { kp_min, kp_max }),
        ..settings(0.0)
    };
    let file = demos(0.0, false);
    let models = [
        (
            "variable",
            train(&file, &variable, |_| ControlFlow::Continue(())).unwrap(),
        ),
        ("constant", trained(0.0, false)),
    ];
    // The demos' own situations, drawn as `demos` draws them.
    let mut rng = Rng::seed(7);
    let mut worst = [0.0f64; 2];
    for case in 0..4 {
        let start = Pose::random(&mut rng, 0.8, [0.0, 0.0, 0.0]);
        let goal = Pose::random(&mut rng, 1.2, [0.4, 0.2, 0.1]);
        let shown = demo(&mut rng, &start, &goal, 0.0, false);
        assert_eq!(shown.x, file.demos[case].x, "the same draws as the file's");
        let q = shown.q.as_ref().unwrap();
        for (m, (name, model)) in models.iter().enumerate() {
            let situation = Situation::fixed([start.frame(), goal.frame()]);
            let settings = ReproduceSettings {
                steps: shown.x.len(),
                q0: Some(q_of(&q[0])),
                stiffness: Stiffness::Variable { kp_min, kp_max },
                ..ReproduceSettings::for_model(model)
            };
            let r = reproduce(model, &situation, &shown.x[0], &settings).unwrap();
            let apart = (0..shown.x.len())
                .map(|n| {
                    (0..3)
                        .map(|k| (r.x[n][k] - shown.x[n][k]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .fold(0.0, f64::max);
            let turned = angle(
                q_of(r.q.as_ref().unwrap().last().unwrap()),
                q_of(q.last().unwrap()),
            );
            println!(
                "demo {case}, trained for {name} gains, reproduced with variable ones: at most {:.1} mm from the demo, ending {:.2}° from its orientation",
                apart * 1e3,
                turned.to_degrees()
            );
            assert!(
                turned < 3f64.to_radians(),
                "{name}, demo {case}: {}°",
                turned.to_degrees()
            );
            worst[m] = worst[m].max(apart);
        }
    }
    assert!(
        worst[0] < worst[1],
        "largest distances (variable, constant): {worst:?}"
    );
}
