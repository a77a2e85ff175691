//! The real-time form of reproduction: a [`Reproducer`] holds every buffer it needs, redoes
//! the product of Gaussians (eq. 3) only when a frame changed, and then each [`Reproducer::tick`]
//! runs GMR (eq. 2), the gains and eq. (1) without touching the heap.
//!
//! Budget (K = 6, P = 3, D = 3, a frame changed every tick): a few microseconds; see
//! `skill bench` and the README for measured figures.

use nalgebra::{DMatrix, DVector};

use crate::ds::acceleration;
use crate::frame::Frame;
use crate::gmm::TpGmm;
use crate::gmr::{CovarianceForm, Gmr};
use crate::linalg::{cholesky_in_place, log_det_from_cholesky, NotPositiveDefinite};
use crate::product::{FullFrame, Product};
use crate::stiffness::{Stiffness, StiffnessWorkspace};

/// Regularisation added to the GMR covariance (FORMATS.md: `+ 1e-8 I`).
pub const GMR_REG: f64 = 1e-8;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReproducerError {
    #[error("frame {frame} does not exist: the model has {frames}")]
    NoSuchFrame { frame: usize, frames: usize },
    #[error("frame {frame}: A needs {expected} entries (row-major) and b {dim}, got {a} and {b}")]
    FrameShape {
        frame: usize,
        expected: usize,
        dim: usize,
        a: usize,
        b: usize,
    },
    #[error("frame {frame} holds a non-finite number")]
    FrameNotFinite { frame: usize },
    #[error("component {component} in frame {frame} is degenerate in this situation ({source}); is A of frame {frame} invertible?")]
    Degenerate {
        component: usize,
        frame: usize,
        source: NotPositiveDefinite,
    },
    #[error(
        "the product of component {component}'s Gaussians is not positive definite ({source})"
    )]
    DegenerateProduct {
        component: usize,
        source: NotPositiveDefinite,
    },
    #[error("{field} has {got} entries, {expected} expected")]
    Shape {
        field: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("{field} holds a non-finite number")]
    NotFinite { field: &'static str },
    #[error("stiffness bounds must satisfy 0 < kp_min <= kp_max, got [{kp_min}, {kp_max}]")]
    StiffnessBounds { kp_min: f64, kp_max: f64 },
    #[error("gains must be finite and >= 0, got kp {kp}, kv {kv}")]
    Gains { kp: f64, kv: f64 },
}

/// How a [`Reproducer`] turns the GMR estimate into a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReproducerOptions {
    pub stiffness: Stiffness,
    pub covariance: CovarianceForm,
    /// Added to the GMR covariance.
    pub gmr_reg: f64,
    /// Compute the frame relevance every tick (Fig. 5).
    pub relevance: bool,
}

impl ReproducerOptions {
    /// Constant gains, moment-matched covariance, relevance on.
    pub fn constant(kp: f64, kv: f64) -> Self {
        ReproducerOptions {
            stiffness: Stiffness::Constant { kp, kv },
            covariance: CovarianceForm::MomentMatched,
            gmr_reg: GMR_REG,
            relevance: true,
        }
    }
}

/// One tick's output.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// y_hat.
    pub attractor: DVector<f64>,
    pub attractor_cov: DMatrix<f64>,
    /// K^P and K^V used.
    pub kp: DMatrix<f64>,
    pub kv: DMatrix<f64>,
    /// Desired acceleration, eq. (1).
    pub ddx: DVector<f64>,
    /// r_j, summing to 1 (zeros when relevance is off).
    pub relevance: DVector<f64>,
}

/// DS-GMR reproduction with every buffer allocated up front.
#[derive(Debug, Clone)]
pub struct Reproducer {
    gmm: TpGmm,
    options: ReproducerOptions,
    frames: Vec<FullFrame>,
    frames_changed: bool,
    product: Product,
    /// `projected_mu[i][j]`: component i's Gaussian of frame j in the world.
    projected_mu: Vec<Vec<DVector<f64>>>,
    projected_sigma: Vec<Vec<DMatrix<f64>>>,
    world_mu: Vec<DVector<f64>>,
    world_sigma: Vec<DMatrix<f64>>,
    gmr: Gmr,
    /// One GMR per frame over that frame's projected Gaussians alone, for the relevance.
    frame_gmr: Vec<Gmr>,
    frame_mu: Vec<DVector<f64>>,
    frame_sigma: Vec<DMatrix<f64>>,
    frame_cov: DMatrix<f64>,
    frame_log_precision: Vec<f64>,
    stiffness: StiffnessWorkspace,
    command: Command,
}

