//! Helpers for the integration tests: the real binaries started as separate processes on a
//! free loopback port with a temporary data directory, and a zenoh client session that talks
//! to them (multicast scouting off).

pub mod fuzz;
pub mod live;

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, Endpoints, LinkError};
use skillspring_proto::wire::{DemoList, Message};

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
pub fn skill(args: &[&str]) -> std::process::Output {
    Command::new(binary("skill"))
        .args(args)
        .output()
        .expect("run skill")
}

/// A loopback port nothing listens on right now.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// A fresh directory under the system temp dir.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "skillspring-it-{}-{name}-{}",
        std::process::id(),
        free_port()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temp dir");
    dir
}

/// A running trainer process.
pub struct Trainer {
    pub child: Child,
    pub endpoint: String,
    pub data_dir: PathBuf,
    pub log: PathBuf,
}

impl Trainer {
    /// Starts `skillspring-trainer --listen tcp/127.0.0.1:PORT --data-dir DIR` (stderr to a log file).
    pub fn start(port: u16, data_dir: &Path, extra: &[&str]) -> Trainer {
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let log = data_dir.with_extension(format!(
            "{}.log",
            Instant::now().elapsed().as_nanos() + u128::from(port)
        ));
        let log_file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .expect("a log file");
        let child = Command::new(binary("skillspring-trainer"))
            .args(["--listen", &endpoint, "--data-dir"])
            .arg(data_dir)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log_file)
            .spawn()
            .expect("start the trainer");
        Trainer {
            child,
            endpoint,
            data_dir: data_dir.to_path_buf(),
            log,
        }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGKILL, as a crash.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, and the exit status within `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Trainer {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A client session connected to `endpoint` (peer mode, no multicast), listening on an
/// ephemeral loopback port so that the peers it learns of through gossip can reach it.
pub async fn client(endpoint: &str) -> zenoh::Session {
    Endpoints {
        mode: Some("peer".into()),
        listen: vec!["tcp/127.0.0.1:0".into()],
        connect: vec![endpoint.to_string()],
        config_file: None,
    }
    .open()
    .await
    .expect("a client session")
}

/// Waits until the trainer answers a query (any answer, an error reply included).
pub async fn wait_until_serving(session: &zenoh::Session, keys: &Keys, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    loop {
        match ask::<DemoList, DemoList>(
            session,
            &keys.demo_list("probe"),
            "",
            None,
            Duration::from_millis(500),
        )
        .await
        {
            Ok(_) | Err(LinkError::Service { .. }) => return,
            Err(e) => {
                assert!(
                    Instant::now() < deadline,
                    "the trainer did not start serving within {timeout:?}: {e}"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// A request with no message.
pub async fn ask_empty<Resp: Message>(
    session: &zenoh::Session,
    key: &str,
    parameters: &str,
) -> Result<Resp, LinkError> {
    ask::<DemoList, Resp>(session, key, parameters, None, Duration::from_secs(10)).await
}

/// The pbdlib reference data beside the project, if present.
pub fn pbdlib_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/pbdlib");
    dir.join("lqr01.demos.json").exists().then_some(dir)
}

/// Adds every demonstration of `demos` to `skill` on the trainer, in order (request id 0);
/// the first refusal is the error.
pub async fn add_demos(
    session: &zenoh::Session,
    keys: &Keys,
    skill: &str,
    demos: &skillspring_proto::DemosFile,
    timeout: Duration,
) -> Result<(), String> {
    use skillspring_proto::wire::{DemoAdded, DemoUpload, WireDemo};
    for d in &demos.demos {
        let up = DemoUpload {
            dt: demos.dt,
            frame_names: demos.frames.clone(),
            demo: WireDemo::from_demo(d).map_err(|e| e.to_string())?,
            request_id: 0,
        };
        ask::<_, DemoAdded>(session, &keys.demo_add(skill), "", Some(&up), timeout)
            .await
            .map_err(|e| format!("demo add: {e}"))?;
    }
    Ok(())
}
