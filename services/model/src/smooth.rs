//! Smoothing of noisy demonstrations: a local polynomial fit (Savitzky-Golay, generalised to
//! the demo's own sample times so that non-uniform `t` works) that gives positions, velocities
//! and accelerations from one fit, for eq. (1)'s attractor `y = x + dx kv/kp + ddx/kp`.
//!
//! Why: pbdlib's forward differences (`demos::forward_differences`) amplify position noise by
//! `1/dt` per derivative; 2 mm of sensor noise at 100 Hz becomes ~50 m/s^2 of acceleration
//! noise, i.e. ~0.5 m of attractor noise at kp = 100, which swamps the motion. A least-squares
//! fit over a window of S seconds averages that noise away.
//!
//! Order 2: the lowest with a second derivative. On a centred window the odd term drops out of
//! the fitted value and second derivative, so they are as accurate as a cubic's (error O(S^4)
//! times the fourth derivative), and near the ends, where the window is one-sided, a cubic's
//! extrapolated derivatives would be several times noisier.

use nalgebra::{DMatrix, DVector};

/// The polynomial order of the local fit.
pub const ORDER: usize = 2;
/// The fewest samples a window holds: one more than the fit's coefficients, so that the fit
/// is a least-squares average and not an interpolation of the noise.
pub const MIN_WINDOW_SAMPLES: usize = ORDER + 2;

/// Why a demonstration cannot be smoothed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SmoothError {
    #[error("the smoothing window must be a positive finite number of seconds, got {0}")]
    BadWindow(f64),
    #[error(
        "{samples} samples are too few to smooth: a local fit of order {ORDER} needs at least \
         {MIN_WINDOW_SAMPLES} (train this demo without smoothing, or give dx and ddx)"
    )]
    TooFewSamples { samples: usize },
    #[error("the local fit at sample {sample} is singular: its time stamps must differ")]
    Singular { sample: usize },
}

/// Smoothed positions and their first two derivatives, one fit per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Smoothed {
    pub x: Vec<DVector<f64>>,
    pub dx: Vec<DVector<f64>>,
    pub ddx: Vec<DVector<f64>>,
}

/// The samples `lo..hi` of the window of `window` seconds centred on sample `n`, shifted (not
/// shrunk) at the ends of the demo so that it keeps its length and stays inside, and widened
/// to the nearest [`MIN_WINDOW_SAMPLES`] samples when it holds fewer (a window shorter than a
/// few sampling periods falls back to the smallest fit that still averages).
fn window_around(t: &[f64], n: usize, window: f64) -> (usize, usize) {
    let len = t.len();
    let (first, last) = (t[0], t[len - 1]);
    // A sample on the window's edge belongs to it despite rounding (t = n * dt is inexact).
    let eps = 1e-9 * (last - first);
    let mut from = t[n] - window / 2.0 - eps;
    let mut to = t[n] + window / 2.0 + eps;
    if from < first {
        to += first - from;
        from = first;
    }
    if to > last {
        from -= to - last;
        to = last;
    }
    // `t` increases (checked with the demo): the window is a contiguous range.
    let lo = t.partition_point(|&s| s < from);
    let mut hi = t.partition_point(|&s| s <= to).max(n + 1);
    let mut lo = lo.min(n);
    while hi - lo < MIN_WINDOW_SAMPLES {
        // Take the nearer neighbour on either side; the demo holds enough samples (checked).
        let left = (lo > 0).then(|| t[n] - t[lo - 1]);
        let right = (hi < len).then(|| t[hi] - t[n]);
        match (left, right) {
            (Some(l), Some(r)) if l <= r => lo -= 1,
            (Some(_), None) => lo -= 1,
            _ => hi += 1,
        }
    }
    (lo, hi)
}

