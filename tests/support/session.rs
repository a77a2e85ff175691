//! The test's own zenoh sessions (peer mode; `Endpoints` keeps multicast scouting off, so only
//! the loopback links named here exist), its control queries to a reproducer, and a model
//! served without a trainer.

use std::time::{Duration, Instant};

use skillspring_proto::keys::Keys;
use skillspring_proto::link::{ask, decode_payload, encoding, Endpoints, LinkError};
use skillspring_proto::wire::{
    encode, ControlCommand, Message, ModelMessage, ReproducerControl, ReproducerStatus,
};
use zenoh::handlers::RingChannelHandler;
use zenoh::query::Reply;
use zenoh::sample::Sample;

/// A client session connected to `endpoint`, listening on an ephemeral loopback port so that
/// the peers it learns of through gossip can reach it.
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

/// A session that only listens on `endpoint`: the services connect to the test, so that its
/// link to each of them goes through no other.
pub async fn listening_session(endpoint: &str) -> zenoh::Session {
    Endpoints {
        mode: Some("peer".into()),
        listen: vec![endpoint.to_string()],
        connect: vec![],
        config_file: None,
    }
    .open()
    .await
    .expect("the test's listening session")
}

/// A JSON query on `key` with `body`, asked again until some reply comes (the answerer's
/// declaration may still be on its way, or the session still connecting), every 100 ms for
/// `within`: whether the reply was a sample (not an error reply), and its JSON.
pub async fn ask_json(
    session: &zenoh::Session,
    key: &str,
    body: &[u8],
    within: Duration,
) -> (bool, serde_json::Value) {
    let deadline = Instant::now() + within;
    loop {
        if let Some(reply) = first_reply(session, key, body).await {
            return json_reply(&reply);
        }
        assert!(Instant::now() < deadline, "no reply on {key} in {within:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The first reply to one query on `key` with `body`, if one comes within 2 s.
async fn first_reply(session: &zenoh::Session, key: &str, body: &[u8]) -> Option<Reply> {
    let query = session.get(key).payload(body.to_vec());
    let replies = query
        .timeout(Duration::from_secs(2))
        .await
        .expect("a query");
    replies.recv_async().await.ok()
}

/// A reply's JSON, and whether the reply was a sample (not an error reply).
fn json_reply(reply: &Reply) -> (bool, serde_json::Value) {
    let (ok, payload) = match reply.result() {
        Ok(sample) => (true, sample.payload()),
        Err(err) => (false, err.payload()),
    };
    let json = serde_json::from_slice(&payload.to_bytes()).expect("a JSON reply");
    (ok, json)
}

/// The reproducer's control request: `command` at `time_scale`, for `skill` ("": its own).
pub fn control_request(command: ControlCommand, time_scale: f64, skill: &str) -> ReproducerControl {
    ReproducerControl {
        time_scale,
        skill: skill.into(),
        ..ReproducerControl::new(command)
    }
}

/// One control query to the reproducer of `robot`.
pub async fn control(
    session: &zenoh::Session,
    keys: &Keys,
    robot: &str,
    request: &ReproducerControl,
    timeout: Duration,
) -> Result<ReproducerStatus, LinkError> {
    ask(
        session,
        &keys.reproducer_control(robot),
        "",
        Some(request),
        timeout,
    )
    .await
}

/// The next sample `subscriber` receives within `timeout`, decoded as `M`; `None` if none
/// came. A sample that is not an `M` panics: the publisher broke the wire, not the timing.
pub async fn try_next_decoded<M: Message>(
    subscriber: &RingChannelHandler<Sample>,
    timeout: Duration,
) -> Option<M> {
    let sample = tokio::time::timeout(timeout, subscriber.recv_async())
        .await
        .ok()?
        .ok()?;
    let message = decode_payload(Some(sample.encoding()), Some(sample.payload()))
        .unwrap_or_else(|e| panic!("a sample on {}: {e}", sample.key_expr()));
    Some(message)
}

/// [`try_next_decoded`], panicking with `what` when nothing comes within `timeout`.
pub async fn next_decoded<M: Message>(
    subscriber: &RingChannelHandler<Sample>,
    timeout: Duration,
    what: &str,
) -> M {
    try_next_decoded(subscriber, timeout)
        .await
        .unwrap_or_else(|| panic!("{what}: no sample within {timeout:?}"))
}

/// Holds the tests of a file to one at a time: each runs a joint side at 1 kHz and a
/// reproducer, and two such robots on 2 cores miss periods that are the host's, not theirs.
/// The mutex is async because the guard is held across the test's awaits (a panicking test
/// releases it).
pub async fn serial() -> tokio::sync::MutexGuard<'static, ()> {
    static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    SERIAL.lock().await
}

/// Answers the reproducers' ask for the latest model of `model.skill` with `model` (no
/// trainer needed), until the queryable is dropped.
pub async fn serve_model(
    session: &zenoh::Session,
    keys: &Keys,
    model: &ModelMessage,
) -> zenoh::query::Queryable<()> {
    let bytes = encode(model);
    let handle = tokio::runtime::Handle::current();
    session
        .declare_queryable(keys.model(&model.skill))
        .callback(move |query| {
            let bytes = bytes.clone();
            handle.spawn(async move {
                let _ = query
                    .reply(query.key_expr().clone(), bytes)
                    .encoding(encoding::<ModelMessage>())
                    .await;
            });
        })
        .await
        .expect("the model queryable")
}
