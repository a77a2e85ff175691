//! Every zenoh key expression of skillspring, under a configurable prefix (default `skill`).
//! `WIRE.md` says who publishes, subscribes to and answers each; nothing else in the code
//! spells a key.

/// The default prefix.
pub const DEFAULT_PREFIX: &str = "skill";
/// Where a trainer listens and everything else connects by default: loopback, so that a fresh
/// install talks to nothing but this host.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";
/// What a service that others connect to directly listens on by default: a free loopback port
/// (peers learn it by gossip).
pub const DEFAULT_LISTEN_EPHEMERAL: &str = "tcp/127.0.0.1:0";

/// Key expressions under one prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    prefix: String,
}

/// A skill, frame, robot or job name that is unsafe in a key expression or a file name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{name}` is not a valid {what} name: use 1-64 characters from A-Z a-z 0-9 - _ .")]
pub struct BadName {
    pub what: &'static str,
    pub name: String,
}

/// Checks a name used as one chunk of a key (and as a directory name on the trainer).
pub fn check_name(what: &'static str, name: &str) -> Result<(), BadName> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name != "."
        && name != ".."
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(BadName {
            what,
            name: name.to_string(),
        })
    }
}

impl Keys {
    /// Keys under `prefix` (one or more chunks, e.g. `skill` or `lab/robot1`).
    pub fn new(prefix: &str) -> Result<Self, BadName> {
        let prefix = prefix.trim_matches('/');
        if prefix.is_empty() || prefix.split('/').any(|c| check_name("prefix", c).is_err()) {
            return Err(BadName {
                what: "prefix",
                name: prefix.to_string(),
            });
        }
        Ok(Keys {
            prefix: prefix.to_string(),
        })
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }
}

