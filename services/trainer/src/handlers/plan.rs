//! The reproduce query (`<prefix>/reproduce/<skill>`): a plan with a stored model, as `skill
//! reproduce` computes it, its size bounded before it is computed.

use skillspring_model::gmr::CovarianceForm;
use skillspring_model::offline::{
    reproduce_with_relevance_axes, situation_from_file, world_components, ReproduceChoices,
    ReproduceSettings,
};
use skillspring_model::TrainedModel;
use skillspring_proto::link::error_reply;
use skillspring_proto::quat::given_quaternion;
use skillspring_proto::wire::*;
use skillspring_proto::FramesFile;

use super::{bad, find_model, ok, Context, Reply};
use crate::config::Limits;

fn internal(e: impl std::fmt::Display) -> ErrorReply {
    error_reply(ErrorCode::Internal, e.to_string())
}

/// A reproduction with a stored model, as `skill reproduce` computes it.
pub(super) fn plan(ctx: &Context, skill: &str, r: ReproduceRequest) -> Reply {
    let (version, file) = find_model(ctx, skill, (r.version != 0).then_some(r.version))?;
    let model = TrainedModel::from_file(&file).map_err(internal)?;
    let mut settings = choices(&r)
        .settings(&model)
        .map_err(|e| bad(e.to_string()))?;
    settings.q0 = start_orientation(&r.q0, &model)?;
    let variable = r.stiffness == StiffnessKind::Variable;
    check_reply_size(&ctx.limits, &model, &settings, variable)?;
    let frames_file = frames_file(&r, model.gmm.out_dim())?;
    let situation = situation_from_file(&frames_file, &model, settings.steps)
        .map_err(|e| bad(e.to_string()))?;
    let repro = reproduce_with_relevance_axes(&model, &situation, &r.x0, &settings)
        .map_err(|e| bad(e.to_string()))?;
    let (world_mu, world_sigma) =
        world_components(&model, &situation).map_err(|e| bad(e.to_string()))?;
    let mut reply =
        Reproduction::from_repro_file(skill, version, &repro.file, &repro.relevance_axes)
            .map_err(internal)?;
    reply.world_mu = world_mu.iter().flat_map(|m| m.iter().copied()).collect();
    // nalgebra stores column-major; the wire is row-major (symmetric anyway, but say so).
    reply.world_sigma = world_sigma
        .iter()
        .flat_map(|s| s.transpose().iter().copied().collect::<Vec<_>>())
        .collect();
    tracing::info!(skill = %skill, version, steps = settings.steps, "reproduction planned");
    ok(&reply)
}

/// A count from the wire as a size (one too large for this host saturates, and is refused by
/// the checks that follow).
fn count(n: u64) -> usize {
    usize::try_from(n).unwrap_or(usize::MAX)
}

/// What the request chooses, as the model's reproduction takes it.
fn choices(r: &ReproduceRequest) -> ReproduceChoices {
    ReproduceChoices {
        dt: r.dt,
        steps: r.steps.map(count),
        variable_stiffness: r.stiffness == StiffnessKind::Variable,
        kp_min: r.kp_min,
        kp_max: r.kp_max,
        covariance: match r.covariance {
            CovarianceKind::MomentMatched => CovarianceForm::MomentMatched,
            CovarianceKind::Paper => CovarianceForm::Paper,
        },
        samples: count(r.samples),
        seed: r.seed,
        noise_correlation: r.noise_correlation,
    }
}

/// The request's `q0` checked as `skill reproduce --q0` is ([`given_quaternion`]); empty is
/// none (the identity). A model without orientation has no use for one: refused.
fn start_orientation(q0: &[f64], model: &TrainedModel) -> Result<Option<[f64; 4]>, ErrorReply> {
    if q0.is_empty() {
        return Ok(None);
    }
    if !model.gmm.has_orientation() {
        return Err(bad(
            "q0: the model has no orientation (its demos carried no q): send q0 empty",
        ));
    }
    given_quaternion(q0)
        .map(Some)
        .map_err(|e| bad(format!("q0 {e}")))
}

/// A `Reproduction`'s bytes besides its arrays' numbers, bounded: the skill's name (at most 64
/// bytes) and its length, the seven sizes, the stiffness mode and the 20 arrays' lengths make
/// 292.
const REPLY_HEADER_BYTES: usize = 512;

/// The encoded reply's size from the model and the settings alone, at most
/// `REPLY_HEADER_BYTES` over: per step the numbers of every array `Reproduction` carries
/// (docs in proto's `wire/reproduce.rs`), and the world components once.
pub(super) fn reply_bytes(
    model: &TrainedModel,
    settings: &ReproduceSettings,
    variable: bool,
) -> usize {
    let (d, u) = (model.gmm.out_dim(), model.gmm.input_dim);
    let (k, p, v) = (model.gmm.components(), model.gmm.frames(), model.gmm.dim());
    // q_attractor 4, q_cov 3 x 3, q 4, omega 3, q_relevance P.
    let orientation = if model.gmm.has_orientation() {
        4 + 9 + 4 + 3 + p
    } else {
        0
    };
    let per_step = 1
        + u
        + 4 * d
        + d * d
        + p
        + p * d
        + k
        + 2 * d * settings.samples.min(1 << 20)
        + if variable { d * d } else { 0 }
        + orientation;
    settings
        .steps
        .saturating_mul(per_step)
        .saturating_mul(8)
        .saturating_add(8 * k * v * (v + 1))
        .saturating_add(REPLY_HEADER_BYTES)
}

/// The reply's size, known before anything is computed: over `max_reproduce_bytes` it is
/// refused as too large.
fn check_reply_size(
    limits: &Limits,
    model: &TrainedModel,
    settings: &ReproduceSettings,
    variable_stiffness: bool,
) -> Result<(), ErrorReply> {
    let bytes = reply_bytes(model, settings, variable_stiffness);
    if bytes > limits.max_reproduce_bytes {
        return Err(error_reply(
            ErrorCode::TooLarge,
            format!(
                "a reproduction of {} steps ({} samples) would be about {bytes} bytes, over the limit of {} bytes (max_reproduce_bytes)",
                settings.steps, settings.samples, limits.max_reproduce_bytes
            ),
        ));
    }
    Ok(())
}

/// The request's frames and input rows, as a frames file for a model of `d` dimensions.
fn frames_file(r: &ReproduceRequest, d: usize) -> Result<FramesFile, ErrorReply> {
    let frames = r
        .frames
        .iter()
        .enumerate()
        .map(|(j, f)| f.to_spec(j, f.poses(d), d))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(e.to_string()))?;
    let input = match (count(r.input_dim), r.input.len()) {
        (0, 0) => None,
        (0, _) => return Err(bad("input holds numbers but input_dim is 0")),
        (ru, len) if len % ru != 0 || len == 0 => {
            return Err(bad(format!(
                "input has {len} numbers, not a whole number of rows of {ru}"
            )))
        }
        (ru, _) => Some(r.input.chunks(ru).map(<[f64]>::to_vec).collect()),
    };
    Ok(FramesFile { frames, input })
}

#[cfg(test)]
mod tests;
