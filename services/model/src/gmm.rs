//! The task-parameterized Gaussian mixture: K components, each with one local Gaussian
//! `(Z^mu_ij, Z^Sigma_ij)` per candidate frame j, over `xi = [u; y]`.

use nalgebra::{DMatrix, DVector};

use crate::linalg::{cholesky_into, log_det_from_cholesky, mahalanobis_sq, NotPositiveDefinite};

/// `log(2 pi)`.
pub const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Parameters `{pi_i, Z^mu_ij, Z^Sigma_ij}` of a TP-GMM (eq. 4). With one identity frame this
/// is a plain GMM.
#[derive(Debug, Clone, PartialEq)]
pub struct TpGmm {
    /// pi_i, summing to 1.
    pub priors: Vec<f64>,
    /// `mu[i][j]`: Z^mu_ij (V).
    pub mu: Vec<Vec<DVector<f64>>>,
    /// `sigma[i][j]`: Z^Sigma_ij (V x V); (V + 3)² with orientation, the last three
    /// coordinates in the tangent space at `mu_q[i][j]`.
    pub sigma: Vec<Vec<DMatrix<f64>>>,
    /// `mu_q[i][j]`: the orientation mean, a unit quaternion `[x, y, z, w]`, for a skill with
    /// orientation (docs/method.md, item 12; the `orientation` module); `None` otherwise.
    pub mu_q: Option<Vec<Vec<[f64; 4]>>>,
    /// U: the first U dimensions of `xi` are the input.
    pub input_dim: usize,
}

impl TpGmm {
    /// K.
    pub fn components(&self) -> usize {
        self.priors.len()
    }
    /// P.
    pub fn frames(&self) -> usize {
        self.mu.first().map_or(0, Vec::len)
    }
    /// Whether the model learnt orientation too.
    pub fn has_orientation(&self) -> bool {
        self.mu_q.is_some()
    }
    /// V = U + D, the Euclidean dimensions.
    pub fn dim(&self) -> usize {
        self.mu
            .first()
            .and_then(|m| m.first())
            .map_or(0, |m| m.len())
    }
    /// D.
    pub fn out_dim(&self) -> usize {
        self.dim() - self.input_dim
    }
    /// The Gaussians over `[u; y]` alone: for a model with orientation, every covariance's
    /// Euclidean block (a marginal); otherwise the model itself.
    pub fn euclidean(&self) -> TpGmm {
        let v = self.dim();
        TpGmm {
            priors: self.priors.clone(),
            mu: self.mu.clone(),
            sigma: self
                .sigma
                .iter()
                .map(|c| {
                    c.iter()
                        .map(|s| s.view((0, 0), (v, v)).into_owned())
                        .collect()
                })
                .collect(),
            input_dim: self.input_dim,
            mu_q: None,
        }
    }
}

/// A Gaussian prepared for repeated density evaluation: its Cholesky factor and normaliser.
#[derive(Debug, Clone)]
pub struct PreparedGaussian {
    pub mean: DVector<f64>,
    pub chol: DMatrix<f64>,
    /// `-0.5 (log |Sigma| + V log 2 pi)`.
    pub log_norm: f64,
}

impl PreparedGaussian {
    pub fn new(mean: &DVector<f64>, sigma: &DMatrix<f64>) -> Result<Self, NotPositiveDefinite> {
        let v = mean.len();
        let mut chol = DMatrix::zeros(v, v);
        cholesky_into(sigma, &mut chol)?;
        let log_norm = -0.5 * (log_det_from_cholesky(&chol) + v as f64 * LN_2PI);
        Ok(PreparedGaussian {
            mean: mean.clone(),
            chol,
            log_norm,
        })
    }

    /// `log N(x | mean, Sigma)`; `diff` and `work` are scratch of length >= V.
    pub fn log_pdf(&self, x: &[f64], diff: &mut [f64], work: &mut [f64]) -> f64 {
        let v = self.mean.len();
        for k in 0..v {
            diff[k] = x[k] - self.mean[k];
        }
        self.log_norm - 0.5 * mahalanobis_sq(&self.chol, &diff[..v], work)
    }
}
