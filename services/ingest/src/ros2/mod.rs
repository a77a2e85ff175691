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
//!
//! The code: [`types`] (the messages, their names, hashes and definitions), [`keys`] (rmw_zenoh
//! key expressions), [`attachment`] (rmw_zenoh's attachment) and [`codec`] (CDR, and the poses
//! in it).

mod attachment;
mod codec;
mod keys;
mod types;

pub use attachment::*;
pub use codec::*;
pub use keys::*;
pub use types::*;

use skillspring_proto::quat::QUATERNION_TOLERANCE;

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

#[cfg(test)]
mod tests;
