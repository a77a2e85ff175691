//! skillspring-joint-sim: the reference joint-control process, as a library so that its loop
//! can be tested in-process (allocation counting) and its parts read on their own. The binary
//! (`main.rs`) wires them: `config` (flags -> checked settings) -> `ports` (iceoryx2) and
//! `push_query` (zenoh, its queries checked by `guard`) -> `control` (the loop, with `clock`,
//! `limits`, `plant`, `push`, `wrist`, their `script`s) -> `stats`; the loop's `pose` snapshot -> `pose_publisher`
//! (zenoh).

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
pub mod stats;
pub mod wrist;
