//! A robot's reproducers as a client controls them (`skill robot`, `control-robot`; the Python
//! client does the same): each reproducer declares a liveliness token per effector
//! (`alive/reproducer/<robot>/<effector>`), so a client knows how many replies to wait for. A
//! request goes to every answerer on the robot's control key (zenoh's best-matching target
//! would let a queryable declared "complete" swallow it) and every reply is read. Two
//! reproducers for one effector are a misconfiguration; a Stop succeeds only when every
//! addressed reproducer answers with a holding state.
//!
//! A query sent before the answerers' declarations reached this session finds nobody and comes
//! back empty at once: both the token look-up and the request are retried within the timeout.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Session;

use crate::keys::{chunks_after, Keys};
use crate::link::{decode_payload, encoding, payload};
use crate::wire::{ControlCommand, ErrorReply, ReproducerControl, ReproducerStatus};

/// Failures of a control request, each naming the robot and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("no reproducer of robot `{robot}` is reachable within {timeout:?} (no `alive/reproducer/{robot}/*` token): is it running and reachable (--connect), and does the router's access control let this certificate see it?")]
    NoReproducer { robot: String, timeout: Duration },
    #[error("no reproducer of the site is reachable within {timeout:?} (no `alive/reproducer/*/*` token)")]
    NoRobot { timeout: Duration },
    #[error("robot `{robot}` has no reproducer for effector {effector} (it has {})", list(.present))]
    NoSuchEffector {
        robot: String,
        effector: u64,
        present: BTreeSet<u64>,
    },
    #[error("robot `{robot}`: two reproducers answer for effector {effector}: a misconfiguration (one reproducer per effector, --effector)")]
    Duplicate { robot: String, effector: u64 },
    #[error("robot `{robot}`: the reproducer of effector {} did not answer within {timeout:?}", list(.missing))]
    Missing {
        robot: String,
        missing: BTreeSet<u64>,
        timeout: Duration,
    },
    #[error("robot `{robot}`: {}", .reply.message)]
    Refused { robot: String, reply: ErrorReply },
    #[error("robot `{robot}`: the Stop did not hold effector {effector}: its state is {state}")]
    NotHeld {
        robot: String,
        effector: u64,
        state: String,
    },
    #[error("robot `{robot}`: a reply that is not a ReproducerStatus: {message}")]
    Malformed { robot: String, message: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn list(set: &BTreeSet<u64>) -> String {
    let items: Vec<String> = set.iter().map(u64::to_string).collect();
    items.join(", ")
}

/// The first wait between two tries of a query that came back empty; doubled up to `RETRY_MAX`.
const RETRY_FIRST: Duration = Duration::from_millis(10);
const RETRY_MAX: Duration = Duration::from_millis(200);

/// The effectors of every reproducer of the site by robot, from their liveliness tokens
/// matching `pattern`, asked until some answer or `timeout` passes.
async fn tokens(
    session: &Session,
    keys: &Keys,
    pattern: &str,
    timeout: Duration,
) -> Result<BTreeMap<String, BTreeSet<u64>>, ControlError> {
    let deadline = Instant::now() + timeout;
    let mut wait = RETRY_FIRST;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let replies = session
            .liveliness()
            .get(pattern)
            .timeout(left.max(Duration::from_millis(1)))
            .await
            .map_err(|e| ControlError::Zenoh(e.to_string()))?;
        let mut found: BTreeMap<String, BTreeSet<u64>> = BTreeMap::new();
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            // alive/reproducer/<robot>/<effector>; anything else under the pattern is ignored.
            if let Some(["alive", "reproducer", robot, effector]) =
                chunks_after(keys, sample.key_expr().as_str()).as_deref()
            {
                if let Ok(e) = effector.parse::<u64>() {
                    found.entry(robot.to_string()).or_default().insert(e);
                }
            }
        }
        if !found.is_empty() || Instant::now() + wait >= deadline {
            return Ok(found);
        }
        tokio::time::sleep(wait).await;
        wait = (wait * 2).min(RETRY_MAX);
    }
}

/// The effectors driven by reproducers of `robot`.
pub async fn reproducers(
    session: &Session,
    keys: &Keys,
    robot: &str,
    timeout: Duration,
) -> Result<BTreeSet<u64>, ControlError> {
    let mut found = tokens(session, keys, &keys.alive_reproducers(robot), timeout).await?;
    found
        .remove(robot)
        .ok_or_else(|| ControlError::NoReproducer {
            robot: robot.to_string(),
            timeout,
        })
}

/// Every robot of the site that has a reproducer, with the effectors driven.
pub async fn robots(
    session: &Session,
    keys: &Keys,
    timeout: Duration,
) -> Result<BTreeMap<String, BTreeSet<u64>>, ControlError> {
    let found = tokens(session, keys, &keys.alive_reproducers_all(), timeout).await?;
    if found.is_empty() {
        return Err(ControlError::NoRobot { timeout });
    }
    Ok(found)
}