impl Reproducer {
    /// Prepares a reproducer for `gmm`; all frames start as the identity.
    pub fn new(gmm: &TpGmm, options: ReproducerOptions) -> Result<Self, ReproducerError> {
        match options.stiffness {
            Stiffness::Constant { kp, kv } => {
                if !(kp >= 0.0 && kv >= 0.0 && kp.is_finite() && kv.is_finite()) {
                    return Err(ReproducerError::Gains { kp, kv });
                }
            }
            Stiffness::Variable { kp_min, kp_max } => {
                if !(kp_min > 0.0 && kp_min <= kp_max && kp_max.is_finite()) {
                    return Err(ReproducerError::StiffnessBounds { kp_min, kp_max });
                }
            }
        }
        let (k, p, v, u) = (gmm.components(), gmm.frames(), gmm.dim(), gmm.input_dim);
        let d = v - u;
        Ok(Reproducer {
            gmm: gmm.clone(),
            options,
            frames: vec![FullFrame::identity(u, d); p],
            frames_changed: true,
            product: Product::new(v),
            projected_mu: vec![vec![DVector::zeros(v); p]; k],
            projected_sigma: vec![vec![DMatrix::zeros(v, v); p]; k],
            world_mu: vec![DVector::zeros(v); k],
            world_sigma: vec![DMatrix::zeros(v, v); k],
            gmr: Gmr::with_leading_input(k, u, v),
            frame_gmr: vec![Gmr::with_leading_input(k, u, v); p],
            frame_mu: vec![DVector::zeros(v); k],
            frame_sigma: vec![DMatrix::zeros(v, v); k],
            frame_cov: DMatrix::zeros(d, d),
            frame_log_precision: vec![0.0; p],
            stiffness: StiffnessWorkspace::new(d),
            command: Command {
                attractor: DVector::zeros(d),
                attractor_cov: DMatrix::zeros(d, d),
                kp: DMatrix::zeros(d, d),
                kv: DMatrix::zeros(d, d),
                ddx: DVector::zeros(d),
                relevance: DVector::zeros(p),
            },
        })
    }

    pub fn gmm(&self) -> &TpGmm {
        &self.gmm
    }

    pub fn options(&self) -> &ReproducerOptions {
        &self.options
    }

    /// Sets frame j to `frame` (acting on the attractor). Allocation-free.
    pub fn set_frame(&mut self, j: usize, frame: &Frame) -> Result<(), ReproducerError> {
        let p = self.frames.len();
        if j >= p {
            return Err(ReproducerError::NoSuchFrame {
                frame: j,
                frames: p,
            });
        }
        let d = self.gmm.out_dim();
        if frame.a.nrows() != d || frame.a.ncols() != d || frame.b.len() != d {
            return Err(ReproducerError::FrameShape {
                frame: j,
                expected: d * d,
                dim: d,
                a: frame.a.len(),
                b: frame.b.len(),
            });
        }
        if frame.a.iter().chain(frame.b.iter()).any(|v| !v.is_finite()) {
            return Err(ReproducerError::FrameNotFinite { frame: j });
        }
        self.frames[j].set(frame);
        self.frames_changed = true;
        Ok(())
    }

    /// Sets frame j from a row-major `A` (D*D entries) and `b` (D). Allocation-free; the
    /// product is redone at the next tick.
    pub fn set_frame_rows(
        &mut self,
        j: usize,
        a_row_major: &[f64],
        b: &[f64],
    ) -> Result<(), ReproducerError> {
        let p = self.frames.len();
        if j >= p {
            return Err(ReproducerError::NoSuchFrame {
                frame: j,
                frames: p,
            });
        }
        let d = self.gmm.out_dim();
        if a_row_major.len() != d * d || b.len() != d {
            return Err(ReproducerError::FrameShape {
                frame: j,
                expected: d * d,
                dim: d,
                a: a_row_major.len(),
                b: b.len(),
            });
        }
        if a_row_major.iter().chain(b).any(|v| !v.is_finite()) {
            return Err(ReproducerError::FrameNotFinite { frame: j });
        }
        self.frames[j].set_rows(a_row_major, b);
        self.frames_changed = true;
        Ok(())
    }

