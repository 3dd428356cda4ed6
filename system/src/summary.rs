//! `summary.json`: one schema for a run, however it ran.
//!
//! ```text
//! {                                   RunSummary
//!   name, learner_step, weights_version,
//!   evaluation, table,                FinalEvaluation: what the evaluator wrote
//!   evaluator_elapsed_s,
//!   run_dir, wall_s, env_steps,       RunTotals: the whole run, from whoever drove it
//!   env_steps_per_s, updates_per_s,   (`hwr train` or `hwr cluster up`)
//!   learner, actors, replay,
//!   cluster: { … }                    ClusterSection: only `hwr cluster up`
//! }
//! ```
//!
//! The evaluator process (`hwr evaluate --learner …`) writes the [`FinalEvaluation`] alone: when
//! the roles run by hand on several machines, nobody else knows the whole run. `hwr cluster up`
//! reads it back and completes it; `hwr train` writes the whole [`RunSummary`] itself. Readers
//! that need only the final evaluation (the campaign) read the [`FinalEvaluation`] fields, which
//! every `summary.json` has.

use std::path::{Path, PathBuf};

use actor::{ActorSummary, Evaluation};
use learner::LearnerSummary;
use proto::replay::TableInfo;
use serde::{Deserialize, Serialize};

/// The summary file of a run folder.
pub const SUMMARY_FILE: &str = "summary.json";

/// The final evaluation, as the evaluator records it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FinalEvaluation {
    pub name: String,
    pub learner_step: u64,
    pub weights_version: u64,
    /// The final evaluation (eval.episodes per level).
    pub evaluation: Evaluation,
    /// The same, as the report's table.
    pub table: String,
    /// Seconds from the evaluator's start to the end of the final evaluation.
    pub evaluator_elapsed_s: f64,
}

impl FinalEvaluation {
    pub fn new(name: &str, evaluation: Evaluation, evaluator_elapsed_s: f64) -> Self {
        FinalEvaluation {
            name: name.to_string(),
            learner_step: evaluation.learner_step,
            weights_version: evaluation.weights_version,
            table: evaluation.table(),
            evaluation,
            evaluator_elapsed_s,
        }
    }

    /// The evaluator's `summary.json` in `run_dir`, if there is a readable one.
    pub fn read(run_dir: &Path) -> Option<Self> {
        crate::files::read_json(&run_dir.join(SUMMARY_FILE))
    }
}

/// The replay table's counters at the end of a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReplaySummary {
    pub table: String,
    pub size: u64,
    pub inserted_real: u64,
    pub inserted_hindsight: u64,
    pub sampled: u64,
    /// sampled / inserted_real: the learning-to-acting ratio the rate limiter held.
    pub samples_per_real_insert: f64,
    pub insert_blocked_s: f64,
    pub sample_blocked_s: f64,
}

impl ReplaySummary {
    pub fn from_info(t: &TableInfo) -> Self {
        ReplaySummary {
            table: t.name.clone(),
            size: t.size,
            inserted_real: t.inserted_real,
            inserted_hindsight: t.inserted_hindsight,
            sampled: t.sampled,
            samples_per_real_insert: t.sampled as f64 / (t.inserted_real.max(1)) as f64,
            insert_blocked_s: t.insert_blocked_seconds,
            sample_blocked_s: t.sample_blocked_seconds,
        }
    }
}

/// The whole run's counters, from whoever drove the whole run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunTotals {
    pub run_dir: PathBuf,
    pub wall_s: f64,
    /// Real env steps (transitions the replay server counted as real inserts).
    pub env_steps: u64,
    pub env_steps_per_s: f64,
    /// The learner's updates per second over its last process (None when its summary is
    /// missing, e.g. a learner killed at the very end).
    pub updates_per_s: Option<f64>,
    pub learner: Option<LearnerSummary>,
    pub actors: Vec<ActorSummary>,
    pub replay: Vec<ReplaySummary>,
}

