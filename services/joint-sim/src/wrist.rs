//! The wrists' scripts: each effector's orientation until a command turns it (`spin.rs`). It
//! is held at `--orientation` (the identity by default) and turned by a `--wrist` script of
//! keyframes, slerped between them, so that a frame bound to an effector (the other hand,
//! `effector:N`) turns as a real hand's does. The loop reads it once per period from the preloaded keys: no
//! allocation, a cursor per effector that only moves forward.

use std::path::Path;

use serde::Deserialize;
use skillspring_proto::quat::{slerp, unit_quaternion};
use skillspring_proto::shm::MAX_EFFECTORS;

use crate::script::{read_entries, ScriptError, Timed};

/// One keyframe: the wrist's orientation (`[x, y, z, w]`, world frame) at `t` seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WristKey {
    pub t: f64,
    pub orientation: [f64; 4],
}

/// What the keyframes' `t` counts from (`--wrist-clock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WristClock {
    /// The loop's first period.
    Start,
    /// The first period a command drives the effector (its skill's start).
    Drive,
}

/// Every effector's keyframes, sorted by time; the first is the start orientation at t = 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Wrists {
    keys: [Vec<WristKey>; MAX_EFFECTORS],
    pub clock: WristClock,
}

impl Wrists {
    /// Wrists held at `start` (one orientation per effector) and turned by `script`, its
    /// times counted on `clock`.
    pub fn new(
        start: [[f64; 4]; MAX_EFFECTORS],
        mut script: Vec<(usize, WristKey)>,
        clock: WristClock,
    ) -> Self {
        script.sort_by(|a, b| a.1.t.total_cmp(&b.1.t));
        let keys = std::array::from_fn(|e| {
            let first = WristKey {
                t: 0.0,
                orientation: start[e],
            };
            let turns = script.iter().filter(|(k, _)| *k == e).map(|(_, key)| *key);
            std::iter::once(first).chain(turns).collect()
        });
        Wrists { keys, clock }
    }

    /// Effector `e`'s orientation at `t` s; `cursor` (0 at first, one per effector, `t` never
    /// decreasing between calls) keeps the search O(1) per period.
    pub fn at(&self, e: usize, t: f64, cursor: &mut usize) -> [f64; 4] {
        let keys = &self.keys[e];
        while *cursor + 1 < keys.len() && keys[*cursor + 1].t <= t {
            *cursor += 1;
        }
        let k0 = keys[*cursor];
        match keys.get(*cursor + 1) {
            Some(k1) if k1.t > k0.t => {
                slerp(k0.orientation, k1.orientation, (t - k0.t) / (k1.t - k0.t))
            }
            _ => k0.orientation,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    t: f64,
    effector: usize,
    orientation: [f64; 4],
}

impl Timed for Entry {
    fn t(&self) -> f64 {
        self.t
    }
    fn effector(&self) -> usize {
        self.effector
    }
}

/// Reads a wrist script: each entry's time (>= 0 s), effector (below `effectors`) and unit
/// quaternion (normalised within 1 %) checked.
pub fn read_wrist_script(
    path: &Path,
    effectors: usize,
) -> Result<Vec<(usize, WristKey)>, ScriptError> {
    let expected = r#"{"t", "effector", "orientation": [qx, qy, qz, qw]}"#;
    read_entries(path, "wrist script", expected, effectors, |e: Entry| {
        let orientation = unit_quaternion(e.orientation)?;
        Ok((
            e.effector,
            WristKey {
                t: e.t,
                orientation,
            },
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

    fn about_z(angle: f64) -> [f64; 4] {
        [0.0, 0.0, (angle / 2.0).sin(), (angle / 2.0).cos()]
    }

    #[test]
    fn a_wrist_holds_its_start_then_turns_through_its_keys_and_stays_at_the_last() {
        let quarter = about_z(std::f64::consts::FRAC_PI_2);
        let script = vec![
            (
                1,
                WristKey {
                    t: 2.0,
                    orientation: IDENTITY,
                },
            ),
            (
                0,
                WristKey {
                    t: 1.0,
                    orientation: quarter,
                },
            ),
        ];
        let w = Wrists::new([IDENTITY, quarter], script, WristClock::Start);
        let mut cursor = [0; MAX_EFFECTORS];
        let at = |e: usize, t: f64, c: &mut usize| w.at(e, t, c);
        // Effector 0: from the identity at t = 0 to a quarter turn at t = 1, then held.
        assert_eq!(at(0, 0.0, &mut cursor[0]), IDENTITY);
        let half = at(0, 0.5, &mut cursor[0]);
        let eighth = about_z(std::f64::consts::FRAC_PI_4);
        assert!(
            half.iter().zip(eighth).all(|(a, b)| (a - b).abs() < 1e-12),
            "{half:?}"
        );
        assert_eq!(at(0, 1.0, &mut cursor[0]), quarter);
        assert_eq!(at(0, 30.0, &mut cursor[0]), quarter);
        // Effector 1: its own keys only, back from a quarter turn to the identity by t = 2.
        let one = at(1, 1.0, &mut cursor[1]);
        assert!(
            one.iter().zip(eighth).all(|(a, b)| (a - b).abs() < 1e-12),
            "{one:?}"
        );
        assert_eq!(at(1, 2.5, &mut cursor[1]), IDENTITY);
    }

    #[test]
    fn bad_wrist_scripts_are_refused_with_the_entry() {
        let dir = std::env::temp_dir().join(format!("wrist-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cases = [
            (
                r#"[{"t": -1, "effector": 0, "orientation": [0, 0, 0, 1]}]"#,
                "t must be",
            ),
            (
                r#"[{"t": 1, "effector": 2, "orientation": [0, 0, 0, 1]}]"#,
                "effector 2 does not exist",
            ),
            (
                r#"[{"t": 1, "effector": 0, "orientation": [0, 0, 0, 2]}]"#,
                "norm",
            ),
            (r#"[{"t": 1, "effector": 0}]"#, "expected a JSON list"),
        ];
        for (i, (text, expected)) in cases.iter().enumerate() {
            let path = dir.join(format!("{i}.json"));
            std::fs::write(&path, text).unwrap();
            let err = read_wrist_script(&path, 2).unwrap_err().to_string();
            assert!(err.contains(expected), "{text}: {err}");
        }
        let good = dir.join("good.json");
        std::fs::write(
            &good,
            r#"[{"t": 0.5, "effector": 1, "orientation": [0, 0, 1, 0]}]"#,
        )
        .unwrap();
        let keys = read_wrist_script(&good, 2).unwrap();
        assert_eq!(
            keys,
            vec![(
                1,
                WristKey {
                    t: 0.5,
                    orientation: [0.0, 0.0, 1.0, 0.0]
                }
            )]
        );
    }
}
