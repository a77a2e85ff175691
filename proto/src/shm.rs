//! The shared-memory contract between the reproducer and a co-located joint-control process
//! (iceoryx2, feature `shm`). Fixed-size `#[repr(C)]` types, the same layout as
//! `proto/include/skillspring_shm.h`, so a C or C++ controller can take the place of
//! `skillspring-joint-sim` through iceoryx2's C/C++ bindings.
//!
//! Per robot id: the joint side publishes `RobotState` on `skillspring/<robot>/state` every
//! period and notifies `skillspring/<robot>/state-ready`; the reproducer of effector n answers
//! with a `Command`, written to that effector's blackboard (`skillspring/<robot>/command` for
//! effector 0, `skillspring/<robot>/command/<n>` for the others; key 0, see [`command_board`]),
//! that echoes the state's sequence number. One board per effector because a blackboard has a
//! single writer: two arms are two reproducers, each answering the same states.
//! Positions are 3-D; a 2-D skill uses the first two components. Orientations are quaternions
//! `[x, y, z, w]` (`crate::quat`), angular velocities and accelerations world-frame vectors; a
//! command carries an orientation only with [`COMMAND_ORIENTATION`]. The layout has a version
//! ([`SHM_LAYOUT`]): processes of different layouts refuse each other at attach.

use iceoryx2::prelude::ZeroCopySend;

/// Effectors (hands) per robot in the fixed-size messages (defined at the crate's root, so that
/// pose sources without shared memory know it too).
pub use crate::MAX_EFFECTORS;

/// `RobotState::flags`: the joint side is holding an effector: no fresh command on its board
/// within the watchdog, or the fresh command says `COMMAND_HOLD`; [`state_held`] says which.
pub const STATE_HOLDING: u32 = 1;
/// `RobotState::flags`: in the period before this state the command broke one of the joint
/// side's limits (maximum acceleration or velocity, the workspace box; on an arm also a joint's
/// torque, torque rate, position or velocity limit) and was clamped to them; cleared by the
/// first period the command is applied unclamped.
pub const STATE_LIMITED: u32 = 2;
/// `Command::flags`: a skill is running and the command should be applied.
pub const COMMAND_ACTIVE: u32 = 1;
/// `Command::flags`: at least one candidate frame is older than the configured age.
pub const COMMAND_STALE_FRAME: u32 = 2;
/// `Command::flags`: hold (decelerate to rest) whatever else the command says, exactly as the
/// joint side's watchdog does, and publish `STATE_HOLDING`; the reproducer sends it in every
/// lifecycle state but `Running` and `Done` (`crate::lifecycle`) and when it cannot compute a
/// command (a failed tick), so that holding is a command, not silence.
pub const COMMAND_HOLD: u32 = 4;

/// The `RobotState::flags` bit that says effector `effector` is held (bits 8 and up; with
/// `STATE_HOLDING` set whenever one of them is).
pub const fn state_held(effector: usize) -> u32 {
    1 << (8 + effector)
}

/// The shared-memory layout of this build, in the `layout` field of every `RobotState` and
/// `Command` and in their iceoryx2 type names (`skillspring::RobotState/2`,
/// `skillspring::Command/2`; layout 1, the one before orientation, had no field and the plain
/// names). Processes of different layouts cannot share a service (iceoryx2 compares the types);
/// [`state_service`] says which layout each side has.
pub const SHM_LAYOUT: u32 = 2;

/// The `layout` field: a `u32`, [`SHM_LAYOUT`] by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::Layout")]
pub struct Layout(pub u32);

impl Default for Layout {
    fn default() -> Self {
        Layout(SHM_LAYOUT)
    }
}

/// `Command::flags`: `effectors[n]` carries an orientation command: its orientation attractor,
/// rotational stiffness and damping are set and its `angular_acceleration` is to be applied.
/// Without it the command says nothing about the orientation (its orientation fields are not
/// read) and the joint side keeps the hand's orientation its own way (joint-sim's `--wrist`
/// script; an arm holds its hand's orientation).
pub const COMMAND_ORIENTATION: u32 = 8;

