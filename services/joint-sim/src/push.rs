//! Perturbations: a force pulse on one effector, as the paper's user grabbing the robot's hand.
//! They come from a script (`--script`, applied by the loop at their times) or from a zenoh
//! query, handed to the loop through [`PushQueue`], a bounded lock-free queue the loop only
//! reads with atomics. [`ActivePushes`] is the loop's fixed-size set of pulses in progress.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use serde::Deserialize;
use skillspring_proto::shm::MAX_EFFECTORS;

pub use crate::script::ScriptError;
use crate::script::{read_entries, Timed};

/// Largest accepted force (N): beyond it a typo, not a hand.
pub const MAX_FORCE: f64 = 1.0e4;
/// Longest accepted pulse (s).
pub const MAX_DURATION: f64 = 60.0;

/// One force pulse.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Push {
    pub effector: usize,
    /// Newtons, world frame.
    pub force: [f64; 3],
    /// Seconds.
    pub duration: f64,
}

/// A push the script applies `t` seconds after the first period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptedPush {
    pub t: f64,
    pub push: Push,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BadPush {
    #[error("effector {effector} does not exist: this robot has {effectors} (0-based)")]
    Effector { effector: usize, effectors: usize },
    #[error("force must be three finite numbers of at most {MAX_FORCE} N each, got {0:?}")]
    Force([f64; 3]),
    #[error("duration must be more than 0 and at most {MAX_DURATION} s, got {0}")]
    Duration(f64),
}

impl Push {
    /// Checks a push for a robot with `effectors` effectors.
    pub fn check(&self, effectors: usize) -> Result<(), BadPush> {
        if self.effector >= effectors {
            return Err(BadPush::Effector {
                effector: self.effector,
                effectors,
            });
        }
        if !self
            .force
            .iter()
            .all(|f| f.is_finite() && f.abs() <= MAX_FORCE)
        {
            return Err(BadPush::Force(self.force));
        }
        if !(self.duration > 0.0 && self.duration <= MAX_DURATION) {
            return Err(BadPush::Duration(self.duration));
        }
        Ok(())
    }

    /// Parses and checks the JSON of a push query.
    pub fn from_json(bytes: &[u8], effectors: usize) -> Result<Push, String> {
        let push: Push = serde_json::from_slice(bytes).map_err(|e| {
            format!(
                "expected {{\"effector\": 0, \"force\": [fx, fy, fz], \"duration\": seconds}}: {e}"
            )
        })?;
        push.check(effectors).map_err(|e| e.to_string())?;
        Ok(push)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ScriptEntry {
    t: f64,
    effector: usize,
    force: [f64; 3],
    duration: f64,
}

impl Timed for ScriptEntry {
    fn t(&self) -> f64 {
        self.t
    }
    fn effector(&self) -> usize {
        self.effector
    }
}

/// Reads a push script, checks every entry and sorts it by time.
pub fn read_script(path: &Path, effectors: usize) -> Result<Vec<ScriptedPush>, ScriptError> {
    let expected = r#"{"t", "effector", "force", "duration"}"#;
    let mut script = read_entries(path, "script", expected, effectors, |e: ScriptEntry| {
        let push = Push {
            effector: e.effector,
            force: e.force,
            duration: e.duration,
        };
        push.check(effectors).map_err(|err| err.to_string())?;
        Ok(ScriptedPush { t: e.t, push })
    })?;
    script.sort_by(|a, b| a.t.total_cmp(&b.t));
    Ok(script)
}

/// Pushes waiting for the loop. Writers (zenoh threads) serialise among themselves with a
/// mutex the loop never touches; the loop pops with two atomic loads and a store.
pub struct PushQueue {
    slots: [PushSlot; PushQueue::CAPACITY],
    /// Pushes ever written; written by the (locked) writer only.
    head: AtomicU64,
    /// Pushes ever read; written by the loop only.
    tail: AtomicU64,
    writers: Mutex<()>,
}

#[derive(Default)]
struct PushSlot {
    effector: AtomicU64,
    force: [AtomicU64; 3],
    duration: AtomicU64,
}

/// The queue already holds [`PushQueue::CAPACITY`] pushes the loop has not taken yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "too many pushes pending ({}), try again in a few milliseconds",
    PushQueue::CAPACITY
)]
pub struct QueueFull;

