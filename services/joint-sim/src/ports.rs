//! The iceoryx2 side of the joint simulator: the node, the robot's services
//! (`ShmServices::for_robot`), each opened if it exists or else created so that either side
//! may start first, and the removal of what dead nodes left (a SIGKILLed reproducer, or an
//! earlier joint-sim).
//!
//! Each effector has a command board of its own (`ShmServices::command`), written by the
//! reproducer of that arm; everything below about "the board" holds for each of them.
//!
//! States go out on publish-subscribe (`state`) with a notification on `state-ready`, with
//! iceoryx2's default service settings (nothing is required on open, so a reproducer that
//! created them first is accepted). Commands come in through the blackboard `command` (one
//! `Command` entry, latest value wins), opened or created by `proto::shm::command_board`.
//!
//! A blackboard entry has a single producer, and iceoryx2 0.10 keeps that claim in shared
//! memory: a writer killed while holding it leaves the entry claimed, and removing the dead
//! node frees the board's writer port but not the claim (`EntryHandleMutError::HandleAlreadyExists`
//! for whoever asks next). The reproducer releases such claims itself when it attaches
//! (`proto::shm::acquire_command_entry`) and takes slot 0 back. [`BoardDoctor`] (off the loop)
//! does the same for writers that do not: after a dead node was removed it takes the free
//! writer port and releases the dead claims (`proto::shm::release_dead_claims`); only if that
//! is impossible does it replace the board and have the loop re-attach its reader. It also has
//! the loop re-attach when someone else replaced the board.

use iceoryx2::config::Config;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::EntryHandleMutError;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::blackboard::PortFactory as BlackboardFactory;
use skillspring_proto::shm::{
    command_board, command_entries, newest_command, release_dead_claims, state_service, Command,
    RobotState, ShmServices, COMMAND_SLOTS, MAX_EFFECTORS,
};

/// An iceoryx2 setup step that failed, with iceoryx2's reason.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: cannot {what}: {reason}")]
pub struct PortError {
    what: String,
    reason: String,
}

fn port_error(what: impl Into<String>) -> impl FnOnce(&dyn std::fmt::Debug) -> PortError {
    let what = what.into();
    move |e| PortError {
        what,
        reason: format!("{e:?}"),
    }
}

/// iceoryx2's default configuration with `prefix` as the resources' name prefix when given
/// (tests and parallel robots keep apart with it; the reproducer must use the same prefix).
pub fn config(prefix: Option<&str>) -> Result<Config, PortError> {
    let mut config = Config::default();
    if let Some(prefix) = prefix {
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|e| port_error(format!("use the prefix `{prefix}`"))(&e))?;
    }
    Ok(config)
}

/// The ports of one robot, owned by the loop thread (iceoryx2's ipc ports are not `Send`).
pub struct RobotPorts {
    pub state: Publisher<ipc::Service, RobotState, ()>,
    pub state_ready: Notifier<ipc::Service>,
    /// Each effector's command entries and their reader; `None` for an effector the robot
    /// does not have, or after a failed re-attach.
    command: [Option<CommandReader>; MAX_EFFECTORS],
    node: Node<ipc::Service>,
    robot: String,
}

