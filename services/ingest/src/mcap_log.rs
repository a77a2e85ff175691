//! MCAP logs of received zenoh samples: the recorder writes them ([`McapLog`], `skill record
//! --mcap`), the replay reads them back ([`read_log`], `skill replay`)
//! and sends every sample again as it was received.
//!
//! Layout (https://mcap.dev/spec), uncompressed chunks, the summary written by
//! [`McapLog::finish`] (a log whose writer was killed has no summary and is refused):
//!
//! - One channel per key expression, its topic the key expression. Every channel's metadata
//!   holds `zenoh_encoding`, the encoding string exactly as received, so that a replay sends
//!   the same encoding, and `attachment` (below).
//! - ROS 2 keys (rmw_zenoh, recognised by `ros2::parse_key`) of a known type: schema encoding
//!   `ros2msg`, schema name the ROS type (`geometry_msgs/msg/PoseStamped`), schema data its full
//!   message definition; message encoding `cdr`, message data the CDR bytes as received: what
//!   Foxglove needs to open them. A ROS 2 key of a type the proto does not know: no schema
//!   (id 0), message encoding `cdr`.
//! - skillspring keys (encoding `application/octet-stream;skillspring/<Name>/<version>`):
//!   schema name `skillspring/<Name>/<version>` (WIRE.md's name), schema encoding and message
//!   encoding `skillspring-wire` (a custom encoding: no tool decodes it; the schema data is one
//!   line naming the codec and `proto/WIRE.md`), message data the payload as received.
//! - Any other encoding: no schema; message encoding `json` for `application/json`, else the
//!   zenoh encoding string itself.
//! - Attachments. MCAP messages have none. A ROS 2 channel drops it (`attachment=rmw`): the
//!   rmw_zenoh attachment (sequence number, source timestamp, publisher gid) describes the
//!   original publisher, and the replay makes a fresh one per sample (`ros2::rmw_attachment`)
//!   so that its data stays plain CDR for Foxglove. Any other channel keeps it
//!   (`attachment=prefixed`): message data = attachment length (u32, little-endian), the
//!   attachment, the payload; a channel of samples without attachment has `attachment=none`
//!   and the payload alone. The first sample of a key decides; a later sample of that key
//!   with the other kind, or with another encoding, opens another channel on the same topic.
//! - Message log time = receive time, publish time = the zenoh timestamp (else the receive
//!   time), sequence = the sample's number on its channel.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use mcap::records::MessageHeader;
use mcap::sans_io::LinearReaderOptions;
use mcap::{McapError, WriteOptions, Writer};

use crate::ros2;

/// The biggest log `read_log` reads: it holds every sample in memory to sort them.
pub const MAX_LOG_BYTES: u64 = 1 << 30;

/// Channel metadata: the zenoh encoding string as received.
pub const META_ENCODING: &str = "zenoh_encoding";
/// Channel metadata: how the sample's attachment is kept (`none`, `prefixed`, `rmw`).
pub const META_ATTACHMENT: &str = "attachment";

/// The custom schema and message encoding of skillspring wire messages.
pub const SKILLSPRING_ENCODING: &str = "skillspring-wire";

/// One zenoh sample as received.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggedSample {
    pub key: String,
    /// The zenoh encoding string as received, e.g.
    /// `application/octet-stream;skillspring/FramePose/2`.
    pub encoding: String,
    pub payload: Vec<u8>,
    /// `None` in a ROS 2 channel read back: the replay makes a fresh rmw attachment.
    pub attachment: Option<Vec<u8>>,
    /// Receive time, UNIX ns.
    pub log_time_ns: u64,
    /// The zenoh timestamp if the sample had one, else `log_time_ns`.
    pub publish_time_ns: u64,
}

/// How a channel keeps its samples' attachments (channel metadata `attachment`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AttachmentMode {
    /// The message data is the payload; the samples had no attachment.
    None,
    /// Message data = u32 LE attachment length, attachment, payload.
    Prefixed,
    /// ROS 2: dropped when written, made anew by the replay.
    Rmw,
}

impl AttachmentMode {
    fn as_str(self) -> &'static str {
        match self {
            AttachmentMode::None => "none",
            AttachmentMode::Prefixed => "prefixed",
            AttachmentMode::Rmw => "rmw",
        }
    }

    fn parse(s: &str) -> Option<AttachmentMode> {
        match s {
            "none" => Some(AttachmentMode::None),
            "prefixed" => Some(AttachmentMode::Prefixed),
            "rmw" => Some(AttachmentMode::Rmw),
            _ => None,
        }
    }
}

