//! Online equals offline: the 1 kHz path (`Core::step`, fed robot states and frame poses the
//! way `rt::run` feeds it) against the offline reproduction (`skill reproduce`). An offline
//! reproduction at dt = 1 ms integrates a motion in a situation whose frames move; the loop is
//! then given, tick by tick, the states that integration passed through (`x_{k}`, `dx_{k}`,
//! stamped k ms after the first) and each step's frame poses (streamed into pose slots, or
//! as the pose of the robot's second effector, or fixed), and its command must be the
//! reproduction's row k: the same input, attractor, K^P, K^V, ddx and frame relevance, to
//! 1e-9, at every one of 2500 ticks (past the end of the demonstrations, so the input clamp
//! acts too). Time, phase and task-variable inputs, each with constant and variable stiffness.
//!
//! The input is also checked against its formula (docs/formats.md: the command of step n = 1..N is
//! computed at `t_n = n dt`; docs/method.md, item 9: the phase `exp(-alpha t / tau)`), so that an
//! error shared by both paths does not pass either.

use std::collections::HashMap;
use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};
use skillspring_model::frame::frame_poses;
use skillspring_model::frame::Frame;
use skillspring_model::gmr::CovarianceForm;
use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::orientation::frame_quaternion;
use skillspring_model::rng::Rng;
use skillspring_model::stiffness::Stiffness;
use skillspring_model::synthetic::{
    random_situation, reach_demos, rotation, task_variable_demos, task_variable_settings, ReachTask,
};
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::lifecycle::OnStale;
use skillspring_proto::shm::{
    Command, EffectorCommand, RobotState, COMMAND_ACTIVE, COMMAND_ORIENTATION,
};
use skillspring_proto::wire::{FramePose, ModelMessage, WireModel};
use skillspring_proto::{
    quat, DemosFile, FrameMatrix, FrameOffset, FrameSpec, InputKind, ReproFile, TrainingSettings,
};
use skillspring_reproducer::core::{rotation_of, Core, CoreConfig, Run, Shared, TelemetryRecord};
use skillspring_reproducer::prepare::{pose_words, prepare, Arrival, Binding, Slots};
use skillspring_test_support::max_abs_diff;

const PERIOD_NS: u64 = 1_000_000;
const DT: f64 = 1e-3;
/// 2.5 s: half a second past the demonstrations' 2 s (time and phase inputs clamp there).
const STEPS: usize = 2500;
const TOLERANCE: f64 = 1e-9;
/// The first state's timestamp (0 would read as "no state yet").
const T0_NS: u64 = 5_000_000_000;

/// Where the loop takes frame j's pose from, for the test's driver.
#[derive(Clone, Copy)]
enum Source {
    /// Written into the frame's pose slot before every tick (once when constant).
    Stream { slot: usize },
    /// The pose of the robot's effector 1 in the state (orientation as a quaternion).
    Effector,
    /// Bound at start (`--frame NAME=fixed`).
    Fixed,
}

/// One fixed situation: the model, its frames' poses per step and their sources.
struct Case {
    name: &'static str,
    model: TrainedModel,
    bindings: HashMap<String, Binding>,
    input_frame: Option<&'static str>,
    sources: Vec<Source>,
    /// `frames[j][n]` (one pose when constant).
    frames: Vec<Vec<Frame>>,
    /// Effector 1's quaternion per step, for an `Effector` frame.
    quaternions: Vec<[f64; 4]>,
    /// Task variables per step.
    input: Option<Vec<DVector<f64>>>,
    x0: Vec<f64>,
}

fn frame_from_rows(a: &[f64; 9], b: &[f64; 3]) -> Frame {
    Frame {
        a: DMatrix::from_row_slice(3, 3, a),
        b: DVector::from_column_slice(b),
    }
}

/// The reaching skill (D = 3, frames start, goal, distractor) driven by time or phase. In the
/// situation, `start` stays put (streamed once), `goal` turns and slides (streamed every
/// tick) and `distractor` is the robot's other hand, moving (effector 1 of the state).
fn reach_case(name: &'static str, input: InputKind) -> Case {
    reach_case_with(name, input, false)
}

/// The hand's orientation along a reaching demo: from the start frame's rotation to the goal
/// frame's, at the pace of the motion (docs/method.md, item 12).
fn with_orientation(demos: &mut DemosFile) {
    for demo in &mut demos.demos {
        let n = demo.x.len();
        let rotations = |j: usize| -> Vec<[f64; 4]> {
            frame_poses(&demo.frames[j], 3, n)
                .unwrap()
                .iter()
                .map(|f| frame_quaternion(&f.a).unwrap())
                .collect()
        };
        let (start, goal) = (rotations(0), rotations(1));
        let q = (0..n)
            .map(|k| quat::slerp(start[k], goal[k], k as f64 / (n - 1) as f64).to_vec())
            .collect();
        demo.q = Some(q);
    }
}

