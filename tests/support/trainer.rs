//! The trainer as a process on a loopback port with its own data directory, and the requests
//! the tests make of it.

use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, LinkError};
use skillspring_proto::wire::{DemoAdded, DemoList, DemoUpload, Message, WireDemo};
use skillspring_proto::DemosFile;

use crate::Process;

/// A running trainer process.
pub struct Trainer {
    pub process: Process,
    pub endpoint: String,
    pub data_dir: PathBuf,
    port: u16,
    extra: Vec<String>,
}

impl Trainer {
    /// Starts `skillspring-trainer --listen tcp/127.0.0.1:PORT --data-dir DIR` (stderr to a log file).
    pub fn start(port: u16, data_dir: &Path, extra: &[&str]) -> Trainer {
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let log = data_dir.with_extension(format!(
            "{}.log",
            Instant::now().elapsed().as_nanos() + u128::from(port)
        ));
        let data = data_dir.to_str().expect("a UTF-8 data dir");
        let mut args = vec!["--listen", endpoint.as_str(), "--data-dir", data];
        args.extend(extra);
        Trainer {
            process: Process::spawn_logging("skillspring-trainer", &args, &log, "info"),
            endpoint,
            data_dir: data_dir.to_path_buf(),
            port,
            extra: crate::strings(extra),
        }
    }

    /// Another trainer on this one's port and data directory with its flags, as after a crash
    /// or a stop (this one must have exited: the store's lock is the data directory's).
    pub fn start_again(&self) -> Trainer {
        let extra: Vec<&str> = self.extra.iter().map(String::as_str).collect();
        Trainer::start(self.port, &self.data_dir, &extra)
    }

    pub fn log_text(&self) -> String {
        self.process.log_text()
    }

    /// SIGKILL, as a crash.
    pub fn kill(&mut self) {
        self.process.kill();
    }

    /// SIGTERM, and the exit status within `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> Option<ExitStatus> {
        self.process.terminate(timeout)
    }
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

/// Adds every demonstration of `demos` to `skill` on the trainer, in order, each with the
/// request id `request_id()` gives; the first refusal is the error.
pub async fn add_demos_with(
    session: &zenoh::Session,
    keys: &Keys,
    skill: &str,
    demos: &DemosFile,
    timeout: Duration,
    mut request_id: impl FnMut() -> u64,
) -> Result<(), String> {
    for d in &demos.demos {
        let up = DemoUpload {
            dt: demos.dt,
            frame_names: demos.frames.clone(),
            demo: WireDemo::from_demo(d).map_err(|e| e.to_string())?,
            request_id: request_id(),
        };
        ask::<_, DemoAdded>(session, &keys.demo_add(skill), "", Some(&up), timeout)
            .await
            .map_err(|e| format!("demo add: {e}"))?;
    }
    Ok(())
}

/// [`add_demos_with`] request id 0 (no deduplication).
pub async fn add_demos(
    session: &zenoh::Session,
    keys: &Keys,
    skill: &str,
    demos: &DemosFile,
    timeout: Duration,
) -> Result<(), String> {
    add_demos_with(session, keys, skill, demos, timeout, || 0).await
}
