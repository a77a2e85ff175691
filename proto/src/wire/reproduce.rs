//! The trainer's plans: a reproduction request and its result.

use serde::{Deserialize, Serialize};

use super::shape::{
    blocks, check_length, flatten, flatten_all, matrices, product, size, unflatten, ShapeError,
};
use super::Message;
use super::WireFrame;
use crate::files::{ReproFile, Rows, SampledPath};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum StiffnessKind {
    /// The model's kp, kv.
    Constant,
    /// K^P from the attractor's variability, in `[kp_min, kp_max]`.
    Variable,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CovarianceKind {
    /// Moment-matched GMR covariance (pbdlib).
    MomentMatched,
    /// The paper's `sum h_i^2 Sigma_i`.
    Paper,
}

/// Plan a motion without a robot (`<prefix>/reproduce/<skill>`): what `skill reproduce` does
/// with a model of the trainer's, replied with `Reproduction`. `None` takes `skill
/// reproduce`'s default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproduceRequest {
    /// The model version; 0 for the latest.
    pub version: u64,
    /// One per frame of the model: constant, or moving with one pose per step.
    pub frames: Vec<WireFrame>,
    /// Task variables (U per row, 1 row held or one per step); empty for time and phase.
    pub input_dim: u64,
    pub input: Vec<f64>,
    /// Start position (D), at rest.
    pub x0: Vec<f64>,
    pub dt: Option<f64>,
    pub steps: Option<u64>,
    pub stiffness: StiffnessKind,
    pub kp_min: Option<f64>,
    pub kp_max: Option<f64>,
    pub covariance: CovarianceKind,
    /// Stochastic reproductions besides the mean one.
    pub samples: u64,
    pub seed: u64,
    pub noise_correlation: Option<f64>,
    /// The hand's start orientation at rest, `x, y, z, w` (4, a unit quaternion within 1 %),
    /// for a model with orientation; empty for the identity.
    pub q0: Vec<f64>,
}
impl Message for ReproduceRequest {
    /// Version 2: `q0`.
    const SCHEMA: &'static str = "skillspring/ReproduceRequest/2";
}

impl ReproduceRequest {
    /// A plan of the latest model in `frames` from `x0` with `skill reproduce`'s defaults: the
    /// model's dt and steps, time as the input, constant stiffness, the moment-matched
    /// covariance, no stochastic samples, the identity as the start orientation.
    pub fn new(frames: Vec<WireFrame>, x0: Vec<f64>) -> Self {
        ReproduceRequest {
            version: 0,
            frames,
            input_dim: 0,
            input: vec![],
            x0,
            dt: None,
            steps: None,
            stiffness: StiffnessKind::Constant,
            kp_min: None,
            kp_max: None,
            covariance: CovarianceKind::MomentMatched,
            samples: 0,
            seed: 0,
            noise_correlation: None,
            q0: vec![],
        }
    }
}

/// The content of a reproduction file (`*.repro.json`), flat, with the model's components in
/// the world frame of the situation's first step (for drawing the GMM).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reproduction {
    pub skill: String,
    pub model_version: u64,
    /// N, D, U, P, K, S.
    pub steps: u64,
    pub dim: u64,
    pub input_dim: u64,
    pub frames: u64,
    pub components: u64,
    pub sample_count: u64,
    /// N; N*U; N*D; N*D*D; N*D; N*D; N*D; N*P; N*P*D; N*K.
    pub t: Vec<f64>,
    pub input: Vec<f64>,
    pub attractor: Vec<f64>,
    pub attractor_cov: Vec<f64>,
    pub x: Vec<f64>,
    pub dx: Vec<f64>,
    pub ddx: Vec<f64>,
    pub relevance: Vec<f64>,
    /// r_jd per step, `[n][j][d]` at `(n*P + j)*D + d` (docs/method.md, item 8b).
    pub relevance_axes: Vec<f64>,
    pub activations: Vec<f64>,
    pub stiffness_mode: StiffnessKind,
    /// N*D*D with variable stiffness, else empty.
    pub stiffness: Vec<f64>,
    /// S*N*D each.
    pub sample_attractor: Vec<f64>,
    pub sample_x: Vec<f64>,
    /// K*V and K*V*V (V = U + D): eq. (3) at the first step.
    pub world_mu: Vec<f64>,
    pub world_sigma: Vec<f64>,
    /// With orientation N*4, N*3*3, N*4 and N*3 (the GMR orientation q̂, its covariance in the
    /// tangent space at q̂, the integrated orientation, ω); each empty without.
    pub q_attractor: Vec<f64>,
    pub q_cov: Vec<f64>,
    pub q: Vec<f64>,
    pub omega: Vec<f64>,
    /// With orientation N*P: each frame's relevance for the orientation, summing to 1 at every
    /// step (docs/method.md, item 12); empty without.
    pub q_relevance: Vec<f64>,
}
impl Message for Reproduction {
    /// Version 2: `relevance_axes`; 3: `q_attractor`, `q_cov`, `q`, `omega`; 4: `q_relevance`.
    const SCHEMA: &'static str = "skillspring/Reproduction/4";
}

