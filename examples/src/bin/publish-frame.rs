//! Publishes a goal frame's pose (`FramePose`) at 50 Hz on `<prefix>/frames/<skill>/<frame>`,
//! what a motion-capture bridge does. A reproducer following the skill with `--frame
//! goal=stream` moves its attractor with it.
//!
//! `publish-frame --skill reach --frame goal --xyz 0.3,0,0.2 --seconds 10`
use std::time::Duration;

use clap::Parser;
use skillspring_examples::Peer;
use skillspring_proto::link::{encoding, payload};
use skillspring_proto::wire::{unix_ns, FramePose};

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    peer: Peer,
    #[arg(long, default_value = "reach")]
    skill: String,
    #[arg(long, default_value = "goal")]
    frame: String,
    /// The frame's origin in the world (m); its rotation is the identity.
    #[arg(long, default_value = "0.3,0,0.2", value_delimiter = ',')]
    xyz: Vec<f64>,
    /// How long to publish (s).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

#[tokio::main]
async fn main() -> zenoh::Result<()> {
    let args = Args::parse();
    if args.xyz.len() != 3 {
        return Err("--xyz takes X,Y,Z".into());
    }
    let session = args.peer.open().await?;
    let key = args.peer.keys()?.frame(&args.skill, &args.frame);
    let publisher = session
        .declare_publisher(key.clone())
        .encoding(encoding::<FramePose>())
        .await?;
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    let count = (args.seconds * 50.0).round() as u64;
    for _ in 0..count {
        tick.tick().await;
        let pose = FramePose {
            a: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            b: args.xyz.clone(),
            // The time of the measurement: a real tracker stamps its own.
            captured_ns: unix_ns(),
        };
        publisher.put(payload(&pose)).await?;
    }
    println!("published {count} poses on {key}");
    session.close().await?;
    Ok(())
}
