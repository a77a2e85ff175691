//! A trained skill: the TP-GMM plus what reproduction needs (gains, input, dt), and its file form.

use nalgebra::{DMatrix, DVector};
use skillspring_proto::{InputKind, ModelFile, ModelInfo};

use crate::gmm::TpGmm;
use crate::linalg::{cholesky_into, NotPositiveDefinite};

/// A model as trained, ready to reproduce: the Gaussians, and what the model file says
/// besides them.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainedModel {
    pub gmm: TpGmm,
    pub info: ModelInfo,
}

/// What is wrong with a model file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("priors is empty")]
    NoComponents,
    #[error("{field} has {got} entries where {expected} are expected (K = {k}, P = {p}, V = {v})")]
    Shape {
        field: &'static str,
        got: usize,
        expected: usize,
        k: usize,
        p: usize,
        v: usize,
    },
    #[error("{field} holds a non-finite number")]
    NonFinite { field: &'static str },
    #[error("priors must be > 0 and sum to 1, got sum {sum}")]
    Priors { sum: f64 },
    #[error("sigma of component {component}, frame {frame} is not symmetric positive definite ({source})")]
    NotPositiveDefinite {
        component: usize,
        frame: usize,
        source: NotPositiveDefinite,
    },
    #[error("mu_q of component {component}, frame {frame}: {reason}")]
    NotUnit {
        component: usize,
        frame: usize,
        reason: String,
    },
    #[error("sigma of component {component}, frame {frame} is not symmetric")]
    NotSymmetric { component: usize, frame: usize },
    #[error("input.dim is {dim} but the model's Gaussians are {v}-D; need 1 <= dim < {v}")]
    InputDim { dim: usize, v: usize },
    #[error("input.dim must be 1 for {kind:?} input, got {dim}")]
    ScalarInput { kind: InputKind, dim: usize },
    #[error("frames names {names} frames but the Gaussians have {p}")]
    FrameNames { names: usize, p: usize },
    #[error("{name} must be a positive finite number, got {value}")]
    NotPositive { name: &'static str, value: f64 },
}

impl TrainedModel {
    /// The file form (docs/formats.md).
    pub fn to_file(&self) -> ModelFile {
        let g = &self.gmm;
        ModelFile {
            mu_q: g.mu_q.clone(),
            priors: g.priors.clone(),
            mu: g
                .mu
                .iter()
                .map(|c| c.iter().map(|m| m.iter().copied().collect()).collect())
                .collect(),
            sigma: g
                .sigma
                .iter()
                .map(|c| {
                    c.iter()
                        .map(|s| {
                            (0..s.nrows())
                                .map(|r| s.row(r).iter().copied().collect())
                                .collect()
                        })
                        .collect()
                })
                .collect(),
            info: self.info.clone(),
        }
    }

    /// Reads and checks a model file: shapes, finite numbers, priors, positive definite
    /// covariances.
    pub fn from_file(f: &ModelFile) -> Result<Self, ModelError> {
        let sizes = check_file(f)?;
        let gmm = gaussians(f, sizes)?;
        Ok(TrainedModel {
            gmm,
            info: f.info.clone(),
        })
    }
}

/// The model file's sizes (K, P, V) once its shapes and numbers other than the Gaussians'
/// are checked.
fn check_file(f: &ModelFile) -> Result<(usize, usize, usize), ModelError> {
    let k = f.priors.len();
    if k == 0 {
        return Err(ModelError::NoComponents);
    }
    let p = f.mu.first().map_or(0, Vec::len);
    let v = f.mu.first().and_then(|m| m.first()).map_or(0, Vec::len);
    let shape = |field, got, expected| check_shape(field, got, expected, (k, p, v));
    shape("mu", f.mu.len(), k)?;
    shape("sigma", f.sigma.len(), k)?;
    if p == 0 {
        shape("mu[0]", 0, 1)?;
    }
    shape("frames", f.info.frame_names.len(), p)?;
    if !(f.info.input.dim >= 1 && f.info.input.dim < v) {
        return Err(ModelError::InputDim {
            dim: f.info.input.dim,
            v,
        });
    }
    for (name, range) in [
        ("input.min", &f.info.input.min),
        ("input.max", &f.info.input.max),
    ] {
        if !range.is_empty() {
            shape(name, range.len(), f.info.input.dim)?;
        }
        if range.iter().any(|x| !x.is_finite()) {
            return Err(ModelError::NonFinite { field: name });
        }
    }
    if f.info.input.kind != InputKind::Task && f.info.input.dim != 1 {
        return Err(ModelError::ScalarInput {
            kind: f.info.input.kind,
            dim: f.info.input.dim,
        });
    }
    for (name, value) in [
        ("kp", f.info.kp),
        ("dt", f.info.dt),
        ("input.phase_tau", f.info.input.phase_tau),
        ("input.phase_alpha", f.info.input.phase_alpha),
    ] {
        if !(value > 0.0 && value.is_finite()) {
            return Err(ModelError::NotPositive { name, value });
        }
    }
    if !(f.info.kv >= 0.0 && f.info.kv.is_finite()) {
        return Err(ModelError::NonFinite { field: "kv" });
    }
    if f.priors.iter().any(|x| !x.is_finite()) {
        return Err(ModelError::NonFinite { field: "priors" });
    }
    let sum: f64 = f.priors.iter().sum();
    if f.priors.iter().any(|&x| x <= 0.0) || (sum - 1.0).abs() > 1e-9 {
        return Err(ModelError::Priors { sum });
    }
    Ok((k, p, v))
}

/// The Gaussians of a model file of sizes (K, P, V): finite, symmetric, positive definite.
fn gaussians(f: &ModelFile, (k, p, v): (usize, usize, usize)) -> Result<TpGmm, ModelError> {
    let shape = |field, got, expected| check_shape(field, got, expected, (k, p, v));
    let mu_q = orientation_means(f, (k, p, v))?;
    // With orientation the covariances are over [u; y; three tangent coordinates].
    let sv = if mu_q.is_some() { v + 3 } else { v };
    let mut gmm = TpGmm {
        mu_q,
        priors: f.priors.clone(),
        mu: vec![],
        sigma: vec![],
        input_dim: f.info.input.dim,
    };
    for i in 0..k {
        shape("mu[i]", f.mu[i].len(), p)?;
        shape("sigma[i]", f.sigma[i].len(), p)?;
        let (mut mus, mut sigmas) = (vec![], vec![]);
        for j in 0..p {
            shape("mu[i][j]", f.mu[i][j].len(), v)?;
            shape("sigma[i][j]", f.sigma[i][j].len(), sv)?;
            for row in &f.sigma[i][j] {
                shape("sigma[i][j][r]", row.len(), sv)?;
            }
            let mu = DVector::from_column_slice(&f.mu[i][j]);
            let sigma = DMatrix::from_fn(sv, sv, |r, c| f.sigma[i][j][r][c]);
            if mu.iter().any(|x| !x.is_finite()) {
                return Err(ModelError::NonFinite { field: "mu" });
            }
            if sigma.iter().any(|x| !x.is_finite()) {
                return Err(ModelError::NonFinite { field: "sigma" });
            }
            let scale = sigma.amax();
            if (&sigma - sigma.transpose()).amax() > 1e-9 * scale {
                return Err(ModelError::NotSymmetric {
                    component: i,
                    frame: j,
                });
            }
            let mut l = DMatrix::zeros(sv, sv);
            cholesky_into(&sigma, &mut l).map_err(|source| ModelError::NotPositiveDefinite {
                component: i,
                frame: j,
                source,
            })?;
            mus.push(mu);
            sigmas.push(sigma);
        }
        gmm.mu.push(mus);
        gmm.sigma.push(sigmas);
    }
    Ok(gmm)
}

/// The orientation means of a model file, K x P unit quaternions (1 % from unit norm is
/// refused, as in demos; kept as written, so a file reads back exactly), if it has them.
fn orientation_means(
    f: &ModelFile,
    sizes: (usize, usize, usize),
) -> Result<Option<Vec<Vec<[f64; 4]>>>, ModelError> {
    let Some(mu_q) = &f.mu_q else {
        return Ok(None);
    };
    check_shape("mu_q", mu_q.len(), sizes.0, sizes)?;
    let mut out = Vec::with_capacity(mu_q.len());
    for (i, row) in mu_q.iter().enumerate() {
        check_shape("mu_q[i]", row.len(), sizes.1, sizes)?;
        let unit: Result<Vec<_>, _> = row
            .iter()
            .enumerate()
            .map(|(j, &q)| {
                skillspring_proto::quat::unit_quaternion(q)
                    .map(|_| q)
                    .map_err(|reason| ModelError::NotUnit {
                        component: i,
                        frame: j,
                        reason,
                    })
            })
            .collect();
        out.push(unit?);
    }
    Ok(Some(out))
}

/// A field's length against what K, P and V make it.
fn check_shape(
    field: &'static str,
    got: usize,
    expected: usize,
    (k, p, v): (usize, usize, usize),
) -> Result<(), ModelError> {
    if got == expected {
        Ok(())
    } else {
        Err(ModelError::Shape {
            field,
            got,
            expected,
            k,
            p,
            v,
        })
    }
}
