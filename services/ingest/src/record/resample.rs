//! Poses that arrived at their own times, on one clock: every source's samples sorted by
//! capture time, the span they all cover, each source read at every tick of `--rate` by
//! interpolation (linear for positions, slerp for orientations), and a gap longer than the
//! bound refused rather than bridged. Pure functions, tested here; the [`Recorder`](super::Recorder) feeds them.

use skillspring_proto::files::{Demo, FrameMatrix, FrameOffset, FrameSpec};
use skillspring_proto::quat::{rotation_matrix, slerp};

use crate::sources::Pose;

/// One pose and when it was measured (UNIX ns on the sensor's clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timed {
    pub captured_ns: u64,
    pub pose: Pose,
}

/// What one role of the recording (the hand, a frame, the input) reads.
#[derive(Debug, Clone, PartialEq)]
pub enum Series {
    /// Samples of a source, in arrival order (sorted by [`Series::sorted`]).
    Sampled { label: String, samples: Vec<Timed> },
    /// A fixed pose: every tick.
    Fixed(Pose),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResampleError {
    #[error(
        "{label}: {got} samples received, at least 2 are needed: is it publishing (on {key})?"
    )]
    TooFew {
        label: String,
        key: String,
        got: usize,
    },
    #[error(
        "the sources do not overlap in time ({0}): were they all publishing at once, on one clock?"
    )]
    NoOverlap(String),
    #[error("the sources overlap for {span_s:.3} s, less than two ticks of --rate {rate} Hz")]
    TooShort { span_s: f64, rate: f64 },
    #[error("{label}: no sample for {gap_ms:.0} ms from {at_s:.3} s into the recording, longer than --max-gap-ms {max_ms}: the demo is not written (record again, or raise the bound if the source is that slow)")]
    Gap {
        label: String,
        gap_ms: f64,
        at_s: f64,
        max_ms: f64,
    },
}

/// The common clock: the first tick and the number of ticks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    pub start_ns: u64,
    pub period_ns: f64,
    pub ticks: usize,
}

impl Clock {
    pub fn at(&self, k: usize) -> u64 {
        self.start_ns + (k as f64 * self.period_ns).round() as u64
    }
}

/// Sorts by capture time and keeps one sample per capture time (the last to arrive): a pose
/// delivered twice (two routes, a replay) is one measurement.
pub fn sorted(mut samples: Vec<Timed>) -> Vec<Timed> {
    samples.sort_by_key(|s| s.captured_ns);
    let mut out: Vec<Timed> = Vec::with_capacity(samples.len());
    for s in samples {
        match out.last_mut() {
            Some(last) if last.captured_ns == s.captured_ns => *last = s,
            _ => out.push(s),
        }
    }
    out
}

/// The ticks of `rate` Hz within the span every sampled series covers, after checking that no
/// series has a gap longer than `max_gap_ns` inside it. `keys` names each series' key for the
/// error of a silent source.
pub fn clock(
    series: &[(&Series, &str)],
    rate: f64,
    max_gap_ns: u64,
) -> Result<Clock, ResampleError> {
    let mut start = 0u64;
    let mut end = u64::MAX;
    let mut spans = Vec::new();
    for (s, key) in series {
        let Series::Sampled { label, samples } = s else {
            continue;
        };
        if samples.len() < 2 {
            return Err(ResampleError::TooFew {
                label: label.clone(),
                key: key.to_string(),
                got: samples.len(),
            });
        }
        let (first, last) = (
            samples[0].captured_ns,
            samples[samples.len() - 1].captured_ns,
        );
        spans.push(format!(
            "{label}: {:.3}-{:.3} s",
            first as f64 / 1e9 % 1000.0,
            last as f64 / 1e9 % 1000.0
        ));
        start = start.max(first);
        end = end.min(last);
    }
    if end == u64::MAX {
        // Fixed poses only: nothing was recorded.
        return Err(ResampleError::NoOverlap(
            "every source is fixed: give the hand a source that moves".into(),
        ));
    }
    if end <= start {
        return Err(ResampleError::NoOverlap(spans.join(", ")));
    }
    let period_ns = 1e9 / rate;
    let ticks = ((end - start) as f64 / period_ns).floor() as usize + 1;
    if ticks < 2 {
        return Err(ResampleError::TooShort {
            span_s: (end - start) as f64 / 1e9,
            rate,
        });
    }
    for (s, _) in series {
        if let Series::Sampled { label, samples } = s {
            check_gaps(label, samples, start, end, max_gap_ns)?;
        }
    }
    Ok(Clock {
        start_ns: start,
        period_ns,
        ticks,
    })
}