impl Reproduction {
    /// The flat form of a reproduction file and its relevance per axis (`relevance_axes[n][j][d]`,
    /// N x P x D, what `reproduce_with_relevance_axes` gives beside the file); `world_mu`/
    /// `world_sigma` are set by the caller.
    pub fn from_repro_file(
        skill: &str,
        model_version: u64,
        r: &ReproFile,
        relevance_axes: &[Rows],
    ) -> Result<Self, ShapeError> {
        let n = r.t.len();
        let width = |rows: &Vec<Vec<f64>>| rows.first().map_or(0, Vec::len);
        let (d, u, p, k) = (
            width(&r.x),
            width(&r.input),
            width(&r.relevance),
            width(&r.activations),
        );
        let variable = r.stiffness_mode == "variable";
        // P rows of D at each of N steps.
        if let Some((row, f)) = relevance_axes
            .iter()
            .enumerate()
            .find(|(_, f)| f.len() != p)
        {
            return Err(ShapeError::Ragged {
                field: "relevance_axes (frames per step)".into(),
                row,
                got: f.len(),
                expected: p,
            });
        }
        let axes = flatten_all("relevance_axes", relevance_axes, d)?;
        check_length(
            "relevance_axes",
            axes.len(),
            product("relevance_axes", &[n, p, d])?,
        )?;
        Ok(Reproduction {
            skill: skill.to_string(),
            model_version,
            steps: n as u64,
            dim: d as u64,
            input_dim: u as u64,
            frames: p as u64,
            components: k as u64,
            sample_count: r.samples.len() as u64,
            t: r.t.clone(),
            input: flatten("input", &r.input, u)?,
            attractor: flatten("attractor", &r.attractor, d)?,
            attractor_cov: flatten_all("attractor_cov", &r.attractor_cov, d)?,
            x: flatten("x", &r.x, d)?,
            dx: flatten("dx", &r.dx, d)?,
            ddx: flatten("ddx", &r.ddx, d)?,
            relevance: flatten("relevance", &r.relevance, p)?,
            relevance_axes: axes,
            activations: flatten("activations", &r.activations, k)?,
            stiffness_mode: if variable {
                StiffnessKind::Variable
            } else {
                StiffnessKind::Constant
            },
            stiffness: match &r.stiffness {
                Some(m) => flatten_all("stiffness", m, d)?,
                None => vec![],
            },
            sample_attractor: flatten_all(
                "samples.attractor",
                r.samples.iter().map(|s| &s.attractor),
                d,
            )?,
            sample_x: flatten_all("samples.x", r.samples.iter().map(|s| &s.x), d)?,
            world_mu: vec![],
            world_sigma: vec![],
            q_attractor: optional_rows("q_attractor", &r.q_attractor, n, 4)?,
            q_cov: optional_matrices("q_cov", &r.q_cov, n, 3)?,
            q: optional_rows("q", &r.q, n, 4)?,
            omega: optional_rows("omega", &r.omega, n, 3)?,
            q_relevance: optional_rows("q_relevance", &r.q_relevance, n, p)?,
        })
    }

