//! Answers to queries: every request is decoded and checked at the edge, and gets exactly one
//! reply, an error reply (`ErrorReply`) saying what was wrong when it fails.

use std::sync::Arc;

use skillspring_model::demos::check_demos;
use skillspring_model::settings::check;
use skillspring_proto::keys::{check_name, chunks_after, Keys};
use skillspring_proto::link::{decode_payload, encoding, error_reply, panic_message, payload};
use skillspring_proto::wire::*;
use skillspring_proto::{DemosFile, InputKind, ModelFile};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::query::Query;
use zenoh::Wait;

use crate::config::Limits;
use crate::jobs::{Jobs, SubmitError};
use crate::store::{
    unix_now, AddError, Added, AdmitError, Restore, SharedStore, SkillMeta, StoreError,
};

/// What every handler needs.
pub struct Context {
    pub keys: Keys,
    pub store: Arc<SharedStore>,
    pub jobs: Arc<Jobs>,
    pub limits: Limits,
    /// How long a deleted demo stays restorable, in seconds.
    pub trash_seconds: u64,
    /// One permit per query being handled (`max_queries_in_flight`).
    pub in_flight: Arc<Semaphore>,
}

fn too_large(message: String) -> ErrorReply {
    error_reply(ErrorCode::TooLarge, message)
}

type Reply = Result<(ZBytes, Encoding), ErrorReply>;

fn ok<M: Message>(m: &M) -> Reply {
    Ok((payload(m), encoding::<M>()))
}

fn bad(message: impl Into<String>) -> ErrorReply {
    error_reply(ErrorCode::BadRequest, message)
}

fn decode<M: Message>(query: &Query) -> Result<M, ErrorReply> {
    decode_payload(query.encoding(), query.payload()).map_err(|e| bad(e.to_string()))
}

fn parse_id(s: &str) -> Result<u64, ErrorReply> {
    s.parse()
        .map_err(|_| bad(format!("`{s}` is not a demo id")))
}

/// Takes a query from zenoh's receive thread: handled on a task while a permit is free, else
/// refused at once (`Unavailable`) without spawning anything, so a flood costs its sender.
pub fn admit(ctx: &Arc<Context>, runtime: &tokio::runtime::Handle, query: Query) {
    match Arc::clone(&ctx.in_flight).try_acquire_owned() {
        Ok(permit) => {
            runtime.spawn(handle(Arc::clone(ctx), query, permit));
        }
        Err(_) => {
            let e = error_reply(
                ErrorCode::Unavailable,
                format!(
                    "the trainer is handling {} queries already (max_queries_in_flight): try again",
                    ctx.limits.max_queries_in_flight
                ),
            );
            let _ = query
                .reply_err(payload(&e))
                .encoding(encoding::<ErrorReply>())
                .wait();
        }
    }
}

/// Routes one query and sends its reply; a panic while handling it becomes an `Internal`
/// error reply.
pub async fn handle(ctx: Arc<Context>, query: Query, _permit: OwnedSemaphorePermit) {
    let key = query.key_expr().as_str().to_string();
    let (c, q, k) = (Arc::clone(&ctx), query.clone(), key.clone());
    let reply = match tokio::spawn(async move { route(&c, &q, &k).await }).await {
        Ok(reply) => reply,
        Err(e) => {
            let why = if e.is_panic() {
                panic_message(e.into_panic().as_ref())
            } else {
                e.to_string()
            };
            tracing::error!(%key, "handler panicked: {why}");
            Err(error_reply(
                ErrorCode::Internal,
                format!("internal error handling {key}: {why}"),
            ))
        }
    };
    let sent = match reply {
        Ok((bytes, enc)) => {
            query
                .reply(query.key_expr().clone(), bytes)
                .encoding(enc)
                .await
        }
        Err(e) => {
            // A reproducer asks for its skill's model every 0.5 s until there is one: that
            // NotFound is the normal wait, not a refusal worth a line each time.
            let waiting = e.code == ErrorCode::NotFound
                && matches!(chunks_after(&ctx.keys, &key).as_deref(), Some(["model", _]));
            if waiting {
                tracing::debug!(%key, message = %e.message, "no model yet");
            } else {
                tracing::info!(%key, code = ?e.code, message = %e.message, "refused");
            }
            query
                .reply_err(payload(&e))
                .encoding(encoding::<ErrorReply>())
                .await
        }
    };
    if let Err(e) = sent {
        tracing::warn!(%key, error = %e, "cannot send the reply");
    }
}

