//! What every example that talks zenoh starts with: where to connect and under which prefix,
//! as flags (`--connect` or `--zenoh-config`, `--prefix`), and the session and keys they give; an example that
//! talks to one robot's reproducer adds which robot (`--robot`).
use skillspring_proto::keys::{BadName, Keys, DEFAULT_ENDPOINT, DEFAULT_PREFIX};
use skillspring_proto::link::{Endpoints, LinkError};

// The flags that say where the system is; `#[command(flatten)]` them into a program's `Args`.
// (A doc comment here would become every program's `--help` summary.)
#[derive(clap::Args)]
pub struct Peer {
    /// zenoh endpoint of a peer (a reproducer, a trainer, a router).
    #[arg(long, default_value = DEFAULT_ENDPOINT)]
    pub connect: String,
    /// Key prefix of the system (the services' `--prefix`).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// A zenoh configuration file instead of --connect, e.g. a role's from
    /// deploy/secure/make-certs.sh (its router, certificate and mode).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<std::path::PathBuf>,
}

// The flags of an example that talks to one robot's reproducer: `Peer`'s and `--robot`;
// flatten it in place of `Peer`. (No doc comment, for the same reason as `Peer`.)
#[derive(clap::Args)]
pub struct Robot {
    #[command(flatten)]
    pub peer: Peer,
    /// Name of the robot (the reproducer's `--robot`).
    #[arg(long = "robot", value_name = "ROBOT", default_value = "arm1")]
    pub name: String,
}

impl Peer {
    /// A zenoh session connected to `--connect`, or as `--zenoh-config` says.
    pub async fn open(&self) -> Result<zenoh::Session, LinkError> {
        let endpoints = match &self.zenoh_config {
            Some(file) => Endpoints {
                config_file: Some(file.clone()),
                ..Default::default()
            },
            None => Endpoints {
                connect: vec![self.connect.clone()],
                ..Default::default()
            },
        };
        endpoints.open().await
    }

    /// The key expressions under `--prefix`.
    pub fn keys(&self) -> Result<Keys, BadName> {
        Keys::new(&self.prefix)
    }
}