impl RunTotals {
    /// Totals from the parts: `env_steps` are the replay tables' real inserts.
    pub fn new(
        run_dir: PathBuf,
        wall_s: f64,
        learner: Option<LearnerSummary>,
        actors: Vec<ActorSummary>,
        tables: &[TableInfo],
    ) -> Self {
        let env_steps: u64 = tables.iter().map(|t| t.inserted_real).sum();
        RunTotals {
            run_dir,
            wall_s,
            env_steps,
            env_steps_per_s: env_steps as f64 / wall_s.max(1e-9),
            updates_per_s: learner.as_ref().map(|l| l.updates_per_s),
            learner,
            actors,
            replay: tables.iter().map(ReplaySummary::from_info).collect(),
        }
    }
}

/// One role of a cluster run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RoleSummary {
    pub name: String,
    pub log: PathBuf,
    pub restarts: u32,
    pub last_pid: Option<u32>,
    /// How its last process exited ("exit status 0", "killed by SIGKILL", …).
    pub exit: Option<String>,
}

/// What only `hwr cluster up` knows: its processes.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClusterSection {
    /// Start of the first role to all roles healthy.
    pub startup_s: Option<f64>,
    pub actors: usize,
    /// How the supervisor's run ended ("completed", "failed: learner …").
    pub ending: String,
    pub roles: Vec<RoleSummary>,
}

/// `summary.json` of a whole run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    #[serde(flatten)]
    pub final_evaluation: FinalEvaluation,
    #[serde(flatten)]
    pub totals: RunTotals,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cluster: Option<ClusterSection>,
}

/// `cluster.json`: what a cluster run that did not complete knows about itself (flat: the
/// totals and the cluster section side by side).
#[derive(Clone, Debug, Serialize)]
pub struct UnfinishedRun {
    #[serde(flatten)]
    pub totals: RunTotals,
    #[serde(flatten)]
    pub cluster: ClusterSection,
}

/// The file `hwr cluster up` writes when a run ends without its summary.
pub const UNFINISHED_FILE: &str = "cluster.json";

#[cfg(test)]
mod tests {
    use super::*;

    fn evaluation() -> Evaluation {
        Evaluation {
            learner_step: 7,
            weights_version: 3,
            levels: vec![],
            is_final: true,
        }
    }

    fn totals() -> RunTotals {
        let table = TableInfo {
            name: "t".into(),
            size: 10,
            inserted_real: 40,
            inserted_hindsight: 5,
            sampled: 80,
            ..Default::default()
        };
        RunTotals::new("runs/x".into(), 2.0, None, vec![], &[table])
    }

    #[test]
    fn a_run_summary_is_flat_and_reads_back() {
        let s = RunSummary {
            final_evaluation: FinalEvaluation::new("x", evaluation(), 1.5),
            totals: totals(),
            cluster: None,
        };
        let v = serde_json::to_value(&s).unwrap();
        // The evaluator's fields and the totals sit side by side; no cluster section.
        assert_eq!(v["learner_step"], 7);
        assert_eq!(v["env_steps"], 40);
        assert_eq!(v["env_steps_per_s"], 20.0);
        assert_eq!(v["replay"][0]["samples_per_real_insert"], 2.0);
        assert!(v.get("cluster").is_none(), "{v}");
        let back: RunSummary = serde_json::from_value(v).unwrap();
        assert_eq!(back.final_evaluation.weights_version, 3);
        assert_eq!(back.totals.env_steps, 40);
        // A full summary is also a FinalEvaluation, which is all the campaign reads.
        let fe: FinalEvaluation =
            serde_json::from_value(serde_json::to_value(&s).unwrap()).unwrap();
        assert_eq!(fe.learner_step, 7);
    }

    #[test]
    fn the_evaluators_file_is_not_a_run_summary() {
        let v = serde_json::to_value(FinalEvaluation::new("x", evaluation(), 1.5)).unwrap();
        assert!(serde_json::from_value::<RunSummary>(v).is_err());
    }
}
