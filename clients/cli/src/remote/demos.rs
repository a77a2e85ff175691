//! `skill demo`: the demonstrations a trainer stores for a skill (add, ls, get, rm, restore).

use std::path::{Path, PathBuf};

use clap::Subcommand;
use skillspring_proto::link::LinkError;
use skillspring_proto::wire::{
    new_request_id, DemoAdded, DemoDeleted, DemoList, DemoUpload, ShapeError, WireDemo,
};
use skillspring_proto::DemosFile;

use super::{run, Action, NoRequest, Remote, RemoteError, Target};
use crate::error::CliError;
use crate::io::{read_json, write_json};

#[derive(Subcommand)]
pub enum DemoCommand {
    /// Upload every demonstration of a demos file to a skill, in order; prints the id the
    /// trainer gave each, and stops at the first one it refuses.
    Add {
        #[command(flatten)]
        target: Target,
        /// Demonstrations (`*.demos.json`, see docs/formats.md).
        demos: PathBuf,
    },
    /// List a skill's stored demonstrations: id, samples, dimension.
    #[command(visible_alias = "list")]
    Ls {
        #[command(flatten)]
        target: Target,
    },
    /// Download one stored demonstration as a demos file (with one demo).
    Get {
        #[command(flatten)]
        target: Target,
        id: u64,
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
    },
    /// Delete one stored demonstration: it goes to the trainer's trash, restorable for its
    /// trash time (`--trash-seconds`, a week by default). The trainer logs who asked.
    #[command(visible_alias = "delete")]
    Rm {
        #[command(flatten)]
        target: Target,
        id: u64,
    },
    /// Bring a deleted demonstration back from the trash, under its id, until the trainer's
    /// trash time has passed.
    Restore {
        #[command(flatten)]
        target: Target,
        id: u64,
    },
}

/// The upload of every demo of a demos file, in order; a demo whose rows do not fit its first
/// row fails with its index.
pub fn uploads(file: &DemosFile) -> Result<Vec<DemoUpload>, (usize, ShapeError)> {
    file.demos
        .iter()
        .enumerate()
        .map(|(index, demo)| {
            Ok(DemoUpload {
                dt: file.dt,
                frame_names: file.frames.clone(),
                demo: WireDemo::from_demo(demo).map_err(|e| (index, e))?,
                request_id: 0,
            })
        })
        .collect()
}

impl DemoCommand {
    pub fn run(self) -> Result<(), CliError> {
        match self {
            DemoCommand::Add { target, demos } => {
                // Read and convert the whole file first: a bad demo 3 must not leave 0-2 stored.
                let file: DemosFile = read_json(&demos)?;
                let uploads = uploads(&file).map_err(|(index, source)| RemoteError::DemoShape {
                    path: demos.clone(),
                    index,
                    source,
                })?;
                run(
                    &target,
                    Action::DemoAdd {
                        path: demos,
                        uploads,
                    },
                )
            }
            DemoCommand::Ls { target } => run(&target, Action::DemoList),
            DemoCommand::Get { target, id, output } => run(&target, Action::DemoGet { id, output }),
            DemoCommand::Rm { target, id } => run(&target, Action::DemoRemove { id }),
            DemoCommand::Restore { target, id } => run(&target, Action::DemoRestore { id }),
        }
    }
}

impl Remote {
    pub(super) async fn demo_add(
        &self,
        path: &Path,
        uploads: &[DemoUpload],
    ) -> Result<(), CliError> {
        let key = self.keys.demo_add(&self.skill);
        let mut added = Vec::with_capacity(uploads.len());
        for (index, upload) in uploads.iter().enumerate() {
            // One request id per demo, kept across the retry: a demo whose reply was lost
            // (timeout) is answered again, not stored twice.
            let upload = DemoUpload {
                request_id: new_request_id(),
                ..upload.clone()
            };
            let mut reply = self.ask::<_, DemoAdded>(&key, "", Some(&upload)).await;
            if let Err(LinkError::NoReply { .. }) = reply {
                eprintln!("demo {index}: no reply in time, sending it again");
                reply = self.ask::<_, DemoAdded>(&key, "", Some(&upload)).await;
            }
            match reply {
                Ok(reply) => {
                    println!("demo {index}: id {} ({} samples)", reply.id, reply.samples);
                    added.push(reply.id);
                }
                Err(source) => {
                    return Err(RemoteError::DemoRefused {
                        path: path.to_path_buf(),
                        index,
                        total: uploads.len(),
                        added,
                        source,
                    }
                    .into())
                }
            }
        }
        eprintln!(
            "added {} demos from {} to {}",
            added.len(),
            path.display(),
            self.skill
        );
        Ok(())
    }

