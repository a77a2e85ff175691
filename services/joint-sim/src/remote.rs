//! The zenoh side (optional): a queryable that pushes an effector, and a liveliness token.
//! A push is a control message, so it is JSON both ways: the query carries
//! `{"effector": 0, "force": [fx, fy, fz], "duration": s}`, the reply is `{"ok": true, ...}`,
//! an error reply `{"ok": false, "error": "..."}` says what was wrong.

use std::sync::Arc;

use serde_json::json;
use zenoh::bytes::Encoding;
use zenoh::query::Query;

use crate::push::{Push, PushQueue};

/// Answers one push query: checks it and hands it to the loop.
pub async fn handle_push(query: Query, pushes: Arc<PushQueue>, effectors: usize) {
    let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
    let outcome = Push::from_json(&bytes, effectors)
        .and_then(|push| pushes.offer(push).map(|()| push).map_err(|e| e.to_string()));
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
        Err(message) => {
            tracing::warn!(error = %message, "push refused");
            query
                .reply_err(json!({"ok": false, "error": message}).to_string())
                .encoding(Encoding::APPLICATION_JSON)
                .await
        }
    };
    if let Err(e) = sent {
        tracing::warn!(error = %e, "cannot send the push reply");
    }
}
