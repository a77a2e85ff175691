//! The live fuzz target: a trainer, a reproducer and a joint-sim as processes on loopback, and
//! mutated golden messages and random bytes sent to every key of WIRE.md. Every query must be
//! answered (a reply or an error reply), every service must keep answering and stay up, and a
//! real training must still complete afterwards.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, decode_payload, encoding, LinkError};
use skillspring_proto::wire::*;
use skillspring_proto::TrainingSettings;
use zenoh::bytes::Encoding;

use crate::fuzz::{golden_seeds, Mutator, Tally};
use crate::session::client;
use crate::trainer::{add_demos_with, wait_until_serving, Trainer};
use crate::{free_port, robot_args, spawn_joint_sim, temp_dir, Process};

/// The three services of one robot, with small limits so that hostile payloads reach them.
pub struct Services {
    pub trainer: Trainer,
    pub reproducer: Process,
    pub joint: Process,
    pub dir: PathBuf,
    pub robot: String,
    pub skill: String,
}

/// Payload limits the fuzzed trainer runs with (its defaults are MiBs).
pub const FUZZ_MAX_BYTES: usize = 64 << 10;

impl Services {
    pub fn start(name: &str) -> Services {
        let dir = temp_dir(name);
        let limit = FUZZ_MAX_BYTES.to_string();
        let trainer = Trainer::start(
            free_port(),
            &dir.join("data"),
            &[
                "--max-demo-bytes",
                &limit,
                "--max-request-bytes",
                &limit,
                "--max-queries-in-flight",
                "8",
                "--max-demos-per-skill",
                "50",
                // Above the ~1000 skill names the mutator makes: the real training afterwards
                // needs a new skill (tests/trainer.rs checks this limit on its own).
                "--max-skills",
                "2000",
            ],
        );
        let robot = "fuzzarm".to_string();
        let prefix = format!("sklf{}_", std::process::id());
        let joint = spawn_joint_sim(
            &robot,
            &prefix,
            &[
                "--connect",
                &trainer.endpoint,
                "--listen",
                "tcp/127.0.0.1:0",
            ],
            &dir.join("joint.log"),
        );
        let reproducer = Process::spawn(
            "skillspring-reproducer",
            &robot_args(
                &robot,
                &prefix,
                &[
                    "--skill",
                    "fuzz",
                    "--connect",
                    &trainer.endpoint,
                    "--frame",
                    "goal=stream",
                ],
            ),
            &dir.join("reproducer.log"),
        );
        Services {
            trainer,
            reproducer,
            joint,
            dir,
            robot,
            skill: "fuzz".into(),
        }
    }

    /// The service that exited, if any.
    pub fn dead(&mut self) -> Option<String> {
        for p in [
            &mut self.trainer.process,
            &mut self.reproducer,
            &mut self.joint,
        ] {
            if let Some(status) = p.exited() {
                return Some(format!("{} exited: {status}", p.name));
            }
        }
        None
    }

    pub fn logs(&self) -> String {
        let read = |f: &str| std::fs::read_to_string(self.dir.join(f)).unwrap_or_default();
        format!(
            "--- trainer\n{}\n--- reproducer\n{}\n--- joint-sim\n{}",
            tail(&self.trainer.log_text()),
            tail(&read("reproducer.log")),
            tail(&read("joint.log"))
        )
    }
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(20)..].join("\n")
}

/// Where a payload goes.
#[derive(Clone, Copy)]
enum Kind {
    Query,
    Put,
}

/// The key a payload goes to, from the keys, the skill, the robot and the mutator (which may
/// spoil the names in it).
type KeyFn = fn(&Keys, &str, &str, &mut Mutator) -> String;

struct Target {
    key: KeyFn,
    kind: Kind,
    /// The golden message mutated for it (None: JSON push).
    seed: Option<&'static str>,
    schema: &'static str,
}

