//! Small dense linear algebra that never allocates: Cholesky factors, solves, log-determinants,
//! SPD inverses and a symmetric eigen-decomposition, all written into buffers the caller owns.
//!
//! nalgebra's own decompositions take their input by value or clone it, which allocates for
//! dynamically sized matrices; the real-time tick (see `reproducer`) cannot afford that, and
//! the EM uses the same functions so that there is one home for each operation.

use nalgebra::{DMatrix, DVector};

/// A matrix that should have been symmetric positive definite was not (a pivot `<= 0` or NaN).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("matrix is not positive definite (pivot {pivot} of {dim} is {value:e})")]
pub struct NotPositiveDefinite {
    pub pivot: usize,
    pub dim: usize,
    pub value: f64,
}

/// Overwrites `m` (symmetric, only its lower triangle is read) with its lower Cholesky factor L,
/// `m = L L^T`, and zeroes the strict upper triangle.
pub fn cholesky_in_place(m: &mut DMatrix<f64>) -> Result<(), NotPositiveDefinite> {
    let n = m.nrows();
    debug_assert_eq!(n, m.ncols());
    cholesky_slice(m.as_mut_slice(), n)
}

/// [`cholesky_in_place`] on an n x n column-major slice (a fixed-size matrix's storage too:
/// inlined with a constant n, its loops unroll).
#[inline(always)]
pub fn cholesky_slice(a: &mut [f64], n: usize) -> Result<(), NotPositiveDefinite> {
    // Column-major storage: entry (r, c) is at c * n + r.
    let a = &mut a[..n * n];
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[k * n + j] * a[k * n + j];
        }
        // Unless positive and finite: `d > 0` is false for NaN, so NaN is caught too.
        if !(d > 0.0 && d.is_finite()) {
            return Err(NotPositiveDefinite {
                pivot: j,
                dim: n,
                value: d,
            });
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        let inv = 1.0 / d;
        for i in (j + 1)..n {
            let mut s = a[j * n + i];
            for k in 0..j {
                s -= a[k * n + i] * a[k * n + j];
            }
            a[j * n + i] = s * inv;
        }
        for i in 0..j {
            a[j * n + i] = 0.0;
        }
    }
    Ok(())
}

/// Copies `src` into `dst` and factors it in place (see [`cholesky_in_place`]).
pub fn cholesky_into(
    src: &DMatrix<f64>,
    dst: &mut DMatrix<f64>,
) -> Result<(), NotPositiveDefinite> {
    dst.copy_from(src);
    cholesky_in_place(dst)
}

/// Solves `L z = v` in place (`v` becomes z), L lower triangular.
pub fn solve_lower_in_place(l: &DMatrix<f64>, v: &mut [f64]) {
    solve_lower_slice(l.as_slice(), l.nrows(), v);
}

/// Solves `L^T z = v` in place, L lower triangular.
pub fn solve_lower_transpose_in_place(l: &DMatrix<f64>, v: &mut [f64]) {
    solve_lower_transpose_slice(l.as_slice(), l.nrows(), v);
}

/// Solves `(L L^T) z = v` in place.
pub fn cholesky_solve_in_place(l: &DMatrix<f64>, v: &mut [f64]) {
    cholesky_solve_slice(l.as_slice(), l.nrows(), v);
}

/// [`solve_lower_in_place`] with L an n x n column-major slice.
#[inline(always)]
pub fn solve_lower_slice(l: &[f64], n: usize, v: &mut [f64]) {
    let v = &mut v[..n];
    for i in 0..n {
        let mut s = v[i];
        for k in 0..i {
            s -= l[k * n + i] * v[k];
        }
        v[i] = s / l[i * n + i];
    }
}

/// [`solve_lower_transpose_in_place`] with L an n x n column-major slice.
#[inline(always)]
pub fn solve_lower_transpose_slice(l: &[f64], n: usize, v: &mut [f64]) {
    let v = &mut v[..n];
    for i in (0..n).rev() {
        let col = &l[i * n..(i + 1) * n];
        let mut s = v[i];
        for k in (i + 1)..n {
            s -= col[k] * v[k];
        }
        v[i] = s / col[i];
    }
}

