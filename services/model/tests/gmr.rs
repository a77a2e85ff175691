//! GMR (eq. 2) against closed forms: with one Gaussian it is the Gaussian conditional, for a
//! non-trivial split of the dimensions; with two, its activations and mixture moments are
//! computed here by hand.

use nalgebra::{DMatrix, DVector};
use skillspring_model::gmr::{CovarianceForm, Gmr};

/// A correlated 4-D Gaussian over `xi`.
fn gaussian(shift: f64) -> (DVector<f64>, DMatrix<f64>) {
    let mu = DVector::from_column_slice(&[0.3 + shift, -1.2, 0.7 - shift, 2.0 + 0.5 * shift]);
    let b = DMatrix::from_row_slice(
        4,
        4,
        &[
            0.9, 0.0, 0.0, 0.0, //
            0.4, 0.7, 0.0, 0.0, //
            -0.3, 0.2, 0.5, 0.0, //
            0.6, -0.1, 0.3, 0.8,
        ],
    ) * (1.0 + 0.3 * shift);
    (mu, &b * b.transpose())
}

fn pick_vector(v: &DVector<f64>, idx: &[usize]) -> DVector<f64> {
    DVector::from_iterator(idx.len(), idx.iter().map(|&i| v[i]))
}

fn pick_matrix(m: &DMatrix<f64>, rows: &[usize], cols: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), cols.len(), |r, c| m[(rows[r], cols[c])])
}

/// The Gaussian conditional `p(xi_O | xi_I = u)`, with nalgebra's general inverse.
fn conditional(
    mu: &DVector<f64>,
    sigma: &DMatrix<f64>,
    input: &[usize],
    output: &[usize],
    u: &DVector<f64>,
) -> (DVector<f64>, DMatrix<f64>) {
    let s_ii_inv = pick_matrix(sigma, input, input).try_inverse().unwrap();
    let s_oi = pick_matrix(sigma, output, input);
    let gain = &s_oi * &s_ii_inv;
    let mean = pick_vector(mu, output) + &gain * (u - pick_vector(mu, input));
    let cov = pick_matrix(sigma, output, output) - &gain * s_oi.transpose();
    (mean, cov)
}

/// `N(u | mu, sigma)` in linear space, from the determinant and inverse.
fn density(u: &DVector<f64>, mu: &DVector<f64>, sigma: &DMatrix<f64>) -> f64 {
    let d = u - mu;
    let q = (d.transpose() * sigma.clone().try_inverse().unwrap() * &d)[(0, 0)];
    (-0.5 * q).exp()
        / ((2.0 * std::f64::consts::PI).powi(u.len() as i32) * sigma.determinant()).sqrt()
}

const INPUT: [usize; 2] = [3, 0];
const OUTPUT: [usize; 2] = [1, 2];

/// GMR of `xi_OUTPUT` given `xi_INPUT` over the components `(priors, mu, sigma)`.
fn gmr_of(priors: &[f64], mu: &[DVector<f64>], sigma: &[DMatrix<f64>]) -> Gmr {
    let mut gmr = Gmr::new(priors.len(), &INPUT, &OUTPUT);
    gmr.set_components(priors, mu, sigma).unwrap();
    gmr
}

#[test]
fn one_component_gmr_is_the_gaussian_conditional_for_a_permuted_split() {
    let (mu, sigma) = gaussian(0.0);
    let mut gmr = gmr_of(
        &[1.0],
        std::slice::from_ref(&mu),
        std::slice::from_ref(&sigma),
    );
    let (mut mean, mut cov) = (DVector::zeros(2), DMatrix::zeros(2, 2));
    let mut worst = 0.0f64;
    for u in [[2.0, 0.3], [0.0, 0.0], [3.5, -1.0], [-4.0, 6.0]] {
        let u = DVector::from_column_slice(&u);
        let (expected_mean, expected_cov) = conditional(&mu, &sigma, &INPUT, &OUTPUT, &u);
        // With one component the mixture's covariance is the component's: both forms agree.
        for form in [CovarianceForm::MomentMatched, CovarianceForm::Paper] {
            gmr.predict(u.as_slice(), form, 0.0, &mut mean, &mut cov);
            assert_eq!(gmr.activations(), &[1.0]);
            let err = (&mean - &expected_mean)
                .amax()
                .max((&cov - &expected_cov).amax());
            assert!(err < 1e-12, "{form:?} at u = {u:?}: off by {err:e}");
            worst = worst.max(err);
        }
        // `reg` lands on the diagonal only.
        gmr.predict(
            u.as_slice(),
            CovarianceForm::MomentMatched,
            0.25,
            &mut mean,
            &mut cov,
        );
        let expected = &expected_cov + DMatrix::identity(2, 2) * 0.25;
        assert!((&cov - expected).amax() < 1e-12);
    }
    println!("worst difference from the closed form: {worst:.1e}");
    let s = &gmr.conditional_covariances()[0];
    let (_, expected_s) = conditional(&mu, &sigma, &INPUT, &OUTPUT, &DVector::zeros(2));
    assert!((s - expected_s).amax() < 1e-12);
    // The split matters: the same Gaussian conditioned in the other order is another answer.
    let (other, _) = conditional(
        &mu,
        &sigma,
        &[0, 3],
        &OUTPUT,
        &DVector::from_column_slice(&[2.0, 0.3]),
    );
    gmr.predict(
        &[2.0, 0.3],
        CovarianceForm::MomentMatched,
        0.0,
        &mut mean,
        &mut cov,
    );
    assert!((&mean - other).amax() > 0.1);
}

