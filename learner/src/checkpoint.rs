//! Learner checkpoints: `<dir>/step-<020>/` holding `ddpg.safetensors` (nets, targets, optimiser
//! state, step) and `meta.json`, written to a temporary folder, fsynced, renamed into place, and
//! only then marked complete with a `DONE` file. A folder without `DONE` is skipped with a warning.

use std::fs;
use std::path::{Path, PathBuf};

use durable::folder::{self, Staging};
use serde::{Deserialize, Serialize};

pub const STATE_FILE: &str = "ddpg.safetensors";
pub const META_FILE: &str = "meta.json";
pub const DONE_FILE: &str = folder::DONE;
const PREFIX: &str = "step-";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error(transparent)]
    Io(#[from] durable::IoError),
    #[error("{path}: {message}")]
    Corrupt { path: PathBuf, message: String },
    #[error("saving the learner state: {0}")]
    Model(#[from] model::ModelError),
    #[error("{}: no such folder", .0.display())]
    NoSuchFolder(PathBuf),
    #[error(
        "{}: no complete learner checkpoint there (a step-*/ folder with DONE, or checkpoints/ or learner/checkpoints/ holding some)",
        .0.display()
    )]
    NoneThere(PathBuf),
}

fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> CheckpointError + 'a {
    move |source| durable::io(op, path)(source).into()
}

/// What a checkpoint records beside the DDPG state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub learner_step: u64,
    /// The last published weights version, so a resumed learner keeps versions increasing.
    pub weights_version: u64,
}

fn step_dir_name(step: u64) -> String {
    format!("{PREFIX}{step:020}")
}

/// Fsyncs a file or a folder.
fn fsync(path: &Path) -> Result<(), CheckpointError> {
    durable::fsync(path).map_err(io("fsync", path))
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    durable::write_synced(path, bytes).map_err(io("write", path))
}

/// Writes one checkpoint of `ddpg` under `dir` and prunes all but the newest `keep` complete
/// ones. Returns the checkpoint's folder.
pub fn write(
    dir: &Path,
    ddpg: &model::Ddpg,
    meta: &Meta,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    let name = step_dir_name(meta.learner_step);
    let target = dir.join(&name);
    let staging = Staging::begin(dir, &name).map_err(io("create", &target))?;
    let tmp = staging.path();
    let state = tmp.join(STATE_FILE);
    ddpg.save(&state)?;
    fsync(&state)?;
    let meta_json = serde_json::to_vec_pretty(meta).map_err(|e| CheckpointError::Corrupt {
        path: tmp.join(META_FILE),
        message: e.to_string(),
    })?;
    write_synced(&tmp.join(META_FILE), &meta_json)?;
    // The same step written again (e.g. the final checkpoint right after a periodic one)
    // replaces the folder.
    let done = staging
        .rename()
        .map_err(io("rename into place", &target))?
        .finish(b"")
        .map_err(io("mark complete", &target))?;
    prune(dir, keep)?;
    Ok(done)
}

/// Complete checkpoints under `dir`, oldest first. Incomplete ones are logged and skipped.
pub fn complete(dir: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
    let mut out = Vec::new();
    for f in folder::list(dir, PREFIX).map_err(io("read", dir))? {
        if f.complete {
            out.push((f.id, f.path));
        } else {
            tracing::warn!(path = %f.path.display(), "skipping incomplete learner checkpoint (no DONE)");
        }
    }
    Ok(out)
}

/// The newest complete checkpoint under `dir`, if any.
pub fn latest(dir: &Path) -> Result<Option<PathBuf>, CheckpointError> {
    Ok(complete(dir)?.pop().map(|(_, p)| p))
}

/// The checkpoint a user pointed at: a complete checkpoint folder itself, else the newest complete
/// one in `p/checkpoints/` (a learner's state folder), else in `p` (a checkpoints folder), else in
/// `p/learner/checkpoints/` (a run folder).
pub fn resolve(p: &Path) -> Result<PathBuf, CheckpointError> {
    if folder::is_complete(p) {
        return Ok(p.to_path_buf());
    }
    for dir in [
        p.join("checkpoints"),
        p.to_path_buf(),
        p.join("learner").join("checkpoints"),
    ] {
        if let Some(c) = latest(&dir)? {
            return Ok(c);
        }
    }
    if !p.exists() {
        return Err(CheckpointError::NoSuchFolder(p.to_path_buf()));
    }
    Err(CheckpointError::NoneThere(p.to_path_buf()))
}