/// Failures of writing or reading a log, each naming the file.
#[derive(Debug, thiserror::Error)]
pub enum McapLogError {
    #[error("{}: cannot create: {source}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot write: {source}", path.display())]
    Write { path: PathBuf, source: McapError },
    #[error("{}: cannot write: {source}", path.display())]
    Flush {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot read: {source}", path.display())]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {size} bytes, more than the {limit} bytes a log may have", path.display())]
    TooLarge {
        path: PathBuf,
        size: u64,
        limit: u64,
    },
    #[error("{}: not a complete MCAP file (corrupt, truncated, or its recorder was killed): {source}", path.display())]
    Corrupt { path: PathBuf, source: McapError },
    #[error("{}: not a skillspring log: channel `{topic}` {why}", path.display())]
    Foreign {
        path: PathBuf,
        topic: String,
        why: String,
    },
}

/// What a channel is made of, before it is written.
struct ChannelShape {
    schema: Option<(String, &'static str, Vec<u8>)>,
    message_encoding: String,
    mode: AttachmentMode,
}

/// The channel of a sample of `key` with `encoding`, attachment or not.
fn channel_shape(key: &str, encoding: &str, has_attachment: bool) -> ChannelShape {
    if let Some(ros) = ros2::parse_key(key) {
        return ChannelShape {
            schema: ros.ty.map(|ty| {
                (
                    ty.ros_name().to_string(),
                    "ros2msg",
                    ty.message_definition().as_bytes().to_vec(),
                )
            }),
            message_encoding: "cdr".into(),
            mode: AttachmentMode::Rmw,
        };
    }
    let mode = if has_attachment {
        AttachmentMode::Prefixed
    } else {
        AttachmentMode::None
    };
    let skillspring_schema = encoding
        .strip_prefix(skillspring_proto::wire::ENCODING)
        .and_then(|rest| rest.strip_prefix(';'))
        .filter(|schema| schema.starts_with("skillspring/"));
    if let Some(schema) = skillspring_schema {
        let note = format!(
            "{schema}: a skillspring wire message, bincode 2 with little-endian fixed-width integers; its bytes are documented in proto/WIRE.md"
        );
        return ChannelShape {
            schema: Some((schema.to_string(), SKILLSPRING_ENCODING, note.into_bytes())),
            message_encoding: SKILLSPRING_ENCODING.into(),
            mode,
        };
    }
    let message_encoding = if encoding == "application/json" {
        "json".to_string()
    } else {
        encoding.to_string()
    };
    ChannelShape {
        schema: None,
        message_encoding,
        mode,
    }
}

/// An MCAP log being written. Call [`McapLog::finish`] on every way out: without it the file
/// has no summary and `read_log` refuses it.
pub struct McapLog {
    path: PathBuf,
    writer: Writer<BufWriter<File>>,
    /// Channel id and attachment mode per (key, encoding, has attachment).
    channels: HashMap<(String, String, bool), (u16, AttachmentMode)>,
    sequences: HashMap<u16, u32>,
}

impl McapLog {
    /// Creates (or truncates) the log at `path`.
    pub fn create(path: &Path) -> Result<McapLog, McapLogError> {
        let file = File::create(path).map_err(|source| McapLogError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = WriteOptions::new()
            .compression(None)
            .create(BufWriter::new(file))
            .map_err(|source| McapLogError::Write {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(McapLog {
            path: path.to_path_buf(),
            writer,
            channels: HashMap::new(),
            sequences: HashMap::new(),
        })
    }

    fn write_error(&self) -> impl FnOnce(McapError) -> McapLogError + '_ {
        move |source| McapLogError::Write {
            path: self.path.clone(),
            source,
        }
    }

    /// Appends one sample (on a new channel if it is its key's first).
    pub fn write(&mut self, sample: &LoggedSample) -> Result<(), McapLogError> {
        let has_attachment = sample.attachment.is_some();
        // A key's encoding is part of the channel: a replay must send each sample's own.
        let index = (sample.key.clone(), sample.encoding.clone(), has_attachment);
        let (channel_id, mode) = match self.channels.get(&index) {
            Some(&known) => known,
            None => {
                let shape = channel_shape(&sample.key, &sample.encoding, has_attachment);
                let schema_id = match &shape.schema {
                    Some((name, encoding, data)) => self
                        .writer
                        .add_schema(name, encoding, data)
                        .map_err(self.write_error())?,
                    None => 0,
                };
                let metadata = [
                    (META_ENCODING.to_string(), sample.encoding.clone()),
                    (META_ATTACHMENT.to_string(), shape.mode.as_str().to_string()),
                ]
                .into_iter()
                .collect();
                let id = self
                    .writer
                    .add_channel(schema_id, &sample.key, &shape.message_encoding, &metadata)
                    .map_err(self.write_error())?;
                self.channels.insert(index, (id, shape.mode));
                (id, shape.mode)
            }
        };
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        let header = MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: sample.log_time_ns,
            publish_time: sample.publish_time_ns,
        };
        *sequence = sequence.wrapping_add(1);
        let result = match (mode, &sample.attachment) {
            (AttachmentMode::Prefixed, Some(attachment)) => {
                let data = frame_attachment(attachment, &sample.payload).map_err(|source| {
                    McapLogError::Write {
                        path: self.path.clone(),
                        source,
                    }
                })?;
                self.writer.write_to_known_channel(&header, &data)
            }
            _ => self.writer.write_to_known_channel(&header, &sample.payload),
        };
        result.map_err(self.write_error())
    }

    /// Writes the summary and footer and flushes the file to disk.
    pub fn finish(mut self) -> Result<(), McapLogError> {
        self.writer.finish().map_err(self.write_error())?;
        let flush_error = |source| McapLogError::Flush {
            path: self.path.clone(),
            source,
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| flush_error(e.into_error()))?;
        file.sync_all().map_err(flush_error)
    }
}

/// `attachment=prefixed` message data: u32 LE length, attachment, payload.
fn frame_attachment(attachment: &[u8], payload: &[u8]) -> Result<Vec<u8>, McapError> {
    let len = u32::try_from(attachment.len()).map_err(|_| {
        McapError::Io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "an attachment of 4 GiB or more",
        ))
    })?;
    let mut data = Vec::with_capacity(4 + attachment.len() + payload.len());
    data.extend_from_slice(&len.to_le_bytes());
    data.extend_from_slice(attachment);
    data.extend_from_slice(payload);
    Ok(data)
}

