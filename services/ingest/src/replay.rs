//! The replay of an MCAP log written by the recorder (`skill replay RAW.mcap` is its front end):
//! every sample sent again on its key, with the encoding (and attachment) it was received with,
//! at the recorded pace.
//!
//! Capture times. A reproducer judges a pose's age on its capture time, so a replayed pose
//! with its old one would be stale. By default every capture time is shifted by one offset,
//! `replay start - first sample's log time`: a `FramePose`'s `captured_ns`, and the header
//! stamp of a ROS 2 `PoseStamped`, `TransformStamped` or each transform of a `TFMessage`
//! (patched in the CDR bytes, everything else byte for byte as received). Differences between
//! capture times are kept exactly; at a speed of 1 so is every pose's age when it is sent (at
//! another speed the pace changes and the stamps do not, so ages drift). `keep_stamps`
//! sends the payloads as logged.
//!
//! ROS 2 samples were logged without their rmw_zenoh attachment (`mcap_log`): each gets a
//! fresh one, numbered from 1 per key, stamped with its send time, with one random gid per key
//! and replay.
//!
//! Bounded: the log's size (`mcap_log::MAX_LOG_BYTES`), one pass over its samples, ended early
//! by SIGINT/SIGTERM.

use std::collections::{BTreeMap, HashMap};
use std::hash::{BuildHasher, Hasher};
use std::time::{Duration, Instant};

use skillspring_proto::link::LinkError;
use skillspring_proto::wire::{self, FramePose};
use skillspring_service::Shutdown;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::Session;

use crate::mcap_log::{LoggedSample, McapLogError};
use crate::ros2::{self, Ros2Type};

/// How long a replay waits, by default, for a subscriber of each key before it starts the
/// clock: a sample sent before the subscribers' declarations arrive would reach nobody.
pub const DISCOVERY: Duration = Duration::from_secs(3);

/// How to replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    /// Pace: log-time differences are divided by it (2 = twice as fast); above 0, finite.
    pub speed: f64,
    /// Send capture times as logged instead of shifting them to the replay's clock.
    pub keep_stamps: bool,
    /// How long to wait for a subscriber of every key before starting ([`DISCOVERY`]).
    pub discovery: Duration,
}

/// Failures of a replay.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Log(#[from] McapLogError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("`{key}`: not a key expression to publish on: {message}")]
    Key { key: String, message: String },
    #[error("{key}: cannot publish: {message}")]
    Publish { key: String, message: String },
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
}

/// What a replay did, for its last line.
pub struct Sent {
    pub per_key: BTreeMap<String, u64>,
    pub elapsed: Duration,
    pub interrupted: bool,
    /// Samples whose capture time should have been shifted and could not be (sent as logged).
    pub unshifted: u64,
}

/// Every sample of a key under `from` moved under `to` (whole key chunks only).
pub fn rename_keys(samples: &mut [LoggedSample], from: &str, to: &str) {
    for s in samples {
        if let Some(key) = renamed(&s.key, from, to) {
            s.key = key;
        }
    }
}

