//! The shared-memory contract between the reproducer and a co-located joint-control process
//! (iceoryx2, feature `shm`). Fixed-size `#[repr(C)]` types, the same layout as
//! `proto/include/skillspring_shm.h`, so a C or C++ controller can take the place of
//! `skillspring-joint-sim` through iceoryx2's C/C++ bindings.
//!
//! Per robot id: the joint side publishes `RobotState` on `skillspring/<robot>/state` every
//! period and notifies `skillspring/<robot>/state-ready`; the reproducer answers with a
//! `Command` on `skillspring/<robot>/command` that echoes the state's sequence number.
//! Positions are 3-D; a 2-D skill uses the first two components.

use iceoryx2::prelude::ZeroCopySend;

/// Effectors (hands) per robot in the fixed-size messages.
pub const MAX_EFFECTORS: usize = 2;

/// `RobotState::flags`: the joint side is holding (no fresh command within its watchdog).
pub const STATE_HOLDING: u32 = 1;
/// `Command::flags`: a skill is running and the command should be applied.
pub const COMMAND_ACTIVE: u32 = 1;
/// `Command::flags`: at least one candidate frame is older than the configured age.
pub const COMMAND_STALE_FRAME: u32 = 2;

/// One effector's measured state.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::EffectorState")]
pub struct EffectorState {
    /// Position (m), world frame.
    pub position: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// Linear velocity (m/s).
    pub velocity: [f64; 3],
}

/// The robot state, published by the joint side once per period.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::RobotState")]
pub struct RobotState {
    /// Increases by one every period.
    pub seq: u64,
    /// CLOCK_MONOTONIC time of the measurement (ns).
    pub timestamp_ns: u64,
    pub effector_count: u32,
    /// `STATE_*` bits.
    pub flags: u32,
    pub effectors: [EffectorState; MAX_EFFECTORS],
}

/// One effector's command (eq. 1 and what produced it).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::EffectorCommand")]
pub struct EffectorCommand {
    /// Desired acceleration `K^P (y - x) - K^V dx` (m/s^2).
    pub acceleration: [f64; 3],
    /// The attractor y_hat.
    pub attractor: [f64; 3],
    /// K^P and K^V, row-major 3 x 3.
    pub stiffness: [f64; 9],
    pub damping: [f64; 9],
}

/// The reproducer's answer to one state.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::Command")]
pub struct Command {
    /// Increases by one per command sent.
    pub seq: u64,
    /// `RobotState::seq` of the state this answers (latency is measured with it).
    pub state_seq: u64,
    /// `RobotState::timestamp_ns` of that state.
    pub state_timestamp_ns: u64,
    /// CLOCK_MONOTONIC time the command was sent (ns).
    pub sent_ns: u64,
    pub effector_count: u32,
    /// `COMMAND_*` bits.
    pub flags: u32,
    pub effectors: [EffectorCommand; MAX_EFFECTORS],
}

/// iceoryx2 service names of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmServices {
    pub state: String,
    pub state_ready: String,
    pub command: String,
}

impl ShmServices {
    pub fn for_robot(robot: &str) -> Self {
        ShmServices {
            state: format!("skillspring/{robot}/state"),
            state_ready: format!("skillspring/{robot}/state-ready"),
            command: format!("skillspring/{robot}/command"),
        }
    }
}

/// CLOCK_MONOTONIC in nanoseconds, the clock of every timestamp above.
pub fn monotonic_ns() -> u64 {
    // std's Instant is CLOCK_MONOTONIC on Linux but opaque; read the clock itself so that
    // another process (or a C controller) shares the same time base.
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { clock_gettime(CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

const CLOCK_MONOTONIC: i32 = 1;

extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}
