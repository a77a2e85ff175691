//! The real-time form of reproduction: a [`Reproducer`] holds every buffer it needs, redoes
//! the product of Gaussians (eq. 3) only when a frame changed, and then each [`Reproducer::tick`]
//! runs GMR (eq. 2), the gains and eq. (1) without touching the heap.
//!
//! Budget (K = 6, P = 3, D = 3, a frame changed every tick): about a microsecond on the
//! fixed-size path ([`fixed`], for one input and D <= 3 with constant gains), a few on the
//! dynamic one; see `skill bench` and docs/benchmarks.md for measured figures.

use nalgebra::{DMatrix, DVector};

use crate::ds::acceleration;
use crate::frame::Frame;
use crate::gmm::TpGmm;
use crate::gmr::{CovarianceForm, Gmr};
use crate::linalg::{
    add_scaled, cholesky_in_place, log_det_from_cholesky, weights_from_logs, NotPositiveDefinite,
    Singular,
};
use crate::orientation::{
    rotation_quaternion, NotARotation, OrientationCommand, OrientationTick, Recipe,
};
use crate::product::{FrameInverse, FullFrame, LocalInformation, Product};
use crate::stiffness::{Stiffness, StiffnessWorkspace};

mod fixed;
use fixed::Fixed;

/// A Gauss–Newton iteration of the orientation (product or GMR) whose last step within its
/// budget is larger than this (rad) has not converged: the tick fails, and the loop holds.
pub const NOT_CONVERGED: f64 = 1e-6;

/// Regularisation added to the GMR covariance (docs/formats.md: `+ 1e-8 I`).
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
    #[error("frame {frame}: {error}")]
    FrameNotRotation { frame: usize, error: NotARotation },
    #[error("the hand's orientation: {0}")]
    Orientation(String),
    #[error("the orientation's {what} did not converge within its budget of {steps} Gauss–Newton steps (last step {residual:.1e} rad)")]
    NotConverged {
        what: &'static str,
        steps: usize,
        residual: f64,
    },
    #[error("A of frame {frame} is not invertible ({source})")]
    FrameSingular { frame: usize, source: Singular },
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
    /// r_jd (P x D): the relevance of frame j along world axis d, each column summing to 1
    /// (docs/method.md, item 8b; zeros when relevance is off).
    pub relevance_axes: DMatrix<f64>,
    /// GMR activation weights h_i, summing to 1.
    pub activations: DVector<f64>,
}

