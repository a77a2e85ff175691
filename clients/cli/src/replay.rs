//! `skill replay RAW.mcap`: the front end of `skillspring_ingest::replay` (every sample of a
//! log written by `skill record` sent again, on its key, with the encoding and attachment it was
//! received with, at the recorded pace, capture times shifted to the replay's clock unless
//! `--keep-stamps`). Here: the flags, the session and the last line.

use std::path::PathBuf;

use clap::Args;
use skillspring_ingest::mcap_log::{read_log, LoggedSample};
use skillspring_ingest::replay::{self, ReplayError, ReplayOptions, Sent, DISCOVERY};

use crate::connection::LinkArgs;
use crate::error::CliError;

/// `skill replay`'s flags.
#[derive(Args, Debug, Clone, PartialEq)]
pub struct ReplayArgs {
    /// An MCAP log written by `skill record`.
    #[arg(value_name = "RAW.mcap")]
    pub log: PathBuf,
    /// Pace: log-time differences are divided by it (2 = twice as fast).
    #[arg(long, default_value_t = 1.0, value_parser = parse_speed)]
    pub speed: f64,
    /// Send capture times (FramePose `captured_ns`, ROS 2 header stamps) as logged instead of
    /// shifting them to the replay's clock.
    #[arg(long)]
    pub keep_stamps: bool,
    /// Send the samples of keys under this prefix under --key-prefix-to instead
    /// (`skill/poses` → `test/poses`); whole key chunks only.
    #[arg(long, value_name = "PREFIX", requires = "key_prefix_to")]
    pub key_prefix_from: Option<String>,
    /// The prefix that replaces --key-prefix-from.
    #[arg(long, value_name = "PREFIX", requires = "key_prefix_from")]
    pub key_prefix_to: Option<String>,
    /// How to reach the subscribers; --timeout is how long to wait for a subscriber of every
    /// key before starting [default: 3].
    #[command(flatten)]
    pub link: LinkArgs,
}

/// A pace above 0 and finite.
fn parse_speed(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    // The upper bound keeps the pace's divisions meaningful.
    if !(v > 0.0 && v <= 1e6) {
        return Err(format!("`{s}`: need a speed above 0 and at most 1e6"));
    }
    Ok(v)
}

/// `skill replay`.
pub fn run(args: &ReplayArgs) -> Result<(), CliError> {
    if args.link.prefix.is_some() {
        return Err(CliError::Usage(
            "skill replay: --prefix does not apply (the keys are the log's); use --key-prefix-from and --key-prefix-to".into(),
        ));
    }
    let mut samples = read_log(&args.log).map_err(ReplayError::from)?;
    if let (Some(from), Some(to)) = (&args.key_prefix_from, &args.key_prefix_to) {
        replay::rename_keys(&mut samples, from, to);
    }
    replay::check_keys(&samples)?;
    let runtime = skillspring_service::runtime(2).map_err(ReplayError::Runtime)?;
    let sent = runtime.block_on(send(args, &samples))?;
    let per_key: Vec<String> = sent
        .per_key
        .iter()
        .map(|(k, n)| format!("{k} {n}"))
        .collect();
    let total: u64 = sent.per_key.values().sum();
    println!(
        "{}replayed {total} of {} samples in {:.3} s at speed {}{}",
        if sent.interrupted {
            "interrupted: "
        } else {
            ""
        },
        samples.len(),
        sent.elapsed.as_secs_f64(),
        args.speed,
        if per_key.is_empty() {
            String::new()
        } else {
            format!(": {}", per_key.join(", "))
        }
    );
    if sent.unshifted > 0 {
        eprintln!(
            "warning: {} samples sent with their capture time unchanged (a payload that is not the pose its key says)",
            sent.unshifted
        );
    }
    Ok(())
}

/// The session's part: opened, the samples sent, closed.
async fn send(args: &ReplayArgs, samples: &[LoggedSample]) -> Result<Sent, ReplayError> {
    // First, so that a signal during start-up also ends the replay cleanly.
    let mut shutdown = skillspring_service::Shutdown::new();
    let session = args.link.open_streaming().await?;
    let options = ReplayOptions {
        speed: args.speed,
        keep_stamps: args.keep_stamps,
        discovery: args.link.timeout.unwrap_or(DISCOVERY),
    };
    let result = replay::replay(&session, samples, options, &mut shutdown).await;
    // Everything was handed to zenoh; a failed close changes nothing for the user.
    let _ = session.close().await;
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_must_be_positive_and_finite() {
        assert_eq!(parse_speed("2"), Ok(2.0));
        for bad in ["0", "-1", "NaN", "inf", "1e9", "fast", ""] {
            assert!(parse_speed(bad).is_err(), "{bad}");
        }
    }
}
