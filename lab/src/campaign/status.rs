//! The state of every run of a campaign, read from its run folders: done (a final evaluation in
//! `summary.json`, or its results committed under `results/` with the same config, when the run
//! folder is gone: [`committed`](super::results::committed)), running (a live process holds its run lock), stopped (a run folder, not
//! done, not running), not started. With progress, measured rate and an ETA.
//!
//! Rates: a run with learner metrics uses the mean `updates_per_s` of its last few metric lines
//! (the learner's own rate); a run without takes the wall-clock rate (learner steps per wall
//! second, start-up and evaluations included) of the campaign's finished runs with the same
//! network shape, else of all finished runs, else none (ETA unknown).

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{Attempts, Campaign, PlannedRun, run_holder};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    Done,
    Running,
    Stopped,
    NotStarted,
}

impl RunState {
    pub fn name(self) -> &'static str {
        match self {
            RunState::Done => "done",
            RunState::Running => "running",
            RunState::Stopped => "stopped",
            RunState::NotStarted => "not started",
        }
    }
}

/// One run's status.
#[derive(Clone, Debug, Serialize)]
pub struct RunStatus {
    pub name: String,
    pub state: RunState,
    pub dir: PathBuf,
    pub learner_step: u64,
    pub total_updates: u64,
    /// Updates per second: the learner's own (metrics) or an estimate from similar finished runs.
    pub updates_per_s: Option<f64>,
    /// Where the rate came from: "this run", "finished runs like it", "finished runs".
    pub rate_source: Option<String>,
    /// Seconds until this run is done; 0 when done.
    pub eta_s: Option<f64>,
    /// Wall seconds over every attempt so far.
    pub wall_s: f64,
    pub attempts: usize,
    /// How the last attempt ended, if it did.
    pub last_ending: Option<String>,
    /// The newest complete learner checkpoint's step (where a resume starts).
    pub checkpoint_step: Option<u64>,
    /// The process running it, if one is.
    pub runner_pid: Option<u32>,
    /// Done by its committed results only: its run folder holds no finished run.
    pub committed_only: bool,
}

/// The whole campaign's status.
#[derive(Clone, Debug, Serialize)]
pub struct CampaignStatus {
    pub campaign: String,
    pub dir: PathBuf,
    /// The processes running its runs (one per run at most; several share a campaign).
    pub runner_pids: Vec<u32>,
    pub runs: Vec<RunStatus>,
    pub done: usize,
    /// Seconds until every run is done with as many runner processes as run now (at least one):
    /// [`campaign_eta`]; none if any run's ETA is unknown.
    pub eta_s: Option<f64>,
}

/// The campaign's ETA from its runs' ETAs, with `runners` processes sharing the runs out: the
/// remaining work spread over them, but never less than its longest run. A run's rate is
/// measured while the others run beside it, so it already counts their share of the cores.
pub fn campaign_eta(run_etas: &[Option<f64>], runners: usize) -> Option<f64> {
    let total = run_etas.iter().copied().sum::<Option<f64>>()?;
    let longest = run_etas.iter().flatten().copied().fold(0.0, f64::max);
    Some((total / runners.max(1) as f64).max(longest))
}

/// The final evaluation's learner step if `dir` holds a finished run (`summary.json` with a
/// final evaluation).
pub fn finished_step(dir: &Path) -> Option<u64> {
    system::summary::FinalEvaluation::read(dir)
        .filter(|f| f.evaluation.is_final)
        .map(|f| f.learner_step)
}

/// The learner's step and recent rate from its `metrics.jsonl` (update lines).
fn learner_progress(dir: &Path) -> (Option<u64>, Option<f64>) {
    let Ok(text) = std::fs::read_to_string(dir.join("learner").join("metrics.jsonl")) else {
        return (None, None);
    };
    let updates: Vec<(u64, f64)> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "update")
        .filter_map(|v| Some((v["step"].as_u64()?, v["updates_per_s"].as_f64()?)))
        .collect();
    let step = updates.iter().map(|u| u.0).max();
    let tail = &updates[updates.len().saturating_sub(5)..];
    let rate = (!tail.is_empty())
        .then(|| tail.iter().map(|u| u.1).sum::<f64>() / tail.len() as f64)
        .filter(|r| r.is_finite() && *r > 0.0);
    (step, rate)
}