/// Sends `request` to the reproducers of `robot` it addresses and returns each one's status,
/// by effector. Its `requester` is filled with this session's id when empty. Waits for the
/// reproducers' tokens, then for every one's reply, at most `timeout` in all; asks again the
/// ones that did not answer (a declaration still on its way). A refusal is returned once
/// every reply is in, so that the request has reached the others.
pub async fn control(
    session: &Session,
    keys: &Keys,
    robot: &str,
    request: &ReproducerControl,
    timeout: Duration,
) -> Result<Vec<ReproducerStatus>, ControlError> {
    let deadline = Instant::now() + timeout;
    let present = reproducers(session, keys, robot, timeout).await?;
    let mut expected = present.clone();
    if let Some(e) = request.effector {
        if !present.contains(&e) {
            return Err(ControlError::NoSuchEffector {
                robot: robot.to_string(),
                effector: e,
                present,
            });
        }
        expected = BTreeSet::from([e]);
    }
    let mut request = request.clone();
    if request.requester.is_empty() {
        request.requester = session.zid().to_string();
    }
    let key = keys.reproducer_control(robot);
    let mut statuses: BTreeMap<u64, ReproducerStatus> = BTreeMap::new();
    let mut refused: Option<ErrorReply> = None;
    let mut wait = RETRY_FIRST;
    loop {
        let missing: BTreeSet<u64> = expected
            .iter()
            .filter(|e| !statuses.contains_key(e))
            .copied()
            .collect();
        if missing.is_empty() || refused.is_some() {
            break;
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(ControlError::Missing {
                robot: robot.to_string(),
                missing,
                timeout,
            });
        }
        // All of them the first time; afterwards only the ones still silent, one by one.
        let asks: Vec<Option<u64>> = if statuses.is_empty() {
            vec![request.effector]
        } else {
            missing.iter().map(|&e| Some(e)).collect()
        };
        for effector in asks {
            let ask = ReproducerControl {
                effector,
                ..request.clone()
            };
            ask_all(
                session,
                &key,
                &ask,
                robot,
                left,
                &mut statuses,
                &mut refused,
            )
            .await?;
        }
        if statuses.len() < expected.len() && refused.is_none() {
            tokio::time::sleep(wait.min(deadline.saturating_duration_since(Instant::now()))).await;
            wait = (wait * 2).min(RETRY_MAX);
        }
    }
    settled(robot, request.command, statuses, refused)
}

/// What the replies add up to: the first refusal, or a Stop that left a reproducer not held,
/// is an error; otherwise every status, by effector.
fn settled(
    robot: &str,
    command: ControlCommand,
    statuses: BTreeMap<u64, ReproducerStatus>,
    refused: Option<ErrorReply>,
) -> Result<Vec<ReproducerStatus>, ControlError> {
    if let Some(reply) = refused {
        return Err(ControlError::Refused {
            robot: robot.to_string(),
            reply,
        });
    }
    if command == ControlCommand::Stop {
        if let Some(s) = statuses.values().find(|s| !s.holds_as_stopped()) {
            return Err(ControlError::NotHeld {
                robot: robot.to_string(),
                effector: s.effector,
                state: s.state.to_string(),
            });
        }
    }
    Ok(statuses.into_values().collect())
}

/// One query of `ask` to every reproducer answering on `key`, for at most `left`: their
/// statuses into `statuses`, the first refusal into `refused`. A reply that does not decode,
/// or two for one effector, is an error.
async fn ask_all(
    session: &Session,
    key: &str,
    ask: &ReproducerControl,
    robot: &str,
    left: Duration,
    statuses: &mut BTreeMap<u64, ReproducerStatus>,
    refused: &mut Option<ErrorReply>,
) -> Result<(), ControlError> {
    let replies = session
        .get(key)
        .payload(payload(ask))
        .encoding(encoding::<ReproducerControl>())
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(left)
        .await
        .map_err(|e| ControlError::Zenoh(e.to_string()))?;
    let mut answered = BTreeSet::new();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => {
                let s: ReproducerStatus =
                    decode_payload(Some(sample.encoding()), Some(sample.payload())).map_err(
                        |e| ControlError::Malformed {
                            robot: robot.to_string(),
                            message: e.to_string(),
                        },
                    )?;
                if s.robot != robot {
                    continue;
                }
                // Two replies to one query for the same effector.
                if !answered.insert(s.effector) {
                    return Err(ControlError::Duplicate {
                        robot: robot.to_string(),
                        effector: s.effector,
                    });
                }
                statuses.insert(s.effector, s);
            }
            Err(err) => {
                let reply = decode_payload::<ErrorReply>(Some(err.encoding()), Some(err.payload()))
                    .map_err(|e| ControlError::Malformed {
                        robot: robot.to_string(),
                        message: e.to_string(),
                    })?;
                refused.get_or_insert(reply);
            }
        }
    }
    Ok(())
}
