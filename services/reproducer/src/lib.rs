//! skillspring-reproducer: what runs on the robot. The model and the frames arrive over zenoh
//! (`main.rs`, `prepare`), are handed to the real-time thread lock-free (`handover`), and the
//! thread (`rt`) turns every robot state from the joint-control process into a command
//! (`core`) over iceoryx2 shared memory. What arrives from the network passes `guard` first:
//! size limits, caught panics, counted drops; a model must match the binding (`accept`).

pub mod accept;
pub mod core;
pub mod guard;
pub mod handover;
pub mod prepare;
pub mod rt;