/// One effector's measured state.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::EffectorState")]
pub struct EffectorState {
    /// Position (m), world frame.
    pub position: [f64; 3],
    /// Orientation quaternion `[x, y, z, w]`, world frame.
    pub orientation: [f64; 4],
    /// Linear velocity (m/s).
    pub velocity: [f64; 3],
    /// Angular velocity ω (rad/s), world frame.
    pub angular_velocity: [f64; 3],
}

/// The robot state, published by the joint side once per period.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::RobotState/2")]
pub struct RobotState {
    /// [`SHM_LAYOUT`] (`Default` sets it: `RobotState::default()` and `Command::default()`
    /// are all zero but this).
    pub layout: Layout,
    pub effector_count: u32,
    /// `STATE_*` bits.
    pub flags: u32,
    /// Zero (keeps what follows 8-byte aligned, no padding).
    pub reserved: u32,
    /// Increases by one per state published. A deadline the joint side wakes too late for
    /// publishes no state (joint-sim holds it), so `seq` counts states, not periods.
    pub seq: u64,
    /// CLOCK_MONOTONIC time of the measurement (ns).
    pub timestamp_ns: u64,
    pub effectors: [EffectorState; MAX_EFFECTORS],
}

/// One effector's command (eq. 1 and what produced it; the orientation spring, docs/method.md
/// item 12).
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
    /// Desired angular acceleration `K_o^P 2 Log(q_hat q^-1) - K_o^V w` (rad/s^2, world
    /// frame), an acceleration as the position's is. Read only with `COMMAND_ORIENTATION`.
    pub angular_acceleration: [f64; 3],
    /// The orientation attractor q_hat `[x, y, z, w]`, world frame.
    pub orientation_attractor: [f64; 4],
    /// K_o^P and K_o^V, row-major 3 x 3 (world frame).
    pub orientation_stiffness: [f64; 9],
    pub orientation_damping: [f64; 9],
}

/// The reproducer's answer to one state.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("skillspring::Command/2")]
pub struct Command {
    /// [`SHM_LAYOUT`] (`Default` sets it: `RobotState::default()` and `Command::default()`
    /// are all zero but this).
    pub layout: Layout,
    /// `RobotState::effector_count` of the state answered; a command on effector n's board
    /// drives only `effectors[n]` (n below this count), the other entries are not read.
    pub effector_count: u32,
    /// `COMMAND_*` bits.
    pub flags: u32,
    /// Zero (keeps what follows 8-byte aligned, no padding).
    pub reserved: u32,
    /// Increases by one per command sent.
    pub seq: u64,
    /// `RobotState::seq` of the state this answers (latency is measured with it).
    pub state_seq: u64,
    /// `RobotState::timestamp_ns` of that state.
    pub state_timestamp_ns: u64,
    /// CLOCK_MONOTONIC time the command was sent (ns).
    pub sent_ns: u64,
    pub effectors: [EffectorCommand; MAX_EFFECTORS],
}

/// iceoryx2 service names of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmServices {
    pub state: String,
    pub state_ready: String,
    /// The command board of each effector.
    pub command: [String; MAX_EFFECTORS],
}

impl ShmServices {
    pub fn for_robot(robot: &str) -> Self {
        ShmServices {
            state: format!("skillspring/{robot}/state"),
            state_ready: format!("skillspring/{robot}/state-ready"),
            // Effector 0 keeps the plain name: a one-arm controller reads one board.
            command: std::array::from_fn(|e| match e {
                0 => format!("skillspring/{robot}/command"),
                e => format!("skillspring/{robot}/command/{e}"),
            }),
        }
    }
}