impl RobotPorts {
    /// Creates the node and opens (or creates) the robot's services and ports, with the
    /// command boards of effectors `0..effectors`.
    pub fn open(config: &Config, robot: &str, effectors: usize) -> Result<RobotPorts, PortError> {
        let names = ShmServices::for_robot(robot);
        let node_name = NodeName::new(&format!("joint-sim/{robot}"))
            .map_err(|e| port_error("name the node")(&e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(config)
            // Signals are the service's own business (tokio); iceoryx2 must not take them.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| port_error("create the node")(&e))?;
        // A reproducer of another shared-memory layout is refused here, naming both.
        let state = state_service(&node, robot)
            .map_err(|reason| PortError {
                what: format!("open or create {}", names.state),
                reason,
            })?
            .publisher_builder()
            .create()
            .map_err(|e| port_error(format!("publish on {}", names.state))(&e))?;
        let state_ready = port_on(
            &names.state_ready,
            |name| node.service_builder(name).event().open_or_create(),
            "notify on",
            |service| service.notifier_builder().create(),
        )?;

        let mut command: [Option<CommandReader>; MAX_EFFECTORS] = Default::default();
        for (e, reader) in command.iter_mut().enumerate().take(effectors) {
            *reader = Some(open_command_reader(&node, robot, e)?);
        }
        Ok(RobotPorts {
            state,
            state_ready,
            command,
            node,
            robot: robot.to_string(),
        })
    }

    /// The loop's node (the monitor checks that the command board lists its reader).
    pub fn node_id(&self) -> UniqueNodeId {
        *self.node.id()
    }

    /// A copy of the newest command on effector `effector`'s board (`Command::default()`
    /// until one is written, or without a board after a failed re-attach).
    pub fn command(&self, effector: usize) -> Command {
        match self.command.get(effector) {
            Some(Some((entries, _))) => newest_command(entries),
            _ => Command::default(),
        }
    }

    /// Drops effector `effector`'s command reader and attaches to the board that has the name
    /// now (opening or creating it). A recovery step after a peer crashed, not a per-period
    /// one: it does file-system work and allocates.
    pub fn reattach_commands(&mut self, effector: usize) -> Result<(), PortError> {
        // The node must leave the old service before it opens one of the same name. Leaving a
        // board that was removed under it makes iceoryx2 warn about a corrupted system, which
        // is expected here.
        set_log_level(LogLevel::Error);
        self.command[effector] = None;
        set_log_level_from_env_or(LogLevel::Warn);
        self.command[effector] = Some(open_command_reader(&self.node, &self.robot, effector)?);
        Ok(())
    }
}

/// A port on the service `name`, opened if it exists or else created (`open_or_create`), made by
/// `make_port`; each failure names the service: "name the service NAME", "open or create NAME",
/// "`port_use` NAME". The port keeps the service alive on its own.
fn port_on<Service, Port, OpenError: std::fmt::Debug, PortCreateError: std::fmt::Debug>(
    name: &str,
    open_or_create: impl FnOnce(&ServiceName) -> Result<Service, OpenError>,
    port_use: &str,
    make_port: impl FnOnce(&Service) -> Result<Port, PortCreateError>,
) -> Result<Port, PortError> {
    let service_name =
        ServiceName::new(name).map_err(|e| port_error(format!("name the service {name}"))(&e))?;
    let service = open_or_create(&service_name)
        .map_err(|e| port_error(format!("open or create {name}"))(&e))?;
    make_port(&service).map_err(|e| port_error(format!("{port_use} {name}"))(&e))
}

// The entries first: fields drop in order, and the entries must go before their reader.
// Every slot is read, the newest command wins: a writer that cannot release a dead writer's
// claim writes to the next free slot (see `proto::shm::COMMAND_SLOTS`).
type CommandReader = (
    Vec<EntryHandle<ipc::Service, u64, Command>>,
    Reader<ipc::Service, u64>,
);

fn open_command_reader(
    node: &Node<ipc::Service>,
    robot: &str,
    effector: usize,
) -> Result<CommandReader, PortError> {
    let name = &ShmServices::for_robot(robot).command[effector];
    let board = command_board(node, robot, effector).map_err(|reason| PortError {
        what: format!("open or create {name}"),
        reason,
    })?;
    let reader = board
        .reader_builder()
        .create()
        .map_err(|e| port_error(format!("read {name}"))(&e))?;
    let entries = command_entries(&reader).map_err(|reason| PortError {
        what: format!("read the command entries of {name}"),
        reason,
    })?;
    Ok((entries, reader))
}

/// What [`BoardDoctor::check`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoardCheck {
    /// The board with the command name lists the loop's reader.
    Attached,
    /// A board has the name but not the loop's reader (it was replaced): re-attach.
    Detached,
    /// No board has the name now.
    Missing,
}

/// Checks one effector's command board from outside the loop, with a node of its own (on the
/// monitor thread).
pub struct BoardDoctor {
    node: Node<ipc::Service>,
    name: ServiceName,
}

impl BoardDoctor {
    pub fn new(config: &Config, robot: &str, effector: usize) -> Result<BoardDoctor, PortError> {
        let node = NodeBuilder::new()
            .name(
                &NodeName::new(&format!("joint-sim/{robot}/monitor/{effector}"))
                    .map_err(|e| port_error("name the node")(&e))?,
            )
            .config(config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| port_error("create the monitor node")(&e))?;
        let command = &ShmServices::for_robot(robot).command[effector];
        let name = ServiceName::new(command)
            .map_err(|e| port_error(format!("name the service {command}"))(&e))?;
        Ok(BoardDoctor { node, name })
    }

