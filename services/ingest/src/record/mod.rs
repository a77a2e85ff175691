//! The recorder: one demonstration from live pose sources (a mocap bridge's named streams,
//! ROS 2 topics, a robot's effectors under kinesthetic teaching, fixed poses). Every sample is
//! kept with its capture time while recording (and, with an MCAP path, logged as it arrived,
//! [`McapLog`]); at the end the sources are put on one clock ([`resample`]), optionally
//! smoothed, and made a demo ([`Recording::demo`]; with [`RecordConfig::orientation`] the
//! hand's orientations, slerped onto the clock, are its `q`). `skill record` is its front end: flags,
//! the live lines, the demos file and the trainer.

pub mod resample;
mod track;

use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use skillspring_proto::files::Demo;
use skillspring_proto::keys::{check_name, Keys};
use zenoh::Session;

use crate::mcap_log::{McapLog, McapLogError};
use crate::sources::{PoseSource, SourceError};
use resample::{ResampleError, Series};
use track::Track;
pub use track::{TrackStatus, TrackSummary};

/// Longest recording (s), and the most samples kept per source: 10 minutes at 1 kHz.
pub const MAX_SECONDS: f64 = 600.0;
pub const MAX_SAMPLES: usize = 600_000;

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    pub roles: Roles,
    pub sampling: Sampling,
    /// The keys of named streams and robots.
    pub keys: Keys,
    /// The ROS 2 domain of `ros2:` sources.
    pub ros_domain: u32,
    /// Log every received sample as it arrived to this MCAP file.
    pub mcap: Option<PathBuf>,
    /// Record the hand's orientation too, as the demo's `q` (slerp onto the clock).
    pub orientation: bool,
}

/// The demo's roles and where each one's poses come from.
#[derive(Debug, Clone)]
pub struct Roles {
    /// Where the demonstrated hand is.
    pub hand: PoseSource,
    /// The candidate frames, named, in the demo's frame order.
    pub frames: Vec<(String, PoseSource)>,
    /// For task-variable skills: the source whose position is the input.
    pub input: Option<PoseSource>,
}

/// How the sources are put on one clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampling {
    /// The demo's sampling rate (Hz, 1..=1000): every source is interpolated onto this clock.
    pub rate: f64,
    /// Longest time between two samples of a source that is interpolated over (ms, above 0).
    pub max_gap_ms: f64,
    /// Smooth the hand's positions and derive its velocities and accelerations by a local
    /// polynomial fit over this many seconds.
    pub smooth: Option<f64>,
}

impl Sampling {
    /// The rate, the gap and the window in range.
    fn check(&self) -> Result<(), RecordError> {
        let bad = |m: String| Err(RecordError::Config(m));
        if !(self.rate.is_finite() && (1.0..=1000.0).contains(&self.rate)) {
            return bad(format!(
                "the rate (--rate) must be 1..=1000 Hz, got {}",
                self.rate
            ));
        }
        if !(self.max_gap_ms.is_finite() && self.max_gap_ms > 0.0) {
            return bad(format!(
                "the longest gap (--max-gap-ms) must be positive, got {} ms",
                self.max_gap_ms
            ));
        }
        if let Some(s) = self.smooth.filter(|s| !(s.is_finite() && *s > 0.0)) {
            return bad(format!(
                "the smoothing window (--smooth) must be positive, got {s} s"
            ));
        }
        Ok(())
    }

    fn max_gap_ns(&self) -> u64 {
        (self.max_gap_ms * 1e6) as u64
    }
}

