//! The trainer's messages: demos in and out, training requests and jobs, models.

use serde::{Deserialize, Serialize};

use super::shape::{check_length, flatten, product, size, unflatten, ShapeError};
use super::Message;
use crate::files::{
    Demo, FrameMatrix, FrameOffset, FrameSpec, InputKind, InputSpec, ModelFile, ModelInfo,
    TrainingSettings,
};

/// One candidate frame: `A` (D*D numbers, or N*D*D when `moving`) and `b` (D, or N*D), row-major.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireFrame {
    pub moving: bool,
    pub a: Vec<f64>,
    pub b: Vec<f64>,
}

impl WireFrame {
    /// The file form of frame `j` of D dimensions; a moving frame has `poses` poses.
    pub fn to_spec(&self, j: usize, poses: usize, d: usize) -> Result<FrameSpec, ShapeError> {
        let (a_field, b_field) = (format!("frame {j} A"), format!("frame {j} b"));
        if self.moving {
            let a = unflatten(&a_field, &self.a, poses, product(&a_field, &[d, d])?)?;
            return Ok(FrameSpec {
                a: FrameMatrix::Moving(
                    a.iter()
                        .map(|m| unflatten(&a_field, m, d, d))
                        .collect::<Result<_, _>>()?,
                ),
                b: FrameOffset::Moving(unflatten(&b_field, &self.b, poses, d)?),
            });
        }
        check_length(&b_field, self.b.len(), d)?;
        Ok(FrameSpec {
            a: FrameMatrix::Constant(unflatten(&a_field, &self.a, d, d)?),
            b: FrameOffset::Constant(self.b.clone()),
        })
    }

    /// The number of poses: 1 when constant, else as many as `b` holds for D dimensions.
    pub fn poses(&self, d: usize) -> usize {
        if self.moving {
            self.b.len() / d.max(1)
        } else {
            1
        }
    }
}

/// One demonstration, flat: N samples of D dimensions; empty `dx`/`ddx` mean "derive them",
/// empty `t` means `n * dt`, `input_dim` 0 means no task variables, empty `q` no orientation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireDemo {
    pub samples: u64,
    pub dim: u64,
    pub t: Vec<f64>,
    pub x: Vec<f64>,
    pub dx: Vec<f64>,
    pub ddx: Vec<f64>,
    pub input_dim: u64,
    pub input: Vec<f64>,
    pub frames: Vec<WireFrame>,
    /// The hand's orientation, N*4 (`x, y, z, w` per sample), or empty.
    pub q: Vec<f64>,
}

/// A demonstration of a skill with the context it needs: `dt` and the frame names.
/// `request_id` (0: none) makes an add idempotent: the trainer answers a repeated id of the
/// same skill with the first answer instead of storing the demo twice, so a client may retry
/// after a timeout. Version 3: the demo's `q`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoUpload {
    pub dt: f64,
    pub frame_names: Vec<String>,
    pub demo: WireDemo,
    pub request_id: u64,
}
impl Message for DemoUpload {
    const SCHEMA: &'static str = "skillspring/DemoUpload/3";
}

/// A fresh, non-zero `DemoUpload::request_id`, from the standard library's per-process random
/// hash keys mixed with the clock and the process id.
pub fn new_request_id() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    h.write_u128(now);
    h.write_u32(std::process::id());
    h.finish().max(1)
}

/// Reply to an add: the demo was durably stored under `id`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DemoAdded {
    pub id: u64,
    pub samples: u64,
}
impl Message for DemoAdded {
    const SCHEMA: &'static str = "skillspring/DemoAdded/1";
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DemoInfo {
    pub id: u64,
    pub samples: u64,
    pub dim: u64,
}

/// Reply to a list: a skill's demonstrations, oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoList {
    pub skill: String,
    pub dt: f64,
    pub frame_names: Vec<String>,
    pub demos: Vec<DemoInfo>,
}
impl Message for DemoList {
    const SCHEMA: &'static str = "skillspring/DemoList/1";
}

