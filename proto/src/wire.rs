//! Messages on zenoh and their codec: bincode 2 over serde, fixed-width little-endian integers,
//! so that every `Vec<f64>` is a u64 length followed by the numbers, which a Python client reads
//! with one `numpy.frombuffer`. Matrices travel flat and row-major with their sizes beside
//! them. Every payload carries a schema name with a version (`Message::SCHEMA`), sent as the
//! zenoh encoding's schema; decoding checks it. `proto/WIRE.md` documents the bytes.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::files::{
    Demo, FrameMatrix, FrameOffset, FrameSpec, InputKind, InputSpec, ModelFile, ModelInfo,
    ReproFile, Rows, SampledPath, TrainingSettings,
};
pub use crate::lifecycle::ReproducerState;

/// The zenoh encoding every payload is sent with; its schema is the message's `SCHEMA`.
pub const ENCODING: &str = "application/octet-stream";

/// A message type of the wire protocol.
pub trait Message: Serialize + DeserializeOwned {
    /// `skillspring/<Name>/<version>`: a receiver refuses any other.
    const SCHEMA: &'static str;
}

/// The full encoding string of a message, as zenoh prints it: `application/octet-stream;<schema>`.
pub fn encoding_of<M: Message>() -> String {
    format!("{ENCODING};{}", M::SCHEMA)
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

/// Encodes a message.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    // Serialising plain data into a Vec cannot fail.
    bincode::serde::encode_to_vec(message, config()).expect("bincode encoding of plain data")
}

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error(
        "expected a {expected} payload (encoding `{ENCODING};{expected}`), got encoding `{got}`"
    )]
    WrongSchema { expected: &'static str, got: String },
    #[error("malformed {schema} payload: {detail}")]
    Malformed {
        schema: &'static str,
        detail: String,
    },
    #[error("malformed {schema} payload: {extra} bytes after the message")]
    TrailingBytes { schema: &'static str, extra: usize },
}

/// Decodes a message after checking the encoding it came with (`encoding_of::<M>()`).
pub fn decode<M: Message>(encoding: &str, bytes: &[u8]) -> Result<M, DecodeError> {
    if encoding != encoding_of::<M>() {
        return Err(DecodeError::WrongSchema {
            expected: M::SCHEMA,
            got: encoding.to_string(),
        });
    }
    decode_bytes(bytes)
}

/// Decodes the bytes of a message whose schema is already known. Bounded by the payload:
/// no claimed length is believed before its bytes are there (`decoder`).
pub fn decode_bytes<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (m, used) =
        crate::decoder::decode_prefix::<M>(bytes).map_err(|e| DecodeError::Malformed {
            schema: M::SCHEMA,
            detail: e.to_string(),
        })?;
    if used != bytes.len() {
        return Err(DecodeError::TrailingBytes {
            schema: M::SCHEMA,
            extra: bytes.len() - used,
        });
    }
    Ok(m)
}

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
/// empty `t` means `n * dt`, `input_dim` 0 means no task variables.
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
}

/// A demonstration of a skill with the context it needs: `dt` and the frame names.
/// `request_id` (0: none) makes an add idempotent: the trainer answers a repeated id of the
/// same skill with the first answer instead of storing the demo twice, so a client may retry
/// after a timeout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoUpload {
    pub dt: f64,
    pub frame_names: Vec<String>,
    pub demo: WireDemo,
    pub request_id: u64,
}
impl Message for DemoUpload {
    const SCHEMA: &'static str = "skillspring/DemoUpload/2";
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
/// K*P*V*V (row-major per matrix).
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
}

/// A model of a skill with its version (1, 2, ... per skill). Version 2: the model's
/// `TrainingSettings` gained `smooth`; version 3: `variable_stiffness`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMessage {
    pub skill: String,
    pub version: u64,
    pub model: WireModel,
}
impl Message for ModelMessage {
    const SCHEMA: &'static str = "skillspring/ModelMessage/3";
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorCode {
    /// The request is malformed or invalid (the message says what and where).
    BadRequest,
    NotFound,
    /// It conflicts with the current state (e.g. a training already running).
    Conflict,
    TooLarge,
    /// The service cannot do it now (e.g. shutting down, disk full).
    Unavailable,
    Internal,
}

/// Every error reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    pub code: ErrorCode,
    pub message: String,
}
impl Message for ErrorReply {
    const SCHEMA: &'static str = "skillspring/ErrorReply/1";
}

