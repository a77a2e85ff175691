//! Properties of the linear algebra under its edge cases: near-singular covariances (eigenvalues
//! spanning up to 1e-10..1), frames that reflect (det A < 0) or scale anisotropically, and
//! tiny (1e-6) to huge (1e6) length scales. Error bounds are stated relative to the condition
//! number of the problem, in units of `n eps`.

mod common;

use std::ops::{ControlFlow, RangeInclusive};
use std::sync::OnceLock;

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use skillspring_model::frame::{frame_spec, Frame};
use skillspring_model::linalg::{
    cholesky_into, inverse_from_cholesky, log_det_from_cholesky, spectral_into,
    symmetric_eigen_in_place,
};
use skillspring_model::offline::{reproduce, ReproduceSettings, Situation};
use skillspring_model::product::{FrameInverse, FullFrame, LocalInformation, Product};
use skillspring_model::realtime::{Reproducer, ReproducerOptions, GMR_REG};
use skillspring_model::rng::Rng;
use skillspring_model::synthetic::{random_situation, reach_demos, ReachSituation, ReachTask};
use skillspring_model::train::train;
use skillspring_model::TrainedModel;
use skillspring_proto::{
    DemosFile, FrameMatrix, FrameOffset, FrameSpec, ReproFile, TrainingSettings,
};

use common::{random_orthogonal, spd_with_eigenvalues, tp_gmm};

const EPS: f64 = f64::EPSILON;

/// Length scales: the extremes themselves and everything between.
fn length_scale() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(1e-6),
        Just(1.0),
        Just(1e6),
        (-6.0f64..6.0).prop_map(|e| 10f64.powf(e)),
    ]
}

/// One draw of the linear-algebra properties: the dimension `n`, the spread of a spectrum in
/// decades (a pair where two Gaussians are drawn), a length scale and the seed of the matrices.
#[derive(Debug, Clone, Copy)]
struct MatrixCase<S> {
    n: usize,
    spread: S,
    scale: f64,
    seed: u64,
}

/// [`MatrixCase`]s with `n` in `dims` and spreads from `spread`, over every [`length_scale`].
fn matrix_case<S: Strategy>(
    dims: RangeInclusive<usize>,
    spread: S,
) -> impl Strategy<Value = MatrixCase<S::Value>> {
    (dims, spread, length_scale(), any::<u64>()).prop_map(|(n, spread, scale, seed)| MatrixCase {
        n,
        spread,
        scale,
        seed,
    })
}

/// How a frame distorts the world besides its scale (see [`frame_matrix`]).
#[derive(Debug, Clone, Copy)]
struct Distortion {
    anisotropy: f64,
    reflect: bool,
}

fn distortion() -> impl Strategy<Value = Distortion> {
    (0.0f64..1.0, any::<bool>()).prop_map(|(anisotropy, reflect)| Distortion {
        anisotropy,
        reflect,
    })
}

/// A spectrum `scale * [1, ..., 10^-spread]`, the inner values log-uniform between; its
/// condition number is [`condition_of_spectrum`].
fn spectrum(rng: &mut Rng, n: usize, spread: f64, scale: f64) -> Vec<f64> {
    (0..n)
        .map(|k| {
            let decades = match k {
                0 => 0.0,
                k if k == n - 1 => spread,
                _ => spread * rng.uniform(),
            };
            scale * 10f64.powf(-decades)
        })
        .collect()
}

/// `10^spread`, or 1 for a single eigenvalue.
fn condition_of_spectrum(n: usize, spread: f64) -> f64 {
    if n == 1 {
        1.0
    } else {
        10f64.powf(spread)
    }
}

/// A randomly rotated SPD matrix with the spectrum of [`spectrum`].
fn random_spd(rng: &mut Rng, n: usize, spread: f64, scale: f64) -> DMatrix<f64> {
    let eigenvalues = spectrum(rng, n, spread, scale);
    spd_with_eigenvalues(rng, &eigenvalues)
}

/// The condition number of `m` scaled to a unit diagonal, `D^-1/2 m D^-1/2`: what bounds the
/// errors of Cholesky-based solves (van der Sluis).
fn equilibrated_condition(m: &DMatrix<f64>) -> f64 {
    let scale = m.diagonal().map(|d| 1.0 / d.sqrt());
    let c = DMatrix::from_fn(m.nrows(), m.ncols(), |r, k| m[(r, k)] * scale[r] * scale[k]);
    let eigenvalues = c.symmetric_eigen().eigenvalues;
    eigenvalues.max() / eigenvalues.min()
}