/// [`reach_case`], with the orientation learnt too when `oriented`.
fn reach_case_with(name: &'static str, input: InputKind, oriented: bool) -> Case {
    let mut demos = reach_demos(&ReachTask {
        dim: 3,
        demos: 5,
        samples: 200,
        dt: 0.01,
        distractor: true,
        seed: 4,
    });
    if oriented {
        with_orientation(&mut demos);
    }
    let settings = TrainingSettings {
        input,
        ..TrainingSettings::with_components(5)
    };
    let model = train(&demos, &settings, |_| ControlFlow::Continue(())).unwrap();
    let base = random_situation(3, true, &mut Rng::seed(11));
    let goal: Vec<Frame> = (0..STEPS)
        .map(|n| {
            let s = n as f64 / STEPS as f64;
            let mut b = base.goal.b.clone();
            b[0] += 0.15 * s;
            b[1] += 0.1 * (3.0 * s).sin();
            Frame {
                a: rotation(3, 0.4 * s, (0.1 * s, -0.05 * s)),
                b,
            }
        })
        .collect();
    let quaternions: Vec<[f64; 4]> = (0..STEPS)
        .map(|n| {
            let half = 0.5 * (1.5 * n as f64 / STEPS as f64);
            [0.1, 0.0, half.sin(), half.cos()]
        })
        .collect();
    let distractor = (0..STEPS)
        .map(|n| {
            let s = n as f64 / STEPS as f64;
            frame_from_rows(
                &rotation_of(&quaternions[n]),
                &[0.5 - 0.3 * s, 0.2, 0.1 * s],
            )
        })
        .collect();
    Case {
        name,
        model,
        bindings: [("distractor".to_string(), Binding::Effector(1))].into(),
        input_frame: None,
        // `Slots` gives streamed frames slots in the model's frame order.
        sources: vec![
            Source::Stream { slot: 0 },
            Source::Stream { slot: 1 },
            Source::Effector,
        ],
        frames: vec![vec![base.start.clone()], goal, distractor],
        quaternions,
        input: None,
        x0: base.start.b.iter().copied().collect(),
    }
}

/// A skill driven by a task variable (D = 2, [`task_variable_demos`]): the hand holds
/// `[o, 0.5 o^2]` in the world,
/// `o` being the position along x of an `object` frame that also turns with o. `world` is a
/// fixed frame, turned and shifted. The reproduction sweeps the object from -1.3 to 1.3,
/// beyond the demonstrated [-1, 1] at both ends (the input clamp).
fn task_case(name: &'static str) -> Case {
    let world_a = rotation(2, 0.3, (0.0, 0.0));
    let world_b = [0.2, -0.1];
    let object = |o: f64| Frame {
        a: rotation(2, 0.5 * o, (0.0, 0.0)),
        b: DVector::from_column_slice(&[o, 0.3 + 0.1 * o]),
    };
    let moving = |frames: &[Frame]| FrameSpec {
        a: FrameMatrix::Moving(frames.iter().map(Frame::a_rows).collect()),
        b: FrameOffset::Moving(
            frames
                .iter()
                .map(|f| f.b.iter().copied().collect())
                .collect(),
        ),
    };
    let world = FrameSpec {
        a: FrameMatrix::Constant(
            Frame {
                a: world_a.clone(),
                b: DVector::zeros(2),
            }
            .a_rows(),
        ),
        b: FrameOffset::Constant(world_b.to_vec()),
    };
    let file = task_variable_demos(&["world", "object"], |o| {
        let objects: Vec<Frame> = o.iter().map(|&o| object(o)).collect();
        vec![world.clone(), moving(&objects)]
    });
    let model = train(&file, &task_variable_settings(5), |_| {
        ControlFlow::Continue(())
    })
    .unwrap();
    let sweep: Vec<f64> = (0..STEPS)
        .map(|n| -1.3 + 2.6 * n as f64 / (STEPS - 1) as f64)
        .collect();
    let mut fixed_a = [0.0; 9];
    for r in 0..2 {
        for c in 0..2 {
            fixed_a[r * 3 + c] = world_a[(r, c)];
        }
    }
    fixed_a[8] = 1.0;
    Case {
        name,
        model,
        bindings: [(
            "world".to_string(),
            Binding::Fixed {
                a: fixed_a,
                b: [world_b[0], world_b[1], 0.0],
            },
        )]
        .into(),
        input_frame: Some("object"),
        sources: vec![Source::Fixed, Source::Stream { slot: 0 }],
        frames: vec![
            vec![Frame {
                a: world_a,
                b: DVector::from_column_slice(&world_b),
            }],
            sweep.iter().map(|&o| object(o)).collect(),
        ],
        quaternions: vec![],
        input: Some(sweep.iter().map(|&o| DVector::from_element(1, o)).collect()),
        x0: vec![-1.0, 0.5],
    }
}