/// Defines one method of [`Keys`] per key: `name(args) => "rest"` gives
/// `format!("{prefix}/rest")`, the arguments spelled in `rest` as in `format!`.
macro_rules! keys {
    ($($(#[$doc:meta])* $name:ident($($arg:ident: $ty:ty),*) => $rest:literal;)*) => {
        impl Keys {
            $(
                $(#[$doc])*
                pub fn $name(&self, $($arg: $ty),*) -> String {
                    format!(concat!("{prefix}/", $rest), prefix = self.prefix, $($arg = $arg),*)
                }
            )*
        }
    };
}

keys! {
    /// Query: add one demonstration to a skill (payload `DemoUpload`, reply `DemoAdded`).
    demo_add(skill: &str) => "demos/{skill}/add";
    /// Query: list a skill's demonstrations (reply `DemoList`).
    demo_list(skill: &str) => "demos/{skill}/list";
    /// Query: one demonstration (reply `DemoUpload`).
    demo_get(skill: &str, id: u64) => "demos/{skill}/get/{id}";
    /// Query: delete one demonstration (reply `DemoDeleted`).
    demo_delete(skill: &str, id: u64) => "demos/{skill}/delete/{id}";
    /// Query: bring a deleted demonstration back from the trash (reply `DemoAdded`).
    demo_restore(skill: &str, id: u64) => "demos/{skill}/restore/{id}";
    /// What the trainer's demo queryable declares.
    demos_all() => "demos/**";

    /// Query: start a training job (payload `TrainRequest`, reply `TrainAccepted`).
    train(skill: &str) => "train/{skill}/start";
    /// Query: cancel a job (payload `CancelRequest`, reply `JobStatus`).
    train_cancel(skill: &str) => "train/{skill}/cancel";
    /// Query: the status of a skill's jobs (reply `JobList`).
    train_jobs(skill: &str) => "train/{skill}/jobs";
    /// What the trainer's training queryable declares.
    train_all() => "train/**";
    /// Publication: training progress of a skill (`JobStatus`, every EM iteration).
    progress(skill: &str) => "progress/{skill}";

    /// Publication of every new model, and query for the latest (or `?version=N`): `ModelMessage`.
    model(skill: &str) => "model/{skill}";
    /// What the trainer's model queryable declares; also what a reproducer following every
    /// skill subscribes to.
    models_all() => "model/*";

    /// Query: plan a reproduction with a stored model (payload `ReproduceRequest`, reply
    /// `Reproduction`).
    reproduce(skill: &str) => "reproduce/{skill}";
    /// What the trainer's reproduce queryable declares.
    reproduce_all() => "reproduce/*";

    /// Publication: poses of one candidate frame of a skill (`FramePose`, 30-120 Hz).
    frame(skill: &str, frame: &str) => "frames/{skill}/{frame}";
    /// What a reproducer subscribes to: every skill's frames, so that a SelectSkill needs no
    /// new subscription (it reads only the followed skill's).
    frames_all() => "frames/*/*";
    /// Publication: a named pose stream (`FramePose`), an object or a hand as a sensor sees it,
    /// whatever skill uses it (a reproducer's `stream:NAME`, the recorder).
    pose(name: &str) => "poses/{name}";
    /// Every named pose stream.
    poses_all() => "poses/*";
    /// Query: control of a robot's reproducer.
    reproducer_control(robot: &str) => "reproducer/{robot}/control";
    /// Publication: a robot's reproducer telemetry.
    telemetry(robot: &str) => "reproducer/{robot}/telemetry";

    /// Publication: a robot's reproducer loop statistics (`LoopStats`, every second).
    loop_stats(robot: &str) => "reproducer/{robot}/stats";
    /// Query: push an effector of a simulated robot (joint-sim; JSON `{"effector", "force", "duration"}`).
    joint_push(robot: &str) => "joint/{robot}/push";
    /// Publication: where effector N of a robot is, as its joint side measures it (`FramePose`,
    /// `--pose-rate`, 100 Hz by default): the `robot:ROBOT/N` source of kinesthetic teaching.
    effector_pose(robot: &str, effector: usize) => "joint/{robot}/effector/{effector}";

    /// Liveliness token of a service instance (`service` is `trainer`, `reproducer`, ...).
    alive(service: &str, instance: &str) => "alive/{service}/{instance}";
    /// Every liveliness token of a service.
    alive_all(service: &str) => "alive/{service}/*";
    /// Liveliness token of the reproducer driving effector N of a robot: a client counts a
    /// robot's reproducers by them, to know how many control replies to wait for.
    alive_reproducer(robot: &str, effector: u64) => "alive/reproducer/{robot}/{effector}";
    /// The tokens of every reproducer of a robot.
    alive_reproducers(robot: &str) => "alive/reproducer/{robot}/*";
    /// The tokens of every reproducer of the site (`stop --all`).
    alive_reproducers_all() => "alive/reproducer/*/*";
}

/// The chunks of a key after the prefix, for routing a query inside a service.
pub fn chunks_after<'a>(keys: &Keys, key: &'a str) -> Option<Vec<&'a str>> {
    let rest = key.strip_prefix(keys.prefix())?.strip_prefix('/')?;
    Some(rest.split('/').collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_live_under_the_prefix() {
        let k = Keys::new("lab/robot1").unwrap();
        assert_eq!(k.demo_add("pour"), "lab/robot1/demos/pour/add");
        assert_eq!(k.demo_get("pour", 7), "lab/robot1/demos/pour/get/7");
        assert_eq!(k.model("pour"), "lab/robot1/model/pour");
        assert_eq!(
            chunks_after(&k, "lab/robot1/demos/pour/add"),
            Some(vec!["demos", "pour", "add"])
        );
        assert_eq!(chunks_after(&k, "other/demos/pour/add"), None);
    }

    #[test]
    fn names_that_would_escape_a_key_or_a_directory_are_refused() {
        for bad in ["", "a/b", "..", ".", "a*", "x y", "$*", &"a".repeat(65)] {
            assert!(check_name("skill", bad).is_err(), "{bad}");
        }
        for good in ["pour", "reach-2", "box_v1.3"] {
            assert!(check_name("skill", good).is_ok(), "{good}");
        }
        assert!(Keys::new("").is_err());
        assert!(Keys::new("a/**").is_err());
    }
}
