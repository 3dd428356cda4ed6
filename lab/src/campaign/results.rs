//! `results/<campaign>/<run>/`: what is committed of a finished run, small and checkable.
//!
//! ```text
//! summary.json        the run's summary.json (final evaluation, cluster section) plus a
//!                     `campaign` section: wall time over every attempt, attempts, seed, base config
//! evaluations.jsonl   the learning curve, as the evaluator wrote it
//! config.toml         the effective config the run used (the machine-local runs_dir and
//!                     replay.checkpoint_dir are replaced by portable ones, as its header says)
//! policy.safetensors  the final actor weights (`model::Policy` bytes, from the final learner
//!                     checkpoint): `hwr evaluate --policy` re-evaluates them
//! ```
//! Never checkpoints or logs.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Attempts, Campaign, CampaignError, PlannedRun};
use system::ExperimentConfig;
use system::files::io;

pub const SUMMARY: &str = system::summary::SUMMARY_FILE;
pub const CURVE: &str = "evaluations.jsonl";
pub const CONFIG: &str = "config.toml";
pub const POLICY: &str = "policy.safetensors";

/// The `campaign` section of a committed `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CampaignSection {
    pub campaign: String,
    pub run: String,
    /// The entry's name (shared by the seeds of one entry).
    pub group: String,
    pub base_config: PathBuf,
    pub seed: Option<u64>,
    /// Wall seconds over every attempt (start-up, training, evaluations).
    pub wall_s: f64,
    pub attempts: usize,
}

/// What `summary.json` says of a re-evaluation (`reevaluated`, written by
/// [`super::reevaluate`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reevaluation {
    /// Why, and in which world: e.g. "the world became the authors' (issue 30), commit 9895f46".
    pub note: String,
    /// The final evaluation's rows before this re-evaluation.
    pub previous: Vec<actor::LevelResult>,
}

/// What the report reads of a committed run.
#[derive(Clone, Debug)]
pub struct RunResult {
    pub name: String,
    pub dir: PathBuf,
    pub learner_step: u64,
    pub evaluation: actor::Evaluation,
    pub campaign: CampaignSection,
    pub config: ExperimentConfig,
    pub curve: Vec<actor::Evaluation>,
    /// Training episodes by outcome name (`goal`, `collision`, `wall`, `timeout`), summed over
    /// the run's actors; empty when the summary has no actor counters.
    pub train_outcomes: std::collections::BTreeMap<String, u64>,
    /// Real environment steps, summed over the run's actors; `None` when the summary has no
    /// actor counters.
    pub env_steps: Option<u64>,
    /// Set when the final evaluation was re-evaluated after the run (`hwr campaign
    /// reevaluate`): why, and the rows it replaced.
    pub reevaluated: Option<Reevaluation>,
}

/// The folder of a run's results.
pub fn run_results_dir(results: &Path, campaign: &str, run: &str) -> PathBuf {
    results.join(campaign).join(run)
}

/// Copies a finished run into `results/<campaign>/<run>/` (replacing what was there).
pub fn export(c: &Campaign, run: &PlannedRun, results: &Path) -> Result<PathBuf, CampaignError> {
    let src = run.dir();
    let out = run_results_dir(results, &c.name, &run.name);
    let summary_path = src.join(SUMMARY);
    let bytes = std::fs::read(&summary_path).map_err(io("read", &summary_path))?;
    let mut summary: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| CampaignError::Other(format!("{}: {e}", summary_path.display())))?;
    let step = summary["learner_step"].as_u64().ok_or_else(|| {
        CampaignError::Other(format!("{}: no learner_step", summary_path.display()))
    })?;
    // The final policy: the learner's final checkpoint is at the final evaluation's step.
    let (ckpt_step, ckpt) = system::rundir::learner_checkpoint(&src)
        .map_err(|e| CampaignError::Other(e.to_string()))?
        .ok_or_else(|| CampaignError::Other(format!("{}: no learner checkpoint", src.display())))?;
    if ckpt_step != step {
        return Err(CampaignError::Other(format!(
            "{}: the newest learner checkpoint is at step {ckpt_step}, the final evaluation at {step}",
            src.display()
        )));
    }
    let policy = system::rundir::checkpoint_policy(&ckpt)
        .map_err(|e| CampaignError::Other(e.to_string()))?;

    let attempts = Attempts::read(&c.attempts_path(&run.name));
    let section = CampaignSection {
        campaign: c.name.clone(),
        run: run.name.clone(),
        group: run.group.clone(),
        base_config: run.base_config.clone(),
        seed: run.seed,
        wall_s: attempts.wall_s(),
        attempts: attempts.attempts.len(),
    };
    summary["campaign"] =
        serde_json::to_value(&section).map_err(|e| CampaignError::Other(e.to_string()))?;

    let tmp = out.with_extension("tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io("remove", &tmp))?;
    }
    std::fs::create_dir_all(&tmp).map_err(io("create", &tmp))?;
    system::files::write_json(&tmp.join(SUMMARY), &summary)?;
    let curve = src.join(actor::evaluate::CURVE_FILE);
    std::fs::copy(&curve, tmp.join(CURVE)).map_err(io("copy", &curve))?;
    system::files::write_bytes(&tmp.join(CONFIG), portable_config(c, run).as_bytes())?;
    system::files::write_bytes(&tmp.join(POLICY), &policy)?;
    if out.exists() {
        std::fs::remove_dir_all(&out).map_err(io("remove", &out))?;
    }
    std::fs::rename(&tmp, &out).map_err(io("rename", &tmp))?;
    Ok(out)
}

