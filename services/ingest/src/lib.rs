//! skillspring-ingest: recording in one home. Where a pose comes from ([`sources`]: named
//! streams, ROS 2 topics, a robot's effectors, fixed poses) and how each is read ([`ros2`]:
//! rmw_zenoh keys, CDR, attachments); the [`Recorder`] that subscribes to them and makes one
//! demo (`record`, with `record::resample` and the smoothing); MCAP logs of what arrived
//! ([`mcap_log`]) and their [`replay`]. `skill record` and `skill replay` are its front ends;
//! the reproducer reads its frames through [`sources::PoseSource`]. The contract (files, wire,
//! keys) stays in `skillspring-proto`, the quaternion maths in `skillspring_proto::quat`.

pub mod mcap_log;
pub mod record;
pub mod replay;
pub mod ros2;
pub mod sources;

pub use record::{RecordConfig, RecordError, Recorder, Recording, Roles, Sampling};