impl Default for PushQueue {
    fn default() -> Self {
        PushQueue {
            slots: Default::default(),
            head: AtomicU64::new(0),
            tail: AtomicU64::new(0),
            writers: Mutex::new(()),
        }
    }
}

impl PushQueue {
    pub const CAPACITY: usize = 16;

    /// Hands a (checked) push to the loop.
    pub fn offer(&self, push: Push) -> Result<(), QueueFull> {
        // A poisoned lock only means another writer panicked between two stores of its own
        // slot, which it never published: the queue is intact.
        let _writer = self.writers.lock().unwrap_or_else(|e| e.into_inner());
        let head = self.head.load(Ordering::Relaxed);
        // Acquire: the loop has finished reading every slot up to `tail`.
        let tail = self.tail.load(Ordering::Acquire);
        if head - tail >= Self::CAPACITY as u64 {
            return Err(QueueFull);
        }
        let slot = &self.slots[(head % Self::CAPACITY as u64) as usize];
        slot.effector.store(push.effector as u64, Ordering::Relaxed);
        for (f, value) in slot.force.iter().zip(push.force) {
            f.store(value.to_bits(), Ordering::Relaxed);
        }
        slot.duration
            .store(push.duration.to_bits(), Ordering::Relaxed);
        // Release: the slot's stores are visible before the loop sees the new head.
        self.head.store(head + 1, Ordering::Release);
        Ok(())
    }

    /// The oldest waiting push, if any (the loop's side: no lock, no allocation).
    pub fn take(&self) -> Option<Push> {
        let tail = self.tail.load(Ordering::Relaxed);
        let head = self.head.load(Ordering::Acquire);
        if tail == head {
            return None;
        }
        let slot = &self.slots[(tail % Self::CAPACITY as u64) as usize];
        let push = Push {
            effector: slot.effector.load(Ordering::Relaxed) as usize,
            force: [
                f64::from_bits(slot.force[0].load(Ordering::Relaxed)),
                f64::from_bits(slot.force[1].load(Ordering::Relaxed)),
                f64::from_bits(slot.force[2].load(Ordering::Relaxed)),
            ],
            duration: f64::from_bits(slot.duration.load(Ordering::Relaxed)),
        };
        // Release: the slot is read before a writer may reuse it.
        self.tail.store(tail + 1, Ordering::Release);
        Some(push)
    }
}

/// Pulses in progress, at most [`ActivePushes::CAPACITY`] at once (a new one beyond that
/// replaces the one closest to its end).
// Default: no pulse in progress (std gives arrays `Default` up to 32 elements: CAPACITY's bound).
#[derive(Debug, Clone, Copy, Default)]
pub struct ActivePushes {
    pulses: [Pulse; ActivePushes::CAPACITY],
}

#[derive(Debug, Clone, Copy, Default)]
struct Pulse {
    effector: usize,
    force: [f64; 3],
    /// Periods left to apply it.
    periods_left: u64,
}

impl ActivePushes {
    pub const CAPACITY: usize = 32;

    /// Starts a pulse lasting `duration` rounded to whole periods of `dt` (at least one), so its
    /// impulse is `force * periods * dt`.
    pub fn start(&mut self, push: Push, dt: f64) {
        let periods = ((push.duration / dt).round() as u64).max(1);
        let slot = self
            .pulses
            .iter_mut()
            .min_by_key(|p| p.periods_left)
            .expect("CAPACITY > 0");
        *slot = Pulse {
            effector: push.effector,
            force: push.force,
            periods_left: periods,
        };
    }

