//! What the `skill` tests add to the workspace's test support (`skillspring-test-support`):
//! scratch folders, reading the CLI's output and errors, and the real trainer waited for
//! through `skill` itself.

#![allow(dead_code)] // each test file uses its own part of this

use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

pub use skillspring_test_support::{free_port, skill};

/// `run(endpoint, listener)` on a two-thread runtime, the zenoh session `listener` listening
/// on `endpoint`, a free loopback port, for the `skill` commands it starts to connect to;
/// closed after.
pub fn on_loopback<T, F: std::future::Future<Output = T>>(
    run: impl FnOnce(String, zenoh::Session) -> F,
) -> T {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let listener = skillspring_test_support::session::listening_session(&endpoint).await;
        let out = run(endpoint, listener.clone()).await;
        let _ = listener.close().await;
        out
    })
}

/// `skill ARGS...` started with no stdin and its stdout and stderr piped, for
/// `skillspring_test_support::wait_output`.
pub fn spawn_skill(args: &[&str]) -> std::process::Child {
    std::process::Command::new(skillspring_test_support::binary("skill"))
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// A command's stdout as the one JSON object it must be.
pub fn stdout_json(output: &Output) -> serde_json::Value {
    serde_json::from_str(stdout(output).trim())
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {output:?}"))
}

/// A fresh folder for one test under the system temp dir.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("skill-cli-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

pub fn ok(o: &Output) {
    assert!(o.status.success(), "{}{}", stdout(o), stderr(o));
}

/// Asserts a run failed the way every error should: exit code 2, one line, no panic.
pub fn one_line_error(o: &Output) -> String {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "expected exit code 2: {err}");
    assert!(!err.contains("panicked"), "{err}");
    let last = err.trim().lines().last().unwrap_or_default().to_string();
    assert!(last.starts_with("error: "), "{err}");
    last
}

/// `skill synth --dim 2 EXTRA... -o PATH`, which must succeed.
pub fn synth_2d(path: &Path, extra: &[&str]) {
    let mut args = vec!["synth", "--dim", "2"];
    args.extend(extra);
    args.extend(["-o", s(path)]);
    let out = skill(&args);
    assert!(out.status.success(), "{out:?}");
}

pub fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The real skillspring-trainer on a free loopback port (the support crate's process, its
/// data in a fresh folder, its log beside it; killed when dropped), serving before the test's
/// first command.
pub struct Trainer {
    trainer: skillspring_test_support::trainer::Trainer,
    pub connect: String,
}

impl Trainer {
    pub fn start(dir: &Path, extra: &[&str]) -> Trainer {
        let trainer = skillspring_test_support::trainer::Trainer::start(
            free_port(),
            &dir.join("trainer-data"),
            extra,
        );
        let trainer = Trainer {
            connect: trainer.endpoint.clone(),
            trainer,
        };
        trainer.wait_until_serving();
        trainer
    }

    /// Until the trainer answers `skill` (any answer, an error included), so that the first
    /// command of a test is not the one that finds it still starting.
    fn wait_until_serving(&self) {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let out = skill(&[
                "job",
                "ls",
                "--skill",
                "probe",
                "--connect",
                &self.connect,
                "--timeout",
                "1",
            ]);
            if out.status.success() {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "the trainer did not start serving: {}\n{}",
                stderr(&out),
                self.trainer.log_text()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}