impl Target {
    /// A target for message `M`: its golden file (named as in its schema,
    /// `skillspring/<Name>/<version>`) is the seed, its schema the encoding's.
    fn of<M: Message>(kind: Kind, key: KeyFn) -> Target {
        let name = M::SCHEMA
            .split('/')
            .nth(1)
            .expect("a schema skillspring/<Name>/<version>");
        Target {
            key,
            kind,
            seed: Some(name),
            schema: M::SCHEMA,
        }
    }
}

fn name(m: &mut Mutator, normal: &str) -> String {
    // Mostly the real name; sometimes another valid one, too long, or with a dot.
    match m.below(8) {
        0 => format!("s{}", m.below(1000)),
        1 => "x".repeat(65),
        2 => ".".into(),
        _ => normal.to_string(),
    }
}

fn id(m: &mut Mutator) -> String {
    [
        "1",
        "0",
        "18446744073709551615",
        "99999999999999999999",
        "-1",
        "abc",
    ][m.below(6)]
    .into()
}

fn targets() -> Vec<Target> {
    use Kind::{Put, Query};
    vec![
        Target::of::<DemoUpload>(Query, |k, s, _, m| k.demo_add(&name(m, s))),
        Target::of::<DemoList>(Query, |k, s, _, m| k.demo_list(&name(m, s))),
        Target::of::<DemoDeleted>(Query, |k, s, _, m| {
            format!("{}/demos/{}/get/{}", k.prefix(), name(m, s), id(m))
        }),
        Target::of::<DemoDeleted>(Query, |k, s, _, m| {
            format!("{}/demos/{}/delete/{}", k.prefix(), name(m, s), id(m))
        }),
        // Deletes are put back from the trash here, hostile payloads and ids alike.
        Target::of::<DemoDeleted>(Query, |k, s, _, m| {
            format!("{}/demos/{}/restore/{}", k.prefix(), name(m, s), id(m))
        }),
        Target::of::<TrainRequest>(Query, |k, s, _, m| k.train(&name(m, s))),
        Target::of::<CancelRequest>(Query, |k, s, _, m| k.train_cancel(&name(m, s))),
        Target::of::<JobList>(Query, |k, s, _, m| k.train_jobs(&name(m, s))),
        Target::of::<ModelMessage>(Query, |k, s, _, m| k.model(&name(m, s))),
        Target::of::<ReproduceRequest>(Query, |k, s, _, m| k.reproduce(&name(m, s))),
        Target::of::<ModelMessage>(Put, |k, s, _, m| k.model(&name(m, s))),
        Target::of::<FramePose>(Put, |k, s, _, m| {
            let frame = ["goal", "start", "other"][m.below(3)];
            k.frame(&name(m, s), &name(m, frame))
        }),
        // The real robot: a query for a robot nobody runs has no answerer, rightly.
        Target::of::<ReproducerControl>(Query, |k, _, r, _| k.reproducer_control(r)),
        Target {
            key: |k, _, r, _| k.joint_push(r),
            kind: Query,
            seed: None,
            schema: "",
        },
    ]
}

const PUSH: &[u8] = br#"{"effector": 0, "force": [0.0, 1.0, 0.0], "duration": 0.01}"#;

fn code_name(code: ErrorCode) -> &'static str {
    match code {
        ErrorCode::BadRequest => "BadRequest",
        ErrorCode::NotFound => "NotFound",
        ErrorCode::Conflict => "Conflict",
        ErrorCode::TooLarge => "TooLarge",
        ErrorCode::Unavailable => "Unavailable",
        ErrorCode::Internal => "Internal",
    }
}

