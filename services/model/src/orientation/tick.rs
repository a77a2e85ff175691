//! The orientation half of a real-time tick (docs/method.md, item 12): the product of each
//! component's Gaussians on the manifold when a frame moved, then GMR to the orientation
//! attractor q̂, the rotational gains, and the orientation spring's angular acceleration
//! `K_o^P · 2 Log(q̂ ⊗ q⁻¹) − K_o^V ω` (world frame). Allocation-free after `new`, with a fixed
//! Gauss–Newton budget whose last step is reported.

use nalgebra::{DMatrix, DMatrixView, DVector, DVectorView};
use skillspring_proto::quat;

use super::{
    rotation_quaternion, ManifoldGaussian, ManifoldGmr, NotARotation, OrientedFrame, Product,
    Recipe,
};
use crate::gmm::TpGmm;
use crate::linalg::{
    cholesky_in_place, log_det_from_cholesky, weights_from_logs, NotPositiveDefinite,
};
use crate::stiffness::{Stiffness, StiffnessWorkspace};

/// The orientation part of one tick's command.
#[derive(Debug, Clone, PartialEq)]
pub struct OrientationCommand {
    /// q̂, the orientation attractor `[x, y, z, w]`.
    pub attractor: [f64; 4],
    /// Its covariance in the tangent space at q̂ (3 x 3).
    pub cov: DMatrix<f64>,
    /// K_o^P and K_o^V (3 x 3).
    pub kp: DMatrix<f64>,
    pub kv: DMatrix<f64>,
    /// The commanded angular acceleration (world frame, rad/s²).
    pub angular_acceleration: [f64; 3],
    /// The last Gauss–Newton step of this tick's GMR, and of the last product (the largest
    /// over components), with their step counts: the convergence residuals for telemetry.
    pub gmr_residual: f64,
    pub gmr_steps: usize,
    pub product_residual: f64,
    pub product_steps: usize,
    /// The relevance of each frame for the orientation (P, summing to 1), as item 8 gives it
    /// for the position: `r_j ∝ |Σ_i h_ij S^o_ij|⁻¹`, `S^o_ij` the orientation's conditional
    /// covariance in frame j (in body coordinates, which a frame's rotation leaves alone).
    pub relevance: DVector<f64>,
}

/// What the orientation tick keeps between ticks.
#[derive(Debug, Clone)]
pub struct OrientationTick {
    gmm: TpGmm,
    recipe: Recipe,
    frames: Vec<OrientedFrame>,
    product: Product,
    world: Vec<ManifoldGaussian>,
    gmr: ManifoldGmr,
    stiffness: StiffnessWorkspace,
    orientation_cond: Vec<DMatrix<f64>>,
    /// `local_cond[i][j]`: S^o_ij, the orientation block of component i's local Gaussian in
    /// frame j conditioned on the input (fixed per model), and scratch for their mixture.
    local_cond: Vec<Vec<DMatrix<f64>>>,
    mixture: DMatrix<f64>,
    log_precision: Vec<f64>,
    /// The products exist: the next starts at them.
    warm: bool,
    command: OrientationCommand,
}

impl OrientationTick {
    /// For a model with orientation; every frame starts as the identity.
    pub fn new(gmm: &TpGmm, recipe: Recipe) -> Self {
        let (k, p, u) = (gmm.components(), gmm.frames(), gmm.input_dim);
        let d = gmm.out_dim();
        let identity = OrientedFrame {
            a: DMatrix::identity(d, d),
            b: DVector::zeros(d),
            q: quat::IDENTITY,
        };
        OrientationTick {
            gmm: gmm.clone(),
            recipe: recipe.reproduction(),
            frames: vec![identity; p],
            product: Product::new(u, d, p),
            world: vec![ManifoldGaussian::zeros(u + d); k],
            gmr: ManifoldGmr::new(k, u, d),
            stiffness: StiffnessWorkspace::new(3),
            orientation_cond: vec![DMatrix::zeros(3, 3); k],
            local_cond: gmm
                .sigma
                .iter()
                .map(|frames| {
                    frames
                        .iter()
                        .map(|s| conditional_orientation(s, u))
                        .collect()
                })
                .collect(),
            mixture: DMatrix::zeros(3, 3),
            log_precision: vec![0.0; p],
            warm: false,
            command: OrientationCommand {
                attractor: quat::IDENTITY,
                cov: DMatrix::zeros(3, 3),
                kp: DMatrix::zeros(3, 3),
                kv: DMatrix::zeros(3, 3),
                angular_acceleration: [0.0; 3],
                gmr_residual: 0.0,
                gmr_steps: 0,
                product_residual: 0.0,
                product_steps: 0,
                relevance: DVector::from_element(p, 1.0 / p.max(1) as f64),
            },
        }
    }

    /// The rotation of a D x D `A` (row-major entries), or why it is not one.
    pub fn check_frame(a_row_major: &[f64]) -> Result<[f64; 4], NotARotation> {
        let Ok(a) = <[f64; 9]>::try_from(a_row_major) else {
            let dim = (a_row_major.len() as f64).sqrt() as usize;
            return Err(NotARotation::Dim { dim });
        };
        rotation_quaternion(&a)
    }