/// A gap between two consecutive samples that overlaps `[start, end]` and is longer than the
/// bound is refused.
fn check_gaps(
    label: &str,
    samples: &[Timed],
    start: u64,
    end: u64,
    max_gap_ns: u64,
) -> Result<(), ResampleError> {
    for w in samples.windows(2) {
        let (a, b) = (w[0].captured_ns, w[1].captured_ns);
        if b > start && a < end && b - a > max_gap_ns {
            return Err(ResampleError::Gap {
                label: label.to_string(),
                gap_ms: (b - a) as f64 / 1e6,
                at_s: a.saturating_sub(start) as f64 / 1e9,
                max_ms: max_gap_ns as f64 / 1e6,
            });
        }
    }
    Ok(())
}

/// The series read at every tick of `clock`: between the two samples around a tick, the
/// position linearly and the orientation by slerp.
pub fn resample(series: &Series, clock: &Clock) -> Vec<Pose> {
    let samples = match series {
        Series::Fixed(p) => return vec![*p; clock.ticks],
        Series::Sampled { samples, .. } => samples,
    };
    let mut out = Vec::with_capacity(clock.ticks);
    let mut i = 0;
    for k in 0..clock.ticks {
        let t = clock.at(k);
        // Ticks increase: the bracketing pair only moves forward.
        while i + 2 < samples.len() && samples[i + 1].captured_ns <= t {
            i += 1;
        }
        let (a, b) = (&samples[i], &samples[i + 1]);
        let s = if b.captured_ns == a.captured_ns {
            0.0
        } else {
            ((t as f64 - a.captured_ns as f64) / (b.captured_ns - a.captured_ns) as f64)
                .clamp(0.0, 1.0)
        };
        let p =
            [0, 1, 2].map(|r| a.pose.position[r] + s * (b.pose.position[r] - a.pose.position[r]));
        out.push(Pose {
            position: p,
            orientation: slerp(a.pose.orientation, b.pose.orientation, s),
        });
    }
    out
}

/// A candidate frame from its poses, one per tick: constant when every pose is the first.
pub fn frame_spec(poses: &[Pose]) -> FrameSpec {
    let matrix = |p: &Pose| -> Vec<Vec<f64>> {
        rotation_matrix(p.orientation)
            .chunks(3)
            .map(<[f64]>::to_vec)
            .collect()
    };
    if poses.iter().all(|p| *p == poses[0]) {
        return FrameSpec {
            a: FrameMatrix::Constant(matrix(&poses[0])),
            b: FrameOffset::Constant(poses[0].position.to_vec()),
        };
    }
    FrameSpec {
        a: FrameMatrix::Moving(poses.iter().map(matrix).collect()),
        b: FrameOffset::Moving(poses.iter().map(|p| p.position.to_vec()).collect()),
    }
}

