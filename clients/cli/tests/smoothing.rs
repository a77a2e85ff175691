//! `skill train` on noisy demonstrations (the synthetic reach, 2-D, 6 demos, 2 mm of seeded
//! Gaussian noise on the positions, no dx/ddx): without `--smooth` a warning naming `--smooth`
//! goes to stderr, here and from the trainer's job (`--wait`); with `--smooth 0.15`, and on
//! clean demos, none. The model's numbers are checked in services/model/tests/smoothing.rs.

mod common;

use std::path::Path;

use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_proto::ModelFile;

use common::{ok, s, scratch, skill, stderr, Trainer};

/// The reach demos without dx/ddx, with `noise` m of Gaussian noise on every coordinate.
fn write_demos(path: &Path, noise: f64) {
    let mut file = reach_demos(&ReachTask {
        dim: 2,
        ..ReachTask::default()
    });
    let mut rng = Rng::seed(42);
    for demo in &mut file.demos {
        demo.dx = None;
        demo.ddx = None;
        for v in demo.x.iter_mut().flatten() {
            *v += noise * rng.normal();
        }
    }
    std::fs::write(path, serde_json::to_vec(&file).unwrap()).unwrap();
}

fn train_here(demos: &Path, model: &Path, extra: &[&str]) -> String {
    let mut args = vec!["train", s(demos), "--components", "6", "-o", s(model)];
    args.extend(extra);
    let out = skill(&args);
    ok(&out);
    stderr(&out)
}

#[test]
fn train_here_warns_of_derivative_noise_only_when_it_dominates() {
    let dir = scratch("smoothing-here");
    let (noisy, clean, model) = (
        dir.join("noisy.json"),
        dir.join("clean.json"),
        dir.join("m.json"),
    );
    write_demos(&noisy, 0.002);
    write_demos(&clean, 0.0);

    // 6 demos for K = 6 also get the demos-per-component warning: only the noise one is
    // looked at here.
    let err = train_here(&noisy, &model, &[]);
    println!("noisy, forward differences:\n{err}");
    assert!(err.contains("warning: derivative noise dominates"), "{err}");
    assert!(err.contains("train with --smooth 0.2"), "{err}");

    let err = train_here(&noisy, &model, &["--smooth", "0.15"]);
    println!("noisy, --smooth 0.15:\n{err}");
    assert!(!err.contains("derivative noise"), "{err}");
    let written: ModelFile = serde_json::from_slice(&std::fs::read(&model).unwrap()).unwrap();
    assert_eq!(
        written.info.settings.smooth,
        Some(0.15),
        "the model records it"
    );

    let err = train_here(&clean, &model, &[]);
    println!("clean:\n{err}");
    assert!(!err.contains("derivative noise"), "{err}");

    // A bad window is refused before any work, naming the setting.
    let out = skill(&[
        "train",
        s(&noisy),
        "--components",
        "6",
        "-o",
        s(&model),
        "--smooth",
        "0",
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("smooth must be a window in seconds"),
        "{}",
        stderr(&out)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn train_on_the_trainer_prints_the_jobs_warning_when_done() {
    let dir = scratch("smoothing-trainer");
    let trainer = Trainer::start(&dir, &[]);
    let c = trainer.connect.as_str();
    let (noisy, clean) = (dir.join("noisy.json"), dir.join("clean.json"));
    write_demos(&noisy, 0.002);
    write_demos(&clean, 0.0);
    for (skill_name, demos) in [("noisy", &noisy), ("clean", &clean)] {
        ok(&skill(&[
            "demo",
            "add",
            "--skill",
            skill_name,
            s(demos),
            "--connect",
            c,
        ]));
    }
    let train = |skill_name: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--skill",
            skill_name,
            "--components",
            "6",
            "--wait",
        ];
        args.extend(extra);
        args.extend(["--connect", c]);
        let out = skill(&args);
        ok(&out);
        stderr(&out)
    };
    let err = train("noisy", &[]);
    println!("noisy on the trainer:\n{err}");
    assert!(err.contains("warning: derivative noise dominates"), "{err}");
    assert!(err.contains("--smooth"), "{err}");
    let err = train("noisy", &["--smooth", "0.15"]);
    assert!(!err.contains("derivative noise"), "{err}");
    let err = train("clean", &[]);
    assert!(!err.contains("derivative noise"), "{err}");
    drop(trainer);
    let _ = std::fs::remove_dir_all(&dir);
}
