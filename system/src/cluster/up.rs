//! One experiment as a local cluster, start to end: what `hwr cluster up` runs, what `hwr campaign
//! run` runs for each of its runs and what `hwr bench system` watches. Prepare the run folder
//! (fresh, or resumed), build the role specs with [`Plan`](super::Plan), run them under
//! `deploy::Supervisor` beside [`watch`](super::watch), then write `summary.json` (or
//! `cluster.json` for a run that ended without its final evaluation).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use deploy::{Ending, Supervisor, SupervisorConfig};

use super::{Observed, Plan, Ports, RoleKind, Seen, Watch};
use crate::ExperimentConfig;
use crate::files::write_json;
use crate::summary::{FinalEvaluation, RunSummary, SUMMARY_FILE, UNFINISHED_FILE, UnfinishedRun};

/// What one cluster run is given: the experiment file and what overrides it.
#[derive(Debug, Clone)]
pub struct UpOptions {
    /// The experiment's TOML file.
    pub config: PathBuf,
    /// Actor processes instead of the config's `actors`.
    pub actors: Option<usize>,
    /// Folder of run folders instead of the config's `runs_dir`.
    pub runs_dir: Option<PathBuf>,
    /// The run's name instead of the config's.
    pub name: Option<String>,
    /// How long a role has after SIGTERM before SIGKILL.
    pub grace: Duration,
    /// How long a role may take to report healthy at start-up.
    pub health_timeout: Duration,
    /// Restarts each role gets over the run before its next crash fails the run.
    pub max_restarts: u32,
    /// Restarts for one kind of role, overriding `max_restarts`; the last entry for a kind wins.
    pub role_restarts: Vec<(RoleKind, u32)>,
    /// Continue a stopped run in its folder (afresh without a learner checkpoint yet).
    pub resume: bool,
    /// Draw the progress bar (only ever on a terminal).
    pub progress_bar: bool,
}

impl UpOptions {
    /// A run of `config` with `hwr cluster up`'s defaults.
    pub fn new(config: PathBuf) -> Self {
        UpOptions {
            config,
            actors: None,
            runs_dir: None,
            name: None,
            grace: Duration::from_secs(10),
            health_timeout: Duration::from_secs(120),
            max_restarts: 5,
            role_restarts: Vec::new(),
            resume: false,
            progress_bar: true,
        }
    }

    /// How many restarts a role of this kind gets.
    pub fn restarts_for(&self, kind: RoleKind) -> u32 {
        self.role_restarts
            .iter()
            .rev()
            .find(|(k, _)| *k == kind)
            .map_or(self.max_restarts, |(_, n)| *n)
    }
}

/// How a cluster run that did not fail ended.
#[derive(Debug, Clone)]
pub enum Ended {
    /// The final evaluation is in `summary.json` (at `path`); `summary` is what was written there.
    Completed {
        summary: Box<RunSummary>,
        path: PathBuf,
    },
    /// Stopped by Ctrl-C/SIGTERM (or by its [`Observer`]); every role has exited. `code` is the
    /// exit status to use.
    Stopped { code: i32 },
}

/// A cluster run watched and stopped by its caller (`hwr bench system`): `seen` is kept current
/// (learner status, replay tables, role pids, about once a second) and the run stops, with every
/// role, when `stop` turns true; [`up`] then returns `Stopped { code: 0 }` without a summary.
pub struct Observer {
    pub stop: tokio::sync::watch::Receiver<bool>,
    pub seen: Arc<Mutex<Seen>>,
}

fn random_token() -> String {
    use rand::Rng;
    rand::rng()
        .sample_iter(rand::distr::Alphanumeric)
        .take(40)
        .map(char::from)
        .collect()
}

