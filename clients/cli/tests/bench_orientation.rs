//! `skill bench` on demos with the hand's orientation times the oriented tick and prints its
//! Gauss–Newton figures (docs/method.md, item 12); on the same demos without `q`, none.

mod common;

use serde_json::Value;

use common::{ok, s, scratch, skill, stdout_json};

fn bench(demos: &str) -> Value {
    // Few ticks, one EM fit, only the goal frame moving.
    let settings = "--components 3 --repeat 1 --ticks 200 --moving goal";
    let o = skill(
        &[
            &["bench", demos][..],
            &settings.split(' ').collect::<Vec<_>>(),
        ]
        .concat(),
    );
    ok(&o);
    stdout_json(&o)
}

#[test]
fn bench_times_the_oriented_tick_with_its_gauss_newton_figures() {
    let dir = scratch("bench-orientation");
    let (plain, with) = (dir.join("plain.json"), dir.join("q.json"));
    let synth = ["synth", "--dim", "3", "--demos", "4", "--samples", "100"];
    ok(&skill(&[&synth[..], &["-o", s(&plain)]].concat()));
    ok(&skill(
        &[&synth[..], &["--orientation", "-o", s(&with)]].concat(),
    ));
    assert_eq!(bench(s(&plain))["orientation"], Value::Null);
    let v = bench(s(&with));
    let o = &v["orientation"];
    println!("orientation tick {} ns median: {o}", v["tick_median_ns"]);
    let mut converged = true;
    for what in ["product", "gmr"] {
        let steps = &o[format!("{what}_steps")];
        let (median, max) = (
            steps["median"].as_u64().unwrap(),
            steps["max"].as_u64().unwrap(),
        );
        // Within REPRODUCTION_STEPS, and at least one step a tick.
        assert!(1 <= median && median <= max && max <= 30, "{what}: {steps}");
        let residual = o[format!("{what}_residual")]["max"].as_f64().unwrap();
        assert!(
            residual >= 0.0 && residual.is_finite(),
            "{what}: {residual}"
        );
        // NOT_CONVERGED: a tick whose last step is above it is counted as not converged.
        converged &= residual <= 1e-6;
    }
    let not_converged = o["not_converged"].as_u64().unwrap();
    assert_eq!(not_converged == 0, converged, "{o}");
}
