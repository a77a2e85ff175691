//! EM for the task-parameterized GMM (eq. 4), with the E-step in log space; its two
//! initialisations are in `init`, the vectorised E- and M-step kernels in `kernels`.

use std::ops::ControlFlow;

use nalgebra::{DMatrix, DVector};

use crate::demos::TrainingData;
use crate::gmm::{PreparedGaussian, TpGmm};
use crate::linalg::{add_to_diagonal, NotPositiveDefinite};

/// Calls `$f` with `v` as a literal for the common sizes, so that the kernels' small loops are
/// unrolled for them.
macro_rules! with_const_dim {
    ($v:expr, $f:ident ( $($arg:expr),* )) => {
        match $v {
            1 => $f(1, $($arg),*),
            2 => $f(2, $($arg),*),
            3 => $f(3, $($arg),*),
            4 => $f(4, $($arg),*),
            5 => $f(5, $($arg),*),
            6 => $f(6, $($arg),*),
            7 => $f(7, $($arg),*),
            8 => $f(8, $($arg),*),
            v => $f(v, $($arg),*),
        }
    };
}

mod init;
mod kernels;
mod parallel;

pub(crate) use init::groups;
pub use init::{init, init_kmeans, init_time_based};
#[cfg(target_arch = "x86_64")]
pub(crate) use kernels::wide_simd;
use kernels::*;
pub use kernels::{exp_non_positive, MAX_DIM};
use parallel::{split_over, SampleRun};
pub use parallel::{threads_for, PARALLEL_WORK};

