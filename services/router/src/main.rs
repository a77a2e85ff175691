//! `skillspring-router`: a zenoh router from a zenohd-style configuration file, for hosts
//! without `zenohd`. It is a router-mode session of the zenoh version the services are built
//! with, so a config's TLS and access control (both enforced in zenoh's routing, not in
//! zenohd) act as they would in zenohd; zenohd's plugins and admin space are not served.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

/// The zenoh version it routes with: the workspace's pin (a test keeps the two equal).
const ZENOH_VERSION: &str = "1.10.2";

/// The zenoh router of a skillspring site.
#[derive(Parser, Debug)]
#[command(
    name = "skillspring-router",
    version,
    about = "A zenoh router (router-mode session of zenoh 1.10) from a zenohd config file",
    after_help = "The config is a zenohd configuration (json5), such as deploy/zenohd-router.json5 or the router.json5 that deploy/secure/make-certs.sh writes; its mode must be \"router\". deploy/router.sh runs zenohd instead where it is installed. Logs: RUST_LOG. Stops on SIGINT/SIGTERM."
)]
struct Args {
    /// The router's zenoh configuration file (json5).
    config: PathBuf,
}

#[derive(Debug, thiserror::Error)]
enum RouterError {
    #[error("{path}: {reason}")]
    Config { path: String, reason: String },
    #[error("cannot start the router: {0}")]
    Open(zenoh::Error),
}

/// The config file, refused unless it makes a router.
fn router_config(path: &std::path::Path) -> Result<zenoh::Config, RouterError> {
    let refuse = |reason: String| RouterError::Config {
        path: path.display().to_string(),
        reason,
    };
    let config = zenoh::Config::from_file(path).map_err(|e| refuse(e.to_string()))?;
    match config.get_json("mode") {
        Ok(mode) if mode == "\"router\"" => Ok(config),
        Ok(mode) => Err(refuse(format!(
            "mode is {mode}: a router's config says mode: \"router\""
        ))),
        Err(e) => Err(refuse(e.to_string())),
    }
}

async fn run(config: zenoh::Config) -> Result<(), RouterError> {
    let mut shutdown = skillspring_service::Shutdown::new();
    let listen = config.get_json("listen/endpoints").unwrap_or_default();
    let acl = config
        .get_json("access_control/enabled")
        .is_ok_and(|v| v == "true");
    let session = zenoh::open(config).await.map_err(RouterError::Open)?;
    tracing::info!(zid = %session.zid(), listen, access_control = acl, "zenoh router running");
    // Whoever started it (deploy/router.sh, a test) waits for this line.
    println!(
        "skillspring-router: zenoh {ZENOH_VERSION} router session listening on {listen} (access control {})",
        if acl { "on" } else { "off" }
    );
    shutdown.signalled().await;
    tracing::info!("stopping");
    session.close().await.map_err(RouterError::Open)
}

fn main() -> ExitCode {
    let args = Args::parse();
    skillspring_service::init_logging();
    match skillspring_service::serve(router_config(&args.config), 2, run) {
        Ok(()) => ExitCode::SUCCESS,
        Err(code) => code,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_version_it_prints_is_the_workspaces_pin() {
        let manifest = include_str!("../../../Cargo.toml");
        let pin = format!("zenoh = {{ version = \"={ZENOH_VERSION}\"");
        assert!(manifest.contains(&pin), "Cargo.toml has no `{pin}`");
    }

    #[test]
    fn a_config_that_is_not_a_router_s_is_refused() {
        let dir = std::env::temp_dir().join(format!("skillspring-router-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let peer = dir.join("peer.json5");
        std::fs::write(&peer, r#"{ mode: "peer" }"#).unwrap();
        let e = router_config(&peer).unwrap_err().to_string();
        assert!(e.contains("mode is \"peer\""), "{e}");
        let router = dir.join("router.json5");
        std::fs::write(
            &router,
            r#"{ mode: "router", scouting: { multicast: { enabled: false } } }"#,
        )
        .unwrap();
        assert!(router_config(&router).is_ok());
        let e = router_config(&dir.join("missing.json5"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.json5"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
