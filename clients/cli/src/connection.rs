//! How `skill` reaches the services: the zenoh flags a short-lived client needs (`--connect`,
//! `--zenoh-config`, `--prefix`, `--timeout`; it never listens, so it has no `--listen` or
//! `--mode`), turned into `Endpoints` by the services' one rule (`skillspring_service::
//! ZenohArgs::endpoints` as a `Role::Client`), and the session opened from them. The only place
//! the CLI turns flags into a zenoh session.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use skillspring_proto::link::{Endpoints, LinkError};
use skillspring_service::{parse_endpoint, Role, ZenohArgs};
use zenoh::Session;

/// How long to wait for the service to be reachable, and then for each reply.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);

/// How to reach the services.
#[derive(Args, Clone, Debug, Default, PartialEq)]
pub struct LinkArgs {
    /// Zenoh endpoint of the trainer or of a router, repeatable
    /// [default: tcp/127.0.0.1:7447 unless --zenoh-config is given].
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub connect: Vec<String>,
    /// A zenoh configuration file (json5) for the session; --connect overrides its connect
    /// endpoints. `skill` never listens, whatever the file says.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Key prefix of the services [default: skill].
    #[arg(long)]
    pub prefix: Option<String>,
    /// Seconds to wait for the service to be reachable and for each reply [default: 10].
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    pub timeout: Option<Duration>,
}

impl LinkArgs {
    /// The flags given, for refusing them where they do not apply.
    pub fn given(&self) -> Vec<&'static str> {
        let mut given = Vec::new();
        if !self.connect.is_empty() {
            given.push("--connect");
        }
        if self.zenoh_config.is_some() {
            given.push("--zenoh-config");
        }
        if self.prefix.is_some() {
            given.push("--prefix");
        }
        if self.timeout.is_some() {
            given.push("--timeout");
        }
        given
    }

    /// The session's endpoints: peer mode (unless a configuration file says otherwise),
    /// connecting where told (by default to the local trainer), listening nowhere.
    pub fn endpoints(&self) -> Endpoints {
        ZenohArgs {
            connect: self.connect.clone(),
            zenoh_config: self.zenoh_config.clone(),
            prefix: self.prefix.clone(),
            ..ZenohArgs::default()
        }
        .endpoints(Role::Client)
    }

    /// The key prefix: `--prefix`, else the default.
    pub fn prefix(&self) -> &str {
        self.prefix
            .as_deref()
            .unwrap_or(skillspring_proto::keys::DEFAULT_PREFIX)
    }

    /// Opens the session of these flags, listening nowhere, with zenoh's messages cleaned.
    pub async fn open(&self) -> Result<Session, LinkError> {
        self.open_listening("[]").await
    }

    /// Opens the session of a command that streams for a while (`record`, `replay`): without
    /// a configuration file it also listens on a free loopback port, so that peers that never
    /// listen (another `skill`) reach it directly; zenoh peers do not forward between two of
    /// their peers. With a file (a router, TLS) it listens nowhere, as `open`.
    pub async fn open_streaming(&self) -> Result<Session, LinkError> {
        let listen = if self.zenoh_config.is_some() {
            "[]".to_string()
        } else {
            format!(
                "[\"{}\"]",
                skillspring_proto::keys::DEFAULT_LISTEN_EPHEMERAL
            )
        };
        self.open_listening(&listen).await
    }

    async fn open_listening(&self, listen: &str) -> Result<Session, LinkError> {
        let clean = |e: LinkError| match e {
            LinkError::Config(m) => LinkError::Config(without_source_locations(&m)),
            other => other,
        };
        let mut config = self.endpoints().config().map_err(clean)?;
        // A short-lived client answers nothing; a file written for the trainer would otherwise
        // make it listen on the trainer's port and fail.
        config
            .insert_json5("listen/endpoints", listen)
            .map_err(|e| LinkError::Config(without_source_locations(&e.to_string())))?;
        zenoh::open(config)
            .await
            .map_err(|e| LinkError::Open(without_source_locations(&e.to_string())))
    }
}

/// A positive, finite number of seconds.
pub fn parse_seconds(s: &str) -> Result<Duration, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    // The upper bound keeps Duration and Instant arithmetic from overflowing.
    if !(v > 0.0 && v <= 1e9) {
        return Err(format!("`{s}`: need a number of seconds above 0"));
    }
    Ok(Duration::from_secs_f64(v))
}

/// zenoh's messages end with the place in its sources they were made (` at /.../lib.rs:1486.`),
/// which says nothing to a user.
fn without_source_locations(message: &str) -> String {
    let mut out = String::with_capacity(message.len());
    let mut rest = message;
    while let Some(at) = rest.find(" at ") {
        let after = &rest[at + 4..];
        let token_end = after.find(char::is_whitespace).unwrap_or(after.len());
        let token = after[..token_end].trim_end_matches('.');
        let is_location = token
            .rsplit_once(".rs:")
            .is_some_and(|(_, line)| !line.is_empty() && line.chars().all(|c| c.is_ascii_digit()));
        if is_location {
            out.push_str(&rest[..at]);
            rest = &after[token_end..];
        } else {
            out.push_str(&rest[..at + 4]);
            rest = after;
        }
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_must_be_positive_and_finite() {
        assert_eq!(parse_seconds("1.5"), Ok(Duration::from_millis(1500)));
        for bad in ["0", "-1", "NaN", "inf", "1e300", "ten", ""] {
            assert!(parse_seconds(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn sessions_default_to_a_local_peer_that_never_listens() {
        let e = LinkArgs::default().endpoints();
        assert_eq!(e.mode.as_deref(), Some("peer"));
        assert_eq!(
            e.connect,
            vec![skillspring_proto::keys::DEFAULT_ENDPOINT.to_string()]
        );
        assert!(e.listen.is_empty());
        let with_file = LinkArgs {
            zenoh_config: Some("z.json5".into()),
            ..Default::default()
        };
        // The file's mode and endpoints rule unless flags are given.
        assert_eq!(with_file.endpoints().mode, None);
        assert!(with_file.endpoints().connect.is_empty());
        let two = LinkArgs {
            connect: vec!["tcp/10.0.0.1:7447".into(), "tcp/10.0.0.2:7447".into()],
            ..Default::default()
        };
        assert_eq!(two.endpoints().connect.len(), 2);
        assert_eq!(two.given(), vec!["--connect"]);
    }

    #[test]
    fn zenoh_source_locations_are_dropped() {
        assert_eq!(
            without_source_locations(
                "z.json5: expected identifier at /root/.cargo/registry/src/x/zenoh-config-1.10.2/src/lib.rs:1486."
            ),
            "z.json5: expected identifier"
        );
        assert_eq!(
            without_source_locations("Unable to connect at all at 10.0.0.1"),
            "Unable to connect at all at 10.0.0.1"
        );
    }
}
