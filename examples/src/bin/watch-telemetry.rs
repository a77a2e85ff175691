//! Prints a robot's reproducer telemetry (`ReproducerTelemetry`, 100 Hz by default), one line
//! per sample: lifecycle state, skill time, measured x, attractor, frame relevance, and the
//! relevance per world axis (one row of D per frame).
//!
//! `watch-telemetry --robot arm1 --count 20`
use clap::Parser;
use skillspring_examples::Robot;
use skillspring_proto::link::decode_payload;
use skillspring_proto::wire::ReproducerTelemetry;
use zenoh::handlers::RingChannel;

#[derive(Parser)]
struct Args {
    #[command(flatten)]
    robot: Robot,
    /// Samples to print before exiting.
    #[arg(long, default_value_t = 100)]
    count: u64,
}

fn fmt(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.3}")).collect();
    format!("[{}]", parts.join(", "))
}

#[tokio::main]
async fn main() -> zenoh::Result<()> {
    let args = Args::parse();
    let session = args.robot.peer.open().await?;
    // A ring keeps the newest samples: a slow terminal drops old ones rather than lagging.
    let subscriber = session
        .declare_subscriber(args.robot.peer.keys()?.telemetry(&args.robot.name))
        .with(RingChannel::new(16))
        .await?;
    for _ in 0..args.count {
        let sample = subscriber.recv_async().await?;
        match decode_payload::<ReproducerTelemetry>(Some(sample.encoding()), Some(sample.payload()))
        {
            Ok(m) => {
                let axes: Vec<String> =
                    m.relevance_axes.chunks(m.x.len().max(1)).map(fmt).collect();
                println!(
                    "{} t={:.3} x={} attractor={} relevance={} per axis=[{}]",
                    m.state,
                    m.t,
                    fmt(&m.x),
                    fmt(&m.attractor),
                    fmt(&m.relevance),
                    axes.join(", ")
                )
            }
            Err(e) => eprintln!("undecodable sample: {e}"),
        }
    }
    session.close().await?;
    Ok(())
}
