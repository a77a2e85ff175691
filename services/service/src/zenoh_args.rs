//! The zenoh flags of every program, and the one rule for what a session does without them.

use std::path::PathBuf;

use skillspring_proto::keys::{DEFAULT_ENDPOINT, DEFAULT_LISTEN_EPHEMERAL, DEFAULT_PREFIX};
use skillspring_proto::link::Endpoints;

/// How a session is reached, and the keys it uses.
#[derive(clap::Args, Debug, Clone, Default, PartialEq)]
pub struct ZenohArgs {
    /// zenoh endpoint to connect to (repeatable), e.g. a router's. Without --connect and
    /// --zenoh-config: tcp/127.0.0.1:7447, except for the trainer (see --listen).
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub connect: Vec<String>,
    /// zenoh endpoint to listen on (repeatable). Without --listen and --zenoh-config: the
    /// trainer listens on tcp/127.0.0.1:7447 unless it is given --connect; the other services
    /// listen on a free loopback port (peers that learn of them by gossip connect directly);
    /// `skill` listens nowhere.
    #[arg(long, value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub listen: Vec<String>,
    /// zenoh mode: peer or client (with a router) [default: peer, or the --zenoh-config's].
    #[arg(long, value_parser = ["peer", "client"])]
    pub mode: Option<String>,
    /// A zenoh configuration file (json5); multicast scouting and endpoints are then as the
    /// file says, but --connect and --listen still replace its endpoints.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Prefix of every key expression [default: skill].
    #[arg(long)]
    pub prefix: Option<String>,
}

/// What a program is to the others, which decides its default endpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The trainer: the place the others connect to by default.
    Hub,
    /// A service that joins the hub (the reproducer, joint-sim).
    Member,
    /// A short-lived client that only asks (`skill`).
    Client,
}

impl ZenohArgs {
    /// The key prefix: the flag, else [`DEFAULT_PREFIX`].
    pub fn prefix(&self) -> &str {
        self.prefix.as_deref().unwrap_or(DEFAULT_PREFIX)
    }

    /// True when --connect, --listen or --zenoh-config was given (joint-sim opens a session
    /// only then).
    pub fn has_endpoints(&self) -> bool {
        !self.connect.is_empty() || !self.listen.is_empty() || self.zenoh_config.is_some()
    }

    /// These flags where given, else `fallback`'s (the trainer's settings file).
    pub fn or(self, fallback: ZenohArgs) -> ZenohArgs {
        let list =
            |flag: Vec<String>, other: Vec<String>| if flag.is_empty() { other } else { flag };
        ZenohArgs {
            connect: list(self.connect, fallback.connect),
            listen: list(self.listen, fallback.listen),
            mode: self.mode.or(fallback.mode),
            zenoh_config: self.zenoh_config.or(fallback.zenoh_config),
            prefix: self.prefix.or(fallback.prefix),
        }
    }

    /// The session's endpoints. Given flags win. Without a config file, an endpoint list not
    /// given takes the role's default: the hub listens on [`DEFAULT_ENDPOINT`] (on a free
    /// loopback port when it connects somewhere) and connects nowhere; a member connects to
    /// [`DEFAULT_ENDPOINT`] and listens on a free loopback port, since zenoh peers reach each
    /// other directly, not through a third peer; a client connects there and listens nowhere.
    /// The mode is peer unless the flag or the file says otherwise.
    pub fn endpoints(&self, role: Role) -> Endpoints {
        let defaults = self.zenoh_config.is_none();
        let connect = match role {
            _ if !self.connect.is_empty() || !defaults => self.connect.clone(),
            Role::Hub => vec![],
            Role::Member | Role::Client => vec![DEFAULT_ENDPOINT.to_string()],
        };
        let listen = match role {
            _ if !self.listen.is_empty() || !defaults => self.listen.clone(),
            Role::Hub if self.connect.is_empty() => vec![DEFAULT_ENDPOINT.to_string()],
            Role::Hub | Role::Member => vec![DEFAULT_LISTEN_EPHEMERAL.to_string()],
            Role::Client => vec![],
        };
        Endpoints {
            mode: self
                .mode
                .clone()
                .or_else(|| defaults.then(|| "peer".to_string())),
            listen,
            connect,
            config_file: self.zenoh_config.clone(),
        }
    }
}