/// `sigma = S2 - s1 s1^T + reg I` from the weighted moments about a centre (`s1` the first,
/// `S2` the lower triangle of the second, as [`weighted_moments`] leaves them).
#[inline(always)]
fn set_covariance(
    sigma: &mut DMatrix<f64>,
    v: usize,
    s1: &[f64; MAX_DIM],
    s2: &[f64; MAX_DIM * MAX_DIM],
    reg: f64,
) {
    for a in 0..v {
        for b in 0..=a {
            let e = s2[a * MAX_DIM + b] - s1[a] * s1[b];
            sigma[(a, b)] = e;
            sigma[(b, a)] = e;
        }
    }
    add_to_diagonal(sigma, reg);
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EmError {
    #[error("{components} components need at least {needed} samples (V + 1 per component), the data has {samples}: use fewer components")]
    TooFewSamples {
        components: usize,
        needed: usize,
        samples: usize,
    },
    #[error("component {component} starts with {count} samples (input between {from} and {to}); at least {needed} are needed: use fewer components")]
    SparseInitBin {
        needed: usize,
        component: usize,
        count: usize,
        from: f64,
        to: f64,
    },
    #[error("k-means left cluster {component} with {count} samples; at least {needed} are needed: use fewer components or another seed")]
    SparseCluster {
        needed: usize,
        component: usize,
        count: usize,
    },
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

/// The stopping rule and regularisation of EM (docs/formats.md).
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
    /// Mean log-likelihood per datapoint of the last E-step, as pbdlib's `EM_tensorGMM`
    /// reports it: one iteration old, the likelihood of the parameters *before* the last
    /// M-step, not of `gmm`.
    pub log_likelihood: f64,
    pub iterations: usize,
    /// `history[n]`: the mean log-likelihood of the E-step of iteration n + 1, that is of the
    /// parameters after n M-steps (`history[0]` scores the initial model).
    pub history: Vec<f64>,
    /// Whether EM stopped because the gain fell under `tol` ([`converged`]); `false` when it
    /// stopped at the iteration cap (`max_iter`), where the model may be poor.
    pub converged: bool,
    /// Components re-seeded because their summed responsibility underflowed (see
    /// [`EmWorkspace::m_step`]), over all iterations; 0 in a normal run.
    pub reseeded: usize,
}

/// The data and scratch of the EM iterations.
#[derive(Debug, Clone)]
pub struct EmWorkspace {
    samples: usize,
    dim: usize,
    /// `local[j]`: frame j's local data, sample after sample (V contiguous values each).
    local: Vec<Vec<f64>>,
    /// `log pi_i + sum_j log N(X_nj | ...)`, K x N row-major.
    log_joint: Vec<f64>,
    /// gamma_ni, K x N row-major; the M-step divides each row by its sum in place (its
    /// weights w_ni), so only [`EmWorkspace::log_responsibilities`] reads the E-step's gamma.
    gamma: Vec<f64>,
    /// Per sample: `max_i log_joint` and `sum_i exp(log_joint - max)`; their log-sum-exp is
    /// the sample's log-likelihood.
    max: Vec<f64>,
    sum: Vec<f64>,
    inv_sum: Vec<f64>,
    /// Threads the steps split their components over ([`threads_for`]).
    threads: usize,
}

impl EmWorkspace {
    pub fn new(data: &TrainingData, components: usize) -> Self {
        let n = data.samples();
        assert!(
            data.dim() <= MAX_DIM,
            "EmWorkspace: V = {} > MAX_DIM; prepare() refuses such data",
            data.dim()
        );
        EmWorkspace {
            samples: n,
            dim: data.dim(),
            local: data.local.iter().map(|x| x.as_slice().to_vec()).collect(),
            log_joint: vec![0.0; components * n],
            gamma: vec![0.0; components * n],
            max: vec![0.0; n],
            sum: vec![0.0; n],
            inv_sum: vec![0.0; n],
            threads: threads_for(n, components, data.local.len()),
        }
    }

    /// Uses `threads` threads from now on (at least one): the model is the same bits with any.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// The threads the steps use.
    pub fn threads(&self) -> usize {
        self.threads
    }

    wide_simd_step! {
        /// The E-step in log space: `log pi_i + sum_j log N(X_nj | Z^mu_ij, Z^Sigma_ij)` for every
        /// component and sample, then per sample `gamma_ni = exp(. - logsumexp_k(.))`. Returns the
        /// mean log-likelihood per datapoint `(1/N) sum_n logsumexp_i(...)`. Working with logs
        /// keeps 3 frames of 7-D data from underflowing to 0/0, where a linear-space E-step fails.
        pub fn e_step(&mut self, gmm: &TpGmm, iteration: usize) -> Result<f64, EmError>
            => e_step_avx2 / e_step_portable
    }

    #[inline(always)]
    fn e_step_portable(&mut self, gmm: &TpGmm, iteration: usize) -> Result<f64, EmError> {
        let (n, v, k) = (self.samples, self.dim, gmm.components());
        let mut gaussians = Vec::with_capacity(k * self.local.len());
        for i in 0..k {
            for j in 0..self.local.len() {
                let g =
                    PreparedGaussian::new(&gmm.mu[i][j], &gmm.sigma[i][j]).map_err(|source| {
                        EmError::NotPositiveDefinite {
                            component: i,
                            frame: j,
                            iteration,
                            source,
                        }
                    })?;
                gaussians.push(KernelGaussian::new(&g));
            }
        }
        // The samples split over the threads, in runs of whole lanes so that every sample
        // takes the same path through the kernels: its arithmetic, in component and frame
        // order, is the same on any thread.
        let threads = self.threads.clamp(1, n.max(1));
        let per = n.div_ceil(threads).next_multiple_of(LANES);
        let mut parts: Vec<SampleRun> = Vec::with_capacity(threads);
        let (mut max, mut sum, mut inv) =
            (&mut self.max[..], &mut self.sum[..], &mut self.inv_sum[..]);
        for t in 0..threads {
            let lo = (t * per).min(n);
            let len = per.min(n - lo);
            let (m, rest_m) = max.split_at_mut(len);
            let (s, rest_s) = sum.split_at_mut(len);
            let (r, rest_r) = inv.split_at_mut(len);
            (max, sum, inv) = (rest_m, rest_s, rest_r);
            parts.push(SampleRun {
                lo,
                log_joint: Vec::with_capacity(k),
                gamma: Vec::with_capacity(k),
                max: m,
                sum: s,
                inv: r,
                finite: true,
            });
        }
        for (row, joint) in self.gamma.chunks_mut(n).zip(self.log_joint.chunks_mut(n)) {
            let (mut rest, mut rest_joint) = (row, joint);
            for part in &mut parts {
                let (g, tail) = rest.split_at_mut(part.max.len());
                let (l, tail_joint) = rest_joint.split_at_mut(part.max.len());
                part.gamma.push(g);
                part.log_joint.push(l);
                (rest, rest_joint) = (tail, tail_joint);
            }
        }
        let (local, p) = (&self.local, self.local.len());
        split_over(&mut parts, threads, |_, run| {
            run.log_joints(&gmm.priors, &gaussians, local, (v, p));
            run.responsibilities();
        });
        if parts.iter().any(|run| !run.finite) {
            return Err(EmError::NonFinite { iteration });
        }
        drop(parts);
        // sum_n log(sum_n) through products of 64 sums (each <= K <= 256, so no overflow).
        let mut total: f64 = self.max.iter().sum();
        for chunk in self.sum.chunks(64) {
            total += chunk.iter().product::<f64>().ln();
        }
        if !total.is_finite() {
            return Err(EmError::NonFinite { iteration });
        }
        Ok(total / n as f64)
    }

    wide_simd_step! {
        /// The M-step (eq. 4): `pi_i = sum_n gamma_ni / N`, and with
        /// `w_ni = gamma_ni / sum_n gamma_ni`, `Z^mu_ij = sum_n w_ni X_nj`,
        /// `Z^Sigma_ij = sum_n w_ni (X_nj - Z^mu_ij)(..)^T + reg I`. The moments are taken about
        /// the previous mean, which is close to the new one, so the one-pass covariance does not
        /// lose digits to cancellation.
        ///
        /// A component whose summed responsibility underflows (below `f64::MIN_POSITIVE`) has no
        /// weights to estimate from; instead of aborting, it is re-seeded where the model is worst
        /// (see `reseed` below for how and why). Returns how many components were re-seeded: 0 in a
        /// normal run, whose numbers this leaves untouched.
        pub fn m_step(&mut self, reg: f64, gmm: &mut TpGmm) -> usize
            => m_step_avx2 / m_step_portable
    }

    #[inline(always)]
    fn m_step_portable(&mut self, reg: f64, gmm: &mut TpGmm) -> usize {
        let (n, v) = (self.samples, self.dim);
        let local = &self.local;
        // One component's weights, prior, means and covariances, and whether it collapsed; each
        // component on one thread (the components split over `threads`).
        type Part<'a> = (
            &'a mut [f64],
            &'a mut f64,
            &'a mut Vec<DVector<f64>>,
            &'a mut Vec<DMatrix<f64>>,
            bool,
        );
        let mut parts: Vec<Part> = self
            .gamma
            .chunks_mut(n)
            .zip(gmm.priors.iter_mut())
            .zip(gmm.mu.iter_mut().zip(gmm.sigma.iter_mut()))
            .map(|((w, prior), (mu, sigma))| (w, prior, mu, sigma, false))
            .collect();
        split_over(
            &mut parts,
            self.threads,
            |_, (w, prior, mu, sigma, collapsed)| {
                let sum: f64 = w.iter().sum();
                // False for a NaN sum too, which is handled as collapsed.
                let invertible = sum > f64::MIN_POSITIVE;
                if !invertible {
                    // 1 / sum would overflow: every sample is explained better by another
                    // component by more than e^708. Handled after the others are estimated.
                    *collapsed = true;
                    return;
                }
                **prior = sum / n as f64;
                let inv = 1.0 / sum;
                w.iter_mut().for_each(|x| *x *= inv);
                let (mut s1, mut s2) = ([0.0; MAX_DIM], [0.0; MAX_DIM * MAX_DIM]);
                for (j, x) in local.iter().enumerate() {
                    let mut c = [0.0; MAX_DIM];
                    c[..v].copy_from_slice(mu[j].as_slice());
                    with_const_dim!(v, weighted_moments(x, w, &c, &mut s1, &mut s2));
                    for a in 0..v {
                        mu[j][a] = c[a] + s1[a];
                    }
                    set_covariance(&mut sigma[j], v, &s1, &s2, reg);
                }
            },
        );
        let collapsed: Vec<usize> = (0..parts.len()).filter(|&i| parts[i].4).collect();
        drop(parts);
        if !collapsed.is_empty() {
            self.reseed(&collapsed, reg, gmm);
        }
        collapsed.len()
    }

    /// Re-seeds the `collapsed` components after an M-step, the way k-means relocates an empty
    /// cluster: the c-th collapsed component moves to the sample with the c-th lowest
    /// log-likelihood under the last E-step (the one the model explains worst, say a point of
    /// an outlier cluster that no component covers), with the covariance of all the data in
    /// each frame plus `reg I` (the least committal Gaussian, so that it can take the samples
    /// near that point at the next E-step) and the prior of one sample, `1 / N`; then the priors
    /// are renormalised to sum to 1. pbdlib divides by the zero sum (NaN parameters), and
    /// keeping the old parameters would leave a component that never takes a sample again:
    /// re-seeding spends it where the model is worst. Because of the `c / N` of prior it takes,
    /// the next E-step's mean log-likelihood may be up to `ln(1 + c / N)` below the previous
    /// one (c re-seeded components): the one exception to EM's monotone likelihood.
    fn reseed(&self, collapsed: &[usize], reg: f64, gmm: &mut TpGmm) {
        let (n, v) = (self.samples, self.dim);
        let log_likelihood = |s: usize| self.max[s] + self.sum[s].ln();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| log_likelihood(a).total_cmp(&log_likelihood(b)));
        let uniform = vec![1.0 / n as f64; n];
        let (mut s1, mut s2) = ([0.0; MAX_DIM], [0.0; MAX_DIM * MAX_DIM]);
        for (j, x) in self.local.iter().enumerate() {
            // Moments of all the data about its first sample (close enough, as in the init).
            let mut c = [0.0; MAX_DIM];
            c[..v].copy_from_slice(&x[..v]);
            with_const_dim!(v, weighted_moments(x, &uniform, &c, &mut s1, &mut s2));
            for (rank, &i) in collapsed.iter().enumerate() {
                let worst = order[rank % n];
                let mu = &mut gmm.mu[i][j];
                for a in 0..v {
                    mu[a] = x[worst * v + a];
                }
                set_covariance(&mut gmm.sigma[i][j], v, &s1, &s2, reg);
            }
        }
        for &i in collapsed {
            gmm.priors[i] = 1.0 / n as f64;
        }
        let total: f64 = gmm.priors.iter().sum();
        gmm.priors.iter_mut().for_each(|p| *p /= total);
    }

    /// Log-responsibilities `log gamma_ni` (K x N) of the last E-step, exactly: the log joint
    /// minus the sample's log-likelihood, finite even where gamma underflows to 0. Unchanged by
    /// an M-step (which reuses the linear responsibilities as its weights).
    pub fn log_responsibilities(&self, out: &mut DMatrix<f64>) {
        let (n, k) = (self.samples, out.nrows());
        for i in 0..k {
            for s in 0..n {
                out[(i, s)] = self.log_joint[i * n + s] - self.max[s] - self.sum[s].ln();
            }
        }
    }
}