/// The run's config with its machine-local folders made portable (what `config.toml` holds).
fn portable(run: &PlannedRun) -> ExperimentConfig {
    let mut cfg = run.config.clone();
    cfg.runs_dir = PathBuf::from("runs");
    cfg.replay.checkpoint_dir = Some(PathBuf::from(format!("runs/{}/replay", cfg.name)));
    cfg
}

/// The run's config with its machine-local folders made portable, and a header saying so.
pub fn portable_config(c: &Campaign, run: &PlannedRun) -> String {
    let local_runs = run.config.runs_dir.display().to_string();
    let cfg = portable(run);
    format!(
        "# The effective config of run {run} of campaign {camp} ({file}), as `hwr campaign run` ran\n\
         # it: {base} with the campaign's settings applied. Only two values differ from the run:\n\
         # runs_dir was {local_runs} and replay.checkpoint_dir <runs_dir>/{run}/replay.\n{toml}",
        run = run.name,
        camp = c.name,
        file = c.file.display(),
        base = run.base_config.display(),
        toml = cfg.to_toml()
    )
}

/// `run`'s committed results, if `results/<campaign>/<run>/` holds the run finished (a final
/// evaluation at its last update) with the config the campaign gives it now. A run done this way
/// needs no run folder: that folder may be gone (a new machine, a cleared cache) while its
/// results are in the checkout.
pub fn committed(c: &Campaign, run: &PlannedRun, results: &Path) -> Option<RunResult> {
    let r = read(&run_results_dir(results, &c.name, &run.name)).ok()?;
    (r.evaluation.is_final
        && r.learner_step >= run.config.learner.total_updates
        && r.config.to_toml() == portable(run).to_toml())
    .then_some(r)
}