    /// Redoes eq. (3) and the GMR constants for the current frames, if any changed.
    pub fn update_situation(&mut self) -> Result<(), ReproducerError> {
        if !self.frames_changed {
            return Ok(());
        }
        let (k, p) = (self.gmm.components(), self.gmm.frames());
        for i in 0..k {
            for j in 0..p {
                self.product.project(
                    &self.frames[j],
                    &self.gmm.mu[i][j],
                    &self.gmm.sigma[i][j],
                    &mut self.projected_mu[i][j],
                    &mut self.projected_sigma[i][j],
                );
            }
            self.product
                .multiply(
                    &self.projected_mu[i],
                    &self.projected_sigma[i],
                    &mut self.world_mu[i],
                    &mut self.world_sigma[i],
                )
                .map_err(|(j, source)| {
                    if j < p {
                        ReproducerError::Degenerate {
                            component: i,
                            frame: j,
                            source,
                        }
                    } else {
                        ReproducerError::DegenerateProduct {
                            component: i,
                            source,
                        }
                    }
                })?;
        }
        self.gmr
            .set_components(&self.gmm.priors, &self.world_mu, &self.world_sigma)
            .map_err(|(component, source)| ReproducerError::DegenerateProduct {
                component,
                source,
            })?;
        if self.options.relevance {
            for j in 0..p {
                for i in 0..k {
                    self.frame_mu[i].copy_from(&self.projected_mu[i][j]);
                    self.frame_sigma[i].copy_from(&self.projected_sigma[i][j]);
                }
                self.frame_gmr[j]
                    .set_components(&self.gmm.priors, &self.frame_mu, &self.frame_sigma)
                    .map_err(|(component, source)| ReproducerError::Degenerate {
                        component,
                        frame: j,
                        source,
                    })?;
            }
        }
        if let Stiffness::Variable { .. } = self.options.stiffness {
            self.stiffness
                .update_bounds(self.gmr.conditional_covariances());
        }
        self.frames_changed = false;
        Ok(())
    }

    /// Frame relevance (Fig. 5, METHOD.md item 8) at input `u`: per frame j,
    /// `C_j = sum_i h_ij S_ij` from that frame's Gaussians alone, `r_j = |C_j^-1| / sum_k |C_k^-1|`.
    fn relevance(&mut self, u: &[f64]) {
        let p = self.frame_gmr.len();
        for j in 0..p {
            self.frame_gmr[j].update_activations(u);
            self.frame_cov.fill(0.0);
            let gmr = &self.frame_gmr[j];
            for (h, s) in gmr.activations().iter().zip(gmr.conditional_covariances()) {
                crate::linalg::add_scaled(&mut self.frame_cov, s, *h);
            }
            self.frame_log_precision[j] = match cholesky_in_place(&mut self.frame_cov) {
                Ok(()) => -log_det_from_cholesky(&self.frame_cov),
                Err(_) => f64::NEG_INFINITY,
            };
        }
        let lse = crate::linalg::log_sum_exp(&self.frame_log_precision);
        for j in 0..p {
            self.command.relevance[j] = if lse.is_finite() {
                (self.frame_log_precision[j] - lse).exp()
            } else {
                1.0 / p as f64
            };
        }
    }

    /// One control tick at input `u` from the measured state `(x, dx)`: GMR attractor and
    /// covariance, gains, and the acceleration of eq. (1). Allocation-free.
    pub fn tick(&mut self, u: &[f64], x: &[f64], dx: &[f64]) -> Result<&Command, ReproducerError> {
        let d = self.gmm.out_dim();
        check_input("u", u, self.gmm.input_dim)?;
        check_input("x", x, d)?;
        check_input("dx", dx, d)?;
        self.update_situation()?;
        let c = &mut self.command;
        self.gmr.predict(
            u,
            self.options.covariance,
            self.options.gmr_reg,
            &mut c.attractor,
            &mut c.attractor_cov,
        );
        self.stiffness.gains(
            self.options.stiffness,
            &c.attractor_cov,
            &mut c.kp,
            &mut c.kv,
        );
        acceleration(&c.kp, &c.kv, &c.attractor, x, dx, &mut c.ddx);
        if self.options.relevance {
            self.relevance(u);
        }
        Ok(&self.command)
    }

    /// The last command.
    pub fn command(&self) -> &Command {
        &self.command
    }

    /// The world-frame Gaussians `(mu_i, Sigma_i)` of the current situation (eq. 3).
    pub fn world_gaussians(
        &mut self,
    ) -> Result<(&[DVector<f64>], &[DMatrix<f64>]), ReproducerError> {
        self.update_situation()?;
        Ok((&self.world_mu, &self.world_sigma))
    }
}

fn check_input(field: &'static str, v: &[f64], expected: usize) -> Result<(), ReproducerError> {
    if v.len() != expected {
        return Err(ReproducerError::Shape {
            field,
            got: v.len(),
            expected,
        });
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(ReproducerError::NotFinite { field });
    }
    Ok(())
}