/// Failures of a recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A configuration the recorder cannot record.
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("cannot subscribe to {key}: {message}")]
    Subscribe { key: String, message: String },
    #[error(transparent)]
    McapLog(#[from] McapLogError),
    #[error(transparent)]
    Resample(#[from] ResampleError),
    #[error("smoothing over {window_s} s: {source}")]
    Smooth {
        window_s: f64,
        source: skillspring_model::smooth::SmoothError,
    },
}

/// A recorder of one demonstration: its tracks (the hand, the frames, the input) and settings.
pub struct Recorder {
    tracks: Vec<Arc<Track>>,
    frame_names: Vec<String>,
    sampling: Sampling,
    mcap: Option<PathBuf>,
    orientation: bool,
}

impl Recorder {
    /// Checks the configuration and makes one track per source.
    pub fn new(config: RecordConfig) -> Result<Recorder, RecordError> {
        config.sampling.check()?;
        let max_gap_ns = config.sampling.max_gap_ns();
        let mut roles = vec![("hand".to_string(), config.roles.hand)];
        let mut frame_names: Vec<String> = Vec::new();
        for (name, source) in config.roles.frames {
            check_name("frame", &name).map_err(|e| RecordError::Config(e.to_string()))?;
            if frame_names.contains(&name) {
                return Err(RecordError::Config(format!(
                    "the frame {name} is given twice"
                )));
            }
            roles.push((format!("frame {name}"), source));
            frame_names.push(name);
        }
        roles.extend(config.roles.input.map(|input| ("input".to_string(), input)));
        let tracks = roles
            .into_iter()
            .map(|(label, source)| {
                let key = source.key(&config.keys, config.ros_domain)?;
                Ok(Arc::new(Track::new(label, source, key, max_gap_ns)))
            })
            .collect::<Result<Vec<_>, RecordError>>()?;
        Ok(Recorder {
            tracks,
            frame_names,
            sampling: config.sampling,
            mcap: config.mcap,
            orientation: config.orientation,
        })
    }

    /// The frames' names, in the demo's order.
    pub fn frame_names(&self) -> &[String] {
        &self.frame_names
    }

    /// How many sources are subscribed to (a fixed pose is not).
    pub fn subscribed(&self) -> usize {
        self.tracks.iter().filter(|t| t.key.is_some()).count()
    }

    /// Subscribes to every source on `session` and keeps what arrives until `stop` is over
    /// (its output is returned with the recording); `progress` sees every subscribed track once
    /// a second. The MCAP log, if any, is finished before this returns.
    pub async fn run<S>(
        &self,
        session: &Session,
        stop: impl Future<Output = S>,
        mut progress: impl FnMut(&[TrackStatus]),
    ) -> Result<(S, Recording), RecordError> {
        // Taken out at the end: a callback still running then finds None and logs nothing.
        let log = match &self.mcap {
            Some(path) => Some(Arc::new(Mutex::new(Some(McapLog::create(path)?)))),
            None => None,
        };
        let mut subscribers = Vec::new();
        for track in &self.tracks {
            let Some(key) = &track.key else { continue };
            let (t, log) = (Arc::clone(track), log.clone());
            let subscriber = session
                .declare_subscriber(key.as_str())
                .callback(move |sample| t.receive(log.as_deref(), &sample))
                .await
                .map_err(|e| RecordError::Subscribe {
                    key: key.clone(),
                    message: e.to_string(),
                })?;
            subscribers.push(subscriber);
        }
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        tick.tick().await;
        tokio::pin!(stop);
        let stopped = loop {
            tokio::select! {
                s = &mut stop => break s,
                _ = tick.tick() => progress(&self.statuses()),
            }
        };
        drop(subscribers);
        if let Some(log) = log {
            let taken = log.lock().unwrap_or_else(|p| p.into_inner()).take();
            if let Some(log) = taken {
                log.finish()?;
            }
        }
        Ok((
            stopped,
            Recording {
                tracks: self.tracks.clone(),
                frames: self.frame_names.len(),
                sampling: self.sampling,
                orientation: self.orientation,
            },
        ))
    }

    /// The MCAP log's path, if one is written.
    pub fn mcap(&self) -> Option<&Path> {
        self.mcap.as_deref()
    }

    /// Every subscribed track's second so far (the window restarts).
    fn statuses(&self) -> Vec<TrackStatus> {
        self.tracks
            .iter()
            .filter(|t| t.key.is_some())
            .map(|t| t.status())
            .collect()
    }
}

/// What a recording received, per track.
pub struct Recording {
    tracks: Vec<Arc<Track>>,
    frames: usize,
    sampling: Sampling,
    /// The demo gets the hand's orientation (`q`).
    orientation: bool,
}

/// A recording on one clock.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordedDemo {
    pub demo: Demo,
    /// Samples on the clock (the demo's length).
    pub ticks: usize,
}

