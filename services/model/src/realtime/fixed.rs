//! The tick of the common small skill on fixed-size matrices: one input (time or phase) and
//! D <= 3, so V = 1 + D <= 4, with constant gains and no orientation. The same arithmetic as
//! the dynamic path (the product of eq. 3 in information form, GMR of eq. 2, eq. 1), in the
//! same order, on stack matrices whose loops the compiler unrolls: the dynamic path spends most
//! of its few microseconds on loop and bounds overhead around 4 x 4 blocks. Chosen once, at
//! [`super::Reproducer::new`].

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use crate::gmm::TpGmm;
use crate::gmr::CovarianceForm;
use crate::linalg::{cholesky_slice, inverse_from_cholesky_slice};
use crate::product::FrameInverse;
use crate::stiffness::Stiffness;

use super::{Command, ReproducerError};

type Mat<const V: usize> = SMatrix<f64, V, V>;
type Vector<const V: usize> = SVector<f64, V>;

/// Every buffer of the fixed-size tick; indices `[i * p + j]` for component i, frame j.
#[derive(Debug, Clone)]
pub struct FixedTick<const V: usize> {
    p: usize,
    priors: Vec<f64>,
    /// One frame: its local Gaussians, projected rather than multiplied (as the dynamic path).
    local_mu: Vec<Vector<V>>,
    local_sigma: Vec<Mat<V>>,
    local_precision: Vec<Mat<V>>,
    local_info: Vec<Vector<V>>,
    /// Per frame: `A`, `A^-T` and `b` on the whole `[u; y]`.
    a: Vec<Mat<V>>,
    a_inv_t: Vec<Mat<V>>,
    b: Vec<Vector<V>>,
    frame_precision: Vec<Mat<V>>,
    frame_info: Vec<Vector<V>>,
    world_mu: Vec<Vector<V>>,
    world_sigma: Vec<Mat<V>>,
    // GMR's constants per component (the input is coordinate 0).
    mu_in: Vec<f64>,
    /// `sqrt(Sigma^I)`, the input's Cholesky factor.
    sd_in: Vec<f64>,
    /// `pi_i / sqrt(Sigma^I)`: the activation's factor besides the exponential (the common
    /// `(2 pi)^-1/2` cancels in the normalisation).
    weight: Vec<f64>,
    /// `Sigma^OI (Sigma^I)^-1` and `S_i`, in rows and columns 1..V.
    gain: Vec<Vector<V>>,
    cond_cov: Vec<Mat<V>>,
    z2: Vec<f64>,
    h: Vec<f64>,
    m: Vec<Vector<V>>,
}

impl<const V: usize> FixedTick<V> {
    /// For `gmm` (the position's, V = its dim, one input), all frames the identity.
    pub fn new(gmm: &TpGmm) -> Result<Self, ReproducerError> {
        debug_assert!(gmm.dim() == V && gmm.input_dim == 1);
        let (k, p) = (gmm.components(), gmm.frames());
        let mut tick = FixedTick {
            p,
            priors: gmm.priors.clone(),
            local_mu: Vec::with_capacity(k * p),
            local_sigma: Vec::with_capacity(k * p),
            local_precision: Vec::with_capacity(k * p),
            local_info: Vec::with_capacity(k * p),
            a: vec![Mat::identity(); p],
            a_inv_t: vec![Mat::identity(); p],
            b: vec![Vector::zeros(); p],
            frame_precision: vec![Mat::zeros(); k * p],
            frame_info: vec![Vector::zeros(); k * p],
            world_mu: vec![Vector::zeros(); k],
            world_sigma: vec![Mat::zeros(); k],
            mu_in: vec![0.0; k],
            sd_in: vec![1.0; k],
            weight: vec![0.0; k],
            gain: vec![Vector::zeros(); k],
            cond_cov: vec![Mat::zeros(); k],
            z2: vec![0.0; k],
            h: vec![0.0; k],
            m: vec![Vector::zeros(); k],
        };
        for i in 0..k {
            for j in 0..p {
                let mu = Vector::<V>::from_column_slice(gmm.mu[i][j].as_slice());
                let sigma = Mat::<V>::from_column_slice(gmm.sigma[i][j].as_slice());
                let mut chol = sigma;
                cholesky_slice(chol.as_mut_slice(), V).map_err(|source| {
                    ReproducerError::Degenerate {
                        component: i,
                        frame: j,
                        source,
                    }
                })?;
                let mut precision = Mat::<V>::zeros();
                inverse_from_cholesky_slice(chol.as_slice(), V, precision.as_mut_slice());
                tick.local_info.push(precision * mu);
                tick.local_precision.push(precision);
                tick.local_mu.push(mu);
                tick.local_sigma.push(sigma);
            }
        }
        Ok(tick)
    }