/// `s R1 diag(d) R2`: a frame's A with scale s and the `distortion`: anisotropy up to
/// `10^anisotropy` between axes, and a reflection when asked.
fn frame_matrix(rng: &mut Rng, n: usize, scale: f64, distortion: Distortion) -> DMatrix<f64> {
    let Distortion {
        anisotropy,
        reflect,
    } = distortion;
    let d = DVector::from_fn(n, |k, _| {
        let e = match k {
            0 => 0.5,
            1 => -0.5,
            _ => rng.uniform() - 0.5,
        };
        10f64.powf(anisotropy * e)
    });
    let (r1, r2) = (
        random_orthogonal(rng, n, reflect),
        random_orthogonal(rng, n, false),
    );
    r1 * DMatrix::from_diagonal(&d) * r2 * scale
}

/// The same map on the whole `xi = [u; y]`: the input block is the identity.
fn full(a: &DMatrix<f64>, b: &DVector<f64>, u: usize) -> (DMatrix<f64>, DVector<f64>) {
    let (d, v) = (a.nrows(), a.nrows() + u);
    let mut fa = DMatrix::identity(v, v);
    fa.view_mut((u, u), (d, d)).copy_from(a);
    let mut fb = DVector::zeros(v);
    fb.rows_mut(u, d).copy_from(b);
    (fa, fb)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Cholesky is backward stable (`|L L^T - M| <= c n eps |M|`), and the inverse and
    /// log-determinant built on it are accurate to the condition number: `|M^-1 M - I| <=
    /// c n eps kappa`, `|log|M| - sum log l| <= c n eps kappa`. Measured over 6000 draws:
    /// c = 0.5, 1.8 and 18; the bounds are 4, 20 and 100.
    #[test]
    fn cholesky_inverse_and_log_det_hold_to_the_condition_number(
        case in matrix_case(1..=7, 0.0f64..10.0),
    ) {
        check_cholesky(&case)?;
    }

    /// The Jacobi eigen-decomposition of a near-singular SPD matrix: eigenvalues within
    /// `c n eps |M|` of the true ones (Weyl), orthonormal vectors, and `V diag(l) V^T = M`.
    /// Measured over 6000 draws: c <= 4.4 for all three; bound 20.
    #[test]
    fn symmetric_eigen_is_backward_stable_on_near_singular_matrices(
        case in matrix_case(1..=7, 0.0f64..10.0),
    ) {
        check_symmetric_eigen(&case)?;
    }

    /// Eq. (3) for two Gaussians equals the information form computed independently (nalgebra's
    /// Cholesky inverses: `Sigma = (S1^-1 + S2^-1)^-1`, `mu = Sigma (S1^-1 mu1 + S2^-1 mu2)`),
    /// to `c n eps max(kappa_1, kappa_2)`. Measured over 10000 draws: c <= 1.0 for Sigma and
    /// 2.4 for mu; bound 20.
    /// (nalgebra's `try_inverse` is no reference here: its cofactor formula for n <= 4 loses
    /// all digits at these condition numbers.)
    #[test]
    fn product_of_two_gaussians_is_the_information_form(
        case in matrix_case(1..=7, (0.0f64..10.0, 0.0f64..10.0)),
        ratio in -1.0f64..1.0,
    ) {
        check_product(&case, ratio)?;
    }

    /// The reproducer's form of eq. (3), `Product::frame_terms` then `Product::combine` (local
    /// precisions pulled back through `A_j^-1`), equals the product of the Gaussians projected to the world by
    /// nalgebra, for two frames that reflect, stretch and are tiny or huge, to
    /// `c n eps max_j kappa_j`, kappa_j the condition number of `A_j S_j A_j^T` scaled to a unit
    /// diagonal (Cholesky does not mind the 1e12 between the time and position blocks of a
    /// tiny or huge frame, only the correlations). Measured over 10000 draws (with the earlier
    /// one-pass form): c <= 3.3 for Sigma and 2.0 for mu; bound 20.
    #[test]
    fn information_form_product_through_two_frames_is_the_product_of_projections(
        case in matrix_case(2..=4, (0.0f64..8.0, 0.0f64..8.0)),
        distortion in distortion(),
    ) {
        check_product_through_frames(&case, distortion)?;
    }

    /// A local Gaussian seen through a frame that reflects, stretches, and is tiny or huge:
    /// `Product::project` and the reproducer's world Gaussian are `N(A mu + b, A S A^T)` (input
    /// block untouched); the same frame twice multiplies to `N(A mu + b, A S A^T / 2)`; and the
    /// GMR attractor is the local conditional mean mapped by the frame.
    #[test]
    fn projecting_through_a_frame_and_reproducing_gives_a_mu_plus_b_and_a_s_a_t(
        case in matrix_case(2..=4, 0.0f64..10.0),
        distortion in distortion(),
    ) {
        check_projection(&case, distortion)?;
    }
}