/// Reply to a delete.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DemoDeleted {
    pub id: u64,
}
impl Message for DemoDeleted {
    const SCHEMA: &'static str = "skillspring/DemoDeleted/1";
}

/// Train a model of the skill on all its demonstrations. Version 2: `TrainingSettings` gained
/// `smooth`; version 3: `variable_stiffness`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainRequest {
    pub settings: TrainingSettings,
}
impl Message for TrainRequest {
    const SCHEMA: &'static str = "skillspring/TrainRequest/3";
}

/// Reply to a train request: the job's id (progress follows on the progress key).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainAccepted {
    pub job: u64,
}
impl Message for TrainAccepted {
    const SCHEMA: &'static str = "skillspring/TrainAccepted/1";
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CancelRequest {
    pub job: u64,
}
impl Message for CancelRequest {
    const SCHEMA: &'static str = "skillspring/CancelRequest/1";
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum JobState {
    Queued,
    Running,
    Done,
    Failed,
    Cancelled,
}

impl JobState {
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobState::Done | JobState::Failed | JobState::Cancelled
        )
    }
}

/// A training job's state: published on the progress key at every EM iteration and at the end,
/// and the reply to cancel and jobs queries. Version 2: `converged` and `warnings`; the Done
/// job's warning moved from `message` to `warnings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobStatus {
    pub skill: String,
    pub job: u64,
    pub state: JobState,
    pub iteration: u64,
    pub max_iter: u64,
    pub log_likelihood: f64,
    pub elapsed_s: f64,
    /// The stored model's version when `Done`, else 0.
    pub model_version: u64,
    /// Why it failed (or why the trainer ended it); otherwise empty.
    pub message: String,
    /// When `Done`: whether EM converged (`false`: it stopped at `max_iter`, the model may be
    /// poor). `false` before.
    pub converged: bool,
    /// What the user should know about the model: fewer than 2 demos per component (from the
    /// start), derivative noise dominating the attractor samples, EM stopped at `max_iter`
    /// (when `Done`). Each one line.
    pub warnings: Vec<String>,
}
impl Message for JobStatus {
    const SCHEMA: &'static str = "skillspring/JobStatus/2";
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobList {
    pub jobs: Vec<JobStatus>,
}
impl Message for JobList {
    /// Version 2: its jobs are `JobStatus/2`.
    const SCHEMA: &'static str = "skillspring/JobList/2";
}

/// A trained model, flat: `mu` is K*P*V numbers (`mu[i][j][v]` at `(i*P + j)*V + v`), `sigma`
/// K*P*W*W (row-major per matrix). Without orientation `mu_q` is empty and W = V; with it
/// `mu_q` holds K*P quaternions (`x, y, z, w` at `(i*P + j)*4`) and W = V + 3, the last three
/// coordinates in the tangent space at `mu_q[i][j]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WireModel {
    pub components: u64,
    pub frames: u64,
    pub dim: u64,
    pub priors: Vec<f64>,
    pub mu: Vec<f64>,
    pub sigma: Vec<f64>,
    pub frame_names: Vec<String>,
    pub kp: f64,
    pub kv: f64,
    pub input_kind: InputKind,
    pub input_dim: u64,
    pub phase_alpha: f64,
    pub phase_tau: f64,
    pub input_min: Vec<f64>,
    pub input_max: Vec<f64>,
    pub dt: f64,
    pub steps: u64,
    pub log_likelihood: f64,
    pub iterations: u64,
    pub log_likelihood_history: Vec<f64>,
    pub settings: TrainingSettings,
    pub mu_q: Vec<f64>,
}

/// A model of a skill with its version (1, 2, ... per skill). Version 2: the model's
/// `TrainingSettings` gained `smooth`; version 3: `variable_stiffness`; version 4: the
/// orientation block (`mu_q`, and `sigma` over W = V + 3 with it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMessage {
    pub skill: String,
    pub version: u64,
    pub model: WireModel,
}
impl Message for ModelMessage {
    const SCHEMA: &'static str = "skillspring/ModelMessage/4";
}