    /// Frame j's pose as the dynamic path prepared it (`A` on `[u; y]` and its inverse).
    pub fn set_frame(&mut self, j: usize, a: &DMatrix<f64>, inverse: &FrameInverse) {
        self.a[j].copy_from_slice(a.as_slice());
        self.a_inv_t[j].copy_from_slice(inverse.a_inv_t.as_slice());
        self.b[j].copy_from_slice(inverse.b.as_slice());
    }

    wide_simd_step! {
        /// Eq. (3) for the frames that `moved`, then GMR's constants. Allocation-free. Built
        /// twice, as EM's kernels are (`simd`): a 4-wide AVX2 register holds a column of these
        /// matrices.
        pub fn update_situation(&mut self, moved: &[bool]) -> Result<(), ReproducerError>
            => update_situation_wide / update_situation_portable
    }

    #[inline(always)]
    fn update_situation_portable(&mut self, moved: &[bool]) -> Result<(), ReproducerError> {
        let p = self.p;
        for i in 0..self.world_mu.len() {
            if p == 1 {
                // One frame: the projected Gaussian itself (`Product::project`).
                let (a, s) = (&self.a[0], &self.local_sigma[i]);
                self.world_mu[i] = self.b[0] + mul_vec(a, &self.local_mu[i]);
                self.world_sigma[i] = symmetric(quadform(a, s));
            } else {
                self.combine(i, moved)?;
            }
            self.set_gmr_constants(i)?;
        }
        Ok(())
    }

    /// Component i's product of its frames' Gaussians in information form
    /// (`Product::frame_terms` and `Product::combine`).
    #[inline(always)]
    fn combine(&mut self, i: usize, moved: &[bool]) -> Result<(), ReproducerError> {
        let p = self.p;
        let (mut lambda, mut eta) = (Mat::<V>::zeros(), Vector::<V>::zeros());
        for (j, &frame_moved) in moved.iter().enumerate().take(p) {
            let n = i * p + j;
            if frame_moved {
                let a = &self.a_inv_t[j];
                let precision = quadform(a, &self.local_precision[n]);
                self.frame_info[n] =
                    mul_vec(a, &self.local_info[n]) + mul_vec(&precision, &self.b[j]);
                self.frame_precision[n] = precision;
            }
            lambda += self.frame_precision[n];
            eta += self.frame_info[n];
        }
        let mut chol = symmetric(lambda);
        cholesky_slice(chol.as_mut_slice(), V).map_err(|source| {
            ReproducerError::DegenerateProduct {
                component: i,
                source,
            }
        })?;
        inverse_from_cholesky_slice(chol.as_slice(), V, self.world_sigma[i].as_mut_slice());
        self.world_mu[i] = mul_vec(&self.world_sigma[i], &eta);
        Ok(())
    }

