//! The paper's three experiments (Section III, Fig. 5) through the `skill` binary, offline:
//! fresh demonstrations of each arm (`skill synth --task clap|track|sweep`), `skill train` with
//! the paper's K, `skill reproduce` in a new situation (a demonstration drawn with another seed:
//! new torso, box path and other-hand motion), and the relevance patterns the paper reports:
//! - clapping: the other hand's frame has relevance > 0.9 and the box < 0.05 at every step;
//! - tracking: while the box is on the right, the box frame is the most relevant for the right
//!   hand and the torso frame for the left hand (the highest mean relevance, and the highest
//!   relevance on at least 90 % of those steps); on the left, the reverse;
//! - sweeping (relevance per axis): the torso frame's vertical relevance is at least 5 times
//!   its horizontal ones, and the box's is < 0.05 on every axis, at every step;
//! - tracking with the hands' orientations (`skill synth --orientation`), the box in the centre:
//!   what the paper reports there (the box and other-hand frames equally relevant) is in the
//!   demos where both hands point, but the paper's K = 3 puts one component over the hands'
//!   switches too, where the other hand is loose (the test measures both from the data).
//!
//! `cargo test --release --workspace --test paper_tasks -- --nocapture` prints the figures.

mod common;

use std::path::Path;

use nalgebra::DMatrix;
use skillspring_proto::{Demo, DemosFile, FrameMatrix, FrameOffset, FramesFile};

use common::{ok, s, scratch, skill};

/// The candidate frames' order in the files (`skill synth`'s FRAME_NAMES).
const BOX: usize = 0;
const TORSO: usize = 1;
const OTHER_HAND: usize = 2;
const NAMES: [&str; 3] = ["box", "torso", "other_hand"];

/// A reproduction's relevance and the situation it was made in.
struct Outcome {
    /// N x P.
    relevance: Vec<Vec<f64>>,
    /// N x P x D.
    relevance_axes: Vec<Vec<Vec<f64>>>,
    /// The new situation's demonstration, whose frames (and input) were reproduced in.
    situation: DemosFile,
    /// N x K.
    activations: Vec<Vec<f64>>,
    /// N x P: the frames' relevance for the orientation, with orientation.
    q_relevance: Option<Vec<Vec<f64>>>,
    /// The model file as written.
    model: serde_json::Value,
    /// The demonstrations trained on.
    demos: DemosFile,
}