/// [`cholesky_solve_in_place`] with L an n x n column-major slice.
#[inline(always)]
pub fn cholesky_solve_slice(l: &[f64], n: usize, v: &mut [f64]) {
    solve_lower_slice(l, n, v);
    solve_lower_transpose_slice(l, n, v);
}

/// `log |L L^T| = 2 sum log L_ii`.
pub fn log_det_from_cholesky(l: &DMatrix<f64>) -> f64 {
    let n = l.nrows();
    let s = l.as_slice();
    // One log of the product where it neither overflows nor underflows, else a sum of logs.
    let product: f64 = (0..n).map(|i| s[i * n + i]).product();
    if product.is_normal() {
        2.0 * product.ln()
    } else {
        2.0 * (0..n).map(|i| s[i * n + i].ln()).sum::<f64>()
    }
}

/// A square matrix that should have been invertible was not (or is too ill-conditioned).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("matrix is singular (pivot {pivot} of {dim} is {value:e})")]
pub struct Singular {
    pub pivot: usize,
    pub dim: usize,
    pub value: f64,
}

/// Writes `a^-1` into `out` by Gauss-Jordan elimination with partial pivoting, using `work` as
/// scratch (same size as `a`); returns `log |det a|`. A pivot below `1e-12` times the largest
/// entry counts as singular.
pub fn invert_into(
    a: &DMatrix<f64>,
    out: &mut DMatrix<f64>,
    work: &mut DMatrix<f64>,
) -> Result<f64, Singular> {
    let n = a.nrows();
    work.copy_from(a);
    out.fill(0.0);
    add_to_diagonal(out, 1.0);
    let scale = a.amax();
    let mut log_det = 0.0;
    for c in 0..n {
        let mut pivot = c;
        for r in (c + 1)..n {
            if work[(r, c)].abs() > work[(pivot, c)].abs() {
                pivot = r;
            }
        }
        let value = work[(pivot, c)];
        // Written as "not above" so that a NaN pivot (or scale) counts as singular.
        let nonzero_pivot = value.abs() > 1e-12 * scale;
        if !nonzero_pivot {
            return Err(Singular {
                pivot: c,
                dim: n,
                value,
            });
        }
        if pivot != c {
            work.swap_rows(pivot, c);
            out.swap_rows(pivot, c);
        }
        log_det += value.abs().ln();
        let inv = 1.0 / value;
        for k in 0..n {
            work[(c, k)] *= inv;
            out[(c, k)] *= inv;
        }
        for r in 0..n {
            if r == c {
                continue;
            }
            let f = work[(r, c)];
            if f != 0.0 {
                for k in 0..n {
                    work[(r, k)] -= f * work[(c, k)];
                    out[(r, k)] -= f * out[(c, k)];
                }
            }
        }
    }
    Ok(log_det)
}

/// Squared Mahalanobis norm `v^T (L L^T)^-1 v`, using `work` (len >= dim) as scratch.
pub fn mahalanobis_sq(l: &DMatrix<f64>, v: &[f64], work: &mut [f64]) -> f64 {
    let n = l.nrows();
    let work = &mut work[..n];
    work.copy_from_slice(&v[..n]);
    solve_lower_in_place(l, work);
    work.iter().map(|z| z * z).sum()
}

/// Writes `(L L^T)^-1 = L^-T L^-1` into `out`: first `W = L^-1` into the lower triangle, then
/// `W^T W` (upper triangle from lower entries only, diagonal on the stack), then mirrored.
pub fn inverse_from_cholesky(l: &DMatrix<f64>, out: &mut DMatrix<f64>) {
    let n = l.nrows();
    if n > 16 {
        // Larger than the stack buffer: column by column through the unit vectors.
        for c in 0..n {
            let col = out.column_mut(c);
            let col = col.data.into_slice_mut();
            col.fill(0.0);
            col[c] = 1.0;
            cholesky_solve_in_place(l, col);
        }
        symmetrize(out);
        return;
    }
    inverse_from_cholesky_slice(l.as_slice(), n, out.as_mut_slice());
}

