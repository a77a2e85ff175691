//! The shared-memory contract between the reproducer and a co-located joint-control process
//! (iceoryx2, feature `shm`). Fixed-size `#[repr(C)]` types, the same layout as
//! `proto/include/skillspring_shm.h`, so a C or C++ controller can take the place of
//! `skillspring-joint-sim` through iceoryx2's C/C++ bindings.
//!
//! Per robot id: the joint side publishes `RobotState` on `skillspring/<robot>/state` every
//! period and notifies `skillspring/<robot>/state-ready`; the reproducer answers with a
//! `Command`, written to the blackboard `skillspring/<robot>/command` (key 0, see
//! [`command_board`]), that echoes the state's sequence number.
//! Positions are 3-D; a 2-D skill uses the first two components.

use iceoryx2::prelude::ZeroCopySend;

/// Effectors (hands) per robot in the fixed-size messages.
pub const MAX_EFFECTORS: usize = 2;

/// `RobotState::flags`: the joint side is holding: no fresh command within its watchdog, or
/// the fresh command says `COMMAND_HOLD`.
pub const STATE_HOLDING: u32 = 1;
/// `RobotState::flags`: in the period before this state the command broke one of the joint
/// side's limits (maximum acceleration or velocity, the workspace box) and was clamped to them;
/// cleared by the first period the command is applied unclamped.
pub const STATE_LIMITED: u32 = 2;
/// `Command::flags`: a skill is running and the command should be applied.
pub const COMMAND_ACTIVE: u32 = 1;
/// `Command::flags`: at least one candidate frame is older than the configured age.
pub const COMMAND_STALE_FRAME: u32 = 2;
/// `Command::flags`: hold (decelerate to rest) whatever else the command says, exactly as the
/// joint side's watchdog does, and publish `STATE_HOLDING`; the reproducer sends it when it
/// cannot compute a command (a failed tick), so that holding is a command, not silence.
pub const COMMAND_HOLD: u32 = 4;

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
    /// Effectors driven, `1..=RobotState::effector_count`: the joint side holds (decelerates
    /// to rest) the effectors beyond them.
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

/// Command entries of the blackboard (keys `0..COMMAND_SLOTS`). A writer takes the first free
/// one; readers take the newest command of all (greatest `sent_ns`). Several slots because
/// iceoryx2 0.10 keeps an entry's writer claim after its process is SIGKILLed: a restarted
/// reproducer moves on to the next slot. After that many crashes without the joint side
/// restarting, restart it (the blackboard is then created anew).
pub const COMMAND_SLOTS: u64 = 16;
/// The first command slot.
pub const COMMAND_KEY: u64 = 0;

/// The robot's command blackboard (one `Command` entry, latest value wins): opened if it
/// exists, else created; either side may come first, and a restarted side finds it again.
/// Commands travel on a blackboard rather than publish-subscribe because iceoryx2 0.10's
/// publisher allocates a small shared-state object per loaned sample, which the real-time loop
/// must not do; a blackboard update is a lock-free copy into shared memory.
pub fn command_board(
    node: &iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
    robot: &str,
) -> Result<
    iceoryx2::service::port_factory::blackboard::PortFactory<iceoryx2::service::ipc::Service, u64>,
    String,
> {
    use iceoryx2::prelude::ServiceName;
    let name = ServiceName::new(&ShmServices::for_robot(robot).command)
        .map_err(|e| format!("service name: {e:?}"))?;
    let mut last = String::new();
    for _ in 0..50 {
        let opened = match node
            .service_builder(&name)
            .blackboard_opener::<u64>()
            .open()
        {
            Ok(board) => return Ok(board),
            Err(e) => e,
        };
        let mut creator = node.service_builder(&name).blackboard_creator::<u64>();
        for key in 0..COMMAND_SLOTS {
            creator = creator.add::<Command>(key, Command::default());
        }
        match creator.create() {
            Ok(board) => return Ok(board),
            Err(created) => last = format!("open: {opened:?}, create: {created:?}"),
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    Err(format!(
        "cannot open or create the command blackboard {}: {last}",
        ShmServices::for_robot(robot).command
    ))
}

type Ipc = iceoryx2::service::ipc::Service;

/// The writer's command entry: the first slot no other (live or killed) writer holds.
pub fn acquire_command_entry(
    writer: &iceoryx2::port::writer::Writer<Ipc, u64>,
) -> Result<iceoryx2::port::writer::EntryHandleMut<Ipc, u64, Command>, String> {
    let mut last = String::new();
    for key in 0..COMMAND_SLOTS {
        match writer.entry::<Command>(&key) {
            Ok(entry) => return Ok(entry),
            Err(e) => last = format!("{e:?}"),
        }
    }
    Err(format!("every one of the {COMMAND_SLOTS} command slots is held (last: {last}): restart the joint-control process"))
}

/// Every command entry of the blackboard, for a reader.
pub fn command_entries(
    reader: &iceoryx2::port::reader::Reader<Ipc, u64>,
) -> Result<Vec<iceoryx2::port::reader::EntryHandle<Ipc, u64, Command>>, String> {
    (0..COMMAND_SLOTS)
        .map(|key| {
            reader
                .entry::<Command>(&key)
                .map_err(|e| format!("command entry {key}: {e:?}"))
        })
        .collect()
}

/// The newest command of all entries (greatest `sent_ns`); allocation-free.
pub fn newest_command(
    entries: &[iceoryx2::port::reader::EntryHandle<Ipc, u64, Command>],
) -> Command {
    let mut newest = Command::default();
    for e in entries {
        let c = *e.get();
        if c.sent_ns > newest.sent_ns {
            newest = c;
        }
    }
    newest
}

/// Removes what dead nodes (processes killed without cleanup) left in shared memory, so that a
/// restarted process can take its ports again. Returns how many dead nodes were cleaned.
pub fn remove_dead_nodes(config: &iceoryx2::config::Config) -> usize {
    use iceoryx2::prelude::{CallbackProgression, Node, NodeState};
    let mut cleaned = 0;
    let _ = Node::<iceoryx2::service::ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    });
    cleaned
}