    /// Frame j's pose, whose `A` was checked by [`OrientationTick::check_frame`] into `q_a`.
    pub fn set_frame(
        &mut self,
        j: usize,
        a: DMatrixView<'_, f64>,
        b: DVectorView<'_, f64>,
        q_a: [f64; 4],
    ) {
        let f = &mut self.frames[j];
        f.a.copy_from(&a);
        f.b.copy_from(&b);
        f.q = q_a;
    }

    /// The product of every component's Gaussians in the current frames, and GMR's constants.
    pub fn update_situation(&mut self) -> Result<(), (usize, NotPositiveDefinite)> {
        let (mut worst, mut steps) = (0.0_f64, 0);
        for i in 0..self.world.len() {
            let r = self
                .product
                .run(
                    &self.gmm,
                    i,
                    &self.frames,
                    &self.recipe,
                    self.warm,
                    &mut self.world[i],
                )
                .map_err(|e| (i, e))?;
            worst = worst.max(r.residual);
            steps = steps.max(r.steps);
            self.gmr
                .set_component(i, self.gmm.priors[i], &self.world[i])
                .map_err(|e| (i, e))?;
            let d = self.gmm.out_dim();
            self.orientation_cond[i].copy_from(&self.gmr.conditional(i).view((d, d), (3, 3)));
        }
        self.warm = true;
        self.stiffness.update_bounds(&self.orientation_cond);
        self.command.product_residual = worst;
        self.command.product_steps = steps;
        Ok(())
    }

    /// The world Gaussians of the current situation (after [`OrientationTick::update_situation`]).
    pub fn world(&self) -> &[ManifoldGaussian] {
        &self.world
    }

    /// The next tick starts GMR at the most active component, as a reproduction's first.
    pub fn restart(&mut self) {
        self.gmr.restart();
    }

    /// GMR at input `u`, then the orientation spring from the hand's `q` and `omega`. The
    /// rotational gains are the position's constants (`kp I`, `kv I`) or, with variable
    /// stiffness, follow the orientation's precision as item 7 does for the position.
    pub fn tick(
        &mut self,
        u: &[f64],
        q: [f64; 4],
        omega: [f64; 3],
        stiffness: Stiffness,
        reg: f64,
    ) -> &OrientationCommand {
        let d = self.gmm.out_dim();
        let r = self.gmr.predict(u, &self.recipe, reg);
        let c = &mut self.command;
        c.gmr_residual = r.residual;
        c.gmr_steps = r.steps;
        c.attractor = self.gmr.orientation();
        c.cov.copy_from(&self.gmr.covariance().view((d, d), (3, 3)));
        self.stiffness
            .gains(stiffness, &c.cov, &mut c.kp, &mut c.kv);
        let error = quat::angular_error(c.attractor, q);
        let (kp, kv) = (&c.kp, &c.kv);
        let mut out = [0.0; 3];
        for (r, o) in out.iter_mut().enumerate() {
            *o = (0..3)
                .map(|k| kp[(r, k)] * error[k] - kv[(r, k)] * omega[k])
                .sum();
        }
        c.angular_acceleration = out;
        &self.command
    }

    /// Frame j's term of the orientation's relevance from its activations `h_ij`:
    /// `−log |Σ_i h_ij S^o_ij|`; [`OrientationTick::finish_relevance`] normalises them.
    pub fn frame_relevance(&mut self, j: usize, h: &[f64]) {
        self.mixture.fill(0.0);
        for (i, &h) in h.iter().enumerate() {
            self.mixture
                .zip_apply(&self.local_cond[i][j], |m, s| *m += h * s);
        }
        self.log_precision[j] = match cholesky_in_place(&mut self.mixture) {
            Ok(()) => -log_det_from_cholesky(&self.mixture),
            Err(_) => f64::NEG_INFINITY,
        };
    }

    /// `r_j = exp(l_j − logsumexp l)` over the frames' terms (equal when none is finite).
    pub fn finish_relevance(&mut self) {
        weights_from_logs(&self.log_precision, self.command.relevance.as_mut_slice());
    }

    /// The last command.
    pub fn command(&self) -> &OrientationCommand {
        &self.command
    }
}

/// The orientation block of a Gaussian over `[u; y; orientation]` (V + 3, the input its first
/// `u` coordinates) conditioned on the input: `Σ_oo − Σ_ou Σ_uu⁻¹ Σ_uo` (3 x 3).
fn conditional_orientation(sigma: &DMatrix<f64>, u: usize) -> DMatrix<f64> {
    let o = sigma.nrows() - 3;
    let s_uu = sigma.view((0, 0), (u, u)).into_owned();
    let s_ou = sigma.view((o, 0), (3, u)).into_owned();
    let through = match s_uu.cholesky() {
        Some(c) => &s_ou * c.solve(&s_ou.transpose()),
        None => DMatrix::zeros(3, 3),
    };
    sigma.view((o, o), (3, 3)) - through
}

/// One step of the orientation spring (docs/method.md, item 12): `ω += α dt`, then
/// `q ← Exp(ω dt / 2) ⊗ q`, as joint-sim's rotational point mass moves.
pub fn integrate(q: &mut [f64; 4], omega: &mut [f64; 3], alpha: [f64; 3], dt: f64) {
    for a in 0..3 {
        omega[a] += alpha[a] * dt;
    }
    *q = quat::mul(quat::exp(omega.map(|w| w * dt / 2.0)), *q);
}
