//! `skill` against a real trainer on loopback: demos added from a file, a training waited for,
//! the model fetched, equal to what `skill train` computes offline on the same file; a poor
//! model (4 demos, K = 4) warned of and said not converged, here and on the trainer.

use std::path::Path;
use std::process::Output;

use skillspring_test_support::trainer::Trainer;
use skillspring_test_support::*;

/// `skill demo add` of every demo of `demos` to `skill`; the trainer may still be starting, so
/// the first add retries (50 times at most) until it answers.
fn add_when_up(skill_name: &str, demos: &Path, connect: &str) -> Output {
    for _ in 0..50 {
        let out = skill(&[
            "demo",
            "add",
            "--skill",
            skill_name,
            demos.to_str().unwrap(),
            "--connect",
            connect,
            "--timeout",
            "2",
        ]);
        if out.status.success() {
            return out;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    panic!("skill demo add did not succeed: is the trainer up?")
}

#[test]
fn remote_training_through_the_cli_equals_offline_training() {
    let dir = temp_dir("cli");
    let port = free_port();
    let trainer = Trainer::start(port, &dir.join("data"), &[]);
    let connect = trainer.endpoint.clone();
    let demos = dir.join("reach.demos.json");
    synth_reaches(&demos, 3, 4, &[]);

    let added = add_when_up("reach", &demos, &connect);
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

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).to_string()
}

/// The poor model: 4 synthetic demos with K = 4. `skill train` here and on the trainer
/// warns of fewer than 2 demos per component and says EM stopped at max_iter, not converged;
/// K = 2 on the same demos converges, with neither. `skill reproduce` warns of a plan whose
/// first attractor is far from x0.
#[test]
fn four_demos_with_four_components_are_warned_of_and_em_at_the_cap_says_not_converged() {
    let dir = temp_dir("poor");
    let trainer = Trainer::start(free_port(), &dir.join("data"), &[]);
    let connect = trainer.endpoint.clone();
    let demos = dir.join("reach.demos.json");
    let demos_arg = demos.to_str().unwrap();
    synth_reaches(&demos, 2, 4, &[]);
    let few = "warning: 4 demos for K = 4 components, fewer than 2 per component";
    let capped = "99 EM iterations, not converged (EM stopped at max_iter)";
    let em = "warning: EM did not converge: it stopped at the iteration cap (99 iterations, max_iter = 100)";

    // Here: `skill train` with `k` components into `model`, its stderr printed.
    let train_here = |k: &str, model: &Path| {
        let to = model.to_str().unwrap();
        let out = skill_ok(&["train", demos_arg, "--components", k, "-o", to]);
        let stderr = text(&out.stderr);
        println!("skill train, K = {k}:\n{stderr}");
        stderr
    };
    let model = dir.join("k4.model.json");
    let stderr = train_here("4", &model);
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&model).unwrap()).unwrap();
    assert_eq!(
        (&file["iterations"], &file["settings"]["max_iter"]),
        (&serde_json::json!(99), &serde_json::json!(100)),
        "the premise: EM ran to pbdlib's cap (max_iter - 1)"
    );
    for part in [few, capped, em] {
        assert!(stderr.contains(part), "{part:?} not in {stderr}");
    }
    let model2 = dir.join("k2.model.json");
    let stderr = train_here("2", &model2);
    assert!(
        !stderr.contains("warning") && !stderr.contains("not converged"),
        "{stderr}"
    );

    // A plan from the first demo's start, in its situation, starts at its attractor; one
    // from far away is warned of (`skill reproduce`).
    let demo_file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&demos).unwrap()).unwrap();
    let frames = dir.join("f.json");
    let situation = serde_json::json!({"frames": demo_file["demos"][0]["frames"]});
    std::fs::write(&frames, situation.to_string()).unwrap();
    let start = floats(&demo_file["demos"][0]["x"][0]);
    let start = format!("{},{}", start[0], start[1]);
    let plan = dir.join("plan.json");
    let far_start = "warning: the plan's first attractor is";
    for (x0, warned) in [(start.as_str(), false), ("0.5,0.5", true)] {
        let out = skill_ok(&reproduce_args(&model2, &frames, x0, &[], &plan));
        let stderr = text(&out.stderr);
        println!("skill reproduce from {x0}:\n{stderr}");
        assert_eq!(stderr.contains(far_start), warned, "{stderr}");
    }

    // On the trainer, with --wait.
    add_when_up("reach", &demos, &connect);
    let out = skill_ok(&remote_train_args("reach", "4", &connect));
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    println!("skill train --skill reach, K = 4:\n{stdout}{stderr}");
    assert!(
        stdout.contains(&format!("done, model version 1 ({capped}")),
        "{stdout}"
    );
    assert!(
        stderr.contains("iteration 99/100, not converged (EM stopped at max_iter)"),
        "the progress says so: {stderr}"
    );
    assert_eq!(stderr.matches(few).count(), 1, "once: {stderr}");
    assert_eq!(stderr.matches(em).count(), 1, "once: {stderr}");
    let ls = skill_ok(&["job", "ls", "--skill", "reach", "--connect", &connect]);
    let listing = text(&ls.stdout);
    assert!(
        listing.contains("not converged (EM stopped at max_iter); 2 warnings"),
        "{listing}"
    );
    let out = skill_ok(&remote_train_args("reach", "2", &connect));
    let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
    println!("skill train --skill reach, K = 2:\n{stdout}{stderr}");
    assert!(stdout.contains("done, model version 2"), "{stdout}");
    assert!(
        !stdout.contains("not converged") && !stderr.contains("warning"),
        "{stderr}"
    );
    drop(trainer);
}