/// Local polynomial fit of order [`ORDER`] to `v` over a window of `window` seconds around
/// each sample (see [`window_around`] for the ends), evaluated at that sample: the smoothed
/// value and its first and second derivatives with respect to `t`.
///
/// Time is centred on the sample and scaled by the window's largest offset, so the small
/// least-squares problem has its abscissae in [-1, 1]; it is solved by QR of that Vandermonde
/// matrix, never by normal equations. `t` must increase (as `demos::check_demos` ensures).
pub fn local_polynomial(
    t: &[f64],
    v: &[DVector<f64>],
    window: f64,
) -> Result<Smoothed, SmoothError> {
    if !(window > 0.0 && window.is_finite()) {
        return Err(SmoothError::BadWindow(window));
    }
    let len = v.len();
    if len < MIN_WINDOW_SAMPLES {
        return Err(SmoothError::TooFewSamples { samples: len });
    }
    let dim = v[0].len();
    let mut out = Smoothed {
        x: Vec::with_capacity(len),
        dx: Vec::with_capacity(len),
        ddx: Vec::with_capacity(len),
    };
    for n in 0..len {
        let (lo, hi) = window_around(t, n, window);
        let scale = (lo..hi).map(|i| (t[i] - t[n]).abs()).fold(0.0, f64::max);
        if scale <= 0.0 {
            return Err(SmoothError::Singular { sample: n });
        }
        let rows = hi - lo;
        let vander = DMatrix::from_fn(rows, ORDER + 1, |r, c| {
            ((t[lo + r] - t[n]) / scale).powi(c as i32)
        });
        let values = DMatrix::from_fn(rows, dim, |r, d| v[lo + r][d]);
        let qr = vander.qr();
        let rhs = qr.q().transpose() * values;
        let coef = qr
            .r()
            .solve_upper_triangular(&rhs)
            .ok_or(SmoothError::Singular { sample: n })?;
        // p(tau) = c0 + c1 tau + c2 tau^2 with tau = (t - t_n) / scale, at tau = 0.
        out.x.push(coef.row(0).transpose());
        out.dx.push(coef.row(1).transpose() / scale);
        out.ddx
            .push(coef.row(2).transpose() * (2.0 / (scale * scale)));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demos::forward_differences;
    use crate::rng::Rng;

    fn rms(errors: impl Iterator<Item = f64>) -> f64 {
        let (sum, n) = errors.fold((0.0, 0usize), |(s, n), e| (s + e * e, n + 1));
        (sum / n as f64).sqrt()
    }

    #[test]
    fn a_quadratic_is_reproduced_exactly_on_non_uniform_times_including_the_ends() {
        // Uneven steps between 4 and 16 ms, 2-D: x = [1 + 2t - 3t^2, -0.5 + t^2].
        let mut rng = Rng::seed(7);
        let mut t = vec![0.01];
        for _ in 1..120 {
            t.push(t[t.len() - 1] + 0.004 + 0.012 * rng.uniform());
        }
        let f = |t: f64| DVector::from_vec(vec![1.0 + 2.0 * t - 3.0 * t * t, -0.5 + t * t]);
        let df = |t: f64| DVector::from_vec(vec![2.0 - 6.0 * t, 2.0 * t]);
        let ddf = DVector::from_vec(vec![-6.0, 2.0]);
        let v: Vec<_> = t.iter().map(|&t| f(t)).collect();
        for window in [0.001, 0.05, 0.15, 10.0] {
            let s = local_polynomial(&t, &v, window).unwrap();
            for (n, &tn) in t.iter().enumerate() {
                let at = format!("window {window}, sample {n}");
                assert!((&s.x[n] - f(tn)).amax() < 1e-12, "{at}: x");
                assert!((&s.dx[n] - df(tn)).amax() < 1e-9, "{at}: dx");
                assert!((&s.ddx[n] - &ddf).amax() < 1e-7, "{at}: ddx {}", s.ddx[n]);
            }
        }
    }

    #[test]
    fn two_mm_of_noise_at_100_hz_leaves_far_less_acceleration_error_than_forward_differences() {
        // x = 0.3 sin(2 pi 0.5 t) over 2 s at 100 Hz, 2 mm of white noise: the setting.
        let (dt, samples, sigma) = (0.01, 200, 0.002);
        let w = std::f64::consts::PI;
        let mut rng = Rng::seed(11);
        let t: Vec<f64> = (1..=samples).map(|n| n as f64 * dt).collect();
        let x: Vec<_> = t
            .iter()
            .map(|&t| DVector::from_element(1, 0.3 * (w * t).sin() + sigma * rng.normal()))
            .collect();
        let ddx_true = |t: f64| -0.3 * w * w * (w * t).sin();
        let dx_fd = forward_differences(&t, &x);
        let ddx_fd = forward_differences(&t, &dx_fd);
        let smoothed = local_polynomial(&t, &x, 0.15).unwrap();
        // The last two forward-difference samples are pbdlib's zero convention, not noise.
        let inner = 0..samples - 2;
        let fd = rms(inner.clone().map(|n| ddx_fd[n][0] - ddx_true(t[n])));
        let sg = rms(inner.map(|n| smoothed.ddx[n][0] - ddx_true(t[n])));
        let sg_all = rms((0..samples).map(|n| smoothed.ddx[n][0] - ddx_true(t[n])));
        println!(
            "ddx RMS error: forward differences {fd:.2} m/s^2, smoothed (S = 0.15 s) {sg:.3} m/s^2 \
             ({sg_all:.3} with the ends), {:.0} times less",
            fd / sg
        );
        // Measured: 49.9 m/s^2 against 0.489 (0.494 with the shifted windows at the ends).
        assert!(fd / sg > 40.0, "only {:.1} times less", fd / sg);
        assert!(sg_all < 1.5, "{sg_all}");
    }

    #[test]
    fn bad_windows_and_too_short_demos_are_refused() {
        let t = [0.1, 0.2, 0.3];
        let v: Vec<_> = t.iter().map(|&t| DVector::from_element(1, t)).collect();
        for bad in [0.0, -0.1, f64::NAN, f64::INFINITY] {
            let e = local_polynomial(&t, &v, bad).unwrap_err();
            assert!(matches!(e, SmoothError::BadWindow(_)), "{bad}: {e}");
        }
        let e = local_polynomial(&t, &v, 0.15).unwrap_err();
        assert_eq!(e, SmoothError::TooFewSamples { samples: 3 });
        assert!(e.to_string().contains("needs at least 4"), "{e}");
        // A window shorter than the sampling period falls back to the 4 nearest samples.
        let t: Vec<f64> = (1..=10).map(|n| n as f64 * 0.01).collect();
        assert_eq!(window_around(&t, 0, 1e-6), (0, 4));
        let (lo, hi) = window_around(&t, 5, 1e-6);
        assert!(hi - lo == 4 && lo < 5 && 5 < hi, "{lo}..{hi}");
        assert_eq!(window_around(&t, 9, 1e-6), (6, 10));
        // At the ends the window is shifted inside, keeping its length (7 samples here).
        assert_eq!(window_around(&t, 0, 0.06), (0, 7));
        assert_eq!(window_around(&t, 5, 0.06), (2, 9));
        assert_eq!(window_around(&t, 9, 0.06), (3, 10));
    }
}