/// The layout a payload type name says: `skillspring::<Type>/<n>` is layout n, the plain
/// `skillspring::<Type>` layout 1 (before the layouts had a version); `None` for a name of
/// another type.
pub fn layout_of_type_name(type_name: &str, ty: &str) -> Option<u32> {
    let rest = type_name.strip_prefix("skillspring::")?.strip_prefix(ty)?;
    match rest.strip_prefix('/') {
        None if rest.is_empty() => Some(1),
        Some(n) => n.parse().ok(),
        None => None,
    }
}

/// The robot's state service (publish-subscribe of [`RobotState`]), opened if it exists, else
/// created; either side may come first. Both sides open it before anything else, so it is
/// where processes of different layouts meet: a service of another layout is refused with a
/// message naming both layouts.
pub fn state_service(
    node: &iceoryx2::node::Node<Ipc>,
    robot: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, RobotState, ()>,
    String,
> {
    let service = ShmServices::for_robot(robot).state;
    open_layout::<RobotState>(node, &service, "RobotState", SHM_LAYOUT)
}

/// The publish-subscribe service `service` of payload `T` (`skillspring::<ty>` of layout
/// `layout`), opened or created; one of another layout is refused naming both.
fn open_layout<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &iceoryx2::node::Node<Ipc>,
    service: &str,
    ty: &str,
    layout: u32,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, String> {
    use iceoryx2::prelude::{MessagingPattern, ServiceName};
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeOpenError as Open, PublishSubscribeOpenOrCreateError as OpenOrCreate,
    };
    use iceoryx2::service::Service as _;
    let name = ServiceName::new(service).map_err(|e| format!("service name {service}: {e:?}"))?;
    let builder = node.service_builder(&name);
    let e = match builder.publish_subscribe::<T>().open_or_create() {
        Ok(opened) => return Ok(opened),
        Err(e) => e,
    };
    if e != OpenOrCreate::PublishSubscribeOpenError(Open::IncompatibleTypes) {
        return Err(format!("cannot open or create {service}: {e:?}"));
    }
    let ours = format!(
        "this process has layout {layout} ({} bytes)",
        std::mem::size_of::<T>()
    );
    let theirs = match Ipc::details(&name, node.config(), MessagingPattern::PublishSubscribe) {
        Ok(Some(details)) => {
            let payload = details
                .static_details
                .publish_subscribe()
                .message_type_details()
                .payload;
            let type_name = payload.type_name().to_string();
            match layout_of_type_name(&type_name, ty) {
                Some(n) => format!(
                    "shared-memory layout {n} ({type_name}, {} bytes)",
                    payload.size()
                ),
                None => format!(
                    "a payload of another type ({type_name}, {} bytes)",
                    payload.size()
                ),
            }
        }
        _ => "a payload of another type (not readable)".to_string(),
    };
    Err(format!(
        "{service} has {theirs}, {ours}: the joint side and the reproducer must be built with \
         the same shared-memory layout (proto/include/skillspring_shm.h)"
    ))
}

/// The clock of every timestamp above: CLOCK_MONOTONIC in nanoseconds ([`crate::clock`], which
/// needs no shared memory).
pub use crate::clock::monotonic_ns;

/// Command entries of the blackboard (keys `0..COMMAND_SLOTS`). A writer takes the first free
/// one; readers take the newest command of all (greatest `sent_ns`). Several slots because
/// iceoryx2 0.10 keeps an entry's writer claim after its process is SIGKILLed (removing the
/// dead node frees the writer port but not the claim): [`acquire_command_entry`] releases such
/// claims first, so a restarted reproducer writes slot 0 again, and only when that is not
/// possible does it move on to the next free slot.
pub const COMMAND_SLOTS: u64 = 16;
/// The first command slot.
pub const COMMAND_KEY: u64 = 0;