/// The largest deviation of each quantity over the run.
#[derive(Debug, Default)]
struct Worst {
    input: f64,
    attractor: f64,
    kp: f64,
    kv: f64,
    ddx: f64,
    relevance: f64,
    orientation: f64,
}

/// The largest difference of tick k's orientation command and telemetry from the offline
/// reproduction's row k: q̂ (up to q ↔ −q), the angular acceleration (from the offline ω's
/// steps), the hand's q in the record, and with constant gains K_o^P = kp I, K_o^V = kv I.
fn orientation_difference(
    offline: &ReproFile,
    k: usize,
    out: &EffectorCommand,
    record: &TelemetryRecord,
    stiffness: Stiffness,
) -> f64 {
    let up_to_sign =
        |a: &[f64], b: &[f64]| max_abs_diff(a, b).min(max_abs_diff(a.iter().map(|v| -v), b));
    // The tick's convergence residuals reach telemetry: converged, within the budget.
    assert!(
        record
            .orientation_residual
            .iter()
            .all(|r| (0.0..=1e-6).contains(r)),
        "tick {k}: {:?}",
        record.orientation_residual
    );
    let q_attractor = &offline.q_attractor.as_ref().unwrap()[k];
    let omega = offline.omega.as_ref().unwrap();
    let before = if k == 0 {
        vec![0.0; 3]
    } else {
        omega[k - 1].clone()
    };
    let alpha: Vec<f64> = (0..3).map(|a| (omega[k][a] - before[a]) / DT).collect();
    let mut worst = up_to_sign(&out.orientation_attractor, q_attractor)
        .max(up_to_sign(&record.q_attractor, q_attractor))
        // The difference of two ω's divided by dt: 1e-3 s amplifies rounding a thousandfold.
        .max(max_abs_diff(out.angular_acceleration, &alpha) * DT);
    if k > 0 {
        worst = worst.max(up_to_sign(&record.q, &offline.q.as_ref().unwrap()[k - 1]));
    }
    if let Stiffness::Constant { kp, kv } = stiffness {
        let diagonal = |m: &[f64; 9], g: f64| {
            (0..9)
                .map(|i| (m[i] - if i % 4 == 0 { g } else { 0.0 }).abs())
                .fold(0.0, f64::max)
        };
        worst = worst
            .max(diagonal(&out.orientation_stiffness, kp))
            .max(diagonal(&out.orientation_damping, kv));
    }
    worst
}

/// `2 (K^P)^(1/2)` of a symmetric positive definite K^P (docs/method.md, item 7).
fn critical_damping(kp: &DMatrix<f64>) -> DMatrix<f64> {
    let e = kp.clone().symmetric_eigen();
    let root = DVector::from_iterator(e.eigenvalues.len(), e.eigenvalues.iter().map(|l| l.sqrt()));
    &e.eigenvectors * DMatrix::from_diagonal(&(root * 2.0)) * e.eigenvectors.transpose()
}

/// The input docs/formats.md and docs/method.md give for row k (0-based) of the reproduction: time
/// `t_{k+1} = (k + 1) dt`, its phase, or the task variable, clamped into the training range;
/// and whether the clamp changed it.
fn expected_input(case: &Case, k: usize) -> (Vec<f64>, bool) {
    let spec = &case.model.info.input;
    let t = (k + 1) as f64 * DT;
    let raw: Vec<f64> = match spec.kind {
        InputKind::Time => vec![t],
        InputKind::Phase => vec![(-spec.phase_alpha * t / spec.phase_tau).exp()],
        InputKind::Task => case.input.as_ref().unwrap()[k].iter().copied().collect(),
    };
    let clamped: Vec<f64> = raw
        .iter()
        .enumerate()
        .map(|(i, v)| v.clamp(spec.min[i], spec.max[i]))
        .collect();
    let changed = clamped != raw;
    (clamped, changed)
}

