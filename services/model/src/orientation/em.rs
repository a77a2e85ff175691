//! EM on R^(U+D) × S³ (docs/method.md, item 12): item 3's E-step with the orientation block's
//! difference `logmap(q_nj, μ_ij)`, item 4's M-step with Gauss–Newton orientation means.

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};
use skillspring_proto::quat;

use super::{norm3, OrientedData, Recipe};
use crate::em::{iterate, EmError, EmFit, EmParams, EmProgress};
use crate::gmm::PreparedGaussian;
use crate::gmm::TpGmm;
use crate::linalg::log_sum_exp;

/// The stacked difference `[X_nj − μ_ij; logmap(q_nj, μq_ij)]` of sample n in frame j.
fn difference(
    data: &OrientedData<'_>,
    n: usize,
    j: usize,
    mu: &DVector<f64>,
    mu_q: [f64; 4],
    out: &mut [f64],
) {
    let e = mu.len();
    for r in 0..e {
        out[r] = data.data.local[j][(r, n)] - mu[r];
    }
    out[e..e + 3].copy_from_slice(&quat::logmap(data.q[j][n], mu_q));
}

/// One E-step: `log_gamma` (K x N) gets the log-responsibilities; returns the mean
/// log-likelihood per datapoint.
pub fn e_step(
    data: &OrientedData<'_>,
    gmm: &TpGmm,
    log_gamma: &mut DMatrix<f64>,
    iteration: usize,
) -> Result<f64, EmError> {
    let (k, p, n) = (gmm.components(), gmm.frames(), data.data.samples());
    let mu_q = gmm.mu_q.as_ref().expect("an orientation model");
    let v = gmm.dim() + 3;
    let zero = DVector::zeros(v);
    let (mut diff, mut scratch, mut work) = (vec![0.0; v], vec![0.0; v], vec![0.0; v]);
    for i in 0..k {
        let log_prior = gmm.priors[i].ln();
        for c in 0..n {
            log_gamma[(i, c)] = log_prior;
        }
        for j in 0..p {
            let g = PreparedGaussian::new(&zero, &gmm.sigma[i][j]).map_err(|source| {
                EmError::NotPositiveDefinite {
                    component: i,
                    frame: j,
                    iteration,
                    source,
                }
            })?;
            for c in 0..n {
                difference(data, c, j, &gmm.mu[i][j], mu_q[i][j], &mut diff);
                log_gamma[(i, c)] += g.log_pdf(&diff, &mut scratch, &mut work);
            }
        }
    }
    let mut total = 0.0;
    let mut column = vec![0.0; k];
    for c in 0..n {
        for i in 0..k {
            column[i] = log_gamma[(i, c)];
        }
        let lse = log_sum_exp(&column);
        total += lse;
        for i in 0..k {
            log_gamma[(i, c)] -= lse;
        }
    }
    let ll = total / n as f64;
    if !ll.is_finite() {
        return Err(EmError::NonFinite { iteration });
    }
    Ok(ll)
}

/// One M-step from the responsibilities; returns the components left unchanged because
/// their summed responsibility underflowed.
fn m_step(
    data: &OrientedData<'_>,
    log_gamma: &DMatrix<f64>,
    reg: f64,
    recipe: &Recipe,
    gmm: &mut TpGmm,
) -> usize {
    let (k, p, n) = (gmm.components(), gmm.frames(), data.data.samples());
    let e = gmm.dim();
    let v = e + 3;
    let mut starved = 0;
    let mut diff = vec![0.0; v];
    let mu_q = gmm.mu_q.as_mut().expect("an orientation model");
    for i in 0..k {
        let gamma: Vec<f64> = (0..n).map(|c| log_gamma[(i, c)].exp()).collect();
        let sum: f64 = gamma.iter().sum();
        gmm.priors[i] = sum / n as f64;
        if sum.is_nan() || sum <= 1e-300 {
            starved += 1;
            continue;
        }
        let w: Vec<f64> = gamma.iter().map(|g| g / sum).collect();
        for j in 0..p {
            let local = &data.data.local[j];
            let mean = DVector::from_fn(e, |r, _| (0..n).map(|c| w[c] * local[(r, c)]).sum());
            // Gauss–Newton from the previous mean; `at` is where the differences are taken.
            let mut q = mu_q[i][j];
            let mut at = q;
            for _ in 0..recipe.steps {
                let mut u = [0.0; 3];
                for c in 0..n {
                    let l = quat::logmap(data.q[j][c], q);
                    for a in 0..3 {
                        u[a] += w[c] * l[a];
                    }
                }
                at = q;
                q = quat::expmap(u, q);
                if norm3(u) < recipe.tol {
                    break;
                }
            }
            if !recipe.pbdlib {
                at = q;
            }
            let mut sigma = DMatrix::zeros(v, v);
            for c in 0..n {
                difference(data, c, j, &mean, at, &mut diff);
                for a in 0..v {
                    for b in 0..=a {
                        sigma[(a, b)] += w[c] * diff[a] * diff[b];
                    }
                }
            }
            for a in 0..v {
                for b in 0..a {
                    sigma[(b, a)] = sigma[(a, b)];
                }
                sigma[(a, a)] += if a < e { reg } else { recipe.reg };
            }
            gmm.mu[i][j] = mean;
            mu_q[i][j] = q;
            gmm.sigma[i][j] = sigma;
        }
    }
    starved
}

/// EM on the manifold from `init`, with [`crate::em::fit`]'s stopping rule and reporting.
pub fn fit(
    data: &OrientedData<'_>,
    init: TpGmm,
    params: &EmParams,
    recipe: &Recipe,
    progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, EmError> {
    let mut log_gamma = DMatrix::zeros(init.components(), data.data.samples());
    iterate(init, params, progress, |gmm, iteration| {
        let ll = e_step(data, gmm, &mut log_gamma, iteration)?;
        Ok((ll, m_step(data, &log_gamma, params.reg, recipe, gmm)))
    })
}
