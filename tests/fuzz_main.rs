//! `skillspring-fuzz`: the fuzz targets of `tests/fuzz.rs` for as long as asked, with their
//! counts; exits 1 when a target broke a rule (the payloads that did are printed in hex).

use std::process::ExitCode;
use std::time::Duration;

use skillspring_test_support::fuzz::{decode_target, decoders, PeakAlloc};
use skillspring_test_support::live::{live_target, real_training_completes, start_services};

#[global_allocator]
static ALLOC: PeakAlloc = PeakAlloc;

const HELP: &str = "usage: skillspring-fuzz TARGET [--seconds S] [--seed N] [--decoder NAME]

TARGET:
  decode   every wire decoder in process, on mutated golden messages (proto/golden) and random
           bytes: each must decode or refuse, never panic; a decoded payload must re-encode to
           the same bytes; the bytes allocated must stay within 64 x payload + 64 KiB.
           --decoder NAME fuzzes one (a golden file's name, e.g. DemoUpload).
  live     a trainer, reproducer and joint-sim started on loopback (from this binary's folder),
           mutated payloads to every key of proto/WIRE.md: every query must be answered and the
           services must stay up; then a real training must complete.

--seconds S   how long (default 60); --seed N   the mutation seed (default 1).";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.is_empty() || args.iter().any(|a| a == "--help" || a == "-h") {
        println!("{HELP}");
        return ExitCode::SUCCESS;
    }
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let number = |flag: &str, default: u64| match value(flag) {
        Some(v) => v
            .parse::<u64>()
            .map_err(|_| format!("{flag} takes a number, got `{v}`")),
        None => Ok(default),
    };
    let (seconds, seed) = match (number("--seconds", 60), number("--seed", 1)) {
        (Ok(s), Ok(n)) => (s, n),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("error: {e}\n\n{HELP}");
            return ExitCode::from(2);
        }
    };
    let duration = Duration::from_secs(seconds);
    let started = std::time::Instant::now();
    let (summary, failures) = match args[0].as_str() {
        "decode" => {
            let only = value("--decoder");
            if let Some(name) = &only {
                if !decoders().iter().any(|(n, _)| n == name) {
                    eprintln!("error: no decoder named `{name}`");
                    return ExitCode::from(2);
                }
            }
            let t = decode_target(seed, duration, u64::MAX, only.as_deref());
            (
                format!(
                    "{}; peak allocation {:.0}% of the bound",
                    t.summary(),
                    100.0 * t.peak_ratio
                ),
                t.failures,
            )
        }
        "live" => {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("a tokio runtime");
            runtime.block_on(async {
                let (mut services, session) = start_services("fuzz-live").await;
                let t = live_target(&mut services, &session, seed, duration, u64::MAX).await;
                let mut failures = t.failures.clone();
                match real_training_completes(&session).await {
                    Ok(v) => {
                        println!("after the fuzzing, a real training stored model version {v}")
                    }
                    Err(e) => failures.push(format!("the real training after fuzzing: {e}")),
                }
                if !failures.is_empty() {
                    eprintln!("{}", services.logs());
                }
                (t.summary(), failures)
            })
        }
        other => {
            eprintln!("error: unknown target `{other}`\n\n{HELP}");
            return ExitCode::from(2);
        }
    };
    println!(
        "{}: {summary} in {:.0} s",
        args[0],
        started.elapsed().as_secs_f64()
    );
    if failures.is_empty() {
        ExitCode::SUCCESS
    } else {
        eprintln!("{}", failures.join("\n"));
        ExitCode::FAILURE
    }
}