/// A flat array whose length does not match the sizes that come with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    #[error("{field} has {got} numbers but {expected} were expected")]
    Length {
        field: String,
        got: usize,
        expected: usize,
    },
    #[error("{field} row {row} has {got} entries but {expected} were expected")]
    Ragged {
        field: String,
        row: usize,
        got: usize,
        expected: usize,
    },
    #[error("{field}: {got} is too large")]
    TooLarge { field: &'static str, got: u64 },
    #[error("{field}: the sizes {sizes:?} multiply past the addressable range")]
    Overflow { field: String, sizes: Vec<usize> },
}

/// Refuses a flat array of `got` numbers where `expected` belong.
fn check_length(field: &str, got: usize, expected: usize) -> Result<(), ShapeError> {
    if got != expected {
        return Err(ShapeError::Length {
            field: field.to_string(),
            got,
            expected,
        });
    }
    Ok(())
}

/// The product of sizes that came from the wire, checked (K*P*V*V can overflow).
fn product(field: &str, sizes: &[usize]) -> Result<usize, ShapeError> {
    sizes
        .iter()
        .try_fold(1usize, |acc, &s| acc.checked_mul(s))
        .ok_or_else(|| ShapeError::Overflow {
            field: field.to_string(),
            sizes: sizes.to_vec(),
        })
}

fn flatten(field: &str, rows: &[Vec<f64>], width: usize) -> Result<Vec<f64>, ShapeError> {
    let mut out = Vec::with_capacity(rows.len() * width);
    for (row, r) in rows.iter().enumerate() {
        if r.len() != width {
            return Err(ShapeError::Ragged {
                field: field.to_string(),
                row,
                got: r.len(),
                expected: width,
            });
        }
        out.extend_from_slice(r);
    }
    Ok(out)
}

fn unflatten(
    field: &str,
    flat: &[f64],
    rows: usize,
    width: usize,
) -> Result<Vec<Vec<f64>>, ShapeError> {
    let expected = product(field, &[rows, width])?;
    if flat.len() != expected || (width == 0 && rows != 0) {
        return Err(ShapeError::Length {
            field: field.to_string(),
            got: flat.len(),
            expected,
        });
    }
    Ok(flat.chunks(width.max(1)).map(<[f64]>::to_vec).collect())
}