/// One demonstration: the hand's positions (and with `orientation` its orientations, `q`), the
/// frames' poses and the input's positions at every tick (time stamps left to the file's `dt`:
/// the ticks are uniform).
pub fn demo(
    hand: &[Pose],
    frames: &[Vec<Pose>],
    input: Option<&[Pose]>,
    orientation: bool,
) -> Demo {
    Demo {
        q: orientation.then(|| hand.iter().map(|p| p.orientation.to_vec()).collect()),
        t: None,
        x: hand.iter().map(|p| p.position.to_vec()).collect(),
        dx: None,
        ddx: None,
        input: input.map(|poses| poses.iter().map(|p| p.position.to_vec()).collect()),
        frames: frames.iter().map(|poses| frame_spec(poses)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn at(x: f64, yaw: f64) -> Pose {
        Pose {
            position: [x, 2.0 * x, 0.0],
            orientation: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()],
        }
    }

    fn line(label: &str, from_ms: u64, every_ms: u64, n: u64) -> Series {
        // x moves 1 m/s, the yaw 1 rad/s: both known at any time.
        let samples = (0..n)
            .map(|i| {
                let t = from_ms + i * every_ms;
                Timed {
                    captured_ns: t * MS,
                    pose: at(t as f64 / 1000.0, t as f64 / 1000.0),
                }
            })
            .collect();
        Series::Sampled {
            label: label.into(),
            samples,
        }
    }

    #[test]
    fn sources_at_their_own_rates_meet_on_one_clock_over_their_common_span() {
        // 30 Hz mocap from 0.1 s, 120 Hz from 0 s; 100 Hz ticks over what both cover.
        let slow = line("hand", 100, 33, 40);
        let fast = line("goal", 0, 8, 200);
        let c = clock(&[(&slow, "k1"), (&fast, "k2")], 100.0, 100 * MS).unwrap();
        assert_eq!(c.start_ns, 100 * MS);
        // Both cover 0.1 s to 1.387 s (slow's last) vs 1.592 s: 129 ticks of 10 ms.
        assert_eq!(c.ticks, 129);
        for series in [&slow, &fast] {
            let poses = resample(series, &c);
            assert_eq!(poses.len(), c.ticks);
            for (k, p) in poses.iter().enumerate() {
                let t = c.at(k) as f64 / 1e9;
                let want = at(t, t);
                // Linear motion: exact; the yaw by slerp at constant rate: exact too.
                assert!(
                    (p.position[0] - want.position[0]).abs() < 1e-9,
                    "{k}: {p:?}"
                );
                assert!((p.position[1] - want.position[1]).abs() < 1e-9);
                for i in 0..4 {
                    assert!((p.orientation[i] - want.orientation[i]).abs() < 1e-9, "{k}");
                }
            }
        }
    }

    #[test]
    fn duplicates_and_late_arrivals_are_sorted_out() {
        let s = |t: u64, x: f64| Timed {
            captured_ns: t,
            pose: at(x, 0.0),
        };
        let got = sorted(vec![s(3, 3.0), s(1, 1.0), s(2, 2.0), s(2, 2.5)]);
        assert_eq!(got, vec![s(1, 1.0), s(2, 2.5), s(3, 3.0)]);
    }

    #[test]
    fn a_gap_inside_the_span_is_refused_with_where_it_is() {
        let Series::Sampled { mut samples, .. } = line("hand", 0, 10, 100) else {
            unreachable!()
        };
        // 150 ms missing from 0.5 s.
        samples.retain(|s| !(510 * MS..650 * MS).contains(&s.captured_ns));
        let hand = Series::Sampled {
            label: "hand".into(),
            samples,
        };
        let e = clock(&[(&hand, "k")], 100.0, 100 * MS).unwrap_err();
        let ResampleError::Gap { gap_ms, at_s, .. } = e else {
            panic!("{e}")
        };
        assert!((gap_ms - 150.0).abs() < 1e-6 && (at_s - 0.5).abs() < 1e-9);
        assert!(clock(&[(&hand, "k")], 100.0, 200 * MS).is_ok());
    }

    #[test]
    fn silence_no_overlap_and_fixed_only_are_refused() {
        let one = line("hand", 0, 10, 1);
        assert!(matches!(
            clock(&[(&one, "skill/poses/hand")], 100.0, 100 * MS),
            Err(ResampleError::TooFew { got: 1, .. })
        ));
        let early = line("hand", 0, 10, 10);
        let late = line("goal", 500, 10, 10);
        assert!(matches!(
            clock(&[(&early, "a"), (&late, "b")], 100.0, 100 * MS),
            Err(ResampleError::NoOverlap(_))
        ));
        let fixed = Series::Fixed(at(0.0, 0.0));
        assert!(matches!(
            clock(&[(&fixed, "")], 100.0, 100 * MS),
            Err(ResampleError::NoOverlap(_))
        ));
        let short = line("hand", 0, 5, 2);
        assert!(matches!(
            clock(&[(&short, "")], 100.0, 100 * MS),
            Err(ResampleError::TooShort { .. })
        ));
    }

    #[test]
    fn a_still_frame_is_constant_and_a_moving_one_per_tick() {
        let c = Clock {
            start_ns: 0,
            period_ns: 1e7,
            ticks: 3,
        };
        let still = frame_spec(&resample(&Series::Fixed(at(1.0, 0.0)), &c));
        assert_eq!(still.b, FrameOffset::Constant(vec![1.0, 2.0, 0.0]));
        let moving = frame_spec(&[at(0.0, 0.0), at(1.0, 0.0)]);
        assert!(matches!(moving.b, FrameOffset::Moving(ref b) if b.len() == 2));
        let hand = [at(0.0, 0.0), at(1.0, 0.5)];
        let d = demo(&hand, &[vec![at(0.0, 0.0); 2]], None, false);
        assert_eq!(d.x, vec![vec![0.0, 0.0, 0.0], vec![1.0, 2.0, 0.0]]);
        assert_eq!(d.frames.len(), 1);
        assert_eq!(d.q, None, "the orientation only when asked");
        let d = demo(&hand, &[vec![at(0.0, 0.0); 2]], None, true);
        assert_eq!(
            d.q,
            Some(hand.iter().map(|p| p.orientation.to_vec()).collect())
        );
    }
}
