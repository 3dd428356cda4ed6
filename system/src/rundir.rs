//! A run folder as `hwr cluster up` lays it out, and what resuming a stopped run in it means.
//!
//! Layout: [`learner_checkpoint`] (the newest complete learner checkpoint of a run folder;
//! [`checkpoint_policy`], the actor weights in one),
//! [`prepare_resume`] (checks that a stopped run can be continued as the same experiment and cuts
//! its learning curve back to the learner's checkpoint), [`actor_seed`] (fresh actor seeds for a
//! resumed run, derived from the step it resumes at).
//!
//! What a resumed run is: the learner continues from its newest complete checkpoint (networks,
//! targets, Adam moments, step); the replay server restores its newest complete checkpoint (rows,
//! counters, rate-limiter state). Both are written periodically and on a graceful stop, so after
//! SIGTERM they describe the same moment; after a SIGKILL they are at most one checkpoint
//! interval of each apart. Evaluations the evaluator made after the learner's checkpoint are of
//! weights that no longer exist; they are dropped from `evaluations.jsonl`, and the evaluator
//! continues the file from the learner's step (`actor::evaluate::curve_last_step`).

use std::path::{Path, PathBuf};

use crate::ExperimentConfig;

/// The learner's state folder inside a run folder.
pub fn learner_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("learner")
}

/// The newest complete learner checkpoint of a run folder: (step, folder).
pub fn learner_checkpoint(run_dir: &Path) -> Result<Option<(u64, PathBuf)>, ResumeError> {
    let dir = learner_dir(run_dir).join("checkpoints");
    Ok(learner::checkpoint::complete(&dir)
        .map_err(|e| ResumeError::Checkpoint(e.to_string()))?
        .pop())
}

/// The final policy in a learner checkpoint folder: its actor's weights, as a policy file holds
/// them (what `results/<campaign>/<run>/policy.safetensors` is).
pub fn checkpoint_policy(checkpoint: &Path) -> Result<Vec<u8>, PolicyError> {
    let (_, ddpg) = learner::checkpoint::load(checkpoint, model::Device::Cpu)
        .map_err(|e| PolicyError::Load(e.to_string()))?;
    ddpg.actor_bytes()
        .map_err(|e| PolicyError::Actor(e.to_string()))
}

/// Why a checkpoint's policy could not be read.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("{0}")]
    Load(String),
    #[error("the final actor weights: {0}")]
    Actor(String),
}

/// Why a run cannot be resumed.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error(
        "the config differs from the run folder's config.toml in {0}; a resumed run must be the \
         same experiment (start it afresh without --resume, or give the same config)"
    )]
    ConfigDiffers(String),
    #[error(
        "resuming needs [replay] checkpoint_dir (and checkpoint_every), or the replay server would \
         restart empty and the run would not be the same experiment"
    )]
    NoReplayCheckpoints,
    #[error("the run folder's config.toml: {0}")]
    BadConfig(String),
    #[error("learner checkpoints: {0}")]
    Checkpoint(String),
    #[error(transparent)]
    Io(#[from] crate::files::IoError),
}

/// Where a resumed run continues.
#[derive(Clone, Debug, PartialEq)]
pub struct ResumePoint {
    pub learner_step: u64,
    pub learner_checkpoint: PathBuf,
    /// Curve points after `learner_step` that were dropped from `evaluations.jsonl`.
    pub curve_points_dropped: usize,
}

/// The sections of two configs that differ (top-level TOML keys).
pub fn config_differences(a: &ExperimentConfig, b: &ExperimentConfig) -> Vec<String> {
    let table =
        |c: &ExperimentConfig| -> toml::Table { toml::Table::try_from(c).unwrap_or_default() };
    let (ta, tb) = (table(a), table(b));
    let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| ta.get(*k) != tb.get(*k))
        .cloned()
        .collect()
}

