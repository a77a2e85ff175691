//! `skill` against a real trainer on loopback: demos added from a file, a training waited for,
//! the model fetched, equal to what `skill train` computes offline on the same file.

use skillspring_test_support::trainer::Trainer;
use skillspring_test_support::*;

#[test]
fn remote_training_through_the_cli_equals_offline_training() {
    let dir = temp_dir("cli");
    let port = free_port();
    let trainer = Trainer::start(port, &dir.join("data"), &[]);
    let connect = trainer.endpoint.clone();
    let demos = dir.join("reach.demos.json");
    skill_ok(&[
        "synth",
        "--dim",
        "3",
        "--demos",
        "4",
        "-o",
        demos.to_str().unwrap(),
    ]);

    // The trainer may still be starting: the first add retries until it answers.
    let mut added = None;
    for _ in 0..50 {
        let out = skill(&[
            "demo",
            "add",
            "--skill",
            "reach",
            demos.to_str().unwrap(),
            "--connect",
            &connect,
            "--timeout",
            "2",
        ]);
        if out.status.success() {
            added = Some(out);
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let added = added.expect("skill demo add succeeds once the trainer is up");
    let text = String::from_utf8_lossy(&added.stdout).to_string();
    let ids: Vec<&str> = text.lines().filter(|l| l.contains(": id ")).collect();
    assert_eq!(ids.len(), 4, "one `demo I: id N` line per demo: {text}");
    assert!(ids[0].starts_with("demo 0: id 1 (200 samples)"), "{text}");

    let ls = skill_ok(&["demo", "ls", "--skill", "reach", "--connect", &connect]);
    let listing = String::from_utf8_lossy(&ls.stdout);
    assert!(
        listing.lines().filter(|l| l.contains("200")).count() >= 4,
        "four demos of 200 samples: {listing}"
    );

    skill_ok(&remote_train_args("reach", "4", &connect));

    let remote = dir.join("remote.model.json");
    skill_ok(&[
        "model",
        "get",
        "--skill",
        "reach",
        "-o",
        remote.to_str().unwrap(),
        "--connect",
        &connect,
    ]);
    let local = dir.join("local.model.json");
    skill_ok(&[
        "train",
        demos.to_str().unwrap(),
        "--components",
        "4",
        "-o",
        local.to_str().unwrap(),
    ]);
    let (r, l): (serde_json::Value, serde_json::Value) = (
        serde_json::from_str(&std::fs::read_to_string(&remote).unwrap()).unwrap(),
        serde_json::from_str(&std::fs::read_to_string(&local).unwrap()).unwrap(),
    );
    for key in ["priors", "mu", "sigma", "log_likelihood", "iterations"] {
        assert_eq!(
            floats(&r[key]),
            floats(&l[key]),
            "{key} differs between `skill model get` and offline `skill train`"
        );
    }
    // The fetched model reproduces like the offline one.
    let frames = dir.join("f.json");
    let demo_file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&demos).unwrap()).unwrap();
    std::fs::write(
        &frames,
        serde_json::json!({"frames": demo_file["demos"][0]["frames"]}).to_string(),
    )
    .unwrap();
    let repro = dir.join("r.json");
    skill_ok(&reproduce_args(&remote, &frames, "0,0,0", &[], &repro));

    // Errors from the service come back as one line and exit code 2.
    let bad = skill(&[
        "train",
        "--skill",
        "nothing",
        "--components",
        "2",
        "--connect",
        &connect,
    ]);
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("no demonstrations"), "{err}");
    drop(trainer);
}