/// Sizes from the wire that must fit in memory before anything is allocated from them.
fn size(field: &'static str, v: u64) -> Result<usize, ShapeError> {
    if v > u32::MAX as u64 {
        return Err(ShapeError::TooLarge { field, got: v });
    }
    Ok(v as usize)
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
    /// The flat form of a model file.
    pub fn from_model_file(m: &ModelFile) -> Result<Self, ShapeError> {
        let k = m.priors.len();
        let p = m.mu.first().map_or(0, Vec::len);
        let v = m.mu.first().and_then(|c| c.first()).map_or(0, Vec::len);
        let mut mu = Vec::with_capacity(k * p * v);
        let mut sigma = Vec::with_capacity(k * p * v * v);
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
                sigma.extend(flatten(&format!("sigma[{i}][{j}]"), s_ij, v)?);
                check_length(&format!("sigma[{i}][{j}]"), s_ij.len(), v)?;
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
        })
    }

    /// The file form, checking every length against the sizes.
    pub fn to_model_file(&self) -> Result<ModelFile, ShapeError> {
        let (k, p, v) = (
            size("components", self.components)?,
            size("frames", self.frames)?,
            size("dim", self.dim)?,
        );
        check_length("priors", self.priors.len(), k)?;
        let mu = unflatten("mu", &self.mu, product("mu", &[k, p])?, v)?;
        let sigma = unflatten("sigma", &self.sigma, product("sigma", &[k, p, v])?, v)?;
        Ok(ModelFile {
            priors: self.priors.clone(),
            mu: (0..k).map(|i| mu[i * p..(i + 1) * p].to_vec()).collect(),
            sigma: (0..k)
                .map(|i| {
                    (0..p)
                        .map(|j| sigma[(i * p + j) * v..(i * p + j + 1) * v].to_vec())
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

/// A pose of one candidate frame (`<prefix>/frames/<skill>/<frame>`): `world = A local + b`,
/// `a` D*D row-major, `b` D, measured at `captured_ns`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePose {
    pub a: Vec<f64>,
    pub b: Vec<f64>,
    /// When the pose was measured: UNIX time (ns) on the publisher's clock. A reproducer judges
    /// the pose's age on it (a buffered or replayed pose is not fresh), within a tolerance for
    /// the offset between the two hosts' clocks.
    pub captured_ns: u64,
}
impl Message for FramePose {
    const SCHEMA: &'static str = "skillspring/FramePose/2";
}

/// Now as UNIX time in nanoseconds, the clock of `FramePose::captured_ns` (0 if the system
/// clock is before 1970).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlCommand {
    /// Start (or resume) the skill's clock.
    Start,
    /// Pause it (commands keep the attractor where it is).
    Stop,
    /// Back to the start of the skill (t = 0, phase 1), paused.
    Reset,
    /// Time scaling: the skill's clock runs `time_scale` times as fast as the wall clock.
    SetTimeScale,
    /// Follow another skill (its latest model).
    SelectSkill,
    /// Only the status.
    Status,
}

/// A control request to a robot's reproducers (`<prefix>/reproducer/<robot>/control`), sent
/// to every one of them (a robot has one per effector); each one it addresses replies with its
/// `ReproducerStatus`, the others do not reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducerControl {
    pub command: ControlCommand,
    /// For `SetTimeScale`.
    pub time_scale: f64,
    /// For `SelectSkill`.
    pub skill: String,
    /// The effector whose reproducer the request is for; `None`: every reproducer of the robot.
    pub effector: Option<u64>,
    /// Who asks, for the reproducer's log: the sender's zenoh session id. Declared by the
    /// sender, so it proves nothing (the router's per-robot rules are the guard).
    pub requester: String,
}
impl Message for ReproducerControl {
    /// Version 2: `effector` and `requester`.
    const SCHEMA: &'static str = "skillspring/ReproducerControl/2";
}

impl ReproducerControl {
    /// `command` to every reproducer of the robot, with no time scale or skill.
    pub fn new(command: ControlCommand) -> Self {
        ReproducerControl {
            command,
            time_scale: 0.0,
            skill: String::new(),
            effector: None,
            requester: String::new(),
        }
    }

    /// Whether the reproducer driving `effector` is addressed.
    pub fn addresses(&self, effector: u64) -> bool {
        self.effector.is_none_or(|e| e == effector)
    }
}

/// A frame of a reproducer's model whose latest pose is older than the configured age.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StaleFrame {
    /// The frame's name in the model.
    pub name: String,
    /// Seconds since its latest good pose arrived; `None` while it has had none.
    pub age_s: Option<f64>,
}

/// Where a reproducer is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducerStatus {
    pub robot: String,
    pub skill: String,
    /// The lifecycle state (`lifecycle`): whether the command drives or holds, and why.
    pub state: ReproducerState,
    /// 0 while it has no model.
    pub model_version: u64,
    /// A Start (or autostart) is in force: the skill runs once its frames are fresh.
    pub running: bool,
    /// The skill's clock (s).
    pub t: f64,
    pub time_scale: f64,
    pub ticks: u64,
    /// Bit j set: frame j is older than the configured age.
    pub stale_frames: u64,
    /// The stale frames by name, with their ages (the bits of `stale_frames`).
    pub stale: Vec<StaleFrame>,
    /// The effector this reproducer drives.
    pub effector: u64,
    /// Models refused since start: they did not match the binding (skill, D, input kind,
    /// frame names) or broke a limit (kp); the running model ran on.
    pub refused_models: u64,
    /// Frame poses refused since start (non-finite, singular A, no or a future capture time,
    /// a non-unit effector orientation); the frame kept its last good pose.
    pub refused_poses: u64,
    /// Ticks that failed and were answered with a hold.
    pub tick_errors: u64,
}
impl Message for ReproducerStatus {
    /// Version 3: `stale` and `effector`.
    const SCHEMA: &'static str = "skillspring/ReproducerStatus/3";
}