fn check_cholesky(case: &MatrixCase<f64>) -> Result<(), TestCaseError> {
    let (n, spread, scale) = (case.n, case.spread, case.scale);
    let mut rng = Rng::seed(case.seed);
    let eigenvalues = spectrum(&mut rng, n, spread, scale * scale);
    let m = spd_with_eigenvalues(&mut rng, &eigenvalues);
    let kappa = condition_of_spectrum(n, spread);
    let unit = n as f64 * EPS;
    let mut l = DMatrix::zeros(n, n);
    cholesky_into(&m, &mut l).unwrap();
    let back = (&l * l.transpose() - &m).norm() / (unit * m.norm());
    prop_assert!(back < 4.0, "|L L^T - M| = {back:.2} n eps |M|");
    let mut inv = DMatrix::zeros(n, n);
    inverse_from_cholesky(&l, &mut inv);
    let residual = (&inv * &m - DMatrix::identity(n, n)).norm() / (unit * kappa);
    prop_assert!(residual < 20.0, "|M^-1 M - I| = {residual:.2} n eps kappa");
    let log_det: f64 = eigenvalues.iter().map(|l| l.ln()).sum();
    let det_err = (log_det_from_cholesky(&l) - log_det).abs() / (unit * kappa);
    prop_assert!(det_err < 100.0, "log-det off by {det_err:.2} n eps kappa");
    Ok(())
}

fn check_symmetric_eigen(case: &MatrixCase<f64>) -> Result<(), TestCaseError> {
    let (n, spread, scale) = (case.n, case.spread, case.scale);
    let mut rng = Rng::seed(case.seed);
    let mut eigenvalues = spectrum(&mut rng, n, spread, scale * scale);
    let m = spd_with_eigenvalues(&mut rng, &eigenvalues);
    let unit = n as f64 * EPS;
    let (mut work, mut values, mut vectors) = (m.clone(), DVector::zeros(n), DMatrix::zeros(n, n));
    symmetric_eigen_in_place(&mut work, &mut values, &mut vectors);
    let mut back = DMatrix::zeros(n, n);
    spectral_into(&values, &vectors, |l| l, &mut back);
    let rec = (&back - &m).norm() / (unit * m.norm());
    prop_assert!(rec < 20.0, "|V diag(l) V^T - M| = {rec:.2} n eps |M|");
    let orth = (vectors.transpose() * &vectors - DMatrix::identity(n, n)).norm() / unit;
    prop_assert!(orth < 20.0, "|V^T V - I| = {orth:.2} n eps");
    let mut got: Vec<f64> = values.iter().copied().collect();
    got.sort_by(f64::total_cmp);
    eigenvalues.sort_by(f64::total_cmp);
    let top = eigenvalues[n - 1];
    for (g, e) in got.iter().zip(&eigenvalues) {
        let err = (g - e).abs() / (unit * top);
        prop_assert!(
            err < 20.0,
            "eigenvalue {e:e} computed as {g:e}: {err:.2} n eps |M|"
        );
    }
    Ok(())
}