/// Sends one query and names its outcome; `None` when nothing answered in time.
async fn query(
    session: &zenoh::Session,
    key: &str,
    bytes: Vec<u8>,
    enc: Encoding,
) -> Option<String> {
    let replies = match session
        .get(key)
        .payload(bytes)
        .encoding(enc)
        .timeout(Duration::from_secs(5))
        .await
    {
        Ok(r) => r,
        // zenoh refused the selector itself (not a service's doing).
        Err(_) => return Some("refused by zenoh".into()),
    };
    let reply = replies.recv_async().await.ok()?;
    Some(match reply.result() {
        Ok(_) => "ok".into(),
        Err(e) => {
            match decode_payload::<ErrorReply>(Some(e.encoding()), Some(e.payload())) {
                Ok(r) => code_name(r.code).into(),
                // joint-sim's push replies are JSON with the same codes.
                Err(_) => {
                    match serde_json::from_slice::<serde_json::Value>(&e.payload().to_bytes())
                        .ok()
                        .and_then(|v| v.get("code")?.as_str().map(str::to_string))
                    {
                        Some(code) => code,
                        None => format!(
                            "unexpected error reply: {}",
                            String::from_utf8_lossy(&e.payload().to_bytes())
                        ),
                    }
                }
            }
        }
    })
}

/// Checks that each service answers a well-formed query; the names of those that do not.
pub async fn unanswered(session: &zenoh::Session, keys: &Keys, robot: &str) -> Vec<&'static str> {
    let t = Duration::from_secs(5);
    let mut silent = Vec::new();
    let trainer = ask::<DemoList, DemoList>(session, &keys.demo_list("probe"), "", None, t).await;
    if matches!(
        trainer,
        Err(LinkError::NoReply { .. } | LinkError::NoAnswer { .. } | LinkError::Zenoh { .. })
    ) {
        silent.push("trainer");
    }
    let control = ReproducerControl {
        time_scale: 1.0,
        ..ReproducerControl::new(ControlCommand::Status)
    };
    let status = ask::<_, ReproducerStatus>(
        session,
        &keys.reproducer_control(robot),
        "",
        Some(&control),
        t,
    )
    .await;
    if status.is_err() {
        silent.push("reproducer");
    }
    // A push for an effector the robot does not have: refused, but answered.
    let joint = query(
        session,
        &keys.joint_push(robot),
        br#"{"effector": 99, "force": [0, 0, 0], "duration": 0.01}"#.to_vec(),
        Encoding::APPLICATION_JSON,
    )
    .await;
    if joint.is_none() {
        silent.push("joint-sim");
    }
    silent
}

/// Sends mutated payloads to every key for `duration` (at most `max_runs`), checking every 200
/// that all three services still answer. Failures name the payload count and what broke.
pub async fn live_target(
    services: &mut Services,
    session: &zenoh::Session,
    seed: u64,
    duration: Duration,
    max_runs: u64,
) -> Tally {
    let keys = Keys::new("skill").unwrap();
    let seeds = golden_seeds();
    let mut m = Mutator::new(seed, seeds.clone());
    let targets = targets();
    let mut tally = Tally::default();
    let start = Instant::now();
    let (skill, robot) = (services.skill.clone(), services.robot.clone());
    while tally.tried < max_runs && start.elapsed() < duration {
        let t = &targets[tally.tried as usize % targets.len()];
        let base: &[u8] = match t.seed {
            Some(name) => &seeds.iter().find(|(n, _)| n == name).unwrap().1,
            None => PUSH,
        };
        let bytes = match m.below(200) {
            // Now and then a payload over the limit.
            0 => vec![0xa5; FUZZ_MAX_BYTES + 1 + m.below(4096)],
            _ => m.mutate(base),
        };
        let enc = match (t.seed, m.below(10)) {
            (None, _) => Encoding::APPLICATION_JSON,
            (Some(_), 0) => Encoding::from("application/octet-stream;skillspring/Other/1"),
            (Some(_), 1) => Encoding::APPLICATION_JSON,
            _ => Encoding::from(format!("application/octet-stream;{}", t.schema)),
        };
        let key = (t.key)(&keys, &skill, &robot, &mut m);
        tally.tried += 1;
        match t.kind {
            Kind::Put => {
                let _ = session.put(&key, bytes).encoding(enc).await;
                tally.count("published");
            }
            Kind::Query => match query(session, &key, bytes.clone(), enc.clone()).await {
                // A control request for another effector: this robot's one reproducer (of
                // effector 0) rightly stays silent (WIRE.md, "Controlling a robot").
                None if for_another_effector(&enc, &bytes) => tally.count("not addressed"),
                Some(outcome) => {
                    if outcome == "Internal" || outcome.starts_with("unexpected") {
                        tally
                            .failures
                            .push(format!("payload {}: {outcome} on {key}", tally.tried));
                    }
                    tally.count(outcome);
                }
                None => tally
                    .failures
                    .push(format!("payload {}: no reply on {key}", tally.tried)),
            },
        }
        if tally.tried % 200 == 0 {
            burst(session, &keys, &mut tally).await;
            check_alive(services, session, &keys, &robot, &mut tally).await;
        }
        if tally.failures.len() >= 10 {
            break;
        }
    }
    check_alive(services, session, &keys, &robot, &mut tally).await;
    tally
}