    /// The board that has the command name now, if one does (opened only: the loop's re-attach
    /// creates a missing one).
    fn board(&self) -> Option<BlackboardFactory<ipc::Service, u64>> {
        self.node
            .service_builder(&self.name)
            .blackboard_opener::<u64>()
            .open()
            .ok()
    }

    /// Whether the loop (node `loop_node`) reads the board that has the name now.
    pub fn check(&self, loop_node: &UniqueNodeId) -> BoardCheck {
        let Some(board) = self.board() else {
            return BoardCheck::Missing;
        };
        let mut attached = false;
        board.dynamic_config().list_readers(|reader| {
            attached = reader.node_id == *loop_node;
            if attached {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        if attached {
            BoardCheck::Attached
        } else {
            BoardCheck::Detached
        }
    }

    /// After a dead node was removed: if the board has no writer, takes the writer port
    /// itself and releases the claims that killed writers left on the command entries
    /// (`release_dead_claims`: holding the only writer port proves they are dead). If they
    /// cannot be released, the board is removed and the loop re-attaches (creating it afresh);
    /// a reproducer that had opened the old one must then retry.
    pub fn repair_stale_claim(&self) -> Result<Repair, PortError> {
        let unreleased = {
            let Some(board) = self.board() else {
                return Ok(Repair::Healthy);
            };
            if board.dynamic_config().number_of_writers() > 0 {
                return Ok(Repair::WriterAttached);
            }
            let Ok(writer) = board.writer_builder().create() else {
                return Ok(Repair::Busy);
            };
            match release_dead_claims(&board, &writer) {
                Ok(0) => return Ok(Repair::Healthy),
                Ok(released) => return Ok(Repair::Released(released)),
                Err(reason) => {
                    // Claiming and at once dropping an entry leaves a healthy board as it was.
                    let stale = (0..COMMAND_SLOTS).any(|key| {
                        matches!(
                            writer.entry::<Command>(&key),
                            Err(EntryHandleMutError::HandleAlreadyExists)
                        )
                    });
                    if !stale {
                        return Ok(Repair::Healthy);
                    }
                    reason
                }
            }
        };
        // SAFETY: no live process can use the board's claimed entries (their producers are
        // dead and we held the only writer port); the loop's reader re-attaches to a new board,
        // and a reproducer that opened this one fails to claim an entry and retries.
        unsafe {
            self.node
                .force_remove_service(&self.name, MessagingPattern::Blackboard)
                .map_err(|e| port_error("remove the stale command blackboard")(&e))?;
        }
        Ok(Repair::Replaced(unreleased))
    }
}

/// What [`BoardDoctor::repair_stale_claim`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Repair {
    /// No entry is claimed (or there is no board): nothing to repair.
    Healthy,
    /// A live writer is attached (it holds the claim): nothing to repair.
    WriterAttached,
    /// The writer port was taken meanwhile: try again later.
    Busy,
    /// This many dead writers' claims were released: the board stays, readers need nothing.
    Released(u64),
    /// The claims could not be released (why): the board is removed.
    Replaced(String),
}

/// What one sweep over the nodes did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Cleanup {
    /// Dead nodes whose resources were removed.
    pub removed: u64,
    /// Dead nodes that could not be removed now, with iceoryx2's reason for the first one.
    pub failed: u64,
    pub first_failure: Option<String>,
}

/// Removes the resources of every dead node under `config` (its ports leave the services, the
/// samples it held return to their publishers, the blackboard's writer port is free again), so
/// that a restarted peer can attach. Blocking file-system work: run it off the loop.
pub fn cleanup_dead_nodes(config: &Config) -> Cleanup {
    let mut cleanup = Cleanup::default();
    let listed = Node::<ipc::Service>::list(config, |node| {
        if let iceoryx2::node::NodeState::Dead(dead) = node {
            match dead.try_remove_stale_resources() {
                Ok(()) => cleanup.removed += 1,
                Err(e) => {
                    cleanup.failed += 1;
                    cleanup
                        .first_failure
                        .get_or_insert_with(|| format!("{e:?}"));
                }
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        cleanup.first_failure = Some(format!("cannot list the nodes: {e:?}"));
    }
    cleanup
}