    /// `Gmr::set_components` for component i with the input coordinate 0.
    #[inline(always)]
    fn set_gmr_constants(&mut self, i: usize) -> Result<(), ReproducerError> {
        let (mu, sigma) = (&self.world_mu[i], &self.world_sigma[i]);
        let var = sigma[(0, 0)];
        if !(var > 0.0 && var.is_finite()) {
            return Err(ReproducerError::DegenerateProduct {
                component: i,
                source: crate::linalg::NotPositiveDefinite {
                    pivot: 0,
                    dim: 1,
                    value: var,
                },
            });
        }
        let sd = var.sqrt();
        self.mu_in[i] = mu[0];
        self.sd_in[i] = sd;
        self.weight[i] = self.priors[i] / sd;
        for a in 1..V {
            self.gain[i][a] = sigma[(0, a)] / sd / sd;
        }
        for a in 1..V {
            for b in 1..V {
                self.cond_cov[i][(a, b)] = sigma[(a, b)] - self.gain[i][a] * sigma[(0, b)];
            }
        }
        self.cond_cov[i] = symmetric(self.cond_cov[i]);
        Ok(())
    }

    wide_simd_step! {
        /// GMR at `u` (`Gmr::predict`) and eq. (1) with constant gains into `command`; built
        /// twice, as [`FixedTick::update_situation`].
        pub fn tick(
            &mut self,
            u: f64,
            x: &[f64],
            dx: &[f64],
            gmr: (CovarianceForm, f64),
            gains: (f64, f64),
            command: &mut Command
        ) => tick_wide / tick_portable
    }

    #[inline(always)]
    fn tick_portable(
        &mut self,
        u: f64,
        x: &[f64],
        dx: &[f64],
        (form, reg): (CovarianceForm, f64),
        (kp, kv): (f64, f64),
        command: &mut Command,
    ) {
        // h_i ∝ pi_i N(u | mu_i, Sigma_i^I), without logs: each exponent shifted by the
        // nearest component's, so the largest factor is 1 and none overflows (what the
        // dynamic path's log-sum-exp does, in a third of its exponentials and no logarithm).
        let k = self.h.len();
        let mut nearest = f64::INFINITY;
        for i in 0..k {
            let z = (u - self.mu_in[i]) / self.sd_in[i];
            self.z2[i] = z * z;
            nearest = nearest.min(z * z);
        }
        let mut total = 0.0;
        for i in 0..k {
            self.h[i] = self.weight[i] * (-0.5 * (self.z2[i] - nearest)).exp();
            total += self.h[i];
        }
        let (mut mean, mut cov) = (Vector::<V>::zeros(), Mat::<V>::zeros());
        for i in 0..k {
            let h = self.h[i] / total;
            self.h[i] = h;
            let mut m = self.world_mu[i];
            m[0] = 0.0;
            m += self.gain[i] * (u - self.mu_in[i]);
            self.m[i] = m;
            mean += m * h;
            match form {
                CovarianceForm::MomentMatched => cov += (self.cond_cov[i] + m * m.transpose()) * h,
                CovarianceForm::Paper => cov += self.cond_cov[i] * (h * h),
            }
        }
        if form == CovarianceForm::MomentMatched {
            cov -= mean * mean.transpose();
        }
        let cov = symmetric(cov + Mat::<V>::identity() * reg);
        write_command(command, &mean, &cov, &self.h, x, dx, (kp, kv));
    }

    /// The world-frame Gaussians of the current situation into the dynamic path's buffers.
    pub fn world_into(&self, mu: &mut [DVector<f64>], sigma: &mut [DMatrix<f64>]) {
        for (i, (m, s)) in mu.iter_mut().zip(sigma.iter_mut()).enumerate() {
            m.copy_from_slice(self.world_mu[i].as_slice());
            s.copy_from_slice(self.world_sigma[i].as_slice());
        }
    }
}

/// `a m a^T`: two [`mul`]s.
#[inline(always)]
fn quadform<const V: usize>(a: &Mat<V>, m: &Mat<V>) -> Mat<V> {
    mul(&mul(a, m), &a.transpose())
}