impl ReproducerStatus {
    /// The state holds the robot as a Stop asks: `Stopped`, or `Idle` with no model to run.
    pub fn holds_as_stopped(&self) -> bool {
        matches!(self.state, ReproducerState::Stopped | ReproducerState::Idle)
    }
}

/// Downsampled state of the loop (`<prefix>/reproducer/<robot>/telemetry`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReproducerTelemetry {
    pub robot: String,
    /// The skill followed and the effector driven: a robot's arms are reproducers of their
    /// own, publishing on the same key.
    pub skill: String,
    pub effector: u64,
    /// The lifecycle state at this tick; telemetry flows in every state (D = 0 without a
    /// model).
    pub state: ReproducerState,
    pub model_version: u64,
    pub state_seq: u64,
    /// The skill's clock (s).
    pub t: f64,
    /// The driving input u (U).
    pub input: Vec<f64>,
    /// y_hat (D), its covariance (D*D), K^P (D*D), the measured x (D).
    pub attractor: Vec<f64>,
    pub attractor_cov: Vec<f64>,
    pub stiffness: Vec<f64>,
    pub x: Vec<f64>,
    /// r_j (P).
    pub relevance: Vec<f64>,
    /// r_jd (P*D, `[j][d]` at `j*D + d`): frame j's relevance along world axis d; each axis
    /// sums to 1 over the frames (METHOD.md item 8b).
    pub relevance_axes: Vec<f64>,
    pub stale_frames: u64,
}
impl Message for ReproducerTelemetry {
    /// Version 3: `relevance_axes`; 4: `skill` and `effector`.
    const SCHEMA: &'static str = "skillspring/ReproducerTelemetry/4";
}

/// Loop statistics (published every second on the telemetry key's `/stats` sibling, and
/// printed at exit): state-to-command latency and tick compute time percentiles.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LoopStats {
    pub ticks: u64,
    /// Ticks whose command left more than one period after the state's timestamp.
    pub late_ticks: u64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_p999_us: f64,
    pub latency_max_us: f64,
    pub tick_p50_us: f64,
    pub tick_p99_us: f64,
    pub tick_max_us: f64,
    /// The effector this loop drives: a two-armed robot's reproducers publish on one key.
    pub effector: u64,
}
impl Message for LoopStats {
    /// Version 2: `effector`.
    const SCHEMA: &'static str = "skillspring/LoopStats/2";
}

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
}
impl Message for ReproduceRequest {
    const SCHEMA: &'static str = "skillspring/ReproduceRequest/1";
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
    /// r_jd per step, `[n][j][d]` at `(n*P + j)*D + d` (METHOD.md item 8b).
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
}
impl Message for Reproduction {
    /// Version 2: `relevance_axes`.
    const SCHEMA: &'static str = "skillspring/Reproduction/2";
}

fn flatten_all<'a>(
    field: &str,
    rows: impl IntoIterator<Item = &'a Vec<Vec<f64>>>,
    width: usize,
) -> Result<Vec<f64>, ShapeError> {
    let mut out = Vec::new();
    for r in rows {
        out.extend(flatten(field, r, width)?);
    }
    Ok(out)
}

fn matrices(
    field: &str,
    flat: &[f64],
    n: usize,
    d: usize,
) -> Result<Vec<Vec<Vec<f64>>>, ShapeError> {
    unflatten(field, flat, product(field, &[n, d])?, d)
        .map(|rows| rows.chunks(d.max(1)).map(<[_]>::to_vec).collect())
}

/// `n` blocks of `rows` x `width`, row-major (`n` already checked against a decoded array, so
/// that it is bounded by the payload).
fn blocks(
    field: &str,
    flat: &[f64],
    n: usize,
    rows: usize,
    width: usize,
) -> Result<Vec<Rows>, ShapeError> {
    let all = unflatten(field, flat, product(field, &[n, rows])?, width)?;
    if rows == 0 {
        return Ok(vec![Vec::new(); n]);
    }
    Ok(all.chunks(rows).map(<[_]>::to_vec).collect())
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
        Ok(ReproFile {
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
