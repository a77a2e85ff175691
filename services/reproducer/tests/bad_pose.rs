//! A singular or NaN frame pose arriving at the reproducer is refused and counted, and the loop
//! goes on with the frame's last good pose. Two gates: `prepare::pose_words` checks every
//! streamed pose before it reaches a pose slot (a refusal is a counted `invalid` drop, see
//! tests/hostile_input.rs for the process); the loop itself refuses a pose it cannot apply (one
//! that got into a slot without that check, or an effector's own pose) and counts it in
//! `Status::frames_refused`. Here a loop fed bad poses is run beside a twin fed only the good
//! ones: their commands must be the same, bit for bit, at every tick.

use skillspring_model::synthetic::ReachTask;
use skillspring_proto::lifecycle::OnStale;
use skillspring_proto::shm::{Command, RobotState, COMMAND_ACTIVE, COMMAND_STALE_FRAME};
use skillspring_proto::wire::{FramePose, ModelMessage};
use skillspring_reproducer::core::{Core, Run, Shared};
use skillspring_reproducer::handover::POSE_WORDS;
use skillspring_reproducer::prepare::{pose_words, Arrival, Binding};

mod support;
use support::rig::{self, config, reach_message, state_at, PERIOD_NS, T0_NS};
/// Frame slots, in the model's frame order: start, goal.
const START: usize = 0;
const GOAL: usize = 1;

/// The capture time of the test's poses (UNIX ns).
const CAPTURED_NS: u64 = 1_800_000_000_000_000_000;

fn pose(a: [f64; 9], b: [f64; 3]) -> FramePose {
    FramePose {
        a: a.to_vec(),
        b: b.to_vec(),
        captured_ns: CAPTURED_NS,
    }
}

/// A pose arriving `age_ns` after its capture, at monotonic time `monotonic_ns`.
fn arrival(monotonic_ns: u64, age_ns: i64) -> Arrival {
    Arrival {
        monotonic_ns,
        unix_ns: CAPTURED_NS.saturating_add_signed(age_ns),
        clock_tolerance_ns: 50_000_000,
        generation: 0,
    }
}

const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

#[test]
fn pose_words_refuses_non_finite_and_singular_poses() {
    let good = pose(IDENTITY, [0.8, 0.1, 0.0]);
    assert!(pose_words(&good, &arrival(7_000_000_000, 0)).is_ok());
    // Its age is judged on the capture time: a pose buffered for 1 s arrives 1 s old, on the
    // loop's monotonic clock; one from up to the clock tolerance ahead counts as captured now.
    let buffered = pose_words(&good, &arrival(7_000_000_000, 1_000_000_000)).unwrap();
    assert_eq!(buffered[12], 6_000_000_000.0);
    let ahead = pose_words(&good, &arrival(7_000_000_000, -40_000_000)).unwrap();
    assert_eq!(ahead[12], 7_000_000_000.0);
    let e = pose_words(&good, &arrival(7_000_000_000, -60_000_000)).unwrap_err();
    assert!(
        e.contains("60.0 ms in the future") && e.contains("--clock-tolerance-ms"),
        "{e}"
    );
    let unstamped = FramePose {
        captured_ns: 0,
        ..good.clone()
    };
    let e = pose_words(&unstamped, &arrival(7_000_000_000, 0)).unwrap_err();
    assert!(e.contains("capture time"), "{e}");
    let refused = [
        (
            "NaN in A",
            pose([f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], [0.0; 3]),
            "non-finite",
        ),
        (
            "NaN in b",
            pose(IDENTITY, [0.0, f64::NAN, 0.0]),
            "non-finite",
        ),
        (
            "infinite b",
            pose(IDENTITY, [f64::INFINITY, 0.0, 0.0]),
            "non-finite",
        ),
        (
            "A of rank 2",
            pose([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], [0.0; 3]),
            "not invertible",
        ),
        (
            "A with equal rows",
            pose([1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0.0, 0.0, 1.0], [0.0; 3]),
            "not invertible",
        ),
        (
            "A ill-conditioned (1e-13)",
            pose([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1e-13], [0.0; 3]),
            "not invertible",
        ),
        ("all zeros", pose([0.0; 9], [0.0; 3]), "not invertible"),
    ];
    for (what, p, reason) in refused {
        let e = pose_words(&p, &arrival(7, 0)).expect_err(what);
        assert!(e.contains(reason), "{what}: {e}");
    }
}

fn model_message() -> ModelMessage {
    let task = ReachTask {
        dim: 3,
        demos: 5,
        ..ReachTask::default()
    };
    reach_message(task, 4)
}

/// A loop with the reach model, start and goal streamed, the distractor the robot's effector 1.
fn loop_with(message: &ModelMessage) -> (Shared, Core) {
    // Three ticks without a good pose make a streamed frame stale; it runs on through the
    // stale stretch, so that every tick's command can be compared (holding on stale frames is
    // tests/lifecycle.rs's).
    let config = config(0, 3 * PERIOD_NS, OnStale::Continue);
    let bindings = [("distractor", Binding::Effector(1))];
    let (shared, core) = rig::loop_with(message, &bindings, Some((50.0, 200.0)), config);
    shared.inputs.set(Run::Start);
    (shared, core)
}

