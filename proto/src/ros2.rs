//! ROS 2 messages as rmw_zenoh carries them: the three pose-bearing types (`PoseStamped`,
//! `TransformStamped`, `TFMessage`), their key expressions, the publisher's attachment, and the
//! one function the recorder and the reproducer call, [`decode_pose`].
//!
//! Keys, as rmw_zenoh_cpp (ROS 2 Jazzy) builds them in `src/detail/liveliness_utils.cpp`
//! (`TopicInfo::TopicInfo`): `<domain_id>/<topic without its leading and trailing slash>/<DDS
//! type name>/<type hash>`, e.g. `0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369...`. The DDS
//! name is `<pkg>::msg::dds_::<Name>_` (`src/detail/type_support_common.cpp`,
//! `_create_type_name`); the hash is `rosidl_stringify_type_hash`'s `RIHS01_<64 hex>`
//! (`src/detail/rmw_publisher_data.cpp`); Humble's rmw_zenoh writes `TypeHashNotSupported`.
//!
//! Payloads are plain CDR (XCDR1) after a 4-byte encapsulation header, decoded by
//! `cdr-encoding`. Its reader checks every claimed string or sequence length against the bytes
//! that remain before taking them, and never preallocates a claim: its `SeqAccess` gives serde
//! no size hint, so the `Vec` visitor starts empty and a claim of 2^31 transforms ends at the
//! first missing byte. The payload's size is bounded ([`MAX_PAYLOAD`]) before anything else.

use std::fmt;

use byteorder::{BigEndian, LittleEndian};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::sources::{self, QUATERNION_TOLERANCE};

/// The largest payload accepted. A pose message is about 100 bytes; a `TFMessage` of a whole
/// robot a few KiB. Checked before decoding, so a hostile size costs nothing.
pub const MAX_PAYLOAD: usize = 64 * 1024;

/// The longest topic name accepted, in bytes (a key expression's chunk list stays short).
pub const MAX_TOPIC_LEN: usize = 255;

/// Encapsulation representation ids (DDS-XTypes 1.3, 7.6.3.1.2): plain CDR, big and little endian.
const CDR_BE: u16 = 0x0000;
const CDR_LE: u16 = 0x0001;

/// The size of a ROS 2 GID as rmw_zenoh sends it (`RMW_GID_STORAGE_SIZE` since Iron).
pub const GID_LEN: usize = 16;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Ros2Error {
    #[error("`{topic}` is not a ROS 2 topic name: {why}")]
    TopicName { topic: String, why: &'static str },
    #[error("a payload of {got} bytes is larger than the {MAX_PAYLOAD} bytes accepted")]
    TooLarge { got: usize },
    #[error("a payload of {got} bytes is shorter than its 4-byte CDR encapsulation header")]
    NoEncapsulation { got: usize },
    #[error("encapsulation 0x{0:04x} is not plain CDR (0x0000 big endian, 0x0001 little endian); XCDR2 and parameter lists are not read")]
    Representation(u16),
    #[error("the {ty} payload is not valid CDR: {detail}")]
    Cdr { ty: &'static str, detail: String },
    #[error(
        "the {ty} payload has {extra} bytes after its message (at most 3 of padding are allowed)"
    )]
    TrailingBytes { ty: &'static str, extra: usize },
    #[error("{field} holds a non-finite number")]
    NonFinite { field: &'static str },
    #[error("the header stamp has {sec} s, before 1970")]
    NegativeStamp { sec: i32 },
    #[error("the header stamp has {0} ns, not below 10^9")]
    Nanosec(u32),
    #[error("the quaternion {q:?} has norm {norm:.4}, not 1 within {QUATERNION_TOLERANCE}")]
    Quaternion { q: [f64; 4], norm: f64 },
    #[error("a TFMessage holds the transforms of many frames: name the child frame (`ros2:/TOPIC#CHILD`)")]
    NoChildFrame,
    #[error("the rmw_zenoh attachment is {got} bytes, shorter than the {need} its fields take")]
    AttachmentTruncated { need: usize, got: usize },
    #[error("the rmw_zenoh attachment's GID claims {0} bytes, not {GID_LEN}")]
    AttachmentGid(u64),
    #[error("the rmw_zenoh attachment's GID length is not a valid LEB128 number")]
    AttachmentVarint,
}

// --- The messages, field for field as their .msg files (ROS 2 Jazzy) ----------------------------

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    /// The .msg file's defaults: `w 1`, the identity.
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// A message of one of the three types: what [`encode`] writes and [`decode`] reads.
pub trait Ros2Message: Serialize + DeserializeOwned {
    const TYPE: Ros2Type;
}

impl Ros2Message for PoseStamped {
    const TYPE: Ros2Type = Ros2Type::PoseStamped;
}

impl Ros2Message for TransformStamped {
    const TYPE: Ros2Type = Ros2Type::TransformStamped;
}

impl Ros2Message for TfMessage {
    const TYPE: Ros2Type = Ros2Type::TfMessage;
}

// --- Types: names, hashes, definitions ----------------------------------------------------------

/// The type of a pose-bearing topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Ros2Type {
    PoseStamped,
    TransformStamped,
    TfMessage,
}

impl Ros2Type {
    pub const ALL: [Ros2Type; 3] = [
        Ros2Type::PoseStamped,
        Ros2Type::TransformStamped,
        Ros2Type::TfMessage,
    ];

    /// The ROS name, `geometry_msgs/msg/PoseStamped` (MCAP's schema name).
    pub fn ros_name(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => "geometry_msgs/msg/PoseStamped",
            Ros2Type::TransformStamped => "geometry_msgs/msg/TransformStamped",
            Ros2Type::TfMessage => "tf2_msgs/msg/TFMessage",
        }
    }

    /// The DDS-mangled name rmw_zenoh puts in its keys.
    pub fn dds_name(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => "geometry_msgs::msg::dds_::PoseStamped_",
            Ros2Type::TransformStamped => "geometry_msgs::msg::dds_::TransformStamped_",
            Ros2Type::TfMessage => "tf2_msgs::msg::dds_::TFMessage_",
        }
    }

    /// The type of a DDS-mangled name, if it is one of the three.
    pub fn from_dds_name(name: &str) -> Option<Ros2Type> {
        Ros2Type::ALL.into_iter().find(|t| t.dds_name() == name)
    }

    /// The type of a ROS name (`geometry_msgs/msg/PoseStamped`), if it is one of the three.
    pub fn from_ros_name(name: &str) -> Option<Ros2Type> {
        Ros2Type::ALL.into_iter().find(|t| t.ros_name() == name)
    }

    /// The RIHS01 type hash of ROS 2 Jazzy (REP 2011), as a Jazzy publisher puts it in its key.
    /// Computed by rosbags 0.11.9's `hash_rihs01`, which gives std_msgs/String's known
    /// `RIHS01_df668c74...`; the three agree with hashes published elsewhere.
    pub fn type_hash(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => {
                "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
            }
            Ros2Type::TransformStamped => {
                "RIHS01_0a241f87d04668d94099cbb5ba11691d5ad32c2f29682e4eb5653424bd275206"
            }
            Ros2Type::TfMessage => {
                "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
            }
        }
    }

    /// The full `ros2msg` definition MCAP and Foxglove expect: the type's .msg text, then each
    /// type it uses as a `MSG: pkg/Name` block (the .msg files of Jazzy, comments dropped).
    pub fn message_definition(self) -> &'static str {
        match self {
            Ros2Type::PoseStamped => POSE_STAMPED_DEFINITION,
            Ros2Type::TransformStamped => TRANSFORM_STAMPED_DEFINITION,
            Ros2Type::TfMessage => TF_MESSAGE_DEFINITION,
        }
    }
}

