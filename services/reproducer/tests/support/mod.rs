//! What the reproducer's process tests share: a reproducer process of the test's own, raw
//! control queries and publications (processes, sessions and log counts:
//! `skillspring-test-support`).
#![allow(dead_code)]

pub mod rig;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{decode_payload, encoding};
use skillspring_proto::wire::*;
use skillspring_test_support::session::{control_request, listening_session};
use skillspring_test_support::{free_port, Process};
use zenoh::Session;

pub const WAIT: Duration = Duration::from_secs(20);

/// The zenoh key prefix and the iceoryx2 prefix of the test tagged `tag`.
pub fn prefixes(tag: &str) -> (String, String) {
    (format!("{tag}z"), format!("{tag}_"))
}

/// A reproducer process of the test's own (zenoh key prefix, iceoryx2 prefix and robot id from
/// its tag), connected to the test's session, which listens on a free loopback port.
pub struct LiveReproducer {
    pub session: Session,
    pub keys: Keys,
    /// Its control key.
    pub key: String,
    /// SIGTERM on drop (a clean exit removes its shared memory), SIGKILL after [`WAIT`].
    pub process: Process,
}

impl LiveReproducer {
    /// Starts `skillspring-reproducer` for `robot`, skill `reach` with frame `goal` streamed,
    /// and `extra`; waits (bounded: the session may still be connecting) for its first reply to
    /// a Status query, returned.
    pub async fn start(
        tag: &str,
        robot: &str,
        extra: &[&str],
    ) -> (LiveReproducer, Result<ReproducerStatus, ErrorReply>) {
        let (zenoh_prefix, iox_prefix) = prefixes(tag);
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let session = listening_session(&endpoint).await;
        let log = std::env::temp_dir().join(format!("{tag}-reproducer.log"));
        // A fresh log: the exit line's counts are read from it.
        let _ = std::fs::remove_file(&log);
        let mut command = Command::new(env!("CARGO_BIN_EXE_skillspring-reproducer"));
        command
            .args([
                "--robot",
                robot,
                "--skill",
                "reach",
                "--frame",
                "goal=stream",
            ])
            .args(["--prefix", &zenoh_prefix, "--iox-prefix", &iox_prefix])
            .args(["--connect", &endpoint])
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null());
        let process =
            Process::start("skillspring-reproducer", &mut command, &log).terminate_on_drop(WAIT);
        let keys = Keys::new(&zenoh_prefix).unwrap();
        let key = keys.reproducer_control(robot);
        let live = LiveReproducer {
            session,
            keys,
            key,
            process,
        };
        let deadline = Instant::now() + WAIT;
        loop {
            if let Some(reply) = control(&live.session, &live.key, status_query()).await {
                return (live, reply);
            }
            assert!(
                Instant::now() < deadline,
                "no status from the reproducer\n{}",
                live.process.log_text()
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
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
    encode(&control_request(ControlCommand::Status, 1.0, ""))
}

pub async fn put(session: &Session, key: &str, body: Vec<u8>, encoding: zenoh::bytes::Encoding) {
    session
        .put(key, body)
        .encoding(encoding)
        .await
        .expect("a publication");
}
