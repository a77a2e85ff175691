//! The virtual spring-damper (eq. 1) and its integration.

use nalgebra::{DMatrix, DVector};

/// Eq. (1): `ddx = K^P (y - x) - K^V dx`, written into `ddx`.
pub fn acceleration(
    kp: &DMatrix<f64>,
    kv: &DMatrix<f64>,
    y: &DVector<f64>,
    x: &[f64],
    dx: &[f64],
    ddx: &mut DVector<f64>,
) {
    let d = y.len();
    for r in 0..d {
        let mut a = 0.0;
        for c in 0..d {
            a += kp[(r, c)] * (y[c] - x[c]) - kv[(r, c)] * dx[c];
        }
        ddx[r] = a;
    }
}

/// One semi-implicit Euler step, pbdlib's `reproduction_DS`: `dx += ddx dt; x += dx dt`.
pub fn integrate(x: &mut [f64], dx: &mut [f64], ddx: &DVector<f64>, dt: f64) {
    for r in 0..x.len() {
        dx[r] += ddx[r] * dt;
        x[r] += dx[r] * dt;
    }
}