impl Recording {
    /// What every track received, refused and could not keep.
    pub fn summaries(&self) -> Vec<TrackSummary> {
        self.tracks.iter().map(|t| t.summary()).collect()
    }

    /// The recording on one clock, smoothed if asked (the positions; the orientation, if
    /// recorded, as resampled), as a demo.
    pub fn demo(&self) -> Result<RecordedDemo, RecordError> {
        let series: Vec<(Series, String)> = self
            .tracks
            .iter()
            .map(|t| (t.series(), t.key.clone().unwrap_or_default()))
            .collect();
        let refs: Vec<(&Series, &str)> = series.iter().map(|(s, k)| (s, k.as_str())).collect();
        let Sampling { rate, smooth, .. } = self.sampling;
        let clock = resample::clock(&refs, rate, self.sampling.max_gap_ns())?;
        let mut poses = series.iter().map(|(s, _)| resample::resample(s, &clock));
        let hand = poses.next().expect("the hand is the first track");
        let frames: Vec<_> = poses.by_ref().take(self.frames).collect();
        let input = poses.next();
        let mut demo = resample::demo(&hand, &frames, input.as_deref(), self.orientation);
        if let Some(window_s) = smooth {
            smooth_demo(&mut demo, 1.0 / rate, window_s)?;
        }
        Ok(RecordedDemo {
            demo,
            ticks: clock.ticks,
        })
    }
}