fn check_product(case: &MatrixCase<(f64, f64)>, ratio: f64) -> Result<(), TestCaseError> {
    let (n, spreads, scale) = (case.n, case.spread, case.scale);
    let mut rng = Rng::seed(case.seed);
    let (var1, var2) = (scale * scale, scale * scale * 10f64.powf(2.0 * ratio));
    let sigma1 = random_spd(&mut rng, n, spreads.0, var1);
    let sigma2 = random_spd(&mut rng, n, spreads.1, var2);
    let mu1 = DVector::from_fn(n, |_, _| 3.0 * scale * rng.normal());
    let mu2 = DVector::from_fn(n, |_, _| 3.0 * scale * rng.normal());
    let mut product = Product::new(n);
    let (mut mu, mut sigma) = (DVector::zeros(n), DMatrix::zeros(n, n));
    product
        .multiply(
            &[mu1.clone(), mu2.clone()],
            &[sigma1.clone(), sigma2.clone()],
            &mut mu,
            &mut sigma,
        )
        .unwrap();
    let p1 = sigma1.cholesky().unwrap().inverse();
    let p2 = sigma2.cholesky().unwrap().inverse();
    let expected_sigma = (&p1 + &p2).cholesky().unwrap().inverse();
    let expected_mu = &expected_sigma * (&p1 * &mu1 + &p2 * &mu2);
    let kappa = condition_of_spectrum(n, spreads.0).max(condition_of_spectrum(n, spreads.1));
    let bound = n as f64 * EPS * kappa;
    let sigma_err = (&sigma - &expected_sigma).norm() / expected_sigma.norm() / bound;
    prop_assert!(sigma_err < 20.0, "Sigma off by {sigma_err:.2} n eps kappa");
    let mu_err =
        (&mu - &expected_mu).norm() / (mu1.norm() + mu2.norm() + expected_mu.norm()) / bound;
    prop_assert!(mu_err < 20.0, "mu off by {mu_err:.2} n eps kappa");
    prop_assert!(
        (&sigma - sigma.transpose()).amax() == 0.0,
        "Sigma is not symmetric"
    );
    Ok(())
}

fn check_product_through_frames(
    case: &MatrixCase<(f64, f64)>,
    distortion: Distortion,
) -> Result<(), TestCaseError> {
    // `n` is D here: the Gaussians are over `[t; y]`, V = D + 1.
    let (d, spreads, scale) = (case.n, case.spread, case.scale);
    let mut rng = Rng::seed(case.seed);
    let v = d + 1;
    let local: Vec<(DVector<f64>, DMatrix<f64>)> = [spreads.0, spreads.1]
        .iter()
        .map(|&spread| {
            (
                DVector::from_fn(v, |_, _| rng.normal()),
                random_spd(&mut rng, v, spread, 1.0),
            )
        })
        .collect();
    let frames: Vec<(DMatrix<f64>, DVector<f64>)> = [distortion.reflect, false]
        .iter()
        .map(|&r| {
            let a = frame_matrix(
                &mut rng,
                d,
                scale,
                Distortion {
                    reflect: r,
                    ..distortion
                },
            );
            let b = DVector::from_fn(d, |_, _| scale * rng.normal());
            full(&a, &b, 1)
        })
        .collect();
    let information = LocalInformation::new(
        &[local[0].0.clone(), local[1].0.clone()],
        &[local[0].1.clone(), local[1].1.clone()],
    )
    .unwrap();
    let prepared: Vec<FrameInverse> = frames
        .iter()
        .map(|(a, b)| {
            let mut f = FrameInverse::new(v);
            f.set(&FullFrame {
                a: a.clone(),
                b: b.clone(),
            })
            .unwrap();
            f
        })
        .collect();
    let mut product = Product::new(v);
    let (mut mu, mut sigma) = (DVector::zeros(v), DMatrix::zeros(v, v));
    // Each frame's terms, then their product (what the reproducer does as frames move).
    let (mut lambdas, mut etas) = (vec![DMatrix::zeros(v, v); 2], vec![DVector::zeros(v); 2]);
    for j in 0..2 {
        product.frame_terms(
            &information.precision[j],
            &information.info[j],
            &prepared[j],
            &mut lambdas[j],
            &mut etas[j],
        );
    }
    product
        .combine(&lambdas, &etas, &mut mu, &mut sigma)
        .unwrap();

    let (mut precision, mut info, mut kappa, mut magnitude) =
        (DMatrix::zeros(v, v), DVector::zeros(v), 0.0f64, 0.0f64);
    for ((m, s), (a, b)) in local.iter().zip(&frames) {
        let world_sigma = a * s * a.transpose();
        let world_mu = a * m + b;
        kappa = kappa.max(equilibrated_condition(&world_sigma));
        magnitude = magnitude.max(world_mu.norm());
        let p = world_sigma.cholesky().unwrap().inverse();
        info += &p * world_mu;
        precision += p;
    }
    let expected_sigma = precision.cholesky().unwrap().inverse();
    let expected_mu = &expected_sigma * info;
    let unit = v as f64 * EPS * kappa;
    let sigma_err = (&sigma - &expected_sigma).norm() / expected_sigma.norm() / unit;
    prop_assert!(sigma_err < 20.0, "Sigma off by {sigma_err:.2} n eps kappa");
    let mu_err = (&mu - &expected_mu).norm() / (magnitude + expected_mu.norm()) / unit;
    prop_assert!(mu_err < 20.0, "mu off by {mu_err:.2} n eps kappa");
    Ok(())
}