/// [`inverse_from_cholesky`] with L and `out` n x n column-major slices, n <= 16.
#[inline(always)]
pub fn inverse_from_cholesky_slice(ls: &[f64], n: usize, o: &mut [f64]) {
    assert!(n <= 16, "inverse_from_cholesky_slice: n = {n} > 16");
    // Column-major: (r, c) at c * n + r.
    for j in 0..n {
        o[j * n + j] = 1.0 / ls[j * n + j];
        for i in (j + 1)..n {
            let mut acc = 0.0;
            for k in j..i {
                acc += ls[k * n + i] * o[j * n + k];
            }
            o[j * n + i] = -acc / ls[i * n + i];
        }
    }
    let mut diag = [0.0; 16];
    for r in 0..n {
        diag[r] = (r..n).map(|k| o[r * n + k] * o[r * n + k]).sum();
        for c in (r + 1)..n {
            let mut acc = 0.0;
            for k in c..n {
                acc += o[r * n + k] * o[c * n + k];
            }
            o[c * n + r] = acc;
        }
    }
    for r in 0..n {
        o[r * n + r] = diag[r];
        for c in (r + 1)..n {
            o[r * n + c] = o[c * n + r];
        }
    }
}

/// Replaces `m` by `(m + m^T) / 2`: rounding makes computed covariances drift from symmetric.
pub fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for c in 0..n {
        for r in (c + 1)..n {
            let v = 0.5 * (m[(r, c)] + m[(c, r)]);
            m[(r, c)] = v;
            m[(c, r)] = v;
        }
    }
}

/// `dst += alpha * src`, in place (nalgebra's `&m * alpha` would allocate a new matrix).
pub fn add_scaled(dst: &mut DMatrix<f64>, src: &DMatrix<f64>, alpha: f64) {
    for (d, s) in dst.as_mut_slice().iter_mut().zip(src.as_slice()) {
        *d += alpha * s;
    }
}

/// Adds `value` to the diagonal.
pub fn add_to_diagonal(m: &mut DMatrix<f64>, value: f64) {
    for i in 0..m.nrows().min(m.ncols()) {
        m[(i, i)] += value;
    }
}

/// Symmetric eigen-decomposition by cyclic Jacobi rotations: on return `values` holds the
/// eigenvalues and the columns of `vectors` the eigenvectors, `m = V diag(values) V^T`. `m` is
/// destroyed. Jacobi is exact to rounding for the small (D <= 7) matrices used here and needs
/// no allocation.
pub fn symmetric_eigen_in_place(
    m: &mut DMatrix<f64>,
    values: &mut DVector<f64>,
    vectors: &mut DMatrix<f64>,
) {
    let n = m.nrows();
    vectors.fill(0.0);
    add_to_diagonal(vectors, 1.0);
    for _sweep in 0..64 {
        let mut off = 0.0;
        for p in 0..n {
            for q in (p + 1)..n {
                off += m[(p, q)] * m[(p, q)];
            }
        }
        let scale: f64 = (0..n).map(|i| m[(i, i)] * m[(i, i)]).sum::<f64>();
        if off <= f64::EPSILON * f64::EPSILON * scale || off == 0.0 {
            break;
        }
        for p in 0..n {
            for q in (p + 1)..n {
                let apq = m[(p, q)];
                if apq == 0.0 {
                    continue;
                }
                let theta = (m[(q, q)] - m[(p, p)]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    (m[(k, p)], m[(k, q)]) = rotate(c, s, m[(k, p)], m[(k, q)]);
                }
                for k in 0..n {
                    (m[(p, k)], m[(q, k)]) = rotate(c, s, m[(p, k)], m[(q, k)]);
                }
                for k in 0..n {
                    (vectors[(k, p)], vectors[(k, q)]) =
                        rotate(c, s, vectors[(k, p)], vectors[(k, q)]);
                }
            }
        }
    }
    for i in 0..n {
        values[i] = m[(i, i)];
    }
}

/// The plane rotation by (cos, sin) = (c, s) of the pair (x, y), one step of a Jacobi sweep.
#[inline(always)]
fn rotate(c: f64, s: f64, x: f64, y: f64) -> (f64, f64) {
    (c * x - s * y, s * x + c * y)
}

/// Writes `V diag(f(values)) V^T` into `out`: a spectral function of a symmetric matrix.
pub fn spectral_into(
    values: &DVector<f64>,
    vectors: &DMatrix<f64>,
    f: impl Fn(f64) -> f64,
    out: &mut DMatrix<f64>,
) {
    let n = vectors.nrows();
    out.fill(0.0);
    for k in 0..n {
        let fk = f(values[k]);
        for c in 0..n {
            let vc = vectors[(c, k)] * fk;
            for r in 0..n {
                out[(r, c)] += vectors[(r, k)] * vc;
            }
        }
    }
}