#[test]
fn two_component_gmr_activations_and_moments_match_a_hand_computation() {
    let priors = [0.35, 0.65];
    let (mu0, sigma0) = gaussian(0.0);
    let (mu1, sigma1) = gaussian(1.5);
    let mut gmr = gmr_of(
        &priors,
        &[mu0.clone(), mu1.clone()],
        &[sigma0.clone(), sigma1.clone()],
    );
    let (mut mean, mut cov) = (DVector::zeros(2), DMatrix::zeros(2, 2));
    let components = [(&mu0, &sigma0), (&mu1, &sigma1)];
    let mut seen_split = false;
    for u in [[2.0, 0.3], [2.6, 1.2], [3.0, 1.8], [1.0, -1.0]] {
        let u = DVector::from_column_slice(&u);
        let weights: Vec<f64> = components
            .iter()
            .zip(priors)
            .map(|((m, s), p)| {
                p * density(&u, &pick_vector(m, &INPUT), &pick_matrix(s, &INPUT, &INPUT))
            })
            .collect();
        let total: f64 = weights.iter().sum();
        let h: Vec<f64> = weights.iter().map(|w| w / total).collect();
        let conditionals: Vec<_> = components
            .iter()
            .map(|(m, s)| conditional(m, s, &INPUT, &OUTPUT, &u))
            .collect();
        let y = &conditionals[0].0 * h[0] + &conditionals[1].0 * h[1];
        let mut mixture = -&y * y.transpose();
        let mut paper = DMatrix::zeros(2, 2);
        for (hi, (m, s)) in h.iter().zip(&conditionals) {
            mixture += (s + m * m.transpose()) * *hi;
            paper += s * (hi * hi);
        }

        gmr.predict(
            u.as_slice(),
            CovarianceForm::MomentMatched,
            0.0,
            &mut mean,
            &mut cov,
        );
        let got_h = gmr.activations().to_vec();
        println!("u = {:?}: h = {got_h:.6?}, by hand {h:.6?}", u.as_slice());
        for i in 0..2 {
            assert!(
                (got_h[i] - h[i]).abs() < 1e-12,
                "h_{i}: {} vs {}",
                got_h[i],
                h[i]
            );
        }
        seen_split |= h[0].min(h[1]) > 0.1;
        assert!((&mean - &y).amax() < 1e-12);
        assert!((&cov - &mixture).amax() < 1e-12);
        gmr.predict(
            u.as_slice(),
            CovarianceForm::Paper,
            0.0,
            &mut mean,
            &mut cov,
        );
        assert!((&mean - &y).amax() < 1e-12);
        assert!((&cov - &paper).amax() < 1e-12);
    }
    assert!(seen_split, "no test point weighs both components");
}

#[test]
fn gmr_activations_stay_exact_where_both_densities_underflow() {
    // Two components with the same input covariance: along a line through the midpoint of their
    // input means, orthogonal to Sigma^-1 (mu_1 - mu_0), the log-densities differ by a constant,
    // so h_i is the prior however far out, where both densities are 0.0 in linear space.
    let priors = [0.35, 0.65];
    let (mu0, sigma) = gaussian(0.0);
    let mu1 = &mu0 + DVector::from_column_slice(&[-0.4, 1.0, -0.5, 0.5]);
    let mut gmr = gmr_of(
        &priors,
        &[mu0.clone(), mu1.clone()],
        &[sigma.clone(), sigma.clone()],
    );
    let s_ii = pick_matrix(&sigma, &INPUT, &INPUT);
    let (m0, m1) = (pick_vector(&mu0, &INPUT), pick_vector(&mu1, &INPUT));
    let w = s_ii.clone().try_inverse().unwrap() * (&m1 - &m0);
    let along = DVector::from_column_slice(&[w[1], -w[0]]).normalize();
    for distance in [1.0, 30.0, 80.0] {
        let u = (&m0 + &m1) * 0.5 + &along * distance;
        let linear = [density(&u, &m0, &s_ii), density(&u, &m1, &s_ii)];
        gmr.update_activations(u.as_slice());
        let h = gmr.activations();
        println!(
            "{distance} from the midpoint: densities {:.1e} and {:.1e}, h = {h:?}",
            linear[0], linear[1]
        );
        if distance > 50.0 {
            assert_eq!(linear, [0.0, 0.0]);
        }
        assert!(
            (h[0] - priors[0]).abs() < 1e-9 && (h[1] - priors[1]).abs() < 1e-9,
            "h = {h:?}"
        );
    }
}
