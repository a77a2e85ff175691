//! The remote commands of `skill` against the real skillspring-trainer (started on a free
//! loopback port with a temporary data dir), against nobody, and the deployment files.

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_proto::{DemosFile, FramesFile, ModelFile};

use common::{
    free_port, manifest_dir, ok, one_line_error, s, scratch, skill, stderr, stdout, Trainer,
};

#[test]
fn deploy_zenoh_configs_parse_with_zenoh() {
    let deploy = manifest_dir().join("../../deploy");
    for (file, mode, listen) in [
        ("zenoh-peer.json5", r#""peer""#, r#"["tcp/127.0.0.1:7447"]"#),
        (
            "zenohd-router.json5",
            r#""router""#,
            r#"["tcp/0.0.0.0:7447"]"#,
        ),
    ] {
        let config = zenoh::Config::from_file(deploy.join(file)).unwrap();
        assert_eq!(config.get_json("mode").unwrap(), mode, "{file}");
        assert_eq!(
            config.get_json("listen/endpoints").unwrap(),
            listen,
            "{file}"
        );
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false",
            "{file}"
        );
    }
}

/// Every key of the trainer's settings file.
const TRAINER_KEYS: [&str; 18] = [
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
    "trash_seconds",
];

/// A trainer config file of the repository (`path` in it): its text and its table, every key
/// of which is checked to be one of the trainer's.
fn trainer_config(path: &str) -> (String, toml::Table) {
    let text = std::fs::read_to_string(manifest_dir().join("../..").join(path)).unwrap();
    let table: toml::Table = text.parse().unwrap();
    for key in table.keys() {
        assert!(
            TRAINER_KEYS.contains(&key.as_str()),
            "unknown key {key} in {path}"
        );
    }
    (text, table)
}

