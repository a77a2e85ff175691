//! The reproduce query on a model with orientation: the start orientation `q0`, its refusals,
//! the orientation's relevance in the reply, and the reply's size bounded with it.

use std::ops::ControlFlow;
use std::sync::Arc;

use skillspring_model::synthetic::{reach_demos, reach_demos_oriented, ReachTask};
use skillspring_model::train::train;
use skillspring_proto::{quat, Demo, FrameMatrix, FrameOffset, InitKind, TrainingSettings};

use super::*;
use crate::handlers::tests::{answer, context};
use crate::store::Store;
use crate::testing::temp_dir;

/// 60° about (1, 1, 1)/√3, far from the identity and from the demos' starts.
fn turned() -> [f64; 4] {
    let (a, w) = (0.5 / 3f64.sqrt(), 0.75f64.sqrt());
    [a, a, a, w]
}

/// A trainer whose skill `reach` has one model of 3-D reaches (6 demos, K = 3, kbins), with
/// the hand's orientation or without; the first demo, whose situation the plans use.
fn trainer_with_reach(test: &str, oriented: bool) -> (Arc<Context>, Demo) {
    let task = ReachTask {
        samples: 100,
        ..ReachTask::two_frames(3, 6)
    };
    let demos = if oriented {
        reach_demos_oriented(&task).expect("3-D")
    } else {
        reach_demos(&task)
    };
    let settings = TrainingSettings {
        init: InitKind::Kbins,
        ..TrainingSettings::with_components(3)
    };
    let model = train(&demos, &settings, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(model.gmm.has_orientation(), oriented);
    let (store, _) = Store::open(&temp_dir(test)).unwrap();
    let ctx = context(store);
    ctx.store.add_model("reach", model.to_file()).unwrap();
    (ctx, demos.demos[0].clone())
}

/// A plan in `demo`'s situation from its start, 100 steps, with `q0`.
fn request(demo: &Demo, q0: &[f64]) -> ReproduceRequest {
    let frames = demo
        .frames
        .iter()
        .map(|f| match (&f.a, &f.b) {
            (FrameMatrix::Constant(a), FrameOffset::Constant(b)) => WireFrame {
                moving: false,
                a: a.concat(),
                b: b.clone(),
            },
            _ => panic!("the reach's frames are constant"),
        })
        .collect();
    ReproduceRequest {
        steps: Some(100),
        q0: q0.to_vec(),
        ..ReproduceRequest::new(frames, demo.x[0].clone())
    }
}

fn refusal(reply: Reply) -> ErrorReply {
    match reply {
        Ok(_) => panic!("answered, not refused"),
        Err(e) => e,
    }
}

/// The angle (rad) between the rotation of `a`'s first four numbers and `b` (q ≡ −q).
fn angle(a: &[f64], b: [f64; 4]) -> f64 {
    let a = <[f64; 4]>::try_from(&a[..4]).unwrap();
    quat::angular_error(a, b)
        .iter()
        .map(|v| v * v)
        .sum::<f64>()
        .sqrt()
}

#[test]
fn a_plan_starts_at_q0_and_carries_the_orientations_relevance() {
    let (ctx, demo) = trainer_with_reach("plan-q0", true);
    let dt = 0.01;
    // No q0 starts at the identity.
    for (given, q0) in [(&[][..], quat::IDENTITY), (&turned()[..], turned())] {
        let r: Reproduction = answer(plan(&ctx, "reach", request(&demo, given)));
        let (n, p) = (r.steps as usize, r.frames as usize);
        assert_eq!((n, p, r.q.len(), r.omega.len()), (100, 2, 400, 300));
        // The first row is the state one step from q0 at rest: q_1 = Exp(ω_1 dt / 2) ⊗ q0.
        let expected = quat::mul(quat::exp([0, 1, 2].map(|k| r.omega[k] * dt / 2.0)), q0);
        assert!(
            angle(&r.q, expected) < 1e-9,
            "q_1 {:?} is not one step from {q0:?}",
            &r.q[..4]
        );
        let turn = angle(&expected, q0);
        println!("q0 {q0:?}: the first step turns the hand by {turn:.2e} rad");
        assert_eq!(r.q_relevance.len(), n * p);
        for (step, row) in r.q_relevance.chunks(p).enumerate() {
            let sum: f64 = row.iter().sum();
            assert!(
                (sum - 1.0).abs() < 1e-9 && row.iter().all(|&v| (0.0..=1.0).contains(&v)),
                "step {step}: q_relevance {row:?}"
            );
        }
        // The file form keeps it.
        let file = r.to_repro_file().unwrap();
        assert_eq!(file.q_relevance.map(|rows| rows.len()), Some(n));
    }
    let plain: Reproduction = answer(plan(&ctx, "reach", request(&demo, &[])));
    let moved: Reproduction = answer(plan(&ctx, "reach", request(&demo, &turned())));
    assert!(angle(&plain.q, turned()) > 0.5, "no q0 starts elsewhere");
    assert!(angle(&moved.q, turned()) < 0.05, "one step from q0");
    assert_eq!(plain.x, moved.x, "the positions do not depend on q0");
}

#[test]
fn a_bad_q0_is_refused_naming_it() {
    let (ctx, demo) = trainer_with_reach("plan-bad-q0", true);
    for (q0, says) in [
        (
            &[0.0, 0.0, 1.0][..],
            "q0 has 3 numbers: a quaternion is x,y,z,w",
        ),
        (&[0.0, 0.0, 0.0, 1.0, 0.0], "q0 has 5 numbers"),
        (
            &[0.0, 0.0, 0.0, 2.0],
            "norm 2.0000: not a unit quaternion within 1 %",
        ),
        (
            &[0.0, 0.0, 0.0, 0.0],
            "norm 0.0000: not a unit quaternion within 1 %",
        ),
        (
            &[0.0, 0.0, f64::NAN, 1.0],
            "norm NaN: not a unit quaternion within 1 %",
        ),
    ] {
        let e = refusal(plan(&ctx, "reach", request(&demo, q0)));
        println!("{q0:?}: {e:?}");
        assert_eq!(e.code, ErrorCode::BadRequest);
        assert!(
            e.message.starts_with("q0 ") && e.message.contains(says),
            "{e:?}"
        );
    }
    // Within 1 % is taken (and normalised by the reproduction).
    let near: Reproduction = answer(plan(&ctx, "reach", request(&demo, &[0.0, 0.0, 0.0, 1.005])));
    assert_eq!(near.q.len(), 400);

    let (plain, demo) = trainer_with_reach("plan-q0-plain", false);
    let e = refusal(plan(&plain, "reach", request(&demo, &quat::IDENTITY)));
    assert_eq!(e.code, ErrorCode::BadRequest);
    assert!(e.message.contains("the model has no orientation"), "{e:?}");
    let r: Reproduction = answer(plan(&plain, "reach", request(&demo, &[])));
    assert!(r.q.is_empty() && r.q_relevance.is_empty());
}

#[test]
fn the_reply_size_counts_the_orientation() {
    for oriented in [false, true] {
        let (ctx, demo) = trainer_with_reach(&format!("plan-size-{oriented}"), oriented);
        let mut ask = request(&demo, &[]);
        (ask.stiffness, ask.samples) = (StiffnessKind::Variable, 2);
        let reply: Reproduction = answer(plan(&ctx, "reach", ask.clone()));
        let encoded = encode(&reply).len();
        // The estimate bounds the reply, and by no more than the header.
        let model = TrainedModel::from_file(&find_model(&ctx, "reach", None).unwrap().1).unwrap();
        let settings = choices(&ask).settings(&model).unwrap();
        let estimate = reply_bytes(&model, &settings, true);
        println!("orientation {oriented}: {encoded} bytes, estimated {estimate}");
        assert!(
            encoded <= estimate && estimate <= encoded + REPLY_HEADER_BYTES,
            "{encoded} bytes estimated as {estimate}"
        );
        // A limit one byte under the reply refuses it before it is computed.
        let mut limits = ctx.limits;
        limits.max_reproduce_bytes = encoded - 1;
        let e = check_reply_size(&limits, &model, &settings, true).unwrap_err();
        assert_eq!(e.code, ErrorCode::TooLarge, "{e:?}");
        assert!(e.message.contains("max_reproduce_bytes"), "{e:?}");
    }
}