/// Whether `bytes` is a well-formed `ReproducerControl` that names an effector other than 0.
fn for_another_effector(enc: &Encoding, bytes: &[u8]) -> bool {
    decode::<ReproducerControl>(&enc.to_string(), bytes).is_ok_and(|c| !c.addresses(0))
}

/// 32 queries at once: beyond the trainer's 8 in flight some are refused `Unavailable`.
async fn burst(session: &zenoh::Session, keys: &Keys, tally: &mut Tally) {
    let request = encode(&TrainRequest {
        settings: TrainingSettings::with_components(2),
    });
    let mut set = tokio::task::JoinSet::new();
    for i in 0..32 {
        let (session, key, bytes) = (
            session.clone(),
            keys.train(&format!("burst{}", i % 4)),
            request.clone(),
        );
        set.spawn(async move { query(&session, &key, bytes, encoding::<TrainRequest>()).await });
    }
    while let Some(outcome) = set.join_next().await {
        tally.tried += 1;
        match outcome.ok().flatten() {
            Some(o) => tally.count(o),
            None => tally.failures.push("a burst query got no reply".into()),
        }
    }
}

async fn check_alive(
    services: &mut Services,
    session: &zenoh::Session,
    keys: &Keys,
    robot: &str,
    tally: &mut Tally,
) {
    if let Some(dead) = services.dead() {
        tally
            .failures
            .push(format!("after {} payloads: {dead}", tally.tried));
        return;
    }
    for silent in unanswered(session, keys, robot).await {
        tally.failures.push(format!(
            "after {} payloads: the {silent} does not answer",
            tally.tried
        ));
    }
}

/// A real training on a fresh skill: demos added, trained, the model fetched.
pub async fn real_training_completes(session: &zenoh::Session) -> Result<u64, String> {
    let keys = Keys::new("skill").unwrap();
    let t = Duration::from_secs(10);
    let demos = reach_demos(&ReachTask {
        dim: 2,
        demos: 4,
        samples: 100,
        ..ReachTask::default()
    });
    let skill = "after-fuzz";
    add_demos_with(session, &keys, skill, &demos, t, new_request_id).await?;
    let request = TrainRequest {
        settings: TrainingSettings::with_components(3),
    };
    ask::<_, TrainAccepted>(session, &keys.train(skill), "", Some(&request), t)
        .await
        .map_err(|e| format!("train: {e}"))?;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match ask::<DemoList, ModelMessage>(session, &keys.model(skill), "", None, t).await {
            Ok(m) => return Ok(m.version),
            Err(e) if Instant::now() > deadline => return Err(format!("no model: {e}")),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    }
}

/// Starts the services and a client, and waits until the trainer serves.
pub async fn start_services(name: &str) -> (Services, zenoh::Session) {
    let services = Services::start(name);
    let session = client(&services.trainer.endpoint).await;
    wait_until_serving(
        &session,
        &Keys::new("skill").unwrap(),
        Duration::from_secs(20),
    )
    .await;
    // The robot side comes up after the trainer; wait for its answers too (bounded).
    let deadline = Instant::now() + Duration::from_secs(20);
    let keys = Keys::new("skill").unwrap();
    while !unanswered(&session, &keys, &services.robot)
        .await
        .is_empty()
        && Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    (services, session)
}
