//! A loop (`Core` and its `Shared`) with a trained reach model, for the tests that drive the
//! tick directly, state by state.

use std::collections::HashMap;

use skillspring_model::synthetic::ReachTask;
use skillspring_proto::lifecycle::OnStale;
use skillspring_proto::shm::RobotState;
use skillspring_proto::wire::ModelMessage;
use skillspring_reproducer::core::{Core, CoreConfig, Shared};
use skillspring_reproducer::prepare::{identity, prepare, Binding, Slots};
use skillspring_test_support::models::{model_message, trained_reach};

/// The joint side's period in these tests (1 kHz).
pub const PERIOD_NS: u64 = 1_000_000;

/// When these tests' first state is measured (CLOCK_MONOTONIC ns, well past 0).
pub const T0_NS: u64 = 1_000_000_000;

/// The joint side's state `k`, measured `k` periods after [`T0_NS`], of `effector_count`
/// effectors: effector 0 at `position`, moving at `velocity`; the others at rest at 0 (a test
/// places them).
pub fn state_at(k: u64, effector_count: u32, position: [f64; 3], velocity: [f64; 3]) -> RobotState {
    let mut s = RobotState {
        seq: k,
        timestamp_ns: T0_NS + k * PERIOD_NS,
        effector_count,
        ..Default::default()
    };
    s.effectors[0].position = position;
    s.effectors[0].velocity = velocity;
    s
}

/// Version 1 of skill `reach`, trained with K components on generated demos.
pub fn reach_message(task: ReachTask, components: usize) -> ModelMessage {
    model_message("reach", 1, &trained_reach(&task, components))
}

/// A fixed frame at `b` (identity rotation).
pub fn fixed(b: [f64; 3]) -> Binding {
    Binding::Fixed { a: identity(), b }
}

/// The loop's settings: 1 kHz, a telemetry record every tick.
pub fn config(effector: usize, max_frame_age_ns: u64, on_stale: OnStale) -> CoreConfig {
    CoreConfig {
        effector,
        period_ns: PERIOD_NS,
        max_frame_age_ns,
        telemetry_every: 1,
        on_stale,
    }
}

/// A loop with `message` prepared for `bindings` (and variable stiffness if given), handed to
/// it, not yet started.
pub fn loop_with(
    message: &ModelMessage,
    bindings: &[(&str, Binding)],
    stiffness: Option<(f64, f64)>,
    config: CoreConfig,
) -> (Shared, Core) {
    let bindings: HashMap<String, Binding> = bindings
        .iter()
        .map(|(n, b)| (n.to_string(), b.clone()))
        .collect();
    let mut slots = Slots::for_bindings(&bindings).unwrap();
    let prepared = prepare(message, &bindings, &mut slots, stiffness, None).unwrap();
    let shared = Shared::default();
    assert!(shared.models.put(Box::new(prepared)).is_none());
    (shared, Core::new(config))
}