async fn route(ctx: &Arc<Context>, query: &Query, key: &str) -> Reply {
    let chunks = chunks_after(&ctx.keys, key)
        .ok_or_else(|| error_reply(ErrorCode::NotFound, format!("no such key: {key}")))?;
    let skill = chunks.get(1).copied().unwrap_or_default();
    check_name("skill", skill).map_err(|e| bad(e.to_string()))?;
    let skill = skill.to_string();
    check_payload_size(&ctx.limits, query, key, &chunks)?;
    match chunks.as_slice() {
        ["demos", _, "add"] => {
            let upload: DemoUpload = decode(query)?;
            blocking(ctx, move |c| add_demo(c, &skill, upload)).await
        }
        ["demos", _, "list"] => blocking(ctx, move |c| list_demos(c, &skill)).await,
        ["demos", _, "get", id] => {
            let id = parse_id(id)?;
            blocking(ctx, move |c| get_demo(c, &skill, id)).await
        }
        ["demos", _, "delete", id] => {
            let id = parse_id(id)?;
            let requester = requester(query);
            blocking(ctx, move |c| delete_demo(c, &skill, id, &requester)).await
        }
        ["demos", _, "restore", id] => {
            let id = parse_id(id)?;
            let requester = requester(query);
            blocking(ctx, move |c| restore_demo(c, &skill, id, &requester)).await
        }
        ["train", _, "start"] => {
            let request: TrainRequest = decode(query)?;
            blocking(ctx, move |c| start_training(c, &skill, request)).await
        }
        ["train", _, "cancel"] => cancel_training(ctx, &skill, decode(query)?),
        ["train", _, "jobs"] => ok(&JobList {
            jobs: ctx.jobs.list(&skill),
        }),
        ["model", _] => {
            let version = version_parameter(query)?;
            blocking(ctx, move |c| get_model(c, &skill, version)).await
        }
        ["reproduce", _] => {
            let request: ReproduceRequest = decode(query)?;
            blocking(ctx, move |c| plan::plan(c, &skill, request)).await
        }
        _ => Err(error_reply(
            ErrorCode::NotFound,
            format!("no such key: {key}"),
        )),
    }
}

/// Runs `f` on the blocking threads: storage and validation are blocking work, kept off the
/// async ones. A panic in it is answered as an internal error.
async fn blocking(ctx: &Arc<Context>, f: impl FnOnce(&Context) -> Reply + Send + 'static) -> Reply {
    let ctx = Arc::clone(ctx);
    tokio::task::spawn_blocking(move || f(&ctx))
        .await
        .unwrap_or_else(|e| {
            let why = if e.is_panic() {
                panic_message(e.into_panic().as_ref())
            } else {
                e.to_string()
            };
            Err(error_reply(
                ErrorCode::Internal,
                format!("internal error: {why}"),
            ))
        })
}

/// Every payload is bounded before it is decoded: demos by `max_demo_bytes`, the rest by
/// `max_request_bytes`.
fn check_payload_size(
    limits: &Limits,
    query: &Query,
    key: &str,
    chunks: &[&str],
) -> Result<(), ErrorReply> {
    let size = query.payload().map_or(0, |p| p.len());
    let (limit, name) = match chunks {
        ["demos", _, "add"] => (limits.max_demo_bytes, "max_demo_bytes"),
        _ => (limits.max_request_bytes, "max_request_bytes"),
    };
    if size > limit {
        return Err(too_large(format!(
            "a payload of {size} bytes on {key} exceeds the limit of {limit} bytes ({name})"
        )));
    }
    Ok(())
}