impl WireDemo {
    /// The flat form of a file demo; `dim` from its first row.
    pub fn from_demo(demo: &Demo) -> Result<Self, ShapeError> {
        let n = demo.x.len();
        let d = demo.x.first().map_or(0, Vec::len);
        let opt = |field: &str, rows: &Option<Vec<Vec<f64>>>, width: usize| match rows {
            Some(r) => flatten(field, r, width),
            None => Ok(vec![]),
        };
        let input_dim = demo
            .input
            .as_ref()
            .and_then(|u| u.first())
            .map_or(0, Vec::len);
        let mut frames = Vec::with_capacity(demo.frames.len());
        for (j, f) in demo.frames.iter().enumerate() {
            let (moving_a, a) = match &f.a {
                FrameMatrix::Constant(a) => (false, flatten(&format!("frame {j} A"), a, d)?),
                FrameMatrix::Moving(a) => {
                    let mut flat = Vec::new();
                    for m in a {
                        flat.extend(flatten(&format!("frame {j} A"), m, d)?);
                    }
                    (true, flat)
                }
            };
            let (moving_b, b) = match &f.b {
                FrameOffset::Constant(b) => (false, b.clone()),
                FrameOffset::Moving(b) => (true, flatten(&format!("frame {j} b"), b, d)?),
            };
            // A frame moves if either part does; the constant part is repeated per sample.
            let moving = moving_a || moving_b;
            let a = if moving && !moving_a { a.repeat(n) } else { a };
            let b = if moving && !moving_b { b.repeat(n) } else { b };
            frames.push(WireFrame { moving, a, b });
        }
        Ok(WireDemo {
            samples: n as u64,
            dim: d as u64,
            t: demo.t.clone().unwrap_or_default(),
            x: flatten("x", &demo.x, d)?,
            dx: opt("dx", &demo.dx, d)?,
            ddx: opt("ddx", &demo.ddx, d)?,
            input_dim: input_dim as u64,
            input: opt("input", &demo.input, input_dim)?,
            frames,
            q: opt("q", &demo.q, 4)?,
        })
    }

    /// The file form, checking every length against `samples` and `dim`.
    pub fn to_demo(&self) -> Result<Demo, ShapeError> {
        let n = size("samples", self.samples)?;
        let d = size("dim", self.dim)?;
        let u = size("input_dim", self.input_dim)?;
        let opt = |field: &str, flat: &[f64], width: usize| {
            if flat.is_empty() {
                Ok(None)
            } else {
                unflatten(field, flat, n, width).map(Some)
            }
        };
        let t = if self.t.is_empty() {
            None
        } else {
            check_length("t", self.t.len(), n)?;
            Some(self.t.clone())
        };
        let frames = self
            .frames
            .iter()
            .enumerate()
            .map(|(j, f)| f.to_spec(j, n, d))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Demo {
            q: opt("q", &self.q, 4)?,
            t,
            x: unflatten("x", &self.x, n, d)?,
            dx: opt("dx", &self.dx, d)?,
            ddx: opt("ddx", &self.ddx, d)?,
            input: if u == 0 {
                None
            } else {
                opt("input", &self.input, u)?
            },
            frames,
        })
    }
}