fn read<T: serde::de::DeserializeOwned>(path: &Path) -> T {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// synth (seed 1) -> train with K -> reproduce in the situation of a demo drawn with seed 2026,
/// from that demo's first position.
fn learn_and_reproduce(task: &str, arm: &str, components: usize, train_extra: &[&str]) -> Outcome {
    learn_and_reproduce_with(task, arm, components, &[], train_extra)
}

/// [`learn_and_reproduce`] with more flags for `skill synth`.
fn learn_and_reproduce_with(
    task: &str,
    arm: &str,
    components: usize,
    synth_extra: &[&str],
    train_extra: &[&str],
) -> Outcome {
    let dir = scratch(&format!("paper-{task}-{arm}{}", synth_extra.concat()));
    let (demos, new, model, frames, repro) = (
        dir.join("demos.json"),
        dir.join("new.demos.json"),
        dir.join("model.json"),
        dir.join("new.frames.json"),
        dir.join("new.repro.json"),
    );
    let synth = |seed: &str, demos: Option<&str>, out: &Path| {
        let mut args = vec!["synth", "--task", task, "--arm", arm, "--seed", seed];
        if let Some(n) = demos {
            args.extend(["--demos", n]);
        }
        args.extend(synth_extra);
        args.extend(["-o", s(out)]);
        ok(&skill(&args));
    };
    synth("1", None, &demos);
    synth("2026", Some("1"), &new);
    let k = components.to_string();
    let mut train = vec!["train", s(&demos), "--components", &k];
    train.extend(train_extra);
    train.extend(["-o", s(&model)]);
    ok(&skill(&train));

    let situation: DemosFile = read(&new);
    let demo = &situation.demos[0];
    let file = FramesFile {
        frames: demo.frames.clone(),
        input: demo.input.clone(),
    };
    std::fs::write(&frames, serde_json::to_vec(&file).unwrap()).unwrap();
    let x0 = demo.x[0]
        .iter()
        .map(f64::to_string)
        .collect::<Vec<_>>()
        .join(",");
    let x0 = format!("--x0={x0}");
    ok(&skill(&[
        "reproduce",
        s(&model),
        "--frames",
        s(&frames),
        &x0,
        "-o",
        s(&repro),
    ]));
    let written: serde_json::Value = read(&repro);
    let outcome = Outcome {
        relevance: serde_json::from_value(written["relevance"].clone()).unwrap(),
        relevance_axes: serde_json::from_value(written["relevance_axes"].clone()).unwrap(),
        situation,
        activations: serde_json::from_value(written["activations"].clone()).unwrap(),
        q_relevance: serde_json::from_value(written["q_relevance"].clone()).unwrap(),
        model: read(&model),
        demos: read(&demos),
    };
    let _ = std::fs::remove_dir_all(&dir);

    // The file's relevance per axis: N x P x D, each axis summing to 1 over the frames.
    let n = outcome.situation.demos[0].x.len();
    assert_eq!(outcome.relevance_axes.len(), n);
    for step in &outcome.relevance_axes {
        assert_eq!((step.len(), step[0].len()), (3, 3));
        for d in 0..3 {
            let sum: f64 = step.iter().map(|frame| frame[d]).sum();
            assert!((sum - 1.0).abs() < 1e-9, "an axis sums to {sum}");
        }
    }
    outcome
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

#[test]
fn clapping_follows_the_other_hand_and_ignores_the_box() {
    for arm in ["right", "left"] {
        let o = learn_and_reproduce("clap", arm, 4, &[]);
        let (hand_min, _) = range(o.relevance.iter().map(|r| r[OTHER_HAND]));
        let (_, box_max) = range(o.relevance.iter().map(|r| r[BOX]));
        let (_, torso_max) = range(o.relevance.iter().map(|r| r[TORSO]));
        println!(
            "clap, {arm} arm, {} steps: other_hand relevance >= {hand_min:.6}, torso <= {torso_max:.2e}, box <= {box_max:.2e}",
            o.relevance.len()
        );
        assert!(
            hand_min > 0.9,
            "{arm} arm: other-hand relevance down to {hand_min}"
        );
        assert!(box_max < 0.05, "{arm} arm: box relevance up to {box_max}");
    }
}

/// The box's lateral coordinate (y: the robot's left) in the torso frame at every step.
fn box_lateral(situation: &DemosFile) -> Vec<f64> {
    lateral_of(&situation.demos[0])
}

fn lateral_of(demo: &Demo) -> Vec<f64> {
    let frames = &demo.frames;
    let (FrameOffset::Moving(box_b), FrameMatrix::Moving(torso_a), FrameOffset::Moving(torso_b)) =
        (&frames[BOX].b, &frames[TORSO].a, &frames[TORSO].b)
    else {
        panic!("the tracking demo's box and torso move");
    };
    (0..box_b.len())
        .map(|n| {
            (0..3)
                .map(|r| torso_a[n][r][1] * (box_b[n][r] - torso_b[n][r]))
                .sum()
        })
        .collect()
}

/// In the demos, over the samples whose box lateral offset passes `keep`: per frame, how
/// tightly the attractor (eq. 1: x + (kv dx + ddx) / kp) is held in that frame's coordinates
/// given the input, as the relevance judges it: the spread `|C|^(1/6)` (m) of what a linear
/// regression on the input leaves, and the shares `|C_j|^-1 / sum_k |C_k|^-1`.
fn attractor_given_input(
    demos: &DemosFile,
    kp: f64,
    kv: f64,
    keep: impl Fn(f64) -> bool,
) -> ([f64; 3], Vec<f64>) {
    let (mut local, mut inputs): ([Vec<[f64; 3]>; 3], Vec<Vec<f64>>) = Default::default();
    for demo in &demos.demos {
        let (dx, ddx, u) = (
            demo.dx.as_ref().unwrap(),
            demo.ddx.as_ref().unwrap(),
            demo.input.as_ref().unwrap(),
        );
        for (n, lateral) in lateral_of(demo).into_iter().enumerate() {
            if !keep(lateral) {
                continue;
            }
            let y: Vec<f64> = (0..3)
                .map(|d| demo.x[n][d] + (kv * dx[n][d] + ddx[n][d]) / kp)
                .collect();
            for (j, frame) in demo.frames.iter().enumerate() {
                let (FrameMatrix::Moving(a), FrameOffset::Moving(b)) = (&frame.a, &frame.b) else {
                    panic!("the tracking demo's frames move");
                };
                local[j].push(std::array::from_fn(|c| {
                    (0..3).map(|r| a[n][r][c] * (y[r] - b[n][r])).sum()
                }));
            }
            inputs.push(u[n].clone());
        }
    }
    let m = inputs.len();
    let regressors = DMatrix::from_fn(m, 1 + inputs[0].len(), |r, c| {
        if c == 0 {
            1.0
        } else {
            inputs[r][c - 1]
        }
    });
    let spread = |points: &[[f64; 3]]| {
        let p = DMatrix::from_fn(m, 3, |r, c| points[r][c]);
        let fit = (regressors.transpose() * &regressors)
            .try_inverse()
            .unwrap()
            * regressors.transpose()
            * &p;
        let rest = &p - &regressors * fit;
        let c = rest.transpose() * &rest / (m - 1) as f64;
        c.determinant().powf(1.0 / 6.0)
    };
    let spreads: [f64; 3] = std::array::from_fn(|j| spread(&local[j]));
    let log_dets: Vec<f64> = spreads.iter().map(|s| 6.0 * s.ln()).collect();
    (spreads, shares(&log_dets))
}

/// The most relevant frame at every step of `steps`, counted per frame, and the smallest margin
/// of `frame` over the others there.
fn winners(relevance: &[Vec<f64>], steps: &[usize], frame: usize) -> ([usize; 3], f64) {
    let mut counts = [0; 3];
    let mut margin = f64::INFINITY;
    for &n in steps {
        let r = &relevance[n];
        let best = (0..3).max_by(|&a, &b| r[a].total_cmp(&r[b])).unwrap();
        counts[best] += 1;
        let others = (0..3).filter(|&j| j != frame).map(|j| r[j]);
        margin = margin.min(r[frame] - others.fold(f64::NEG_INFINITY, f64::max));
    }
    (counts, margin)
}

#[test]
fn tracking_switches_hands_with_the_side_of_the_box() {
    // (arm, the frame expected while the box is on the right, the one on the left)
    for (arm, on_right, on_left) in [("right", BOX, TORSO), ("left", TORSO, BOX)] {
        let o = learn_and_reproduce("track", arm, 3, &["--input", "task", "--init", "kmeans"]);
        let lateral = box_lateral(&o.situation);
        let side = |keep: &dyn Fn(f64) -> bool| -> Vec<usize> {
            (0..lateral.len()).filter(|&n| keep(lateral[n])).collect()
        };
        let (right, centre, left) = (
            side(&|y| y < -0.2),
            side(&|y| y.abs() < 0.1),
            side(&|y| y > 0.2),
        );
        assert!(
            right.len() > 100 && left.len() > 100,
            "the new box path covers both sides"
        );
        for (where_, steps, expected) in [("right", &right, on_right), ("left", &left, on_left)] {
            let (counts, margin) = winners(&o.relevance, steps, expected);
            let mean = |j: usize| {
                steps.iter().map(|&n| o.relevance[n][j]).sum::<f64>() / steps.len() as f64
            };
            println!(
                "track, {arm} arm, box on the {where_} ({} steps): most relevant box/torso/other_hand {:?} times, mean relevance {:.3}/{:.3}/{:.3}; {} leads by >= {margin:.3}",
                steps.len(),
                counts,
                mean(BOX),
                mean(TORSO),
                mean(OTHER_HAND),
                NAMES[expected]
            );
            // Mostly, not always: where the box dwells at the ends of its path, box and torso
            // frames hold the hand equally still and share the relevance (about 0.48 / 0.50).
            let share = counts[expected] as f64 / steps.len() as f64;
            let lead = (0..3)
                .filter(|&j| j != expected)
                .map(mean)
                .fold(0.0, f64::max);
            assert!(
                mean(expected) > lead && share >= 0.9,
                "{arm} arm, box on the {where_}: {} has mean relevance {:.3} (next {lead:.3}) and leads on {:.1} % of the steps",
                NAMES[expected],
                mean(expected),
                100.0 * share
            );
        }
        let (counts, _) = winners(&o.relevance, &centre, BOX);
        println!(
            "track, {arm} arm, box in the centre ({} steps, not asserted): most relevant box/torso/other_hand {counts:?} times",
            centre.len()
        );
    }
}

/// Relevances `|C_j^-1| / sum_k |C_k^-1|` from the frames' `log |C_j|`.
fn shares(log_dets: &[f64]) -> Vec<f64> {
    let least = log_dets.iter().copied().fold(f64::INFINITY, f64::min);
    let w: Vec<f64> = log_dets.iter().map(|l| (least - l).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|x| x / sum).collect()
}

#[test]
fn tracking_with_orientation_in_the_centre_the_papers_pattern_is_in_the_data_where_both_hands_point_but_the_centre_component_spans_the_switches(
) {
    // The paper (Fig. 5): with the box in the centre the box and the other-hand frames are
    // equally relevant for both hands (above 0.3 each), both forearms pointing at the box. The
    // relevance (item 8) is of the attractor given the input, the box position. The demos
    // hold that pattern where both hands point (|lateral| < 0.1): given the input, the
    // attractor is as tight in the other hand's frame as in the box's, the torso's looser
    // (measured spreads 14.5 / 16.8 / 14.9 mm, shares 0.44 / 0.18 / 0.38 for the right arm,
    // 0.41 / 0.11 / 0.48 for the left). With the paper's K = 3, though, the centre component
    // also spans the switches, where the other hand goes between rest and pointing (its input
    // reaches |y| ~ 0.2, 2 sigma); over that span (|lateral| < 0.2) the other hand's frame is
    // loose (71-77 mm, share 0.02) and box and torso share (0.48 / 0.51 right, 0.34 / 0.64
    // left), which is what the model's relevance shows in the centre: measured 0.33 / 0.44 /
    // 0.23 (right) and 0.43 / 0.52 / 0.05 (left). So the pattern cannot appear with K = 3. The orientation's relevance (`q_relevance`) tells the torso
    // apart: measured 0.62 / 0.03 / 0.35 (right, the paper's pattern) and 0.88 / 0.05 / 0.07.
    for arm in ["right", "left"] {
        let o = learn_and_reproduce_with(
            "track",
            arm,
            3,
            &["--orientation"],
            &["--input", "task", "--init", "kmeans"],
        );
        let lateral = box_lateral(&o.situation);
        let centre: Vec<usize> = (0..lateral.len())
            .filter(|&n| lateral[n].abs() < 0.1)
            .collect();
        assert!(centre.len() > 100, "the new box path crosses the centre");
        let mean = |rows: &[Vec<f64>], j: usize| {
            centre.iter().map(|&n| rows[n][j]).sum::<f64>() / centre.len() as f64
        };
        let position: Vec<f64> = (0..3).map(|j| mean(&o.relevance, j)).collect();
        let q_relevance = o
            .q_relevance
            .as_ref()
            .expect("a reproduction with orientation");
        let orientation: Vec<f64> = (0..3).map(|j| mean(q_relevance, j)).collect();
        // The centre component (the most active there) and how far its input reaches.
        let k = o.activations[0].len();
        let active: Vec<f64> = (0..k).map(|i| mean(&o.activations, i)).collect();
        let c = (0..k)
            .max_by(|&a, &b| active[a].total_cmp(&active[b]))
            .unwrap();
        let sigma: Vec<Vec<Vec<Vec<f64>>>> =
            serde_json::from_value(o.model["sigma"].clone()).unwrap();
        let mu: Vec<Vec<Vec<f64>>> = serde_json::from_value(o.model["mu"].clone()).unwrap();
        let reach = 2.0 * sigma[c][BOX][1][1].sqrt();
        let (kp, kv) = (
            o.model["kp"].as_f64().unwrap(),
            o.model["kv"].as_f64().unwrap(),
        );
        let (both, both_shares) = attractor_given_input(&o.demos, kp, kv, |y| y.abs() < 0.1);
        let (span, span_shares) = attractor_given_input(&o.demos, kp, kv, |y| y.abs() < 0.2);
        let f = |v: &[f64], scale: f64, p: usize| {
            v.iter()
                .map(|x| format!("{:.p$}", x * scale))
                .collect::<Vec<_>>()
                .join("/")
        };
        println!(
            "track with orientation, {arm} arm, box in the centre ({} steps), box/torso/other_hand: relevance {}, orientation's {}; in the demos, the attractor given the input where both hands point (|lateral| < 0.1): spreads {} mm, shares {}; over the switches too (< 0.2): {} mm, shares {}; the centre component {c} (mean activation {:.3}) reaches y {:.2} +- {reach:.2}",
            centre.len(),
            f(&position, 1.0, 3),
            f(&orientation, 1.0, 3),
            f(&both, 1e3, 1),
            f(&both_shares, 1.0, 2),
            f(&span, 1e3, 1),
            f(&span_shares, 1.0, 2),
            active[c],
            mu[c][BOX][1],
        );
        // The paper's pattern is in the data where both hands point...
        assert!(
            both_shares[BOX] > 0.3
                && both_shares[OTHER_HAND] > 0.3
                && both_shares[TORSO] < both_shares[BOX].min(both_shares[OTHER_HAND]),
            "{arm}: shares where both point {both_shares:?}"
        );
        // ...but the centre component reaches into the switches, where the other hand is loose.
        assert!(reach > 0.15, "{arm}: the centre component reaches {reach}");
        assert!(
            span_shares[OTHER_HAND] < 0.15,
            "{arm}: shares with the switches {span_shares:?}"
        );
        // The model's: no frame owns the position in the centre; the orientation's relevance
        // goes to the box frame, not the torso.
        assert!(
            position.iter().all(|&r| r < 0.7) && position[BOX] > 0.2,
            "{arm}: position relevance {position:?}"
        );
        assert!(
            orientation[BOX] > 0.4 && orientation[TORSO] < 0.1,
            "{arm}: orientation relevance {orientation:?}"
        );
    }
}

#[test]
fn sweeping_is_vertical_in_the_torso_frame_and_ignores_the_box() {
    const VERTICAL: usize = 2;
    for arm in ["right", "left"] {
        let o = learn_and_reproduce("sweep", arm, 6, &[]);
        let axes = &o.relevance_axes;
        let (vertical_min, vertical_max) = range(axes.iter().map(|r| r[TORSO][VERTICAL]));
        let (_, horizontal_max) = range(axes.iter().map(|r| r[TORSO][0].max(r[TORSO][1])));
        let (ratio_min, _) = range(
            axes.iter()
                .map(|r| r[TORSO][VERTICAL] / r[TORSO][0].max(r[TORSO][1])),
        );
        let (_, box_max) = range(axes.iter().flat_map(|r| r[BOX].iter().copied()));
        let (hand_horizontal_min, _) =
            range(axes.iter().map(|r| r[OTHER_HAND][0].min(r[OTHER_HAND][1])));
        println!(
            "sweep, {arm} arm, {} steps: torso vertical relevance {vertical_min:.3}..{vertical_max:.3}, horizontal <= {horizontal_max:.3}, vertical / horizontal >= {ratio_min:.1}; other_hand horizontal >= {hand_horizontal_min:.3}; box <= {box_max:.3} on every axis",
            axes.len()
        );
        assert!(
            ratio_min >= 5.0,
            "{arm} arm: torso vertical / horizontal down to {ratio_min}"
        );
        assert!(box_max < 0.05, "{arm} arm: box relevance up to {box_max}");
    }
}
