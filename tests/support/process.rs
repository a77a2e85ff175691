//! The built binaries as processes: found beside the test executable, started with their
//! stderr in a log file, stopped by SIGTERM (a clean exit removes their shared memory) and
//! killed when dropped, a failed test's too.

use std::ffi::OsStr;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

/// A built binary of the workspace (`cargo build --release --workspace` puts them beside the
/// test executables' `deps` folder).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    // target/<profile>/deps/<test>, or target/<profile>/<binary> for skillspring-fuzz.
    let parent = exe.parent().expect("the test's folder");
    let dir = if parent.ends_with("deps") {
        parent.parent().expect("target/<profile>")
    } else {
        parent
    };
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --release --workspace` first (deploy/test.sh does)",
        path.display()
    );
    path
}

/// Runs the `skill` CLI to the end.
pub fn skill(args: &[&str]) -> Output {
    Command::new(binary("skill"))
        .args(args)
        .output()
        .expect("run skill")
}

/// [`skill`], checked to succeed (its stderr is the failure's message).
pub fn skill_ok(args: &[&str]) -> Output {
    let out = skill(args);
    assert_success(&out, format_args!("skill {}", args.join(" ")));
    out
}

/// Asserts that the process of `out` succeeded: if not, `what` (the command) and its stderr.
pub fn assert_success(out: &Output, what: impl std::fmt::Display) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{what}: {stderr}");
}

/// `skill synth --dim <dim> --demos <demos> <extra> -o <out>`: synthetic reaches (a start and
/// a goal frame, and a distractor unless `extra` has `--no-distractor`), checked to succeed.
pub fn synth_reaches(out: &Path, dim: usize, demos: usize, extra: &[&str]) {
    let (dim, demos) = (dim.to_string(), demos.to_string());
    let mut args = vec!["synth", "--dim", &dim, "--demos", &demos];
    args.extend(extra);
    args.extend(["-o", out.to_str().expect("a UTF-8 path")]);
    skill_ok(&args);
}

/// The arguments a robot-side service (joint-sim, reproducer) starts with: its robot id and
/// the iceoryx2 prefix of its shared memory (each test its own, so that tests running at once
/// never meet), then `extra`.
pub fn robot_args(robot: &str, iox_prefix: &str, extra: &[&str]) -> Vec<String> {
    let mut args = crate::strings(&["--robot", robot, "--iox-prefix", iox_prefix]);
    args.extend(crate::strings(extra));
    args
}

/// `skillspring-joint-sim` with [`robot_args`], its stderr appended to `log`.
pub fn spawn_joint_sim(robot: &str, iox_prefix: &str, extra: &[&str], log: &Path) -> Process {
    Process::spawn(
        "skillspring-joint-sim",
        &robot_args(robot, iox_prefix, extra),
        log,
    )
}

/// `skill train` of `skill` with `components` components on the trainer at `connect`, waiting
/// for the job's end (the CLI fails if the job does).
pub fn remote_train_args<'a>(
    skill: &'a str,
    components: &'a str,
    connect: &'a str,
) -> [&'a str; 8] {
    [
        "train",
        "--skill",
        skill,
        "--components",
        components,
        "--wait",
        "--connect",
        connect,
    ]
}

/// `skill reproduce` of the model file `model` in the situation `frames` from `x0`
/// (comma-separated, at rest) with the options `extra`, the motion written to `out`.
pub fn reproduce_args<'a>(
    model: &'a Path,
    frames: &'a Path,
    x0: &'a str,
    extra: &[&'a str],
    out: &'a Path,
) -> Vec<&'a str> {
    let mut args = vec![
        "reproduce",
        utf8(model),
        "--frames",
        utf8(frames),
        "--x0",
        x0,
    ];
    args.extend(extra);
    args.extend(["-o", utf8(out)]);
    args
}

fn utf8(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 path")
}

/// `deploy/secure/make-certs.sh DIR ENDPOINT --robots ROBOTS`: a site's CA, certificates and
/// configs, one certificate per robot (`robot-<id>`).
pub fn make_certs(dir: &Path, endpoint: &str, robots: &[&str]) {
    let mut args = vec![utf8(dir), endpoint];
    let list = robots.join(",");
    if !robots.is_empty() {
        args.extend(["--robots", &list]);
    }
    let out = make_certs_run(&args);
    assert!(
        out.status.success(),
        "make-certs.sh: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `deploy/secure/make-certs.sh ARGS` to the end, whatever its exit.
pub fn make_certs_run(args: &[&str]) -> Output {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/secure/make-certs.sh");
    Command::new("bash")
        .arg(script)
        .args(args)
        .output()
        .expect("run make-certs.sh")
}

/// SIGTERM to `child`: a service's clean shutdown.
pub fn sigterm(child: &Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
}

/// SIGTERM to `child`, and its exit status if it exits within `timeout`.
pub fn terminate(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    sigterm(child);
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Ok(Some(status)) = child.try_wait() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// Waits for `child` until `timeout` (killed after it), and its output.
pub fn wait_output(mut child: Child, timeout: Duration) -> Output {
    let deadline = Instant::now() + timeout;
    while child.try_wait().expect("poll a child").is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().expect("a child's output")
}

/// A running process, SIGKILLed when dropped (after a SIGTERM, with [`Process::terminate_on_drop`]).
pub struct Process {
    pub name: String,
    pub child: Child,
    /// Where its stderr (the log) goes.
    pub log: PathBuf,
    /// How long a drop waits for a clean exit after SIGTERM; `None`: SIGKILL at once.
    drop_grace: Option<Duration>,
}

impl Process {
    /// Starts the workspace binary `name` with `RUST_LOG=warn`, its stderr appended to `log`.
    pub fn spawn(name: &str, args: &[impl AsRef<OsStr>], log: &Path) -> Process {
        Process::spawn_logging(name, args, log, "warn")
    }

    /// [`Process::spawn`] at log level `rust_log` (the exit line's counts are at `info`).
    pub fn spawn_logging(
        name: &str,
        args: &[impl AsRef<OsStr>],
        log: &Path,
        rust_log: &str,
    ) -> Process {
        let mut command = Command::new(binary(name));
        command
            .args(args)
            .env("RUST_LOG", rust_log)
            .stdout(Stdio::null());
        Process::start(name, &mut command, log)
    }

    /// Starts `command` (its arguments, environment and stdout already set) with its stderr
    /// appended to `log`.
    pub fn start(name: &str, command: &mut Command, log: &Path) -> Process {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .expect("a log file");
        let child = command
            .stderr(file)
            .spawn()
            .unwrap_or_else(|e| panic!("start {name}: {e}"));
        Process {
            name: name.to_string(),
            child,
            log: log.to_path_buf(),
            drop_grace: None,
        }
    }

    /// On drop, SIGTERM first and up to `grace` for the exit (so that the process removes its
    /// shared memory), SIGKILL only after it.
    pub fn terminate_on_drop(mut self, grace: Duration) -> Process {
        self.drop_grace = Some(grace);
        self
    }

    /// `Some(status)` once it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Its whole log.
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// The last 30 lines of its log, for a failure's message.
    pub fn log_tail(&self) -> String {
        let text = self.log_text();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(30)..].join("\n")
    }

    /// SIGTERM, and the exit status within `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        terminate(&mut self.child, timeout)
    }

    /// SIGTERM; true if it exited successfully within `timeout`.
    pub fn terminates_cleanly(&mut self, timeout: Duration) -> bool {
        self.terminate(timeout).is_some_and(|s| s.success())
    }

    /// What it wrote to a piped stdout, once it has exited (empty before, or if not piped).
    pub fn stdout_text(&mut self) -> String {
        let mut out = String::new();
        if self.exited().is_some() {
            if let Some(mut stdout) = self.child.stdout.take() {
                let _ = stdout.read_to_string(&mut out);
            }
        }
        out
    }

    /// SIGKILL, as a crash.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Some(grace) = self.drop_grace {
            if self.exited().is_none() {
                let _ = self.terminate(grace);
            }
        }
        self.kill();
    }
}
