//! The zenoh side of the effector poses (with a session and `--pose-rate` > 0): a tokio task
//! that samples the loop's [`PoseSnapshot`] at the pose rate and puts each effector's
//! [`FramePose`] on `<prefix>/joint/<robot>/effector/<n>`, through one publisher per effector
//! declared once. The loop never waits on it: it only writes the snapshot.
//!
//! A sample is put only when the loop measured a new period since the last one (a stalled
//! loop publishes nothing rather than an old pose under a new stamp); its `captured_ns` is the
//! period's own measurement time, on the UNIX clock. Publishing drops under congestion (the
//! newest pose is the one that matters), and a failed put is counted and logged at most once a
//! second: the service keeps running.

use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{encoding, payload, LinkError};
use skillspring_proto::shm::monotonic_ns;
use skillspring_proto::wire::{unix_ns, FramePose};
use tokio::sync::oneshot;
use tokio::time::MissedTickBehavior;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use crate::pose::{frame_pose, unix_time_of, PoseSnapshot};

/// A failed put is logged at most this often (the rest are counted).
const PUT_ERROR_LOG_EVERY: Duration = Duration::from_secs(1);

/// What the publisher did, for the exit line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PoseCounts {
    /// Samples put (one per effector per tick with a new measurement).
    pub published: u64,
    pub put_errors: u64,
}

/// One publisher per effector, on `keys.effector_pose(robot, n)`.
pub async fn declare(
    session: &Session,
    keys: &Keys,
    robot: &str,
    effectors: usize,
) -> Result<Vec<Publisher<'static>>, LinkError> {
    let mut publishers = Vec::with_capacity(effectors);
    for n in 0..effectors {
        let publisher = session
            .declare_publisher(keys.effector_pose(robot, n))
            .encoding(encoding::<FramePose>())
            .congestion_control(CongestionControl::Drop)
            .await
            .map_err(LinkError::from)?;
        publishers.push(publisher);
    }
    Ok(publishers)
}

/// Publishes every `period` until `stop` is sent (or its sender dropped); then undeclares the
/// publishers and returns what it did.
pub async fn run(
    publishers: Vec<Publisher<'static>>,
    snapshot: &PoseSnapshot,
    period: Duration,
    mut stop: oneshot::Receiver<()>,
) -> PoseCounts {
    let mut counts = PoseCounts::default();
    let mut tick = tokio::time::interval(period);
    // Behind (a busy host): the next sample at the next whole period, no burst of catch-ups.
    tick.set_missed_tick_behavior(MissedTickBehavior::Skip);
    let mut last_seq = None;
    let mut last_error_log: Option<Instant> = None;
    loop {
        tokio::select! {
            _ = &mut stop => break,
            _ = tick.tick() => {}
        }
        let Some(m) = snapshot.read() else { continue };
        if last_seq == Some(m.state_seq) {
            continue;
        }
        last_seq = Some(m.state_seq);
        // The two clocks read together, after the measurement: its age moves it to UNIX time.
        let captured_ns = unix_time_of(m.measured_ns, unix_ns(), monotonic_ns());
        for (publisher, (position, orientation)) in publishers
            .iter()
            .zip(m.positions.into_iter().zip(m.orientations))
        {
            let pose = frame_pose(position, orientation, captured_ns);
            match publisher.put(payload(&pose)).await {
                Ok(()) => counts.published += 1,
                Err(e) => {
                    counts.put_errors += 1;
                    if last_error_log.is_none_or(|t| t.elapsed() >= PUT_ERROR_LOG_EVERY) {
                        last_error_log = Some(Instant::now());
                        tracing::warn!(
                            key = %publisher.key_expr(),
                            error = %e,
                            put_errors = counts.put_errors,
                            "cannot publish an effector pose (logged at most once a second)"
                        );
                    }
                }
            }
        }
    }
    for publisher in publishers {
        let _ = publisher.undeclare().await;
    }
    counts
}