/// Reads a checkpoint folder: its meta and the DDPG state on `device`.
pub fn load(path: &Path, device: model::Device) -> Result<(Meta, model::Ddpg), CheckpointError> {
    if !folder::is_complete(path) {
        return Err(CheckpointError::Corrupt {
            path: path.to_path_buf(),
            message: "not a complete learner checkpoint (no DONE file)".into(),
        });
    }
    let meta_path = path.join(META_FILE);
    let bytes = fs::read(&meta_path).map_err(io("read", &meta_path))?;
    let meta: Meta = serde_json::from_slice(&bytes).map_err(|e| CheckpointError::Corrupt {
        path: meta_path.clone(),
        message: e.to_string(),
    })?;
    let ddpg = model::Ddpg::load(path.join(STATE_FILE), device)?;
    if ddpg.step() != meta.learner_step {
        return Err(CheckpointError::Corrupt {
            path: path.to_path_buf(),
            message: format!(
                "meta says step {} but the state holds step {}",
                meta.learner_step,
                ddpg.step()
            ),
        });
    }
    Ok((meta, ddpg))
}

/// Keeps the newest `keep` complete checkpoints; removes older ones, incomplete ones older than
/// those, and leftover temporary folders.
fn prune(dir: &Path, keep: usize) -> Result<(), CheckpointError> {
    let failed = folder::prune(dir, PREFIX, keep).map_err(io("read", dir))?;
    match failed.into_iter().next() {
        Some((path, e)) => Err(io("remove", &path)(e)),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> model::Ddpg {
        let cfg = model::DdpgConfig {
            hidden: vec![8, 8],
            ..Default::default()
        };
        model::Ddpg::new(cfg, model::Device::Cpu).unwrap()
    }

    #[test]
    fn round_trip_prune_and_incomplete_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let mut d = small();
        let b = model::Batch::synthetic(16, 20, 2, 1, model::Device::Cpu).unwrap();
        for step in 1..=3u64 {
            d.update(&b).unwrap();
            write(
                dir.path(),
                &d,
                &Meta {
                    learner_step: step,
                    weights_version: step * 10,
                },
                2,
            )
            .unwrap();
        }
        let all = complete(dir.path()).unwrap();
        assert_eq!(all.iter().map(|(s, _)| *s).collect::<Vec<_>>(), vec![2, 3]);
        // A crash after the rename but before DONE leaves a folder that must be ignored.
        let torn = dir.path().join(step_dir_name(4));
        fs::create_dir(&torn).unwrap();
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        fs::write(torn.join(STATE_FILE), b"garbage").unwrap();
        let newest = latest(dir.path()).unwrap().unwrap();
        let (meta, loaded) = load(&newest, model::Device::Cpu).unwrap();
        assert_eq!(
            meta,
            Meta {
                learner_step: 3,
                weights_version: 30
            }
        );
        assert_eq!(loaded.step(), 3);
        assert_eq!(loaded.actor_bytes().unwrap(), d.actor_bytes().unwrap());
        assert!(load(&torn, model::Device::Cpu).is_err());
    }

    #[test]
    fn resolve_finds_the_newest_complete_checkpoint_from_any_level() {
        let state = tempfile::tempdir().unwrap();
        let ckpts = state.path().join("checkpoints");
        let d = small();
        for step in [5u64, 9] {
            let meta = Meta {
                learner_step: step,
                weights_version: step,
            };
            write(&ckpts, &d, &meta, 3).unwrap();
        }
        let newest = ckpts.join(step_dir_name(9));
        assert_eq!(
            resolve(state.path()).unwrap(),
            newest,
            "a learner state folder"
        );
        assert_eq!(resolve(&ckpts).unwrap(), newest, "a checkpoints folder");
        let run = tempfile::tempdir().unwrap();
        write(
            &run.path().join("learner").join("checkpoints"),
            &d,
            &Meta {
                learner_step: 3,
                weights_version: 3,
            },
            3,
        )
        .unwrap();
        assert_eq!(
            resolve(run.path()).unwrap(),
            run.path()
                .join("learner")
                .join("checkpoints")
                .join(step_dir_name(3)),
            "a run folder"
        );
        let older = ckpts.join(step_dir_name(5));
        assert_eq!(resolve(&older).unwrap(), older, "a checkpoint itself");
        // A torn checkpoint is never chosen, even when it is newer.
        fs::create_dir(ckpts.join(step_dir_name(12))).unwrap();
        assert_eq!(resolve(state.path()).unwrap(), newest);

        let missing = state.path().join("nope");
        let e = resolve(&missing).unwrap_err();
        assert!(matches!(e, CheckpointError::NoSuchFolder(_)), "{e}");
        assert!(e.to_string().contains("no such folder"), "{e}");
        let empty = tempfile::tempdir().unwrap();
        let e = resolve(empty.path()).unwrap_err();
        assert!(
            e.to_string().contains("no complete learner checkpoint"),
            "{e}"
        );
    }
}
