//! EM for the task-parameterized GMM (eq. 4), with the E-step in log space, and its two
//! initialisations: pbdlib's time-based bins and a seeded k-means++.

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};

use crate::demos::TrainingData;
use crate::gmm::{PreparedGaussian, TpGmm};
use crate::linalg::{add_to_diagonal, log_sum_exp, symmetrize, NotPositiveDefinite};
use crate::rng::Rng;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EmError {
    #[error("{components} components need at least {needed} samples, the data has {samples}")]
    TooFewSamples {
        components: usize,
        needed: usize,
        samples: usize,
    },
    #[error("component {component} starts with {count} samples (input between {from} and {to}); at least 2 are needed: use fewer components")]
    SparseInitBin {
        component: usize,
        count: usize,
        from: f64,
        to: f64,
    },
    #[error("k-means left cluster {component} with {count} samples; at least 2 are needed: use fewer components or another seed")]
    SparseCluster { component: usize, count: usize },
    #[error(
        "component {component} lost all its samples at iteration {iteration}: use fewer components"
    )]
    EmptyComponent { component: usize, iteration: usize },
    #[error("covariance of component {component} in frame {frame} is not positive definite at iteration {iteration} ({source}); raise reg")]
    NotPositiveDefinite {
        component: usize,
        frame: usize,
        iteration: usize,
        source: NotPositiveDefinite,
    },
    #[error("the log-likelihood became non-finite at iteration {iteration}")]
    NonFinite { iteration: usize },
    #[error("training was cancelled at iteration {iteration}")]
    Cancelled { iteration: usize },
}

/// The stopping rule and regularisation of EM (FORMATS.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmParams {
    pub reg: f64,
    pub tol: f64,
    pub min_iter: usize,
    pub max_iter: usize,
}

/// Reported after every iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmProgress {
    pub iteration: usize,
    pub log_likelihood: f64,
}

/// A fitted model and how EM got there.
#[derive(Debug, Clone, PartialEq)]
pub struct EmFit {
    pub gmm: TpGmm,
    /// Mean log-likelihood per datapoint of the last E-step.
    pub log_likelihood: f64,
    pub iterations: usize,
    pub history: Vec<f64>,
}

/// Weighted mean and covariance (`sum w (x - mu)(x - mu)^T`, weights summing to 1) of the
/// columns `cols` of `x`, or with `unbiased` the sample covariance (N - 1) of equal weights.
fn moments(
    x: &DMatrix<f64>,
    cols: &[usize],
    weights: Option<&[f64]>,
    unbiased: bool,
) -> (DVector<f64>, DMatrix<f64>) {
    let v = x.nrows();
    let mut mean = DVector::zeros(v);
    let n = cols.len() as f64;
    for (k, &c) in cols.iter().enumerate() {
        let w = weights.map_or(1.0 / n, |w| w[k]);
        mean.axpy(w, &x.column(c), 1.0);
    }
    let mut cov = DMatrix::zeros(v, v);
    let mut d = DVector::zeros(v);
    for (k, &c) in cols.iter().enumerate() {
        let w = weights.map_or(1.0 / n, |w| w[k]);
        d.copy_from(&x.column(c));
        d -= &mean;
        cov.ger(w, &d, &d, 1.0);
    }
    if unbiased {
        cov *= n / (n - 1.0);
    }
    symmetrize(&mut cov);
    (mean, cov)
}

fn model_from_groups(data: &TrainingData, groups: &[Vec<usize>], init_reg: f64) -> TpGmm {
    let total: usize = groups.iter().map(Vec::len).sum();
    let mut gmm = TpGmm {
        priors: vec![],
        mu: vec![],
        sigma: vec![],
        input_dim: data.input_dim,
    };
    for cols in groups {
        gmm.priors.push(cols.len() as f64 / total as f64);
        let (mut mus, mut sigmas) = (vec![], vec![]);
        for x in &data.local {
            let (mean, mut cov) = moments(x, cols, None, true);
            add_to_diagonal(&mut cov, init_reg);
            mus.push(mean);
            sigmas.push(cov);
        }
        gmm.mu.push(mus);
        gmm.sigma.push(sigmas);
    }
    gmm
}

fn check_sample_count(data: &TrainingData, k: usize) -> Result<(), EmError> {
    let needed = 2 * k;
    if data.samples() < needed {
        return Err(EmError::TooFewSamples {
            components: k,
            needed,
            samples: data.samples(),
        });
    }
    Ok(())
}