fn check_projection(case: &MatrixCase<f64>, distortion: Distortion) -> Result<(), TestCaseError> {
    // `n` is D here: the Gaussians are over `[t; y]`, V = D + 1.
    let (d, spread, scale) = (case.n, case.spread, case.scale);
    let mut rng = Rng::seed(case.seed);
    let v = d + 1;
    // Local data in units of 1 (the frame carries the scale); time spread 0.3 s.
    let mut sigma = random_spd(&mut rng, v, spread, 1.0);
    sigma.row_mut(0).scale_mut(0.3);
    sigma.column_mut(0).scale_mut(0.3);
    let mu = DVector::from_fn(v, |_, _| rng.normal());
    let a = frame_matrix(&mut rng, d, scale, distortion);
    prop_assert_eq!(a.determinant() < 0.0, distortion.reflect);
    let b = DVector::from_fn(d, |_, _| scale * rng.normal());
    let (fa, fb) = full(&a, &b, 1);
    let expected_mu = &fa * &mu + &fb;
    let expected_sigma = &fa * &sigma * fa.transpose();
    let unit = v as f64 * EPS;
    let frame = Frame {
        a: a.clone(),
        b: b.clone(),
    };
    let condition = |m: &DMatrix<f64>| {
        let sv = m.clone().singular_values();
        sv.max() / sv.min()
    };
    let kappa_world = condition(&sigma) * condition(&a).powi(2);

    // Product::project is a product of matrices: accurate to n eps of the magnitudes
    // (measured: within 0.3 n eps over 6000 draws; bound 5).
    let (full_frame, mut product) = (
        FullFrame {
            a: fa.clone(),
            b: fb.clone(),
        },
        Product::new(v),
    );
    let (mut projected_mu, mut projected_sigma) = (DVector::zeros(v), DMatrix::zeros(v, v));
    product.project(
        &full_frame,
        &mu,
        &sigma,
        &mut projected_mu,
        &mut projected_sigma,
    );
    let mu_err = (&projected_mu - &expected_mu).norm() / (fa.norm() * mu.norm() + fb.norm()) / unit;
    prop_assert!(mu_err < 5.0, "projected mean off by {mu_err:.2} n eps");
    let sigma_err =
        (&projected_sigma - &expected_sigma).norm() / (fa.norm().powi(2) * sigma.norm()) / unit;
    prop_assert!(
        sigma_err < 5.0,
        "projected covariance off by {sigma_err:.2} n eps"
    );

    // The reproducer goes through the information form (precisions of the local Gaussians,
    // A^-T Z^-1 A^-1, one Cholesky): accurate to the world condition number
    // kappa(S) kappa(A)^2. Measured over 3000 draws: within 0.1 n eps kappa; bound 3.
    let unit_world = unit * kappa_world;
    for p in [1, 2] {
        let gmm = tp_gmm([(1.0, vec![mu.clone(); p], vec![sigma.clone(); p])]);
        let mut reproducer =
            Reproducer::new(&gmm, ReproducerOptions::constant(100.0, 20.0)).unwrap();
        for j in 0..p {
            reproducer.set_frame(j, &frame).unwrap();
        }
        let (world_mu, world_sigma) = reproducer.world_gaussians().unwrap();
        let (world_mu, world_sigma) = (world_mu[0].clone(), world_sigma[0].clone());
        let mu_err =
            (&world_mu - &expected_mu).norm() / (fa.norm() * mu.norm() + fb.norm()) / unit_world;
        prop_assert!(mu_err < 3.0, "P = {p}: mean off by {mu_err:.2} n eps kappa");
        // The same Gaussian from P frames multiplies to Sigma / P.
        let sigma_err = (&world_sigma * p as f64 - &expected_sigma).norm()
            / (fa.norm().powi(2) * sigma.norm())
            / unit_world;
        prop_assert!(
            sigma_err < 3.0,
            "P = {p}: covariance off by {sigma_err:.2} n eps kappa"
        );

        // GMR at u: the attractor is A m + b, m the local conditional mean of y given u.
        let u = mu[0] + 0.3 * rng.normal();
        let s_uu = sigma[(0, 0)];
        let local_mean = mu.rows(1, d) + sigma.view((1, 0), (d, 1)) * ((u - mu[0]) / s_uu);
        let expected_attractor = &a * &local_mean + &b;
        let x = vec![0.0; d];
        let command = reproducer.tick(&[u], &x, &x).unwrap();
        let attractor_err = (&command.attractor - &expected_attractor).norm()
            / (a.norm() * local_mean.norm() + b.norm())
            / unit_world;
        prop_assert!(
            attractor_err < 3.0,
            "P = {p}: attractor off by {attractor_err:.2} n eps kappa"
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The relevance of each frame (Fig. 5, docs/method.md, item 8) from frames of different scales,
    /// anisotropies and handedness: per frame j alone, `C_j = sum_i h_ij S_ij` from its
    /// world-projected Gaussians, `r_j = |C_j^-1| / sum_k |C_k^-1|`, computed here with nalgebra.
    /// A frame stretched by s has `|C_j|` larger by `s^(2D)`, so the scales must enter with the
    /// right sign.
    #[test]
    fn frame_relevance_is_the_normalised_precision_of_each_frames_regression(
        d in 2usize..=3,
        k in 1usize..=3,
        p in 2usize..=3,
        anisotropy in 0.0f64..1.0,
        seed in any::<u64>(),
    ) {
        check_relevance(d, k, p, anisotropy, seed)?;
    }
}

fn check_relevance(
    d: usize,
    k: usize,
    p: usize,
    anisotropy: f64,
    seed: u64,
) -> Result<(), TestCaseError> {
    let mut rng = Rng::seed(seed);
    let v = d + 1;
    let gmm = tp_gmm((0..k).map(|i| {
        let mu = (0..p)
            .map(|_| DVector::from_fn(v, |_, _| rng.normal()))
            .collect();
        let sigma = (0..p).map(|_| random_spd(&mut rng, v, 2.0, 0.1)).collect();
        (1.0 + i as f64, mu, sigma)
    }));
    let frames: Vec<Frame> = (0..p)
        .map(|j| {
            let scale = 10f64.powf(2.0 * rng.uniform() - 1.0);
            Frame {
                a: frame_matrix(
                    &mut rng,
                    d,
                    scale,
                    Distortion {
                        anisotropy,
                        reflect: j == 1,
                    },
                ),
                b: DVector::from_fn(d, |_, _| rng.normal()),
            }
        })
        .collect();
    let mut reproducer = Reproducer::new(&gmm, ReproducerOptions::constant(100.0, 20.0)).unwrap();
    for (j, f) in frames.iter().enumerate() {
        reproducer.set_frame(j, f).unwrap();
    }
    let u = gmm.mu[rng.below(k)][0][0] + 0.2 * rng.normal();
    let x = vec![0.0; d];
    let relevance = reproducer.tick(&[u], &x, &x).unwrap().relevance.clone();

    let log_precision: Vec<f64> = frames
        .iter()
        .enumerate()
        .map(|(j, f)| {
            let (fa, fb) = full(&f.a, &f.b, 1);
            let mut log_h = vec![];
            let mut conditional = vec![];
            for i in 0..k {
                let mu = &fa * &gmm.mu[i][j] + &fb;
                let sigma = &fa * &gmm.sigma[i][j] * fa.transpose();
                let s_uu = sigma[(0, 0)];
                log_h.push(gmm.priors[i].ln() - 0.5 * ((u - mu[0]).powi(2) / s_uu + s_uu.ln()));
                let s_yu = sigma.view((1, 0), (d, 1)).into_owned();
                conditional.push(sigma.view((1, 1), (d, d)) - &s_yu * s_yu.transpose() / s_uu);
            }
            let max = log_h.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = log_h.iter().map(|l| (l - max).exp()).sum();
            let mut c = DMatrix::zeros(d, d);
            for (l, s) in log_h.iter().zip(&conditional) {
                c += s * ((l - max).exp() / z);
            }
            -c.determinant().ln()
        })
        .collect();
    let max = log_precision
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let z: f64 = log_precision.iter().map(|l| (l - max).exp()).sum();
    for j in 0..p {
        let expected = (log_precision[j] - max).exp() / z;
        prop_assert!(
            (relevance[j] - expected).abs() < 1e-9,
            "frame {j}: relevance {} where docs/method.md gives {expected}",
            relevance[j]
        );
    }
    Ok(())
}

/// The skill every equivariance case transforms: 5 short 3-D reaching demos with the
/// distractor, 4 components, and its reproduction in a fixed new situation.
struct Baseline {
    demos: DemosFile,
    model: TrainedModel,
    situation: ReachSituation,
    repro: ReproFile,
}

const EQUIVARIANCE_STEPS: usize = 110;

fn baseline() -> &'static Baseline {
    static BASELINE: OnceLock<Baseline> = OnceLock::new();
    BASELINE.get_or_init(|| {
        let task = ReachTask {
            dim: 3,
            demos: 5,
            samples: 100,
            dt: 0.02,
            distractor: true,
            seed: 4,
        };
        let demos = reach_demos(&task);
        let model = train(&demos, &TrainingSettings::with_components(4), |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        let situation = random_situation(3, true, &mut Rng::seed(99));
        let repro = reproduce_in(&model, &situation.frames(), &situation.start.b);
        Baseline {
            demos,
            model,
            situation,
            repro,
        }
    })
}

fn reproduce_in(model: &TrainedModel, frames: &[Frame], x0: &DVector<f64>) -> ReproFile {
    let mut settings = ReproduceSettings::for_model(model);
    settings.steps = EQUIVARIANCE_STEPS;
    let situation = Situation::fixed(frames.iter().cloned());
    reproduce(model, &situation, x0.as_slice(), &settings).unwrap()
}

/// `world -> M world + c` applied to a demos file: positions, their derivatives (by M alone),
/// and every frame (`A -> M A`, `b -> M b + c`).
fn transform_demos(file: &DemosFile, m: &DMatrix<f64>, c: &DVector<f64>) -> DemosFile {
    let point = |r: &Vec<f64>| {
        (m * DVector::from_column_slice(r) + c)
            .iter()
            .copied()
            .collect()
    };
    let direction = |r: &Vec<f64>| {
        (m * DVector::from_column_slice(r))
            .iter()
            .copied()
            .collect()
    };
    let mut out = file.clone();
    for demo in &mut out.demos {
        demo.x = demo.x.iter().map(point).collect();
        demo.dx = demo
            .dx
            .as_ref()
            .map(|rows| rows.iter().map(direction).collect());
        demo.ddx = demo
            .ddx
            .as_ref()
            .map(|rows| rows.iter().map(direction).collect());
        demo.frames = demo
            .frames
            .iter()
            .map(|spec| match spec {
                FrameSpec {
                    a: FrameMatrix::Constant(a),
                    b: FrameOffset::Constant(b),
                } => {
                    let frame = Frame::from_rows(a, b, m.nrows()).unwrap();
                    frame_spec(&transform_frame(&frame, m, c))
                }
                other => panic!("the synthetic demos have constant frames, got {other:?}"),
            })
            .collect();
    }
    out
}

fn transform_frame(frame: &Frame, m: &DMatrix<f64>, c: &DVector<f64>) -> Frame {
    Frame {
        a: m * &frame.a,
        b: m * &frame.b + c,
    }
}

fn rows_to_vectors(rows: &[Vec<f64>]) -> Vec<DVector<f64>> {
    rows.iter().map(|r| DVector::from_column_slice(r)).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Train -> reproduce commutes with a common affine map of the world `M x + c` (M: scale
    /// 1e-6..1e6, anisotropy up to 10x, reflections): every frame seen from the transformed
    /// world gives the same local data, hence the same TP-GMM, and the reproduced attractor,
    /// its covariance and the path are the baseline's mapped by `M`, `c`; the relevance is
    /// unchanged. Measured over 6000 maps: local models within 7e-13 (relative), attractor
    /// 2.3e-10 and path 4.4e-11 of their magnitude, covariance 2.5e-8 (the GMR regulariser's
    /// rounding at the 1e-6 scale), relevance 5e-13; the bounds leave 20x or more.
    #[test]
    fn train_then_reproduce_is_equivariant_under_a_common_affine_map(
        scale in length_scale(),
        distortion in distortion(),
        seed in any::<u64>(),
    ) {
        check_equivariance(scale, distortion, seed)?;
    }
}

fn check_equivariance(scale: f64, distortion: Distortion, seed: u64) -> Result<(), TestCaseError> {
    let base = baseline();
    let mut rng = Rng::seed(seed);
    let m = frame_matrix(&mut rng, 3, scale, distortion);
    let c = DVector::from_fn(3, |_, _| scale * (2.0 * rng.uniform() - 1.0));
    let model = train(
        &transform_demos(&base.demos, &m, &c),
        &TrainingSettings::with_components(4),
        |_| ControlFlow::Continue(()),
    )
    .unwrap();
    prop_assert_eq!(model.info.iterations, base.model.info.iterations);
    let mut gmm_err = 0.0f64;
    for i in 0..4 {
        gmm_err = gmm_err.max((model.gmm.priors[i] - base.model.gmm.priors[i]).abs());
        for j in 0..3 {
            let (mu, mu0) = (&model.gmm.mu[i][j], &base.model.gmm.mu[i][j]);
            let (s, s0) = (&model.gmm.sigma[i][j], &base.model.gmm.sigma[i][j]);
            gmm_err = gmm_err
                .max((mu - mu0).amax() / mu0.amax())
                .max((s - s0).amax() / s0.amax());
        }
    }
    prop_assert!(gmm_err < 1e-10, "the local models differ by {gmm_err:.2e}");

    let frames: Vec<Frame> = base
        .situation
        .frames()
        .iter()
        .map(|f| transform_frame(f, &m, &c))
        .collect();
    let x0 = &m * &base.situation.start.b + &c;
    let repro = reproduce_in(&model, &frames, &x0);

    let m_norm = m.norm();
    let attractor0 = rows_to_vectors(&base.repro.attractor);
    let reach = attractor0.iter().map(|y| y.norm()).fold(0.0, f64::max);
    let denominator = m_norm * reach + c.norm();
    let (mut att_err, mut x_err, mut cov_err, mut rel_err) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (n, ((y, y0), (x, x0))) in rows_to_vectors(&repro.attractor)
        .iter()
        .zip(&attractor0)
        .zip(
            rows_to_vectors(&repro.x)
                .iter()
                .zip(rows_to_vectors(&base.repro.x)),
        )
        .enumerate()
    {
        att_err = att_err.max((y - (&m * y0 + &c)).norm() / denominator);
        x_err = x_err.max((x - (&m * x0 + &c)).norm() / denominator);
        // The GMR regulariser (+ GMR_REG I) is not part of the skill: take it off both.
        let cov = DMatrix::from_fn(3, 3, |r, k| repro.attractor_cov[n][r][k])
            - DMatrix::identity(3, 3) * GMR_REG;
        let cov0 = DMatrix::from_fn(3, 3, |r, k| base.repro.attractor_cov[n][r][k])
            - DMatrix::identity(3, 3) * GMR_REG;
        let expected = &m * &cov0 * m.transpose();
        cov_err = cov_err.max((&cov - &expected).norm() / (m_norm * m_norm * cov0.norm()));
        for (r, r0) in repro.relevance[n].iter().zip(&base.repro.relevance[n]) {
            rel_err = rel_err.max((r - r0).abs());
        }
    }
    prop_assert!(
        att_err < 1e-8,
        "attractor off by {att_err:.2e} of its magnitude"
    );
    prop_assert!(x_err < 1e-9, "path off by {x_err:.2e} of its magnitude");
    prop_assert!(cov_err < 1e-6, "attractor covariance off by {cov_err:.2e}");
    prop_assert!(rel_err < 1e-10, "relevance changed by {rel_err:.2e}");
    Ok(())
}
