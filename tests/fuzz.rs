//! The fuzz targets, each for a few seconds (`deploy/fuzz.sh` runs them for longer): every
//! decoder on mutated golden messages in process, then every key of WIRE.md on a running
//! trainer, reproducer and joint-sim, after which all must answer and a real training must
//! still complete.

use std::time::Duration;

use skillspring_test_support::fuzz::{decode_target, PeakAlloc};
use skillspring_test_support::live::{live_target, real_training_completes, start_services};

#[global_allocator]
static ALLOC: PeakAlloc = PeakAlloc;

fn seconds(var: &str, default: u64) -> Duration {
    Duration::from_secs(
        std::env::var(var)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default),
    )
}

#[test]
fn every_decoder_refuses_or_round_trips_mutated_goldens_within_its_allocation_bound() {
    let t = decode_target(1, seconds("SKILLSPRING_FUZZ_SECONDS", 3), 5_000_000, None);
    println!(
        "decode: {}; peak allocation {:.0}% of the bound",
        t.summary(),
        100.0 * t.peak_ratio
    );
    assert!(t.failures.is_empty(), "{}", t.failures.join("\n"));
    assert!(t.tried > 1000, "only {} payloads in the time", t.tried);
    assert!(
        t.outcomes.get("decoded").copied().unwrap_or(0) > 0,
        "nothing decoded"
    );
    assert!(
        t.outcomes.get("refused").copied().unwrap_or(0) > 0,
        "nothing refused"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_services_answer_every_key_under_hostile_payloads_and_still_train() {
    let (mut services, session) = start_services("fuzz").await;
    let t = live_target(
        &mut services,
        &session,
        2,
        seconds("SKILLSPRING_FUZZ_SECONDS", 5),
        1_000_000,
    )
    .await;
    println!("live: {}", t.summary());
    assert!(
        t.failures.is_empty(),
        "{}\n{}",
        t.failures.join("\n"),
        services.logs()
    );
    for limit in ["BadRequest", "TooLarge", "NotFound"] {
        assert!(
            t.outcomes.get(limit).copied().unwrap_or(0) > 0,
            "no {limit} reply in {}",
            t.summary()
        );
    }
    let version = real_training_completes(&session)
        .await
        .unwrap_or_else(|e| panic!("{e}\n{}", services.logs()));
    println!("after the fuzzing, a real training stored model version {version}");
    assert!(services.dead().is_none(), "{}", services.logs());
}
