//! Test helpers: the joint simulator as a separate process (its own iceoryx2 prefix and robot
//! id per test, so parallel tests never meet), and a test-side iceoryx2 node that reads its
//! states and, acting as a reproducer, answers them (what every crate's tests share:
//! `skillspring-test-support`).
#![allow(dead_code)]

pub mod alloc;

use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::*;
use skillspring_proto::shm::{
    command_board, monotonic_ns, Command, EffectorCommand, RobotState, ShmServices, COMMAND_ACTIVE,
    COMMAND_KEY,
};
use skillspring_test_support::{shm, Process};

pub const DT: f64 = 1e-3;

/// A per-test iceoryx2 prefix and robot id.
pub fn names(test: &str) -> (String, String) {
    (
        format!("js{}{test}_", std::process::id()),
        format!("robot-{test}"),
    )
}

/// [`names`] and a fresh temp dir (for logs and files), all three of `test`.
pub fn per_test(test: &str) -> (String, String, PathBuf) {
    let (prefix, robot) = names(test);
    (prefix, robot, skillspring_test_support::temp_dir(test))
}

/// A running `skillspring-joint-sim` with `--iox-prefix`, `--robot` and `extra`; its stderr
/// goes to `log`, its stdout (the statistics, [`Process::stdout_text`] once it exited) is
/// piped. Dropped, it is sent SIGTERM first, so that it removes its shared memory.
pub fn joint_sim(prefix: &str, robot: &str, log: PathBuf, extra: &[&str]) -> Process {
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_skillspring-joint-sim"));
    command
        .args(["--iox-prefix", prefix, "--robot", robot])
        .args(extra)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped());
    Process::start("skillspring-joint-sim", &mut command, &log)
        .terminate_on_drop(Duration::from_secs(5))
}

/// SIGTERMs `sim` (started by [`joint_sim`]), checks that it exits successfully, and returns
/// the statistics it printed on stdout.
pub fn stats_at_exit(sim: &mut Process, timeout: Duration) -> serde_json::Value {
    let status = sim.terminate(timeout);
    let stdout = sim.stdout_text();
    assert!(status.expect("exits on SIGTERM").success());
    serde_json::from_str(stdout.trim()).expect("stats JSON")
}

/// The counters of failures a sound joint side never has: a command board replaced (its
/// claims not released), a state or wake-up not published, a command refused.
pub const FAILURE_COUNTERS: [&str; 5] = [
    "command_reattaches",
    "reattach_errors",
    "publish_errors",
    "notify_errors",
    "rejected_commands",
];

/// Checks that every counter of [`FAILURE_COUNTERS`] in `stats` is 0.
#[track_caller]
pub fn assert_no_failures(stats: &serde_json::Value) {
    for key in FAILURE_COUNTERS {
        assert_eq!(stats[key], 0, "{key}: {stats}");
    }
}

/// The iceoryx2 config of a test prefix (iceoryx2's defaults, as the joint side's); `cleanup`
/// false turns off the dead-node cleanup a node does on creation and on opening a service (to
/// see the joint side's own sweep work).
pub fn iox_config(prefix: &str, cleanup: bool) -> Config {
    let mut config = shm::iox_config(prefix);
    config.global.node.cleanup_dead_nodes_on_creation = cleanup;
    config.global.service.cleanup_dead_nodes_on_open = cleanup;
    config
}

/// The command entry first: it must be dropped before its writer.
type CommandWriter = (
    EntryHandleMut<ipc::Service, u64, Command>,
    Writer<ipc::Service, u64>,
);

/// The test's side of the shared memory: reads states, may answer with commands.
pub struct Peer {
    pub states: Subscriber<ipc::Service, RobotState, ()>,
    /// The command blackboard's entry (and its writer, the single one a board has).
    pub commands: Option<CommandWriter>,
    /// The effector whose command board [`Peer::open_commands`] takes (0 unless changed).
    pub effector: usize,
    /// Woken by the joint side after each state, as a reproducer is.
    pub state_ready: Option<Listener<ipc::Service>>,
    config: Config,
    names: ShmServices,
    robot: String,
    pub node: Node<ipc::Service>,
}

impl Peer {
    pub fn new(prefix: &str, robot: &str, cleanup: bool) -> Peer {
        let config = iox_config(prefix, cleanup);
        let node = shm::node(&config);
        let names = ShmServices::for_robot(robot);
        let states = shm::state_subscriber(&node, robot);
        Peer {
            states,
            commands: None,
            effector: 0,
            state_ready: None,
            config,
            names,
            robot: robot.to_string(),
            node,
        }
    }