/// Runs `case` offline and through `Core::step`; the worst deviations and how many of the
/// inputs were clamped.
fn online_against_offline(case: &Case, stiffness: Stiffness) -> (Worst, usize) {
    let d = case.model.gmm.out_dim();
    let (u_dim, p) = (case.model.gmm.input_dim, case.model.gmm.frames());
    let settings = ReproduceSettings {
        q0: None,
        dt: DT,
        steps: STEPS,
        stiffness,
        covariance: CovarianceForm::MomentMatched,
        samples: 0,
        seed: 0,
        noise_correlation: 0.1,
    };
    let situation = Situation {
        frames: case.frames.clone(),
        input: case.input.clone(),
    };
    let offline: ReproFile = reproduce(&case.model, &situation, &case.x0, &settings).unwrap();

    // The loop, as the reproducer service sets it up.
    let message = ModelMessage {
        skill: case.name.into(),
        version: 1,
        model: WireModel::from_model_file(&case.model.to_file()).unwrap(),
    };
    let variable = match stiffness {
        Stiffness::Variable { kp_min, kp_max } => Some((kp_min, kp_max)),
        Stiffness::Constant { .. } => None,
    };
    let mut slots = Slots::for_bindings(&case.bindings).unwrap();
    let prepared = prepare(
        &message,
        &case.bindings,
        &mut slots,
        variable,
        case.input_frame,
    )
    .unwrap();
    let shared = Shared::default();
    assert!(shared.models.put(Box::new(prepared)).is_none());
    shared.inputs.set(Run::Start);
    let mut core = Core::new(CoreConfig {
        effector: 0,
        period_ns: PERIOD_NS,
        max_frame_age_ns: u64::MAX,
        telemetry_every: 1,
        on_stale: OnStale::Hold,
    });

    let mut worst = Worst::default();
    let mut clamped = 0;
    let mut command = Command::default();
    for k in 0..STEPS {
        let now_ns = T0_NS + k as u64 * PERIOD_NS;
        let mut state = RobotState {
            seq: k as u64,
            timestamp_ns: now_ns,
            effector_count: 2,
            ..Default::default()
        };
        // The state that step k starts from: x0 at rest, then what step k - 1 produced.
        let (x, dx) = match k {
            0 => (case.x0.clone(), vec![0.0; d]),
            _ => (offline.x[k - 1].clone(), offline.dx[k - 1].clone()),
        };
        state.effectors[0].position[..d].copy_from_slice(&x);
        state.effectors[0].velocity[..d].copy_from_slice(&dx);
        if let (Some(q), Some(omega)) = (&offline.q, &offline.omega) {
            // The hand's orientation step k starts from: the identity at rest (q0), then what
            // step k - 1 produced.
            if k > 0 {
                state.effectors[0].orientation.copy_from_slice(&q[k - 1]);
                state.effectors[0]
                    .angular_velocity
                    .copy_from_slice(&omega[k - 1]);
            }
        }
        for (j, source) in case.sources.iter().enumerate() {
            let poses = &case.frames[j];
            match *source {
                Source::Stream { slot } if k == 0 || poses.len() > 1 => {
                    let pose = &poses[k.min(poses.len() - 1)];
                    // Captured as it arrives: fresh.
                    let captured_ns = 1_800_000_000_000_000_000;
                    let words = pose_words(
                        &FramePose {
                            a: pose.a.transpose().iter().copied().collect(),
                            b: pose.b.iter().copied().collect(),
                            captured_ns,
                        },
                        &Arrival {
                            monotonic_ns: now_ns,
                            unix_ns: captured_ns,
                            clock_tolerance_ns: 0,
                            generation: 0,
                        },
                    )
                    .unwrap();
                    shared.poses[slot].write(&words);
                }
                Source::Effector => {
                    let e = &mut state.effectors[1];
                    e.position.copy_from_slice(poses[k].b.as_slice());
                    e.orientation = case.quaternions[k];
                }
                Source::Stream { .. } | Source::Fixed => {}
            }
        }

        core.step(&shared, &state, now_ns, &mut command)
            .unwrap_or_else(|e| panic!("tick {k}: {e}"));
        let record = shared
            .telemetry
            .pop()
            .expect("one telemetry record per tick");
        assert!(shared.telemetry.pop().is_none());
        let out = &command.effectors[0];
        assert_eq!(command.state_seq, k as u64);
        let flags = match offline.q {
            Some(_) => COMMAND_ACTIVE | COMMAND_ORIENTATION,
            None => COMMAND_ACTIVE,
        };
        assert_eq!(command.flags, flags, "tick {k}: an active command");
        if offline.q.is_some() {
            let o = orientation_difference(&offline, k, out, &record, stiffness);
            assert!(
                o <= TOLERANCE,
                "{}: tick {k}: the orientation differs by {o:e}",
                case.name
            );
            worst.orientation = worst.orientation.max(o);
        }

        let (expected, was_clamped) = expected_input(case, k);
        clamped += was_clamped as usize;
        let kp_offline = match &offline.stiffness {
            Some(kp) => DMatrix::from_fn(d, d, |r, c| kp[k][r][c]),
            None => DMatrix::identity(d, d) * case.model.info.kp,
        };
        let kv_offline = match stiffness {
            Stiffness::Variable { .. } => critical_damping(&kp_offline),
            Stiffness::Constant { kv, .. } => DMatrix::identity(d, d) * kv,
        };
        let matrix = |m: &[f64; 9]| DMatrix::from_fn(d, d, |r, c| m[r * 3 + c]);
        let row = [
            (
                "input",
                max_abs_diff(&record.input[..u_dim], &offline.input[k])
                    .max(max_abs_diff(&offline.input[k], &expected)),
            ),
            (
                "attractor",
                max_abs_diff(&out.attractor[..d], &offline.attractor[k]),
            ),
            (
                "K^P",
                max_abs_diff(matrix(&out.stiffness).iter(), kp_offline.iter()),
            ),
            (
                "K^V",
                max_abs_diff(matrix(&out.damping).iter(), kv_offline.iter()),
            ),
            ("ddx", max_abs_diff(&out.acceleration[..d], &offline.ddx[k])),
            (
                "relevance",
                max_abs_diff(&record.relevance[..p], &offline.relevance[k]),
            ),
        ];
        for (what, diff) in row {
            assert!(
                diff <= TOLERANCE,
                "{} with {stiffness:?}: tick {k} (t = {:.3} s): {what} differs by {diff:e}\n  \
                 loop input {:?}, offline input {:?}, formula {expected:?}\n  \
                 loop attractor {:?}, offline {:?}",
                case.name,
                record.t,
                &record.input[..u_dim],
                offline.input[k],
                &out.attractor[..d],
                offline.attractor[k],
            );
        }
        let [input, attractor, kp, kv, ddx, relevance] = row.map(|(_, diff)| diff);
        worst.input = worst.input.max(input);
        worst.attractor = worst.attractor.max(attractor);
        worst.kp = worst.kp.max(kp);
        worst.kv = worst.kv.max(kv);
        worst.ddx = worst.ddx.max(ddx);
        worst.relevance = worst.relevance.max(relevance);
    }
    assert_eq!(shared.status.read().frames_refused, 0);
    (worst, clamped)
}

