//! skillspring-model: DS-GMR with a task-parameterized Gaussian mixture (Calinon et al.,
//! "Statistical dynamical systems for skills acquisition in humanoids", Humanoids 2012).
//!
//! Pure functions on nalgebra types, no I/O and no async. Equations are cited by their
//! number in the paper; `docs/method.md` fills in what the paper leaves to its
//! references. The path from data to motion:
//!
//! 1. [`demos`]: check a demos file, derive missing derivatives, attractor samples ([`attractor`],
//!    eq. 1) projected into every frame ([`frame`]).
//! 2. [`em`]: TP-GMM EM (eq. 4) from a time-based or k-means++ start; [`train`] ties it together
//!    into a [`model::TrainedModel`]; [`select`] scores K by BIC.
//! 3. [`product`] (eq. 3), [`gmr`] (eq. 2), [`stiffness`] and [`ds`] (eq. 1) make the
//!    [`realtime::Reproducer`], the allocation-free real-time form; [`offline`] runs it
//!    offline along a time grid.

#[macro_use]
mod simd;

pub mod attractor;
pub mod bimanual;
pub mod demos;
pub mod ds;
pub mod em;
pub mod frame;
pub mod gmm;
pub mod gmr;
pub mod input;
pub mod linalg;
pub mod model;
pub mod offline;
pub mod orientation;
pub mod product;
pub mod realtime;
pub mod rng;
pub mod select;
pub mod settings;
pub mod smooth;
pub mod stiffness;
pub mod synthetic;
pub mod train;

pub use model::TrainedModel;
pub use realtime::{Command, Reproducer, ReproducerOptions};
