//! The remote commands of `skill` against a stand-in trainer in this process (answering the
//! keys of WIRE.md from memory, training with skillspring-model), against nobody, and the
//! deployment files. End-to-end tests with the real skillspring-trainer live in tests/.

use std::collections::BTreeMap;
use std::net::TcpListener;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_model::train::train;
use skillspring_proto::keys::{chunks_after, Keys};
use skillspring_proto::link::{self, decode_payload, Endpoints};
use skillspring_proto::wire::{
    CancelRequest, DemoAdded, DemoDeleted, DemoInfo, DemoList, DemoUpload, ErrorCode, ErrorReply,
    JobList, JobState, JobStatus, Message, ModelMessage, TrainAccepted, TrainRequest, WireModel,
};
use skillspring_proto::{DemosFile, FramesFile, ModelFile};
use zenoh::query::Query;
use zenoh::Session;

fn skill(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skill"))
        .args(args)
        .output()
        .expect("run skill")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("skill-remote-test-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// Asserts a run failed the way every error should: exit code 2, one line, no panic.
fn one_line_error(o: &Output) -> String {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "expected exit code 2: {err}");
    assert!(!err.contains("panicked"), "{err}");
    let last = err.trim().lines().last().unwrap_or_default().to_string();
    assert!(last.starts_with("error: "), "{err}");
    last
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}{}", stdout(o), stderr(o));
}

