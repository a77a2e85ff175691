//! The trainer as a separate process on loopback: demos in, training, the model out equal to the
//! offline result; durability across SIGKILL; malformed payloads answered with errors while it
//! keeps serving.

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use skillspring_model::settings::MAX_ITERATIONS;
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, encoding, LinkError};
use skillspring_proto::wire::*;
use skillspring_proto::{DemosFile, TrainingSettings};
use skillspring_test_support::messages::{fixed_frame_2d, moving_frame, plan_request};
use skillspring_test_support::session::{client, next_decoded, try_next_decoded};
use skillspring_test_support::trainer::*;
use skillspring_test_support::*;
use zenoh::bytes::{Encoding, ZBytes};

const T: Duration = Duration::from_secs(10);

fn keys() -> Keys {
    Keys::new("skill").unwrap()
}

/// A trainer on a free port with its own data directory, and a client session it answers.
async fn serving_trainer(dir: &std::path::Path, extra: &[&str]) -> (Trainer, zenoh::Session) {
    serving(Trainer::start(free_port(), &dir.join("data"), extra)).await
}

/// `trainer`, and a client session it answers.
async fn serving(trainer: Trainer) -> (Trainer, zenoh::Session) {
    let session = client(&trainer.endpoint).await;
    wait_until_serving(&session, &keys(), T).await;
    (trainer, session)
}

/// `demos` synthetic 2-D reaches with a start and a goal frame.
fn reach_2d(demos: usize) -> DemosFile {
    reach_2d_of(demos, ReachTask::default().samples)
}

/// [`reach_2d`] of `samples` samples each (the trainer's limits count them).
fn reach_2d_of(demos: usize, samples: usize) -> DemosFile {
    reach_demos(&ReachTask {
        samples,
        ..ReachTask::two_frames(2, demos)
    })
}

async fn add_all(session: &zenoh::Session, skill: &str, file: &DemosFile) -> Vec<u64> {
    let mut ids = vec![];
    for d in &file.demos {
        let up = DemoUpload {
            dt: file.dt,
            frame_names: file.frames.clone(),
            demo: WireDemo::from_demo(d).unwrap(),
            request_id: 0,
        };
        let added: DemoAdded = ask(session, &keys().demo_add(skill), "", Some(&up), T)
            .await
            .unwrap();
        assert_eq!(added.samples as usize, d.x.len());
        ids.push(added.id);
    }
    ids
}

/// Asks the trainer to train `skill` with `settings`.
async fn train(
    session: &zenoh::Session,
    skill: &str,
    settings: TrainingSettings,
) -> Result<TrainAccepted, LinkError> {
    let request = TrainRequest { settings };
    ask(session, &keys().train(skill), "", Some(&request), T).await
}

/// Starts a job and waits for its final status through the progress publications (with a
/// fallback poll of the jobs query so a missed publication cannot hang the test).
async fn train_and_wait(
    session: &zenoh::Session,
    skill: &str,
    components: usize,
    timeout: Duration,
) -> JobStatus {
    let sub = session
        .declare_subscriber(keys().progress(skill))
        .with(zenoh::handlers::RingChannel::new(256))
        .await
        .unwrap();
    let settings = TrainingSettings::with_components(components);
    let accepted = train(session, skill, settings).await.unwrap();
    let deadline = Instant::now() + timeout;
    loop {
        assert!(
            Instant::now() < deadline,
            "job {} did not finish within {timeout:?}",
            accepted.job
        );
        if let Some(s) = try_next_decoded::<JobStatus>(&sub, Duration::from_millis(500)).await {
            if s.job == accepted.job && s.state.is_final() {
                return s;
            }
        } else {
            let jobs = jobs_of(session, skill).await;
            if let Some(s) = jobs
                .into_iter()
                .find(|s| s.job == accepted.job && s.state.is_final())
            {
                return s;
            }
        }
    }
}

/// The jobs of `skill` as the trainer lists them.
async fn jobs_of(session: &zenoh::Session, skill: &str) -> Vec<JobStatus> {
    let jobs: JobList = ask_empty(session, &keys().train_jobs(skill), "")
        .await
        .unwrap();
    jobs.jobs
}

/// Job `job` of "reach" as the trainer lists it.
async fn listed_job(session: &zenoh::Session, job: u64) -> JobStatus {
    let jobs = jobs_of(session, "reach").await;
    let listed = jobs.into_iter().find(|s| s.job == job);
    listed.unwrap_or_else(|| panic!("job {job} is not listed"))
}

fn offline(file: &DemosFile, settings: &TrainingSettings) -> skillspring_proto::ModelFile {
    skillspring_model::train::train(file, settings, |_| ControlFlow::Continue(()))
        .unwrap()
        .to_file()
}

fn flat(m: &skillspring_proto::ModelFile) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let w = WireModel::from_model_file(m).unwrap();
    (w.priors, w.mu, w.sigma)
}