fn check(case: Case) {
    let variable = Stiffness::Variable {
        kp_min: case.model.info.kp / 2.0,
        kp_max: case.model.info.kp * 2.0,
    };
    let constant = Stiffness::Constant {
        kp: case.model.info.kp,
        kv: case.model.info.kv,
    };
    for stiffness in [constant, variable] {
        let (worst, clamped) = online_against_offline(&case, stiffness);
        println!(
            "{} input, {} stiffness: {STEPS} ticks ({clamped} with the input clamped), \
             largest loop-minus-offline: input {:.1e}, attractor {:.1e} m, K^P {:.1e}, \
             K^V {:.1e}, ddx {:.1e} m/s^2, relevance {:.1e}, orientation {:.1e}",
            case.name,
            match stiffness {
                Stiffness::Constant { .. } => "constant",
                Stiffness::Variable { .. } => "variable",
            },
            worst.input,
            worst.attractor,
            worst.kp,
            worst.kv,
            worst.ddx,
            worst.relevance,
            worst.orientation
        );
        assert!(
            clamped >= 100,
            "{}: the run must reach past the training range ({clamped} ticks clamped)",
            case.name
        );
    }
}

#[test]
fn the_loop_gives_the_offline_reproduction_with_time_input() {
    check(reach_case("time", InputKind::Time));
}

#[test]
fn the_loop_gives_the_offline_reproduction_with_phase_input() {
    check(reach_case("phase", InputKind::Phase));
}

#[test]
fn the_loop_gives_the_offline_reproduction_with_orientation() {
    check(reach_case_with(
        "time, with orientation",
        InputKind::Time,
        true,
    ));
}

#[test]
fn the_loop_gives_the_offline_reproduction_with_task_input() {
    check(task_case("task"));
}