/// The attachment and payload of `attachment=prefixed` message data, `None` if it is too short.
fn unframe_attachment(data: &[u8]) -> Option<(Vec<u8>, Vec<u8>)> {
    let len_bytes: [u8; 4] = data.get(..4)?.try_into().ok()?;
    let len = usize::try_from(u32::from_le_bytes(len_bytes)).ok()?;
    let rest = &data[4..];
    if len > rest.len() {
        return None;
    }
    let (attachment, payload) = rest.split_at(len);
    Some((attachment.to_vec(), payload.to_vec()))
}

/// Every sample of the log at `path`, in log-time order (samples of equal log time in file
/// order). Refuses a file above [`MAX_LOG_BYTES`], an incomplete or corrupt one (every CRC is
/// checked, no record may claim more bytes than the file has), and channels without the
/// metadata [`McapLog`] writes.
pub fn read_log(path: &Path) -> Result<Vec<LoggedSample>, McapLogError> {
    let open_error = |source| McapLogError::Open {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(open_error)?;
    let size = file.metadata().map_err(open_error)?.len();
    if size > MAX_LOG_BYTES {
        return Err(McapLogError::TooLarge {
            path: path.to_path_buf(),
            size,
            limit: MAX_LOG_BYTES,
        });
    }
    let options = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_check_finishes_after_end_magic(true)
        // No record is longer than the file: a corrupt length cannot make a big allocation.
        .with_record_length_limit(usize::try_from(size).unwrap_or(usize::MAX));
    let reader = mcap::io::MessageReader::new_with_options(BufReader::new(file), options);
    let mut samples = Vec::new();
    for message in reader {
        let message = message.map_err(|source| McapLogError::Corrupt {
            path: path.to_path_buf(),
            source,
        })?;
        let channel = &message.channel;
        let foreign = |why: &str| McapLogError::Foreign {
            path: path.to_path_buf(),
            topic: channel.topic.clone(),
            why: why.to_string(),
        };
        let encoding = channel
            .metadata
            .get(META_ENCODING)
            .ok_or_else(|| foreign("has no `zenoh_encoding` metadata"))?;
        let mode = channel
            .metadata
            .get(META_ATTACHMENT)
            .and_then(|m| AttachmentMode::parse(m))
            .ok_or_else(|| foreign("has no `attachment` metadata of none, prefixed or rmw"))?;
        let (attachment, payload) = match mode {
            AttachmentMode::Prefixed => {
                let (attachment, payload) = unframe_attachment(&message.data).ok_or_else(|| {
                    foreign("has a message shorter than the attachment length it starts with")
                })?;
                (Some(attachment), payload)
            }
            AttachmentMode::None | AttachmentMode::Rmw => (None, message.data.into_owned()),
        };
        samples.push(LoggedSample {
            key: channel.topic.clone(),
            encoding: encoding.clone(),
            payload,
            attachment,
            log_time_ns: message.log_time,
            publish_time_ns: message.publish_time,
        });
    }
    // Stable: samples received in the same nanosecond keep their order.
    samples.sort_by_key(|s| s.log_time_ns);
    Ok(samples)
}

#[cfg(test)]
mod tests {
    use super::*;
    use skillspring_proto::wire::{self, FramePose};

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("skill-mcap-log-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn pose_sample(key: &str, t: u64) -> LoggedSample {
        let pose = FramePose {
            a: vec![1.0, 0.0, 0.0, 1.0],
            b: vec![t as f64, 2.0],
            captured_ns: t - 1_000,
        };
        LoggedSample {
            key: key.into(),
            encoding: wire::encoding_of::<FramePose>(),
            payload: wire::encode(&pose),
            attachment: None,
            log_time_ns: t,
            publish_time_ns: t - 500,
        }
    }

    /// A few skillspring samples (one key with attachments) and a ROS 2 PoseStamped.
    fn samples() -> Vec<LoggedSample> {
        let mut with_attachment = pose_sample("skill/poses/hand", 1_700_000_000_000_000_300);
        with_attachment.attachment = Some(vec![9, 8, 7]);
        let mut empty_attachment = pose_sample("skill/poses/hand", 1_700_000_000_000_000_400);
        empty_attachment.attachment = Some(Vec::new());
        vec![
            pose_sample("skill/poses/box", 1_700_000_000_000_000_100),
            pose_sample("skill/poses/box", 1_700_000_000_000_000_200),
            with_attachment,
            empty_attachment,
            LoggedSample {
                key: ros2_pose_key(),
                encoding: "zenoh/bytes".into(),
                payload: ros2_pose_stamped(),
                attachment: None,
                log_time_ns: 1_700_000_000_000_000_500,
                publish_time_ns: 1_700_000_000_000_000_500,
            },
            LoggedSample {
                key: "demo/text".into(),
                encoding: "text/plain".into(),
                payload: b"hello".to_vec(),
                attachment: None,
                log_time_ns: 1_700_000_000_000_000_600,
                publish_time_ns: 1_700_000_000_000_000_600,
            },
        ]
    }

    fn ros2_pose_key() -> String {
        ros2::data_key(0, "/mocap/hand", ros2::Ros2Type::PoseStamped).expect("a valid ROS 2 topic")
    }

    /// A PoseStamped in CDR (little-endian): stamp 12 s 5 ns, frame `world`, a pose.
    fn ros2_pose_stamped() -> Vec<u8> {
        let mut b = vec![0, 1, 0, 0];
        b.extend_from_slice(&12i32.to_le_bytes());
        b.extend_from_slice(&5u32.to_le_bytes());
        b.extend_from_slice(&6u32.to_le_bytes());
        b.extend_from_slice(b"world\0");
        b.extend_from_slice(&[0, 0]);
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    fn write_log(path: &Path, samples: &[LoggedSample]) {
        let mut log = McapLog::create(path).unwrap();
        for s in samples {
            log.write(s).unwrap();
        }
        log.finish().unwrap();
    }

    /// A scratch directory and the bytes of a whole log of [`samples`] written in it.
    fn whole_log(name: &str) -> (PathBuf, Vec<u8>) {
        let dir = scratch(name);
        let whole = dir.join("raw.mcap");
        write_log(&whole, &samples());
        let bytes = std::fs::read(&whole).unwrap();
        (dir, bytes)
    }

    #[test]
    fn samples_come_back_as_written() {
        let path = scratch("round-trip").join("raw.mcap");
        let written = samples();
        write_log(&path, &written);
        let read = read_log(&path).unwrap();
        assert_eq!(read, written);
    }

    #[test]
    fn samples_come_back_in_log_time_order() {
        let path = scratch("order").join("raw.mcap");
        let mut written = samples();
        written.swap(0, 3);
        write_log(&path, &written);
        let read = read_log(&path).unwrap();
        assert_eq!(read, samples());
    }

    #[test]
    fn ros2_channels_are_what_foxglove_opens() {
        let path = scratch("foxglove").join("raw.mcap");
        write_log(&path, &samples());
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let by_topic: HashMap<&str, _> = summary
            .channels
            .values()
            .map(|c| (c.topic.as_str(), c))
            .collect();
        let ros = by_topic[ros2_pose_key().as_str()];
        assert_eq!(ros.message_encoding, "cdr");
        let schema = ros.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "ros2msg");
        assert_eq!(schema.name, "geometry_msgs/msg/PoseStamped");
        assert_eq!(
            schema.data.as_ref(),
            ros2::Ros2Type::PoseStamped.message_definition().as_bytes()
        );
        assert_eq!(ros.metadata[META_ATTACHMENT], "rmw");
        let pose = by_topic["skill/poses/box"];
        assert_eq!(pose.message_encoding, SKILLSPRING_ENCODING);
        assert_eq!(
            pose.metadata[META_ENCODING],
            "application/octet-stream;skillspring/FramePose/2"
        );
        let schema = pose.schema.as_ref().unwrap();
        assert_eq!(schema.name, "skillspring/FramePose/2");
        assert_eq!(schema.encoding, SKILLSPRING_ENCODING);
        assert_eq!(by_topic["demo/text"].message_encoding, "text/plain");
        assert!(by_topic["demo/text"].schema.is_none());
        assert_eq!(
            by_topic["skill/poses/hand"].metadata[META_ATTACHMENT],
            "prefixed"
        );
    }

    #[test]
    fn a_ros2_attachment_is_dropped() {
        let path = scratch("rmw").join("raw.mcap");
        let mut sample = samples().remove(4);
        sample.attachment = Some(vec![1; 33]);
        write_log(&path, std::slice::from_ref(&sample));
        let read = read_log(&path).unwrap();
        assert_eq!(read[0].attachment, None);
        assert_eq!(read[0].payload, sample.payload);
    }

    #[test]
    fn a_truncated_log_is_refused_naming_the_file() {
        let (dir, bytes) = whole_log("truncated");
        let cut = dir.join("cut.mcap");
        // Every offset: the magic, records cut in their header or body, the summary, the footer.
        for len in 0..bytes.len() {
            std::fs::write(&cut, &bytes[..len]).unwrap();
            let err = read_log(&cut).expect_err(&format!("cut at {len} of {}", bytes.len()));
            assert!(err.to_string().contains("cut.mcap"), "{err}");
        }
    }

    #[test]
    fn a_corrupted_log_is_refused_never_a_panic() {
        let (dir, bytes) = whole_log("flipped");
        let flipped = dir.join("flipped.mcap");
        // Each byte changed in turn: CRCs or lengths catch most; none may panic.
        let mut refused = 0;
        for at in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[at] ^= 0xA5;
            std::fs::write(&flipped, &bad).unwrap();
            if let Err(e) = read_log(&flipped) {
                assert!(e.to_string().contains("flipped.mcap"), "{e}");
                refused += 1;
            }
        }
        assert!(refused > bytes.len() / 2, "{refused} of {}", bytes.len());
    }

    #[test]
    fn random_bytes_and_other_files_are_refused() {
        let dir = scratch("foreign");
        let random = dir.join("random.mcap");
        // Seeded: the same bytes every run.
        let bytes = skillspring_model::rng::Rng::seed(0x9E37_79B9_7F4A_7C15).bytes(4096);
        std::fs::write(&random, &bytes).unwrap();
        let err = read_log(&random).unwrap_err();
        assert!(matches!(err, McapLogError::Corrupt { .. }), "{err}");
        assert!(err.to_string().contains("random.mcap"), "{err}");

        let json = dir.join("demos.json");
        std::fs::write(&json, "{\"demos\": []}").unwrap();
        let err = read_log(&json).unwrap_err();
        assert!(err.to_string().contains("demos.json"), "{err}");

        let missing = dir.join("missing.mcap");
        let err = read_log(&missing).unwrap_err();
        assert!(matches!(err, McapLogError::Open { .. }), "{err}");
    }

    #[test]
    fn an_mcap_of_another_tool_is_refused() {
        let path = scratch("other-tool").join("other.mcap");
        let mut writer = WriteOptions::new()
            .compression(None)
            .create(BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        let id = writer
            .add_channel(0, "/chatter", "json", &Default::default())
            .unwrap();
        writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: id,
                    sequence: 0,
                    log_time: 1,
                    publish_time: 1,
                },
                b"{}",
            )
            .unwrap();
        writer.finish().unwrap();
        drop(writer);
        let err = read_log(&path).unwrap_err();
        assert!(matches!(err, McapLogError::Foreign { .. }), "{err}");
        assert!(err.to_string().contains("/chatter"), "{err}");
    }
}