#[test]
fn deploy_trainer_toml_uses_the_trainers_keys() {
    let (text, table) = trainer_config("deploy/trainer.toml");
    for key in TRAINER_KEYS {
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
fn deploy_trainer_host_toml_uses_the_trainers_keys() {
    let (_, table) = trainer_config("deploy/hosts/trainer-host.toml");
    assert_eq!(
        table["zenoh_config"].as_str(),
        Some("/etc/skillspring/trainer.json5")
    );
    assert_eq!(table["data_dir"].as_str(), Some("/var/lib/skillspring"));
    // Set, these would replace the zenoh file's: its client mode and the router's endpoint.
    for key in ["listen", "connect", "mode"] {
        assert!(
            !table.contains_key(key),
            "{key} would override trainer.json5"
        );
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
        // With nobody there, zenoh ends the query at once (no route) or at its timeout.
        let nobody = format!("nobody answered on {key}: is the service running and reachable (--connect), and does the router's access control let this certificate ask it?");
        let late = format!(
            "no reply on {key} within 1s: is the service running and reachable (--connect)?"
        );
        assert!(
            err.ends_with(&nobody) || err.ends_with(&late),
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
    let err = one_line_error(&out);
    let refused = format!(
        "error: {}: demo 0 of 2 was not added (none of the file is stored): ",
        demos.display()
    );
    assert!(
        err.starts_with(&format!("{refused}nobody answered"))
            || err.starts_with(&format!("{refused}no reply")),
        "{err}"
    );
}

/// Writes `demos` 2-D reach demonstrations of `samples` samples each, two frames.
fn write_demos(path: &Path, demos: usize, samples: usize) -> DemosFile {
    let file = reach_demos(&ReachTask {
        samples,
        ..ReachTask::two_frames(2, demos)
    });
    std::fs::write(path, serde_json::to_string(&file).unwrap()).unwrap();
    file
}

#[test]
fn demos_training_and_models_round_trip_through_a_trainer() {
    let dir = scratch("round-trip");
    // K = 100 passes the trainer's limit, so that EM itself refuses it (below).
    let trainer = Trainer::start(&dir, &["--max-components", "100"]);
    let c = trainer.connect.as_str();
    let demos = dir.join("reach.demos.json");
    let file = write_demos(&demos, 3, 60);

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
        "error: skill/demos/pour/delete/3: demo 3 of skill `pour` is already deleted (in the trash: `skill demo restore --skill pour 3` brings it back)"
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
            "error: {}: demo 1 of 3 was not added (demo 0 is stored, as id 4): skill/demos/pour/add: demo: t has 60 numbers but 1 were expected",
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
    // The trainer publishes the start of the run (iteration 0), then every EM iteration.
    for line in [
        "job 1 running: iteration 0/100",
        "job 1 running: iteration 10/100",
    ] {
        assert!(progress.contains(line), "{progress}");
    }
    assert!(
        !progress.contains("job 1 running: iteration 1/100"),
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
        "error: skill/model/pour: skill `pour` has no model version 9"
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
    // The trainer runs one job per skill at a time: let job 2 end.
    assert_eq!(wait_for_job_end(c, "pour", 2), "done");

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
    // Newest first: job 1 is the last row.
    assert!(table.lines().last().unwrap().contains("done"), "{table}");
    assert!(table.lines().any(|l| l.contains("failed")), "{table}");
    drop(trainer);
}

/// The state of job `job` of `skill_name` once it has ended (`skill job ls` until then).
fn wait_for_job_end(connect: &str, skill_name: &str, job: u64) -> String {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let state = job_state(connect, skill_name, job);
        if matches!(state.as_str(), "done" | "failed" | "cancelled") {
            return state;
        }
        assert!(Instant::now() < deadline, "job {job} did not end: {state}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The state of job `job` of `skill_name` in `skill job ls` (empty if it is not listed).
fn job_state(connect: &str, skill_name: &str, job: u64) -> String {
    let out = skill(&["job", "ls", "--skill", skill_name, "--connect", connect]);
    ok(&out);
    let id = job.to_string();
    stdout(&out)
        .lines()
        .skip(1)
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .find(|cells| cells.first() == Some(&id.as_str()))
        .and_then(|cells| cells.get(1).map(|c| c.to_string()))
        .unwrap_or_default()
}

/// Jobs of skills with these names are waited for in special ways.
const QUIET: &str = "quiet"; // its progress never reaches the client: it must poll the job list
const STUCK: &str = "stuck"; // runs longer than the client waits, until cancelled
const CANCELLED: &str = "flaky"; // cancelled by someone else while the client waits

/// EM that runs until cancelled: 10 000 iterations of K = 30 on the long demos take 17 s on
/// this 2-core VM, while a 2 s wait and a cancel need well under 3 s. (With K = 3 the job
/// took 1.9 s and, on a faster machine, ended before the cancel.)
const LONG_EM: [&str; 6] = [
    "--components",
    "30",
    "--min-iter",
    "9997",
    "--max-iter",
    "10000",
];

#[test]
fn waiting_survives_missing_progress_and_ends_on_cancel_or_timeout() {
    let dir = scratch("waiting");
    let trainer = Trainer::start(&dir, &[]);
    let c = trainer.connect.as_str();
    let demos = dir.join("reach.demos.json");
    write_demos(&demos, 2, 60);
    let long = dir.join("long.demos.json");
    // Long enough for `LONG_EM` to run for seconds.
    write_demos(&long, 6, 2000);
    for name in [QUIET, STUCK, CANCELLED] {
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
    for name in [STUCK, CANCELLED] {
        ok(&skill(&[
            "demo",
            "add",
            "--skill",
            name,
            s(&long),
            "--connect",
            c,
        ]));
    }

    // No progress is received: the client's zenoh configuration lets one publication on the
    // skill's progress key through every 1000 s, so the job list tells the end.
    let no_progress = dir.join("no-progress.json5");
    std::fs::write(
        &no_progress,
        format!(
            r#"{{ scouting: {{ multicast: {{ enabled: false }} }},
  downsampling: [{{ flows: ["ingress"], messages: ["put"],
    rules: [{{ key_expr: "skill/progress/{QUIET}", freq: 0.001 }}] }}] }}"#
        ),
    )
    .unwrap();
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
        "--zenoh-config",
        s(&no_progress),
    ]);
    ok(&out);
    assert!(
        stdout(&out).contains("done, model version 1"),
        "{}",
        stdout(&out)
    );
    assert!(start.elapsed() < Duration::from_secs(10));

    // Cancelled from elsewhere while waited for: the wait ends with the cancellation.
    let mut args = vec!["train", "--skill", CANCELLED, "--wait"];
    args.extend(LONG_EM);
    args.extend(["--connect", c]);
    let waiting = std::process::Command::new(env!("CARGO_BIN_EXE_skill"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while job_state(c, CANCELLED, 2) != "running" {
        assert!(Instant::now() < deadline, "job 2 does not run");
        std::thread::sleep(Duration::from_millis(50));
    }
    ok(&skill(&[
        "job",
        "cancel",
        "--skill",
        CANCELLED,
        "2",
        "--connect",
        c,
    ]));
    let out = waiting.wait_with_output().unwrap();
    assert_eq!(
        one_line_error(&out),
        format!("error: training job 2 of {CANCELLED} was cancelled")
    );

    let mut args = vec!["train", "--skill", STUCK, "--wait"];
    args.extend(LONG_EM);
    args.extend(["--wait-timeout", "2", "--connect", c]);
    let out = skill(&args);
    assert_eq!(
        one_line_error(&out),
        format!("error: training job 3 of {STUCK} is still running after 2s (--wait-timeout); it goes on: see `skill job ls --skill {STUCK}`")
    );
    // The trainer answers a cancel with the job's state then; EM stops at its next iteration.
    let out = skill(&["job", "cancel", "--skill", STUCK, "3", "--connect", c]);
    ok(&out);
    assert_eq!(stdout(&out), "job 3: running\n");
    assert_eq!(wait_for_job_end(c, STUCK, 3), "cancelled");
    drop(trainer);
}