/// Checks that the stopped run in `run_dir` can be continued with `cfg`, and prepares it: the
/// learning curve is cut back to the learner checkpoint's step. Returns `None` (and changes
/// nothing) when there is nothing to resume: no run folder, no config, or no complete learner
/// checkpoint yet; the caller then starts afresh.
pub fn prepare_resume(
    run_dir: &Path,
    cfg: &ExperimentConfig,
) -> Result<Option<ResumePoint>, ResumeError> {
    if cfg.replay.checkpoint_dir.is_none() {
        return Err(ResumeError::NoReplayCheckpoints);
    }
    let cfg_file = run_dir.join("config.toml");
    if !cfg_file.is_file() {
        return Ok(None);
    }
    let old = ExperimentConfig::from_file(&cfg_file)
        .map_err(|e| ResumeError::BadConfig(e.to_string()))?;
    let diff = config_differences(&old, cfg);
    if !diff.is_empty() {
        return Err(ResumeError::ConfigDiffers(diff.join(", ")));
    }
    let Some((step, ckpt)) = learner_checkpoint(run_dir)? else {
        return Ok(None);
    };
    let dropped = cut_curve(&run_dir.join(actor::evaluate::CURVE_FILE), step)?;
    Ok(Some(ResumePoint {
        learner_step: step,
        learner_checkpoint: ckpt,
        curve_points_dropped: dropped,
    }))
}

/// Drops the lines of a learning curve whose `learner_step` is above `step` (and unreadable
/// ones, e.g. a line cut short by a kill). Returns how many were dropped.
pub fn cut_curve(path: &Path, step: u64) -> Result<usize, ResumeError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(source) => {
            return Err(crate::files::io("read", path)(source).into());
        }
    };
    let mut kept = String::new();
    let mut dropped = 0;
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let keep = serde_json::from_str::<actor::Evaluation>(line)
            .is_ok_and(|e| e.learner_step <= step && !e.is_final);
        if keep {
            kept.push_str(line);
            kept.push('\n');
        } else {
            dropped += 1;
        }
    }
    if dropped > 0 {
        durable::write_atomic(path, kept.as_bytes()).map_err(crate::files::io("write", path))?;
    }
    Ok(dropped)
}

/// The seed of actor `id`: `seed + id` in a fresh run (as `hwr actor --id` without `--seed`);
/// in a run resumed at `resumed_at`, a seed mixed with that step, so the resumed actors don't
/// replay the exploration of the run's start.
pub fn actor_seed(seed: u64, id: u64, resumed_at: Option<u64>) -> u64 {
    let base = seed.wrapping_add(id);
    match resumed_at {
        None => base,
        Some(step) => {
            // splitmix64 of (base, step): distinct per actor and per resume point.
            let mut z = base ^ step.wrapping_mul(0x9e37_79b9_7f4a_7c15);
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eval_line(step: u64, is_final: bool) -> String {
        serde_json::to_string(&actor::Evaluation {
            learner_step: step,
            weights_version: step,
            levels: vec![],
            is_final,
        })
        .unwrap()
    }

    #[test]
    fn the_curve_is_cut_back_to_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("evaluations.jsonl");
        let text = [
            eval_line(100, false),
            eval_line(200, false),
            eval_line(300, false),
            "{\"learner_st".to_string(),
        ]
        .join("\n");
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(&p, text).unwrap();
        assert_eq!(cut_curve(&p, 200).unwrap(), 2);
        let back = std::fs::read_to_string(&p).unwrap();
        assert_eq!(back.lines().count(), 2);
        assert_eq!(cut_curve(&p, 200).unwrap(), 0, "idempotent");
        assert_eq!(cut_curve(&dir.path().join("none.jsonl"), 5).unwrap(), 0);
    }

    #[test]
    fn resume_is_refused_for_another_experiment_and_without_replay_checkpoints() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = ExperimentConfig::default();
        assert!(matches!(
            prepare_resume(dir.path(), &cfg),
            Err(ResumeError::NoReplayCheckpoints)
        ));
        cfg.replay.checkpoint_dir = Some(dir.path().join("replay"));
        assert_eq!(
            prepare_resume(dir.path(), &cfg).unwrap(),
            None,
            "no folder yet"
        );
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(dir.path().join("config.toml"), cfg.to_toml()).unwrap();
        assert_eq!(
            prepare_resume(dir.path(), &cfg).unwrap(),
            None,
            "no checkpoint yet"
        );
        let mut other = cfg.clone();
        other.learner.total_updates += 1;
        let err = prepare_resume(dir.path(), &other).unwrap_err().to_string();
        assert!(err.contains("learner"), "{err}");
    }

    #[test]
    fn resumed_actors_get_new_seeds_and_fresh_ones_the_usual() {
        assert_eq!(actor_seed(7, 2, None), 9);
        let a = actor_seed(7, 0, Some(1000));
        assert_ne!(a, actor_seed(7, 1, Some(1000)));
        assert_ne!(a, actor_seed(7, 0, Some(2000)));
        assert_ne!(a, 7);
    }
}