/// The command blackboard of the robot's effector `effector` (below `MAX_EFFECTORS`; newest
/// command of its entries wins): opened if it exists, else created; either side may come
/// first, and a restarted side finds it again.
/// Commands travel on a blackboard rather than publish-subscribe because iceoryx2 0.10's
/// publisher allocates a small shared-state object per loaned sample, which the real-time loop
/// must not do; a blackboard update is a lock-free copy into shared memory.
pub fn command_board(
    node: &iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
    robot: &str,
    effector: usize,
) -> Result<
    iceoryx2::service::port_factory::blackboard::PortFactory<iceoryx2::service::ipc::Service, u64>,
    String,
> {
    use iceoryx2::prelude::ServiceName;
    let service = ShmServices::for_robot(robot)
        .command
        .get(effector)
        .cloned()
        .ok_or_else(|| format!("a robot has effectors 0..{MAX_EFFECTORS}, not {effector}"))?;
    let name = ServiceName::new(&service).map_err(|e| format!("service name: {e:?}"))?;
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
        "cannot open or create the command blackboard {service}: {last}"
    ))
}

type Ipc = iceoryx2::service::ipc::Service;
type Board = iceoryx2::service::port_factory::blackboard::PortFactory<Ipc, u64>;
type Writer = iceoryx2::port::writer::Writer<Ipc, u64>;

/// The command blackboard's writer port. A blackboard has exactly one (iceoryx2 0.10); the
/// joint side's monitor takes it for a moment while it releases a dead writer's claims, and a
/// writer killed a moment ago holds it until its node is removed, so this retries for up to
/// `timeout`.
pub fn open_command_writer(board: &Board, timeout: std::time::Duration) -> Result<Writer, String> {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        match board.writer_builder().create() {
            Ok(writer) => return Ok(writer),
            Err(iceoryx2::port::writer::WriterCreateError::ExceedsMaxSupportedWriters)
                if std::time::Instant::now() < deadline =>
            {
                std::thread::sleep(std::time::Duration::from_millis(20))
            }
            Err(e) => {
                return Err(format!(
                    "cannot take the command blackboard's writer port: {e:?} (another reproducer \
                     writes the robot's commands, or a killed one's node is not removed yet)"
                ))
            }
        }
    }
}

/// The writer's command entry: slot 0 unless it cannot be had. Claims of writers that are
/// gone are released first ([`release_dead_claims`]), so a reproducer restarted after a
/// SIGKILL takes back slot 0; if that fails it takes the first slot no one claims.
/// `writer` must be the board's writer port with no entry claimed through it yet.
pub fn acquire_command_entry(
    board: &Board,
    writer: &Writer,
) -> Result<iceoryx2::port::writer::EntryHandleMut<Ipc, u64, Command>, String> {
    let release = release_dead_claims(board, writer);
    let mut last = String::new();
    for key in 0..COMMAND_SLOTS {
        match writer.entry::<Command>(&key) {
            Ok(entry) => return Ok(entry),
            Err(iceoryx2::port::writer::EntryHandleMutError::EntryDoesNotExist) => {
                return Err(not_this_layout(key))
            }
            Err(e) => last = format!("{e:?}"),
        }
    }
    let why = match release {
        Ok(_) => "a claim came back".to_string(),
        Err(e) => e,
    };
    Err(format!(
        "every one of the {COMMAND_SLOTS} command slots is claimed (last: {last}) and the dead \
         writers' claims cannot be released ({why}): stop the reproducer, then restart the \
         joint-control process, so that the command blackboard is created anew"
    ))
}

/// Entry `key` of a command board is not a [`Command`] of this layout: the board was created by
/// a process of another shared-memory layout.
fn not_this_layout(key: u64) -> String {
    format!(
        "command entry {key} is not a skillspring::Command/{SHM_LAYOUT} (layout {SHM_LAYOUT}, {} \
         bytes, this process's): the board was created by a process of another shared-memory \
         layout; build the joint side and the reproducer with the same one",
        std::mem::size_of::<Command>()
    )
}

