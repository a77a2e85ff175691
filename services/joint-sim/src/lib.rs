//! skillspring-joint-sim: the reference joint-control process, as a library so that its loop
//! can be tested in-process (allocation counting), its parts read on their own, and its
//! process run around another plant (`skillspring-mujoco`). `config` (flags -> [`Settings`],
//! checked once) -> [`run`] (`service`: the threads, every one joined, a [`Report`] or a
//! [`RunError`]) -> `ports` (iceoryx2) and `push_query` (zenoh, its queries checked by
//! `guard`) -> `control` (the loop, with `clock`, `limits`, `plant`, `push`, `wrist`, `spin`
//! (the wrists' rotational masses), their `script`s) -> `stats`; the loop's `pose` snapshot
//! -> `pose_publisher` (zenoh). The binary only parses flags, starts logging and calls [`run`]
//! on point masses.

pub mod clock;
pub mod config;
pub mod control;
pub mod guard;
pub mod limits;
pub mod monitor;
pub mod plant;
pub mod ports;
pub mod pose;
pub mod pose_publisher;
pub mod push;
pub mod push_query;
pub mod script;
pub mod service;
pub mod spin;
pub mod stats;
pub mod wrist;

pub use crate::config::{Args, ConfigError, Settings};
pub use crate::service::{init_logging, run, Report, RunError};