/// One E-step on `data` (see [`EmWorkspace::e_step`]): fills `log_gamma` (K x N) with the
/// log-responsibilities and returns the mean log-likelihood per datapoint.
pub fn e_step(
    data: &TrainingData,
    gmm: &TpGmm,
    log_gamma: &mut DMatrix<f64>,
    iteration: usize,
) -> Result<f64, EmError> {
    let mut ws = EmWorkspace::new(data, gmm.components());
    let ll = ws.e_step(gmm, iteration)?;
    ws.log_responsibilities(log_gamma);
    Ok(ll)
}

/// EM for the TP-GMM from `init`. Each iteration is an E-step, which scores the current
/// parameters (`LL_n`), then an M-step; so the returned `log_likelihood` is that of the
/// parameters before the last M-step (pbdlib's, see [`EmFit`]). Stops at iteration `n` when
/// `n > min_iter` and (`LL_n - LL_{n-1} < tol` or `n == max_iter - 1`), pbdlib's rule.
/// `progress` sees every iteration and may cancel.
pub fn fit(
    data: &TrainingData,
    init: TpGmm,
    params: &EmParams,
    progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, EmError> {
    let threads = threads_for(data.samples(), init.components(), data.local.len());
    fit_with_threads(data, init, params, threads, progress)
}

/// [`fit`] on `threads` threads (at least one): the same model, to the bit, with any.
pub fn fit_with_threads(
    data: &TrainingData,
    init: TpGmm,
    params: &EmParams,
    threads: usize,
    mut progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
) -> Result<EmFit, EmError> {
    let mut ws = EmWorkspace::new(data, init.components());
    ws.set_threads(threads);
    iterate(init, params, &mut progress, |gmm, iteration| {
        let ll = ws.e_step(gmm, iteration)?;
        Ok((ll, ws.m_step(params.reg, gmm)))
    })
}

/// EM's loop around `step` (an E-step scoring `gmm`, then an M-step updating it, returning
/// the log-likelihood and the components re-seeded): pbdlib's stopping rule, `progress` at
/// every iteration (which may cancel), and the fit. The orientation's EM shares it.
pub(crate) fn iterate(
    mut gmm: TpGmm,
    params: &EmParams,
    mut progress: impl FnMut(&EmProgress) -> ControlFlow<()>,
    mut step: impl FnMut(&mut TpGmm, usize) -> Result<(f64, usize), EmError>,
) -> Result<EmFit, EmError> {
    let mut history: Vec<f64> = Vec::new();
    let mut reseeded = 0;
    for iteration in 1..=params.max_iter {
        let (ll, again) = step(&mut gmm, iteration)?;
        reseeded += again;
        history.push(ll);
        if progress(&EmProgress {
            iteration,
            log_likelihood: ll,
        })
        .is_break()
        {
            return Err(EmError::Cancelled { iteration });
        }
        if iteration > params.min_iter && history.len() >= 2 {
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
        converged: converged(&history, params),
        history,
        reseeded,
    })
}

/// Whether a run of [`fit`] with this `history` stopped on the stopping rule's gain (`LL_n -
/// LL_{n-1} < tol` after `min_iter`) rather than at the cap: at its last iteration n the loop
/// breaks on the gain, on `n == max_iter - 1` or at `max_iter`, so the run converged exactly
/// when the last gain is under `tol` there. From a model file's history and settings too.
pub fn converged(history: &[f64], params: &EmParams) -> bool {
    match history {
        [.., before, last] => history.len() > params.min_iter && last - before < params.tol,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn sample_data() -> (TrainingData, TpGmm) {
        let mut rng = Rng::seed(3);
        let n = 203; // not a multiple of the lanes: the remainder loops run too
        let local = (0..2)
            .map(|j| {
                DMatrix::from_fn(3, n, |r, c| {
                    if r == 0 {
                        c as f64 / n as f64
                    } else {
                        (j + 1) as f64 * rng.normal()
                    }
                })
            })
            .collect();
        let data = TrainingData {
            input_dim: 1,
            out_dim: 2,
            local,
            demo_lengths: vec![n],
        };
        let gmm = init_time_based(&data, 3, 1e-4).unwrap();
        (data, gmm)
    }

    #[test]
    fn wide_and_portable_kernels_agree() {
        let (data, gmm) = sample_data();
        let mut a = EmWorkspace::new(&data, 3);
        let mut b = EmWorkspace::new(&data, 3);
        let la = a.e_step(&gmm, 1).unwrap();
        let lb = b.e_step_portable(&gmm, 1).unwrap();
        assert!((la - lb).abs() < 1e-12, "{la} vs {lb}");
        let (mut ga, mut gb) = (gmm.clone(), gmm.clone());
        assert_eq!(a.m_step(1e-8, &mut ga), 0);
        assert_eq!(b.m_step_portable(1e-8, &mut gb), 0);
        for i in 0..3 {
            for j in 0..2 {
                assert!((&ga.mu[i][j] - &gb.mu[i][j]).amax() < 1e-12);
                assert!((&ga.sigma[i][j] - &gb.sigma[i][j]).amax() < 1e-12);
            }
        }
    }

    #[test]
    fn converged_says_whether_em_stopped_on_the_gain_or_at_the_cap() {
        let params = |min_iter, max_iter| EmParams {
            reg: 1e-8,
            tol: 1e-3,
            min_iter,
            max_iter,
        };
        assert!(converged(&[1.0, 1.5, 1.5005], &params(2, 100)));
        assert!(
            !converged(&[1.0, 1.5, 1.6], &params(2, 4)),
            "gaining at the cap"
        );
        assert!(
            !converged(&[1.0, 1.5, 1.5005], &params(3, 100)),
            "before min_iter"
        );
        assert!(
            !converged(&[1.0], &params(0, 1)),
            "one iteration has no gain"
        );
        // What `fit` reports: at the cap on the sample data, then given room, on the gain.
        let (data, gmm) = sample_data();
        let capped = fit(&data, gmm.clone(), &params(2, 4), |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
        let free = fit(&data, gmm, &params(2, 1000), |_| ControlFlow::Continue(())).unwrap();
        println!(
            "capped: {} iterations, last gain {:e}; free: {} iterations",
            capped.iterations,
            capped.history[3 - 1] - capped.history[3 - 2],
            free.iterations
        );
        assert_eq!((capped.iterations, capped.converged), (3, false));
        assert!(
            free.iterations < 999 && free.converged,
            "{}",
            free.iterations
        );
    }

    #[test]
    fn branch_free_exp_is_accurate() {
        let mut worst = 0.0f64;
        for k in 0..=200_000 {
            let x = -708.0 * k as f64 / 200_000.0;
            let (ours, std) = (exp_non_positive(x), x.exp());
            worst = worst.max(((ours - std) / std).abs());
        }
        assert!(worst < 4.0 * f64::EPSILON, "relative error {worst:e}");
        assert_eq!(exp_non_positive(-709.0), 0.0);
        assert_eq!(exp_non_positive(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp_non_positive(0.0), 1.0);
    }
}
