//! `skill model`: trained models downloaded from the trainer as model files.

use std::path::{Path, PathBuf};

use clap::Subcommand;
use skillspring_model::TrainedModel;
use skillspring_proto::wire::ModelMessage;

use super::{run, Action, NoRequest, Remote, RemoteError, Target};
use crate::error::CliError;
use crate::io::write_json;

#[derive(Subcommand)]
pub enum ModelCommand {
    /// Download a trained model as a model file for `skill reproduce` (the latest version
    /// unless --version).
    Get {
        #[command(flatten)]
        target: Target,
        /// The model version (1, 2, ... per skill).
        #[arg(long)]
        version: Option<u64>,
        /// Where to write the model (`*.model.json`).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
}

impl ModelCommand {
    pub fn run(self) -> Result<(), CliError> {
        match self {
            ModelCommand::Get {
                target,
                version,
                output,
            } => run(&target, Action::ModelGet { version, output }),
        }
    }
}

impl Remote {
    /// Downloads `version` (or the latest), checks it is a usable model, writes it.
    pub(super) async fn model_get(
        &self,
        version: Option<u64>,
        output: &Path,
    ) -> Result<(), CliError> {
        let key = self.keys.model(&self.skill);
        let parameters = version.map(|v| format!("version={v}")).unwrap_or_default();
        let reply: ModelMessage = self.ask(&key, &parameters, None::<&NoRequest>).await?;
        let mismatch = |asked: String, got: String| RemoteError::ReplyMismatch {
            key: key.clone(),
            asked,
            got,
        };
        if reply.skill != self.skill {
            return Err(mismatch(
                format!("skill {}", self.skill),
                format!("skill {}", reply.skill),
            )
            .into());
        }
        if let Some(v) = version.filter(|&v| v != reply.version) {
            return Err(
                mismatch(format!("version {v}"), format!("version {}", reply.version)).into(),
            );
        }
        let file = reply
            .model
            .to_model_file()
            .map_err(RemoteError::reply_shape(&key))?;
        // Only a model `skill reproduce` accepts is worth a file.
        let model = TrainedModel::from_file(&file).map_err(|source| RemoteError::ReplyModel {
            key: key.clone(),
            source,
        })?;
        write_json(output, &file)?;
        eprintln!(
            "wrote model version {} of {} (K={}, {} frames, {}-D) to {}",
            reply.version,
            self.skill,
            model.gmm.components(),
            model.gmm.frames(),
            model.gmm.out_dim(),
            output.display()
        );
        Ok(())
    }
}
