use super::*;

/// A 2-frame, 2-component model on `[t; y]` (D = 2): frame 0 is tight along its local
/// axis 0 only, frame 1 equally loose on both; `y` correlates with `t` in both.
fn two_frame_model() -> TpGmm {
    let gaussian = |mean: [f64; 3], var: [f64; 3], cov_ty: [f64; 2]| {
        let mut s = DMatrix::from_diagonal(&DVector::from_column_slice(&var));
        s[(0, 1)] = cov_ty[0];
        s[(1, 0)] = cov_ty[0];
        s[(0, 2)] = cov_ty[1];
        s[(2, 0)] = cov_ty[1];
        (DVector::from_column_slice(&mean), s)
    };
    let components = [
        [
            gaussian([0.25, 0.1, -0.2], [0.02, 1e-4, 0.05], [0.001, -0.002]),
            gaussian([0.25, 0.4, 0.3], [0.02, 0.01, 0.012], [0.003, 0.0]),
        ],
        [
            gaussian([0.75, -0.3, 0.0], [0.02, 4e-4, 0.08], [-0.0005, 0.004]),
            gaussian([0.75, 0.0, -0.1], [0.02, 0.015, 0.01], [0.0, -0.002]),
        ],
    ];
    TpGmm {
        mu_q: None,
        priors: vec![0.45, 0.55],
        mu: components
            .iter()
            .map(|c| c.iter().map(|g| g.0.clone()).collect())
            .collect(),
        sigma: components
            .iter()
            .map(|c| c.iter().map(|g| g.1.clone()).collect())
            .collect(),
        input_dim: 1,
    }
}

/// docs/method.md, items 8 and 8b written out with dense algebra on the world-projected
/// Gaussians: `(r_j, r_jd)`.
fn brute_force_relevance(gmm: &TpGmm, frames: &[Frame], t: f64) -> (Vec<f64>, DMatrix<f64>) {
    let (p, d) = (frames.len(), 2);
    let mut det_precision = vec![0.0; p];
    let mut axis_precision = DMatrix::zeros(p, d);
    for (j, f) in frames.iter().enumerate() {
        let mut a = DMatrix::identity(3, 3);
        a.view_mut((1, 1), (2, 2)).copy_from(&f.a);
        let b = DVector::from_column_slice(&[0.0, f.b[0], f.b[1]]);
        let (mut weights, mut conditionals) = (vec![], vec![]);
        for i in 0..gmm.components() {
            let mu = &a * &gmm.mu[i][j] + &b;
            let sigma = &a * &gmm.sigma[i][j] * a.transpose();
            let var_t = sigma[(0, 0)];
            let density =
                (-0.5 * (t - mu[0]).powi(2) / var_t).exp() / (std::f64::consts::TAU * var_t).sqrt();
            weights.push(gmm.priors[i] * density);
            let s_yt = sigma.view((1, 0), (2, 1)).into_owned();
            let s_yy = sigma.view((1, 1), (2, 2)).into_owned();
            conditionals.push(&s_yy - &s_yt * s_yt.transpose() / var_t);
        }
        let total: f64 = weights.iter().sum();
        let c = weights
            .iter()
            .zip(&conditionals)
            .fold(DMatrix::zeros(d, d), |acc, (h, s)| acc + s * (h / total));
        det_precision[j] = 1.0 / c.determinant();
        for axis in 0..d {
            axis_precision[(j, axis)] = 1.0 / c[(axis, axis)];
        }
    }
    let total: f64 = det_precision.iter().sum();
    let relevance = det_precision.iter().map(|v| v / total).collect();
    for mut column in axis_precision.column_iter_mut() {
        let total: f64 = column.iter().sum();
        column /= total;
    }
    (relevance, axis_precision)
}