/// pbdlib's `init_tensorGMM_timeBased`: K equal bins of the first input dimension between its
/// min and max, bin i holding `sep_i <= u < sep_{i+1}` (so the samples at the max fall in no
/// bin), each bin's sample mean and covariance (N - 1) per frame plus `init_reg I`, priors
/// proportional to the bin counts.
pub fn init_time_based(data: &TrainingData, k: usize, init_reg: f64) -> Result<TpGmm, EmError> {
    check_sample_count(data, k)?;
    let t = data.local[0].row(0);
    let (lo, hi) = t
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    // numpy's linspace: start + i * step, the last one exactly `hi`.
    let step = (hi - lo) / k as f64;
    let sep: Vec<f64> = (0..=k)
        .map(|i| if i == k { hi } else { lo + i as f64 * step })
        .collect();
    let mut groups = vec![Vec::new(); k];
    for (n, &u) in t.iter().enumerate() {
        if let Some(i) = (0..k).find(|&i| sep[i] <= u && u < sep[i + 1]) {
            groups[i].push(n);
        }
    }
    for (i, g) in groups.iter().enumerate() {
        if g.len() < 2 {
            return Err(EmError::SparseInitBin {
                component: i,
                count: g.len(),
                from: sep[i],
                to: sep[i + 1],
            });
        }
    }
    Ok(model_from_groups(data, &groups, init_reg))
}

/// k-means++ seeding (Arthur and Vassilvitskii 2007) on the samples stacked over all frames,
/// deterministic for a seed, then Lloyd iterations until the assignment is stable (at most 100);
/// each cluster's moments plus `init_reg I` as in [`init_time_based`].
pub fn init_kmeans(
    data: &TrainingData,
    k: usize,
    init_reg: f64,
    seed: u64,
) -> Result<TpGmm, EmError> {
    check_sample_count(data, k)?;
    let n = data.samples();
    let v = data.dim();
    let dim = v * data.frames();
    let point = |c: usize, out: &mut [f64]| {
        for (j, x) in data.local.iter().enumerate() {
            out[j * v..(j + 1) * v].copy_from_slice(x.column(c).as_slice());
        }
    };
    let mut points = vec![0.0; n * dim];
    for c in 0..n {
        point(c, &mut points[c * dim..(c + 1) * dim]);
    }
    let p = |c: usize| &points[c * dim..(c + 1) * dim];
    let dist2 = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();

    let mut rng = Rng::seed(seed);
    let mut centers: Vec<Vec<f64>> = vec![p(rng.below(n)).to_vec()];
    let mut nearest: Vec<f64> = (0..n).map(|c| dist2(p(c), &centers[0])).collect();
    while centers.len() < k {
        let total: f64 = nearest.iter().sum();
        let next = if total > 0.0 {
            let mut target = rng.uniform() * total;
            let mut chosen = n - 1;
            for (c, d) in nearest.iter().enumerate() {
                if target < *d {
                    chosen = c;
                    break;
                }
                target -= d;
            }
            chosen
        } else {
            rng.below(n)
        };
        centers.push(p(next).to_vec());
        let last = centers.last().expect("just pushed");
        for c in 0..n {
            nearest[c] = nearest[c].min(dist2(p(c), last));
        }
    }
    let mut assignment = vec![usize::MAX; n];
    for _ in 0..100 {
        let mut changed = false;
        for c in 0..n {
            let best = (0..k)
                .min_by(|&a, &b| dist2(p(c), &centers[a]).total_cmp(&dist2(p(c), &centers[b])))
                .expect("k >= 1");
            if assignment[c] != best {
                assignment[c] = best;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        for (i, center) in centers.iter_mut().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&c| assignment[c] == i).collect();
            if members.is_empty() {
                continue;
            }
            center.fill(0.0);
            for &c in &members {
                for (x, y) in center.iter_mut().zip(p(c)) {
                    *x += y / members.len() as f64;
                }
            }
        }
    }
    let groups: Vec<Vec<usize>> = (0..k)
        .map(|i| (0..n).filter(|&c| assignment[c] == i).collect())
        .collect();
    for (i, g) in groups.iter().enumerate() {
        if g.len() < 2 {
            return Err(EmError::SparseCluster {
                component: i,
                count: g.len(),
            });
        }
    }
    Ok(model_from_groups(data, &groups, init_reg))
}

