//! One role of a recording (the hand, a frame, the input): what it reads, and what it received
//! (from zenoh's callbacks, under a mutex).

use std::sync::Mutex;

use skillspring_proto::wire::unix_ns;
use zenoh::sample::Sample;

use super::resample::{self, Series, Timed};
use super::MAX_SAMPLES;
use crate::mcap_log::{LoggedSample, McapLog};
use crate::ros2::MAX_PAYLOAD;
use crate::sources::{pose_of, PoseSource};

pub(super) struct Track {
    label: String,
    source: PoseSource,
    pub(super) key: Option<String>,
    /// The longest gap, for the live gap count.
    max_gap_ns: u64,
    received: Mutex<Received>,
}

#[derive(Default)]
struct Received {
    samples: Vec<Timed>,
    refused: u64,
    last_refusal: Option<String>,
    /// Gaps longer than the bound seen so far (the live line), and the newest capture time.
    gaps: u64,
    newest_ns: Option<u64>,
    /// Over MAX_SAMPLES: the rest was not kept.
    overflowed: bool,
    /// Samples in the live line's current second.
    window: u64,
}

/// A subscribed track's last second, for a live line.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackStatus {
    /// `hand`, `frame NAME` or `input`.
    pub label: String,
    pub source: PoseSource,
    /// Samples received since the last status (once a second: the rate seen, Hz).
    pub window: u64,
    /// The newest capture time (UNIX ns), if any pose arrived.
    pub newest_ns: Option<u64>,
    /// Gaps longer than the bound so far.
    pub gaps: u64,
    /// Samples refused so far.
    pub refused: u64,
}

/// What a track received, at the end: its samples kept, its refusals and overflow (serialised
/// as `skill record --json` prints it, the source as its text).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrackSummary {
    pub label: String,
    #[serde(serialize_with = "as_text")]
    pub source: PoseSource,
    /// The key subscribed to (none for a fixed pose).
    pub key: Option<String>,
    /// Samples kept (a repeated capture time counted each time).
    pub received: usize,
    pub refused: u64,
    /// Why the last refused sample was refused.
    pub last_refusal: Option<String>,
    /// More than [`MAX_SAMPLES`] arrived: the rest was not kept.
    pub overflowed: bool,
}

impl Track {
    pub(super) fn new(
        label: String,
        source: PoseSource,
        key: Option<String>,
        max_gap_ns: u64,
    ) -> Track {
        Track {
            label,
            source,
            key,
            max_gap_ns,
            received: Mutex::new(Received::default()),
        }
    }

    fn received(&self) -> std::sync::MutexGuard<'_, Received> {
        self.received.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// One sample: logged as it arrived, then read as the source reads it and kept with its
    /// capture time; a sample over the size bound or not a pose is counted and dropped.
    pub(super) fn receive(&self, log: Option<&Mutex<Option<McapLog>>>, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let payload = sample.payload().to_bytes();
        let encoding = sample.encoding().to_string();
        if let Some(log) = log {
            let logged = logged(sample, key, &encoding, &payload);
            let mut log = log.lock().unwrap_or_else(|p| p.into_inner());
            if let Err(e) = log.as_mut().map_or(Ok(()), |l| l.write(&logged)) {
                drop(log);
                return self.refuse(format!("not logged to the MCAP file: {e}"));
            }
        }
        if payload.len() > MAX_PAYLOAD {
            return self.refuse(format!(
                "{} bytes, over the limit of {MAX_PAYLOAD}",
                payload.len()
            ));
        }
        let pose = match self.source.decode(key, &encoding, &payload) {
            Ok(Some(frame)) => pose_of(&frame, &self.source).map(|p| (frame.captured_ns, p)),
            Ok(None) => return,
            Err(e) => Err(e),
        };
        match pose {
            Ok((captured_ns, pose)) => self.keep(Timed { captured_ns, pose }),
            Err(e) => self.refuse(e.to_string()),
        }
    }

    pub(super) fn keep(&self, timed: Timed) {
        let captured_ns = timed.captured_ns;
        let mut r = self.received();
        if r.samples.len() >= MAX_SAMPLES {
            r.overflowed = true;
            return;
        }
        r.samples.push(timed);
        r.window += 1;
        if let Some(newest) = r.newest_ns {
            if captured_ns > newest && captured_ns - newest > self.max_gap_ns {
                r.gaps += 1;
            }
        }
        r.newest_ns = Some(r.newest_ns.map_or(captured_ns, |n| n.max(captured_ns)));
    }

    fn refuse(&self, why: String) {
        let mut r = self.received();
        r.refused += 1;
        r.last_refusal = Some(why);
    }

    /// The last second (the window restarts).
    pub(super) fn status(&self) -> TrackStatus {
        let mut r = self.received();
        TrackStatus {
            label: self.label.clone(),
            source: self.source.clone(),
            window: std::mem::take(&mut r.window),
            newest_ns: r.newest_ns,
            gaps: r.gaps,
            refused: r.refused,
        }
    }

    pub(super) fn summary(&self) -> TrackSummary {
        let r = self.received();
        TrackSummary {
            label: self.label.clone(),
            source: self.source.clone(),
            key: self.key.clone(),
            received: r.samples.len(),
            refused: r.refused,
            last_refusal: r.last_refusal.clone(),
            overflowed: r.overflowed,
        }
    }

    /// What was received, to be put on the common clock.
    pub(super) fn series(&self) -> Series {
        match &self.source {
            PoseSource::Fixed(p) => Series::Fixed(*p),
            _ => Series::Sampled {
                label: format!("{} ({})", self.label, self.source),
                samples: resample::sorted(self.received().samples.clone()),
            },
        }
    }
}

fn as_text<S: serde::Serializer>(source: &PoseSource, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(source)
}

/// A sample as the MCAP log keeps it: arrived now, published at its zenoh timestamp (else now).
fn logged(sample: &Sample, key: &str, encoding: &str, payload: &[u8]) -> LoggedSample {
    let arrived = unix_ns();
    LoggedSample {
        key: key.to_string(),
        encoding: encoding.to_string(),
        payload: payload.to_vec(),
        attachment: sample.attachment().map(|a| a.to_bytes().to_vec()),
        log_time_ns: arrived,
        publish_time_ns: sample
            .timestamp()
            .and_then(|t| {
                t.get_time()
                    .to_system_time()
                    .duration_since(std::time::UNIX_EPOCH)
                    .ok()
            })
            .map_or(arrived, |d| d.as_nanos() as u64),
    }
}
