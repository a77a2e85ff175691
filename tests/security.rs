//! A secured site on loopback: `deploy/secure/make-certs.sh` makes its CA, certificates and
//! configs, `deploy/router.sh` runs its router (mutual TLS, access control by certificate
//! common name), and the trainer, a joint-sim and a reproducer join it with their roles'
//! certificates. Each role is then tried at what it may do and at what it may not; a refused
//! request must fail at once, not at its timeout. Each robot has a certificate of its own
//! (`robot-<id>`): one robot's is tried at answering, publishing and reading for another.
//! Model versions with the real trainer: a forged maximal version (the trainer's own
//! certificate) does not lock the robot out, and a trainer restored from an older copy of its
//! store is followed.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use skillspring_proto::keys::{check_name, Keys};
use skillspring_proto::link::{ask, decode_payload, encoding, payload, Endpoints, LinkError};
use skillspring_proto::wire::*;
use skillspring_test_support::messages::{fixed_frame_2d, plan_request};
use skillspring_test_support::session::{control, control_request, try_next_decoded};
use skillspring_test_support::*;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

const T: Duration = Duration::from_secs(20);
/// A refused query ends with the router's final (no reply) in milliseconds; this bound only
/// tells "refused at once" from "waited out the 30 s timeout".
const FAST: Duration = Duration::from_secs(10);
/// The timeout of a query the test expects refused.
const REFUSED_WITHIN: Duration = Duration::from_secs(30);
const SKILL: &str = "reach";

/// A site: its certificates and configs, and its router.
struct Site {
    dir: PathBuf,
    endpoint: String,
    port: u16,
    router: Process,
}