/// The E-step in log space: fills `log_gamma` (K x N) with
/// `log pi_i + sum_j log N(X_nj | Z^mu_ij, Z^Sigma_ij) - logsumexp_k(...)` and returns the mean
/// log-likelihood per datapoint `(1/N) sum_n logsumexp_i(...)`. Working with logs keeps 3
/// frames of 7-D data from underflowing to 0/0, where a linear-space E-step fails.
pub fn e_step(
    data: &TrainingData,
    gmm: &TpGmm,
    log_gamma: &mut DMatrix<f64>,
    iteration: usize,
) -> Result<f64, EmError> {
    let (k, p, n, v) = (gmm.components(), data.frames(), data.samples(), data.dim());
    let mut prepared = Vec::with_capacity(k * p);
    for i in 0..k {
        for j in 0..p {
            let g = PreparedGaussian::new(&gmm.mu[i][j], &gmm.sigma[i][j]).map_err(|source| {
                EmError::NotPositiveDefinite {
                    component: i,
                    frame: j,
                    iteration,
                    source,
                }
            })?;
            prepared.push(g);
        }
    }
    let log_priors: Vec<f64> = gmm.priors.iter().map(|p| p.ln()).collect();
    let mut diff = vec![0.0; v];
    let mut work = vec![0.0; v];
    let mut column = vec![0.0; k];
    let mut total = 0.0;
    for c in 0..n {
        for i in 0..k {
            let mut lg = log_priors[i];
            for j in 0..p {
                lg += prepared[i * p + j].log_pdf(
                    data.local[j].column(c).as_slice(),
                    &mut diff,
                    &mut work,
                );
            }
            column[i] = lg;
        }
        let lse = log_sum_exp(&column);
        if !lse.is_finite() {
            return Err(EmError::NonFinite { iteration });
        }
        total += lse;
        for i in 0..k {
            log_gamma[(i, c)] = column[i] - lse;
        }
    }
    Ok(total / n as f64)
}

/// The M-step (eq. 4): `pi_i = sum_n gamma_ni / N`, and with `w_ni = gamma_ni / sum_n gamma_ni`,
/// `Z^mu_ij = sum_n w_ni X_nj`, `Z^Sigma_ij = sum_n w_ni (X_nj - Z^mu_ij)(..)^T + reg I`.
pub fn m_step(
    data: &TrainingData,
    log_gamma: &DMatrix<f64>,
    reg: f64,
    gmm: &mut TpGmm,
    iteration: usize,
) -> Result<(), EmError> {
    let (k, n) = (gmm.components(), data.samples());
    let all: Vec<usize> = (0..n).collect();
    let mut w = vec![0.0; n];
    for i in 0..k {
        let mut sum = 0.0;
        for c in 0..n {
            w[c] = log_gamma[(i, c)].exp();
            sum += w[c];
        }
        if !(sum > f64::MIN_POSITIVE) {
            return Err(EmError::EmptyComponent {
                component: i,
                iteration,
            });
        }
        gmm.priors[i] = sum / n as f64;
        w.iter_mut().for_each(|x| *x /= sum);
        for (j, x) in data.local.iter().enumerate() {
            let (mean, mut cov) = moments(x, &all, Some(&w), false);
            add_to_diagonal(&mut cov, reg);
            gmm.mu[i][j] = mean;
            gmm.sigma[i][j] = cov;
        }
    }
    Ok(())
}

/// EM for the TP-GMM from `init`. Stops at iteration `n` when `n > min_iter` and
/// (`LL_n - LL_{n-1} < tol` or `n == max_iter - 1`), pbdlib's rule. `progress` sees every
/// iteration and may cancel.
pub fn fit(
    data: &TrainingData,
    init: TpGmm,
    params: &EmParams,
    mut progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, EmError> {
    let mut gmm = init;
    let mut log_gamma = DMatrix::zeros(gmm.components(), data.samples());
    let mut history: Vec<f64> = Vec::new();
    for iteration in 1..=params.max_iter {
        let ll = e_step(data, &gmm, &mut log_gamma, iteration)?;
        m_step(data, &log_gamma, params.reg, &mut gmm, iteration)?;
        history.push(ll);
        if progress(&EmProgress {
            iteration,
            log_likelihood: ll,
        })
        .is_break()
        {
            return Err(EmError::Cancelled { iteration });
        }
        if iteration > params.min_iter {
            let gain = ll - history[history.len() - 2];
            if gain < params.tol || iteration == params.max_iter - 1 {
                break;
            }
        }
    }
    let log_likelihood = *history.last().expect("max_iter >= 1");
    Ok(EmFit {
        gmm,
        log_likelihood,
        iterations: history.len(),
        history,
    })
}
