//! skillspring-proto: the types every part of skillspring shares.
//!
//! `files` holds the JSON forms of `docs/formats.md` (demonstrations, frames, models,
//! reproductions, training settings). They are plain data with serde: validation and the maths
//! live in `skillspring-model`, which converts these into nalgebra types. `keys` names every zenoh
//! key expression; `wire` holds the messages and their codec (see `WIRE.md`), decoded by `decoder`, which
//! checks every length a sender claims against the bytes it sent; `lifecycle` holds the
//! reproducer's states and the one function that decides them; `quat` the quaternion and
//! rotation maths every side of a pose shares. Where a pose comes from (named streams, ROS 2
//! topics and their CDR, a robot's effectors) is recording's: `skillspring-ingest`.

pub mod clock;
#[cfg(feature = "zenoh")]
pub mod control;
mod decoder;
pub mod files;
pub mod keys;
pub mod lifecycle;
#[cfg(feature = "zenoh")]
pub mod link;
pub mod quat;
pub mod seqlock;
#[cfg(feature = "shm")]
pub mod shm;
pub mod wire;

/// Effectors (hands) per robot: the shared-memory messages' fixed size (`shm`), and the bound of
/// a `robot:ROBOT/N` pose source (`skillspring_ingest::sources`).
pub const MAX_EFFECTORS: usize = 2;

pub use files::*;
