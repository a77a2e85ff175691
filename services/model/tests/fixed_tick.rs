//! The fixed-size tick (one input, D = 2 or 3, constant gains, no orientation) computes what
//! the dynamic tick does: over random models (K 1 to 6, P 1 to 3, both covariance forms) and
//! random frames that move at random between ticks, every part of the command and the
//! relevance agree to rounding (1e-12, relative). Models it does not fit run the dynamic tick.

use nalgebra::{DMatrix, DVector};
use skillspring_model::frame::Frame;
use skillspring_model::gmm::TpGmm;
use skillspring_model::gmr::CovarianceForm;
use skillspring_model::rng::Rng;
use skillspring_model::stiffness::Stiffness;
use skillspring_model::{Command, Reproducer, ReproducerOptions};

fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.uniform()
}

/// A random SPD matrix with eigenvalues of about `scale`, its [t; y] correlated.
fn spd(rng: &mut Rng, v: usize, scale: f64) -> DMatrix<f64> {
    let m = DMatrix::from_fn(v, v, |_, _| rng.normal());
    (&m * m.transpose() + DMatrix::identity(v, v)) * scale
}

/// A random model over `[t; y]`, y of `d` dimensions, components spread along t in [0, 1].
fn model(rng: &mut Rng, k: usize, p: usize, d: usize) -> TpGmm {
    let v = 1 + d;
    let mut priors: Vec<f64> = (0..k).map(|_| uniform(rng, 0.5, 1.5)).collect();
    let total: f64 = priors.iter().sum();
    priors.iter_mut().for_each(|x| *x /= total);
    let mu = (0..k)
        .map(|i| {
            (0..p)
                .map(|_| {
                    let mut m = DVector::from_fn(v, |_, _| rng.normal() * 0.3);
                    m[0] = (i as f64 + 0.5) / k as f64;
                    m
                })
                .collect()
        })
        .collect();
    let sigma = (0..k)
        .map(|_| {
            (0..p)
                .map(|_| {
                    let scale = uniform(rng, 0.002, 0.02);
                    spd(rng, v, scale)
                })
                .collect()
        })
        .collect();
    TpGmm {
        priors,
        mu,
        sigma,
        mu_q: None,
        input_dim: 1,
    }
}

/// A random invertible frame: a rotation-like mix scaled by 0.5 to 2, and an offset.
fn frame(rng: &mut Rng, d: usize) -> Frame {
    let m = DMatrix::from_fn(d, d, |_, _| rng.normal());
    let q = m.qr().q();
    let scale = DMatrix::from_diagonal(&DVector::from_fn(d, |_, _| uniform(rng, 0.5, 2.0)));
    Frame {
        a: q * scale,
        b: DVector::from_fn(d, |_, _| rng.normal() * 0.5),
    }
}

/// The largest difference between two commands, relative to 1 + |value|.
fn difference(a: &Command, b: &Command) -> f64 {
    let parts = |c: &Command| -> Vec<f64> {
        [
            c.attractor.as_slice(),
            c.attractor_cov.as_slice(),
            c.kp.as_slice(),
            c.kv.as_slice(),
            c.ddx.as_slice(),
            c.relevance.as_slice(),
            c.relevance_axes.as_slice(),
            c.activations.as_slice(),
        ]
        .concat()
    };
    parts(a)
        .iter()
        .zip(parts(b))
        .map(|(x, y)| (x - y).abs() / (1.0 + x.abs()))
        .fold(0.0, f64::max)
}

#[test]
fn the_fixed_tick_agrees_with_the_dynamic_one() {
    let mut rng = Rng::seed(2027);
    let mut worst: f64 = 0.0;
    let mut cases = 0;
    for d in [2, 3] {
        for (k, p) in [(1, 1), (3, 1), (2, 2), (6, 3), (4, 3)] {
            for form in [CovarianceForm::MomentMatched, CovarianceForm::Paper] {
                let gmm = model(&mut rng, k, p, d);
                let options = ReproducerOptions {
                    covariance: form,
                    ..ReproducerOptions::constant(100.0, 20.0)
                };
                let mut fixed = Reproducer::new(&gmm, options).unwrap();
                let mut dynamic = fixed.clone();
                dynamic.use_dynamic_tick();
                assert_eq!(fixed.tick_path(), format!("fixed V={}", d + 1));
                assert_eq!(dynamic.tick_path(), "dynamic");
                for n in 0..200 {
                    // Every frame at the start, then each one with probability 1/2.
                    for j in 0..p {
                        if n == 0 || rng.uniform() < 0.5 {
                            let f = frame(&mut rng, d);
                            fixed.set_frame(j, &f).unwrap();
                            dynamic.set_frame(j, &f).unwrap();
                        }
                    }
                    let t = uniform(&mut rng, -0.2, 1.2);
                    let x: Vec<f64> = (0..d).map(|_| rng.normal()).collect();
                    let dx: Vec<f64> = (0..d).map(|_| rng.normal()).collect();
                    // The relevance on every other tick, as a loop's telemetry ticks.
                    fixed.set_relevance(n % 2 == 0);
                    dynamic.set_relevance(n % 2 == 0);
                    let a = fixed.tick(&[t], &x, &dx).unwrap().clone();
                    let b = dynamic.tick(&[t], &x, &dx).unwrap();
                    let diff = difference(&a, b);
                    assert!(
                        diff < 1e-12,
                        "D {d}, K {k}, P {p}, {form:?}, tick {n}: {diff:e}\n{a:?}\n{b:?}"
                    );
                    worst = worst.max(diff);
                }
                let (mu, sigma) = fixed.world_gaussians().unwrap();
                let (mu, sigma) = (mu.to_vec(), sigma.to_vec());
                let (mu_d, sigma_d) = dynamic.world_gaussians().unwrap();
                for i in 0..k {
                    assert!(
                        (&mu[i] - &mu_d[i]).amax() < 1e-12
                            && (&sigma[i] - &sigma_d[i]).amax() < 1e-12
                    );
                }
                cases += 1;
            }
        }
    }
    println!(
        "{cases} models, 200 ticks each: the fixed and dynamic ticks differ by at most {worst:.1e}"
    );
}

#[test]
fn models_the_fixed_tick_does_not_fit_run_the_dynamic_one() {
    let mut rng = Rng::seed(5);
    let constant = ReproducerOptions::constant(100.0, 20.0);
    // D = 4 (V = 5), and D = 1 (V = 2).
    for d in [4, 1] {
        let r = Reproducer::new(&model(&mut rng, 3, 2, d), constant).unwrap();
        assert_eq!(r.tick_path(), "dynamic", "D {d}");
    }
    // Two inputs.
    let mut two_inputs = model(&mut rng, 3, 2, 3);
    two_inputs.input_dim = 2;
    assert_eq!(
        Reproducer::new(&two_inputs, constant).unwrap().tick_path(),
        "dynamic"
    );
    // Variable stiffness.
    let variable = ReproducerOptions {
        stiffness: Stiffness::Variable {
            kp_min: 50.0,
            kp_max: 200.0,
        },
        ..constant
    };
    assert_eq!(
        Reproducer::new(&model(&mut rng, 3, 2, 3), variable)
            .unwrap()
            .tick_path(),
        "dynamic"
    );
}