    pub(super) async fn demo_list(&self) -> Result<(), CliError> {
        let key = self.keys.demo_list(&self.skill);
        let list: DemoList = self.fetch(&key).await?;
        eprintln!(
            "{}: {} demos, dt {} s, frames: {}",
            list.skill,
            list.demos.len(),
            list.dt,
            list.frame_names.join(", ")
        );
        println!("{:>8}  {:>8}  {:>4}", "id", "samples", "dim");
        for d in &list.demos {
            println!("{:>8}  {:>8}  {:>4}", d.id, d.samples, d.dim);
        }
        Ok(())
    }

    pub(super) async fn demo_get(&self, id: u64, output: &Path) -> Result<(), CliError> {
        let key = self.keys.demo_get(&self.skill, id);
        let upload: DemoUpload = self.fetch(&key).await?;
        let demo = upload
            .demo
            .to_demo()
            .map_err(RemoteError::reply_shape(&key))?;
        let samples = demo.x.len();
        let file = DemosFile {
            dt: upload.dt,
            frames: upload.frame_names,
            demos: vec![demo],
        };
        write_json(output, &file)?;
        eprintln!(
            "wrote demo {id} of {} ({samples} samples) to {}",
            self.skill,
            output.display()
        );
        Ok(())
    }

    pub(super) async fn demo_remove(&self, id: u64) -> Result<(), CliError> {
        let key = self.keys.demo_delete(&self.skill, id);
        let reply: DemoDeleted = self
            .ask(&key, &self.requester(), None::<&NoRequest>)
            .await?;
        println!("deleted demo {} of {}", reply.id, self.skill);
        eprintln!(
            "it is in the trainer's trash: `skill demo restore --skill {} {}` brings it back",
            self.skill, reply.id
        );
        Ok(())
    }

    pub(super) async fn demo_restore(&self, id: u64) -> Result<(), CliError> {
        let key = self.keys.demo_restore(&self.skill, id);
        let reply: DemoAdded = self
            .ask(&key, &self.requester(), None::<&NoRequest>)
            .await?;
        println!(
            "restored demo {} of {} ({} samples)",
            reply.id, self.skill, reply.samples
        );
        Ok(())
    }

    /// The parameters naming this session to the trainer's log (`requester`, WIRE.md).
    fn requester(&self) -> String {
        format!("requester={}", self.session.zid())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skillspring_proto::{Demo, FrameMatrix, FrameOffset, FrameSpec};

    fn demo(rows: Vec<Vec<f64>>) -> Demo {
        Demo {
            q: None,
            t: None,
            x: rows,
            dx: None,
            ddx: None,
            input: None,
            frames: vec![FrameSpec {
                a: FrameMatrix::Constant(vec![vec![1.0, 0.0], vec![0.0, 1.0]]),
                b: FrameOffset::Constant(vec![0.5, -0.5]),
            }],
        }
    }

    /// A demos file of one frame, `goal`, with a demo of each of these rows.
    fn goal_demos(dt: f64, rows: Vec<Vec<Vec<f64>>>) -> DemosFile {
        DemosFile {
            dt,
            frames: vec!["goal".into()],
            demos: rows.into_iter().map(demo).collect(),
        }
    }

    #[test]
    fn every_demo_becomes_an_upload_with_the_files_dt_and_frames() {
        let file = goal_demos(
            0.02,
            vec![
                vec![vec![0.0, 1.0], vec![2.0, 3.0], vec![4.0, 5.0]],
                vec![vec![1.0, 1.0], vec![2.0, 2.0]],
            ],
        );
        let up = uploads(&file).unwrap();
        assert_eq!(up.len(), 2);
        assert_eq!(up[0].dt, 0.02);
        assert_eq!(up[0].frame_names, vec!["goal".to_string()]);
        assert_eq!((up[0].demo.samples, up[0].demo.dim), (3, 2));
        assert_eq!(up[0].demo.x, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(up[0].demo.frames[0].a, vec![1.0, 0.0, 0.0, 1.0]);
        assert_eq!(up[0].demo.frames[0].b, vec![0.5, -0.5]);
        assert_eq!(up[1].demo.samples, 2);
        // Back to the file form unchanged (what `demo get` writes).
        assert_eq!(up[1].demo.to_demo().unwrap(), file.demos[1]);
    }

    #[test]
    fn a_ragged_demo_is_reported_by_its_index() {
        let file = goal_demos(
            0.01,
            vec![
                vec![vec![0.0, 1.0], vec![2.0, 3.0]],
                vec![vec![0.0, 1.0], vec![2.0]],
            ],
        );
        let (index, e) = uploads(&file).unwrap_err();
        assert_eq!(index, 1);
        assert_eq!(e.to_string(), "x row 1 has 1 entries but 2 were expected");
    }
}
