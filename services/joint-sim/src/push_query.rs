//! The zenoh side (optional): a queryable that pushes an effector, and a liveliness token.
//! A push is a control message, so it is JSON both ways: the query carries
//! `{"effector": 0, "force": [fx, fy, fz], "duration": s}`, the reply is `{"ok": true, ...}`,
//! an error reply `{"ok": false, "code": "BadRequest", "error": "..."}` says what was wrong
//! (`code` is a wire `ErrorCode`: `BadRequest`, `TooLarge`, `Unavailable`, `Internal`).
//!
//! The query is checked in zenoh's callback, under [`DropCounters::answer`] (a panic becomes
//! an `Internal` reply): its size before it is read ([`PUSH_LIMIT`]), then its JSON; only
//! the reply is sent from a task.

use serde_json::json;
use skillspring_proto::wire::{ErrorCode, ErrorReply};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::query::Query;

use crate::guard::{DropCounters, DropReason, PUSH_LIMIT};
use crate::push::{Push, PushQueue};

/// Checks one push query and hands the push to the loop; a panic is an `Internal` reply.
pub fn take_push_query(
    query: &Query,
    pushes: &PushQueue,
    effectors: usize,
    drops: &DropCounters,
) -> Result<Push, ErrorReply> {
    let key = query.key_expr().as_str();
    drops.answer(key, || {
        take_push(query.payload(), pushes, effectors, drops, key)
    })
}

/// A push query's payload: within [`PUSH_LIMIT`], a valid push, room in the queue.
pub fn take_push(
    payload: Option<&ZBytes>,
    pushes: &PushQueue,
    effectors: usize,
    drops: &DropCounters,
    key: &str,
) -> Result<Push, ErrorReply> {
    drops.check_payload(key, &PUSH_LIMIT, payload)?;
    let bytes = payload.map(|p| p.to_bytes()).unwrap_or_default();
    let push = Push::from_json(&bytes, effectors).map_err(|message| {
        drops.count(DropReason::Undecodable, key, &message);
        ErrorReply {
            code: ErrorCode::BadRequest,
            message,
        }
    })?;
    pushes.offer(push).map_err(|e| {
        drops.count(DropReason::QueueFull, key, e);
        ErrorReply {
            code: ErrorCode::Unavailable,
            message: e.to_string(),
        }
    })?;
    Ok(push)
}

/// Sends the reply to a push query (refusals were logged when they were counted).
pub async fn reply(query: Query, outcome: Result<Push, ErrorReply>) {
    let sent = match outcome {
        Ok(push) => {
            tracing::info!(
                effector = push.effector,
                force = ?push.force,
                duration_s = push.duration,
                "push from a query"
            );
            let reply = json!({"ok": true, "effector": push.effector, "force": push.force, "duration": push.duration});
            query
                .reply(query.key_expr().clone(), reply.to_string())
                .encoding(Encoding::APPLICATION_JSON)
                .await
        }
        Err(e) => {
            query
                .reply_err(error_json(&e))
                .encoding(Encoding::APPLICATION_JSON)
                .await
        }
    };
    if let Err(e) = sent {
        tracing::warn!(error = %e, "cannot send the push reply");
    }
}

/// The JSON of an error reply: `{"ok": false, "code": "TooLarge", "error": "..."}`.
fn error_json(e: &ErrorReply) -> String {
    json!({"ok": false, "code": e.code, "error": e.message}).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn take(body: &[u8], pushes: &PushQueue, drops: &DropCounters) -> Result<Push, ErrorReply> {
        take_push(
            Some(&ZBytes::from(body.to_vec())),
            pushes,
            1,
            drops,
            "skill/joint/r/push",
        )
    }

    #[test]
    fn an_oversized_push_is_too_large_and_never_parsed() {
        let (pushes, drops) = (PushQueue::default(), DropCounters::default());
        // Valid JSON padded past the limit: refused on its size alone.
        let mut body = br#"{"effector": 0, "force": [1, 0, 0], "duration": 0.1}"#.to_vec();
        body.resize(PUSH_LIMIT.bytes + 1, b' ');
        let e = take(&body, &pushes, &drops).unwrap_err();
        assert_eq!(e.code, ErrorCode::TooLarge);
        assert!(
            e.message.contains("4097 bytes") && e.message.contains("4096"),
            "{e:?}"
        );
        assert_eq!(pushes.take(), None);
        body.truncate(PUSH_LIMIT.bytes);
        assert!(take(&body, &pushes, &drops).is_ok());
        assert_eq!(drops.get(DropReason::Oversized), 1);
    }

    #[test]
    fn garbage_and_a_full_queue_are_refused_and_counted() {
        let (pushes, drops) = (PushQueue::default(), DropCounters::default());
        let e = take(b"\xff\x00 not json", &pushes, &drops).unwrap_err();
        assert_eq!(e.code, ErrorCode::BadRequest);
        assert!(take_push(None, &pushes, 1, &drops, "k").is_err());
        assert_eq!(drops.get(DropReason::Undecodable), 2);
        let ok = br#"{"effector": 0, "force": [1, 0, 0], "duration": 0.1}"#;
        for _ in 0..PushQueue::CAPACITY {
            take(ok, &pushes, &drops).unwrap();
        }
        assert_eq!(
            take(ok, &pushes, &drops).unwrap_err().code,
            ErrorCode::Unavailable
        );
        assert_eq!(drops.get(DropReason::QueueFull), 1);
    }

    #[test]
    fn error_replies_are_json_with_their_code() {
        let e = ErrorReply {
            code: ErrorCode::Internal,
            message: "internal error handling k: boom".into(),
        };
        let body: serde_json::Value = serde_json::from_str(&error_json(&e)).unwrap();
        assert_eq!(
            body,
            json!({"ok": false, "code": "Internal", "error": "internal error handling k: boom"})
        );
    }
}