/// The head of every blackboard entry in iceoryx2 0.10: `UnrestrictedAtomicMgmt`
/// (iceoryx2-bb-lock-free, `#[repr(C)]`), followed by the value's two cells.
#[repr(C)]
struct EntryMgmt {
    /// The cell written next (`% 2`); the one before it is the value readers get.
    write_cell: std::sync::atomic::AtomicU64,
    /// false while a writer (an `EntryHandleMut`) claims the entry.
    has_producer: std::sync::atomic::AtomicBool,
}

/// Where an entry's cells start, and one cell's size (`UnrestrictedAtomic<Command>`).
const CELLS_OFFSET: usize = {
    let align = if std::mem::align_of::<Command>() > std::mem::align_of::<EntryMgmt>() {
        std::mem::align_of::<Command>()
    } else {
        std::mem::align_of::<EntryMgmt>()
    };
    std::mem::size_of::<EntryMgmt>().div_ceil(align) * align
};
const CELL: usize = std::mem::size_of::<Command>();
const _: () = assert!(CELLS_OFFSET == 16 && CELL % std::mem::align_of::<Command>() == 0);

fn bytes(c: &Command) -> &[u8] {
    // SAFETY: `Command` is plain `repr(C)` data without padding (832 bytes, see the header).
    unsafe { std::slice::from_raw_parts((c as *const Command).cast::<u8>(), CELL) }
}

/// Releases the entry claims that writers killed without cleanup left on the command board,
/// so that their slots can be claimed again. Returns how many were released.
///
/// iceoryx2 0.10 keeps a blackboard entry's producer claim in shared memory, and neither
/// removing a dead node (`Node::list` + `try_remove_stale_resources`, which deregisters its
/// writer port) nor any other call of its API gives it back. But a blackboard has a single
/// writer port, so whoever holds that port (`writer`, no entry of it claimed) knows that every
/// claimed entry belongs to a writer that is gone. Such claims are released by writing the
/// claim flag in the entry's header, found from a free entry's own address (two loans a write
/// apart give its two cells), the entries' offsets (their event ids) and iceoryx2's entry
/// layout; before any claim is released the layout is checked against what iceoryx2 itself
/// says (the free entry's write cell and claim, and each dead entry's value as a reader sees
/// it), and any mismatch is an error that releases nothing (the free entry, used to find the
/// memory, gets `Command::default()`). Not for the real-time loop (it allocates).
pub fn release_dead_claims(board: &Board, writer: &Writer) -> Result<u64, String> {
    use iceoryx2::port::writer::EntryHandleMutError;
    use iceoryx2::service::port_factory::PortFactory as _;
    use std::sync::atomic::Ordering;
    if board.dynamic_config().number_of_writers() != 1 {
        return Err("another writer port is attached".into());
    }
    let mut claimed = Vec::new();
    let mut probe = None;
    for key in 0..COMMAND_SLOTS {
        match writer.entry::<Command>(&key) {
            // A free entry: the first one is kept to find the memory, the others go back.
            Ok(entry) => {
                if probe.is_none() {
                    probe = Some(entry);
                }
            }
            Err(EntryHandleMutError::HandleAlreadyExists) => claimed.push(key),
            Err(e) => return Err(format!("command entry {key}: {e:?}")),
        }
    }
    if claimed.is_empty() {
        return Ok(0);
    }
    let Some(probe) = probe else {
        return Err(format!(
            "all {COMMAND_SLOTS} entries are claimed: none is free to find their memory from"
        ));
    };
    let entries = Entries::locate(board, probe)?;
    // Every header is checked before any claim is released.
    let headers = claimed
        .iter()
        .map(|&key| entries.header(key))
        .collect::<Result<Vec<_>, _>>()?;
    let mut released = 0;
    for header in headers {
        if header.has_producer.load(Ordering::Acquire) {
            continue; // released meanwhile
        }
        // The store `UnrestrictedAtomicMgmt::__internal_release_producer` does.
        header.has_producer.store(true, Ordering::Release);
        released += 1;
    }
    Ok(released)
}