/// Reads the status of every run; `results` is where finished runs are committed.
pub fn status(c: &Campaign, results: &Path) -> CampaignStatus {
    let mut runs: Vec<RunStatus> = c.runs.iter().map(|r| one(c, r, results)).collect();
    // Wall-clock rates of finished runs, for runs that have none of their own.
    let finished: Vec<(&PlannedRun, f64)> = c
        .runs
        .iter()
        .zip(&runs)
        .filter(|(_, s)| s.state == RunState::Done && s.wall_s > 0.0)
        .map(|(r, s)| (r, s.learner_step as f64 / s.wall_s))
        .collect();
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    for (r, s) in c.runs.iter().zip(runs.iter_mut()) {
        if s.state == RunState::Done {
            s.eta_s = Some(0.0);
            continue;
        }
        if s.updates_per_s.is_none() {
            let like = mean(
                finished
                    .iter()
                    .filter(|(f, _)| f.config.ddpg.hidden == r.config.ddpg.hidden)
                    .map(|f| f.1)
                    .collect(),
            );
            let (rate, src) = match like {
                Some(v) => (Some(v), "finished runs like it"),
                None => (
                    mean(finished.iter().map(|f| f.1).collect()),
                    "finished runs",
                ),
            };
            s.updates_per_s = rate;
            s.rate_source = rate.map(|_| src.to_string());
        }
        let start = match s.state {
            // A stopped run resumes at its checkpoint, not where it was stopped.
            RunState::Stopped => s.checkpoint_step.unwrap_or(0),
            _ => s.learner_step,
        };
        s.eta_s = s
            .updates_per_s
            .map(|v| s.total_updates.saturating_sub(start) as f64 / v);
    }
    let runner_pids = {
        let mut p: Vec<u32> = runs.iter().filter_map(|r| r.runner_pid).collect();
        p.sort_unstable();
        p.dedup();
        p
    };
    let etas: Vec<Option<f64>> = runs.iter().map(|r| r.eta_s).collect();
    let eta_s = campaign_eta(&etas, runner_pids.len());
    CampaignStatus {
        campaign: c.name.clone(),
        dir: c.dir.clone(),
        runner_pids,
        done: runs.iter().filter(|r| r.state == RunState::Done).count(),
        runs: std::mem::take(&mut runs),
        eta_s,
    }
}

fn one(c: &Campaign, r: &PlannedRun, results: &Path) -> RunStatus {
    let dir = r.dir();
    let runner_pid = run_holder(c, &r.name);
    let attempts = Attempts::read(&c.attempts_path(&r.name));
    let (step, rate) = learner_progress(&dir);
    let in_folder = finished_step(&dir);
    let committed = in_folder
        .is_none()
        .then(|| super::results::committed(c, r, results))
        .flatten();
    let done = in_folder.or(committed.as_ref().map(|c| c.learner_step));
    let state = if done.is_some() {
        RunState::Done
    } else if runner_pid.is_some() {
        RunState::Running
    } else if dir.join("config.toml").is_file() {
        RunState::Stopped
    } else {
        RunState::NotStarted
    };
    let checkpoint_step = system::rundir::learner_checkpoint(&dir)
        .ok()
        .flatten()
        .map(|c| c.0);
    RunStatus {
        name: r.name.clone(),
        state,
        learner_step: done.or(step).unwrap_or(0),
        total_updates: r.config.learner.total_updates,
        rate_source: rate.map(|_| "this run".to_string()),
        updates_per_s: rate,
        eta_s: None,
        // A committed-only run's wall time and attempts are in its committed summary.
        wall_s: committed
            .as_ref()
            .map_or_else(|| attempts.wall_s(), |c| c.campaign.wall_s),
        attempts: committed
            .as_ref()
            .map_or(attempts.attempts.len(), |c| c.campaign.attempts),
        last_ending: attempts.attempts.last().and_then(|a| a.ending.clone()),
        checkpoint_step,
        runner_pid,
        committed_only: committed.is_some(),
        dir,
    }
}