/// `a b`, written out: nalgebra's generic product is not inlined at this size.
#[inline(always)]
fn mul<const V: usize>(a: &Mat<V>, b: &Mat<V>) -> Mat<V> {
    let mut out = Mat::<V>::zeros();
    for c in 0..V {
        for k in 0..V {
            let bkc = b[(k, c)];
            for r in 0..V {
                out[(r, c)] += a[(r, k)] * bkc;
            }
        }
    }
    out
}

/// `a v`, written out.
#[inline(always)]
fn mul_vec<const V: usize>(a: &Mat<V>, v: &Vector<V>) -> Vector<V> {
    let mut out = Vector::<V>::zeros();
    for k in 0..V {
        for r in 0..V {
            out[r] += a[(r, k)] * v[k];
        }
    }
    out
}

/// `(m + m^T) / 2`, as `linalg::symmetrize`.
#[inline(always)]
fn symmetric<const V: usize>(mut m: Mat<V>) -> Mat<V> {
    for c in 0..V {
        for r in (c + 1)..V {
            let v = 0.5 * (m[(r, c)] + m[(c, r)]);
            m[(r, c)] = v;
            m[(c, r)] = v;
        }
    }
    m
}

/// The attractor and its covariance (rows and columns 1..V), the activations, the constant
/// gains and eq. (1)'s acceleration into the command.
#[inline(always)]
fn write_command<const V: usize>(
    c: &mut Command,
    mean: &Vector<V>,
    cov: &Mat<V>,
    h: &[f64],
    x: &[f64],
    dx: &[f64],
    (kp, kv): (f64, f64),
) {
    c.activations.as_mut_slice().copy_from_slice(h);
    c.kp.fill(0.0);
    c.kv.fill(0.0);
    for r in 0..V - 1 {
        c.attractor[r] = mean[r + 1];
        for col in 0..V - 1 {
            c.attractor_cov[(r, col)] = cov[(r + 1, col + 1)];
        }
        c.kp[(r, r)] = kp;
        c.kv[(r, r)] = kv;
        c.ddx[r] = kp * (mean[r + 1] - x[r]) - kv * dx[r];
    }
}

/// The fixed-size tick of a model's size, when it has one.
#[derive(Debug, Clone)]
pub enum Fixed {
    /// D = 2.
    V3(FixedTick<3>),
    /// D = 3.
    V4(FixedTick<4>),
}

/// `$body` with `$t` bound to the tick of either size.
macro_rules! each {
    ($fixed:expr, $t:ident => $body:expr) => {
        match $fixed {
            Fixed::V3($t) => $body,
            Fixed::V4($t) => $body,
        }
    };
}

impl Fixed {
    /// The fixed-size tick for `gmm` (the position's) when it fits one: one input, D of 2 or
    /// 3, constant gains, no orientation; `None` otherwise (the dynamic path).
    pub fn for_model(
        gmm: &TpGmm,
        stiffness: Stiffness,
        oriented: bool,
    ) -> Result<Option<Self>, ReproducerError> {
        if oriented || gmm.input_dim != 1 || !matches!(stiffness, Stiffness::Constant { .. }) {
            return Ok(None);
        }
        Ok(match gmm.dim() {
            3 => Some(Fixed::V3(FixedTick::new(gmm)?)),
            4 => Some(Fixed::V4(FixedTick::new(gmm)?)),
            _ => None,
        })
    }

    /// V, for the benchmark's report.
    pub fn dim(&self) -> usize {
        match self {
            Fixed::V3(_) => 3,
            Fixed::V4(_) => 4,
        }
    }

    pub fn set_frame(&mut self, j: usize, a: &DMatrix<f64>, inverse: &FrameInverse) {
        each!(self, t => t.set_frame(j, a, inverse))
    }

    pub fn update_situation(&mut self, moved: &[bool]) -> Result<(), ReproducerError> {
        each!(self, t => t.update_situation(moved))
    }

    pub fn tick(
        &mut self,
        u: f64,
        (x, dx): (&[f64], &[f64]),
        gmr: (CovarianceForm, f64),
        gains: (f64, f64),
        command: &mut Command,
    ) {
        each!(self, t => t.tick(u, x, dx, gmr, gains, command))
    }