    /// The file form (what `skill reproduce -o` writes, less `relevance_axes`: see
    /// [`Reproduction::relevance_axes_steps`]), checking every length, `relevance_axes`' too.
    pub fn to_repro_file(&self) -> Result<ReproFile, ShapeError> {
        let (n, d, u, p, k, s) = (
            size("steps", self.steps)?,
            size("dim", self.dim)?,
            size("input_dim", self.input_dim)?,
            size("frames", self.frames)?,
            size("components", self.components)?,
            size("sample_count", self.sample_count)?,
        );
        check_length("t", self.t.len(), n)?;
        // Not in the file, but a reply that misfits its sizes is refused as a whole.
        check_length(
            "relevance_axes",
            self.relevance_axes.len(),
            product("relevance_axes", &[n, p, d])?,
        )?;
        let sn = product("sample_count * steps", &[s, n])?;
        let sample_attractor = unflatten("sample_attractor", &self.sample_attractor, sn, d)?;
        let sample_x = unflatten("sample_x", &self.sample_x, sn, d)?;
        let samples = (0..s)
            .map(|i| SampledPath {
                attractor: sample_attractor[i * n..(i + 1) * n].to_vec(),
                x: sample_x[i * n..(i + 1) * n].to_vec(),
            })
            .collect();
        let opt = |field: &str, flat: &[f64], width: usize| {
            if flat.is_empty() {
                Ok(None)
            } else {
                unflatten(field, flat, n, width).map(Some)
            }
        };
        Ok(ReproFile {
            q_relevance: opt("q_relevance", &self.q_relevance, p)?,
            q_attractor: opt("q_attractor", &self.q_attractor, 4)?,
            q_cov: if self.q_cov.is_empty() {
                None
            } else {
                Some(matrices("q_cov", &self.q_cov, n, 3)?)
            },
            q: opt("q", &self.q, 4)?,
            omega: opt("omega", &self.omega, 3)?,
            t: self.t.clone(),
            input: unflatten("input", &self.input, n, u)?,
            attractor: unflatten("attractor", &self.attractor, n, d)?,
            attractor_cov: matrices("attractor_cov", &self.attractor_cov, n, d)?,
            x: unflatten("x", &self.x, n, d)?,
            dx: unflatten("dx", &self.dx, n, d)?,
            ddx: unflatten("ddx", &self.ddx, n, d)?,
            relevance: unflatten("relevance", &self.relevance, n, p)?,
            activations: unflatten("activations", &self.activations, n, k)?,
            stiffness_mode: match self.stiffness_mode {
                StiffnessKind::Constant => "constant".into(),
                StiffnessKind::Variable => "variable".into(),
            },
            stiffness: match self.stiffness_mode {
                StiffnessKind::Constant => None,
                StiffnessKind::Variable => Some(matrices("stiffness", &self.stiffness, n, d)?),
            },
            samples,
        })
    }

    /// `relevance_axes` as N x P x D (`[n][j][d]`, what `skill reproduce` writes as
    /// `relevance_axes`), checking its length against the sizes.
    pub fn relevance_axes_steps(&self) -> Result<Vec<Rows>, ShapeError> {
        let (n, p, d) = (
            size("steps", self.steps)?,
            size("frames", self.frames)?,
            size("dim", self.dim)?,
        );
        // N from the wire is trusted for allocation only once `t` holds N numbers.
        check_length("t", self.t.len(), n)?;
        blocks("relevance_axes", &self.relevance_axes, n, p, d)
    }
}

/// N matrices of `width` x `width` flat, or empty for none; refuses another shape.
fn optional_matrices(
    field: &str,
    matrices: &Option<Vec<Rows>>,
    n: usize,
    width: usize,
) -> Result<Vec<f64>, ShapeError> {
    let Some(m) = matrices else {
        return Ok(vec![]);
    };
    check_length(&format!("{field} (steps)"), m.len(), n)?;
    if let Some((row, c)) = m.iter().enumerate().find(|(_, c)| c.len() != width) {
        return Err(ShapeError::Ragged {
            field: format!("{field} (rows per step)"),
            row,
            got: c.len(),
            expected: width,
        });
    }
    flatten_all(field, m, width)
}

/// N rows of `width` flat, or empty for none; refuses another number of rows.
fn optional_rows(
    field: &str,
    rows: &Option<Rows>,
    n: usize,
    width: usize,
) -> Result<Vec<f64>, ShapeError> {
    match rows {
        Some(r) => {
            check_length(&format!("{field} (steps)"), r.len(), n)?;
            flatten(field, r, width)
        }
        None => Ok(vec![]),
    }
}
