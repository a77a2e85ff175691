//! What the skill does not drive is damped, not left to drift: with a 2-D skill on effector 1
//! of a two-handed robot, the command decelerates effector 1 along z (`a = -UNDRIVEN_DAMPING
//! v`), while x and y follow eq. 1, and leaves effector 0 alone (it has a board and a
//! reproducer of its own). Before a Start nothing is driven at all: the command is a hold.

use skillspring_model::synthetic::ReachTask;
use skillspring_proto::lifecycle::{OnStale, ReproducerState};
use skillspring_proto::shm::{Command, COMMAND_ACTIVE, COMMAND_HOLD};
use skillspring_reproducer::core::{Run, UNDRIVEN_DAMPING};

mod support;
use support::rig::{config, fixed, loop_with, reach_message, state_at};

#[test]
fn the_axes_beyond_d_are_damped_the_other_hand_is_not_commanded_and_nothing_drives_before_start() {
    let message = reach_message(ReachTask::two_frames(2, 4), 3);
    let bindings = [("start", fixed([0.0; 3])), ("goal", fixed([0.6, 0.2, 0.0]))];
    let (shared, mut core) = loop_with(
        &message,
        &bindings,
        None,
        config(1, 1_000_000_000, OnStale::Hold),
    );
    let state = |k: u64| {
        let mut s = state_at(k, 2, [0.0; 3], [0.3, -0.2, 0.1]);
        s.effectors[1].position = [0.05, 0.02, 0.4];
        s.effectors[1].velocity = [0.1, 0.2, 0.5];
        s
    };
    let mut cmd = Command::default();

    // A model, no Start: Ready, a hold with no acceleration anywhere.
    core.step(&shared, &state(0), state(0).timestamp_ns, &mut cmd)
        .unwrap();
    assert_eq!(core.state(), ReproducerState::Ready);
    assert_eq!(cmd.flags, COMMAND_HOLD);
    assert!(cmd.effectors.iter().all(|e| e.acceleration == [0.0; 3]));

    shared.inputs.set(Run::Start);
    for k in 1..5 {
        let s = state(k);
        core.step(&shared, &s, s.timestamp_ns, &mut cmd).unwrap();
        assert_eq!(core.state(), ReproducerState::Running);
        assert_eq!(cmd.flags, COMMAND_ACTIVE);
        let damped = |v: f64| -UNDRIVEN_DAMPING * v;
        assert_eq!(
            cmd.effectors[0],
            Default::default(),
            "the other hand is another reproducer's"
        );
        let own = cmd.effectors[1].acceleration;
        assert_eq!(own[2], damped(0.5), "z, beyond the skill's D = 2");
        // x and y are eq. 1: K^P (y - x) - K^V dx with the command's own gains.
        let e = &cmd.effectors[1];
        for (r, got) in own.iter().enumerate().take(2) {
            let eq1: f64 = (0..2)
                .map(|c| {
                    e.stiffness[r * 3 + c] * (e.attractor[c] - s.effectors[1].position[c])
                        - e.damping[r * 3 + c] * s.effectors[1].velocity[c]
                })
                .sum();
            assert!((got - eq1).abs() < 1e-9, "axis {r}: {got} vs {eq1}");
        }
    }
}
