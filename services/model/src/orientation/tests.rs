//! The product and GMR on the manifold against what they must reduce to.

use nalgebra::{DMatrix, DVector};
use skillspring_proto::quat;

use super::*;
use crate::gmm::TpGmm;
use crate::gmr::Gmr;

/// A symmetric positive definite V x V matrix with correlations, from a seed.
fn spd(v: usize, seed: u64) -> DMatrix<f64> {
    let mut rng = crate::rng::Rng::seed(seed);
    let l = DMatrix::from_fn(v, v, |r, c| if c <= r { rng.uniform() - 0.5 } else { 0.0 });
    &l * l.transpose() * 0.1 + DMatrix::identity(v, v) * 0.01
}

fn rotation_about(axis: [f64; 3], angle: f64) -> OrientedFrame {
    let n = norm3(axis);
    let q = quat::exp(axis.map(|a| a / n * angle / 2.0));
    let m = quat::rotation_matrix(q);
    OrientedFrame {
        a: DMatrix::from_row_slice(3, 3, &m),
        b: DVector::from_column_slice(&[0.3, -0.2, 0.5]),
        q,
    }
}

/// One component in two frames, over `[t; y (3); orientation]`.
fn two_frame_component(seed: u64) -> TpGmm {
    let mu = |s: f64| DVector::from_column_slice(&[0.5, 0.1 * s, -0.2, 0.3 * s]);
    TpGmm {
        priors: vec![1.0],
        mu: vec![vec![mu(1.0), mu(-1.0)]],
        sigma: vec![vec![spd(7, seed), spd(7, seed + 1)]],
        input_dim: 1,
        mu_q: Some(vec![vec![
            quat::exp([0.2, -0.1, 0.3]),
            quat::exp([-0.3, 0.2, 0.1]),
        ]]),
    }
}

#[test]
fn frames_quaternions_refuse_scaling_and_reflection() {
    let f = rotation_about([1.0, 2.0, -0.5], 0.7);
    let q = frame_quaternion(&f.a).unwrap();
    assert!((q.iter().zip(&f.q).map(|(a, b)| a * b).sum::<f64>().abs() - 1.0).abs() < 1e-12);
    assert!(matches!(
        frame_quaternion(&(&f.a * 1.1)),
        Err(NotARotation::NotOrthogonal { .. })
    ));
    let mut reflect = f.a.clone();
    reflect.row_mut(0).neg_mut();
    assert!(matches!(
        frame_quaternion(&reflect),
        Err(NotARotation::Reflection { .. })
    ));
}

/// Two frames that map their Gaussians onto the same world Gaussian: the product is that
/// Gaussian with half its covariance, whatever the iteration's start.
#[test]
fn the_product_of_a_gaussian_with_itself_halves_its_covariance() {
    let f = rotation_about([0.0, 0.0, 1.0], 0.4);
    let mut gmm = two_frame_component(3);
    gmm.mu[0][1] = gmm.mu[0][0].clone();
    gmm.sigma[0][1] = gmm.sigma[0][0].clone();
    let q0 = gmm.mu_q.as_ref().unwrap()[0][0];
    gmm.mu_q.as_mut().unwrap()[0][1] = q0;
    let mut product = Product::new(1, 3, 2);
    let mut out = ManifoldGaussian::zeros(4);
    let frames = [f.clone(), f.clone()];
    let r = product
        .run(
            &gmm,
            0,
            &frames,
            &Recipe::DEFAULT.reproduction(),
            false,
            &mut out,
        )
        .unwrap();
    let (q, sigma) = (out.q, out.sigma);
    assert!(r.residual < 1e-12, "{r:?}");
    let world_q = quat::mul(f.q, q0);
    assert!(quat::log(quat::mul(quat::conjugate(world_q), q))
        .iter()
        .all(|v| v.abs() < 1e-14));
    let mut t = DMatrix::identity(7, 7);
    t.view_mut((1, 1), (3, 3)).copy_from(&f.a);
    let half = &t * &gmm.sigma[0][0] * t.transpose() * 0.5;
    assert!((sigma - half).amax() < 1e-12);
}

