//! Three hosts in network namespaces that the test makes, joined by veth pairs on a bridge in
//! the first: the router and the trainer (10.250.0.1), the robot (10.250.0.2: joint-sim and
//! reproducer) and the operator (10.250.0.3: `skill`, and a frame source with the mocap
//! certificate), every link mutual TLS with the configs of `deploy/secure/make-certs.sh`.
//! The operator trains and the robot reproduces; then the robot's link goes down mid-motion
//! (its loop runs on, holding on stale frames), a new model is trained meanwhile, and the link
//! comes back: frames, control and the new model must flow again. Needs CAP_NET_ADMIN (root):
//! without it the test prints why and passes nothing off as tested.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use skillspring_proto::shm::RobotState;
use skillspring_test_support::shm::{holding, iox_config, node, state_subscriber};
use skillspring_test_support::*;

const ROUTER_IP: &str = "10.250.0.1";
const SKILL: &str = "reach";
const ROBOT: &str = "arm";

/// The namespaces and links of one run, removed when dropped (a failed test's too).
struct Hosts {
    router: String,
    robot: String,
    operator: String,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Hosts {
    /// Makes the three namespaces, the bridge and the links, or says why it cannot (what it
    /// made by then is removed: `hosts` is dropped).
    fn make() -> Result<Hosts, String> {
        let tag = format!("ss{}", std::process::id() % 100_000);
        let hosts = Hosts {
            router: format!("{tag}r"),
            robot: format!("{tag}b"),
            operator: format!("{tag}o"),
        };
        hosts.wire()?;
        Ok(hosts)
    }

    fn wire(&self) -> Result<(), String> {
        for ns in [&self.router, &self.robot, &self.operator] {
            ip(&["netns", "add", ns])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        let r = self.router.as_str();
        ip(&["-n", r, "link", "add", "br0", "type", "bridge"])?;
        ip(&[
            "-n",
            r,
            "addr",
            "add",
            &format!("{ROUTER_IP}/24"),
            "dev",
            "br0",
        ])?;
        ip(&["-n", r, "link", "set", "br0", "up"])?;
        for (ns, host_ip, end) in [
            (&self.robot, "10.250.0.2", "to-robot"),
            (&self.operator, "10.250.0.3", "to-operator"),
        ] {
            let ns = ns.as_str();
            ip(&[
                "link", "add", end, "netns", r, "type", "veth", "peer", "name", "eth0", "netns", ns,
            ])?;
            ip(&["-n", r, "link", "set", end, "master", "br0"])?;
            ip(&["-n", r, "link", "set", end, "up"])?;
            ip(&[
                "-n",
                ns,
                "addr",
                "add",
                &format!("{host_ip}/24"),
                "dev",
                "eth0",
            ])?;
            ip(&["-n", ns, "link", "set", "eth0", "up"])?;
        }
        Ok(())
    }

    /// The robot's link, down or up (from inside the robot's host).
    fn robot_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&["-n", &self.robot, "link", "set", "eth0", state]).expect("the robot's link");
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for ns in [&self.router, &self.robot, &self.operator] {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

/// `ip netns exec NS PROGRAM ARGS`: a program on one host (exec keeps the PID, so the
/// process can be signalled and killed as usual).
fn on(ns: &str, program: &Path, args: &[String]) -> Command {
    let mut command = Command::new("ip");
    command.args(["netns", "exec", ns]).arg(program).args(args);
    command
}

fn spawn_on(ns: &str, name: &str, args: &[String], log: &Path) -> Process {
    let mut command = on(ns, &binary(name), args);
    command
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::null());
    Process::start(name, &mut command, log).terminate_on_drop(Duration::from_secs(3))
}

fn run_on(ns: &str, name: &str, args: &[String]) -> Output {
    on(ns, &binary(name), args)
        .output()
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn config_flag(certs: &Path, role: &str) -> Vec<String> {
    strings(&[
        "--zenoh-config",
        certs.join(format!("{role}.json5")).to_str().unwrap(),
    ])
}

/// `skill ARGS` as the operator, checked to succeed.
fn skill_on(hosts: &Hosts, certs: &Path, args: &[&str]) -> String {
    let mut all = strings(args);
    all.extend(config_flag(certs, "operator"));
    let out = run_on(&hosts.operator, "skill", &all);
    assert!(
        out.status.success(),
        "skill {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `control-robot COMMAND` from the operator's host: its status line, or its error.
fn control_on(hosts: &Hosts, certs: &Path, command: &[&str]) -> Result<String, String> {
    let mut args = strings(&["--robot", ROBOT]);
    args.extend(config_flag(certs, "operator"));
    args.extend(strings(command));
    let out = run_on(&hosts.operator, "control-robot", &args);
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

fn model_version(status: &str) -> Option<u64> {
    status
        .split_whitespace()
        .find_map(|w| w.strip_prefix("model_version="))
        .and_then(|v| v.parse().ok())
}

/// Polls `check` every 100 ms until it holds; how long that took, or `None` after `limit`.
fn time_until(limit: Duration, mut check: impl FnMut() -> bool) -> Option<Duration> {
    let started = Instant::now();
    while started.elapsed() < limit {
        if check() {
            return Some(started.elapsed());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    None
}

/// The robot's joint states, read over iceoryx2 (shared memory is not in a network
/// namespace: the test reads it from outside the robot's host).
struct States {
    subscriber:
        iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, RobotState, ()>,
    _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    last: Option<RobotState>,
}

impl States {
    fn new(iox_prefix: &str) -> States {
        let node = node(&iox_config(iox_prefix));
        States {
            subscriber: state_subscriber(&node, ROBOT),
            _node: node,
            last: None,
        }
    }

    /// The newest state after draining what arrived.
    fn latest(&mut self) -> Option<RobotState> {
        while let Ok(Some(s)) = self.subscriber.receive() {
            self.last = Some(*s);
        }
        self.last
    }

    fn moving(&mut self) -> bool {
        self.latest().is_some_and(|s| !holding(&s))
    }
}

#[test]
fn a_robot_host_rides_out_a_lost_link_and_takes_what_it_missed() {
    let hosts = match Hosts::make() {
        Ok(h) => h,
        Err(why) => {
            skip_or_fail(&format!(
                "cannot make network namespaces here ({why}); the other tests still run"
            ));
            return;
        }
    };
    let dir = temp_dir("multihost");
    let certs: PathBuf = dir.join("certs");
    make_certs(&certs, &format!("tls/{ROUTER_IP}:7447"), &[ROBOT]);

    // The router's host: the router and the trainer.
    let _router = spawn_on(
        &hosts.router,
        "skillspring-router",
        &[certs.join("router.json5").to_str().unwrap().to_string()],
        &dir.join("router.log"),
    );
    // A client of a router that is not up yet exits (zenoh's client default): wait for it.
    let listening = time_until(Duration::from_secs(20), || {
        Command::new("ip")
            .args(["netns", "exec", &hosts.operator, "bash", "-c"])
            .arg(format!("exec 3<>/dev/tcp/{ROUTER_IP}/7447"))
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    });
    assert!(
        listening.is_some(),
        "the router does not listen on {ROUTER_IP}:7447"
    );
    let mut trainer_args = strings(&["--data-dir", dir.join("data").to_str().unwrap()]);
    trainer_args.extend(config_flag(&certs, "trainer"));
    let _trainer = spawn_on(
        &hosts.router,
        "skillspring-trainer",
        &trainer_args,
        &dir.join("trainer.log"),
    );

    // The robot's host: joint-sim and the reproducer, its start fixed and its goal streamed.
    let iox_prefix = format!("mh{}_", std::process::id());
    let on_robot_host = |name: &str, extra: &[&str], log: &str| {
        let mut args = robot_args(ROBOT, &iox_prefix, extra);
        args.extend(config_flag(&certs, &format!("robot-{ROBOT}")));
        spawn_on(&hosts.robot, name, &args, &dir.join(log))
    };
    let joint_flags = ["--start", "0,0,0", "--watchdog", "20"];
    let _joint = on_robot_host("skillspring-joint-sim", &joint_flags, "joint.log");
    let reproducer_flags = [
        "--skill",
        SKILL,
        "--frame",
        "start=fixed:0,0,0",
        "--frame",
        "goal=stream",
    ];
    let reproducer = on_robot_host(
        "skillspring-reproducer",
        &reproducer_flags,
        "reproducer.log",
    );
    let mut states = States::new(&iox_prefix);

    // The operator's host: demos, training, and the goal streamed as the mocap.
    let demos = dir.join("reach.demos.json");
    synth_reaches(&demos, 3, 4, &["--no-distractor"]);
    let ready = time_until(Duration::from_secs(30), || {
        let mut args = strings(&["job", "ls", "--skill", SKILL]);
        args.extend(config_flag(&certs, "operator"));
        let out = run_on(&hosts.operator, "skill", &args);
        // A refusal for a skill it does not know yet is the trainer answering.
        out.status.success() || String::from_utf8_lossy(&out.stderr).contains("no skill")
    });
    assert!(
        ready.is_some(),
        "the trainer is not reachable from the operator's host"
    );
    skill_on(
        &hosts,
        &certs,
        &["demo", "add", "--skill", SKILL, demos.to_str().unwrap()],
    );
    skill_on(
        &hosts,
        &certs,
        &["train", "--skill", SKILL, "--components", "3", "--wait"],
    );
    let mut goal_args = strings(&[
        "--skill",
        SKILL,
        "--frame",
        "goal",
        "--xyz",
        "0.5,0.2,0.1",
        "--seconds",
        "120",
    ]);
    goal_args.extend(config_flag(&certs, "mocap"));
    let mut goal = {
        let mut command = on(&hosts.operator, &binary("publish-frame"), &goal_args);
        command.stdout(std::process::Stdio::null());
        Process::start("publish-frame", &mut command, &dir.join("frames.log"))
    };
    let v1 = time_until(Duration::from_secs(30), || {
        control_on(&hosts, &certs, &["status"])
            .ok()
            .and_then(|s| model_version(&s))
            == Some(1)
    });
    assert!(
        v1.is_some(),
        "model v1 did not reach the robot:\n{}",
        reproducer.log_tail()
    );

    // A slow clock (the 2 s motion over 20 s), so that the link is lost mid-motion.
    control_on(&hosts, &certs, &["time-scale", "0.1"]).expect("time-scale");
    control_on(&hosts, &certs, &["start"]).expect("start");
    let moving = time_until(Duration::from_secs(10), || states.moving());
    assert!(
        moving.is_some(),
        "the robot did not move on the trained model and streamed goal"
    );
    std::thread::sleep(Duration::from_secs(1));

    // The robot's link goes down: its loop runs on, and holds once the goal is stale.
    hosts.robot_link(false);
    let down = Instant::now();
    let seq_before = states.latest().map(|s| s.seq).unwrap_or(0);
    let held = time_until(Duration::from_secs(5), || !states.moving());
    let held = held.expect("the robot did not hold after its link went down");
    println!(
        "link down: the robot held {:.0} ms later (stale goal)",
        held.as_secs_f64() * 1e3
    );
    // A new model is trained meanwhile; the link stays down past the zenoh lease (3 s), so
    // both ends close the session and the robot redials.
    skill_on(
        &hosts,
        &certs,
        &["train", "--skill", SKILL, "--components", "4", "--wait"],
    );
    while down.elapsed() < Duration::from_secs(6) {
        assert!(!states.moving(), "the robot moved while its link was down");
        std::thread::sleep(Duration::from_millis(100));
    }
    let seq_down = states.latest().map(|s| s.seq).unwrap_or(0);
    assert!(
        seq_down > seq_before + 1000,
        "the loop did not run on while the link was down: seq {seq_before} -> {seq_down}"
    );
    println!(
        "link down for {:.1} s: {} joint states, every one holding",
        down.elapsed().as_secs_f64(),
        seq_down - seq_before
    );

    // Up again: frames (the robot moves), control (a status answers) and the new model.
    hosts.robot_link(true);
    let up = Instant::now();
    let moves = time_until(Duration::from_secs(15), || states.moving()).map(|_| up.elapsed());
    let control = time_until(Duration::from_secs(15), || {
        control_on(&hosts, &certs, &["status"]).is_ok()
    })
    .map(|_| up.elapsed());
    let v2 = time_until(Duration::from_secs(15), || {
        control_on(&hosts, &certs, &["status"])
            .ok()
            .and_then(|s| model_version(&s))
            == Some(2)
    })
    .map(|_| up.elapsed());
    println!(
        "link up: after it, the robot moves (fresh frames) at {moves:?}, control answers at {control:?}, model v2 runs at {v2:?}"
    );
    assert!(
        moves.is_some(),
        "the robot did not move again:\n{}",
        reproducer.log_tail()
    );
    assert!(control.is_some(), "control did not answer again");
    assert!(
        v2.is_some(),
        "model v2 did not reach the robot:\n{}",
        reproducer.log_tail()
    );
    goal.kill();
}