/// The command entries' headers in shared memory, found from a free entry (`probe`, claimed
/// here) and checked against iceoryx2's own view (see [`release_dead_claims`]).
struct Entries {
    payload_start: usize,
    reader: iceoryx2::port::reader::Reader<Ipc, u64>,
    _probe: iceoryx2::port::writer::EntryHandleMut<Ipc, u64, Command>,
}

impl Entries {
    fn locate(
        board: &Board,
        probe: iceoryx2::port::writer::EntryHandleMut<Ipc, u64, Command>,
    ) -> Result<Entries, String> {
        use std::sync::atomic::Ordering;
        let probe_offset = probe.entry_id().as_value();
        // An update between two loans moves the write cell to the other cell. The value
        // written is `Command::default()`: `sent_ns` 0, never the newest command (and the
        // entry is free).
        let mut uninit = probe.loan_uninit();
        let first = uninit.value_mut().as_mut_ptr().expose_provenance();
        let probe = uninit.update_with_copy(Command::default());
        let mut uninit = probe.loan_uninit();
        let second = uninit.value_mut().as_mut_ptr().expose_provenance();
        let probe = uninit.discard();
        if first.abs_diff(second) != CELL {
            return Err(format!(
                "unexpected blackboard entry layout (cells {first:#x}, {second:#x})"
            ));
        }
        let probe_base = first.min(second) - CELLS_OFFSET;
        // SAFETY: the entry's header, in the blackboard's data segment that `probe` keeps
        // mapped.
        let mgmt = unsafe { &*std::ptr::with_exposed_provenance::<EntryMgmt>(probe_base) };
        let cell = mgmt.write_cell.load(Ordering::Acquire) as usize % 2;
        if mgmt.has_producer.load(Ordering::Acquire)
            || second != probe_base + CELLS_OFFSET + cell * CELL
            || probe_base < probe_offset
        {
            return Err("unexpected blackboard entry layout (the free entry's header)".into());
        }
        let reader = board
            .reader_builder()
            .create()
            .map_err(|e| format!("a reader to check the entries: {e:?}"))?;
        Ok(Entries {
            payload_start: probe_base - probe_offset,
            reader,
            _probe: probe,
        })
    }

    /// The header of entry `key`, once the value behind it is the one a reader gets.
    fn header(&self, key: u64) -> Result<&EntryMgmt, String> {
        use std::sync::atomic::Ordering;
        let entry = self
            .reader
            .entry::<Command>(&key)
            .map_err(|e| format!("command entry {key}: {e:?}"))?;
        let base = self.payload_start + entry.entry_id().as_value();
        // SAFETY: the entry's header and cells, in the data segment `self` keeps mapped; the
        // entry is not written meanwhile (its writer is gone, or it is the caller's).
        let (mgmt, value) = unsafe {
            let mgmt = &*std::ptr::with_exposed_provenance::<EntryMgmt>(base);
            let newest = mgmt.write_cell.load(Ordering::Acquire).wrapping_sub(1) as usize % 2;
            let cell = base + CELLS_OFFSET + newest * CELL;
            let value = std::ptr::read_volatile(std::ptr::with_exposed_provenance::<Command>(cell));
            (mgmt, value)
        };
        let seen: Command = *entry.get();
        if bytes(&value) != bytes(&seen) {
            return Err(format!(
                "unexpected blackboard entry layout (entry {key} reads otherwise)"
            ));
        }
        Ok(mgmt)
    }
}

/// Every command entry of the blackboard, for a reader.
pub fn command_entries(
    reader: &iceoryx2::port::reader::Reader<Ipc, u64>,
) -> Result<Vec<iceoryx2::port::reader::EntryHandle<Ipc, u64, Command>>, String> {
    // `EntryDoesNotExist`, the reader's one error: no entry of this key and type.
    (0..COMMAND_SLOTS)
        .map(|key| {
            reader
                .entry::<Command>(&key)
                .map_err(|_| not_this_layout(key))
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

#[cfg(test)]
mod tests;