/// State k; effector 1 (the distractor frame) at `hand = (position, orientation)`.
fn state(k: u64, hand: ([f64; 3], [f64; 4])) -> RobotState {
    let mut s = state_at(k, 2, [0.02 * k as f64, 0.01, 0.0], [0.1, 0.0, 0.0]);
    (s.effectors[1].position, s.effectors[1].orientation) = hand;
    s
}

/// The pose slot words of a pose that skipped `pose_words` (as if a writer wrote it raw).
fn raw_words(a: [f64; 9], b: [f64; 3], received_ns: u64) -> [f64; POSE_WORDS] {
    let mut w = [0.0; POSE_WORDS];
    w[..9].copy_from_slice(&a);
    w[9..12].copy_from_slice(&b);
    w[12] = received_ns as f64;
    w
}

#[test]
fn the_loop_refuses_a_bad_pose_counts_it_and_keeps_the_last_good_frame() {
    let message = model_message();
    let (shared, mut core) = loop_with(&message);
    let (twin_shared, mut twin) = loop_with(&message);
    let hand = ([0.5, 0.2, 0.1], [0.0, 0.0, 0.2f64.sin(), 0.2f64.cos()]);
    let good_goal = |k: u64, x: f64| {
        pose_words(
            &pose(
                [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                [x, 0.3, 0.05],
            ),
            &arrival(T0_NS + k * PERIOD_NS, 0),
        )
        .unwrap()
    };

    let (mut cmd, mut twin_cmd) = (Command::default(), Command::default());
    let mut stale_ticks = 0;
    for k in 0..30u64 {
        let now = T0_NS + k * PERIOD_NS;
        // Both see the start every tick, and the goal at ticks 0-4 and from 20 on; the loop
        // under test also gets bad poses in between, which the twin never sees.
        let start = pose_words(&pose(IDENTITY, [0.0, 0.0, 0.0]), &arrival(now, 0)).unwrap();
        for s in [&shared, &twin_shared] {
            s.poses[START].write(&start);
            match k {
                0..=4 => s.poses[GOAL].write(&good_goal(k, 0.8)),
                20.. => s.poses[GOAL].write(&good_goal(k, 0.85)),
                _ => {}
            }
        }
        let mut bad_hand = hand;
        match k {
            5 => shared.poses[GOAL].write(&raw_words(
                [f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                [0.9, 0.3, 0.05],
                now,
            )),
            7 => shared.poses[GOAL].write(&raw_words(
                [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0],
                [0.9, 0.3, 0.05],
                now,
            )),
            8 => shared.poses[GOAL].write(&raw_words(IDENTITY, [f64::NAN, 0.3, 0.05], now)),
            // The other hand's pose with a NaN quaternion, then with a NaN position.
            12 => bad_hand.1[2] = f64::NAN,
            13 => bad_hand.0[1] = f64::NAN,
            _ => {}
        }
        // A refused pose is skipped, not a failed tick.
        core.step(&shared, &state(k, bad_hand), now, &mut cmd)
            .unwrap_or_else(|e| panic!("tick {k}: {e}"));
        // The twin's other hand stays where it was last seen good.
        twin.step(&twin_shared, &state(k, hand), now, &mut twin_cmd)
            .unwrap_or_else(|e| panic!("twin tick {k}: {e}"));
        let e = &cmd.effectors[0];
        assert_eq!(
            (e.attractor, e.acceleration, e.stiffness, e.damping),
            {
                let t = &twin_cmd.effectors[0];
                (t.attractor, t.acceleration, t.stiffness, t.damping)
            },
            "tick {k}: the command is the one of the last good frames"
        );
        assert_eq!(cmd.flags, twin_cmd.flags, "tick {k}");
        assert!(
            cmd.flags & COMMAND_ACTIVE != 0,
            "tick {k}: still commanding"
        );
        assert!(e.acceleration.iter().all(|a| a.is_finite()));
        let (record, twin_record) = (
            shared.telemetry.pop().unwrap(),
            twin_shared.telemetry.pop().unwrap(),
        );
        assert_eq!(record.relevance, twin_record.relevance, "tick {k}");
        // A refused pose is not a fresh one: the goal goes stale more than 3 ms after its last
        // good pose (tick 4), bad poses at ticks 5, 7 and 8 notwithstanding.
        let stale = cmd.flags & COMMAND_STALE_FRAME != 0;
        assert_eq!(stale, (8..20).contains(&k), "tick {k}: stale flag");
        stale_ticks += stale as u64;
        let refused = match k {
            0..=4 => 0,
            5 | 6 => 1,
            7 => 2,
            8..=11 => 3,
            12 => 4,
            _ => 5,
        };
        assert_eq!(
            shared.status.read().frames_refused,
            refused,
            "tick {k}: poses refused so far"
        );
    }
    assert_eq!(twin_shared.status.read().frames_refused, 0);
    println!(
        "refused {} bad poses (NaN A, singular A, NaN b, NaN quaternion, NaN position); the command stayed the \
         last good frames' at all 30 ticks; the goal was flagged stale for {stale_ticks} ticks",
        shared.status.read().frames_refused
    );
}