fn cancel_training(ctx: &Context, skill: &str, request: CancelRequest) -> Reply {
    match ctx.jobs.cancel(skill, request.job) {
        Some(status) => ok(&status),
        None => Err(error_reply(
            ErrorCode::NotFound,
            format!("skill `{skill}` has no job {}", request.job),
        )),
    }
}

/// The `version` parameter of a model query, if given.
fn version_parameter(query: &Query) -> Result<Option<u64>, ErrorReply> {
    query
        .parameters()
        .get("version")
        .map(|v| {
            v.parse::<u64>()
                .map_err(|_| bad(format!("version `{v}` is not a number")))
        })
        .transpose()
}

/// The limits a demo must meet before it is unpacked (`to_demo` allocates per sample).
fn check_demo_limits(limits: &Limits, upload: &DemoUpload) -> Result<(), ErrorReply> {
    let frames = upload.frame_names.len().max(upload.demo.frames.len());
    if frames > limits.max_frames {
        return Err(too_large(format!(
            "the demo has {frames} frames, over the limit of {} (max_frames)",
            limits.max_frames
        )));
    }
    if upload.demo.samples > limits.max_samples_per_demo as u64 {
        return Err(too_large(format!(
            "the demo has {} samples, over the limit of {} (max_samples_per_demo)",
            upload.demo.samples, limits.max_samples_per_demo
        )));
    }
    Ok(())
}

/// A demo checked as `skill train` checks a file, then admitted and stored by the store
/// (`SharedStore::add_demo`: limits, capacity, shape and request id under its lock, the
/// writes outside it).
fn add_demo(ctx: &Context, skill: &str, upload: DemoUpload) -> Reply {
    check_demo_limits(&ctx.limits, &upload)?;
    let demo = upload
        .demo
        .to_demo()
        .map_err(|e| bad(format!("demo: {e}")))?;
    let file = DemosFile {
        dt: upload.dt,
        frames: upload.frame_names.clone(),
        demos: vec![demo],
    };
    let input = if file.demos[0].input.is_some() {
        InputKind::Task
    } else {
        InputKind::Time
    };
    // The same checks as `skill train` on a file.
    let checked = check_demos(&file, input).map_err(|e| bad(e.to_string()))?;
    let meta = SkillMeta {
        dt: upload.dt,
        frame_names: upload.frame_names,
        dim: checked.out_dim,
        input_dim: upload.demo.input_dim as usize,
    };
    let samples = file.demos[0].x.len() as u64;
    let demo = file.demos.into_iter().next().expect("one demo");
    let request_id = upload.request_id;
    match ctx
        .store
        .add_demo(skill, &meta, demo, request_id, &ctx.limits)
    {
        Ok(Added::Duplicate(id)) => {
            tracing::info!(skill = %skill, id, request_id, "repeated add answered");
            ok(&DemoAdded { id, samples })
        }
        Ok(Added::Stored(id)) => {
            tracing::info!(skill = %skill, id, samples, "demo stored");
            ok(&DemoAdded { id, samples })
        }
        Err(e) => {
            let code = match &e {
                AddError::Refused(AdmitError::Mismatch { .. }) => ErrorCode::Conflict,
                AddError::Refused(_) => ErrorCode::TooLarge,
                AddError::Store(e) if !e.is_unavailable() => ErrorCode::Internal,
                AddError::Store(_) | AddError::StillWriting { .. } => ErrorCode::Unavailable,
            };
            Err(error_reply(code, e.to_string()))
        }
    }
}

fn list_demos(ctx: &Context, skill: &str) -> Reply {
    let store = ctx.store.lock();
    let s = store
        .skills
        .get(skill)
        .filter(|s| s.meta.is_some())
        .ok_or_else(|| error_reply(ErrorCode::NotFound, format!("no skill `{skill}`")))?;
    let meta = s.meta.as_ref().expect("filtered above");
    let demos = s
        .demos
        .iter()
        .map(|(&id, d)| DemoInfo {
            id,
            samples: d.x.len() as u64,
            dim: meta.dim as u64,
        })
        .collect();
    ok(&DemoList {
        skill: skill.to_string(),
        dt: meta.dt,
        frame_names: meta.frame_names.clone(),
        demos,
    })
}

