//! The robot's shared memory seen from a test: an iceoryx2 node under the test's own prefix
//! (so that parallel tests never meet), the robot's state service, and a log of every state
//! and command a test catches (`StateLog`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use skillspring_proto::shm::{
    command_board, command_entries, newest_command, RobotState, ShmServices, STATE_HOLDING,
};

use crate::process::Process;

/// iceoryx2's defaults (as the services use them) under `prefix`.
pub fn iox_config(prefix: &str) -> Config {
    let mut config = Config::default();
    config.global.prefix = FileName::new(prefix.as_bytes()).expect("a valid prefix");
    config
}

/// A node of the test's under `config`; it leaves the test's signals alone.
pub fn node(config: &Config) -> Node<ipc::Service> {
    NodeBuilder::new()
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("a test node")
}

/// The state service of `robot` (the joint side publishes a `RobotState` every period).
pub fn state_service(
    node: &Node<ipc::Service>,
    robot: &str,
) -> PortFactory<ipc::Service, RobotState, ()> {
    node.service_builder(&ServiceName::new(&ShmServices::for_robot(robot).state).unwrap())
        .publish_subscribe::<RobotState>()
        .open_or_create()
        .expect("the state service")
}

/// A subscriber to the states of `robot`.
pub fn state_subscriber(
    node: &Node<ipc::Service>,
    robot: &str,
) -> Subscriber<ipc::Service, RobotState, ()> {
    state_service(node, robot)
        .subscriber_builder()
        .create()
        .expect("a state subscriber")
}

/// Whether the joint side held in `state` (no command in force).
pub fn holding(state: &RobotState) -> bool {
    state.flags & STATE_HOLDING != 0
}

/// A command seen on an effector's board: the state it answered, when it was sent.
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    pub effector: usize,
    pub state_seq: u64,
    pub sent_ns: u64,
}

/// Every state the joint side publishes that a polling subscriber of the test's own catches
/// (iceoryx2's subscriber buffer is small: a state missed shows as a gap in `seq`), and with
/// [`StateLog::with_boards`] every command seen on the effectors' boards (read at each poll:
/// one missed shows as a gap in `state_seq`).
pub struct StateLog {
    states: Arc<Mutex<Vec<RobotState>>>,
    answers: Arc<Mutex<Vec<Answer>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StateLog {
    pub fn start(iox_prefix: &str, robot: &str) -> StateLog {
        Self::with_boards(iox_prefix, robot, 0)
    }

    /// Also the commands on the boards of effectors `0..boards`, opened at the first state.
    pub fn with_boards(iox_prefix: &str, robot: &str, boards: usize) -> StateLog {
        let states = Arc::new(Mutex::new(Vec::new()));
        let answers = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (prefix, robot) = (iox_prefix.to_string(), robot.to_string());
        let (st, an, sp) = (Arc::clone(&states), Arc::clone(&answers), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            let node = node(&iox_config(&prefix));
            let sub = state_subscriber(&node, &robot);
            let mut readers = Vec::new();
            let mut last = vec![(0, 0); boards];
            while !sp.load(Ordering::Relaxed) {
                let mut got = false;
                while let Ok(Some(sample)) = sub.receive() {
                    st.lock().unwrap().push(*sample);
                    got = true;
                }
                if got && readers.is_empty() {
                    for e in 0..boards {
                        let board = command_board(&node, &robot, e).expect("a command board");
                        let reader = board.reader_builder().create().expect("a board reader");
                        let entries = command_entries(&reader).expect("the command entries");
                        readers.push((entries, reader, board));
                    }
                }
                for (e, (entries, _, _)) in readers.iter().enumerate() {
                    let c = newest_command(entries);
                    if c.sent_ns != 0 && (c.seq, c.sent_ns) != last[e] {
                        last[e] = (c.seq, c.sent_ns);
                        an.lock().unwrap().push(Answer {
                            effector: e,
                            state_seq: c.state_seq,
                            sent_ns: c.sent_ns,
                        });
                    }
                }
                if !got {
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
        });
        StateLog {
            states,
            answers,
            stop,
            thread: Some(thread),
        }
    }

    pub fn len(&self) -> usize {
        self.states.lock().unwrap().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn newest(&self) -> Option<RobotState> {
        self.states.lock().unwrap().last().copied()
    }

    /// The states caught from index `from` on.
    pub fn since(&self, from: usize) -> Vec<RobotState> {
        self.states.lock().unwrap()[from..].to_vec()
    }

    pub fn all(&self) -> Vec<RobotState> {
        self.since(0)
    }

    /// The commands seen on effector `e`'s board (with [`StateLog::with_boards`]).
    pub fn answers(&self, e: usize) -> Vec<Answer> {
        let answers = self.answers.lock().unwrap();
        answers
            .iter()
            .filter(|a| a.effector == e)
            .copied()
            .collect()
    }

    /// Waits until `pred` holds for a newly caught state, or panics after `timeout`.
    pub async fn until(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&RobotState) -> bool,
    ) -> RobotState {
        self.wait(what, timeout, 0, || None, pred).await
    }

    /// [`StateLog::until`] among the states caught from index `from` on (`len()` before an
    /// action: only the states after it).
    pub async fn until_after(
        &self,
        from: usize,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&RobotState) -> bool,
    ) -> RobotState {
        self.wait(what, timeout, from, || None, pred).await
    }

    /// [`StateLog::until`], and panics with its log's tail as soon as `joint` exits.
    pub async fn until_alive(
        &self,
        what: &str,
        timeout: Duration,
        joint: &mut Process,
        pred: impl Fn(&RobotState) -> bool,
    ) -> RobotState {
        let dead = || {
            joint
                .exited()
                .map(|status| format!("{} exited ({status})\n{}", joint.name, joint.log_tail()))
        };
        self.wait(what, timeout, 0, dead, pred).await
    }

    async fn wait(
        &self,
        what: &str,
        timeout: Duration,
        from: usize,
        mut dead: impl FnMut() -> Option<String>,
        pred: impl Fn(&RobotState) -> bool,
    ) -> RobotState {
        let deadline = Instant::now() + timeout;
        let mut seen = from;
        loop {
            let fresh = {
                let states = self.states.lock().unwrap();
                let hit = states[seen..].iter().find(|s| pred(s)).copied();
                seen = states.len();
                hit
            };
            if let Some(st) = fresh {
                return st;
            }
            if let Some(why) = dead() {
                panic!("{what}: {why}");
            }
            assert!(
                Instant::now() < deadline,
                "{what}: not within {timeout:?}; newest state {:?}",
                self.newest()
                    .map(|s| (s.seq, s.flags, s.effectors[..2].to_vec()))
            );
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }
}

impl Drop for StateLog {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