    pub fn world_into(&self, mu: &mut [DVector<f64>], sigma: &mut [DMatrix<f64>]) {
        each!(self, t => t.world_into(mu, sigma))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::Frame;
    use crate::product::FullFrame;

    /// The AVX2 + FMA build and the baseline build of the fixed-size tick give the same bits
    /// (Rust never fuses a multiply and an add by itself; where this CPU has AVX2; the dynamic
    /// path is compared in tests/fixed_tick.rs).
    #[test]
    fn the_wide_and_portable_builds_agree() {
        #[cfg(target_arch = "x86_64")]
        {
            if !crate::em::wide_simd() {
                println!(
                    "this CPU has no AVX2 + FMA: only the portable build runs, nothing to compare"
                );
                return;
            }
            let gaussian = |i: usize, j: usize| {
                let s = DMatrix::from_fn(3, 3, |r, c| ((r * 3 + c + i + j) % 5) as f64 * 0.01);
                let mut sigma = DMatrix::<f64>::identity(3, 3) * 0.02 + &s * s.transpose();
                sigma[(0, 0)] += 0.01;
                (
                    DVector::from_fn(3, |r, _| {
                        (i + 1) as f64 * 0.2 + r as f64 * 0.1 - j as f64 * 0.05
                    }),
                    sigma,
                )
            };
            let gmm = TpGmm {
                priors: vec![0.3, 0.7],
                mu: (0..2)
                    .map(|i| (0..2).map(|j| gaussian(i, j).0).collect())
                    .collect(),
                sigma: (0..2)
                    .map(|i| (0..2).map(|j| gaussian(i, j).1).collect())
                    .collect(),
                mu_q: None,
                input_dim: 1,
            };
            let mut ticks = [
                FixedTick::<3>::new(&gmm).unwrap(),
                FixedTick::<3>::new(&gmm).unwrap(),
            ];
            let frame = Frame {
                a: DMatrix::from_row_slice(2, 2, &[0.8, -0.6, 0.6, 0.8]) * 1.5,
                b: DVector::from_column_slice(&[0.3, -0.2]),
            };
            let mut full = FullFrame::identity(1, 2);
            full.set(&frame);
            let mut inverse = FrameInverse::new(3);
            inverse.set(&full).unwrap();
            let blank = || Command {
                attractor: DVector::zeros(2),
                attractor_cov: DMatrix::zeros(2, 2),
                kp: DMatrix::zeros(2, 2),
                kv: DMatrix::zeros(2, 2),
                ddx: DVector::zeros(2),
                relevance: DVector::zeros(2),
                relevance_axes: DMatrix::zeros(2, 2),
                activations: DVector::zeros(2),
            };
            let mut commands = [blank(), blank()];
            let gmr = (CovarianceForm::MomentMatched, 1e-8);
            for (w, (t, c)) in ticks.iter_mut().zip(commands.iter_mut()).enumerate() {
                t.set_frame(1, &full.a, &inverse);
                if w == 0 {
                    t.update_situation_portable(&[true, true]).unwrap();
                    t.tick_portable(0.4, &[0.1, 0.2], &[0.0, 0.1], gmr, (100.0, 20.0), c);
                } else {
                    // SAFETY: the CPU was checked to have AVX2 and FMA above.
                    unsafe {
                        t.update_situation_wide(&[true, true]).unwrap();
                        t.tick_wide(0.4, &[0.1, 0.2], &[0.0, 0.1], gmr, (100.0, 20.0), c);
                    }
                }
            }
            let diff = (&commands[0].attractor - &commands[1].attractor).amax()
                + (&commands[0].attractor_cov - &commands[1].attractor_cov).amax()
                + (&commands[0].ddx - &commands[1].ddx).amax();
            println!("the wide and portable builds differ by {diff:.1e}");
            assert!(diff == 0.0 && commands[0].ddx.amax() > 0.0, "{diff:e}");
        }
    }
}