impl WireModel {
    /// The flat form of a model file; with `mu_q`, K x P of them and every `sigma[i][j]`
    /// (V+3) x (V+3), or an error naming the first that is not.
    pub fn from_model_file(m: &ModelFile) -> Result<Self, ShapeError> {
        let k = m.priors.len();
        let p = m.mu.first().map_or(0, Vec::len);
        let v = m.mu.first().and_then(|c| c.first()).map_or(0, Vec::len);
        let w = if m.mu_q.is_some() { v + 3 } else { v };
        let mut mu = Vec::with_capacity(k * p * v);
        let mut sigma = Vec::with_capacity(k * p * w * w);
        let mut mu_q = Vec::new();
        if let Some(q) = &m.mu_q {
            check_length("mu_q (components)", q.len(), k)?;
            for (i, c) in q.iter().enumerate() {
                check_length(&format!("mu_q[{i}]"), c.len(), p)?;
                mu_q.extend(c.iter().flatten());
            }
        }
        for i in 0..k {
            for j in 0..p {
                let (m_ij, s_ij) = (
                    m.mu.get(i).and_then(|c| c.get(j)),
                    m.sigma.get(i).and_then(|c| c.get(j)),
                );
                let (m_ij, s_ij) = match (m_ij, s_ij) {
                    (Some(a), Some(b)) => (a, b),
                    _ => {
                        return Err(ShapeError::Length {
                            field: format!("mu/sigma[{i}]"),
                            got: 0,
                            expected: p,
                        })
                    }
                };
                check_length(&format!("mu[{i}][{j}]"), m_ij.len(), v)?;
                mu.extend_from_slice(m_ij);
                sigma.extend(flatten(&format!("sigma[{i}][{j}]"), s_ij, w)?);
                check_length(&format!("sigma[{i}][{j}]"), s_ij.len(), w)?;
            }
        }
        Ok(WireModel {
            components: k as u64,
            frames: p as u64,
            dim: v as u64,
            priors: m.priors.clone(),
            mu,
            sigma,
            frame_names: m.info.frame_names.clone(),
            kp: m.info.kp,
            kv: m.info.kv,
            input_kind: m.info.input.kind,
            input_dim: m.info.input.dim as u64,
            phase_alpha: m.info.input.phase_alpha,
            phase_tau: m.info.input.phase_tau,
            input_min: m.info.input.min.clone(),
            input_max: m.info.input.max.clone(),
            dt: m.info.dt,
            steps: m.info.steps as u64,
            log_likelihood: m.info.log_likelihood,
            iterations: m.info.iterations as u64,
            log_likelihood_history: m.info.log_likelihood_history.clone(),
            settings: m.info.settings.clone(),
            mu_q,
        })
    }

    /// The file form, checking every length against the sizes (`sigma` against W = V + 3
    /// when `mu_q` is not empty).
    pub fn to_model_file(&self) -> Result<ModelFile, ShapeError> {
        let (k, p, v) = (
            size("components", self.components)?,
            size("frames", self.frames)?,
            size("dim", self.dim)?,
        );
        check_length("priors", self.priors.len(), k)?;
        let kp = product("mu", &[k, p])?;
        let mu = unflatten("mu", &self.mu, kp, v)?;
        let (w, mu_q) = if self.mu_q.is_empty() {
            (v, None)
        } else {
            let q = unflatten("mu_q", &self.mu_q, kp, 4)?;
            let q: Vec<[f64; 4]> = q.iter().map(|r| [r[0], r[1], r[2], r[3]]).collect();
            let w = v.checked_add(3).ok_or_else(|| ShapeError::Overflow {
                field: "sigma".into(),
                sizes: vec![v, 3],
            })?;
            (
                w,
                Some((0..k).map(|i| q[i * p..(i + 1) * p].to_vec()).collect()),
            )
        };
        let sigma = unflatten("sigma", &self.sigma, product("sigma", &[k, p, w])?, w)?;
        Ok(ModelFile {
            mu_q,
            priors: self.priors.clone(),
            mu: (0..k).map(|i| mu[i * p..(i + 1) * p].to_vec()).collect(),
            sigma: (0..k)
                .map(|i| {
                    (0..p)
                        .map(|j| sigma[(i * p + j) * w..(i * p + j + 1) * w].to_vec())
                        .collect()
                })
                .collect(),
            info: ModelInfo {
                frame_names: self.frame_names.clone(),
                kp: self.kp,
                kv: self.kv,
                input: InputSpec {
                    kind: self.input_kind,
                    dim: size("input_dim", self.input_dim)?,
                    phase_alpha: self.phase_alpha,
                    phase_tau: self.phase_tau,
                    min: self.input_min.clone(),
                    max: self.input_max.clone(),
                },
                dt: self.dt,
                steps: size("steps", self.steps)?,
                log_likelihood: self.log_likelihood,
                iterations: size("iterations", self.iterations)?,
                log_likelihood_history: self.log_likelihood_history.clone(),
                settings: self.settings.clone(),
            },
        })
    }
}