/// Weights from their logs, `out_j = exp(l_j − logsumexp l)`, summing to 1; equal when no
/// log is finite (every candidate degenerate). The frame relevance's normalisation.
pub fn weights_from_logs(log: &[f64], out: &mut [f64]) {
    let lse = log_sum_exp(log);
    for (o, l) in out.iter_mut().zip(log) {
        *o = if lse.is_finite() {
            (l - lse).exp()
        } else {
            1.0 / log.len() as f64
        };
    }
}

/// `log sum exp(v)`, stable for very negative entries; `-inf` for an empty or all `-inf` input.
pub fn log_sum_exp(v: &[f64]) -> f64 {
    let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return max;
    }
    max + v.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(n: usize) -> DMatrix<f64> {
        let a = DMatrix::from_fn(n, n, |r, c| {
            ((r * 7 + c * 3) % 5) as f64 - 2.0 + if r == c { 3.0 } else { 0.0 }
        });
        &a * a.transpose() + DMatrix::identity(n, n) * 0.1
    }

    #[test]
    fn cholesky_inverse_and_log_det_match_nalgebra() {
        for n in 1..=7 {
            let m = spd(n);
            let mut l = DMatrix::zeros(n, n);
            cholesky_into(&m, &mut l).unwrap();
            assert!((&l * l.transpose() - &m).norm() < 1e-10 * m.norm());
            let mut inv = DMatrix::zeros(n, n);
            inverse_from_cholesky(&l, &mut inv);
            assert!((&inv * &m - DMatrix::identity(n, n)).norm() < 1e-9);
            assert!((log_det_from_cholesky(&l) - m.determinant().ln()).abs() < 1e-9);
        }
    }

    #[test]
    fn gauss_jordan_inverse_and_log_det() {
        for n in 1..=6 {
            let a = DMatrix::from_fn(n, n, |r, c| {
                ((r * 5 + c * 3) % 7) as f64 - 3.0 + if r == c { 0.5 } else { 0.0 }
            });
            let (mut inv, mut work) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
            let log_det = invert_into(&a, &mut inv, &mut work).unwrap();
            assert!(
                (&inv * &a - DMatrix::identity(n, n)).norm() < 1e-9,
                "n = {n}"
            );
            assert!((log_det - a.determinant().abs().ln()).abs() < 1e-9);
        }
        let singular = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 4.0]);
        let (mut inv, mut work) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
        assert!(invert_into(&singular, &mut inv, &mut work).is_err());
    }

    #[test]
    fn cholesky_rejects_indefinite_and_nan() {
        let mut m = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(cholesky_in_place(&mut m).unwrap_err().pivot, 1);
        let mut m = DMatrix::from_row_slice(1, 1, &[f64::NAN]);
        assert!(cholesky_in_place(&mut m).is_err());
    }

    #[test]
    fn jacobi_eigen_reconstructs() {
        for n in 1..=7 {
            let m = spd(n);
            let mut work = m.clone();
            let mut values = DVector::zeros(n);
            let mut vectors = DMatrix::zeros(n, n);
            symmetric_eigen_in_place(&mut work, &mut values, &mut vectors);
            let mut back = DMatrix::zeros(n, n);
            spectral_into(&values, &vectors, |l| l, &mut back);
            assert!((&back - &m).norm() < 1e-10 * m.norm(), "n = {n}");
            let mut expected: Vec<f64> = m
                .clone()
                .symmetric_eigen()
                .eigenvalues
                .iter()
                .copied()
                .collect();
            let mut got: Vec<f64> = values.iter().copied().collect();
            expected.sort_by(f64::total_cmp);
            got.sort_by(f64::total_cmp);
            for (e, g) in expected.iter().zip(&got) {
                assert!((e - g).abs() < 1e-10 * m.norm());
            }
        }
    }

    #[test]
    fn log_sum_exp_survives_underflow() {
        let v = [-1000.0, -1001.0];
        assert!((log_sum_exp(&v) - (-1000.0 + (1.0 + (-1.0f64).exp()).ln())).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[f64::NEG_INFINITY]), f64::NEG_INFINITY);
    }
}