/// A zenoh endpoint such as `tcp/10.0.0.5:7447`.
pub fn parse_endpoint(s: &str) -> Result<String, String> {
    s.parse::<zenoh::config::EndPoint>()
        .map(|_| s.to_string())
        .map_err(|_| {
            format!("`{s}` is not a zenoh endpoint: use PROTOCOL/ADDRESS, e.g. tcp/10.0.0.5:7447")
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn given(connect: &[&str], listen: &[&str]) -> ZenohArgs {
        ZenohArgs {
            connect: connect.iter().map(|s| s.to_string()).collect(),
            listen: listen.iter().map(|s| s.to_string()).collect(),
            ..ZenohArgs::default()
        }
    }

    fn strs(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }

    fn lists(e: &Endpoints) -> (Vec<&str>, Vec<&str>) {
        (strs(&e.listen), strs(&e.connect))
    }

    const ROUTER: &str = "tcp/10.0.0.1:7447";
    const HERE: &str = "tcp/127.0.0.1:9000";

    #[test]
    fn without_flags_the_hub_listens_where_the_others_connect() {
        let none = ZenohArgs::default();
        assert_eq!(
            lists(&none.endpoints(Role::Hub)),
            (vec![DEFAULT_ENDPOINT], vec![])
        );
        assert_eq!(
            lists(&none.endpoints(Role::Member)),
            (vec![DEFAULT_LISTEN_EPHEMERAL], vec![DEFAULT_ENDPOINT])
        );
        assert_eq!(
            lists(&none.endpoints(Role::Client)),
            (vec![], vec![DEFAULT_ENDPOINT])
        );
        assert_eq!(none.endpoints(Role::Hub).mode.as_deref(), Some("peer"));
        assert_eq!(none.prefix(), DEFAULT_PREFIX);
    }

    #[test]
    fn given_endpoints_win_and_a_connected_hub_listens_on_a_free_port() {
        let to_router = given(&[ROUTER], &[]);
        assert_eq!(
            lists(&to_router.endpoints(Role::Hub)),
            (vec![DEFAULT_LISTEN_EPHEMERAL], vec![ROUTER])
        );
        assert_eq!(
            lists(&to_router.endpoints(Role::Member)),
            (vec![DEFAULT_LISTEN_EPHEMERAL], vec![ROUTER])
        );
        assert_eq!(
            lists(&given(&[], &[HERE]).endpoints(Role::Member)),
            (vec![HERE], vec![DEFAULT_ENDPOINT])
        );
        assert_eq!(
            lists(&given(&[ROUTER], &[HERE]).endpoints(Role::Hub)),
            (vec![HERE], vec![ROUTER])
        );
    }

    #[test]
    fn a_config_file_keeps_its_endpoints_and_mode() {
        let file = ZenohArgs {
            zenoh_config: Some("router.json5".into()),
            ..ZenohArgs::default()
        };
        for role in [Role::Hub, Role::Member, Role::Client] {
            let e = file.endpoints(role);
            assert_eq!(lists(&e), (vec![], vec![]), "{role:?}");
            assert_eq!(e.mode, None, "{role:?}");
        }
        let client = ZenohArgs {
            mode: Some("client".into()),
            ..file
        };
        assert_eq!(client.endpoints(Role::Hub).mode.as_deref(), Some("client"));
    }

    #[test]
    fn flags_beat_the_fallback_field_by_field() {
        let flags = ZenohArgs {
            prefix: Some("flag".into()),
            ..given(&[], &[HERE])
        };
        let file = ZenohArgs {
            prefix: Some("file".into()),
            mode: Some("client".into()),
            ..given(&[ROUTER], &["tcp/127.0.0.1:1"])
        };
        let merged = flags.or(file);
        assert_eq!(merged.prefix(), "flag");
        assert_eq!(merged.mode.as_deref(), Some("client"));
        assert_eq!(
            lists(&merged.endpoints(Role::Hub)),
            (vec![HERE], vec![ROUTER])
        );
    }

    #[test]
    fn endpoints_are_checked() {
        assert!(parse_endpoint("tcp/127.0.0.1:7447").is_ok());
        let e = parse_endpoint("127.0.0.1:7447").unwrap_err();
        assert!(e.contains("PROTOCOL/ADDRESS"), "{e}");
    }
}