/// Seconds as "1h 02m", "3m 20s", "12s".
pub fn human_duration(s: f64) -> String {
    if !s.is_finite() || s < 0.0 {
        return "?".into();
    }
    let s = s.round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m {:02}s", s / 60, s % 60),
        _ => format!("{}h {:02}m", s / 3600, (s % 3600) / 60),
    }
}

impl CampaignStatus {
    /// The status as a table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "campaign {} ({}): {}/{} done{}\n",
            self.campaign,
            self.dir.display(),
            self.done,
            self.runs.len(),
            match self.runner_pids.as_slice() {
                [] => String::new(),
                [p] => format!(", being run by process {p}"),
                ps => format!(
                    ", being run by processes {}",
                    ps.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
                ),
            }
        );
        s += &format!(
            "{:<28} {:<12} {:>19} {:>10} {:>10} {:>10}  {}\n",
            "run", "state", "updates", "updates/s", "wall", "ETA", "note"
        );
        for r in &self.runs {
            let note = match (&r.state, &r.last_ending, r.checkpoint_step) {
                (RunState::Stopped, e, Some(c)) => format!(
                    "resumes at step {c}{}",
                    e.as_deref()
                        .map(|e| format!("; last attempt {e}"))
                        .unwrap_or_default()
                ),
                (RunState::Stopped, e, None) => format!(
                    "no checkpoint yet: restarts{}",
                    e.as_deref()
                        .map(|e| format!("; last attempt {e}"))
                        .unwrap_or_default()
                ),
                _ => [
                    r.committed_only
                        .then(|| "results committed; no run folder".to_string()),
                    r.runner_pid.map(|p| format!("process {p}")),
                    r.rate_source
                        .as_deref()
                        .filter(|s| *s != "this run")
                        .map(|s| format!("rate from {s}")),
                ]
                .into_iter()
                .flatten()
                .collect::<Vec<_>>()
                .join("; "),
            };
            s += &format!(
                "{:<28} {:<12} {:>19} {:>10} {:>10} {:>10}  {}\n",
                r.name,
                r.state.name(),
                format!("{}/{}", r.learner_step, r.total_updates),
                r.updates_per_s.map_or("–".into(), |v| format!("{v:.1}")),
                if r.wall_s > 0.0 {
                    human_duration(r.wall_s)
                } else {
                    "–".into()
                },
                r.eta_s.map_or("?".into(), human_duration),
                note
            );
        }
        let runners = self.runner_pids.len().max(1);
        s += &format!(
            "campaign ETA: {}\n",
            self.eta_s
                .map_or("unknown (no measured rate yet)".into(), |e| format!(
                    "{} with {runners} runner process{}",
                    human_duration(e),
                    if runners == 1 { "" } else { "es" }
                ))
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_campaign_eta_shares_the_work_among_its_runners() {
        let etas = [Some(100.0), Some(300.0), Some(0.0), Some(200.0)];
        assert_eq!(
            campaign_eta(&etas, 0),
            Some(600.0),
            "no runner now: one would do all"
        );
        assert_eq!(campaign_eta(&etas, 1), Some(600.0));
        assert_eq!(campaign_eta(&etas, 2), Some(300.0));
        assert_eq!(
            campaign_eta(&etas, 4),
            Some(300.0),
            "never less than the longest run"
        );
        assert_eq!(campaign_eta(&[Some(1.0), None], 2), None);
        assert_eq!(campaign_eta(&[], 2), Some(0.0));
    }

    #[test]
    fn durations_read_well() {
        assert_eq!(human_duration(12.2), "12s");
        assert_eq!(human_duration(200.0), "3m 20s");
        assert_eq!(human_duration(3720.0), "1h 02m");
        assert_eq!(human_duration(f64::NAN), "?");
    }
}