impl fmt::Display for Ros2Type {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.ros_name())
    }
}

// The .msg texts (common_interfaces, rcl_interfaces and geometry2 for Jazzy), as literals so
// that `concat!` can join them.
macro_rules! separator {
    () => {
        "================================================================================\n"
    };
}
macro_rules! time_msg {
    () => {
        "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    };
}
macro_rules! header_msg {
    () => {
        "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    };
}
macro_rules! point_msg {
    () => {
        "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    };
}
macro_rules! vector3_msg {
    () => {
        "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    };
}
macro_rules! quaternion_msg {
    () => {
        "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    };
}
macro_rules! pose_msg {
    () => {
        "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
    };
}
macro_rules! transform_msg {
    () => {
        "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    };
}
macro_rules! transform_stamped_text {
    () => {
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    };
}

const POSE_STAMPED_DEFINITION: &str = concat!(
    "std_msgs/Header header\nPose pose\n",
    separator!(),
    header_msg!(),
    separator!(),
    time_msg!(),
    separator!(),
    pose_msg!(),
    separator!(),
    point_msg!(),
    separator!(),
    quaternion_msg!(),
);

const TRANSFORM_STAMPED_DEFINITION: &str = concat!(
    transform_stamped_text!(),
    separator!(),
    header_msg!(),
    separator!(),
    time_msg!(),
    separator!(),
    transform_msg!(),
    separator!(),
    vector3_msg!(),
    separator!(),
    quaternion_msg!(),
);

const TF_MESSAGE_DEFINITION: &str = concat!(
    "geometry_msgs/TransformStamped[] transforms\n",
    separator!(),
    "MSG: geometry_msgs/TransformStamped\n",
    transform_stamped_text!(),
    separator!(),
    header_msg!(),
    separator!(),
    time_msg!(),
    separator!(),
    transform_msg!(),
    separator!(),
    vector3_msg!(),
    separator!(),
    quaternion_msg!(),
);

// --- Key expressions ----------------------------------------------------------------------------

/// A concrete rmw_zenoh data key, taken apart.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2Key {
    pub domain: u32,
    /// The ROS name, with its leading slash: `/robot1/hand_pose`.
    pub topic: String,
    /// The type, if it is one of the three this module reads.
    pub ty: Option<Ros2Type>,
    /// The DDS-mangled type name as the key has it.
    pub type_name: String,
}

/// The subscriber key of `topic` carrying `ty` on `domain`, any type hash (`*`): a publisher of
/// another distribution, whose hash differs, is still heard.
pub fn topic_key(domain: u32, topic: &str, ty: Ros2Type) -> Result<String, Ros2Error> {
    let chunks = topic_chunks(topic)?;
    Ok(format!("{domain}/{chunks}/{}/*", ty.dds_name()))
}

/// The subscriber key of `topic` on `domain` whatever its type: one subscriber for a topic that
/// may carry any of the three (the type is read back from each sample's key, [`parse_key`]).
pub fn topic_key_any_type(domain: u32, topic: &str) -> Result<String, Ros2Error> {
    let chunks = topic_chunks(topic)?;
    Ok(format!("{domain}/{chunks}/*/*"))
}

/// The key a Jazzy publisher of `ty` on `topic` writes to (with the real type hash): for
/// replays and tests that stand in for a ROS 2 node.
pub fn data_key(domain: u32, topic: &str, ty: Ros2Type) -> Result<String, Ros2Error> {
    let chunks = topic_chunks(topic)?;
    Ok(format!(
        "{domain}/{chunks}/{}/{}",
        ty.dds_name(),
        ty.type_hash()
    ))
}

/// Takes apart a concrete rmw_zenoh data key: a decimal domain, one or more topic chunks, a
/// `<pkg>::msg::dds_::<Name>_` type and a `RIHS01_<64 hex>` (or Humble's
/// `TypeHashNotSupported`) hash. `None` for anything else, wildcards included.
pub fn parse_key(key: &str) -> Option<Ros2Key> {
    let mut chunks: Vec<&str> = key.split('/').collect();
    if chunks.len() < 4 {
        return None;
    }
    let hash = chunks.pop()?;
    let type_name = chunks.pop()?;
    let domain = chunks.remove(0);
    if domain.is_empty() || !domain.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let domain: u32 = domain.parse().ok()?;
    if !is_type_hash(hash) || !is_dds_message_name(type_name) {
        return None;
    }
    let topic = format!("/{}", chunks.join("/"));
    topic_chunks(&topic).ok()?;
    Some(Ros2Key {
        domain,
        topic,
        ty: Ros2Type::from_dds_name(type_name),
        type_name: type_name.to_string(),
    })
}

/// The topic's name as key chunks (no leading slash), or why it is not a ROS 2 topic name: `/`
/// then tokens of `[A-Za-z0-9_]`, none empty, none starting with a digit (ROS's own rule,
/// `rmw_validate_full_topic_name`), so no key-expression wildcard (`*`, `$`, `#`, `?`) gets in.
fn topic_chunks(topic: &str) -> Result<&str, Ros2Error> {
    let bad = |why| Ros2Error::TopicName {
        topic: topic.to_string(),
        why,
    };
    if topic.len() > MAX_TOPIC_LEN {
        return Err(bad("longer than 255 bytes"));
    }
    let Some(chunks) = topic.strip_prefix('/') else {
        return Err(bad("it must start with `/`"));
    };
    for token in chunks.split('/') {
        if token.is_empty() {
            return Err(bad("it has an empty part (`//`, or a `/` at the end)"));
        }
        if !token
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_')
        {
            return Err(bad("its parts are letters, digits and `_`"));
        }
        if token.as_bytes()[0].is_ascii_digit() {
            return Err(bad("a part may not start with a digit"));
        }
    }
    Ok(chunks)
}

fn is_type_hash(hash: &str) -> bool {
    if hash == "TypeHashNotSupported" {
        return true;
    }
    hash.strip_prefix("RIHS01_").is_some_and(|hex| {
        hex.len() == 64 && hex.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
    })
}

/// `<pkg>::msg::dds_::<Name>_`, with ROS's package and type name characters.
fn is_dds_message_name(name: &str) -> bool {
    let Some((package, rest)) = name.split_once("::msg::dds_::") else {
        return false;
    };
    let Some(type_name) = rest.strip_suffix('_') else {
        return false;
    };
    let ident = |s: &str| {
        s.as_bytes().first().is_some_and(u8::is_ascii_alphabetic)
            && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
    };
    ident(package) && ident(type_name)
}

// --- The attachment -----------------------------------------------------------------------------

/// What rmw_zenoh attaches to every sample it publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RmwAttachment {
    /// The publisher's counter, from 1.
    pub sequence_number: i64,
    /// When the publisher sent it (UNIX ns, the publisher's system clock).
    pub source_timestamp_ns: i64,
    /// The publisher's GID.
    pub source_gid: [u8; GID_LEN],
}

/// The smallest attachment: two i64, a one-byte length and the GID.
const ATTACHMENT_LEN: usize = 8 + 8 + 1 + GID_LEN;

/// The attachment as rmw_zenoh_cpp writes it (`src/detail/attachment_helpers.cpp`,
/// `AttachmentData::serialize_to_zbytes`, Jazzy): zenoh-ext's serializer of the sequence number
/// (i64 little endian), the source timestamp (i64 little endian, ns) and the GID, a
/// `std::array<uint8_t, 16>` that zenoh-cpp writes as a sequence: its length as LEB128 (one
/// byte, 0x10) then the 16 bytes. 33 bytes in all.
pub fn rmw_attachment(sequence: i64, source_timestamp_ns: i64, gid: [u8; GID_LEN]) -> Vec<u8> {
    let mut out = Vec::with_capacity(ATTACHMENT_LEN);
    out.extend_from_slice(&sequence.to_le_bytes());
    out.extend_from_slice(&source_timestamp_ns.to_le_bytes());
    out.push(GID_LEN as u8);
    out.extend_from_slice(&gid);
    out
}

/// Reads an rmw_zenoh attachment ([`rmw_attachment`]'s layout). Bytes after the GID are ignored,
/// as rmw_zenoh's own reader ignores them (a later field must not cost us the sequence number).
pub fn parse_rmw_attachment(bytes: &[u8]) -> Result<RmwAttachment, Ros2Error> {
    let truncated = || Ros2Error::AttachmentTruncated {
        need: ATTACHMENT_LEN,
        got: bytes.len(),
    };
    let (sequence, rest) = bytes.split_first_chunk::<8>().ok_or_else(truncated)?;
    let (timestamp, rest) = rest.split_first_chunk::<8>().ok_or_else(truncated)?;
    let (len, rest) = read_leb128(rest).ok_or_else(|| {
        if rest.len() < 10 && rest.iter().all(|b| b & 0x80 != 0) {
            truncated()
        } else {
            Ros2Error::AttachmentVarint
        }
    })?;
    if len != GID_LEN as u64 {
        return Err(Ros2Error::AttachmentGid(len));
    }
    let (gid, _) = rest.split_first_chunk::<GID_LEN>().ok_or_else(truncated)?;
    Ok(RmwAttachment {
        sequence_number: i64::from_le_bytes(*sequence),
        source_timestamp_ns: i64::from_le_bytes(*timestamp),
        source_gid: *gid,
    })
}

/// An unsigned LEB128 number (zenoh-ext's sequence length) of at most 10 bytes, and the rest.
fn read_leb128(bytes: &[u8]) -> Option<(u64, &[u8])> {
    let mut value: u64 = 0;
    for (i, &b) in bytes.iter().enumerate().take(10) {
        let bits = u64::from(b & 0x7f);
        // The tenth byte may only hold the 64th bit.
        if i == 9 && bits > 1 {
            return None;
        }
        value |= bits << (7 * i);
        if b & 0x80 == 0 {
            return Some((value, &bytes[i + 1..]));
        }
    }
    None
}

// --- CDR ----------------------------------------------------------------------------------------

/// A message serialized as rmw_zenoh publishes it: the CDR little-endian encapsulation header
/// (0x00 0x01 0x00 0x00), then the message.
pub fn encode<M: Ros2Message>(msg: &M) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Cannot fail: a Vec never refuses a write, and every sequence of these types (a Vec) tells
    // the serializer its length first.
    cdr_encoding::to_writer::<M, LittleEndian, _>(&mut out, msg)
        .expect("CDR of a ROS 2 message into a Vec");
    out
}

/// Reads a full serialized message (with its encapsulation header), bounded by the payload:
/// refuses more than [`MAX_PAYLOAD`] bytes, an encapsulation other than plain CDR, and more than
/// 3 bytes after the message (a sender may pad to 4).
pub fn decode<M: Ros2Message>(payload: &[u8]) -> Result<M, Ros2Error> {
    let ty = M::TYPE.ros_name();
    if payload.len() > MAX_PAYLOAD {
        return Err(Ros2Error::TooLarge { got: payload.len() });
    }
    let Some((header, body)) = payload.split_first_chunk::<4>() else {
        return Err(Ros2Error::NoEncapsulation { got: payload.len() });
    };
    // The representation id is big endian whatever the body's order; the options (bytes 2-3)
    // carry nothing for plain CDR.
    let (msg, used) = match u16::from_be_bytes([header[0], header[1]]) {
        CDR_LE => cdr_encoding::from_bytes::<M, LittleEndian>(body),
        CDR_BE => cdr_encoding::from_bytes::<M, BigEndian>(body),
        other => return Err(Ros2Error::Representation(other)),
    }
    .map_err(|e| Ros2Error::Cdr {
        ty,
        detail: e.to_string(),
    })?;
    let extra = body.len() - used;
    if extra > 3 {
        return Err(Ros2Error::TrailingBytes { ty, extra });
    }
    Ok(msg)
}

// --- Poses --------------------------------------------------------------------------------------

/// A pose read from a ROS 2 message.
#[derive(Debug, Clone, PartialEq)]
pub struct StampedPose {
    pub position: [f64; 3],
    /// A unit quaternion `[x, y, z, w]` as ROS orders it.
    pub orientation: [f64; 4],
    /// The header stamp, UNIX ns.
    pub stamp_ns: u64,
    /// The header's frame: the frame the pose is expressed in.
    pub frame_id: String,
}

/// The pose in a sample of type `ty`: a `PoseStamped`'s pose; a `TransformStamped`'s transform
/// (translation as position); the transform of `child_frame` in a `TFMessage` (`None` when the
/// message has none: a /tf message carries some frames only). A `TransformStamped` of another
/// child frame than `child_frame`, when one is given, is `None` too; a `PoseStamped` has no
/// child frame and ignores it.
///
/// Refuses what [`decode`] refuses, non-finite numbers, a stamp before 1970 or with 10^9 ns or
/// more, and a quaternion more than 1 % from unit norm; the quaternion is returned normalised,
/// and the zero quaternion (not filled in) reads as the identity.
pub fn decode_pose(
    ty: Ros2Type,
    payload: &[u8],
    child_frame: Option<&str>,
) -> Result<Option<StampedPose>, Ros2Error> {
    let (header, position, rotation) = match ty {
        Ros2Type::PoseStamped => {
            let m: PoseStamped = decode(payload)?;
            let p = m.pose.position;
            (m.header, [p.x, p.y, p.z], m.pose.orientation)
        }
        Ros2Type::TransformStamped => {
            let m: TransformStamped = decode(payload)?;
            if child_frame.is_some_and(|c| c != m.child_frame_id) {
                return Ok(None);
            }
            let t = m.transform.translation;
            (m.header, [t.x, t.y, t.z], m.transform.rotation)
        }
        Ros2Type::TfMessage => {
            let child = child_frame.ok_or(Ros2Error::NoChildFrame)?;
            let m: TfMessage = decode(payload)?;
            let Some(found) = m.transforms.into_iter().find(|t| t.child_frame_id == child) else {
                return Ok(None);
            };
            let t = found.transform.translation;
            (found.header, [t.x, t.y, t.z], found.transform.rotation)
        }
    };
    if position.iter().any(|v| !v.is_finite()) {
        return Err(Ros2Error::NonFinite { field: "position" });
    }
    let q = [rotation.x, rotation.y, rotation.z, rotation.w];
    if q.iter().any(|v| !v.is_finite()) {
        return Err(Ros2Error::NonFinite {
            field: "orientation",
        });
    }
    Ok(Some(StampedPose {
        position,
        orientation: unit_quaternion(q)?,
        stamp_ns: stamp_ns(header.stamp)?,
        frame_id: header.frame_id,
    }))
}

/// A `PoseStamped` of `pose`, serialized with its encapsulation header. A stamp past 2038
/// (more seconds than ROS's i32 holds) saturates at `i32::MAX` s.
pub fn encode_pose_stamped(pose: &StampedPose) -> Vec<u8> {
    let [x, y, z] = pose.position;
    let [qx, qy, qz, qw] = pose.orientation;
    encode(&PoseStamped {
        header: Header {
            stamp: time_of_ns(pose.stamp_ns),
            frame_id: pose.frame_id.clone(),
        },
        pose: Pose {
            position: Point { x, y, z },
            orientation: Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w: qw,
            },
        },
    })
}

/// The ROS time of UNIX ns (saturating past 2038).
pub fn time_of_ns(ns: u64) -> Time {
    Time {
        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
        nanosec: (ns % 1_000_000_000) as u32,
    }
}

/// UNIX ns of a header stamp; refuses a stamp before 1970 or one with 10^9 ns or more.
fn stamp_ns(t: Time) -> Result<u64, Ros2Error> {
    if t.sec < 0 {
        return Err(Ros2Error::NegativeStamp { sec: t.sec });
    }
    if t.nanosec >= 1_000_000_000 {
        return Err(Ros2Error::Nanosec(t.nanosec));
    }
    // At most (2^31 - 1) * 10^9 + 10^9 - 1 < 2^64.
    Ok(t.sec as u64 * 1_000_000_000 + u64::from(t.nanosec))
}

/// `q` normalised ([`sources::normalised`]), or the error that says why not.
fn unit_quaternion(q: [f64; 4]) -> Result<[f64; 4], Ros2Error> {
    sources::normalised(q).ok_or(Ros2Error::Quaternion {
        q,
        norm: sources::quaternion_norm(q),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `proto/golden/ros2_pose_stamped.json`: the bytes below, which the Python test checks
    /// rosbags (an independent CDR implementation) writes byte for byte.
    const GOLDEN: &str = include_str!("../golden/ros2_pose_stamped.json");

    const WORLD: [u8; 6] = *b"world\0";

    fn le(v: f64) -> [u8; 8] {
        v.to_le_bytes()
    }

    /// A PoseStamped by hand from the CDR spec. Offsets count from the end of the 4-byte
    /// encapsulation header; each primitive is aligned to its own size.
    fn pose_stamped_bytes() -> Vec<u8> {
        let mut b = vec![0x00, 0x01, 0x00, 0x00]; // CDR_LE, options 0
        b.extend_from_slice(&[0x00, 0xf1, 0x53, 0x65]); // 0: stamp.sec = 1700000000 (0x6553f100)
        b.extend_from_slice(&[0x15, 0xcd, 0x5b, 0x07]); // 4: stamp.nanosec = 123456789 (0x075bcd15)
        b.extend_from_slice(&[0x06, 0x00, 0x00, 0x00]); // 8: frame_id length, NUL included
        b.extend_from_slice(&WORLD); // 12..18
        b.extend_from_slice(&[0; 6]); // 18..24: pad to 8 for the doubles
        b.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xe0, 0x3f]); // 24: x = 0.5
        b.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0xf4, 0xbf]); // 32: y = -1.25
        b.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0x00, 0x40]); // 40: z = 2.0
        b.extend_from_slice(&[0; 8]); // 48: qx = 0
        b.extend_from_slice(&[0; 8]); // 56: qy = 0
        b.extend_from_slice(&[0x33, 0x33, 0x33, 0x33, 0x33, 0x33, 0xe3, 0x3f]); // 64: qz = 0.6
        b.extend_from_slice(&[0x9a, 0x99, 0x99, 0x99, 0x99, 0x99, 0xe9, 0x3f]); // 72: qw = 0.8
        assert_eq!(b.len(), 4 + 80);
        b
    }

    fn pose_stamped() -> PoseStamped {
        PoseStamped {
            header: Header {
                stamp: Time {
                    sec: 1_700_000_000,
                    nanosec: 123_456_789,
                },
                frame_id: "world".into(),
            },
            pose: Pose {
                position: Point {
                    x: 0.5,
                    y: -1.25,
                    z: 2.0,
                },
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.6,
                    w: 0.8,
                },
            },
        }
    }

    /// A TFMessage of two transforms (`hand`, then `tool`), by hand.
    fn tf_message_bytes() -> Vec<u8> {
        let mut b = vec![0x00, 0x01, 0x00, 0x00];
        b.extend_from_slice(&2u32.to_le_bytes()); // 0: transforms.len = 2
                                                  // transforms[0]
        b.extend_from_slice(&1_700_000_000i32.to_le_bytes()); // 4: sec
        b.extend_from_slice(&500_000_000u32.to_le_bytes()); // 8: nanosec
        b.extend_from_slice(&6u32.to_le_bytes()); // 12: frame_id length
        b.extend_from_slice(&WORLD); // 16..22
        b.extend_from_slice(&[0; 2]); // 22..24: pad to 4
        b.extend_from_slice(&5u32.to_le_bytes()); // 24: child_frame_id length
        b.extend_from_slice(b"hand\0"); // 28..33
        b.extend_from_slice(&[0; 7]); // 33..40: pad to 8
        for v in [0.25, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend_from_slice(&le(v)); // 40..96: translation, rotation
        }
        // transforms[1]
        b.extend_from_slice(&1_700_000_001i32.to_le_bytes()); // 96: sec
        b.extend_from_slice(&0u32.to_le_bytes()); // 100: nanosec
        b.extend_from_slice(&6u32.to_le_bytes()); // 104: frame_id length
        b.extend_from_slice(&WORLD); // 108..114
        b.extend_from_slice(&[0; 2]); // 114..116
        b.extend_from_slice(&5u32.to_le_bytes()); // 116: child_frame_id length
        b.extend_from_slice(b"tool\0"); // 120..125
        b.extend_from_slice(&[0; 3]); // 125..128
        for v in [-0.5, 0.0, 0.125, 0.0, 1.0, 0.0, 0.0] {
            b.extend_from_slice(&le(v)); // 128..184
        }
        assert_eq!(b.len(), 4 + 184);
        b
    }

    fn transform(
        child: &str,
        sec: i32,
        nanosec: u32,
        t: [f64; 3],
        q: [f64; 4],
    ) -> TransformStamped {
        TransformStamped {
            header: Header {
                stamp: Time { sec, nanosec },
                frame_id: "world".into(),
            },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 {
                    x: t[0],
                    y: t[1],
                    z: t[2],
                },
                rotation: Quaternion {
                    x: q[0],
                    y: q[1],
                    z: q[2],
                    w: q[3],
                },
            },
        }
    }

    fn tf_message() -> TfMessage {
        TfMessage {
            transforms: vec![
                transform(
                    "hand",
                    1_700_000_000,
                    500_000_000,
                    [0.25, 0.5, 1.0],
                    [0.0, 0.0, 0.0, 1.0],
                ),
                transform(
                    "tool",
                    1_700_000_001,
                    0,
                    [-0.5, 0.0, 0.125],
                    [0.0, 1.0, 0.0, 0.0],
                ),
            ],
        }
    }

    fn hex(bytes: &[u8]) -> String {
        bytes.iter().map(|b| format!("{b:02x}")).collect()
    }

    fn golden_hex(name: &str) -> String {
        let golden: serde_json::Value = serde_json::from_str(GOLDEN).unwrap();
        golden[name]["cdr_hex"].as_str().unwrap().to_string()
    }

    #[test]
    fn hand_written_bytes_are_the_golden_file_and_the_encoder() {
        assert_eq!(hex(&pose_stamped_bytes()), golden_hex("pose_stamped"));
        assert_eq!(hex(&tf_message_bytes()), golden_hex("tf_message"));
        assert_eq!(encode(&pose_stamped()), pose_stamped_bytes());
        assert_eq!(encode(&tf_message()), tf_message_bytes());
    }

    #[test]
    fn decodes_the_hand_written_bytes() {
        assert_eq!(
            decode::<PoseStamped>(&pose_stamped_bytes()).unwrap(),
            pose_stamped()
        );
        assert_eq!(
            decode::<TfMessage>(&tf_message_bytes()).unwrap(),
            tf_message()
        );
        let pose = decode_pose(Ros2Type::PoseStamped, &pose_stamped_bytes(), None)
            .unwrap()
            .unwrap();
        assert_eq!(pose.position, [0.5, -1.25, 2.0]);
        assert!(
            (pose.orientation[2] - 0.6).abs() < 1e-15 && (pose.orientation[3] - 0.8).abs() < 1e-15
        );
        assert_eq!(pose.stamp_ns, 1_700_000_000_123_456_789);
        assert_eq!(pose.frame_id, "world");
    }

    #[test]
    fn tf_message_gives_the_child_frame_asked_for() {
        let bytes = tf_message_bytes();
        let tool = decode_pose(Ros2Type::TfMessage, &bytes, Some("tool"))
            .unwrap()
            .unwrap();
        assert_eq!(tool.position, [-0.5, 0.0, 0.125]);
        assert_eq!(tool.orientation, [0.0, 1.0, 0.0, 0.0]);
        assert_eq!(tool.stamp_ns, 1_700_000_001_000_000_000);
        let hand = decode_pose(Ros2Type::TfMessage, &bytes, Some("hand"))
            .unwrap()
            .unwrap();
        assert_eq!(hand.position, [0.25, 0.5, 1.0]);
        assert_eq!(hand.stamp_ns, 1_700_000_000_500_000_000);
        assert_eq!(
            decode_pose(Ros2Type::TfMessage, &bytes, Some("elbow")),
            Ok(None)
        );
        assert_eq!(
            decode_pose(Ros2Type::TfMessage, &bytes, None),
            Err(Ros2Error::NoChildFrame)
        );
    }

    #[test]
    fn transform_stamped_gives_its_transform() {
        let t = transform("tool", 3, 7, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 0.0]);
        let bytes = encode(&t);
        let pose = decode_pose(Ros2Type::TransformStamped, &bytes, None)
            .unwrap()
            .unwrap();
        assert_eq!(pose.position, [1.0, 2.0, 3.0]);
        // The zero quaternion is the identity.
        assert_eq!(pose.orientation, [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(pose.stamp_ns, 3_000_000_007);
        assert!(
            decode_pose(Ros2Type::TransformStamped, &bytes, Some("tool"))
                .unwrap()
                .is_some()
        );
        assert_eq!(
            decode_pose(Ros2Type::TransformStamped, &bytes, Some("hand")),
            Ok(None)
        );
    }

    #[test]
    fn big_endian_cdr_is_read() {
        // The same PoseStamped, big endian: every primitive reversed, the layout unchanged.
        let mut b = vec![0x00, 0x00, 0x00, 0x00];
        b.extend_from_slice(&1_700_000_000i32.to_be_bytes());
        b.extend_from_slice(&123_456_789u32.to_be_bytes());
        b.extend_from_slice(&6u32.to_be_bytes());
        b.extend_from_slice(&WORLD);
        b.extend_from_slice(&[0; 6]);
        for v in [0.5, -1.25, 2.0, 0.0, 0.0, 0.6, 0.8] {
            b.extend_from_slice(&f64::to_be_bytes(v));
        }
        assert_eq!(decode::<PoseStamped>(&b).unwrap(), pose_stamped());
    }

    #[test]
    fn round_trips() {
        let pose = StampedPose {
            position: [0.1, -0.2, 0.3],
            orientation: [
                0.0,
                0.0,
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::FRAC_1_SQRT_2,
            ],
            stamp_ns: 1_765_000_000_000_000_001,
            frame_id: "base_link".into(),
        };
        let back = decode_pose(Ros2Type::PoseStamped, &encode_pose_stamped(&pose), None)
            .unwrap()
            .unwrap();
        assert_eq!(back.position, pose.position);
        assert_eq!(back.stamp_ns, pose.stamp_ns);
        assert_eq!(back.frame_id, pose.frame_id);
        for (a, b) in back.orientation.iter().zip(&pose.orientation) {
            assert!((a - b).abs() < 1e-15);
        }
        let t = transform("x", 1, 2, [4.0, 5.0, 6.0], [0.5, 0.5, 0.5, 0.5]);
        assert_eq!(decode::<TransformStamped>(&encode(&t)).unwrap(), t);
        let empty = TfMessage::default();
        assert_eq!(decode::<TfMessage>(&encode(&empty)).unwrap(), empty);
        // Stamps past 2038 saturate rather than wrap.
        assert_eq!(time_of_ns(u64::MAX).sec, i32::MAX);
    }

    #[test]
    fn truncation_at_every_offset_is_an_error() {
        for bytes in [pose_stamped_bytes(), tf_message_bytes()] {
            for cut in 0..bytes.len() {
                let short = &bytes[..cut];
                for ty in Ros2Type::ALL {
                    assert!(
                        decode_pose(ty, short, Some("tool")).is_err(),
                        "{ty} accepted {cut} of {} bytes",
                        bytes.len()
                    );
                }
            }
        }
    }

    #[test]
    fn a_huge_claimed_count_is_refused_without_allocating_it() {
        // 2^31 transforms claimed in 40 bytes. Believed, the claim would be 2^31 x 160 B = 343
        // GB, which no allocator grants: an eager preallocation would abort this test.
        let mut b = vec![0x00, 0x01, 0x00, 0x00];
        b.extend_from_slice(&(1u32 << 31).to_le_bytes());
        b.extend_from_slice(&[0x01; 32]);
        assert_eq!(b.len(), 40);
        let err = decode_pose(Ros2Type::TfMessage, &b, Some("tool")).unwrap_err();
        assert!(matches!(err, Ros2Error::Cdr { .. }), "{err}");
        // A string length of 2^32 - 1 likewise.
        let mut b = pose_stamped_bytes();
        b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            decode::<PoseStamped>(&b),
            Err(Ros2Error::Cdr { .. })
        ));
    }

    #[test]
    fn refusals() {
        let good = pose_stamped_bytes();
        let with = |offset: usize, bytes: &[u8]| {
            let mut b = good.clone();
            b[offset..offset + bytes.len()].copy_from_slice(bytes);
            decode_pose(Ros2Type::PoseStamped, &b, None)
        };
        // Encapsulations other than plain CDR: XCDR2 little endian, parameter list.
        assert_eq!(with(0, &[0x00, 0x07]), Err(Ros2Error::Representation(7)));
        assert_eq!(with(0, &[0x00, 0x03]), Err(Ros2Error::Representation(3)));
        assert_eq!(
            decode_pose(Ros2Type::PoseStamped, &good[..3], None),
            Err(Ros2Error::NoEncapsulation { got: 3 })
        );
        // Non-finite numbers.
        assert_eq!(
            with(4 + 32, &le(f64::NAN)),
            Err(Ros2Error::NonFinite { field: "position" })
        );
        assert_eq!(
            with(4 + 72, &le(f64::INFINITY)),
            Err(Ros2Error::NonFinite {
                field: "orientation"
            })
        );
        // Stamps.
        assert_eq!(
            with(4, &(-1i32).to_le_bytes()),
            Err(Ros2Error::NegativeStamp { sec: -1 })
        );
        assert_eq!(
            with(8, &1_000_000_000u32.to_le_bytes()),
            Err(Ros2Error::Nanosec(1_000_000_000))
        );
        // A quaternion 2 % off unit norm is refused; 0.5 % off is normalised.
        assert!(matches!(
            with(4 + 72, &le(0.8 * 1.02 + 0.0072)),
            Err(Ros2Error::Quaternion { .. })
        ));
        let q = with(4 + 64, &le(0.6 * 1.005)).unwrap().unwrap().orientation;
        assert!((q.iter().map(|v| v * v).sum::<f64>() - 1.0).abs() < 1e-12);
        // Too large, and trailing bytes beyond padding.
        let mut big = good.clone();
        big.resize(MAX_PAYLOAD + 1, 0);
        assert_eq!(
            decode_pose(Ros2Type::PoseStamped, &big, None),
            Err(Ros2Error::TooLarge {
                got: MAX_PAYLOAD + 1
            })
        );
        let mut padded = good.clone();
        padded.extend_from_slice(&[0; 3]);
        assert!(decode_pose(Ros2Type::PoseStamped, &padded, None).is_ok());
        padded.push(0);
        assert!(matches!(
            decode_pose(Ros2Type::PoseStamped, &padded, None),
            Err(Ros2Error::TrailingBytes { extra: 4, .. })
        ));
        // Bad UTF-8 in a string.
        assert!(matches!(with(12, &[0xff]), Err(Ros2Error::Cdr { .. })));
    }

    #[test]
    fn type_hashes_and_attachment_are_the_golden_file() {
        let golden: serde_json::Value = serde_json::from_str(GOLDEN).unwrap();
        for ty in Ros2Type::ALL {
            assert_eq!(golden["type_hashes"][ty.ros_name()], ty.type_hash(), "{ty}");
        }
        let a = &golden["rmw_attachment"];
        let gid: [u8; 16] = std::array::from_fn(|i| i as u8);
        assert_eq!(a["source_gid_hex"], hex(&gid));
        let bytes = rmw_attachment(
            a["sequence_number"].as_i64().unwrap(),
            a["source_timestamp_ns"].as_i64().unwrap(),
            gid,
        );
        assert_eq!(a["hex"], hex(&bytes));
    }

    #[test]
    fn type_names() {
        for ty in Ros2Type::ALL {
            assert_eq!(Ros2Type::from_dds_name(ty.dds_name()), Some(ty));
            assert_eq!(Ros2Type::from_ros_name(ty.ros_name()), Some(ty));
            assert!(is_type_hash(ty.type_hash()));
        }
        assert_eq!(
            Ros2Type::from_dds_name("std_msgs::msg::dds_::String_"),
            None
        );
        assert_eq!(Ros2Type::TfMessage.to_string(), "tf2_msgs/msg/TFMessage");
    }

    #[test]
    fn message_definitions_define_every_type_they_use() {
        const BUILTIN: [&str; 4] = ["int32", "uint32", "float64", "string"];
        for ty in Ros2Type::ALL {
            let def = ty.message_definition();
            let blocks: Vec<&str> = def
                .split("================================================================================\n")
                .collect();
            let (package, _) = ty.ros_name().split_once('/').unwrap();
            let mut defined: Vec<String> = vec![ty.ros_name().replace("/msg/", "/")];
            let mut used: Vec<String> = Vec::new();
            for (i, block) in blocks.iter().enumerate() {
                let mut lines = block.lines();
                let pkg = if i == 0 {
                    package.to_string()
                } else {
                    let name = lines.next().unwrap().strip_prefix("MSG: ").unwrap();
                    defined.push(name.to_string());
                    name.split_once('/').unwrap().0.to_string()
                };
                for line in lines {
                    let field_type = line.split(' ').next().unwrap().trim_end_matches("[]");
                    if BUILTIN.contains(&field_type) {
                        continue;
                    }
                    used.push(if field_type.contains('/') {
                        field_type.to_string()
                    } else {
                        format!("{pkg}/{field_type}")
                    });
                }
            }
            for u in &used {
                assert!(defined.contains(u), "{ty}: {u} is used but not defined");
            }
            assert_eq!(
                defined.len(),
                used.iter().collect::<std::collections::BTreeSet<_>>().len() + 1,
                "{ty}"
            );
        }
        assert!(Ros2Type::PoseStamped
            .message_definition()
            .starts_with("std_msgs/Header header\nPose pose\n====="));
    }

    #[test]
    fn keys() {
        assert_eq!(
            topic_key(0, "/hand", Ros2Type::PoseStamped).unwrap(),
            "0/hand/geometry_msgs::msg::dds_::PoseStamped_/*"
        );
        assert_eq!(
            topic_key_any_type(7, "/robot1/hand_pose").unwrap(),
            "7/robot1/hand_pose/*/*"
        );
        assert_eq!(
            data_key(0, "/tf", Ros2Type::TfMessage).unwrap(),
            "0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
        );
        for bad in [
            "", "/", "hand", "/hand/", "//hand", "/a//b", "/ha*nd", "/**", "/h$", "/h#c", "/h?",
            "/ha nd", "/1hand", "/a/2b", "/~/x", "/é",
        ] {
            assert!(
                matches!(topic_key_any_type(0, bad), Err(Ros2Error::TopicName { .. })),
                "{bad:?} was accepted"
            );
        }
        let long = format!("/{}", "a".repeat(MAX_TOPIC_LEN));
        assert!(topic_key(0, &long, Ros2Type::PoseStamped).is_err());
    }

    #[test]
    fn parse_keys() {
        let key = data_key(0, "/robot1/hand_pose", Ros2Type::PoseStamped).unwrap();
        assert_eq!(
            parse_key(&key),
            Some(Ros2Key {
                domain: 0,
                topic: "/robot1/hand_pose".into(),
                ty: Some(Ros2Type::PoseStamped),
                type_name: "geometry_msgs::msg::dds_::PoseStamped_".into(),
            })
        );
        let chatter = parse_key(
            "42/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        )
        .unwrap();
        assert_eq!(
            (chatter.domain, chatter.topic.as_str(), chatter.ty),
            (42, "/chatter", None)
        );
        let humble =
            parse_key("0/tf/tf2_msgs::msg::dds_::TFMessage_/TypeHashNotSupported").unwrap();
        assert_eq!(humble.ty, Some(Ros2Type::TfMessage));
        let hash = Ros2Type::PoseStamped.type_hash();
        let ty = Ros2Type::PoseStamped.dds_name();
        for bad in [
            format!("0/hand/{ty}"),
            format!("0/{ty}/{hash}"),
            format!("x/hand/{ty}/{hash}"),
            format!("-1/hand/{ty}/{hash}"),
            format!("+1/hand/{ty}/{hash}"),
            format!("4294967296/hand/{ty}/{hash}"),
            format!("0/hand/{ty}/*"),
            format!("0/hand/*/{hash}"),
            format!("0/*/{ty}/{hash}"),
            format!("0//hand/{ty}/{hash}"),
            format!("0/hand/{ty}/RIHS01_00"),
            format!("0/hand/{ty}/{}", hash.to_uppercase()),
            format!("0/hand/geometry_msgs::srv::dds_::PoseStamped_/{hash}"),
            format!("0/hand/geometry_msgs::msg::dds_::PoseStamped/{hash}"),
            format!("@ros2_lv/0/hand/{ty}/{hash}"),
        ] {
            assert_eq!(parse_key(&bad), None, "{bad}");
        }
    }

    #[test]
    fn attachments() {
        let gid: [u8; 16] = std::array::from_fn(|i| i as u8);
        let bytes = rmw_attachment(5, -2, gid);
        // zenoh-ext's serializer of (i64 5, i64 -2, [u8; 16]) as zenoh-cpp writes a std::array,
        // from eclipse-zenoh 1.10.2's `zenoh.ext.z_serialize` in Python.
        assert_eq!(
            hex(&bytes),
            "0500000000000000feffffffffffffff10000102030405060708090a0b0c0d0e0f"
        );
        let parsed = parse_rmw_attachment(&bytes).unwrap();
        assert_eq!(
            parsed,
            RmwAttachment {
                sequence_number: 5,
                source_timestamp_ns: -2,
                source_gid: gid
            }
        );
        let mut longer = bytes.clone();
        longer.extend_from_slice(b"later");
        assert_eq!(parse_rmw_attachment(&longer), Ok(parsed));
        for cut in 0..bytes.len() {
            assert!(
                matches!(
                    parse_rmw_attachment(&bytes[..cut]),
                    Err(Ros2Error::AttachmentTruncated { got, .. }) if got == cut
                ),
                "{cut}"
            );
        }
        let mut wrong = bytes.clone();
        wrong[16] = 24; // Humble's RMW_GID_STORAGE_SIZE
        assert_eq!(
            parse_rmw_attachment(&wrong),
            Err(Ros2Error::AttachmentGid(24))
        );
        // A GID length as a runaway LEB128 number.
        let mut runaway = bytes[..16].to_vec();
        runaway.extend_from_slice(&[0xff; 11]);
        assert_eq!(
            parse_rmw_attachment(&runaway),
            Err(Ros2Error::AttachmentVarint)
        );
        // A non-minimal LEB128 16 is still 16.
        let mut wide = bytes[..16].to_vec();
        wide.extend_from_slice(&[0x90, 0x00]);
        wide.extend_from_slice(&gid);
        assert_eq!(parse_rmw_attachment(&wide).unwrap().source_gid, gid);
    }
}