/// Runs one experiment as a local cluster until its final evaluation, a stop, or a failed role
/// (an error naming the role and its log).
pub fn up(opts: UpOptions, observer: Option<Observer>) -> anyhow::Result<Ended> {
    let mut cfg = ExperimentConfig::from_file(&opts.config)?;
    if let Some(n) = opts.actors {
        cfg.actors = n;
    }
    if let Some(d) = &opts.runs_dir {
        cfg.runs_dir = d.clone();
    }
    if let Some(n) = &opts.name {
        cfg.name = n.clone();
    }
    let run_dir = cfg.run_dir();
    // The replay server keeps its checkpoints and write-ahead log in the run folder unless the
    // config says where: a restarted replay server (or a resumed run) continues from them.
    if cfg.replay.checkpoint_dir.is_none() {
        cfg.replay.checkpoint_dir = Some(run_dir.join("replay"));
    }
    cfg.validate()
        .map_err(|m| anyhow::anyhow!("{}: {m}", opts.config.display()))?;
    if !cfg.cae.weights.is_file() {
        bail!(
            "{}: the CAE weights {} ([cae] weights) do not exist; make them with `hwr cae train --out {}`",
            opts.config.display(),
            cfg.cae.weights.display(),
            cfg.cae.weights.display()
        );
    }
    let hwr = std::env::current_exe().context("finding the hwr executable")?;
    let resumed = if opts.resume {
        crate::rundir::prepare_resume(&run_dir, &cfg)
            .with_context(|| format!("--resume {}", run_dir.display()))?
    } else {
        None
    };
    match &resumed {
        Some(r) => eprintln!(
            "resuming {} at learner step {} ({}; {} later curve points dropped)",
            run_dir.display(),
            r.learner_step,
            r.learner_checkpoint.display(),
            r.curve_points_dropped
        ),
        None => {
            let moved = super::fresh_run_dir(&run_dir)
                .with_context(|| format!("preparing the run folder {}", run_dir.display()))?;
            if let Some(prev) = moved {
                eprintln!("moved the previous run folder to {}", prev.display());
            }
        }
    }
    let cfg_path = run_dir.join("config.toml");
    crate::files::write_bytes(&cfg_path, cfg.to_toml().as_bytes())?;
    let token = random_token();

    let started = Instant::now();
    let rt = crate::runtime()?;
    let (outcome, seen) = rt.block_on(async {
        let ports = Ports::free(cfg.actors).context("finding free loopback ports")?;
        if cfg.learner.checkpoint_every == 0 {
            eprintln!(
                "[learner] checkpoint_every = 0: a learner crash ends the run (set it to let the \
                 cluster restart the learner from its newest checkpoint)"
            );
        }
        let stages = Plan {
            hwr: &hwr,
            cfg: &cfg,
            cfg_path: &cfg_path,
            run_dir: &run_dir,
            token: &token,
            ports: &ports,
            restarts: &|kind| opts.restarts_for(kind),
            resumed_at: resumed.as_ref().map(|r| r.learner_step),
        }
        .stages();
        let (replay, learner) = (ports.replay, ports.learner);
        let log_dir = run_dir.join("logs");
        std::fs::create_dir_all(run_dir.join("actors"))
            .with_context(|| format!("creating {}", run_dir.join("actors").display()))?;
        let n_roles: usize = stages.iter().map(Vec::len).sum();

        let supervisor = Supervisor::new(
            SupervisorConfig::new(&log_dir)
                .grace(opts.grace)
                .health_timeout(opts.health_timeout),
        )?;
        let snapshots = supervisor.subscribe();
        let (seen, mut stop) = match observer {
            Some(o) => (o.seen, Some(o.stop)),
            None => (Arc::new(Mutex::new(Seen::default())), None),
        };
        let progress = tokio::spawn(super::watch(
            Watch {
                bar: std::io::stdout().is_terminal() && opts.progress_bar,
                replay_url: ports.replay_url(),
                learner_url: ports.learner_url(),
                token: token.clone(),
                target: cfg.learner.total_updates,
                roles: n_roles,
            },
            snapshots,
            seen.clone(),
        ));
        eprintln!(
            "cluster {}: replay-server {replay}, learner {learner}, {} actors, evaluator; logs in {}",
            cfg.name,
            cfg.actors,
            log_dir.display()
        );
        eprintln!("{}", tensorboard::watch_hint(&run_dir));
        let signal = deploy::termination_signal().context("installing signal handlers")?;
        let observed_stop = stop.is_some();
        let shutdown = async move {
            match &mut stop {
                Some(stop) => tokio::select! {
                    _ = signal => {}
                    _ = stop.wait_for(|s| *s) => {}
                },
                None => {
                    signal.await;
                }
            }
        };
        let outcome = supervisor.launch(stages, shutdown).await;
        if observed_stop && matches!(outcome.ending, Ending::ShutdownRequested) {
            return anyhow::Ok((outcome, None));
        }
        progress.abort();
        let _ = progress.await;
        anyhow::Ok((outcome, Some(seen)))
    })?;
    let Some(seen) = seen else {
        // Stopped by the observer: every role has exited; no summary.
        return Ok(Ended::Stopped { code: 0 });
    };
    let wall_s = started.elapsed().as_secs_f64();
    let seen = seen.lock().unwrap_or_else(|e| e.into_inner());

    // Summary: the evaluator's FinalEvaluation (if it got that far) plus what the cluster knows.
    let summary_path = run_dir.join(SUMMARY_FILE);
    let final_evaluation = FinalEvaluation::read(&run_dir);
    let observed = Observed {
        wall_s,
        startup_s: seen.all_healthy_at.map(|t| (t - started).as_secs_f64()),
        tables: &seen.tables,
        updates_per_s: seen.status.as_ref().map(|s| s.updates_per_s),
    };
    let (totals, cluster) = super::accounts(&run_dir, cfg.actors, &observed, &outcome);
    eprint!("{outcome}");
    if !outcome.success() {
        // Keep whatever the roles wrote; record how the run ended beside it.
        write_json(
            &run_dir.join(UNFINISHED_FILE),
            &UnfinishedRun { totals, cluster },
        )?;
        let code = outcome.exit_code();
        if matches!(outcome.ending, Ending::ShutdownRequested) {
            eprintln!(
                "stopped on request; every role has exited. Logs: {}",
                run_dir.join("logs").display()
            );
            return Ok(Ended::Stopped { code });
        }
        // The ending names the failed role and its log ("failed: learner … ; see …/learner.log").
        bail!("the run {}", outcome.ending);
    }
    let Some(final_evaluation) = final_evaluation else {
        write_json(
            &run_dir.join(UNFINISHED_FILE),
            &UnfinishedRun { totals, cluster },
        )?;
        bail!(
            "the evaluator finished but {} is missing or unreadable; see {}",
            summary_path.display(),
            run_dir.join("logs").join("evaluator.log").display()
        );
    };
    let summary = RunSummary {
        final_evaluation,
        totals,
        cluster: Some(cluster),
    };
    write_json(&summary_path, &summary)?;
    Ok(Ended::Completed {
        summary: Box::new(summary),
        path: summary_path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_kind_gets_its_own_restart_count_the_last_one_given_and_others_the_default() {
        let opts = UpOptions {
            max_restarts: 5,
            role_restarts: vec![
                (RoleKind::Learner, 3),
                (RoleKind::Actor, 0),
                (RoleKind::Learner, 1),
            ],
            ..UpOptions::new("x.toml".into())
        };
        assert_eq!(opts.restarts_for(RoleKind::Learner), 1);
        assert_eq!(opts.restarts_for(RoleKind::Actor), 0);
        assert_eq!(opts.restarts_for(RoleKind::ReplayServer), 5);
        assert_eq!(opts.restarts_for(RoleKind::Evaluator), 5);
    }

    #[test]
    fn a_missing_config_is_an_error_naming_it_and_nothing_is_written() {
        let dir = std::env::temp_dir().join(format!("hwr-up-missing-{}", std::process::id()));
        let opts = UpOptions {
            runs_dir: Some(dir.clone()),
            ..UpOptions::new(dir.join("no-such.toml"))
        };
        let err = format!("{:#}", up(opts, None).unwrap_err());
        assert!(err.contains("no-such.toml"), "{err}");
        assert!(!dir.exists(), "nothing is created for a refused run");
    }
}
