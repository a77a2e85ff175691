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
//!   what the paper reports there (the box and other-hand frames equally relevant) and what the
//!   data give instead (see the test).
//!
//! `cargo test --release --workspace --test paper_tasks -- --nocapture` prints the figures.

mod common;

use std::path::Path;

use nalgebra::{DMatrix, Matrix3};
use skillspring_proto::{DemosFile, FrameMatrix, FrameOffset, FramesFile};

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
    let frames = &situation.demos[0].frames;
    let (FrameOffset::Moving(box_b), FrameMatrix::Moving(torso_a), FrameOffset::Moving(torso_b)) =
        (&frames[BOX].b, &frames[TORSO].a, &frames[TORSO].b)
    else {
        panic!("the tracking situation's box and torso move");
    };
    (0..box_b.len())
        .map(|n| {
            (0..3)
                .map(|r| torso_a[n][r][1] * (box_b[n][r] - torso_b[n][r]))
                .sum()
        })
        .collect()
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

/// The log-determinant of the block `out` (rows and columns) of `sigma` conditioned on its
/// first `u` coordinates (the input): `S_oo - S_ou S_uu^-1 S_uo`.
fn conditional_log_det(sigma: &[Vec<f64>], u: usize, out: usize) -> f64 {
    let m = DMatrix::from_fn(sigma.len(), sigma.len(), |r, c| sigma[r][c]);
    let s_uu = m.view((0, 0), (u, u)).into_owned();
    let s_ou = m.view((out, 0), (3, u)).into_owned();
    let s_oo = m.view((out, out), (3, 3)).into_owned();
    let c = s_oo - &s_ou * s_uu.try_inverse().unwrap() * s_ou.transpose();
    Matrix3::from_iterator(c.iter().copied()).determinant().ln()
}

/// Relevances `|C_j^-1| / sum_k |C_k^-1|` from the frames' `log |C_j|`.
fn shares(log_dets: &[f64]) -> Vec<f64> {
    let least = log_dets.iter().copied().fold(f64::INFINITY, f64::min);
    let w: Vec<f64> = log_dets.iter().map(|l| (least - l).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|x| x / sum).collect()
}

#[test]
fn tracking_with_orientation_in_the_centre_the_torso_shares_the_position_and_the_box_leads_the_orientation(
) {
    // The paper (Fig. 5): with the box in the centre the box and the other-hand frames are
    // equally relevant for both hands (above 0.3 each), both forearms pointing at the box. The
    // position's relevance (item 8) is of the position given the input, the box position: in
    // the centre component the pointing hand's position, given where the box is, is as tight in
    // the torso frame (which barely moves) as in the box frame, so the torso keeps its share and
    // the paper's pattern cannot appear there. The orientation's relevance (`q_relevance`)
    // tells the frames apart: the box frame leads, the torso has next to none. Measured
    // (box/torso/other_hand, mean over the centre): relevance 0.33/0.44/0.23 (right arm) and
    // 0.43/0.52/0.05 (left); orientation's 0.62/0.03/0.36 (the paper's pattern, in the
    // orientation) and 0.88/0.05/0.07 (the left arm's other hand, the right one, is loose there:
    // log|C| -16.7 given the input, the box -18.9).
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
        // The centre component (the most active there) and its frames' log-determinants given
        // the input: sigma is K x P x W x W over [input (U); position (3); orientation (3)].
        let k = o.activations[0].len();
        let active: Vec<f64> = (0..k).map(|i| mean(&o.activations, i)).collect();
        let c = (0..k)
            .max_by(|&a, &b| active[a].total_cmp(&active[b]))
            .unwrap();
        let sigma: Vec<Vec<Vec<Vec<f64>>>> =
            serde_json::from_value(o.model["sigma"].clone()).unwrap();
        let u = o.model["input"]["dim"].as_u64().unwrap() as usize;
        assert_eq!(sigma[c][0].len(), u + 6, "the orientation block");
        let log_det = |out: usize| -> Vec<f64> {
            (0..3)
                .map(|j| conditional_log_det(&sigma[c][j], u, out))
                .collect()
        };
        let (pos, ori) = (log_det(u), log_det(u + 3));
        let f = |v: &[f64], p: usize| {
            v.iter()
                .map(|x| format!("{x:.p$}"))
                .collect::<Vec<_>>()
                .join("/")
        };
        let pattern = |r: &[f64]| {
            if r[BOX] > 0.3 && r[OTHER_HAND] > 0.3 {
                "seen"
            } else {
                "not seen"
            }
        };
        println!(
            "track with orientation, {arm} arm, box in the centre ({} steps), box/torso/other_hand: relevance {} (the paper's pattern {}), orientation's relevance {} ({}); centre component {c} (mean activation {:.3}): log|C_j| given the input, position {} (shares {}), orientation {} (shares {})",
            centre.len(),
            f(&position, 3),
            pattern(&position),
            f(&orientation, 3),
            pattern(&orientation),
            active[c],
            f(&pos, 2),
            f(&shares(&pos), 3),
            f(&ori, 2),
            f(&shares(&ori), 3)
        );
        // What holds: no frame owns the position in the centre, the torso's within a nat of the
        // box's there; the orientation's relevance goes to the box frame, not the torso.
        assert!(
            position.iter().all(|&r| r < 0.7) && position[BOX] > 0.2,
            "{arm}: position relevance {position:?}"
        );
        assert!(
            (pos[TORSO] - pos[BOX]).abs() < 1.0,
            "{arm}: position log-dets {pos:?}"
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