async fn check_remote_equals_offline(
    session: &zenoh::Session,
    skill: &str,
    file: &DemosFile,
    k: usize,
) {
    add_all(session, skill, file).await;
    let settings = TrainingSettings::with_components(k);
    let done = train_and_wait(session, skill, k, Duration::from_secs(60)).await;
    assert_eq!(done.state, JobState::Done, "{}", done.message);
    let got: ModelMessage = ask_empty(session, &keys().model(skill), "").await.unwrap();
    assert_eq!(
        (got.skill.as_str(), got.version),
        (skill, done.model_version)
    );
    let remote = got.model.to_model_file().unwrap();
    let local = offline(file, &settings);
    let (a, b) = (flat(&remote), flat(&local));
    let diff = max_abs_diff(a.0, b.0)
        .max(max_abs_diff(a.1, b.1))
        .max(max_abs_diff(a.2, b.2));
    println!(
        "{skill}: trainer model vs offline `skill train`: max |diff| = {diff:e}, {} iterations",
        remote.info.iterations
    );
    assert_eq!(
        diff, 0.0,
        "the trainer's model differs from the offline one"
    );
    assert_eq!(
        (remote.info.iterations, remote.info.log_likelihood),
        (local.info.iterations, local.info.log_likelihood)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trained_model_equals_the_offline_one_and_versions_are_kept() {
    let dir = temp_dir("equal");
    let (trainer, session) = serving_trainer(&dir, &[]).await;

    // The trainer announces itself.
    let alive: Vec<_> = session
        .liveliness()
        .get(keys().alive_all("trainer"))
        .await
        .unwrap()
        .into_iter()
        .collect();
    assert_eq!(alive.len(), 1, "one trainer liveliness token");

    let synth = reach_demos(&ReachTask {
        dim: 3,
        demos: 5,
        ..ReachTask::default()
    });
    check_remote_equals_offline(&session, "reach", &synth, 4).await;
    match pbdlib_dir() {
        Some(dir) => {
            let lqr: DemosFile = serde_json::from_str(
                &std::fs::read_to_string(dir.join("lqr01.demos.json")).unwrap(),
            )
            .unwrap();
            check_remote_equals_offline(&session, "lqr01", &lqr, 3).await;
        }
        // pbdlib_dir said why (and failed under CI=true).
        None => println!("the lqr01 part did not run"),
    }

    // A second training makes version 2, published to subscribers of the model key (as a
    // reproducer is); version 1 stays available.
    let models = session
        .declare_subscriber(keys().model("reach"))
        .with(zenoh::handlers::RingChannel::new(8))
        .await
        .unwrap();
    let done = train_and_wait(&session, "reach", 3, Duration::from_secs(60)).await;
    assert_eq!((done.state, done.model_version), (JobState::Done, 2));
    let published: ModelMessage = next_decoded(&models, T, "the new model is published").await;
    assert_eq!(
        (
            published.skill.as_str(),
            published.version,
            published.model.components
        ),
        ("reach", 2, 3)
    );
    let v1: ModelMessage = ask_empty(&session, &keys().model("reach"), "version=1")
        .await
        .unwrap();
    let latest: ModelMessage = ask_empty(&session, &keys().model("reach"), "")
        .await
        .unwrap();
    assert_eq!(
        (
            v1.version,
            v1.model.components,
            latest.version,
            latest.model.components
        ),
        (1, 4, 2, 3)
    );
    assert_refused(
        ask_empty::<ModelMessage>(&session, &keys().model("reach"), "version=9").await,
        ErrorCode::NotFound,
        "version 9",
    );

    // Listing and deleting.
    let list: DemoList = ask_empty(&session, &keys().demo_list("reach"), "")
        .await
        .unwrap();
    assert_eq!(
        list.demos.iter().map(|d| d.id).collect::<Vec<_>>(),
        vec![1, 2, 3, 4, 5]
    );
    let deleted: DemoDeleted = ask_empty(&session, &keys().demo_delete("reach", 2), "")
        .await
        .unwrap();
    assert_eq!(deleted.id, 2);
    let list: DemoList = ask_empty(&session, &keys().demo_list("reach"), "")
        .await
        .unwrap();
    assert_eq!(
        list.demos.iter().map(|d| d.id).collect::<Vec<_>>(),
        vec![1, 3, 4, 5]
    );
    let got: DemoUpload = ask_empty(&session, &keys().demo_get("reach", 3), "")
        .await
        .unwrap();
    assert!(
        got.demo.to_demo().unwrap() == synth.demos[2],
        "demo 3 came back different"
    );
    drop(session);
    let mut trainer = trainer;
    let status = trainer
        .terminate(Duration::from_secs(10))
        .expect("the trainer stops on SIGTERM");
    assert!(status.success(), "exit status {status}");
}

/// Settings that keep EM busy for seconds: the most iterations a trainer allows
/// (`MAX_ITERATIONS`), all of them run, with many components.
fn long_settings() -> TrainingSettings {
    TrainingSettings {
        min_iter: MAX_ITERATIONS - 2,
        max_iter: MAX_ITERATIONS,
        ..TrainingSettings::with_components(40)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_loses_no_acknowledged_demo_or_model() {
    let dir = temp_dir("crash");
    let (mut trainer, session) = serving_trainer(&dir, &[]).await;

    let file = reach_demos(&ReachTask {
        samples: 300,
        seed: 4,
        ..ReachTask::two_frames(2, 6)
    });
    let ids = add_all(&session, "reach", &file).await;
    let done = train_and_wait(&session, "reach", 3, Duration::from_secs(60)).await;
    assert_eq!(done.state, JobState::Done);
    let model_before: ModelMessage = ask_empty(&session, &keys().model("reach"), "")
        .await
        .unwrap();

    // A long training, then a crash in the middle of it.
    let sub = session
        .declare_subscriber(keys().progress("reach"))
        .with(zenoh::handlers::RingChannel::new(64))
        .await
        .unwrap();
    let accepted = train(&session, "reach", long_settings()).await.unwrap();
    // Only one job per skill at a time.
    assert_refused(
        train(&session, "reach", TrainingSettings::with_components(2)).await,
        ErrorCode::Conflict,
        "a second job",
    );
    let deadline = Instant::now() + T;
    loop {
        let s: JobStatus = next_decoded(&sub, T, "progress is published").await;
        if s.job == accepted.job && s.state == JobState::Running && s.iteration >= 5 {
            break;
        }
        assert!(Instant::now() < deadline);
    }
    trainer.kill();
    drop(sub);
    drop(session);

    // A partial write as a crash would leave it.
    let data = &trainer.data_dir;
    std::fs::write(
        data.join("skills/reach/demos/.99.json.tmp"),
        b"{\"x\": [[1, 2",
    )
    .unwrap();

    let (trainer, session) = serving(trainer.start_again()).await;
    let list: DemoList = ask_empty(&session, &keys().demo_list("reach"), "")
        .await
        .unwrap();
    assert_eq!(
        list.demos.iter().map(|d| d.id).collect::<Vec<_>>(),
        ids,
        "every acknowledged demo is back, and nothing else"
    );
    for (id, demo) in ids.iter().zip(&file.demos) {
        let got: DemoUpload = ask_empty(&session, &keys().demo_get("reach", *id), "")
            .await
            .unwrap();
        assert!(&got.demo.to_demo().unwrap() == demo, "demo {id} changed");
    }
    let model_after: ModelMessage = ask_empty(&session, &keys().model("reach"), "")
        .await
        .unwrap();
    assert!(
        model_after == model_before,
        "the stored model changed (or the killed job stored one)"
    );
    assert!(
        !data.join("skills/reach/demos/.99.json.tmp").exists(),
        "the partial write is removed"
    );
    assert!(
        trainer.log_text().contains("partial write"),
        "the partial write is reported: {}",
        trainer.log_text()
    );
    // The killed job has ended (Failed, see the next test); a new one can start.
    let done = train_and_wait(&session, "reach", 2, Duration::from_secs(60)).await;
    assert_eq!((done.state, done.model_version), (JobState::Done, 2));
}

/// A job running when the trainer is SIGKILLed ends at the next start: listed `Failed` with
/// its reason, published so to a subscriber that stayed connected, reported so by the `skill
/// train --wait` that followed it through the crash; the next job gets a higher id.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_killed_with_the_trainer_fails_at_restart_and_its_id_is_not_reused() {
    let dir = temp_dir("job-restart");
    let (mut trainer, session) = serving_trainer(&dir, &[]).await;
    add_all(&session, "reach", &reach_2d(4)).await;
    let sub = session
        .declare_subscriber(keys().progress("reach"))
        .with(zenoh::handlers::RingChannel::new(1024))
        .await
        .unwrap();
    let long = long_settings();
    let (min_iter, max_iter) = (long.min_iter.to_string(), long.max_iter.to_string());
    let components = long.components.to_string();
    let cli = std::process::Command::new(binary("skill"))
        .args(["train", "--skill", "reach", "--components", &components])
        .args(["--min-iter", &min_iter, "--max-iter", &max_iter, "--wait"])
        .args(["--connect", &trainer.endpoint])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + T;
    let job = loop {
        let s: JobStatus = next_decoded(&sub, T, "progress is published").await;
        if s.state == JobState::Running && s.iteration >= 5 {
            break s.job;
        }
        assert!(Instant::now() < deadline, "no job ran 5 iterations: {s:?}");
    };
    trainer.kill();
    let killed = Instant::now();

    let trainer = trainer.start_again();
    // The subscriber's session reconnects by itself and sees the job's end.
    let deadline = Instant::now() + Duration::from_secs(40);
    let published = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let s: JobStatus = next_decoded(&sub, left, "the killed job's end is published").await;
        if s.job == job && s.state.is_final() {
            break s;
        }
    };
    println!(
        "job {job}: its end published {:.2} s after the kill: {:?} {:?}",
        killed.elapsed().as_secs_f64(),
        published.state,
        published.message
    );
    assert_eq!(
        (published.state, published.message.as_str()),
        (JobState::Failed, "the trainer restarted")
    );
    let listed = listed_job(&session, job).await;
    assert_eq!(
        (listed.state, listed.message.as_str()),
        (JobState::Failed, "the trainer restarted"),
        "{listed:?}"
    );
    assert!(
        trainer.log_text().contains("job found unfinished"),
        "{}",
        trainer.log_text()
    );

    let out = wait_output(cli, Duration::from_secs(90));
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    println!("skill train --wait: {}\n{stdout}{stderr}", out.status);
    assert_eq!(out.status.code(), Some(2), "the wait fails: {stderr}");
    assert_eq!(stdout.trim(), format!("job {job}"));
    assert!(
        stderr.contains(&format!(
            "training job {job} of reach failed: the trainer restarted"
        )),
        "{stderr}"
    );

    let next = train(&session, "reach", TrainingSettings::with_components(2))
        .await
        .unwrap();
    assert!(next.job > job, "job {} after job {job}", next.job);
}

/// The line of `log` holding every one of `parts`, if any.
fn log_line<'a>(log: &'a str, parts: &[&str]) -> Option<&'a str> {
    log.lines().find(|l| parts.iter().all(|p| l.contains(p)))
}