    /// A peer that acts as the reproducer: [`Peer::new`] with the command writer taken
    /// (within `timeout`) and a state-ready listener.
    pub fn reproducer(prefix: &str, robot: &str, cleanup: bool, timeout: Duration) -> Peer {
        let mut peer = Peer::new(prefix, robot, cleanup);
        peer.open_commands(timeout).expect("a command publisher");
        peer.listen();
        peer
    }

    /// Takes the command blackboard's writer, retrying until `timeout` (a dead node may hold
    /// the single writer slot until someone removes it).
    pub fn open_commands(&mut self, timeout: Duration) -> Result<(), String> {
        let deadline = Instant::now() + timeout;
        loop {
            let attempt = command_board(&self.node, &self.robot, self.effector).and_then(|board| {
                let writer = board
                    .writer_builder()
                    .create()
                    .map_err(|e| format!("{e:?}"))?;
                let entry = writer
                    .entry::<Command>(&COMMAND_KEY)
                    .map_err(|e| format!("{e:?}"))?;
                Ok((entry, writer))
            });
            match attempt {
                Ok(ports) => {
                    self.commands = Some(ports);
                    return Ok(());
                }
                Err(e) if Instant::now() > deadline => return Err(e),
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    /// Opens a listener on `state-ready`: `reproduce_for` then waits on it instead of polling.
    pub fn listen(&mut self) {
        let listener = self
            .node
            .service_builder(&ServiceName::new(&self.names.state_ready).unwrap())
            .event()
            .open_or_create()
            .expect("the state-ready service")
            .listener_builder()
            .create()
            .expect("a state-ready listener");
        self.state_ready = Some(listener);
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Removes what killed processes left under this test's prefix (call once they are gone).
    pub fn remove_dead_nodes(&self) {
        let _ = self.node.try_cleanup_dead_nodes();
    }

    /// The newest state waiting, if any.
    pub fn latest(&self) -> Option<RobotState> {
        let mut newest = None;
        while let Some(sample) = self.states.receive().expect("receive a state") {
            newest = Some(*sample.payload());
        }
        newest
    }

    /// Every state waiting, oldest first.
    pub fn drain(&self, out: &mut Vec<RobotState>) {
        while let Some(sample) = self.states.receive().expect("receive a state") {
            out.push(*sample.payload());
        }
    }

    /// Polls until a state satisfies `pred` (or `timeout`), returning it.
    pub fn wait_for(
        &self,
        timeout: Duration,
        mut pred: impl FnMut(&RobotState) -> bool,
    ) -> Option<RobotState> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            while let Some(sample) = self.states.receive().expect("receive a state") {
                let s = *sample.payload();
                if pred(&s) {
                    return Some(s);
                }
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        None
    }

    /// Answers `state` with a constant acceleration on every effector.
    pub fn answer(&self, state: &RobotState, acceleration: [f64; 3], seq: u64) {
        let effector = EffectorCommand {
            acceleration,
            ..Default::default()
        };
        self.send(state, effector, COMMAND_ACTIVE, seq);
    }

    /// Answers `state` with `effector` as every effector's command and `flags`.
    pub fn send(&self, state: &RobotState, effector: EffectorCommand, flags: u32, seq: u64) {
        let command = Command {
            seq,
            state_seq: state.seq,
            state_timestamp_ns: state.timestamp_ns,
            sent_ns: monotonic_ns(),
            effector_count: state.effector_count,
            flags,
            effectors: [effector; 2],
            ..Command::default()
        };
        let (entry, _) = self.commands.as_ref().expect("open_commands first");
        entry.update_with_copy(command);
    }

    /// Acts as a reproducer for `period`: answers every state it sees with `acceleration`,
    /// recording them all (oldest first).
    pub fn reproduce_for(&self, period: Duration, acceleration: [f64; 3]) -> Vec<RobotState> {
        let effector = EffectorCommand {
            acceleration,
            ..Default::default()
        };
        self.reproduce_with(period, |_| (effector, COMMAND_ACTIVE))
    }

    /// Acts as a reproducer for `period`: answers the newest state it sees with the command
    /// (every effector's, and the flags) `command` computes from it, recording every state
    /// (oldest first).
    pub fn reproduce_with(
        &self,
        period: Duration,
        mut command: impl FnMut(&RobotState) -> (EffectorCommand, u32),
    ) -> Vec<RobotState> {
        let end = Instant::now() + period;
        let mut seen = Vec::new();
        let mut sent = 0;
        while Instant::now() < end {
            let before = seen.len();
            self.drain(&mut seen);
            if let Some(newest) = seen[before..].last() {
                sent += 1;
                let (effector, flags) = command(newest);
                self.send(newest, effector, flags, sent);
            } else if let Some(listener) = &self.state_ready {
                listener
                    .timed_wait(|_| {}, Duration::from_millis(10))
                    .expect("wait for state-ready");
            } else {
                std::thread::sleep(Duration::from_micros(100));
            }
        }
        seen
    }
}
