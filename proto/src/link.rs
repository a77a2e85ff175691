//! The zenoh side of the protocol, shared by every service and client (feature `zenoh`):
//! session configuration (multicast scouting off unless a config file says otherwise), payload
//! encodings, decoding of samples and queries, and request/reply with a timeout.

use std::path::PathBuf;
use std::time::Duration;

use zenoh::bytes::{Encoding, ZBytes};
use zenoh::Session;

use crate::wire::{decode, encode, encoding_of, DecodeError, ErrorCode, ErrorReply, Message};

/// Where a session listens and connects.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Endpoints {
    /// `peer` (default) or `client`.
    pub mode: Option<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// A zenoh configuration file (json5); flags given above still override its endpoints.
    pub config_file: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("zenoh configuration: {0}")]
    Config(String),
    #[error("cannot open the zenoh session: {0}")]
    Open(String),
    #[error(
        "no reply on {key} within {timeout:?}: is the service running and reachable (--connect)?"
    )]
    NoReply { key: String, timeout: Duration },
    /// The query ended at once with no reply: no service declared `key` to this session,
    /// which is also what a router's access control does to a request it refuses.
    #[error(
        "nobody answered on {key}: is the service running and reachable (--connect), and does the router's access control let this certificate ask it?"
    )]
    NoAnswer { key: String },
    #[error("{key}: {}", .reply.message)]
    Service { key: String, reply: ErrorReply },
    #[error("{key}: {source}")]
    Decode { key: String, source: DecodeError },
    #[error("{key}: zenoh: {message}")]
    Zenoh { key: String, message: String },
    /// A service's own session work failed: declaring a queryable, subscriber or token, or
    /// closing the session.
    #[error("zenoh: {0}")]
    Session(String),
}

impl From<zenoh::Error> for LinkError {
    fn from(e: zenoh::Error) -> Self {
        LinkError::Session(e.to_string())
    }
}

pub use crate::keys::{DEFAULT_ENDPOINT, DEFAULT_LISTEN_EPHEMERAL};

/// Reconnection of `connect` endpoints without a config file: first after 250 ms, at most
/// every second.
const RETRY: &str = "{ period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 }";

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

impl Endpoints {
    /// The zenoh configuration: the file if given, else zenoh's defaults with multicast
    /// scouting off (peers find each other through the endpoints they are given) and a
    /// reconnection period of at most a second ([`RETRY`]); then mode,
    /// listen and connect from the flags.
    pub fn config(&self) -> Result<zenoh::Config, LinkError> {
        let err = |e: Box<dyn std::error::Error + Send + Sync>| LinkError::Config(e.to_string());
        let mut c = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| LinkError::Config(format!("{}: {e}", path.display())))?,
            None => {
                let mut c = zenoh::Config::default();
                c.insert_json5("scouting/multicast/enabled", "false")
                    .map_err(err)?;
                // A lost link is tried again within a second (zenoh's default backs off to
                // 4 s): a reproducer's link to its trainer returns that much sooner.
                c.insert_json5("connect/retry", RETRY).map_err(err)?;
                c
            }
        };
        if let Some(mode) = &self.mode {
            if mode != "peer" && mode != "client" {
                return Err(LinkError::Config(format!(
                    "mode must be peer or client, got `{mode}`"
                )));
            }
            c.insert_json5("mode", &format!("{mode:?}")).map_err(err)?;
        }
        if !self.listen.is_empty() || self.config_file.is_none() {
            // Without a file, a session listens only where told (nothing for a client).
            c.insert_json5("listen/endpoints", &json_list(&self.listen))
                .map_err(err)?;
        }
        if !self.connect.is_empty() {
            c.insert_json5("connect/endpoints", &json_list(&self.connect))
                .map_err(err)?;
        }
        Ok(c)
    }

    /// Opens a session.
    pub async fn open(&self) -> Result<Session, LinkError> {
        let config = self.config()?;
        zenoh::open(config)
            .await
            .map_err(|e| LinkError::Open(e.to_string()))
    }
}

/// The zenoh encoding of a message type.
pub fn encoding<M: Message>() -> Encoding {
    Encoding::from(encoding_of::<M>())
}

/// Encodes a message as a zenoh payload.
pub fn payload<M: Message>(message: &M) -> ZBytes {
    ZBytes::from(encode(message))
}