    /// The summed force on each effector during this period; then every pulse is one period
    /// shorter.
    pub fn forces_this_period(&mut self) -> [[f64; 3]; MAX_EFFECTORS] {
        let mut forces = [[0.0; 3]; MAX_EFFECTORS];
        for p in self.pulses.iter_mut().filter(|p| p.periods_left > 0) {
            if let Some(f) = forces.get_mut(p.effector) {
                for (total, force) in f.iter_mut().zip(p.force) {
                    *total += force;
                }
            }
            p.periods_left -= 1;
        }
        forces
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn push(effector: usize, fx: f64) -> Push {
        Push {
            effector,
            force: [fx, 0.0, 0.0],
            duration: 0.01,
        }
    }

    #[test]
    fn the_queue_hands_over_pushes_in_order_and_refuses_when_full() {
        let q = PushQueue::default();
        assert_eq!(q.take(), None);
        for i in 0..PushQueue::CAPACITY {
            q.offer(push(0, i as f64)).unwrap();
        }
        assert_eq!(q.offer(push(0, 99.0)), Err(QueueFull));
        assert_eq!(q.take(), Some(push(0, 0.0)));
        q.offer(push(0, 100.0)).unwrap();
        for i in 1..PushQueue::CAPACITY {
            assert_eq!(q.take(), Some(push(0, i as f64)));
        }
        assert_eq!(q.take(), Some(push(0, 100.0)));
        assert_eq!(q.take(), None);
    }

    #[test]
    fn the_queue_loses_nothing_between_threads() {
        let q = std::sync::Arc::new(PushQueue::default());
        let writer = {
            let q = std::sync::Arc::clone(&q);
            std::thread::spawn(move || {
                for i in 0..10_000 {
                    while q.offer(push(0, i as f64)).is_err() {
                        std::thread::yield_now();
                    }
                }
            })
        };
        let mut next = 0;
        while next < 10_000 {
            if let Some(p) = q.take() {
                assert_eq!(p.force[0], next as f64);
                next += 1;
            }
        }
        writer.join().unwrap();
    }

    #[test]
    fn pulses_last_their_duration_in_periods_and_add_up() {
        let mut active = ActivePushes::default();
        let dt = 1e-3;
        active.start(
            Push {
                effector: 1,
                force: [1.0, 2.0, 3.0],
                duration: 0.003,
            },
            dt,
        );
        active.start(
            Push {
                effector: 1,
                force: [1.0, 0.0, 0.0],
                duration: 0.001,
            },
            dt,
        );
        assert_eq!(active.forces_this_period(), [[0.0; 3], [2.0, 2.0, 3.0]]);
        assert_eq!(active.forces_this_period(), [[0.0; 3], [1.0, 2.0, 3.0]]);
        assert_eq!(active.forces_this_period(), [[0.0; 3], [1.0, 2.0, 3.0]]);
        assert_eq!(active.forces_this_period(), [[0.0; 3]; 2]);
    }

    #[test]
    fn bad_pushes_say_what_is_wrong() {
        let e = Push::from_json(br#"{"effector": 2, "force": [1,0,0], "duration": 0.1}"#, 2)
            .unwrap_err();
        assert!(e.contains("effector 2 does not exist"), "{e}");
        let e =
            Push::from_json(br#"{"effector": 0, "force": [1,0], "duration": 0.1}"#, 1).unwrap_err();
        assert!(e.contains("expected {\"effector\""), "{e}");
        let e =
            Push::from_json(br#"{"effector": 0, "force": [1,0,0], "duration": 0}"#, 1).unwrap_err();
        assert!(e.contains("duration"), "{e}");
        let e = Push::from_json(br#"{"effector": 0, "force": [1e9,0,0], "duration": 1}"#, 1)
            .unwrap_err();
        assert!(e.contains("force"), "{e}");
        assert_eq!(
            Push::from_json(br#"{"effector": 0, "force": [1,0,0], "duration": 0.5}"#, 1),
            Ok(Push {
                effector: 0,
                force: [1.0, 0.0, 0.0],
                duration: 0.5
            })
        );
    }

    #[test]
    fn scripts_are_checked_and_sorted() {
        let path = skillspring_test_support::temp_file(
            "joint-sim-script",
            "pushes.json",
            r#"[{"t": 0.5, "effector": 0, "force": [1, 0, 0], "duration": 0.1},
                {"t": 0.2, "effector": 1, "force": [0, 1, 0], "duration": 0.1}]"#,
        );
        let script = read_script(&path, 2).unwrap();
        assert_eq!(script.len(), 2);
        assert_eq!(script[0].t, 0.2);
        assert_eq!(script[1].push.effector, 0);
        let e = read_script(&path, 1).unwrap_err().to_string();
        assert!(e.contains("entry 1") && e.contains("effector 1"), "{e}");
        std::fs::write(
            &path,
            r#"[{"t": -1, "effector": 0, "force": [1, 0, 0], "duration": 0.1}]"#,
        )
        .unwrap();
        assert!(read_script(&path, 1).is_err());
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }
}
