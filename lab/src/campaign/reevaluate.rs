//! Re-evaluating committed runs after the world changed (`hwr campaign reevaluate`): every
//! shipped policy of `results/<campaign>/` is evaluated again, with its own `config.toml` and the
//! episode count and test loop of its committed final evaluation, and its `summary.json` gets
//! the new rows, keeping the old ones under `reevaluated.previous` with a note saying why (e.g.
//! the commit that changed the world). The learning curve (`evaluations.jsonl`) stays as it was
//! measured, in the world the run trained in.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::CampaignError;
use super::results::{CONFIG, POLICY, Reevaluation, SUMMARY};
use system::offline;

/// One level of one run, before and after.
#[derive(Clone, Debug, Serialize)]
pub struct Change {
    pub run: String,
    pub level: env::Level,
    pub before: f64,
    pub after: f64,
}

/// The run folders of `campaign_dir` that ship a policy, in name order.
pub fn shipped_runs(campaign_dir: &Path) -> Result<Vec<PathBuf>, CampaignError> {
    let entries = std::fs::read_dir(campaign_dir).map_err(|source| CampaignError::Read {
        path: campaign_dir.to_path_buf(),
        source,
    })?;
    let mut runs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|d| {
            d.join(SUMMARY).is_file() && d.join(POLICY).is_file() && d.join(CONFIG).is_file()
        })
        .collect();
    runs.sort();
    Ok(runs)
}

/// Re-evaluates the run in `dir` and rewrites its `summary.json` (atomically) with the new rows
/// and `reevaluated = {note, previous}`. Nothing is written if any level fails. A run already
/// re-evaluated with this very note is left alone (`None`): evaluating it again for the same
/// reason would only replace the rows it was measured with before that reason.
pub fn reevaluate_run(dir: &Path, note: &str) -> Result<Option<Vec<Change>>, CampaignError> {
    let other = |m: String| CampaignError::Other(format!("{}: {m}", dir.display()));
    let path = dir.join(SUMMARY);
    let text = std::fs::read_to_string(&path).map_err(|source| CampaignError::Read {
        path: path.clone(),
        source,
    })?;
    let mut summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| other(format!("{SUMMARY}: {e}")))?;
    if summary["reevaluated"]["note"].as_str() == Some(note) {
        return Ok(None);
    }
    let mut evaluation: actor::Evaluation =
        serde_json::from_value(summary["evaluation"].clone())
            .map_err(|e| other(format!("{SUMMARY}: evaluation: {e}")))?;
    let run = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut levels = Vec::with_capacity(evaluation.levels.len());
    let mut changes = Vec::new();
    for old in &evaluation.levels {
        let req = offline::Request {
            source: offline::Source::Policy(dir.join(POLICY)),
            config: Some(dir.join(CONFIG)),
            level: old.level,
            episodes: Some(old.episodes),
            sigma: 0.0,
            workspaces: offline::Workspaces::Test,
            latents_of: None,
            stale_position: old.stale_position,
        };
        let new = offline::evaluate(&req)
            .map_err(|e| other(format!("{}: {}", old.level, system::error_chain(&e))))?
            .result;
        changes.push(Change {
            run: run.clone(),
            level: old.level,
            before: old.success,
            after: new.success,
        });
        levels.push(new);
    }
    let previous = std::mem::replace(&mut evaluation.levels, levels);
    summary["table"] = serde_json::Value::String(evaluation.table());
    summary["evaluation"] =
        serde_json::to_value(&evaluation).map_err(|e| other(format!("encoding: {e}")))?;
    summary["reevaluated"] = serde_json::to_value(Reevaluation {
        note: note.to_string(),
        previous,
    })
    .map_err(|e| other(format!("encoding: {e}")))?;
    system::files::write_json(&path, &summary).map_err(|e| other(e.to_string()))?;
    Ok(Some(changes))
}