/// Rotating and translating every frame rotates and translates the product: its position by
/// the motion, its orientation by the rotation, its covariance by `blkdiag(1, R, 1)`.
#[test]
fn the_product_moves_with_its_frames() {
    let gmm = two_frame_component(11);
    let frames = [
        rotation_about([1.0, 0.0, 0.0], 0.3),
        rotation_about([0.2, 1.0, 0.4], -0.8),
    ];
    let motion = rotation_about([0.5, -1.0, 0.3], 1.1);
    let moved: Vec<OrientedFrame> = frames
        .iter()
        .map(|f| OrientedFrame {
            a: &motion.a * &f.a,
            b: &motion.a * &f.b + &motion.b,
            q: quat::mul(motion.q, f.q),
        })
        .collect();
    // Frames 0.8 rad apart: the iteration converges linearly (by about 15x a step here).
    let recipe = Recipe {
        steps: 20,
        ..Recipe::DEFAULT.reproduction()
    };
    let mut product = Product::new(1, 3, 2);
    let run = |product: &mut Product, frames: &[OrientedFrame]| {
        let mut out = ManifoldGaussian::zeros(4);
        let r = product
            .run(&gmm, 0, frames, &recipe, false, &mut out)
            .unwrap();
        assert!(r.residual < 1e-12, "{r:?}");
        (out.mean, out.q, out.sigma)
    };
    let (mean, q, sigma) = run(&mut product, &frames);
    let (mean2, q2, sigma2) = run(&mut product, &moved);
    let y = &motion.a * mean.rows(1, 3) + &motion.b;
    assert!((mean2.rows(1, 3) - y).amax() < 1e-12 && (mean2[0] - mean[0]).abs() < 1e-12);
    let turned = quat::mul(motion.q, q);
    assert!(quat::logmap(q2, turned).iter().all(|v| v.abs() < 1e-12));
    let mut t = DMatrix::identity(7, 7);
    t.view_mut((1, 1), (3, 3)).copy_from(&motion.a);
    assert!((sigma2 - &t * sigma * t.transpose()).amax() < 1e-12);
}

/// Where the orientation is independent of the input and the position, GMR's position part
/// is the Euclidean GMR's, and its orientation the components' weighted Karcher mean, which
/// for one active component is that component's mean.
#[test]
fn gmr_reduces_to_the_euclidean_gmr_on_the_position() {
    let k = 3;
    let mut gmr = ManifoldGmr::new(k, 1, 3);
    let mut euclid = Gmr::with_leading_input(k, 1, 4);
    let (mut means, mut sigmas, mut priors) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..k {
        let mut s = spd(7, 20 + i as u64);
        for r in 0..4 {
            for c in 4..7 {
                s[(r, c)] = 0.0;
                s[(c, r)] = 0.0;
            }
        }
        let mean = DVector::from_column_slice(&[i as f64 * 0.4, 0.1 * i as f64, 0.2, -0.1]);
        let gaussian = ManifoldGaussian {
            mean: mean.clone(),
            q: quat::exp([0.1 * i as f64, 0.0, 0.2]),
            sigma: s.clone(),
        };
        gmr.set_component(i, 1.0 / k as f64, &gaussian).unwrap();
        means.push(mean);
        sigmas.push(s.view((0, 0), (4, 4)).into_owned());
        priors.push(1.0 / k as f64);
    }
    euclid.set_components(&priors, &means, &sigmas).unwrap();
    let recipe = Recipe::DEFAULT.reproduction();
    let mut y = DVector::zeros(3);
    let mut cov = DMatrix::zeros(3, 3);
    for n in 0..20 {
        let u = [n as f64 * 0.05];
        let r = gmr.predict(&u, &recipe, 1e-8);
        assert!(r.residual < 1e-12, "{r:?}");
        euclid.predict(&u, Default::default(), 1e-8, &mut y, &mut cov);
        assert!((gmr.attractor() - &y).amax() < 1e-12);
        assert!((gmr.covariance().view((0, 0), (3, 3)) - &cov).amax() < 1e-12);
    }
}
