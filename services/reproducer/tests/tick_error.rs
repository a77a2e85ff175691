//! A tick that fails is a hold, not silence: when the model cannot evaluate eq. 1 at a state
//! (here a measured position or velocity that is not finite, as from a glitching encoder),
//! the loop answers that state with `COMMAND_HOLD` and no acceleration, so the joint side
//! decelerates to rest in that very period instead of after its watchdog, and counts the
//! failure in `Status::tick_errors`. The next good state is answered as before.

use skillspring_model::synthetic::ReachTask;
use skillspring_proto::lifecycle::OnStale;
use skillspring_proto::shm::{Command, COMMAND_ACTIVE, COMMAND_HOLD};
use skillspring_reproducer::core::{Core, Run, Shared};
use skillspring_reproducer::rt::answer;

mod support;
use support::rig::{config, fixed, loop_with, reach_message, state_at};

/// A running loop with the 3-D reach model, every frame fixed.
fn running_loop() -> (Shared, Core) {
    let message = reach_message(
        ReachTask {
            dim: 3,
            demos: 5,
            ..ReachTask::default()
        },
        4,
    );
    let bindings = [
        ("start", fixed([0.0, 0.0, 0.0])),
        ("goal", fixed([0.8, 0.3, 0.05])),
        ("distractor", fixed([0.5, 0.2, 0.1])),
    ];
    let (shared, core) = loop_with(
        &message,
        &bindings,
        None,
        config(0, 1_000_000_000, OnStale::Hold),
    );
    shared.inputs.set(Run::Start);
    (shared, core)
}

#[test]
fn a_failed_tick_is_answered_with_a_hold_and_counted() {
    let (shared, mut core) = running_loop();
    let mut command = Command::default();
    // Ticks 7 and 8: a NaN position; tick 12: an infinite velocity. The rest are good.
    let bad = [7u64, 8, 12];
    for k in 0..20u64 {
        let mut state = state_at(k, 1, [0.01 * k as f64, 0.0, 0.0], [0.1, 0.0, 0.0]);
        match k {
            7 | 8 => state.effectors[0].position[1] = f64::NAN,
            12 => state.effectors[0].velocity[2] = f64::INFINITY,
            _ => {}
        }
        answer(&mut core, &shared, &state, state.timestamp_ns, &mut command);

        // Every answer names its state and the effectors it is for (a joint side refuses a
        // command for no effector), and is numbered.
        assert_eq!(command.seq, k, "tick {k}");
        assert_eq!(command.state_seq, k, "tick {k}");
        assert_eq!(command.state_timestamp_ns, state.timestamp_ns, "tick {k}");
        assert_eq!(command.effector_count, 1, "tick {k}");
        let acceleration = command.effectors[0].acceleration;
        if bad.contains(&k) {
            assert_eq!(
                command.flags, COMMAND_HOLD,
                "tick {k}: a hold, nothing else"
            );
            assert_eq!(acceleration, [0.0; 3], "tick {k}");
        } else {
            assert_eq!(command.flags, COMMAND_ACTIVE, "tick {k}: an active command");
            assert!(
                acceleration.iter().all(|a| a.is_finite()) && acceleration != [0.0; 3],
                "tick {k}: {acceleration:?}"
            );
        }
        let failed_so_far = bad.iter().filter(|&&b| b <= k).count() as u64;
        assert_eq!(shared.status.read().tick_errors, failed_so_far, "tick {k}");
    }
    // Every state was a tick of the core, the failed ones too.
    assert_eq!(shared.status.read().ticks, 20);
}