#[test]
fn without_the_relevance_the_command_is_the_same_and_the_last_relevance_stays() {
    let gmm = two_frame_model();
    let options = ReproducerOptions::constant(100.0, 20.0);
    let (mut on, mut off) = (
        Reproducer::new(&gmm, options).unwrap(),
        Reproducer::new(&gmm, options).unwrap(),
    );
    let frame = Frame {
        a: DMatrix::from_row_slice(2, 2, &[0.0, -1.0, 1.0, 0.0]),
        b: DVector::from_column_slice(&[0.3, -0.2]),
    };
    for r in [&mut on, &mut off] {
        r.set_frame(0, &frame).unwrap();
    }
    let first = off.tick(&[0.1], &[0.0, 0.0], &[0.0, 0.0]).unwrap().clone();
    off.set_relevance(false);
    for t in [0.25, 0.5, 0.9] {
        let (x, dx) = ([0.1, -0.05], [0.2, 0.0]);
        let with = on.tick(&[t], &x, &dx).unwrap().clone();
        let without = off.tick(&[t], &x, &dx).unwrap();
        assert_eq!(
            (
                &with.attractor,
                &with.attractor_cov,
                &with.kp,
                &with.kv,
                &with.ddx
            ),
            (
                &without.attractor,
                &without.attractor_cov,
                &without.kp,
                &without.kv,
                &without.ddx
            ),
            "t = {t}"
        );
        // Not recomputed: the relevance of the last tick that had it.
        assert_eq!(without.relevance, first.relevance);
        assert_eq!(without.relevance_axes, first.relevance_axes);
        assert_ne!(with.relevance, first.relevance, "t = {t}");
    }
}

#[test]
fn relevance_per_axis_matches_a_brute_force_computation() {
    let gmm = two_frame_model();
    let rotation = |angle: f64| {
        let (s, c) = f64::sin_cos(angle);
        DMatrix::from_row_slice(2, 2, &[c, -s, s, c])
    };
    let mut options = ReproducerOptions::constant(100.0, 20.0);
    options.gmr_reg = 0.0; // the brute force has no regulariser
    let mut reproducer = Reproducer::new(&gmm, options).unwrap();
    // Frame 0 aligned with the world, so its tight local axis is world axis 0; then turned
    // by 90 degrees, so that it becomes world axis 1.
    for (angle0, tight_axis) in [(0.0, 0), (std::f64::consts::FRAC_PI_2, 1)] {
        let frames = [
            Frame {
                a: rotation(angle0),
                b: DVector::from_column_slice(&[0.3, -0.2]),
            },
            Frame {
                a: rotation(0.7) * 1.3,
                b: DVector::from_column_slice(&[-0.5, 0.1]),
            },
        ];
        for (j, f) in frames.iter().enumerate() {
            reproducer.set_frame(j, f).unwrap();
        }
        for t in [0.0, 0.25, 0.5, 0.6, 1.0] {
            let c = reproducer.tick(&[t], &[0.0, 0.0], &[0.0, 0.0]).unwrap();
            let (relevance, axes) = brute_force_relevance(&gmm, &frames, t);
            println!(
                "frame 0 at {angle0:.2} rad, t = {t}: r = {:.4?}, axis 0: {:.4?}, axis 1: {:.4?}",
                c.relevance.as_slice(),
                c.relevance_axes.column(0).as_slice(),
                c.relevance_axes.column(1).as_slice()
            );
            for j in 0..2 {
                assert!((c.relevance[j] - relevance[j]).abs() < 1e-9, "r_{j} at {t}");
                for axis in 0..2 {
                    let (got, want) = (c.relevance_axes[(j, axis)], axes[(j, axis)]);
                    assert!(
                        (got - want).abs() < 1e-9,
                        "r_{j}{axis} at t = {t}: {got} vs {want}"
                    );
                }
            }
            for axis in 0..2 {
                let sum: f64 = c.relevance_axes.column(axis).sum();
                assert!((sum - 1.0).abs() < 1e-12, "axis {axis} sums to {sum}");
            }
            // The tight axis belongs to frame 0, the other one to frame 1.
            assert!(c.relevance_axes[(0, tight_axis)] > 0.9, "t = {t}");
            assert!(c.relevance_axes[(1, 1 - tight_axis)] > 0.5, "t = {t}");
        }
    }
}