fn get_demo(ctx: &Context, skill: &str, id: u64) -> Reply {
    let store = ctx.store.lock();
    let s = store
        .skills
        .get(skill)
        .ok_or_else(|| error_reply(ErrorCode::NotFound, format!("no skill `{skill}`")))?;
    let (meta, demo) = match (&s.meta, s.demos.get(&id)) {
        (Some(m), Some(d)) => (m, d),
        _ => {
            return Err(error_reply(
                ErrorCode::NotFound,
                format!("skill `{skill}` has no demo {id}"),
            ))
        }
    };
    let wire =
        WireDemo::from_demo(demo).map_err(|e| error_reply(ErrorCode::Internal, e.to_string()))?;
    ok(&DemoUpload {
        dt: meta.dt,
        frame_names: meta.frame_names.clone(),
        demo: wire,
        request_id: 0,
    })
}

/// Who asks, for the log: the `requester` parameter, the asking session's zenoh id as the
/// clients send it (`skill`, Python). zenoh 1.10 gives a queryable no stable word on a query's
/// source (`Query::source_info` is unstable and empty unless the sender fills it in), so this
/// is what the sender declares: it names a session, it proves nothing.
fn requester(query: &Query) -> String {
    match query.parameters().get("requester") {
        Some(zid)
            if (1..=32).contains(&zid.len()) && zid.bytes().all(|b| b.is_ascii_hexdigit()) =>
        {
            zid.to_string()
        }
        Some(_) => "unreadable (not a zenoh id)".to_string(),
        None => "not given".to_string(),
    }
}

/// A trash time for messages: whole days, hours or seconds.
fn span(seconds: u64) -> String {
    match seconds {
        s if s >= 86_400 && s % 86_400 == 0 => format!("{} days", s / 86_400),
        s if s >= 3600 && s % 3600 == 0 => format!("{} h", s / 3600),
        s => format!("{s} s"),
    }
}

fn delete_demo(ctx: &Context, skill: &str, id: u64, requester: &str) -> Reply {
    let mut store = ctx.store.lock();
    let deleted = store
        .delete_demo(skill, id, unix_now())
        .map_err(|e| error_reply(ErrorCode::Unavailable, e.to_string()))?;
    if deleted {
        tracing::info!(skill = %skill, id, requester = %requester, trash = %span(ctx.trash_seconds), "demo deleted (into the trash: `skill demo restore` brings it back until the trash time passes)");
        return ok(&DemoDeleted { id });
    }
    tracing::info!(skill = %skill, id, requester = %requester, "demo delete refused: no such demo");
    let in_trash = store
        .skills
        .get(skill)
        .is_some_and(|s| s.trash.contains_key(&id));
    Err(error_reply(
        ErrorCode::NotFound,
        if in_trash {
            format!("demo {id} of skill `{skill}` is already deleted (in the trash: `skill demo restore --skill {skill} {id}` brings it back)")
        } else {
            format!("skill `{skill}` has no demo {id}")
        },
    ))
}