/// DS-GMR reproduction with every buffer allocated up front.
#[derive(Debug, Clone)]
pub struct Reproducer {
    gmm: TpGmm,
    options: ReproducerOptions,
    /// Each component's local Gaussians in information form (fixed per model).
    local: Vec<LocalInformation>,
    frames: Vec<FullFrame>,
    /// Each frame's inverse, prepared when the frame is set (so a singular `A` is refused
    /// there and the previous pose stays).
    frame_inverse: Vec<FrameInverse>,
    /// A pose being set, and its inverse: swapped in only once the inverse exists.
    candidate: FullFrame,
    candidate_inverse: FrameInverse,
    situation_stale: bool,
    /// Frame j changed since its terms of eq. (3) were computed.
    frame_moved: Vec<bool>,
    /// `frame_precision[i][j]`, `frame_info[i][j]`: component i's term of eq. (3) for frame j
    /// in the current situation ([`Product::frame_terms`]).
    frame_precision: Vec<Vec<DMatrix<f64>>>,
    frame_info: Vec<Vec<DVector<f64>>>,
    product: Product,
    world_mu: Vec<DVector<f64>>,
    world_sigma: Vec<DMatrix<f64>>,
    gmr: Gmr,
    /// One GMR per frame over that frame's local Gaussians, for the relevance: with the input
    /// block of every frame the identity, the activations do not depend on the frame's pose and
    /// the world conditional covariance is `A S_ij A^T`, so only `log |det A_j|` changes.
    frame_gmr: Vec<Gmr>,
    frame_cov: DMatrix<f64>,
    frame_log_precision: Vec<f64>,
    stiffness: StiffnessWorkspace,
    command: Command,
    /// The orientation half of the tick, for a model with orientation (docs/method.md, item 12).
    orientation: Option<OrientationTick>,
    /// The fixed-size tick, for a model small enough ([`Fixed::for_model`]); then the dynamic
    /// buffers above serve the relevance and `world_gaussians` only.
    fixed: Option<Fixed>,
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
        let orientation = gmm
            .has_orientation()
            .then(|| OrientationTick::new(gmm, Recipe::DEFAULT));
        // The position's path runs on the [u; y] marginal; with orientation the product that
        // feeds it is the manifold's (update_situation).
        let gmm = &gmm.euclidean();
        let fixed = Fixed::for_model(gmm, options.stiffness, orientation.is_some())?;
        let (k, p, v, u) = (gmm.components(), gmm.frames(), gmm.dim(), gmm.input_dim);
        let d = v - u;
        let local = (0..k)
            .map(|i| {
                LocalInformation::new(&gmm.mu[i], &gmm.sigma[i]).map_err(|(frame, source)| {
                    ReproducerError::Degenerate {
                        component: i,
                        frame,
                        source,
                    }
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut frame_gmr = vec![Gmr::with_leading_input(k, u, v); p];
        for (j, g) in frame_gmr.iter_mut().enumerate() {
            let mu: Vec<DVector<f64>> = gmm.mu.iter().map(|c| c[j].clone()).collect();
            let sigma: Vec<DMatrix<f64>> = gmm.sigma.iter().map(|c| c[j].clone()).collect();
            g.set_components(&gmm.priors, &mu, &sigma)
                .map_err(|(component, source)| ReproducerError::Degenerate {
                    component,
                    frame: j,
                    source,
                })?;
        }
        Ok(Reproducer {
            gmm: gmm.clone(),
            options,
            local,
            frames: vec![FullFrame::identity(u, d); p],
            frame_inverse: vec![FrameInverse::new(v); p],
            candidate: FullFrame::identity(u, d),
            candidate_inverse: FrameInverse::new(v),
            situation_stale: true,
            frame_moved: vec![true; p],
            frame_precision: vec![vec![DMatrix::zeros(v, v); p]; k],
            frame_info: vec![vec![DVector::zeros(v); p]; k],
            product: Product::new(v),
            world_mu: vec![DVector::zeros(v); k],
            world_sigma: vec![DMatrix::zeros(v, v); k],
            gmr: Gmr::with_leading_input(k, u, v),
            frame_gmr,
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
                relevance_axes: DMatrix::zeros(p, d),
                activations: DVector::zeros(k),
            },
            orientation,
            fixed,
        })
    }

    /// Runs every later tick on the dynamic path, even for a model the fixed-size tick fits
    /// (to compare the two, and to time them side by side).
    pub fn use_dynamic_tick(&mut self) {
        self.fixed = None;
        self.frame_moved.fill(true);
        self.situation_stale = true;
    }

    /// Which tick this reproducer runs: `"fixed V=N"` or `"dynamic"`.
    pub fn tick_path(&self) -> String {
        match &self.fixed {
            Some(f) => format!("fixed V={}", f.dim()),
            None => "dynamic".into(),
        }
    }

    pub fn gmm(&self) -> &TpGmm {
        &self.gmm
    }

    pub fn options(&self) -> &ReproducerOptions {
        &self.options
    }

    /// Computes the frame relevance at the next ticks or not: it is read by telemetry, not by
    /// the command, so a loop computes it only on the ticks it reports.
    pub fn set_relevance(&mut self, on: bool) {
        self.options.relevance = on;
    }

    /// Sets frame j to `frame` (acting on the attractor). A non-finite or singular `A` is
    /// refused and frame j keeps its previous pose: the situation stays one the product of
    /// eq. (3) can be computed in, so that one bad pose cannot stop every later tick.
    /// Allocation-free.
    pub fn set_frame(&mut self, j: usize, frame: &Frame) -> Result<(), ReproducerError> {
        let d = self.gmm.out_dim();
        let (a, b) = (frame.a.as_slice(), frame.b.as_slice());
        self.check_pose(j, a, frame.a.shape() == (d, d), b)?;
        self.candidate.set(frame);
        self.accept_candidate(j)
    }

    /// Sets frame j from a row-major `A` (D*D entries) and `b` (D), refusing it as
    /// [`Reproducer::set_frame`] does. Allocation-free; the product is redone at the next tick.
    pub fn set_frame_rows(
        &mut self,
        j: usize,
        a_row_major: &[f64],
        b: &[f64],
    ) -> Result<(), ReproducerError> {
        let d = self.gmm.out_dim();
        self.check_pose(j, a_row_major, a_row_major.len() == d * d, b)?;
        self.candidate.set_rows(a_row_major, b);
        self.accept_candidate(j)
    }

    /// Refuses a pose for frame j unless the frame exists, `A` is D x D (`a_square`; `a` its
    /// entries in any order), `b` has D entries, and all are finite.
    fn check_pose(
        &self,
        j: usize,
        a: &[f64],
        a_square: bool,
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
        if !a_square || b.len() != d {
            return Err(ReproducerError::FrameShape {
                frame: j,
                expected: d * d,
                dim: d,
                a: a.len(),
                b: b.len(),
            });
        }
        if a.iter().chain(b).any(|v| !v.is_finite()) {
            return Err(ReproducerError::FrameNotFinite { frame: j });
        }
        Ok(())
    }

    /// Makes the candidate pose frame j if its `A` can be inverted (the candidate's input block
    /// is the identity, as every frame's); otherwise frame j is left as it was.
    fn accept_candidate(&mut self, j: usize) -> Result<(), ReproducerError> {
        let q_a = match &self.orientation {
            Some(_) => Some(self.candidate_rotation(j)?),
            None => None,
        };
        self.candidate_inverse
            .set(&self.candidate)
            .map_err(|source| ReproducerError::FrameSingular { frame: j, source })?;
        std::mem::swap(&mut self.frames[j], &mut self.candidate);
        std::mem::swap(&mut self.frame_inverse[j], &mut self.candidate_inverse);
        if let Some(f) = &mut self.fixed {
            f.set_frame(j, &self.frames[j].a, &self.frame_inverse[j]);
        }
        if let (Some(o), Some(q_a)) = (&mut self.orientation, q_a) {
            let (u, d) = (self.gmm.input_dim, self.gmm.out_dim());
            let f = &self.frames[j];
            o.set_frame(j, f.a.view((u, u), (d, d)), f.b.rows(u, d), q_a);
        }
        self.frame_moved[j] = true;
        self.situation_stale = true;
        Ok(())
    }

    /// The candidate pose's rotation (frame j), which a model with orientation needs its `A`
    /// to be. Allocation-free.
    fn candidate_rotation(&self, j: usize) -> Result<[f64; 4], ReproducerError> {
        let (u, d) = (self.gmm.input_dim, self.gmm.out_dim());
        if d != 3 {
            return Err(ReproducerError::FrameNotRotation {
                frame: j,
                error: NotARotation::Dim { dim: d },
            });
        }
        let a = &self.candidate.a;
        let m = [0, 1, 2, 3, 4, 5, 6, 7, 8].map(|k| a[(u + k / 3, u + k % 3)]);
        rotation_quaternion(&m)
            .map_err(|error| ReproducerError::FrameNotRotation { frame: j, error })
    }

    /// Redoes eq. (3) and the GMR constants for the current frames, if any changed.
    pub fn update_situation(&mut self) -> Result<(), ReproducerError> {
        if !self.situation_stale {
            return Ok(());
        }
        if let Some(o) = &mut self.orientation {
            // The manifold's product; the position's GMR takes its [u; y] block.
            o.update_situation().map_err(|(component, source)| {
                ReproducerError::DegenerateProduct { component, source }
            })?;
            let v = self.gmm.dim();
            for (i, g) in o.world().iter().enumerate() {
                self.world_mu[i].copy_from(&g.mean);
                self.world_sigma[i].copy_from(&g.sigma.view((0, 0), (v, v)));
            }
            self.frame_moved.fill(false);
            return self.set_gmr_constants();
        }
        if let Some(f) = &mut self.fixed {
            f.update_situation(&self.frame_moved)?;
            self.frame_moved.fill(false);
            self.situation_stale = false;
            return Ok(());
        }
        let single_frame = self.frames.len() == 1;
        for i in 0..self.gmm.components() {
            if single_frame {
                // One frame: the projected Gaussian itself, without the round trip through
                // precisions (exact to rounding, as pbdlib).
                self.product.project(
                    &self.frames[0],
                    &self.gmm.mu[i][0],
                    &self.gmm.sigma[i][0],
                    &mut self.world_mu[i],
                    &mut self.world_sigma[i],
                );
                continue;
            }
            for (j, moved) in self.frame_moved.iter().enumerate() {
                if *moved {
                    self.product.frame_terms(
                        &self.local[i].precision[j],
                        &self.local[i].info[j],
                        &self.frame_inverse[j],
                        &mut self.frame_precision[i][j],
                        &mut self.frame_info[i][j],
                    );
                }
            }
            self.product
                .combine(
                    &self.frame_precision[i],
                    &self.frame_info[i],
                    &mut self.world_mu[i],
                    &mut self.world_sigma[i],
                )
                .map_err(|source| ReproducerError::DegenerateProduct {
                    component: i,
                    source,
                })?;
        }
        self.frame_moved.fill(false);
        self.set_gmr_constants()
    }

    /// GMR's constants (and the variable stiffness' bounds) from the world Gaussians.
    fn set_gmr_constants(&mut self) -> Result<(), ReproducerError> {
        self.gmr
            .set_components(&self.gmm.priors, &self.world_mu, &self.world_sigma)
            .map_err(|(component, source)| ReproducerError::DegenerateProduct {
                component,
                source,
            })?;
        if let Stiffness::Variable { .. } = self.options.stiffness {
            self.stiffness
                .update_bounds(self.gmr.conditional_covariances());
        }
        self.situation_stale = false;
        Ok(())
    }

    /// Frame j's conditional covariance at input `u` in its local coordinates,
    /// `sum_i h_ij S^local_ij`, into `frame_cov`; the world one is `C_j = A_j (..) A_j^T`.
    fn local_conditional_covariance(&mut self, j: usize, u: &[f64]) {
        self.frame_gmr[j].update_activations(u);
        self.frame_cov.fill(0.0);
        let gmr = &self.frame_gmr[j];
        for (h, s) in gmr.activations().iter().zip(gmr.conditional_covariances()) {
            add_scaled(&mut self.frame_cov, s, *h);
        }
    }

    /// Frame relevance (Fig. 5, docs/method.md, items 8 and 8b) at input `u`: per frame j,
    /// `C_j = sum_i h_ij S_ij` from that frame's world-projected Gaussians alone;
    /// `r_j = |C_j^-1| / sum_k |C_k^-1|`, with `|C_j| = |A_j|^2 |sum_i h_ij S^local_ij|`, and per
    /// world axis d `r_jd = ((C_j)_dd)^-1 / sum_k ((C_k)_dd)^-1`, with
    /// `(C_j)_dd = a_d^T (sum_i h_ij S^local_ij) a_d`, `a_d^T` row d of `A_j`.
    fn relevance(&mut self, u: &[f64]) {
        let p = self.frame_gmr.len();
        let d = self.gmm.out_dim();
        let offset = self.gmm.input_dim;
        for j in 0..p {
            self.local_conditional_covariance(j, u);
            let a = self.frames[j].a.view((offset, offset), (d, d));
            for axis in 0..d {
                let mut c_dd = 0.0;
                for r in 0..d {
                    for c in 0..d {
                        c_dd += a[(axis, r)] * self.frame_cov[(r, c)] * a[(axis, c)];
                    }
                }
                // A precision: 0 for a degenerate (non-positive) variance, which never wins.
                self.command.relevance_axes[(j, axis)] = if c_dd > 0.0 { 1.0 / c_dd } else { 0.0 };
            }
            self.frame_log_precision[j] = match cholesky_in_place(&mut self.frame_cov) {
                Ok(()) => {
                    -log_det_from_cholesky(&self.frame_cov)
                        - 2.0 * self.frame_inverse[j].log_abs_det
                }
                Err(_) => f64::NEG_INFINITY,
            };
        }
        if let Some(o) = &mut self.orientation {
            for (j, g) in self.frame_gmr.iter().enumerate() {
                o.frame_relevance(j, g.activations());
            }
            o.finish_relevance();
        }
        weights_from_logs(
            &self.frame_log_precision,
            self.command.relevance.as_mut_slice(),
        );
        for mut column in self.command.relevance_axes.column_iter_mut() {
            let total: f64 = column.iter().sum();
            if total > 0.0 && total.is_finite() {
                column /= total;
            } else {
                column.fill(1.0 / p as f64);
            }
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
        if let (Some(f), Stiffness::Constant { kp, kv }) = (&mut self.fixed, self.options.stiffness)
        {
            let gmr = (self.options.covariance, self.options.gmr_reg);
            f.tick(u[0], (x, dx), gmr, (kp, kv), &mut self.command);
            if self.options.relevance {
                self.relevance(u);
            }
            return Ok(&self.command);
        }
        let c = &mut self.command;
        self.gmr.predict(
            u,
            self.options.covariance,
            self.options.gmr_reg,
            &mut c.attractor,
            &mut c.attractor_cov,
        );
        c.activations
            .as_mut_slice()
            .copy_from_slice(self.gmr.activations());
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

    /// [`Reproducer::tick`] for a model with orientation, from the hand's measured orientation
    /// `q` (`[x, y, z, w]`, within 1 % of unit norm) and angular velocity `omega` (world frame):
    /// then [`Reproducer::orientation_command`] holds q̂, its covariance, the rotational gains
    /// and the angular acceleration. Allocation-free.
    pub fn tick_oriented(
        &mut self,
        u: &[f64],
        x: &[f64],
        dx: &[f64],
        q: [f64; 4],
        omega: [f64; 3],
    ) -> Result<&Command, ReproducerError> {
        let Some(q) = skillspring_proto::quat::normalised(q) else {
            return Err(ReproducerError::Orientation(
                "q is not a unit quaternion within 1 %".into(),
            ));
        };
        check_input("omega", &omega, 3)?;
        self.tick(u, x, dx)?;
        let (stiffness, reg) = (self.options.stiffness, self.options.gmr_reg);
        if let Some(o) = &mut self.orientation {
            let c = o.tick(u, q, omega, stiffness, reg);
            for (what, steps, residual) in [
                ("product", c.product_steps, c.product_residual),
                ("GMR", c.gmr_steps, c.gmr_residual),
            ] {
                if residual.is_nan() || residual > NOT_CONVERGED {
                    return Err(ReproducerError::NotConverged {
                        what,
                        steps,
                        residual,
                    });
                }
            }
        }
        Ok(&self.command)
    }

    /// The orientation part of the last [`Reproducer::tick_oriented`], for a model with
    /// orientation.
    pub fn orientation_command(&self) -> Option<&OrientationCommand> {
        self.orientation.as_ref().map(OrientationTick::command)
    }

    /// The last command, with its orientation part for a model with orientation.
    pub fn last(&self) -> (&Command, Option<&OrientationCommand>) {
        (&self.command, self.orientation_command())
    }

    /// Whether the model learnt orientation.
    pub fn has_orientation(&self) -> bool {
        self.orientation.is_some()
    }

    /// The last command.
    pub fn command(&self) -> &Command {
        &self.command
    }

    /// The world-frame Gaussians `(mu_i, Sigma_i)` of the current situation (eq. 3).
    pub fn world_gaussians(&mut self) -> Result<WorldGaussians<'_>, ReproducerError> {
        self.update_situation()?;
        if let Some(f) = &self.fixed {
            f.world_into(&mut self.world_mu, &mut self.world_sigma);
        }
        Ok((&self.world_mu, &self.world_sigma))
    }
}

/// World-frame Gaussians of the current situation: the means `mu_i` and covariances `Sigma_i`.
pub type WorldGaussians<'a> = (&'a [DVector<f64>], &'a [DMatrix<f64>]);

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

#[cfg(test)]
mod tests;