/// Decodes a payload received with `encoding`, checking the schema.
pub fn decode_payload<M: Message>(
    encoding: Option<&Encoding>,
    payload: Option<&ZBytes>,
) -> Result<M, DecodeError> {
    let encoding = encoding.map(|e| e.to_string()).unwrap_or_default();
    let bytes = payload.map(|p| p.to_bytes()).unwrap_or_default();
    decode(&encoding, &bytes)
}

/// The text a caught panic carried (`panic!` with a literal or a format string).
pub fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// An error reply for a query.
pub fn error_reply(code: ErrorCode, message: impl Into<String>) -> ErrorReply {
    ErrorReply {
        code,
        message: message.into(),
    }
}

/// Sends a query to `key` (with `parameters`, e.g. `version=3`, and an optional request
/// message) and decodes the first reply as `Resp`; an error reply becomes
/// [`LinkError::Service`] with the service's message.
pub async fn ask<Req: Message, Resp: Message>(
    session: &Session,
    key: &str,
    parameters: &str,
    request: Option<&Req>,
    timeout: Duration,
) -> Result<Resp, LinkError> {
    let selector = if parameters.is_empty() {
        key.to_string()
    } else {
        format!("{key}?{parameters}")
    };
    let mut get = session.get(&selector).timeout(timeout);
    if let Some(r) = request {
        get = get.payload(payload(r)).encoding(encoding::<Req>());
    }
    let sent = std::time::Instant::now();
    let replies = get.await.map_err(|e| zenoh_error(key, e))?;
    first_reply(key, &replies, sent, timeout).await
}

/// [`ask`] through a querier of `key` (declared with the same timeout): its interest in the
/// answerers is what routes the query through a router.
pub async fn ask_querier<Req: Message, Resp: Message>(
    querier: &zenoh::query::Querier<'_>,
    parameters: &str,
    request: Option<&Req>,
    timeout: Duration,
) -> Result<Resp, LinkError> {
    let key = querier.key_expr().to_string();
    let mut get = querier.get().parameters(parameters);
    if let Some(r) = request {
        get = get.payload(payload(r)).encoding(encoding::<Req>());
    }
    let sent = std::time::Instant::now();
    let replies = get.await.map_err(|e| zenoh_error(&key, e))?;
    first_reply(&key, &replies, sent, timeout).await
}

fn zenoh_error(key: &str, e: zenoh::Error) -> LinkError {
    LinkError::Zenoh {
        key: key.to_string(),
        message: e.to_string(),
    }
}

/// The first of `replies` to a query sent at `sent`, decoded.
async fn first_reply<Resp: Message>(
    key: &str,
    replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
    sent: std::time::Instant,
    timeout: Duration,
) -> Result<Resp, LinkError> {
    let reply = match replies.recv_async().await {
        Ok(reply) => reply,
        // The replies ended before the timeout: zenoh's final came with nothing before it.
        Err(_) if sent.elapsed() < timeout => {
            return Err(LinkError::NoAnswer {
                key: key.to_string(),
            })
        }
        Err(_) => {
            return Err(LinkError::NoReply {
                key: key.to_string(),
                timeout,
            })
        }
    };
    match reply.result() {
        Ok(sample) => {
            decode_payload(Some(sample.encoding()), Some(sample.payload())).map_err(|source| {
                LinkError::Decode {
                    key: key.to_string(),
                    source,
                }
            })
        }
        Err(err) => {
            let reply = decode_payload::<ErrorReply>(Some(err.encoding()), Some(err.payload()))
                .unwrap_or_else(|_| ErrorReply {
                    code: ErrorCode::Internal,
                    message: format!(
                        "error reply: {}",
                        String::from_utf8_lossy(&err.payload().to_bytes())
                    ),
                });
            Err(LinkError::Service {
                key: key.to_string(),
                reply,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::DemoAdded;

    #[test]
    fn encodings_print_as_the_codec_expects() {
        assert_eq!(
            encoding::<DemoAdded>().to_string(),
            encoding_of::<DemoAdded>()
        );
    }

    #[test]
    fn default_config_turns_multicast_scouting_off() {
        let e = Endpoints {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..Default::default()
        };
        let c = e.config().unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:0"]"#
        );
        assert!(Endpoints {
            mode: Some("router".into()),
            ..Default::default()
        }
        .config()
        .is_err());
    }
}