/// The hand's positions smoothed and its derivatives from the same local fit.
fn smooth_demo(demo: &mut Demo, dt: f64, window_s: f64) -> Result<(), RecordError> {
    use nalgebra::DVector;
    let t: Vec<f64> = (1..=demo.x.len()).map(|n| n as f64 * dt).collect();
    let x: Vec<DVector<f64>> = demo
        .x
        .iter()
        .map(|r| DVector::from_column_slice(r))
        .collect();
    let fit = skillspring_model::smooth::local_polynomial(&t, &x, window_s)
        .map_err(|source| RecordError::Smooth { window_s, source })?;
    let rows = |v: Vec<DVector<f64>>| v.iter().map(|r| r.as_slice().to_vec()).collect();
    demo.x = rows(fit.x);
    demo.dx = Some(rows(fit.dx));
    demo.ddx = Some(rows(fit.ddx));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sources::Pose;
    use resample::Timed;
    use skillspring_proto::files::{FrameMatrix, FrameOffset};

    const MS: u64 = 1_000_000;
    const SAMPLING: Sampling = Sampling {
        rate: 100.0,
        max_gap_ms: 100.0,
        smooth: None,
    };

    fn config(frames: &[(&str, &str)]) -> RecordConfig {
        RecordConfig {
            roles: Roles {
                hand: "stream:hand".parse().unwrap(),
                frames: frames
                    .iter()
                    .map(|(n, s)| (n.to_string(), s.parse().unwrap()))
                    .collect(),
                input: None,
            },
            sampling: SAMPLING,
            keys: Keys::new("lab").unwrap(),
            ros_domain: 0,
            mcap: None,
            orientation: false,
        }
    }

    #[test]
    fn a_recorder_refuses_what_it_cannot_record() {
        let refused = |c: RecordConfig| Recorder::new(c).err().map(|e| e.to_string());
        let sampled = |sampling: Sampling| {
            refused(RecordConfig {
                sampling,
                ..config(&[])
            })
        };
        assert!(sampled(Sampling {
            rate: 0.5,
            ..SAMPLING
        })
        .is_some_and(|e| e.contains("rate")));
        assert!(sampled(Sampling {
            max_gap_ms: f64::NAN,
            ..SAMPLING
        })
        .is_some_and(|e| e.contains("gap")));
        assert!(sampled(Sampling {
            smooth: Some(0.0),
            ..SAMPLING
        })
        .is_some_and(|e| e.contains("smoothing")));
        assert!(refused(config(&[("box", "stream:a"), ("box", "stream:b")]))
            .is_some_and(|e| e.contains("twice")));
        assert!(refused(config(&[("a/b", "stream:a")])).is_some());
        let r = Recorder::new(config(&[
            ("goal", "stream:box"),
            ("torso", "fixed:0,0,0.4"),
        ]))
        .unwrap();
        assert_eq!(r.frame_names(), ["goal", "torso"]);
        assert_eq!(
            r.subscribed(),
            2,
            "the hand and the goal; a fixed pose is not subscribed"
        );
    }

    #[test]
    fn with_orientation_the_demo_carries_the_hand_s_quaternions_on_the_clock() {
        let r = Recorder::new(RecordConfig {
            orientation: true,
            ..config(&[("torso", "fixed:0,0,0.4")])
        })
        .unwrap();
        // The hand turns about a fixed tilted axis at 1 rad/s, sampled every 20 ms for 1 s:
        // slerp between samples is then exact.
        let axis = [1.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0];
        let turned = |t: f64| skillspring_proto::quat::exp(axis.map(|a| a * t / 2.0));
        let start = 1_700_000_000_000 * MS;
        for n in 0..=50u64 {
            r.tracks[0].keep(Timed {
                captured_ns: start + n * 20 * MS,
                pose: Pose {
                    position: [n as f64 * 0.02, 0.0, 0.0],
                    orientation: turned(n as f64 * 0.02),
                },
            });
        }
        let recording = Recording {
            tracks: r.tracks.clone(),
            frames: 1,
            sampling: r.sampling,
            orientation: r.orientation,
        };
        let demo = recording.demo().unwrap().demo;
        let q = demo.q.expect("q with orientation");
        assert_eq!(q.len(), demo.x.len());
        for (k, q) in q.iter().enumerate() {
            let want = turned(k as f64 * 0.01);
            let got = [q[0], q[1], q[2], q[3]];
            let off = skillspring_proto::quat::angular_error(want, got);
            let off = off.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(off < 1e-6, "tick {k}: {got:?}, want {want:?}");
        }
    }

    #[test]
    fn a_recording_is_one_demo_on_the_rate_s_clock() {
        let r = Recorder::new(config(&[("torso", "fixed:0,0,0.4")])).unwrap();
        // The hand at x = 1 m/s * t, sampled every 20 ms for 1 s, arriving out of order.
        let start = 1_700_000_000_000 * MS;
        for n in (0..=50u64).rev() {
            r.tracks[0].keep(Timed {
                captured_ns: start + n * 20 * MS,
                pose: Pose {
                    position: [n as f64 * 0.02, 0.0, 0.0],
                    orientation: Pose::IDENTITY,
                },
            });
        }
        let recording = Recording {
            tracks: r.tracks.clone(),
            frames: 1,
            sampling: r.sampling,
            orientation: false,
        };
        let RecordedDemo { demo, ticks } = recording.demo().unwrap();
        assert_eq!(ticks, demo.x.len());
        assert!((100..=101).contains(&ticks), "1 s at 100 Hz: {ticks}");
        for (k, x) in demo.x.iter().enumerate() {
            // Within a micrometre: the capture times (~1.7e18 ns) interpolate in f64.
            assert!((x[0] - k as f64 * 0.01).abs() < 1e-6, "tick {k}: {x:?}");
        }
        assert_eq!(demo.frames.len(), 1);
        assert_eq!(demo.frames[0].b, FrameOffset::Constant(vec![0.0, 0.0, 0.4]));
        assert!(matches!(demo.frames[0].a, FrameMatrix::Constant(_)));
        let summaries = recording.summaries();
        assert!(summaries.iter().all(|s| s.refused == 0));
        assert_eq!(
            (summaries[0].received, summaries[1].received),
            (51, 0),
            "the hand's 51 samples; a fixed frame receives none"
        );
        assert_eq!(summaries[1].key, None);
        // Smoothed: derivatives of the same fit, 1 m/s inside.
        let smoothed = Recording {
            sampling: Sampling {
                smooth: Some(0.1),
                ..SAMPLING
            },
            ..recording
        };
        let demo = smoothed.demo().unwrap().demo;
        let dx = demo.dx.expect("smoothing writes dx");
        assert!((dx[ticks / 2][0] - 1.0).abs() < 1e-6, "{:?}", dx[ticks / 2]);
    }
}
