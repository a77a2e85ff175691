//! A secured site on loopback: `deploy/secure/make-certs.sh` makes its CA, certificates and
//! configs, `deploy/router.sh` runs its router (mutual TLS, access control by certificate
//! common name), and the trainer, a joint-sim and a reproducer join it with their roles'
//! certificates. Each role is then tried at what it may do and at what it may not; a refused
//! request must fail at once, not at its timeout.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, encoding, payload, Endpoints, LinkError};
use skillspring_proto::wire::*;
use skillspring_test_support::messages::fixed_frame_2d;
use skillspring_test_support::session::{control, control_request, try_next_decoded};
use skillspring_test_support::*;
use zenoh::{Session, Wait};

const T: Duration = Duration::from_secs(20);
/// A refused query ends with the router's final (no reply) in milliseconds; this bound only
/// tells "refused at once" from "waited out the 30 s timeout".
const FAST: Duration = Duration::from_secs(10);
const SKILL: &str = "reach";

/// A site: its certificates and configs, and its router.
struct Site {
    dir: PathBuf,
    endpoint: String,
    port: u16,
    router: Process,
}

impl Site {
    /// Certificates for a router on a free loopback port, and the router, running.
    fn start(name: &str) -> Site {
        let dir = temp_dir(name);
        let port = free_port();
        let endpoint = format!("tls/127.0.0.1:{port}");
        make_certs(&dir.join("certs"), &endpoint);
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
    let site = Site::start("sec-connect");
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
    make_certs(&other, &site.endpoint);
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

/// The robot side of the site: a joint-sim and a reproducer of `robot`, as `robot`.
fn start_robot(site: &Site, robot: &str, iox_prefix: &str) -> (Process, Process) {
    let joint = spawn_joint_sim(
        robot,
        iox_prefix,
        &[
            &site.flags("robot")[..],
            &strings(&["--start", "0,0,0", "--watchdog", "20"]),
        ]
        .concat()
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>(),
        &site.dir.join("joint.log"),
    );
    let mut args = robot_args(robot, iox_prefix, &["--skill", SKILL]);
    args.extend(site.flags("robot"));
    let reproducer = Process::spawn_logging(
        "skillspring-reproducer",
        &args,
        &site.dir.join("reproducer.log"),
        "info",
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
    assert!(
        out.status.success(),
        "operator's demo ls: {}",
        String::from_utf8_lossy(&out.stderr)
    );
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
    control(
        session,
        keys,
        robot,
        &control_request(ControlCommand::Status, 1.0, ""),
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
    let site = Site::start("sec-roles");
    let keys = Keys::new("skill").unwrap();
    let (robot, iox_prefix) = ("arm", format!("sec{}_", std::process::id()));
    let data = site.dir.join("data");
    let mut trainer_args = strings(&["--data-dir", data.to_str().unwrap()]);
    trainer_args.extend(site.flags("trainer"));
    let _trainer = Process::spawn_logging(
        "skillspring-trainer",
        &trainer_args,
        &site.dir.join("trainer.log"),
        "info",
    );
    let _robot = start_robot(&site, robot, &iox_prefix);
    let operator = site.session("operator").await.expect("operator connects");
    trainer::wait_until_serving(&operator, &keys, T).await;

    // The operator does the whole job: demos in, training, the model on the robot.
    let demos = site.dir.join("reach.demos.json");
    skill_ok(&[
        "synth",
        "--dim",
        "2",
        "--demos",
        "4",
        "--no-distractor",
        "-o",
        demos.to_str().unwrap(),
    ]);
    let (out, _) = skill_as(
        &site,
        "operator",
        &["demo", "add", "--skill", SKILL, demos.to_str().unwrap()],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (out, _) = skill_as(
        &site,
        "operator",
        &["train", "--skill", SKILL, "--components", "3", "--wait"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let demos_before = demo_count(&site);
    assert_eq!(demos_before, 4);
    let st = status_until(
        &operator,
        &keys,
        robot,
        "the trainer's model on the robot",
        |s| s.model_version == 1,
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
    let start = control(
        &guest,
        &keys,
        robot,
        &control_request(ControlCommand::Start, 1.0, ""),
        Duration::from_secs(30),
    )
    .await;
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
    let plan = ask::<ReproduceRequest, Reproduction>(
        &mocap,
        &keys.reproduce(SKILL),
        "",
        Some(&plan_request()),
        Duration::from_secs(30),
    )
    .await;
    assert!(
        plan.is_err() && started.elapsed() < FAST,
        "mocap planned: {plan:?}"
    );
    let mocap_start = control(
        &mocap,
        &keys,
        robot,
        &control_request(ControlCommand::Start, 1.0, ""),
        Duration::from_secs(30),
    )
    .await;
    assert!(mocap_start.is_err(), "mocap started the robot");
    let streaming = Arc::new(AtomicBool::new(true));
    let frames = stream_frames(mocap.clone(), keys.clone(), Arc::clone(&streaming));

    // The operator plans, starts the robot (its frames are mocap's) and reads telemetry; so
    // does the guest.
    let plan: Reproduction = ask(
        &operator,
        &keys.reproduce(SKILL),
        "",
        Some(&plan_request()),
        T,
    )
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
    control(
        &operator,
        &keys,
        robot,
        &control_request(ControlCommand::Start, 1.0, ""),
        T,
    )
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
fn plan_request() -> ReproduceRequest {
    ReproduceRequest {
        version: 0,
        frames: vec![fixed_frame_2d([0.0, 0.0]), fixed_frame_2d([0.6, 0.3])],
        input_dim: 0,
        input: vec![],
        x0: vec![0.0, 0.0],
        dt: None,
        steps: Some(100),
        stiffness: StiffnessKind::Constant,
        kp_min: None,
        kp_max: None,
        covariance: CovarianceKind::MomentMatched,
        samples: 0,
        seed: 0,
        noise_correlation: None,
    }
}