/// `skill demo rm` puts a demo in the trash, logged with the asking session's id; `skill demo
/// restore` brings it back, as it was, until the trash time (`--trash-seconds`) has passed, and
/// not after.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deleted_demo_is_restorable_until_its_trash_time_and_the_delete_is_logged() {
    let dir = temp_dir("trash");
    let trash_s = 3;
    let (trainer, session) =
        serving_trainer(&dir, &["--trash-seconds", &trash_s.to_string()]).await;
    let file = reach_2d(3);
    let ids = add_all(&session, "reach", &file).await;
    let listed = |list: DemoList| list.demos.iter().map(|d| d.id).collect::<Vec<_>>();
    let connect = trainer.endpoint.as_str();
    let demo = |verb: &str, id: u64| {
        skill(&[
            "demo",
            verb,
            "--skill",
            "reach",
            &id.to_string(),
            "--connect",
            connect,
        ])
    };

    let out = demo("rm", ids[0]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let list: DemoList = ask_empty(&session, &keys().demo_list("reach"), "")
        .await
        .unwrap();
    assert_eq!(listed(list), ids[1..]);
    let log = trainer.log_text();
    let line = log_line(&log, &["demo deleted", &format!("id={}", ids[0])])
        .unwrap_or_else(|| panic!("the delete is logged: {log}"));
    println!("logged: {line}");
    let requester = line
        .split("requester=")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .expect("the line names the requester");
    assert!(
        requester.len() >= 16 && requester.bytes().all(|b| b.is_ascii_hexdigit()),
        "the requester is the CLI session's zenoh id: {requester:?}"
    );

    let out = demo("restore", ids[0]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let samples = file.demos[0].x.len();
    assert_eq!(
        stdout.trim(),
        format!("restored demo {} of reach ({samples} samples)", ids[0])
    );
    let back: DemoUpload = ask_empty(&session, &keys().demo_get("reach", ids[0]), "")
        .await
        .unwrap();
    assert!(
        back.demo.to_demo().unwrap() == file.demos[0],
        "back as it was"
    );
    let list: DemoList = ask_empty(&session, &keys().demo_list("reach"), "")
        .await
        .unwrap();
    assert_eq!(listed(list), ids);
    // Each `skill` command is a session of its own: the restore names another requester.
    let restored = log_line(
        &trainer.log_text(),
        &["demo restored", &format!("id={}", ids[0])],
    )
    .map(str::to_string)
    .expect("the restore is logged");
    assert!(
        restored.contains("requester=") && !restored.contains("requester=not given"),
        "{restored}"
    );
    let err = refused(
        ask_empty::<DemoAdded>(&session, &keys().demo_restore("reach", ids[0]), "").await,
        "restoring a demo not deleted",
    );
    assert_eq!(err.code, ErrorCode::Conflict, "{}", err.message);

    // A delete by this test's session, which names itself; then the trash time passes.
    let zid = session.zid().to_string();
    let params = format!("requester={zid}");
    for &id in &ids[1..] {
        let _: DemoDeleted = ask_empty(&session, &keys().demo_delete("reach", id), &params)
            .await
            .unwrap();
    }
    let deleted = Instant::now();
    assert!(
        log_line(
            &trainer.log_text(),
            &["demo deleted", &format!("requester={zid}")]
        )
        .is_some(),
        "{}",
        trainer.log_text()
    );
    tokio::time::sleep(Duration::from_secs(trash_s + 1)).await;
    let out = demo("restore", ids[1]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!(
        "restore {:.1} s after the delete ({trash_s} s of trash): {stderr}",
        deleted.elapsed().as_secs_f64()
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr.contains("cannot be restored: it was deleted more than 3 s ago"),
        "{stderr}"
    );
    let err = refused(
        ask_empty::<DemoAdded>(&session, &keys().demo_restore("reach", 99), "").await,
        "restoring a demo never stored",
    );
    assert_eq!(err.code, ErrorCode::NotFound);
    assert!(err.message.contains("never deleted"), "{}", err.message);
    let list: DemoList = ask_empty(&session, &keys().demo_list("reach"), "")
        .await
        .unwrap();
    assert_eq!(listed(list), [ids[0]]);

    // The third, never asked for, is purged when the trainer starts again.
    let demos_dir = trainer.data_dir.join("skills/reach/demos");
    let purged = demos_dir.join(format!("{}.purged", ids[2]));
    assert!(!purged.exists(), "not purged before the restart");
    let mut trainer = trainer;
    trainer.terminate(T).expect("the trainer stops on SIGTERM");
    drop(session);
    let (trainer, _session) =
        serving_trainer(&dir, &["--trash-seconds", &trash_s.to_string()]).await;
    let log = trainer.log_text();
    assert!(
        log_line(&log, &["purged from the trash", &format!("id={}", ids[2])]).is_some(),
        "{log}"
    );
    assert!(purged.exists(), "its id stays taken");
    let names: Vec<String> = std::fs::read_dir(&demos_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("trash"))
        .collect();
    assert!(names.is_empty(), "nothing left in the trash: {names:?}");
}

async fn raw_query(
    session: &zenoh::Session,
    key: &str,
    bytes: Vec<u8>,
    enc: Encoding,
) -> Result<Vec<u8>, ErrorReply> {
    let replies = session
        .get(key)
        .payload(ZBytes::from(bytes))
        .encoding(enc)
        .timeout(Duration::from_secs(30))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("a reply");
    match reply.result() {
        Ok(s) => Ok(s.payload().to_bytes().to_vec()),
        Err(e) => Err(skillspring_proto::link::decode_payload::<ErrorReply>(
            Some(e.encoding()),
            Some(e.payload()),
        )
        .expect("an ErrorReply")),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_requests_get_error_replies_and_the_trainer_keeps_serving() {
    let dir = temp_dir("malformed");
    let (_trainer, session) = serving_trainer(&dir, &[]).await;
    let file = reach_2d(2);
    let good = DemoUpload {
        dt: file.dt,
        frame_names: file.frames.clone(),
        demo: WireDemo::from_demo(&file.demos[0]).unwrap(),
        request_id: 0,
    };
    let key = keys().demo_add("pour");
    let enc = encoding::<DemoUpload>();

    let mut nan = good.clone();
    nan.demo.x[7] = f64::NAN;
    let mut dims = good.clone();
    dims.demo.dim = 3;
    let mut frames = good.clone();
    frames.frame_names.push("extra".into());
    let mut singular = good.clone();
    singular.demo.frames[1].a = vec![1.0, 2.0, 2.0, 4.0];
    let good_bytes = encode(&good);
    let cases: Vec<(&str, Vec<u8>, Encoding, ErrorCode, &str)> = vec![
        (
            "wrong schema",
            encode(&DemoAdded { id: 1, samples: 2 }),
            encoding::<DemoAdded>(),
            ErrorCode::BadRequest,
            "expected a skillspring/DemoUpload/3 payload",
        ),
        (
            "no encoding",
            good_bytes.clone(),
            Encoding::APPLICATION_JSON,
            ErrorCode::BadRequest,
            "expected a skillspring/DemoUpload/3 payload",
        ),
        (
            "truncated",
            good_bytes[..good_bytes.len() / 2].to_vec(),
            enc.clone(),
            ErrorCode::BadRequest,
            "malformed",
        ),
        (
            "trailing",
            [good_bytes.clone(), vec![0, 1]].concat(),
            enc.clone(),
            ErrorCode::BadRequest,
            "2 bytes after the message",
        ),
        (
            "NaN",
            encode(&nan),
            enc.clone(),
            ErrorCode::BadRequest,
            "non-finite",
        ),
        (
            "wrong dims",
            encode(&dims),
            enc.clone(),
            ErrorCode::BadRequest,
            "numbers but",
        ),
        (
            "frame count",
            encode(&frames),
            enc.clone(),
            ErrorCode::BadRequest,
            "frames given but",
        ),
        (
            "singular frame",
            encode(&singular),
            enc.clone(),
            ErrorCode::BadRequest,
            "not invertible",
        ),
        (
            "100 MB",
            vec![0u8; 100 << 20],
            enc.clone(),
            ErrorCode::TooLarge,
            "exceeds the limit",
        ),
    ];
    for (name, bytes, enc, code, text) in cases {
        let err = raw_query(&session, &key, bytes, enc).await.expect_err(name);
        println!("{name}: {:?}: {}", err.code, err.message);
        assert_eq!(err.code, code, "{name}: {}", err.message);
        assert!(
            err.message.contains(text),
            "{name}: expected `{text}` in `{}`",
            err.message
        );
    }
    // Nothing was stored, and a valid demo still goes in.
    assert_refused(
        ask_empty::<DemoList>(&session, &keys().demo_list("pour"), "").await,
        ErrorCode::NotFound,
        "the demos of a skill that has none",
    );
    let added: DemoAdded = ask(&session, &key, "", Some(&good), T).await.unwrap();
    assert_eq!(added.id, 1);
    // A demo that does not fit the skill's earlier ones.
    let other = reach_demos(&ReachTask::two_frames(3, 1));
    let other = DemoUpload {
        dt: other.dt,
        frame_names: other.frames.clone(),
        demo: WireDemo::from_demo(&other.demos[0]).unwrap(),
        request_id: 0,
    };
    let reply = assert_refused(
        ask::<DemoUpload, DemoAdded>(&session, &key, "", Some(&other), T).await,
        ErrorCode::Conflict,
        "a 3-D demo after 2-D ones",
    );
    assert!(reply.message.contains("2-D"), "{}", reply.message);

    // Bad training requests.
    let err = train(&session, "pour", TrainingSettings::with_components(0))
        .await
        .unwrap_err();
    assert!(
        err.to_string().contains("components must be between"),
        "{err}"
    );
    let err = train(&session, "pour", TrainingSettings::with_components(65))
        .await
        .unwrap_err();
    assert!(err.to_string().contains("at most 64"), "{err}");
    assert_refused(
        train(&session, "nothing", TrainingSettings::with_components(2)).await,
        ErrorCode::NotFound,
        "training a skill without demos",
    );
    // Too many components for the data: the job fails with EM's message.
    let done = train_and_wait(&session, "pour", 60, Duration::from_secs(30)).await;
    assert_eq!(done.state, JobState::Failed);
    assert!(
        done.message.contains("use fewer components"),
        "{}",
        done.message
    );
    // Names that would escape a key or a directory.
    let err = ask_empty::<DemoList>(&session, "skill/demos/../list", "").await;
    assert!(err.is_err());
    let err = ask_empty::<DemoUpload>(
        &session,
        &keys().demo_get("pour", 1).replace("/1", "/x"),
        "",
    )
    .await
    .unwrap_err();
    assert!(err.to_string().contains("not a demo id"), "{err}");

    // Still serving.
    let list: DemoList = ask_empty(&session, &keys().demo_list("pour"), "")
        .await
        .unwrap();
    assert_eq!(list.demos.len(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_training_can_be_cancelled() {
    let dir = temp_dir("cancel");
    let (_trainer, session) = serving_trainer(&dir, &[]).await;
    let file = reach_2d(4);
    add_all(&session, "reach", &file).await;
    let accepted = train(&session, "reach", long_settings()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _: JobStatus = ask(
        &session,
        &keys().train_cancel("reach"),
        "",
        Some(&CancelRequest { job: accepted.job }),
        T,
    )
    .await
    .unwrap();
    let deadline = Instant::now() + T;
    loop {
        let job = listed_job(&session, accepted.job).await;
        if job.state == JobState::Cancelled {
            assert!(
                job.iteration > 0 && job.iteration < 50_000,
                "cancelled mid-way at {}",
                job.iteration
            );
            break;
        }
        assert!(Instant::now() < deadline, "not cancelled: {job:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_refused(
        ask_empty::<ModelMessage>(&session, &keys().model("reach"), "").await,
        ErrorCode::NotFound,
        "a cancelled job stores no model",
    );
    assert_refused(
        ask::<CancelRequest, JobStatus>(
            &session,
            &keys().train_cancel("reach"),
            "",
            Some(&CancelRequest { job: 999 }),
            T,
        )
        .await,
        ErrorCode::NotFound,
        "cancelling an unknown job",
    );
}

/// The trainer's reproduce query gives exactly what `skill reproduce` writes for the same model
/// and situation (moving frame, variable stiffness, stochastic samples), and refuses bad plans.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reproduce_query_equals_skill_reproduce() {
    let dir = temp_dir("plan");
    let (trainer, session) = serving_trainer(&dir, &["--max-reproduce-bytes", "50000000"]).await;
    let synth = reach_2d(4);
    add_all(&session, "reach", &synth).await;
    let done = train_and_wait(&session, "reach", 3, Duration::from_secs(60)).await;
    assert_eq!(done.state, JobState::Done, "{}", done.message);
    let model: ModelMessage = ask_empty(&session, &keys().model("reach"), "")
        .await
        .unwrap();

    // A situation: start fixed, goal moving along x over the 150 steps.
    let steps = 150usize;
    let goal_b: Vec<f64> = (0..steps)
        .flat_map(|n| [0.6 + 0.001 * n as f64, 0.4])
        .collect();
    let goal_a: Vec<f64> = (0..steps).flat_map(|_| [0.0, -1.0, 1.0, 0.0]).collect();
    let request = ReproduceRequest {
        version: 0,
        frames: vec![fixed_frame_2d([0.0, 0.0]), moving_frame(goal_a, goal_b)],
        input_dim: 0,
        input: vec![],
        x0: vec![0.05, -0.02],
        dt: None,
        steps: Some(steps as u64),
        stiffness: StiffnessKind::Variable,
        kp_min: Some(40.0),
        kp_max: None,
        covariance: CovarianceKind::MomentMatched,
        samples: 2,
        seed: 5,
        noise_correlation: Some(0.2),
        q0: vec![],
    };
    let plan: Reproduction = ask(&session, &keys().reproduce("reach"), "", Some(&request), T)
        .await
        .unwrap();
    assert_eq!(
        (plan.skill.as_str(), plan.model_version, plan.steps),
        ("reach", done.model_version, steps as u64)
    );

    // The same with the CLI on the fetched model.
    let model_path = dir.join("reach.model.json");
    let frames_path = dir.join("moving.frames.json");
    let out_path = dir.join("offline.repro.json");
    std::fs::write(
        &model_path,
        serde_json::to_string(&model.model.to_model_file().unwrap()).unwrap(),
    )
    .unwrap();
    let frames = skillspring_proto::FramesFile {
        frames: request
            .frames
            .iter()
            .enumerate()
            .map(|(j, f)| f.to_spec(j, f.poses(2), 2).unwrap())
            .collect(),
        input: None,
    };
    std::fs::write(&frames_path, serde_json::to_string(&frames).unwrap()).unwrap();
    skill_ok(&reproduce_args(
        &model_path,
        &frames_path,
        "0.05,-0.02",
        &[
            "--steps",
            "150",
            "--stiffness",
            "variable",
            "--kp-min",
            "40",
            "--samples",
            "2",
            "--seed",
            "5",
            "--noise-correlation",
            "0.2",
        ],
        &out_path,
    ));
    // The file holds the reproduction and, beside it, the relevance per axis (N x P x D), which
    // the trainer's reply carries too (flat, [n][j][d]).
    let mut written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    let relevance_axes: Vec<skillspring_proto::Rows> = serde_json::from_value(
        written
            .as_object_mut()
            .unwrap()
            .remove("relevance_axes")
            .expect("skill reproduce writes relevance_axes"),
    )
    .unwrap();
    assert_eq!(relevance_axes.len(), 150);
    let offline: skillspring_proto::ReproFile = serde_json::from_value(written).unwrap();
    let remote = plan.to_repro_file().unwrap();
    assert_eq!(remote.samples.len(), 2);
    assert!(remote.stiffness.is_some());
    assert!(
        remote == offline,
        "the trainer's reproduction differs from `skill reproduce`'s"
    );
    // Exactly, as the relevance above: the same computation, and JSON floats round-trip.
    let remote_axes = plan.relevance_axes_steps().unwrap();
    assert_eq!(
        (
            remote_axes.len(),
            remote_axes[0].len(),
            remote_axes[0][0].len()
        ),
        (150, 2, 2)
    );
    assert!(
        remote_axes == relevance_axes,
        "the trainer's relevance per axis differs from `skill reproduce`'s"
    );
    println!("reproduce query == `skill reproduce`, relevance per axis too (150 steps, moving goal, variable stiffness, 2 samples)");
    let (k, v) = (
        plan.components as usize,
        (plan.input_dim + plan.dim) as usize,
    );
    assert_eq!(
        (plan.world_mu.len(), plan.world_sigma.len()),
        (k * v, k * v * v)
    );

    // Refusals: unknown skill, wrong frame count, NaN, wrong x0, too large, bad version.
    let plan_refused = |r: Result<Reproduction, LinkError>| refused(r, "a reproduce query");
    let e = plan_refused(ask(&session, &keys().reproduce("nope"), "", Some(&request), T).await);
    assert_eq!(e.code, ErrorCode::NotFound, "{}", e.message);
    let mut one_frame = request.clone();
    one_frame.frames.pop();
    let e = plan_refused(
        ask(
            &session,
            &keys().reproduce("reach"),
            "",
            Some(&one_frame),
            T,
        )
        .await,
    );
    assert!(
        e.code == ErrorCode::BadRequest && e.message.contains("frames"),
        "{}",
        e.message
    );
    let mut nan = request.clone();
    nan.frames[0].b[1] = f64::NAN;
    let e = plan_refused(ask(&session, &keys().reproduce("reach"), "", Some(&nan), T).await);
    assert_eq!(e.code, ErrorCode::BadRequest, "{}", e.message);
    let mut x0 = request.clone();
    x0.x0 = vec![0.0; 3];
    let e = plan_refused(ask(&session, &keys().reproduce("reach"), "", Some(&x0), T).await);
    assert!(
        e.code == ErrorCode::BadRequest && e.message.contains("x0"),
        "{}",
        e.message
    );
    let mut large = request.clone();
    large.frames[1] = fixed_frame_2d([0.5, 0.5]);
    large.steps = Some(1_000_000);
    large.samples = 10;
    let e = plan_refused(ask(&session, &keys().reproduce("reach"), "", Some(&large), T).await);
    assert_eq!(e.code, ErrorCode::TooLarge, "{}", e.message);
    let mut version = request.clone();
    version.version = 7;
    let e = plan_refused(ask(&session, &keys().reproduce("reach"), "", Some(&version), T).await);
    assert_eq!(e.code, ErrorCode::NotFound, "{}", e.message);
    println!("refused: {}", e.message);
    drop(session);
    let mut trainer = trainer;
    assert!(trainer
        .terminate(Duration::from_secs(10))
        .is_some_and(|s| s.success()));
}

fn upload(file: &DemosFile, index: usize, request_id: u64) -> DemoUpload {
    DemoUpload {
        dt: file.dt,
        frame_names: file.frames.clone(),
        demo: WireDemo::from_demo(&file.demos[index]).unwrap(),
        request_id,
    }
}

/// [`upload`] of demo `index` with its first frame only (request id 0): under a trainer's
/// `--max-frames 1`.
fn one_frame_upload(file: &DemosFile, index: usize) -> DemoUpload {
    let mut up = upload(file, index, 0);
    up.frame_names.truncate(1);
    up.demo.frames.truncate(1);
    up
}

/// The error reply in `result`; a success, or no reply at all, panics naming `what`.
#[track_caller]
fn refused<T: std::fmt::Debug>(result: Result<T, LinkError>, what: &str) -> ErrorReply {
    match result {
        Err(LinkError::Service { reply, .. }) => reply,
        other => panic!("{what}: expected an error reply, got {other:?}"),
    }
}

/// The error reply in `result`, checked to carry `code` (the trainer refused for that reason,
/// not another).
#[track_caller]
fn assert_refused<T: std::fmt::Debug>(
    result: Result<T, LinkError>,
    code: ErrorCode,
    what: &str,
) -> ErrorReply {
    let reply = refused(result, what);
    assert_eq!(reply.code, code, "{what}: {}", reply.message);
    reply
}

/// The refusal of a request, as `(code, message)`.
async fn refusal<Req: Message, Resp: Message + std::fmt::Debug>(
    session: &zenoh::Session,
    key: &str,
    request: &Req,
) -> (ErrorCode, String) {
    let reply = refused(
        ask::<Req, Resp>(session, key, "", Some(request), T).await,
        key,
    );
    (reply.code, reply.message)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_limit_is_refused_with_its_name_and_repeated_adds_are_stored_once() {
    let dir = temp_dir("limits");
    let (_trainer, session) = serving_trainer(
        &dir,
        &[
            "--max-frames",
            "1",
            "--max-samples-per-demo",
            "150",
            "--max-demos-per-skill",
            "2",
            "--max-skills",
            "2",
            "--max-request-bytes",
            "256",
            "--max-training-bytes",
            "250000",
        ],
    )
    .await;
    let short = reach_2d_of(4, 100);
    let one_frame = |i| one_frame_upload(&short, i);
    // Two frames where one is allowed; 200 samples where 150 are.
    let (code, message) =
        refusal::<_, DemoAdded>(&session, &keys().demo_add("a"), &upload(&short, 0, 0)).await;
    println!("{code:?}: {message}");
    assert_eq!(code, ErrorCode::TooLarge);
    assert!(message.contains("max_frames"), "{message}");
    let long = reach_2d(1);
    let up = one_frame_upload(&long, 0);
    let (code, message) = refusal::<_, DemoAdded>(&session, &keys().demo_add("a"), &up).await;
    println!("{code:?}: {message}");
    assert!(code == ErrorCode::TooLarge && message.contains("max_samples_per_demo"));

    // The same request id twice: one demo, the same answer.
    let mut first = one_frame(0);
    first.request_id = 77;
    let a: DemoAdded = ask(&session, &keys().demo_add("a"), "", Some(&first), T)
        .await
        .unwrap();
    let again: DemoAdded = ask(&session, &keys().demo_add("a"), "", Some(&first), T)
        .await
        .unwrap();
    assert_eq!(a, again);
    let list: DemoList = ask_empty(&session, &keys().demo_list("a"), "")
        .await
        .unwrap();
    assert_eq!(list.demos.len(), 1, "{list:?}");

    // Training memory with the largest K (64): 100 + 150 samples of V = 3 in one frame need
    // 8 * 250 * (2 * 3 + 2 * 64 + 3) = 274 000 bytes, over 250 000.
    let mid = reach_2d_of(1, 150);
    let up = one_frame_upload(&mid, 0);
    let (code, message) = refusal::<_, DemoAdded>(&session, &keys().demo_add("a"), &up).await;
    println!("{code:?}: {message}");
    assert!(code == ErrorCode::TooLarge && message.contains("max_training_bytes"));

    // Demos per skill and skills: a second skill takes 2 demos (219 200 bytes to train), not
    // a third; and there is no third skill.
    for i in 0..2 {
        let _: DemoAdded = ask(&session, &keys().demo_add("b"), "", Some(&one_frame(i)), T)
            .await
            .unwrap();
    }
    let (code, message) =
        refusal::<_, DemoAdded>(&session, &keys().demo_add("b"), &one_frame(2)).await;
    println!("{code:?}: {message}");
    assert!(code == ErrorCode::TooLarge && message.contains("max_demos_per_skill"));
    let (code, message) =
        refusal::<_, DemoAdded>(&session, &keys().demo_add("c"), &one_frame(0)).await;
    println!("{code:?}: {message}");
    assert!(code == ErrorCode::TooLarge && message.contains("max_skills"));

    // A payload over max_request_bytes on another key.
    let big = ReproduceRequest {
        input: vec![0.0; 64],
        ..plan_request(vec![], vec![], None)
    };
    let (code, message) = refusal::<_, Reproduction>(&session, &keys().reproduce("a"), &big).await;
    println!("{code:?}: {message}");
    assert!(code == ErrorCode::TooLarge && message.contains("max_request_bytes"));

    // Settings: the same message as `skill train` gives offline, BadRequest; a
    // variable-stiffness range with NaN (TrainRequest/3) is refused the same way, and the
    // trainer answers the next query.
    let refused = |settings: TrainingSettings| {
        let session = &session;
        async move {
            let bad = TrainRequest { settings };
            let (code, message) =
                refusal::<_, TrainAccepted>(session, &keys().train("a"), &bad).await;
            println!("{code:?}: {message}");
            assert_eq!(code, ErrorCode::BadRequest);
            message
        }
    };
    let message = refused(TrainingSettings {
        min_iter: 0,
        ..TrainingSettings::with_components(2)
    })
    .await;
    assert_eq!(
        message,
        "settings: min_iter must be at least 1 (EM compares each iteration with the one before), got 0"
    );
    let message = refused(TrainingSettings {
        variable_stiffness: Some(skillspring_proto::KpRange {
            kp_min: f64::NAN,
            kp_max: 200.0,
        }),
        ..TrainingSettings::with_components(2)
    })
    .await;
    assert_eq!(
        message,
        "settings: variable stiffness needs 0 < kp_min <= kp_max, both finite, got kp_min = NaN, kp_max = 200"
    );
    let jobs: JobList = ask_empty(&session, &keys().train_jobs("a"), "")
        .await
        .unwrap();
    println!(
        "the trainer still answers: {} jobs of skill a",
        jobs.jobs.len()
    );
}