fn restore_demo(ctx: &Context, skill: &str, id: u64, requester: &str) -> Reply {
    let mut store = ctx.store.lock();
    let count = store.skills.get(skill).map_or(0, |s| s.demos.len());
    if count >= ctx.limits.max_demos_per_skill {
        return Err(too_large(format!(
            "skill `{skill}` has {count} demos, the limit (max_demos_per_skill)"
        )));
    }
    let restored = store
        .restore_demo(skill, id, unix_now(), ctx.trash_seconds)
        .map_err(|e| error_reply(ErrorCode::Unavailable, e.to_string()))?;
    let refused = |code, message: String| {
        tracing::info!(skill = %skill, id, requester = %requester, %message, "demo restore refused");
        Err(error_reply(code, message))
    };
    match restored {
        Restore::Restored { samples } => {
            tracing::info!(skill = %skill, id, requester = %requester, samples, "demo restored from the trash");
            ok(&DemoAdded {
                id,
                samples: samples as u64,
            })
        }
        Restore::NotDeleted => refused(
            ErrorCode::Conflict,
            format!("demo {id} of skill `{skill}` is not deleted"),
        ),
        Restore::Expired => refused(
            ErrorCode::NotFound,
            format!(
                "demo {id} of skill `{skill}` cannot be restored: it was deleted more than {} ago (trash_seconds) and is purged",
                span(ctx.trash_seconds)
            ),
        ),
        Restore::NeverDeleted => refused(
            ErrorCode::NotFound,
            format!("skill `{skill}` has no deleted demo {id}: it was never deleted (or never stored)"),
        ),
        Restore::Unreadable(reason) => refused(
            ErrorCode::Internal,
            format!("demo {id} of skill `{skill}` is in the trash but unreadable ({reason})"),
        ),
    }
}

fn start_training(ctx: &Context, skill: &str, request: TrainRequest) -> Reply {
    check(&request.settings).map_err(|e| bad(format!("settings: {e}")))?;
    let k = request.settings.components;
    if k > ctx.limits.max_components {
        return Err(bad(format!(
            "components must be at most {} on this trainer (max_components), got {k}",
            ctx.limits.max_components
        )));
    }
    let sizes = ctx.store.lock().skills.get(skill).and_then(|s| {
        let meta = s.meta.as_ref().filter(|_| !s.demos.is_empty())?;
        let samples: usize = s.demos.values().map(|d| d.x.len()).sum();
        Some((
            samples,
            meta.frame_names.len(),
            meta.dim + meta.input_dim.max(1),
        ))
    });
    let Some((samples, frames, dim)) = sizes else {
        return Err(error_reply(
            ErrorCode::NotFound,
            format!("skill `{skill}` has no demonstrations: add some first"),
        ));
    };
    ctx.limits
        .check_training(skill, samples, frames, dim, k)
        .map_err(|e| too_large(e.to_string()))?;
    match ctx.jobs.submit(skill, request.settings) {
        Ok(status) => {
            tracing::info!(skill = %skill, job = status.job, "training queued");
            ok(&TrainAccepted { job: status.job })
        }
        Err(e @ SubmitError::Busy { .. }) => Err(error_reply(ErrorCode::Conflict, e.to_string())),
        Err(e @ (SubmitError::Stopping | SubmitError::Record(_))) => {
            Err(error_reply(ErrorCode::Unavailable, e.to_string()))
        }
    }
}

/// A stored model: `version`, or the latest. An older version is read from disk: a file gone
/// or corrupt since loading is logged and answered `NotFound`, saying so.
fn find_model(
    ctx: &Context,
    skill: &str,
    version: Option<u64>,
) -> Result<(u64, ModelFile), ErrorReply> {
    let found = ctx.store.lock().model(skill, version).map_err(|e| {
        tracing::warn!(skill = %skill, "{e}");
        let code = match e {
            StoreError::ModelGone { .. } | StoreError::CorruptModel { .. } => ErrorCode::NotFound,
            _ if e.is_unavailable() => ErrorCode::Unavailable,
            _ => ErrorCode::Internal,
        };
        error_reply(code, format!("skill `{skill}`: {e}"))
    })?;
    found.ok_or_else(|| {
        let what = version.map_or("model".to_string(), |v| format!("model version {v}"));
        error_reply(
            ErrorCode::NotFound,
            format!("skill `{skill}` has no {what}"),
        )
    })
}

fn get_model(ctx: &Context, skill: &str, version: Option<u64>) -> Reply {
    let (version, file) = find_model(ctx, skill, version)?;
    let model = WireModel::from_model_file(&file)
        .map_err(|e| error_reply(ErrorCode::Internal, e.to_string()))?;
    ok(&ModelMessage {
        skill: skill.to_string(),
        version,
        model,
    })
}

mod plan;

#[cfg(test)]
mod tests;
