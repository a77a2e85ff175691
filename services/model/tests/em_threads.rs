//! EM splits its components over both cores once the data are large enough
//! (`em::threads_for`), and the model is the same bits with one thread and with two: each
//! component's arithmetic does not depend on the thread it runs on. Timings go to `skill
//! bench` (its `threads`), not here.

use std::ops::ControlFlow;

use skillspring_model::em::{fit_with_threads, init, threads_for, EmParams};
use skillspring_model::synthetic::{reach_demos, ReachTask};
use skillspring_model::train::prepare;
use skillspring_proto::{InitKind, TrainingSettings};

#[test]
fn one_thread_and_two_give_the_same_model_to_the_bit() {
    // 3-D reaches in 3 frames, about 20 000 samples: the size the split is for.
    let file = reach_demos(&ReachTask {
        dim: 3,
        demos: 20,
        samples: 1000,
        dt: 0.01,
        distractor: true,
        seed: 4,
    });
    let settings = TrainingSettings::with_components(6);
    let prepared = prepare(&file, &settings).unwrap();
    let data = &prepared.data;
    let (n, p) = (data.samples(), data.local.len());
    assert!(n >= 20_000 && p == 3, "{n} samples in {p} frames");
    let auto = threads_for(n, 6, p);
    println!("{n} samples, K = 6, P = {p}: EM uses {auto} thread(s) on this machine");
    let params = EmParams {
        reg: 1e-8,
        tol: 1e-5,
        min_iter: 5,
        max_iter: 30,
    };
    let start = init(data, InitKind::Kbins, 6, 1e-4, 1).unwrap();
    let fits: Vec<_> = [1, 2]
        .iter()
        .map(|&t| {
            fit_with_threads(data, start.clone(), &params, t, |_| {
                ControlFlow::Continue(())
            })
            .unwrap()
        })
        .collect();
    assert_eq!(fits[0].history, fits[1].history, "the log-likelihoods");
    assert_eq!(fits[0].gmm, fits[1].gmm, "the model");
    assert!(fits[0].iterations > 5);
    // Below the threshold EM stays on one thread.
    assert_eq!(threads_for(800, 3, 2), 1);
}
