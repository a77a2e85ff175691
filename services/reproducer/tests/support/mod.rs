//! What the reproducer's process tests share: the process handle (SIGTERM on drop), raw
//! control queries, publications and the counts of its exit line.
#![allow(dead_code)]

pub mod rig;

use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use skillspring_proto::link::{decode_payload, encoding};
use skillspring_proto::wire::*;
use zenoh::Session;

pub const WAIT: Duration = Duration::from_secs(20);

/// A reproducer process: SIGTERM (clean exit, its shared memory removed) or SIGKILL on drop.
pub struct Reproducer {
    pub child: Child,
    pub log: PathBuf,
}

impl Reproducer {
    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// SIGTERM, then waits (bounded) for the exit; `true` if it exited successfully.
    pub fn terminate(&mut self) -> bool {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + WAIT;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.success();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for Reproducer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.terminate();
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One control query with a raw payload: `None` if no reply came within 2 s.
pub async fn control(
    session: &Session,
    key: &str,
    body: Vec<u8>,
) -> Option<Result<ReproducerStatus, ErrorReply>> {
    let replies = session
        .get(key)
        .payload(body)
        .encoding(encoding::<ReproducerControl>())
        .timeout(Duration::from_secs(2))
        .await
        .expect("a query");
    let reply = replies.recv_async().await.ok()?;
    Some(match reply.result() {
        Ok(sample) => Ok(
            decode_payload(Some(sample.encoding()), Some(sample.payload()))
                .expect("a ReproducerStatus"),
        ),
        Err(err) => {
            Err(decode_payload(Some(err.encoding()), Some(err.payload())).expect("an ErrorReply"))
        }
    })
}

pub fn status_query() -> Vec<u8> {
    encode(&ReproducerControl {
        command: ControlCommand::Status,
        time_scale: 1.0,
        skill: String::new(),
    })
}

pub async fn put(session: &Session, key: &str, body: Vec<u8>, encoding: zenoh::bytes::Encoding) {
    session
        .put(key, body)
        .encoding(encoding)
        .await
        .expect("a publication");
}

/// The value of `name=N` in the reproducer's "stopped" log line.
pub fn logged_count(log: &str, name: &str) -> Option<u64> {
    let line = log.lines().find(|l| l.contains("stopped"))?;
    let rest = &line[line.find(&format!("{name}="))? + name.len() + 1..];
    rest.split(|c: char| !c.is_ascii_digit())
        .next()?
        .parse()
        .ok()
}