/// Reads one committed run.
pub fn read(dir: &Path) -> Result<RunResult, CampaignError> {
    let bad = |what: &str, e: &dyn std::fmt::Display| {
        CampaignError::Other(format!("{}: {what}: {e}", dir.display()))
    };
    #[derive(Deserialize, Default)]
    struct Stats {
        #[serde(default)]
        outcomes: std::collections::BTreeMap<String, u64>,
        #[serde(default)]
        env_steps: u64,
    }
    #[derive(Deserialize)]
    struct Actor {
        #[serde(default)]
        stats: Stats,
    }
    /// Before `hwr::summary` (2026-12-17), `hwr cluster up` kept the actors' summaries in
    /// `cluster.actor_summaries`; the results committed then still do.
    #[derive(Deserialize, Default)]
    struct LegacyCluster {
        #[serde(default)]
        actor_summaries: Vec<Actor>,
    }
    #[derive(Deserialize)]
    struct Summary {
        learner_step: u64,
        evaluation: actor::Evaluation,
        campaign: CampaignSection,
        #[serde(default)]
        actors: Vec<Actor>,
        #[serde(default)]
        cluster: LegacyCluster,
        #[serde(default)]
        reevaluated: Option<Reevaluation>,
    }
    let p = dir.join(SUMMARY);
    let s: Summary = serde_json::from_slice(&std::fs::read(&p).map_err(io("read", &p))?)
        .map_err(|e| bad(SUMMARY, &e))?;
    let config = ExperimentConfig::from_file(&dir.join(CONFIG)).map_err(|e| bad(CONFIG, &e))?;
    let p = dir.join(CURVE);
    let text = std::fs::read_to_string(&p).map_err(io("read", &p))?;
    let curve = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| bad(&format!("{CURVE} line {}", i + 1), &e))
        })
        .collect::<Result<Vec<actor::Evaluation>, _>>()?;
    let mut train_outcomes = std::collections::BTreeMap::new();
    let mut env_steps = None;
    for a in s.actors.iter().chain(&s.cluster.actor_summaries) {
        for (k, v) in &a.stats.outcomes {
            *train_outcomes.entry(k.clone()).or_default() += v;
        }
        *env_steps.get_or_insert(0) += a.stats.env_steps;
    }
    Ok(RunResult {
        train_outcomes,
        env_steps,
        name: s.campaign.run.clone(),
        dir: dir.to_path_buf(),
        learner_step: s.learner_step,
        evaluation: s.evaluation,
        campaign: s.campaign,
        config,
        curve,
        reevaluated: s.reevaluated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The report campaign's committed `medium-ct` counts as done without a run folder; a run
    /// with no results, or whose config the campaign has since changed, does not.
    #[test]
    fn committed_results_of_the_same_config_count_as_done() {
        let root = crate::in_checkout();
        let runs = tempfile::tempdir().unwrap();
        let file = root.join("campaigns/report.toml");
        let c = Campaign::load(&file, runs.path()).expect("the report campaign loads");
        // A results tree holding only medium-ct's committed files, so that what this test
        // asserts does not change as the campaign commits more runs.
        let tree = tempfile::tempdir().unwrap();
        let results = tree.path().to_path_buf();
        let shipped = run_results_dir(&root.join("results"), &c.name, "medium-ct");
        let copy = run_results_dir(&results, &c.name, "medium-ct");
        std::fs::create_dir_all(&copy).unwrap();
        for f in std::fs::read_dir(&shipped).unwrap() {
            let f = f.unwrap();
            std::fs::copy(f.path(), copy.join(f.file_name())).unwrap();
        }
        let ct = c.run("medium-ct").expect("medium-ct is a run");
        let done = committed(&c, ct, &results).expect("medium-ct is committed");
        assert_eq!(done.learner_step, ct.config.learner.total_updates);
        // The status reads it as done, with the committed wall time, and no run folder.
        let s = crate::campaign::status::status(&c, &results);
        let row = s.runs.iter().find(|r| r.name == "medium-ct").unwrap();
        assert_eq!(row.state, crate::campaign::status::RunState::Done);
        assert!(row.committed_only && row.wall_s == done.campaign.wall_s && row.wall_s > 0.0);
        assert!(s.table().contains("results committed; no run folder"));
        let rp = c.run("medium-rp").expect("medium-rp is a run");
        assert!(
            committed(&c, rp, &results).is_none(),
            "no results committed"
        );
        assert_eq!(
            s.runs.iter().find(|r| r.name == "medium-rp").unwrap().state,
            crate::campaign::status::RunState::NotStarted
        );

        let text = std::fs::read_to_string(&file).unwrap();
        let changed = text.replace("checkpoint_every = 20000", "checkpoint_every = 25000");
        assert_ne!(changed, text);
        let c2 = Campaign::from_toml(&changed, &file, runs.path()).unwrap();
        let ct2 = c2.run("medium-ct").unwrap();
        assert!(
            committed(&c2, ct2, &results).is_none(),
            "another config is not done"
        );
        assert!(committed(&c, ct, &runs.path().join("none")).is_none());
    }

    /// A committed result from before `hwr::summary` keeps the actors in
    /// `cluster.actor_summaries`; today's keep them in `actors`. Both give the same outcomes.
    #[test]
    fn reads_training_outcomes_from_either_summary_layout() {
        let legacy = crate::in_checkout().join("results/quick/bend-block-seed0");
        let old = read(&legacy).expect("a committed result reads");
        assert!(
            !old.train_outcomes.is_empty(),
            "the legacy layout has outcomes"
        );

        let dir = tempfile::tempdir().unwrap();
        for f in [CONFIG, CURVE] {
            std::fs::copy(legacy.join(f), dir.path().join(f)).unwrap();
        }
        let mut s: serde_json::Value =
            serde_json::from_slice(&std::fs::read(legacy.join(SUMMARY)).unwrap()).unwrap();
        let actors = s["cluster"]["actor_summaries"].take();
        assert!(actors.as_array().is_some_and(|a| !a.is_empty()));
        s["actors"] = actors;
        s.as_object_mut().unwrap().remove("cluster");
        system::files::write_json(&dir.path().join(SUMMARY), &s).unwrap();
        let new = read(dir.path()).expect("today's layout reads");
        assert_eq!(new.train_outcomes, old.train_outcomes);
        assert_eq!(new.learner_step, old.learner_step);
    }
}
