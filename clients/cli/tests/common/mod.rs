//! What the `skill` tests share: running the binary, scratch folders, reading its output, and
//! the real skillspring-trainer started on a free loopback port with a temporary data dir.

#![allow(dead_code)] // each test file uses its own part of this

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub fn skill(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skill"))
        .args(args)
        .output()
        .expect("run skill")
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

/// A loopback port with nothing listening on it (just released by the OS).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A binary of the workspace beside the test executables' `deps` folder (`cargo build
/// --release --workspace` puts it there).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let deps = exe.parent().expect("the test's folder");
    let path = deps.parent().expect("target/<profile>").join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --release --workspace` first",
        path.display()
    );
    path
}

/// The real skillspring-trainer on a free loopback port (multicast scouting is off by
/// default), its data in a fresh folder, its log beside it; killed when dropped.
pub struct Trainer {
    child: Child,
    pub connect: String,
    pub log: PathBuf,
}

impl Trainer {
    pub fn start(dir: &Path, extra: &[&str]) -> Trainer {
        let connect = format!("tcp/127.0.0.1:{}", free_port());
        let log = dir.join("trainer.log");
        let child = Command::new(binary("skillspring-trainer"))
            .args(["--listen", &connect, "--data-dir"])
            .arg(dir.join("trainer-data"))
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("a log file"))
            .spawn()
            .expect("start the trainer");
        let trainer = Trainer {
            child,
            connect,
            log,
        };
        trainer.wait_until_serving();
        trainer
    }

    /// Until the trainer answers (any answer, an error included), so that the first command
    /// of a test is not the one that finds it still starting.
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
                std::fs::read_to_string(&self.log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Trainer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