impl Site {
    /// Certificates for a router on a free loopback port, and the router, running: the robots
    /// `at_once` issued with the site (`--robots`), then each of `added` by `add-robot`.
    fn start(name: &str, at_once: &[&str], added: &[&str]) -> Site {
        let dir = temp_dir(name);
        let port = free_port();
        let endpoint = format!("tls/127.0.0.1:{port}");
        let certs = dir.join("certs");
        make_certs(&certs, &endpoint, at_once);
        for robot in added {
            let out = make_certs_run(&["add-robot", certs.to_str().unwrap(), robot]);
            assert!(
                out.status.success(),
                "add-robot {robot}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        // router.sh finds the skillspring-router built beside this test first on PATH.
        let bin_dir = binary("skillspring-router").parent().unwrap().to_path_buf();
        let path = format!("{}:{}", bin_dir.display(), std::env::var("PATH").unwrap());
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/router.sh");
        let log = dir.join("router.log");
        let stdout = std::fs::File::create(&log).expect("the router's log");
        let mut command = Command::new("bash");
        command
            .arg(script)
            .arg(dir.join("certs/router.json5"))
            .env("PATH", path)
            .stdout(stdout);
        let router = Process::start("router.sh", &mut command, &log);
        let site = Site {
            dir,
            endpoint,
            port,
            router,
        };
        site.wait_listening();
        site
    }

    fn wait_listening(&self) {
        let deadline = Instant::now() + T;
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "the router did not listen within {T:?}:\n{}",
                self.router.log_tail()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn config(&self, role: &str) -> PathBuf {
        self.dir.join(format!("certs/{role}.json5"))
    }

    /// A session as `role`, with that role's certificate and config.
    async fn session(&self, role: &str) -> Result<Session, LinkError> {
        open_with(&self.config(role)).await
    }

    /// The `--zenoh-config` flag of a process of `role`.
    fn flags(&self, role: &str) -> Vec<String> {
        strings(&["--zenoh-config", self.config(role).to_str().unwrap()])
    }
}

async fn open_with(config: &Path) -> Result<Session, LinkError> {
    Endpoints {
        config_file: Some(config.to_path_buf()),
        ..Endpoints::default()
    }
    .open()
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_a_certificate_of_the_sites_ca_gets_in() {
    let site = Site::start("sec-connect", &[], &[]);
    let first_line = site.router.log_text();
    // Who runs the router is said first (here: no zenohd on the test machine, or one).
    println!("router.sh: {}", first_line.lines().next().unwrap_or(""));

    let guest = site.session("guest").await;
    assert!(guest.is_ok(), "a guest of this CA connects: {guest:?}");

    // Plain TCP to the TLS port: the handshake fails, so the client session does not open.
    let plain = Endpoints {
        mode: Some("client".into()),
        connect: vec![format!("tcp/127.0.0.1:{}", site.port)],
        ..Endpoints::default()
    }
    .open()
    .await;
    assert!(plain.is_err(), "a plain tcp/ client connected");
    println!("plain tcp/: {}", plain.err().unwrap());

    // Another site's CA, for the same endpoint: its certificates are strangers here. Tried
    // both ways: trusting its own CA (it refuses the router), and trusting this site's CA
    // while showing its own certificate (the router refuses it).
    let other = site.dir.join("other");
    make_certs(&other, &site.endpoint, &[]);
    let stranger = open_with(&other.join("operator.json5")).await;
    assert!(stranger.is_err(), "another CA's operator connected");
    let own = std::fs::read_to_string(other.join("operator.json5")).unwrap();
    let trusting = own.replace(
        other.join("ca.pem").to_str().unwrap(),
        site.dir.join("certs/ca.pem").to_str().unwrap(),
    );
    assert_ne!(own, trusting, "the config names its CA file");
    let trusting_path = temp_file("sec-connect", "trusting.json5", &trusting);
    let refused = open_with(&trusting_path).await;
    assert!(
        refused.is_err(),
        "a certificate of another CA was let in by the router"
    );
    println!("another CA's certificate: {}", refused.err().unwrap());
}

/// The trainer of the site, with the trainer's certificate, on the store `data`; its log is
/// `log` in the site's folder.
fn start_trainer(site: &Site, data: &Path, log: &str) -> Process {
    let mut args = strings(&["--data-dir", data.to_str().unwrap()]);
    args.extend(site.flags("trainer"));
    Process::spawn_logging("skillspring-trainer", &args, &site.dir.join(log), "info")
}

/// The robot side of the site: a joint-sim and a reproducer of `robot`, with its certificate.
fn start_robot(site: &Site, robot: &str, iox_prefix: &str) -> (Process, Process) {
    let cn = format!("robot-{robot}");
    let joint = spawn_joint_sim(
        robot,
        iox_prefix,
        &[
            &site.flags(&cn)[..],
            &strings(&["--start", "0,0,0", "--watchdog", "20"]),
        ]
        .concat()
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>(),
        &site.dir.join("joint.log"),
    );
    let mut args = robot_args(robot, iox_prefix, &["--skill", SKILL]);
    args.extend(site.flags(&cn));
    let reproducer = Process::spawn_logging(
        "skillspring-reproducer",
        &args,
        &site.dir.join("reproducer.log"),
        // zenoh_transport's debug lines say when the link to the router is reset.
        "info,zenoh_transport=debug",
    );
    (joint, reproducer)
}

/// `skill ARGS --zenoh-config <role's>`: its output and how long it took.
fn skill_as(site: &Site, role: &str, args: &[&str]) -> (std::process::Output, Duration) {
    let mut all: Vec<String> = strings(args);
    all.extend(site.flags(role));
    let all: Vec<&str> = all.iter().map(String::as_str).collect();
    let started = Instant::now();
    let out = skill(&all);
    (out, started.elapsed())
}

/// The number of demos of SKILL, as the operator lists them.
fn demo_count(site: &Site) -> usize {
    let (out, _) = skill_as(site, "operator", &["demo", "ls", "--skill", SKILL]);
    assert_success(&out, "operator's demo ls");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.trim_start().starts_with(|c: char| c.is_ascii_digit()))
        .count()
}

/// Asserts a `skill` command as `role` was refused at once, not by its timeout.
fn assert_refused_fast(site: &Site, role: &str, args: &[&str]) {
    let mut with_timeout = args.to_vec();
    with_timeout.extend(["--timeout", "30"]);
    let (out, took) = skill_as(site, role, &with_timeout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "{role} may not `skill {}`",
        args.join(" ")
    );
    assert!(
        took < FAST,
        "{role}'s `skill {}` took {took:?} to fail: {stderr}",
        args.join(" ")
    );
    println!(
        "{role}: `skill {}` refused in {:.0} ms: {}",
        args.join(" "),
        took.as_secs_f64() * 1e3,
        stderr.trim()
    );
}

async fn status(
    session: &Session,
    keys: &Keys,
    robot: &str,
) -> Result<ReproducerStatus, LinkError> {
    ask_control(session, keys, robot, ControlCommand::Status, T).await
}

/// One control query, `command` at time scale 1, to a reproducer of `robot`, its reply awaited
/// for `within`.
async fn ask_control(
    session: &Session,
    keys: &Keys,
    robot: &str,
    command: ControlCommand,
    within: Duration,
) -> Result<ReproducerStatus, LinkError> {
    let request = control_request(command, 1.0, "");
    control(session, keys, robot, &request, within).await
}

/// The operator's Start at `time_scale`, as its clients send it: to every reproducer of `robot`,
/// asked again while one is silent (a query lost when zenoh resets a TLS link, which it does
/// now and then, is sent again; a second Start of a running robot changes nothing).
async fn send_start(
    session: &Session,
    keys: &Keys,
    robot: &str,
    time_scale: f64,
) -> Result<Vec<ReproducerStatus>, skillspring_proto::control::ControlError> {
    skillspring_proto::control::control(
        session,
        keys,
        robot,
        &control_request(ControlCommand::Start, time_scale, ""),
        T,
    )
    .await
}

async fn status_until(
    session: &Session,
    keys: &Keys,
    robot: &str,
    what: &str,
    done: impl Fn(&ReproducerStatus) -> bool,
) -> ReproducerStatus {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let st = status(session, keys, robot).await;
        match st {
            Ok(st) if done(&st) => return st,
            _ if Instant::now() > deadline => panic!("{what}: last status {st:?}"),
            _ => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// A model message for SKILL with `version`, from the trainer's own latest model.
fn forged(model: &ModelMessage, version: u64) -> ModelMessage {
    ModelMessage {
        version,
        ..model.clone()
    }
}

/// The start and goal frames of SKILL at 50 Hz from `session` while `on` is set (at most 60 s).
fn stream_frames(
    session: Session,
    keys: Keys,
    on: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<u64> {
    tokio::spawn(async move {
        let mut sent = 0u64;
        let deadline = Instant::now() + Duration::from_secs(60);
        while on.load(Ordering::Relaxed) && Instant::now() < deadline {
            for (name, b) in [("start", [0.0, 0.0]), ("goal", [0.6, 0.3])] {
                let frame = fixed_frame_2d(b);
                let pose = FramePose {
                    a: frame.a,
                    b: frame.b,
                    captured_ns: unix_ns(),
                };
                let _ = session
                    .put(keys.frame(SKILL, name), payload(&pose))
                    .encoding(encoding::<FramePose>())
                    .await;
            }
            sent += 1;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        sent
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_role_does_its_job_and_nothing_else() {
    let site = Site::start("sec-roles", &["arm"], &[]);
    let keys = Keys::new("skill").unwrap();
    let (robot, iox_prefix) = ("arm", format!("sec{}_", std::process::id()));
    let _trainer = start_trainer(&site, &site.dir.join("data"), "trainer.log");
    let _robot = start_robot(&site, robot, &iox_prefix);
    let operator = site.session("operator").await.expect("operator connects");
    trainer::wait_until_serving(&operator, &keys, T).await;

    // The operator does the whole job: demos in, training, the model on the robot.
    let demos = add_demos_and_train(&site);
    let demos_before = demo_count(&site);
    assert_eq!(demos_before, 4);
    let st = status_until(
        &operator,
        &keys,
        robot,
        "the trainer's model on the robot",
        version_is(1),
    )
    .await;
    assert_eq!(st.state, ReproducerState::Ready, "{st:?}");
    let model: ModelMessage = trainer::ask_empty(&operator, &keys.model(SKILL), "")
        .await
        .expect("the operator reads the model");

    // The guest: telemetry only.
    let guest = site.session("guest").await.expect("guest connects");
    assert_refused_fast(
        &site,
        "guest",
        &["demo", "add", "--skill", SKILL, demos.to_str().unwrap()],
    );
    assert_eq!(
        demo_count(&site),
        demos_before,
        "the guest's demos were stored"
    );
    let started = Instant::now();
    let start = ask_control(&guest, &keys, robot, ControlCommand::Start, REFUSED_WITHIN).await;
    assert!(start.is_err(), "the guest started the robot: {start:?}");
    assert!(
        started.elapsed() < FAST,
        "the guest's Start took {:?}",
        started.elapsed()
    );
    println!(
        "guest: Start refused in {:?}: {}",
        started.elapsed(),
        start.unwrap_err()
    );

    // Neither the guest, nor the operator, nor mocap can publish a model: a forged one with
    // the highest version would pin the robot to it.
    let mocap = site.session("mocap").await.expect("mocap connects");
    for (who, session) in [
        ("guest", &guest),
        ("operator", &operator),
        ("mocap", &mocap),
    ] {
        session
            .put(keys.model(SKILL), payload(&forged(&model, u64::MAX)))
            .encoding(encoding::<ModelMessage>())
            .await
            .unwrap();
        println!("{who}: published a forged model v{}", u64::MAX);
    }
    // Nor answer as a fake trainer: its queryable is never declared on the router.
    let fake = operator
        .declare_queryable(keys.demos_all())
        .callback(|q| {
            let _ = q
                .reply_err(payload(&ErrorReply {
                    code: ErrorCode::Internal,
                    message: "a fake trainer".into(),
                }))
                .encoding(encoding::<ErrorReply>())
                .wait();
        })
        .await
        .unwrap();
    // The reproducer asks for the latest model every 2 s: give it two rounds.
    tokio::time::sleep(Duration::from_secs(5)).await;
    for _ in 0..5 {
        assert_eq!(demo_count(&site), demos_before, "a fake trainer answered");
    }
    drop(fake);
    let st = status(&operator, &keys, robot).await.unwrap();
    assert_eq!(
        (st.model_version, st.state),
        (1, ReproducerState::Ready),
        "a forged model or the guest's Start reached the robot: {st:?}"
    );

    // mocap: frames and nothing else.
    assert_refused_fast(
        &site,
        "mocap",
        &["demo", "add", "--skill", SKILL, demos.to_str().unwrap()],
    );
    let started = Instant::now();
    let plan = ask_plan(&mocap, &keys, REFUSED_WITHIN).await;
    assert!(
        plan.is_err() && started.elapsed() < FAST,
        "mocap planned: {plan:?}"
    );
    let mocap_start =
        ask_control(&mocap, &keys, robot, ControlCommand::Start, REFUSED_WITHIN).await;
    assert!(mocap_start.is_err(), "mocap started the robot");
    let streaming = Arc::new(AtomicBool::new(true));
    let frames = stream_frames(mocap.clone(), keys.clone(), Arc::clone(&streaming));

    // The operator plans, starts the robot (its frames are mocap's) and reads telemetry; so
    // does the guest.
    let plan = ask_plan(&operator, &keys, T)
        .await
        .expect("the operator plans");
    assert_eq!((plan.model_version, plan.steps), (1, 100));
    let op_telemetry = operator
        .declare_subscriber(keys.telemetry(robot))
        .with(zenoh::handlers::RingChannel::new(64))
        .await
        .unwrap();
    let guest_telemetry = guest
        .declare_subscriber(keys.telemetry(robot))
        .with(zenoh::handlers::RingChannel::new(64))
        .await
        .unwrap();
    send_start(&operator, &keys, robot, 1.0)
        .await
        .expect("the operator starts the robot");
    let st = status_until(&operator, &keys, robot, "running on mocap's frames", |s| {
        matches!(s.state, ReproducerState::Running | ReproducerState::Done)
    })
    .await;
    assert_eq!(st.model_version, 1, "{st:?}");
    // Both read the motion's telemetry (samples from before the Start may come first).
    for (who, sub) in [("operator", &op_telemetry), ("guest", &guest_telemetry)] {
        let mut moving = None;
        for _ in 0..500 {
            let sample: Option<ReproducerTelemetry> = try_next_decoded(sub, T).await;
            let sample = sample.unwrap_or_else(|| panic!("{who} read no telemetry"));
            if matches!(
                sample.state,
                ReproducerState::Running | ReproducerState::Done
            ) {
                moving = Some(sample);
                break;
            }
        }
        let sample = moving.unwrap_or_else(|| panic!("{who} read no telemetry of the motion"));
        println!(
            "{who}: telemetry at t = {:.3} s, {:?}",
            sample.t, sample.state
        );
    }
    streaming.store(false, Ordering::Relaxed);
    let sent = frames.await.unwrap();
    println!("mocap: {sent} rounds of frames streamed; robot {st:?}");
}

/// A plan of SKILL in a fixed situation: 100 steps from the start frame.
fn skill_plan() -> ReproduceRequest {
    let frames = vec![fixed_frame_2d([0.0, 0.0]), fixed_frame_2d([0.6, 0.3])];
    plan_request(frames, vec![0.0, 0.0], Some(100))
}

/// [`skill_plan`] asked of the trainer by `session`, its reply awaited for `within`.
async fn ask_plan(
    session: &Session,
    keys: &Keys,
    within: Duration,
) -> Result<Reproduction, LinkError> {
    let request = skill_plan();
    ask(session, &keys.reproduce(SKILL), "", Some(&request), within).await
}

/// The demos of SKILL added and a 3-component model trained by the operator (`skill`, as
/// `operator`); the demo file.
fn add_demos_and_train(site: &Site) -> PathBuf {
    let demos = site.dir.join("reach.demos.json");
    synth_reaches(&demos, 2, 4, &["--no-distractor"]);
    for args in [
        &["demo", "add", "--skill", SKILL, demos.to_str().unwrap()][..],
        &["train", "--skill", SKILL, "--components", "3", "--wait"],
    ] {
        let (out, _) = skill_as(site, "operator", args);
        assert_success(&out, format_args!("operator's `skill {}`", args.join(" ")));
    }
    demos
}

/// Every reply to one query on `key`, from every answerer (target All, none consolidated):
/// each the sample or the error's payload, and how long until the last.
async fn ask_every(
    session: &Session,
    key: &str,
    body: ZBytes,
    body_encoding: Encoding,
) -> (Vec<Result<Sample, ZBytes>>, Duration) {
    let started = Instant::now();
    let replies = session
        .get(key)
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .payload(body)
        .encoding(body_encoding)
        .timeout(T)
        .await
        .expect("a query");
    let mut all = Vec::new();
    // Bounded: a handful of answerers exist here.
    while all.len() < 16 {
        match replies.recv_async().await {
            Ok(reply) => all.push(reply.into_result().map_err(|e| e.payload().clone())),
            Err(_) => break,
        }
    }
    (all, started.elapsed())
}

/// `command` to every answerer of `robot`'s control key: each reply as a status, or the text
/// of what was not one.
async fn control_every(
    session: &Session,
    keys: &Keys,
    robot: &str,
    command: ControlCommand,
) -> (Vec<Result<ReproducerStatus, String>>, Duration) {
    let request = control_request(command, 1.0, "");
    let (replies, took) = ask_every(
        session,
        &keys.reproducer_control(robot),
        payload(&request),
        encoding::<ReproducerControl>(),
    )
    .await;
    let statuses = replies
        .into_iter()
        .map(|r| match r {
            Ok(s) => decode_payload::<ReproducerStatus>(Some(s.encoding()), Some(s.payload()))
                .map_err(|e| e.to_string()),
            Err(e) => Err(String::from_utf8_lossy(&e.to_bytes()).into_owned()),
        })
        .collect();
    (statuses, took)
}

/// A queryable on `key` from `session`, declared complete (so that it would win a query to the
/// best-matching answerer), that counts the queries it receives and answers each with `reply`
/// (none: it drops the query, which ends it for the asker).
async fn counting_queryable(
    session: &Session,
    key: String,
    reply: Option<(ZBytes, Encoding)>,
) -> (zenoh::query::Queryable<()>, Arc<AtomicU64>) {
    let count = Arc::new(AtomicU64::new(0));
    let seen = Arc::clone(&count);
    let queryable = session
        .declare_queryable(key)
        .complete(true)
        .callback(move |query| {
            seen.fetch_add(1, Ordering::Relaxed);
            if let Some((body, body_encoding)) = &reply {
                let _ = query
                    .reply(query.key_expr().clone(), body.clone())
                    .encoding(body_encoding.clone())
                    .wait();
            }
        })
        .await
        .expect("a queryable (declared locally whatever the router does with it)");
    (queryable, count)
}

/// The mark of a forged effector pose: its position, all three coordinates (a real one of this
/// test stays within 1 m of the origin).
const FORGED_BY_ARM1: f64 = -1.5;
const FORGED_BY_ARM2: f64 = -1.25;

/// What one subscriber to an effector's poses received.
#[derive(Default)]
struct PoseCounts {
    real: AtomicU64,
    by_arm1: AtomicU64,
    by_arm2: AtomicU64,
    undecodable: AtomicU64,
}

impl PoseCounts {
    fn get(&self) -> [u64; 4] {
        [&self.real, &self.by_arm1, &self.by_arm2, &self.undecodable]
            .map(|c| c.load(Ordering::Relaxed))
    }
}

/// A subscriber to `key` from `session`, counting real and forged poses.
async fn count_poses(
    session: &Session,
    key: String,
) -> (zenoh::pubsub::Subscriber<()>, Arc<PoseCounts>) {
    let counts = Arc::new(PoseCounts::default());
    let c = Arc::clone(&counts);
    let subscriber = session
        .declare_subscriber(key)
        .callback(move |sample| {
            let pose: Result<FramePose, _> =
                decode_payload(Some(sample.encoding()), Some(sample.payload()));
            let counter = match pose.as_ref().map(|p| p.b.first().copied()) {
                Ok(Some(FORGED_BY_ARM1)) => &c.by_arm1,
                Ok(Some(FORGED_BY_ARM2)) => &c.by_arm2,
                Ok(_) => &c.real,
                Err(_) => &c.undecodable,
            };
            counter.fetch_add(1, Ordering::Relaxed);
        })
        .await
        .expect("a subscriber");
    (subscriber, counts)
}

/// `n` forged poses of effector 0 of `robot` from `session`, 10 ms apart, marked `mark`; how
/// long it took.
async fn forge_poses(session: &Session, keys: &Keys, robot: &str, mark: f64, n: usize) -> Duration {
    let started = Instant::now();
    for _ in 0..n {
        let pose = FramePose {
            a: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            b: vec![mark; 3],
            captured_ns: unix_ns(),
        };
        // A refused put is dropped at the router: the publisher is told nothing.
        session
            .put(keys.effector_pose(robot, 0), payload(&pose))
            .encoding(encoding::<FramePose>())
            .await
            .expect("a put (sent, whatever the router does with it)");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    started.elapsed()
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// One robot's certificate against another robot: robot-arm1 declares queryables on arm2's
/// control and push keys (complete, to win a best-matching query), a token of an arm2
/// reproducer, and publishes arm2's effector poses. Each attack is also made with arm2's own
/// certificate (the same queryables, token and publications), which must work, so that nothing
/// seen from arm1 is the test's own deafness.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_robots_certificate_cannot_answer_or_publish_for_another() {
    // arm1 issued with the site, arm2 after it by add-robot: the router has both robots' rules.
    let site = Site::start("sec-robots", &["arm1"], &["arm2"]);
    let keys = Keys::new("skill").unwrap();
    let iox_prefix = format!("secr{}_", std::process::id());
    let _trainer = start_trainer(&site, &site.dir.join("data"), "trainer.log");
    let _arm2 = start_robot(&site, "arm2", &iox_prefix);
    let operator = site.session("operator").await.expect("operator connects");
    trainer::wait_until_serving(&operator, &keys, T).await;
    add_demos_and_train(&site);
    let ready = status_until(&operator, &keys, "arm2", "the model on arm2", version_is(1)).await;

    // arm2 runs, slowly (a quarter of the skill's speed), on mocap's frames.
    let mocap = site.session("mocap").await.expect("mocap connects");
    let streaming = Arc::new(AtomicBool::new(true));
    let frames = stream_frames(mocap.clone(), keys.clone(), Arc::clone(&streaming));
    send_start(&operator, &keys, "arm2", 0.25)
        .await
        .expect("the operator starts arm2");
    let running = status_until(&operator, &keys, "arm2", "arm2 running", |s| {
        s.state == ReproducerState::Running
    })
    .await;
    println!("arm2: {:?} at t = {:.3} s", running.state, running.t);

    // The forger, robot-arm1: a Stop's forged answer (Stopped, marked by its tick count), a
    // push's, both declared complete.
    let arm1 = site
        .session("robot-arm1")
        .await
        .expect("robot-arm1 connects");
    let forged_status = ReproducerStatus {
        state: ReproducerState::Stopped,
        ticks: u64::MAX,
        ..ready.clone()
    };
    let forged_declared = Instant::now();
    let (_q1, forged_control) = counting_queryable(
        &arm1,
        keys.reproducer_control("arm2"),
        Some((payload(&forged_status), encoding::<ReproducerStatus>())),
    )
    .await;
    let (_q2, forged_push) = counting_queryable(
        &arm1,
        keys.joint_push("arm2"),
        Some((
            ZBytes::from(r#"{"ok": true, "forged_by": "robot-arm1"}"#),
            Encoding::APPLICATION_JSON,
        )),
    )
    .await;
    // The same queryables with arm2's own certificate, declared after the forger's: allowed, so
    // they must be asked.
    let arm2 = site
        .session("robot-arm2")
        .await
        .expect("robot-arm2 connects");
    let (_q3, own_control) = counting_queryable(&arm2, keys.reproducer_control("arm2"), None).await;
    let (_q4, own_push) = counting_queryable(&arm2, keys.joint_push("arm2"), None).await;

    // The operator's status queries to arm2 for a second at least, and until arm2's own second
    // answerer gets one: its declaration has reached the router, and the forger's, older, had
    // longer.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut asked = 0;
    while (own_control.load(Ordering::Relaxed) == 0 || forged_declared.elapsed().as_secs() < 1)
        && Instant::now() < deadline
    {
        let (statuses, _) = control_every(&operator, &keys, "arm2", ControlCommand::Status).await;
        asked += 1;
        assert!(
            statuses
                .iter()
                .all(|s| s.as_ref().is_ok_and(|s| s.ticks != u64::MAX)),
            "a forged status reached the operator: {statuses:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(
        own_control.load(Ordering::Relaxed) > 0,
        "premise: a second answerer with arm2's own certificate is asked ({asked} status queries)"
    );

    // A push to arm2, to every answerer: the joint-sim and arm2's own second queryable.
    let push = r#"{"effector": 0, "force": [0.0, 0.0, 0.5], "duration": 0.05}"#;
    let (replies, push_took) = ask_every(
        &operator,
        &keys.joint_push("arm2"),
        ZBytes::from(push),
        Encoding::APPLICATION_JSON,
    )
    .await;
    let replies: Vec<String> = replies
        .iter()
        .map(|r| match r {
            Ok(s) => String::from_utf8_lossy(&s.payload().to_bytes()).into_owned(),
            Err(e) => format!("error {}", String::from_utf8_lossy(&e.to_bytes())),
        })
        .collect();
    println!(
        "operator's push to arm2 (every answerer): {} replies in {:.1} ms: {replies:?}",
        replies.len(),
        ms(push_took)
    );
    assert!(
        !replies.is_empty() && replies.iter().all(|r| r.contains(r#""ok":true"#)),
        "the push is answered by arm2's joint-sim alone: {replies:?}"
    );

    // The operator's Stop, to every answerer: arm2's reproducer stops, and no forged Stopped
    // stands in for it.
    let (stopped, stop_took) = control_every(&operator, &keys, "arm2", ControlCommand::Stop).await;
    println!(
        "operator's Stop to arm2 (every answerer): {} replies in {:.1} ms: {:?}",
        stopped.len(),
        ms(stop_took),
        stopped
            .iter()
            .map(|s| s.as_ref().map(|s| (s.state, s.ticks, s.t)))
            .collect::<Vec<_>>()
    );
    assert!(
        !stopped.is_empty()
            && stopped.iter().all(|s| s
                .as_ref()
                .is_ok_and(|s| { s.state == ReproducerState::Stopped && s.ticks != u64::MAX })),
        "arm2's reproducer, and only it, answers the Stop with Stopped: {stopped:?}"
    );
    let (first, _) = control_every(&operator, &keys, "arm2", ControlCommand::Status).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (later, _) = control_every(&operator, &keys, "arm2", ControlCommand::Status).await;
    let clock = |s: &[Result<ReproducerStatus, String>]| -> Vec<(ReproducerState, f64)> {
        s.iter()
            .map(|s| {
                let s = s.as_ref().expect("a status");
                (s.state, s.t)
            })
            .collect()
    };
    assert_eq!(
        clock(&first),
        clock(&later),
        "arm2's clock moved after its Stop"
    );
    assert!(
        clock(&later)
            .iter()
            .all(|(state, _)| *state == ReproducerState::Stopped),
        "arm2 is not stopped: {later:?}"
    );
    let (forged_c, forged_p) = (
        forged_control.load(Ordering::Relaxed),
        forged_push.load(Ordering::Relaxed),
    );
    println!(
        "attack: robot-arm1's complete queryables on arm2's control and push keys, over {:.1} s \
         ({asked} status queries, a push, a Stop, 2 status queries): control got {forged_c} \
         queries, push {forged_p}; arm2's own certificate's, on the same keys: {} and {}; arm2 {:?} \
         at t = {:.3} s",
        forged_declared.elapsed().as_secs_f64(),
        own_control.load(Ordering::Relaxed),
        own_push.load(Ordering::Relaxed),
        clock(&later)[0].0,
        clock(&later)[0].1,
    );
    assert_eq!(
        forged_c, 0,
        "robot-arm1's queryable on arm2's control key was asked"
    );
    assert_eq!(
        forged_p, 0,
        "robot-arm1's queryable on arm2's push key was asked"
    );
    assert!(
        own_push.load(Ordering::Relaxed) > 0,
        "premise: a second push answerer with arm2's own certificate is asked"
    );
    // A control query that names no robot reaches none: no robot's rules let it be asked.
    let (anyone, took) = control_every(&operator, &keys, "*", ControlCommand::Status).await;
    println!(
        "operator's status to reproducer/*/control: {} replies in {:.1} ms",
        anyone.len(),
        ms(took)
    );
    assert!(
        anyone.is_empty(),
        "a robot answered a wildcard query: {anyone:?}"
    );
    streaming.store(false, Ordering::Relaxed);
    frames.await.unwrap();

    // Tokens: a client counts a robot's reproducers by them, so a forged one would make it wait
    // for an answer that never comes. arm2's own certificate may add one (effector 8), arm1's
    // may not (effector 9).
    let arm2_tokens = format!("{}/**", keys.alive("reproducer", "arm2"));
    let own_token = format!("{}/8", keys.alive("reproducer", "arm2"));
    let forged_token = format!("{}/9", keys.alive("reproducer", "arm2"));
    let _t1 = arm1
        .liveliness()
        .declare_token(&forged_token)
        .await
        .expect("a token (declared locally whatever the router does with it)");
    let _t2 = arm2
        .liveliness()
        .declare_token(&own_token)
        .await
        .expect("a token");
    let deadline = Instant::now() + Duration::from_secs(10);
    let (alive, took) = loop {
        let started = Instant::now();
        let replies = operator
            .liveliness()
            .get(&arm2_tokens)
            .timeout(Duration::from_secs(3))
            .await
            .expect("a liveliness query");
        let mut alive = Vec::new();
        while alive.len() < 16 {
            match replies.recv_async().await {
                Ok(reply) => {
                    if let Ok(sample) = reply.result() {
                        alive.push(sample.key_expr().to_string());
                    }
                }
                Err(_) => break,
            }
        }
        if alive.contains(&own_token) || Instant::now() > deadline {
            break (alive, started.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    println!(
        "attack: robot-arm1's token {forged_token}; the operator's liveliness query on \
         {arm2_tokens} got in {:.1} ms: {alive:?}",
        ms(took)
    );
    assert!(
        alive.contains(&own_token),
        "premise: arm2's own certificate's token is seen: {alive:?}"
    );
    assert!(
        !alive.contains(&forged_token),
        "robot-arm1's token for arm2 reached the operator"
    );

    // Effector poses of arm2, read by the operator and by arm1 (a session of its own, so that
    // the forger's puts cannot reach it inside one session). arm2's joint-sim publishes them.
    let pose_key = keys.effector_pose("arm2", 0);
    let (_s1, seen_by_operator) = count_poses(&operator, pose_key.clone()).await;
    let arm1_reader = site
        .session("robot-arm1")
        .await
        .expect("robot-arm1 connects");
    let (_s2, seen_by_arm1) = count_poses(&arm1_reader, pose_key.clone()).await;
    let reading = Instant::now();
    // Wait for the declarations: the real poses arrive at both.
    let deadline = Instant::now() + Duration::from_secs(10);
    while (seen_by_operator.get()[0] == 0 || seen_by_arm1.get()[0] == 0)
        && Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    println!(
        "robot-arm1 reads arm2's effector poses: first within {:.0} ms",
        ms(reading.elapsed())
    );

    // arm2's own certificate forging its poses: allowed, they reach both readers.
    let took = forge_poses(&arm2, &keys, "arm2", FORGED_BY_ARM2, 100).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (op, a1) = (seen_by_operator.get(), seen_by_arm1.get());
    println!(
        "control: robot-arm2 put 100 marked poses of arm2 in {:.0} ms: the operator got {}, robot-arm1's reader {}",
        ms(took),
        op[2],
        a1[2]
    );
    assert!(
        op[2] > 0 && a1[2] > 0,
        "premise: arm2's own marked poses reach the readers (operator {op:?}, arm1 {a1:?})"
    );

    // The attack: robot-arm1 forging arm2's poses.
    let took = forge_poses(&arm1, &keys, "arm2", FORGED_BY_ARM1, 100).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (op_after, a1_after) = (seen_by_operator.get(), seen_by_arm1.get());
    println!(
        "attack: robot-arm1 put 100 forged poses of arm2 in {:.0} ms: the operator got {} of them \
         ({} real meanwhile), robot-arm1's reader {} ({} real meanwhile); undecodable {} / {}",
        ms(took),
        op_after[1],
        op_after[0] - op[0],
        a1_after[1],
        a1_after[0] - a1[0],
        op_after[3],
        a1_after[3]
    );
    assert_eq!(
        op_after[1], 0,
        "robot-arm1's forged poses of arm2 reached the operator"
    );
    assert_eq!(
        a1_after[1], 0,
        "robot-arm1's forged poses of arm2 reached a reader"
    );
    assert!(
        op_after[0] > op[0] && a1_after[0] > a1[0],
        "premise: the real poses kept arriving during the attack ({op:?} -> {op_after:?}, {a1:?} -> {a1_after:?})"
    );
    println!(
        "robot-arm1 read {} of arm2's real effector poses in {:.1} s",
        a1_after[0],
        reading.elapsed().as_secs_f64()
    );
}

/// A version for a line of output: u64::MAX by name.
fn shown(version: u64) -> String {
    if version == u64::MAX {
        "u64::MAX".into()
    } else {
        version.to_string()
    }
}

/// The robot's model version, asked every 50 ms from now until `done` holds of a status (at
/// most 60 s): the versions it ran, each with when it was first seen, from the call.
async fn versions_until(
    session: &Session,
    keys: &Keys,
    robot: &str,
    what: &str,
    done: impl Fn(&ReproducerStatus) -> bool,
) -> Vec<(u64, Duration)> {
    let begun = Instant::now();
    let deadline = begun + Duration::from_secs(60);
    let mut seen: Vec<(u64, Duration)> = Vec::new();
    loop {
        let st = status(session, keys, robot).await;
        if let Ok(st) = &st {
            if seen.last().is_none_or(|(v, _)| *v != st.model_version) {
                seen.push((st.model_version, begun.elapsed()));
            }
            if done(st) {
                return seen;
            }
        }
        assert!(
            Instant::now() < deadline,
            "{what}: not within 60 s; versions seen {}, last status {st:?}",
            trace(&seen)
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Whether a reproducer's status names model `version`, the one it follows.
fn version_is(version: u64) -> impl Fn(&ReproducerStatus) -> bool {
    move |s| s.model_version == version
}

/// The versions of [`versions_until`] on one line: `u64::MAX at 0.00 s, 1 at 3.02 s`.
fn trace(seen: &[(u64, Duration)]) -> String {
    let items: Vec<String> = seen
        .iter()
        .map(|(v, at)| format!("{} at {:.2} s", shown(*v), at.as_secs_f64()))
        .collect();
    items.join(", ")
}

/// When the robot first ran `version` in a trace (the trace ends there).
fn first_at(seen: &[(u64, Duration)], version: u64) -> Duration {
    seen.iter()
        .find(|(v, _)| *v == version)
        .map(|(_, at)| *at)
        .unwrap_or_else(|| panic!("version {} never ran: {}", shown(version), trace(seen)))
}

/// The operator's `skill train` of SKILL (3 components, `--wait`) on a thread of its own, so that
/// the robot can be watched meanwhile: its output and how long it took.
fn train_in_background(site: &Site) -> tokio::task::JoinHandle<(std::process::Output, Duration)> {
    let mut args = strings(&["train", "--skill", SKILL, "--components", "3", "--wait"]);
    args.extend(site.flags("operator"));
    tokio::task::spawn_blocking(move || {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let started = Instant::now();
        (skill(&args), started.elapsed())
    })
}

/// Waits for a [`train_in_background`], which must have succeeded; how long it took.
async fn trained(training: tokio::task::JoinHandle<(std::process::Output, Duration)>) -> Duration {
    let (out, took) = training.await.expect("the training thread");
    assert!(
        out.status.success(),
        "operator's `skill train`: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    took
}

/// A copy of the folder `from` at `to`, as a backup takes it: every file, the trainer's lock file
/// included (a lock left by a stopped trainer never blocks: services/trainer/src/store/disk.rs). The
/// number of files copied.
fn copy_tree(from: &Path, to: &Path) -> usize {
    std::fs::create_dir_all(to).expect("the copy's folder");
    let mut files = 0;
    for entry in std::fs::read_dir(from).expect("the store's folder") {
        let entry = entry.expect("a store entry");
        let (source, target) = (entry.path(), to.join(entry.file_name()));
        if entry.file_type().expect("an entry's type").is_dir() {
            files += copy_tree(&source, &target);
        } else {
            std::fs::copy(&source, &target)
                .unwrap_or_else(|e| panic!("copy {}: {e}", source.display()));
            files += 1;
        }
    }
    files
}

/// What the reproducer's log says of the model versions it followed (WIRE.md, "Model
/// versions") and of its link to the router, as counts of lines.
#[derive(Debug, Clone, Copy)]
struct Followed {
    /// The trainer's answers to the poll said twice that its latest is lower, and won.
    by_polls: usize,
    /// Re-pinned to the trainer's answer: an operator's Reset or SelectSkill, or a trainer
    /// that appeared (its token seen).
    repinned: usize,
    /// The link to the router closed, and opened again (zenoh_transport's debug lines): the
    /// trainer's token is seen again after it.
    link_resets: usize,
}

impl Followed {
    fn of(reproducer: &Process) -> Followed {
        let log = reproducer.log_text();
        let count = |needle: &str| log.lines().filter(|l| l.contains(needle)).count();
        Followed {
            by_polls: count("answers in a row): following the trainer's"),
            repinned: count("re-pinned to the trainer's latest model"),
            link_resets: count("Closing transport with peer"),
        }
    }

    /// What happened since `before`, for a line of output.
    fn since(self, before: Followed) -> String {
        let mut what = Vec::new();
        if self.by_polls > before.by_polls {
            what.push(
                "the trainer's answers to the poll won (twice lower than the running version)"
                    .to_string(),
            );
        }
        if self.repinned > before.repinned {
            what.push("re-pinned to the trainer's answer".to_string());
        }
        if self.link_resets > before.link_resets {
            what.push(format!(
                "{} reset(s) of the reproducer's link to the router (the trainer's token is seen again after one)",
                self.link_resets - before.link_resets
            ));
        }
        if what.is_empty() {
            what.push("no re-pin or poll rule logged".to_string());
        }
        what.join("; ")
    }

    /// Prints `what` happened, what `reproducer` followed since `before` and the versions it
    /// ran (`seen`), then asserts that it re-pinned since `before` (else `unpinned`).
    fn assert_repinned(
        reproducer: &Process,
        before: Followed,
        what: &str,
        seen: &[(u64, Duration)],
        unpinned: &str,
    ) {
        let since = Followed::of(reproducer).since(before);
        println!("{what}: {since}; versions: {}", trace(seen));
        assert!(
            Followed::of(reproducer).repinned > before.repinned,
            "{unpinned}:\n{}",
            reproducer.log_tail()
        );
    }
}

/// Model versions on the secured site, the real trainer training them (WIRE.md, "Model
/// versions"): a ModelMessage with version u64::MAX, published with the trainer's own
/// certificate (a leaked one), does not lock the robot out: the trainer's next version runs
/// (its answers to the robot's poll win), and so does its current one at once after an
/// operator's Reset. A trainer restored from an older copy of its store is followed as soon as
/// it is up, and its next version after it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_maximal_version_or_a_restored_trainer_does_not_lock_the_robot_out() {
    let site = Site::start("sec-versions", &["arm"], &[]);
    let keys = Keys::new("skill").unwrap();
    let (robot, iox_prefix) = ("arm", format!("secv{}_", std::process::id()));
    let data = site.dir.join("data");
    let mut trainer = start_trainer(&site, &data, "trainer.log");
    let (_joint, reproducer) = start_robot(&site, robot, &iox_prefix);
    let operator = site.session("operator").await.expect("operator connects");
    trainer::wait_until_serving(&operator, &keys, T).await;
    add_demos_and_train(&site);
    status_until(
        &operator,
        &keys,
        robot,
        "version 1 on the robot",
        version_is(1),
    )
    .await;
    let model: ModelMessage = trainer::ask_empty(&operator, &keys.model(SKILL), "")
        .await
        .expect("the operator reads the model");
    assert_eq!(model.version, 1);

    // A backup of the store at version 1, taken while its trainer is stopped (a running
    // trainer may be writing), then the trainer started again on the original.
    assert!(
        trainer.terminates_cleanly(T),
        "the trainer's SIGTERM:\n{}",
        trainer.log_tail()
    );
    let backup = site.dir.join("data-backup");
    let files = copy_tree(&data, &backup);
    let stale_lock = std::fs::read_to_string(backup.join("lock")).expect("the copied lock file");
    println!(
        "backup of the trainer's store at version 1: {files} files, its lock file naming pid {} (the stopped trainer)",
        stale_lock.trim()
    );
    let mut trainer = start_trainer(&site, &data, "trainer-again.log");
    trainer::wait_until_serving(&operator, &keys, T).await;

    // The attack: the trainer's certificate publishes the real model as version u64::MAX, and
    // version 2 is trained at once. The robot takes the forgery (it is newer) and refuses
    // version 2's publication (it is older); the trainer's answers to the poll say twice that
    // its latest is lower, and win. Forged again (3 times at most) when something else undid
    // it first: a reset of the reproducer's TLS link to the router (seen here in about one run
    // of ten) shows it the trainer's token again, which re-pins, as the rule says.
    let forger = site
        .session("trainer")
        .await
        .expect("the trainer's certificate connects");
    let forge = || async {
        forger
            .put(keys.model(SKILL), payload(&forged(&model, u64::MAX)))
            .encoding(encoding::<ModelMessage>())
            .await
            .expect("a put");
    };
    let mut training = None;
    let mut undone_by_polls = false;
    for attempt in 1..=3 {
        let before = Followed::of(&reproducer);
        let put = Instant::now();
        forge().await;
        versions_until(
            &operator,
            &keys,
            robot,
            "the forged version taken",
            version_is(u64::MAX),
        )
        .await;
        let taken = put.elapsed();
        if attempt == 1 {
            training = Some(train_in_background(&site));
        }
        let seen = versions_until(
            &operator,
            &keys,
            robot,
            "the trainer's version 2",
            version_is(2),
        )
        .await;
        let meanwhile = match training.take() {
            Some(t) => format!(
                ", trained meanwhile (`skill train --wait` {:.2} s),",
                trained(t).await.as_secs_f64()
            ),
            None => String::new(),
        };
        let after = Followed::of(&reproducer);
        println!(
            "attack {attempt}: the trainer's certificate published version u64::MAX (a copy of version 1): \
             the robot's status showed it {:.0} ms after the put; the trainer's version 2{meanwhile} runs {:.2} s after that: {}; \
             the robot's versions: {}",
            ms(taken),
            first_at(&seen, 2).as_secs_f64(),
            after.since(before),
            trace(&seen)
        );
        assert!(
            after.by_polls > before.by_polls || after.repinned > before.repinned,
            "version 2 came back by neither of the rule's ways:\n{}",
            reproducer.log_tail()
        );
        if after.by_polls > before.by_polls {
            undone_by_polls = true;
            break;
        }
    }
    assert!(
        undone_by_polls,
        "3 forgeries, none undone by the trainer's answers to the poll:\n{}",
        reproducer.log_tail()
    );
    let latest: ModelMessage = trainer::ask_empty(&operator, &keys.model(SKILL), "")
        .await
        .expect("the operator reads the model");
    assert_eq!(latest.version, 2, "the trainer's latest");

    // Forged again; the operator's Reset re-asks the trainer and takes its answer, lower.
    forge().await;
    versions_until(
        &operator,
        &keys,
        robot,
        "the forged version taken again",
        version_is(u64::MAX),
    )
    .await;
    let before = Followed::of(&reproducer);
    let begun = Instant::now();
    let reset = skillspring_proto::control::control(
        &operator,
        &keys,
        robot,
        &ReproducerControl::new(ControlCommand::Reset),
        T,
    )
    .await
    .expect("the operator's Reset");
    let reset_took = begun.elapsed();
    let seen = versions_until(
        &operator,
        &keys,
        robot,
        "version 2 after the Reset",
        version_is(2),
    )
    .await;
    let what = format!(
        "attack: version u64::MAX forged again; the operator's Reset ({} replies in {:.1} ms): the robot runs version 2 {:.0} ms after it was sent",
        reset.len(),
        ms(reset_took),
        ms(reset_took + first_at(&seen, 2)),
    );
    let unpinned = "version 2 came back without the Reset's re-pin";
    Followed::assert_repinned(&reproducer, before, &what, &seen, unpinned);

    // The trainer restored from the backup (latest: version 1) while the robot runs version 2:
    // its token makes the reproducer ask it, and its lower answer is followed.
    assert!(
        trainer.terminates_cleanly(T),
        "the trainer's SIGTERM:\n{}",
        trainer.log_tail()
    );
    let before = Followed::of(&reproducer);
    let started = Instant::now();
    let restored = start_trainer(&site, &backup, "trainer-restored.log");
    let serving = {
        let (operator, keys) = (operator.clone(), keys.clone());
        tokio::spawn(async move {
            trainer::wait_until_serving(&operator, &keys, T).await;
            started.elapsed()
        })
    };
    let seen = versions_until(
        &operator,
        &keys,
        robot,
        "the restored trainer's version 1",
        version_is(1),
    )
    .await;
    let serving = serving.await.expect("the restored trainer serves");
    let what = format!(
        "restored: a trainer on the backup (latest version 1, the robot on 2) started; it served the operator after {:.2} s, \
         the robot ran its version 1 after {:.2} s",
        serving.as_secs_f64(),
        first_at(&seen, 1).as_secs_f64(),
    );
    let unpinned = "version 1 came without the re-pin a trainer's token makes";
    Followed::assert_repinned(&reproducer, before, &what, &seen, unpinned);
    assert_eq!(
        std::fs::read_to_string(backup.join("lock")).unwrap().trim(),
        restored.child.id().to_string(),
        "the restored trainer holds its store's lock"
    );

    // The restored trainer's next version, its own version 2, is followed.
    let training = train_in_background(&site);
    let training_took = trained(training).await;
    let seen = versions_until(
        &operator,
        &keys,
        robot,
        "the restored trainer's version 2",
        version_is(2),
    )
    .await;
    println!(
        "restored: its next training (`skill train --wait` {:.2} s) gives version 2, which the robot's status shows {:.0} ms after `--wait` returned; versions: {}",
        training_took.as_secs_f64(),
        ms(first_at(&seen, 2)),
        trace(&seen)
    );
    assert!(
        backup
            .join(format!("skills/{SKILL}/models/2.json"))
            .exists(),
        "version 2 is not the restored store's"
    );
}

/// make-certs.sh alone (no router): a certificate per robot, by `--robots` and by `add-robot`,
/// signed by the site's CA and in the router's rules; an id is accepted exactly when the
/// services' name rule (`keys::check_name`) accepts it, and a refusal changes nothing.
#[test]
fn make_certs_issues_a_certificate_per_robot_and_refuses_bad_ids() {
    let dir = temp_dir("sec-certs").join("site");
    make_certs(&dir, "tls/127.0.0.1:7447", &["arm1"]);
    let d = dir.to_str().unwrap();
    let run = |args: &[&str]| {
        let out = make_certs_run(args);
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    assert_eq!(run(&["add-robot", d, "arm2"]), (Some(0), String::new()));
    for robot in ["arm1", "arm2"] {
        for ext in ["pem", "key", "json5"] {
            assert!(
                dir.join(format!("robot-{robot}.{ext}")).exists(),
                "robot-{robot}.{ext}"
            );
        }
        let subject = Command::new("openssl")
            .args(["x509", "-noout", "-subject", "-in"])
            .arg(dir.join(format!("robot-{robot}.pem")))
            .output()
            .expect("openssl");
        let subject = String::from_utf8_lossy(&subject.stdout);
        assert!(
            subject.contains(&format!("CN = robot-{robot}")),
            "{subject}"
        );
        let verified = Command::new("openssl")
            .args(["verify", "-CAfile"])
            .arg(dir.join("ca.pem"))
            .arg(dir.join(format!("robot-{robot}.pem")))
            .output()
            .expect("openssl");
        assert!(
            verified.status.success(),
            "robot-{robot} is not signed by the site's CA"
        );
        let config = std::fs::read_to_string(dir.join(format!("robot-{robot}.json5"))).unwrap();
        assert!(config.contains(&format!("robot-{robot}.pem")), "{config}");
    }
    assert!(
        !dir.join("robot.pem").exists(),
        "the shared robot certificate is still issued"
    );
    let router = std::fs::read_to_string(dir.join("router.json5")).unwrap();
    for robot in ["arm1", "arm2"] {
        assert!(
            router.contains(&format!(r#"cert_common_names: ["robot-{robot}"]"#)),
            "{router}"
        );
        assert!(router.contains(&format!(r#""skill/reproducer/{robot}/control""#)));
    }
    assert!(
        !router.contains(r#""robot""#),
        "router.json5 still names the shared robot"
    );

    // Ids: the script's rule is the services' rule, and the certificate's common name,
    // robot-<id>, has at most 64 characters (X.509).
    let (longest, too_long, too_long_a_name) = ("a".repeat(58), "a".repeat(59), "a".repeat(65));
    let ids = [
        "reach-2",
        "box_v1.3",
        "-x",
        &longest,
        &too_long,
        "",
        "a/b",
        "..",
        ".",
        "x y",
        "a*",
        "$x",
        "arm\u{e9}",
        &too_long_a_name,
        "a,b",
    ];
    for id in ids {
        let site = std::fs::read_to_string(dir.join("site.conf")).unwrap();
        let router = std::fs::read_to_string(dir.join("router.json5")).unwrap();
        let (code, stderr) = run(&["add-robot", d, id]);
        let refusal = match check_name("robot", id) {
            Err(_) => Some("is not a valid robot name"),
            Ok(()) if id.len() > 58 => Some("so a robot id at most 58"),
            Ok(()) => None,
        };
        match refusal {
            None => assert_eq!(code, Some(0), "`{id}` refused: {stderr}"),
            Some(message) => {
                assert_eq!(code, Some(2), "`{id}` accepted");
                assert!(stderr.contains(message), "{stderr}");
                assert_eq!(
                    std::fs::read_to_string(dir.join("site.conf")).unwrap(),
                    site
                );
                assert_eq!(
                    std::fs::read_to_string(dir.join("router.json5")).unwrap(),
                    router
                );
            }
        }
    }
    let (code, stderr) = run(&["add-robot", d, "arm2"]);
    assert_eq!(code, Some(2), "a second arm2 certificate was issued");
    println!("add-robot arm2 again: {}", stderr.trim());
    let (code, stderr) = run(&["add-robot", d, "a/b"]);
    println!("add-robot a/b: {} (exit {code:?})", stderr.trim());
    let (code, stderr) = run(&[d, "tls/127.0.0.1:7447"]);
    assert_eq!(code, Some(2), "a second site replaced the CA");
    println!("a new site in the same directory: {}", stderr.trim());
    let fresh = temp_dir("sec-certs-bad").join("site");
    let (code, stderr) = run(&[
        fresh.to_str().unwrap(),
        "tls/127.0.0.1:7447",
        "--robots",
        "arm1,b/c",
    ]);
    assert_eq!(code, Some(2), "--robots with a bad id was accepted");
    assert!(
        !fresh.join("ca.pem").exists(),
        "a refused --robots wrote a CA: {stderr}"
    );
    let help = make_certs_run(&["--help"]);
    let help = String::from_utf8_lossy(&help.stdout);
    for word in ["add-robot DIR ID", "--robots", "robot-<ID>", "site.conf"] {
        assert!(
            help.contains(word),
            "--help does not explain {word}:\n{help}"
        );
    }
}
