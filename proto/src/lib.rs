//! skillspring-proto: the types every part of skillspring shares.
//!
//! `files` holds the JSON forms of `../shared/docs/FORMATS.md` (demonstrations, frames, models,
//! reproductions, training settings). They are plain data with serde: validation and the maths
//! live in `skillspring-model`, which converts these into nalgebra types. `keys` names every zenoh
//! key expression; `wire` holds the messages and their codec (see `WIRE.md`), decoded by `decoder`, which
//! checks every length a sender claims against the bytes it sent; `lifecycle` holds the
//! reproducer's states and the one function that decides them; `sources` where a pose comes
//! from (named streams, ROS 2 topics, a robot's effectors, fixed poses).

pub mod clock;
#[cfg(feature = "zenoh")]
pub mod control;
mod decoder;
pub mod files;
pub mod keys;
pub mod lifecycle;
#[cfg(feature = "zenoh")]
pub mod link;
pub mod ros2;
pub mod seqlock;
#[cfg(feature = "shm")]
pub mod shm;
pub mod sources;
pub mod wire;

/// Effectors (hands) per robot: the shared-memory messages' fixed size (`shm`), and the bound of
/// a `robot:ROBOT/N` pose source (`sources`).
pub const MAX_EFFECTORS: usize = 2;

pub use files::*;