/// Refuses a log with a key that is not a key expression to publish on.
pub fn check_keys(samples: &[LoggedSample]) -> Result<(), ReplayError> {
    for s in samples {
        KeyExpr::try_from(s.key.as_str()).map_err(|e| ReplayError::Key {
            key: s.key.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(())
}

/// `key` with `from` replaced by `to`, if `key` is `from` or under it.
fn renamed(key: &str, from: &str, to: &str) -> Option<String> {
    let from = from.trim_end_matches('/');
    let to = to.trim_end_matches('/');
    if key == from {
        return Some(to.to_string());
    }
    key.strip_prefix(from)
        .filter(|rest| rest.starts_with('/'))
        .map(|rest| format!("{to}{rest}"))
}

/// Sends `samples` (in log-time order, as [`read_log`](crate::mcap_log::read_log) gives them)
/// on `session`: publishers, the wait for subscribers, the paced loop; `shutdown` ends it early
/// (the samples sent so far are counted). Create `shutdown` before opening the session, so that
/// a signal during start-up also ends the replay cleanly.
pub async fn replay(
    session: &Session,
    samples: &[LoggedSample],
    options: ReplayOptions,
    shutdown: &mut Shutdown,
) -> Result<Sent, ReplayError> {
    let mut publishers: HashMap<&str, Publisher<'static>> = HashMap::new();
    for s in samples {
        if !publishers.contains_key(s.key.as_str()) {
            let publisher = session
                .declare_publisher(s.key.clone())
                .await
                .map_err(|e| ReplayError::Publish {
                    key: s.key.clone(),
                    message: e.to_string(),
                })?;
            publishers.insert(s.key.as_str(), publisher);
        }
    }
    tokio::select! {
        _ = wait_for_subscribers(&publishers, options.discovery) => {}
        _ = shutdown.signalled() => {
            return Ok(Sent { per_key: BTreeMap::new(), elapsed: Duration::ZERO, interrupted: true, unshifted: 0 });
        }
    }
    send_all(options, samples, &publishers, shutdown).await
}

/// Until every publisher has a subscriber, or `wait` is over (a key nobody listens to is
/// replayed all the same).
async fn wait_for_subscribers(publishers: &HashMap<&str, Publisher<'static>>, wait: Duration) {
    let deadline = Instant::now() + wait;
    let poll = Duration::from_millis(20);
    while Instant::now() < deadline {
        let mut all = true;
        for publisher in publishers.values() {
            let matching = publisher
                .matching_status()
                .await
                .map(|m| m.matching())
                .unwrap_or(false);
            all &= matching;
        }
        if all {
            // The declarations have arrived; let the routes settle one poll period.
            tokio::time::sleep(poll).await;
            return;
        }
        tokio::time::sleep(poll).await;
    }
}

/// The paced loop: sample i is sent `(log_i - log_0) / speed` after the start.
async fn send_all(
    options: ReplayOptions,
    samples: &[LoggedSample],
    publishers: &HashMap<&str, Publisher<'static>>,
    shutdown: &mut Shutdown,
) -> Result<Sent, ReplayError> {
    let mut sent = Sent {
        per_key: BTreeMap::new(),
        elapsed: Duration::ZERO,
        interrupted: false,
        unshifted: 0,
    };
    let Some(first) = samples.first() else {
        return Ok(sent);
    };
    let start = Instant::now();
    let start_unix = i128::from(wire::unix_ns());
    let offset = start_unix - i128::from(first.log_time_ns);
    let mut rmw = RmwAttachments::default();
    for s in samples {
        let since_first = s.log_time_ns.saturating_sub(first.log_time_ns) as f64 / options.speed;
        let due = start + Duration::from_nanos(since_first.min(u64::MAX as f64) as u64);
        tokio::select! {
            _ = tokio::time::sleep_until(due.into()) => {}
            _ = shutdown.signalled() => {
                sent.interrupted = true;
                break;
            }
        }
        let payload = if options.keep_stamps {
            s.payload.clone()
        } else {
            match shifted(s, offset) {
                Shifted::Changed(p) => p,
                Shifted::NoStamp => s.payload.clone(),
                Shifted::Failed => {
                    sent.unshifted += 1;
                    s.payload.clone()
                }
            }
        };
        let attachment = match &s.attachment {
            Some(a) => Some(a.clone()),
            None if ros2::parse_key(&s.key).is_some() => Some(rmw.next(&s.key)),
            None => None,
        };
        let Some(publisher) = publishers.get(s.key.as_str()) else {
            continue; // every key was given a publisher above
        };
        let put = publisher
            .put(payload)
            .encoding(Encoding::from(s.encoding.clone()));
        let put = match attachment {
            Some(a) => put.attachment(a),
            None => put,
        };
        put.await.map_err(|e| ReplayError::Publish {
            key: s.key.clone(),
            message: e.to_string(),
        })?;
        *sent.per_key.entry(s.key.clone()).or_insert(0) += 1;
    }
    sent.elapsed = start.elapsed();
    Ok(sent)
}

/// The rmw_zenoh attachments of a replay: per key a sequence from 1 and a random gid.
#[derive(Default)]
struct RmwAttachments {
    per_key: HashMap<String, (i64, [u8; 16])>,
}

impl RmwAttachments {
    fn next(&mut self, key: &str) -> Vec<u8> {
        let (sequence, gid) = self
            .per_key
            .entry(key.to_string())
            .or_insert_with(|| (0, random_gid(key)));
        *sequence += 1;
        let now = i64::try_from(wire::unix_ns()).unwrap_or(i64::MAX);
        ros2::rmw_attachment(*sequence, now, *gid)
    }
}

/// 16 bytes no other publisher has: std's hasher is seeded at random per process.
fn random_gid(key: &str) -> [u8; 16] {
    let state = std::collections::hash_map::RandomState::new();
    let mut gid = [0u8; 16];
    for (i, half) in gid.chunks_exact_mut(8).enumerate() {
        let mut h = state.build_hasher();
        h.write(key.as_bytes());
        h.write_usize(i);
        half.copy_from_slice(&h.finish().to_le_bytes());
    }
    gid
}

/// A payload with its capture time shifted, or why not.
#[derive(Debug, PartialEq)]
enum Shifted {
    Changed(Vec<u8>),
    /// Not a pose: nothing to shift.
    NoStamp,
    /// A pose by its key and encoding whose bytes are not one (or whose time would overflow).
    Failed,
}

/// `s`'s payload with its capture time(s) moved by `offset` ns.
fn shifted(s: &LoggedSample, offset: i128) -> Shifted {
    if s.encoding == wire::encoding_of::<FramePose>() {
        let Ok(mut pose) = wire::decode::<FramePose>(&s.encoding, &s.payload) else {
            return Shifted::Failed;
        };
        let Some(captured) =
            shift_ns(i128::from(pose.captured_ns), offset).and_then(|t| u64::try_from(t).ok())
        else {
            return Shifted::Failed;
        };
        pose.captured_ns = captured;
        return Shifted::Changed(wire::encode(&pose));
    }
    let Some(ty) = ros2::parse_key(&s.key).and_then(|k| k.ty) else {
        return Shifted::NoStamp;
    };
    let mut payload = s.payload.clone();
    match shift_cdr_stamps(&mut payload, ty, offset) {
        Some(()) => Shifted::Changed(payload),
        None => Shifted::Failed,
    }
}

fn shift_ns(t: i128, offset: i128) -> Option<i128> {
    t.checked_add(offset).filter(|t| *t >= 0)
}

/// A CDR reader over the body after the 4-byte encapsulation header: alignment is counted
/// from the body's start, every read checked against the bytes there are.
struct Cdr<'a> {
    bytes: &'a mut [u8],
    at: usize,
    little_endian: bool,
}

impl Cdr<'_> {
    fn align(&mut self, n: usize) -> Option<()> {
        let body = self.at - 4;
        self.at = self.at.checked_add((n - body % n) % n)?;
        (self.at <= self.bytes.len()).then_some(())
    }

    fn skip(&mut self, n: usize) -> Option<()> {
        self.at = self.at.checked_add(n)?;
        (self.at <= self.bytes.len()).then_some(())
    }

    fn u32(&mut self) -> Option<u32> {
        self.align(4)?;
        let b: [u8; 4] = self.bytes.get(self.at..self.at + 4)?.try_into().ok()?;
        self.at += 4;
        Some(if self.little_endian {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    fn put_u32(&mut self, at: usize, v: u32) {
        let b = if self.little_endian {
            v.to_le_bytes()
        } else {
            v.to_be_bytes()
        };
        self.bytes[at..at + 4].copy_from_slice(&b);
    }

    /// A string: its length (NUL included) and bytes, skipped.
    fn skip_string(&mut self) -> Option<()> {
        let len = usize::try_from(self.u32()?).ok()?;
        self.skip(len)
    }

    /// The `builtin_interfaces/Time` here (sec i32, nanosec u32) moved by `offset` ns.
    fn shift_stamp(&mut self, offset: i128) -> Option<()> {
        self.align(4)?;
        let at = self.at;
        let sec = self.u32()? as i32;
        let nanosec = self.u32()?;
        if nanosec >= 1_000_000_000 {
            return None;
        }
        let t = shift_ns(
            i128::from(sec) * 1_000_000_000 + i128::from(nanosec),
            offset,
        )?;
        let sec = i32::try_from(t / 1_000_000_000).ok()?;
        let nanosec = (t % 1_000_000_000) as u32; // t >= 0, so the remainder is below 1e9
        self.put_u32(at, sec as u32);
        self.put_u32(at + 4, nanosec);
        Some(())
    }
}

/// Moves the header stamp(s) of a ROS 2 pose message in plain CDR (encapsulation CDR_BE or
/// CDR_LE) by `offset` ns; `None`, and `payload` unchanged, if the bytes do not hold the message.
fn shift_cdr_stamps(payload: &mut [u8], ty: Ros2Type, offset: i128) -> Option<()> {
    let little_endian = match payload.get(..2)? {
        [0, 0] => false,
        [0, 1] => true,
        _ => return None,
    };
    let mut copy = payload.to_vec();
    let mut cdr = Cdr {
        bytes: &mut copy,
        at: 4,
        little_endian,
    };
    cdr.skip(0)?;
    match ty {
        // Both open with their header, whose stamp opens it.
        Ros2Type::PoseStamped | Ros2Type::TransformStamped => cdr.shift_stamp(offset)?,
        Ros2Type::TfMessage => {
            let count = usize::try_from(cdr.u32()?).ok()?;
            // A transform takes at least 72 bytes: a claimed count is believed only if they are there.
            if count > cdr.bytes.len() / 72 {
                return None;
            }
            for _ in 0..count {
                cdr.shift_stamp(offset)?;
                cdr.skip_string()?; // header.frame_id
                cdr.skip_string()?; // child_frame_id
                cdr.align(8)?;
                cdr.skip(7 * 8)?; // translation, rotation
            }
        }
    }
    payload.copy_from_slice(&copy);
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le_pose_stamped(sec: i32, nanosec: u32) -> Vec<u8> {
        let mut b = vec![0, 1, 0, 0];
        b.extend_from_slice(&sec.to_le_bytes());
        b.extend_from_slice(&nanosec.to_le_bytes());
        b.extend_from_slice(&6u32.to_le_bytes());
        b.extend_from_slice(b"world\0");
        b.extend_from_slice(&[0, 0]);
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    /// A TFMessage of transforms (stamp, frame, child), little-endian.
    fn le_tf_message(transforms: &[(i32, u32, &str, &str)]) -> Vec<u8> {
        let mut b = vec![0, 1, 0, 0];
        let pad = |b: &mut Vec<u8>, n: usize| {
            while (b.len() - 4) % n != 0 {
                b.push(0);
            }
        };
        b.extend_from_slice(&(transforms.len() as u32).to_le_bytes());
        for (sec, nanosec, frame, child) in transforms {
            pad(&mut b, 4);
            b.extend_from_slice(&sec.to_le_bytes());
            b.extend_from_slice(&nanosec.to_le_bytes());
            for s in [frame, child] {
                pad(&mut b, 4);
                b.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
                b.extend_from_slice(s.as_bytes());
                b.push(0);
            }
            pad(&mut b, 8);
            for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
        b
    }

    fn stamp_at(b: &[u8], at: usize) -> (i32, u32) {
        (
            i32::from_le_bytes(b[at..at + 4].try_into().unwrap()),
            u32::from_le_bytes(b[at + 4..at + 8].try_into().unwrap()),
        )
    }

    #[test]
    fn a_pose_stamp_moves_by_the_offset_with_a_carry() {
        let mut b = le_pose_stamped(100, 999_999_000);
        let before = b.clone();
        shift_cdr_stamps(&mut b, Ros2Type::PoseStamped, 2_000_001_500).unwrap();
        assert_eq!(stamp_at(&b, 4), (103, 500));
        assert_eq!(b[12..], before[12..]);
        // Backwards past 1970: refused, bytes unchanged.
        let mut b = le_pose_stamped(1, 0);
        assert_eq!(
            shift_cdr_stamps(&mut b, Ros2Type::PoseStamped, -2_000_000_000),
            None
        );
        assert_eq!(b, le_pose_stamped(1, 0));
    }

    #[test]
    fn every_transform_of_a_tf_message_moves() {
        let mut b = le_tf_message(&[(10, 1, "world", "hand"), (20, 2, "map", "base_link_x")]);
        let before = b.clone();
        shift_cdr_stamps(&mut b, Ros2Type::TfMessage, 5_000_000_000).unwrap();
        // The first stamp right after the count (bytes 8..16); the second after frame_id
        // (16..26), 2 bytes of padding, child_frame_id (28..37), padding to a multiple of 8 of
        // the body (44) and the transform's 56 bytes.
        assert_eq!(stamp_at(&b, 8), (15, 1));
        let second = 100;
        assert_eq!(stamp_at(&before, second), (20, 2));
        assert_eq!(stamp_at(&b, second), (25, 2));
        assert_eq!(b.len(), before.len());
    }

    /// The patched bytes decode, with the proto's own CDR decoder, to the message with its
    /// stamps moved and nothing else changed.
    #[test]
    fn patched_stamps_agree_with_the_ros2_codec() {
        let transform = |sec, nanosec, child: &str| ros2::TransformStamped {
            header: ros2::Header {
                stamp: ros2::Time { sec, nanosec },
                frame_id: "world".into(),
            },
            child_frame_id: child.into(),
            transform: ros2::Transform::default(),
        };
        let tf = ros2::TfMessage {
            transforms: vec![
                transform(10, 999_999_999, "a"),
                transform(20, 0, "hand_1"),
                transform(30, 7, "base_link"),
            ],
        };
        let mut bytes = ros2::encode(&tf);
        shift_cdr_stamps(&mut bytes, Ros2Type::TfMessage, 1_000_000_001).unwrap();
        let moved: ros2::TfMessage = ros2::decode(&bytes).unwrap();
        let mut expected = tf.clone();
        expected.transforms[0].header.stamp = ros2::Time {
            sec: 12,
            nanosec: 0,
        };
        expected.transforms[1].header.stamp = ros2::Time {
            sec: 21,
            nanosec: 1,
        };
        expected.transforms[2].header.stamp = ros2::Time {
            sec: 31,
            nanosec: 8,
        };
        assert_eq!(moved, expected);

        let one = transform(5, 5, "hand");
        let mut bytes = ros2::encode(&one);
        shift_cdr_stamps(&mut bytes, Ros2Type::TransformStamped, -5).unwrap();
        let moved: ros2::TransformStamped = ros2::decode(&bytes).unwrap();
        assert_eq!(moved.header.stamp, ros2::Time { sec: 5, nanosec: 0 });
        assert_eq!(moved.child_frame_id, "hand");
    }

    #[test]
    fn a_short_or_hostile_cdr_payload_is_left_alone() {
        let whole = le_tf_message(&[(10, 1, "world", "hand")]);
        for len in 0..whole.len() {
            let mut cut = whole[..len].to_vec();
            assert_eq!(
                shift_cdr_stamps(&mut cut, Ros2Type::TfMessage, 1),
                None,
                "{len}"
            );
            assert_eq!(cut, whole[..len]);
        }
        let mut huge_count = whole.clone();
        huge_count[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(
            shift_cdr_stamps(&mut huge_count, Ros2Type::TfMessage, 1),
            None
        );
        let mut huge_string = whole.clone();
        huge_string[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(
            shift_cdr_stamps(&mut huge_string, Ros2Type::TfMessage, 1),
            None
        );
        let mut xcdr2 = whole;
        xcdr2[1] = 7;
        assert_eq!(shift_cdr_stamps(&mut xcdr2, Ros2Type::TfMessage, 1), None);
    }

    #[test]
    fn a_frame_pose_capture_time_moves_and_other_payloads_do_not() {
        let pose = FramePose {
            a: vec![1.0],
            b: vec![2.0],
            captured_ns: 1_000,
        };
        let sample = LoggedSample {
            key: "skill/poses/box".into(),
            encoding: wire::encoding_of::<FramePose>(),
            payload: wire::encode(&pose),
            attachment: None,
            log_time_ns: 2_000,
            publish_time_ns: 2_000,
        };
        let Shifted::Changed(bytes) = shifted(&sample, 500) else {
            panic!("not shifted");
        };
        let moved: FramePose = wire::decode_bytes(&bytes).unwrap();
        assert_eq!(moved.captured_ns, 1_500);
        assert_eq!((moved.a, moved.b), (pose.a, pose.b));
        let broken = LoggedSample {
            payload: vec![1, 2, 3],
            ..sample.clone()
        };
        assert_eq!(shifted(&broken, 500), Shifted::Failed);
        let text = LoggedSample {
            encoding: "text/plain".into(),
            key: "demo/text".into(),
            ..sample
        };
        assert_eq!(shifted(&text, 500), Shifted::NoStamp);
    }

    #[test]
    fn prefixes_are_replaced_on_whole_chunks() {
        assert_eq!(
            renamed("skill/poses/box", "skill", "test").as_deref(),
            Some("test/poses/box")
        );
        assert_eq!(renamed("skill", "skill/", "a/b").as_deref(), Some("a/b"));
        assert_eq!(renamed("skillx/poses", "skill", "test"), None);
    }
}