/// A loopback port with nothing listening on it (just released by the OS).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn deploy_zenoh_configs_parse_with_zenoh() {
    let deploy = manifest_dir().join("../../deploy");
    let peer = zenoh::Config::from_file(deploy.join("zenoh-peer.json5")).unwrap();
    assert_eq!(peer.get_json("mode").unwrap(), r#""peer""#);
    assert_eq!(
        peer.get_json("listen/endpoints").unwrap(),
        r#"["tcp/127.0.0.1:7447"]"#
    );
    assert_eq!(
        peer.get_json("scouting/multicast/enabled").unwrap(),
        "false"
    );
    let router = zenoh::Config::from_file(deploy.join("zenohd-router.json5")).unwrap();
    assert_eq!(router.get_json("mode").unwrap(), r#""router""#);
    assert_eq!(
        router.get_json("listen/endpoints").unwrap(),
        r#"["tcp/0.0.0.0:7447"]"#
    );
    assert_eq!(
        router.get_json("scouting/multicast/enabled").unwrap(),
        "false"
    );
}

#[test]
fn deploy_trainer_toml_uses_the_trainers_keys() {
    let path = manifest_dir().join("../../deploy/trainer.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let table: toml::Table = text.parse().unwrap();
    let known = [
        "listen",
        "connect",
        "mode",
        "zenoh_config",
        "prefix",
        "data_dir",
        "max_demo_bytes",
        "max_components",
        "max_concurrent_trainings",
        "max_reproduce_bytes",
        "max_request_bytes",
        "max_frames",
        "max_samples_per_demo",
        "max_demos_per_skill",
        "max_skills",
        "max_queries_in_flight",
        "max_training_bytes",
    ];
    for key in table.keys() {
        assert!(known.contains(&key.as_str()), "unknown key {key}");
    }
    for key in known {
        assert!(text.contains(key), "{key} is not shown");
    }
    assert_eq!(table["data_dir"].as_str(), Some("/var/lib/skillspring"));
    let unit = std::fs::read_to_string(
        manifest_dir().join("../../deploy/systemd/skillspring-trainer.service"),
    )
    .unwrap();
    for line in [
        "ExecStart=/usr/local/bin/skillspring-trainer --config /etc/skillspring/trainer.toml",
        "StateDirectory=skillspring",
        "ReadWritePaths=/var/lib/skillspring",
        "ProtectSystem=strict",
    ] {
        assert!(unit.lines().any(|l| l == line), "missing {line}");
    }
}

#[test]
fn commands_against_a_port_with_nothing_listening_fail_within_the_timeout() {
    let dir = scratch("unreachable");
    let demos = dir.join("d.demos.json");
    std::fs::write(
        &demos,
        serde_json::to_string(&reach_demos(&ReachTask {
            dim: 2,
            demos: 2,
            samples: 20,
            ..ReachTask::default()
        }))
        .unwrap(),
    )
    .unwrap();
    let connect = format!("tcp/127.0.0.1:{}", free_port());
    let model = dir.join("m.json");
    for (args, key) in [
        (
            vec!["demo", "ls", "--skill", "pour"],
            "skill/demos/pour/list",
        ),
        (
            vec!["demo", "add", "--skill", "pour", s(&demos)],
            "skill/demos/pour/add",
        ),
        (
            vec!["train", "--skill", "pour", "--components", "3", "--wait"],
            "skill/train/pour/start",
        ),
        (
            vec!["job", "cancel", "--skill", "pour", "7"],
            "skill/train/pour/cancel",
        ),
        (
            vec![
                "model",
                "get",
                "--skill",
                "pour",
                "--prefix",
                "lab",
                "-o",
                s(&model),
            ],
            "lab/model/pour",
        ),
    ] {
        let mut args = args.clone();
        args.extend(["--connect", &connect, "--timeout", "1"]);
        let start = Instant::now();
        let out = skill(&args);
        let took = start.elapsed();
        let err = one_line_error(&out);
        assert!(
            err.ends_with(&format!(
                "no reply on {key} within 1s: is the service running and reachable (--connect)?"
            )),
            "{args:?}: {err}"
        );
        // 1 s of timeout, half a second of zenoh's session start, and process start-up.
        assert!(took < Duration::from_secs(6), "{args:?} took {took:?}");
    }
    assert!(!model.exists());
    // An upload names the file and the demo it stopped at.
    let out = skill(&[
        "demo",
        "add",
        "--skill",
        "pour",
        s(&demos),
        "--connect",
        &connect,
        "--timeout",
        "1",
    ]);
    assert!(one_line_error(&out).starts_with(&format!(
        "error: {}: demo 0 of 2 was not added (none of the file is stored): no reply",
        demos.display()
    )));
}

// ---- A stand-in trainer -------------------------------------------------------------------

/// Jobs of skills with these names behave specially, to exercise the client's waiting.
const QUIET: &str = "quiet"; // never publishes progress: the client must poll the job list
const STUCK: &str = "stuck"; // stays running until cancelled
const SELF_CANCEL: &str = "flaky"; // gets cancelled after two iterations

#[derive(Default)]
struct SkillState {
    dt: f64,
    frame_names: Vec<String>,
    demos: BTreeMap<u64, DemoUpload>,
    next_demo: u64,
    jobs: Vec<JobStatus>,
    models: Vec<WireModel>,
}

#[derive(Default)]
struct State {
    skills: BTreeMap<String, SkillState>,
    next_job: u64,
}

struct FakeTrainer {
    runtime: tokio::runtime::Runtime,
    session: Option<Session>,
    connect: String,
    state: Arc<Mutex<State>>,
}

impl Drop for FakeTrainer {
    fn drop(&mut self) {
        if let Some(session) = self.session.take() {
            let _ = self.runtime.block_on(async { session.close().await });
        }
    }
}

fn error(code: ErrorCode, message: impl Into<String>) -> ErrorReply {
    ErrorReply {
        code,
        message: message.into(),
    }
}

async fn reply<M: Message>(query: &Query, message: &M) {
    query
        .reply(query.key_expr().clone(), link::payload(message))
        .encoding(link::encoding::<M>())
        .await
        .unwrap();
}

async fn reply_err(query: &Query, e: ErrorReply) {
    query
        .reply_err(link::payload(&e))
        .encoding(link::encoding::<ErrorReply>())
        .await
        .unwrap();
}

fn request<M: Message>(query: &Query) -> Result<M, ErrorReply> {
    decode_payload(query.encoding(), query.payload())
        .map_err(|e| error(ErrorCode::BadRequest, e.to_string()))
}

impl FakeTrainer {
    fn start() -> FakeTrainer {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let state = Arc::new(Mutex::new(State::default()));
        let port = free_port();
        let endpoints = Endpoints {
            mode: Some("peer".into()),
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        };
        let session = runtime.block_on(async {
            let session = endpoints.open().await.unwrap();
            let keys = Keys::new("skill").unwrap();
            for key in [keys.demos_all(), keys.train_all(), keys.models_all()] {
                let queryable = session.declare_queryable(key).await.unwrap();
                let (session, state, keys) = (session.clone(), state.clone(), keys.clone());
                tokio::spawn(async move {
                    while let Ok(query) = queryable.recv_async().await {
                        answer(&session, &keys, &state, &query).await;
                    }
                });
            }
            session
        });
        FakeTrainer {
            runtime,
            session: Some(session),
            connect: format!("tcp/127.0.0.1:{port}"),
            state,
        }
    }
}

async fn answer(session: &Session, keys: &Keys, state: &Arc<Mutex<State>>, query: &Query) {
    let key = query.key_expr().as_str().to_string();
    let chunks = chunks_after(keys, &key).unwrap();
    match chunks.as_slice() {
        ["demos", skill, "add"] => match request::<DemoUpload>(query) {
            Ok(upload) if upload.demo.samples < 2 => {
                reply_err(
                    query,
                    error(ErrorCode::BadRequest, "a demo needs 2 samples or more"),
                )
                .await
            }
            Ok(upload) => {
                let added = {
                    let mut st = state.lock().unwrap();
                    let sk = st.skills.entry(skill.to_string()).or_default();
                    sk.dt = upload.dt;
                    sk.frame_names = upload.frame_names.clone();
                    sk.next_demo += 1;
                    let id = sk.next_demo;
                    let samples = upload.demo.samples;
                    sk.demos.insert(id, upload);
                    DemoAdded { id, samples }
                };
                reply(query, &added).await
            }
            Err(e) => reply_err(query, e).await,
        },
        ["demos", skill, "list"] => {
            let list = {
                let st = state.lock().unwrap();
                let sk = st.skills.get(*skill);
                DemoList {
                    skill: skill.to_string(),
                    dt: sk.map_or(0.0, |s| s.dt),
                    frame_names: sk.map(|s| s.frame_names.clone()).unwrap_or_default(),
                    demos: sk
                        .map(|s| {
                            s.demos
                                .iter()
                                .map(|(&id, d)| DemoInfo {
                                    id,
                                    samples: d.demo.samples,
                                    dim: d.demo.dim,
                                })
                                .collect()
                        })
                        .unwrap_or_default(),
                }
            };
            reply(query, &list).await
        }
        ["demos", skill, "get", id] => {
            let found = {
                let st = state.lock().unwrap();
                id.parse::<u64>().ok().and_then(|id| {
                    st.skills
                        .get(*skill)
                        .and_then(|s| s.demos.get(&id))
                        .cloned()
                })
            };
            match found {
                Some(d) => reply(query, &d).await,
                None => {
                    reply_err(
                        query,
                        error(ErrorCode::NotFound, format!("no demo {id} of {skill}")),
                    )
                    .await
                }
            }
        }
        ["demos", skill, "delete", id] => {
            let removed = {
                let mut st = state.lock().unwrap();
                id.parse::<u64>().ok().filter(|id| {
                    st.skills
                        .get_mut(*skill)
                        .is_some_and(|s| s.demos.remove(id).is_some())
                })
            };
            match removed {
                Some(id) => reply(query, &DemoDeleted { id }).await,
                None => {
                    reply_err(
                        query,
                        error(ErrorCode::NotFound, format!("no demo {id} of {skill}")),
                    )
                    .await
                }
            }
        }
        ["train", skill, "start"] => match request::<TrainRequest>(query) {
            Ok(req) => {
                let job = start_job(session, keys, state, skill, req);
                reply(query, &TrainAccepted { job }).await
            }
            Err(e) => reply_err(query, e).await,
        },
        ["train", skill, "cancel"] => match request::<CancelRequest>(query) {
            Ok(req) => {
                let status = {
                    let mut st = state.lock().unwrap();
                    st.skills
                        .get_mut(*skill)
                        .and_then(|s| s.jobs.iter_mut().find(|j| j.job == req.job))
                        .map(|j| {
                            if !j.state.is_final() {
                                j.state = JobState::Cancelled;
                            }
                            j.clone()
                        })
                };
                match status {
                    Some(s) => reply(query, &s).await,
                    None => {
                        reply_err(
                            query,
                            error(ErrorCode::NotFound, format!("no job {}", req.job)),
                        )
                        .await
                    }
                }
            }
            Err(e) => reply_err(query, e).await,
        },
        ["train", skill, "jobs"] => {
            let jobs = state
                .lock()
                .unwrap()
                .skills
                .get(*skill)
                .map(|s| s.jobs.clone())
                .unwrap_or_default();
            reply(query, &JobList { jobs }).await
        }
        ["model", skill] => {
            let version = query
                .parameters()
                .get("version")
                .map(|v| v.parse::<u64>().unwrap_or(0));
            let found = {
                let st = state.lock().unwrap();
                st.skills.get(*skill).and_then(|s| {
                    let v = version.unwrap_or(s.models.len() as u64);
                    let model = s.models.get((v as usize).checked_sub(1)?)?;
                    Some(ModelMessage {
                        skill: skill.to_string(),
                        version: v,
                        model: model.clone(),
                    })
                })
            };
            match found {
                Some(m) => reply(query, &m).await,
                None => {
                    reply_err(
                        query,
                        error(ErrorCode::NotFound, format!("no such model of {skill}")),
                    )
                    .await
                }
            }
        }
        other => {
            reply_err(
                query,
                error(ErrorCode::NotFound, format!("unknown key {other:?}")),
            )
            .await
        }
    }
}

/// Trains at once on the stored demos, then plays the job's progress out over time.
fn start_job(
    session: &Session,
    keys: &Keys,
    state: &Arc<Mutex<State>>,
    skill: &str,
    req: TrainRequest,
) -> u64 {
    let (job, file) = {
        let mut st = state.lock().unwrap();
        st.next_job += 1;
        let job = st.next_job;
        let sk = st.skills.entry(skill.to_string()).or_default();
        let file = DemosFile {
            dt: sk.dt,
            frames: sk.frame_names.clone(),
            demos: sk
                .demos
                .values()
                .map(|d| d.demo.to_demo().unwrap())
                .collect(),
        };
        sk.jobs.push(JobStatus {
            skill: skill.to_string(),
            job,
            state: JobState::Queued,
            iteration: 0,
            max_iter: req.settings.max_iter as u64,
            log_likelihood: 0.0,
            elapsed_s: 0.0,
            model_version: 0,
            message: String::new(),
        });
        (job, file)
    };
    let mut history = Vec::new();
    let trained = train(&file, &req.settings, |p| {
        history.push(p.log_likelihood);
        ControlFlow::Continue(())
    });
    let (session, keys, state, skill) = (
        session.clone(),
        keys.clone(),
        state.clone(),
        skill.to_string(),
    );
    tokio::spawn(async move {
        let update = |f: &dyn Fn(&mut JobStatus)| -> Option<JobStatus> {
            let mut st = state.lock().unwrap();
            let j = st
                .skills
                .get_mut(&skill)?
                .jobs
                .iter_mut()
                .find(|j| j.job == job)?;
            if j.state == JobState::Cancelled {
                return None;
            }
            f(j);
            Some(j.clone())
        };
        let publish = |status: JobStatus| {
            let (session, key, quiet) = (session.clone(), keys.progress(&skill), skill == QUIET);
            async move {
                if !quiet {
                    session
                        .put(key, link::payload(&status))
                        .encoding(link::encoding::<JobStatus>())
                        .await
                        .unwrap();
                }
            }
        };
        for (i, ll) in history.iter().enumerate() {
            tokio::time::sleep(Duration::from_millis(10)).await;
            let Some(s) = update(&|j| {
                j.state = JobState::Running;
                j.iteration = i as u64 + 1;
                j.log_likelihood = *ll;
                j.elapsed_s = (i as f64 + 1.0) * 0.01;
            }) else {
                return;
            };
            publish(s).await;
            if skill == SELF_CANCEL && i == 1 {
                if let Some(s) = update(&|j| j.state = JobState::Cancelled) {
                    publish(s).await;
                }
                return;
            }
        }
        if skill == STUCK {
            return;
        }
        let final_status = match trained {
            Ok(model) => {
                let wire = WireModel::from_model_file(&model.to_file()).unwrap();
                let version = {
                    let mut st = state.lock().unwrap();
                    let sk = st.skills.get_mut(&skill).unwrap();
                    sk.models.push(wire);
                    sk.models.len() as u64
                };
                update(&|j| {
                    j.state = JobState::Done;
                    j.model_version = version;
                })
            }
            Err(e) => update(&|j| {
                j.state = JobState::Failed;
                j.message = e.to_string();
            }),
        };
        if let Some(s) = final_status {
            publish(s).await;
        }
    });
    job
}

fn write_demos(path: &Path, demos: usize) -> DemosFile {
    let file = reach_demos(&ReachTask {
        dim: 2,
        demos,
        samples: 60,
        distractor: false,
        ..ReachTask::default()
    });
    std::fs::write(path, serde_json::to_string(&file).unwrap()).unwrap();
    file
}

#[test]
fn demos_training_and_models_round_trip_through_a_trainer() {
    let trainer = FakeTrainer::start();
    let c = trainer.connect.as_str();
    let dir = scratch("round-trip");
    let demos = dir.join("reach.demos.json");
    let file = write_demos(&demos, 3);

    let out = skill(&["demo", "add", "--skill", "pour", s(&demos), "--connect", c]);
    ok(&out);
    assert_eq!(
        stdout(&out),
        "demo 0: id 1 (60 samples)\ndemo 1: id 2 (60 samples)\ndemo 2: id 3 (60 samples)\n"
    );

    let out = skill(&["demo", "ls", "--skill", "pour", "--connect", c]);
    ok(&out);
    let rows: Vec<Vec<String>> = stdout(&out)
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().map(str::to_string).collect())
        .collect();
    assert_eq!(
        rows,
        vec![
            vec!["1", "60", "2"],
            vec!["2", "60", "2"],
            vec!["3", "60", "2"]
        ]
    );

    // A stored demo comes back as the demos file it was uploaded from.
    let got = dir.join("two.demos.json");
    ok(&skill(&[
        "demo",
        "get",
        "--skill",
        "pour",
        "2",
        "-o",
        s(&got),
        "--connect",
        c,
    ]));
    let back: DemosFile = serde_json::from_str(&std::fs::read_to_string(&got).unwrap()).unwrap();
    assert_eq!((back.dt, &back.frames), (file.dt, &file.frames));
    assert_eq!(back.demos, vec![file.demos[1].clone()]);

    let out = skill(&["demo", "rm", "--skill", "pour", "3", "--connect", c]);
    ok(&out);
    assert_eq!(stdout(&out), "deleted demo 3 of pour\n");
    let out = skill(&["demo", "rm", "--skill", "pour", "3", "--connect", c]);
    assert_eq!(
        one_line_error(&out),
        "error: skill/demos/pour/delete/3: no demo 3 of pour"
    );

    // The trainer refuses the second demo of a file: the first stays, the third is not sent.
    let mut bad = file.clone();
    bad.demos[1].x.truncate(1);
    let bad_path = dir.join("bad.demos.json");
    std::fs::write(&bad_path, serde_json::to_string(&bad).unwrap()).unwrap();
    let out = skill(&[
        "demo",
        "add",
        "--skill",
        "pour",
        s(&bad_path),
        "--connect",
        c,
    ]);
    assert_eq!(stdout(&out), "demo 0: id 4 (60 samples)\n");
    assert_eq!(
        one_line_error(&out),
        format!(
            "error: {}: demo 1 of 3 was not added (demo 0 is stored, as id 4): skill/demos/pour/add: a demo needs 2 samples or more",
            bad_path.display()
        )
    );
    ok(&skill(&[
        "demo",
        "rm",
        "--skill",
        "pour",
        "4",
        "--connect",
        c,
    ]));

    // Remote training with the same settings gives the model offline training gives.
    let remote_model = dir.join("remote.model.json");
    let out = skill(&[
        "train",
        "--skill",
        "pour",
        "--components",
        "3",
        "--wait",
        "-o",
        s(&remote_model),
        "--connect",
        c,
    ]);
    ok(&out);
    let lines: Vec<String> = stdout(&out).lines().map(str::to_string).collect();
    assert_eq!(lines[0], "job 1");
    assert!(
        lines[1].starts_with("job 1: done, model version 1 ("),
        "{lines:?}"
    );
    // Not a terminal: one progress line per state change and per 10 iterations.
    let progress = stderr(&out);
    assert!(
        progress.contains("job 1 running: iteration 1/100"),
        "{progress}"
    );
    assert!(progress.contains("job 1 done: iteration"), "{progress}");
    let local_demos = dir.join("kept.demos.json");
    let kept = DemosFile {
        demos: file.demos[..2].to_vec(),
        ..file.clone()
    };
    std::fs::write(&local_demos, serde_json::to_string(&kept).unwrap()).unwrap();
    let local_model = dir.join("local.model.json");
    ok(&skill(&[
        "train",
        s(&local_demos),
        "--components",
        "3",
        "-o",
        s(&local_model),
    ]));
    let read_model = |p: &Path| -> ModelFile {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    assert_eq!(read_model(&remote_model), read_model(&local_model));

    // The downloaded model reproduces.
    let frames = dir.join("situation.frames.json");
    let situation = FramesFile {
        frames: file.demos[0].frames.clone(),
        input: None,
    };
    std::fs::write(&frames, serde_json::to_string(&situation).unwrap()).unwrap();
    let x0: Vec<String> = file.demos[0].x[0].iter().map(f64::to_string).collect();
    ok(&skill(&[
        "reproduce",
        s(&remote_model),
        "--frames",
        s(&frames),
        "--x0",
        &x0.join(","),
        "-o",
        s(&dir.join("r.json")),
    ]));

    let fetched = dir.join("fetched.model.json");
    ok(&skill(&[
        "model",
        "get",
        "--skill",
        "pour",
        "--version",
        "1",
        "-o",
        s(&fetched),
        "--connect",
        c,
    ]));
    assert_eq!(read_model(&fetched), read_model(&remote_model));
    ok(&skill(&[
        "model",
        "get",
        "--skill",
        "pour",
        "-o",
        s(&fetched),
        "--connect",
        c,
    ]));
    let out = skill(&[
        "model",
        "get",
        "--skill",
        "pour",
        "--version",
        "9",
        "-o",
        s(&fetched),
        "--connect",
        c,
    ]);
    assert_eq!(
        one_line_error(&out),
        "error: skill/model/pour: no such model of pour"
    );

    // Without --wait, only the id.
    let out = skill(&[
        "train",
        "--skill",
        "pour",
        "--components",
        "2",
        "--connect",
        c,
    ]);
    ok(&out);
    assert_eq!(stdout(&out), "job 2\n");

    // A job that fails ends the wait with its message.
    let out = skill(&[
        "train",
        "--skill",
        "pour",
        "--components",
        "100",
        "--wait",
        "--connect",
        c,
    ]);
    let err = one_line_error(&out);
    assert!(
        err.starts_with("error: training job 3 of pour failed: "),
        "{err}"
    );
    assert!(err.contains("100 components"), "{err}");

    let out = skill(&["job", "ls", "--skill", "pour", "--connect", c]);
    ok(&out);
    let table = stdout(&out);
    assert!(table.lines().nth(1).unwrap().contains("done"), "{table}");
    assert!(table.lines().any(|l| l.contains("failed")), "{table}");
    drop(trainer);
}

#[test]
fn waiting_survives_missing_progress_and_ends_on_cancel_or_timeout() {
    let trainer = FakeTrainer::start();
    let c = trainer.connect.as_str();
    let dir = scratch("waiting");
    let demos = dir.join("reach.demos.json");
    write_demos(&demos, 2);
    for name in [QUIET, STUCK, SELF_CANCEL] {
        ok(&skill(&[
            "demo",
            "add",
            "--skill",
            name,
            s(&demos),
            "--connect",
            c,
        ]));
    }

    // No progress is published: the job list tells the end.
    let start = Instant::now();
    let out = skill(&[
        "train",
        "--skill",
        QUIET,
        "--components",
        "3",
        "--wait",
        "--connect",
        c,
    ]);
    ok(&out);
    assert!(
        stdout(&out).contains("done, model version 1"),
        "{}",
        stdout(&out)
    );
    assert!(start.elapsed() < Duration::from_secs(10));

    let out = skill(&[
        "train",
        "--skill",
        SELF_CANCEL,
        "--components",
        "3",
        "--wait",
        "--connect",
        c,
    ]);
    assert_eq!(
        one_line_error(&out),
        format!("error: training job 2 of {SELF_CANCEL} was cancelled")
    );

    let out = skill(&[
        "train",
        "--skill",
        STUCK,
        "--components",
        "3",
        "--wait",
        "--wait-timeout",
        "2",
        "--connect",
        c,
    ]);
    assert_eq!(
        one_line_error(&out),
        format!("error: training job 3 of {STUCK} is still running after 2s (--wait-timeout); it goes on: see `skill job ls --skill {STUCK}`")
    );
    let out = skill(&["job", "cancel", "--skill", STUCK, "3", "--connect", c]);
    ok(&out);
    assert_eq!(stdout(&out), "job 3: cancelled\n");
    assert!(trainer.state.lock().unwrap().skills[STUCK].jobs[0].state == JobState::Cancelled);
}
