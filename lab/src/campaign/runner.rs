//! `hwr campaign run`'s loop: the chosen runs one after another as local clusters
//! ([`system::cluster::up`]). A run that is done is skipped (exported to `results/` first if it
//! was not yet), a stopped one is resumed, others start; each attempt's wall time is kept in the
//! run's attempts file, with a heartbeat, so status and ETAs survive a crash of this process.

use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};

use super::heartbeat::Heartbeat;
use super::{Attempt, Attempts, Campaign, PlannedRun};
use system::cluster::{self, UpOptions};

/// What `hwr campaign run` is given besides the campaign.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Where `results/<campaign>/<run>/` is written.
    pub results: PathBuf,
    /// Only these runs, in this order (empty: every run, in the file's order).
    pub only: Vec<String>,
    /// Actor processes per run instead of each config's `actors`.
    pub actors: Option<usize>,
    /// How long a role has after SIGTERM before SIGKILL.
    pub grace: Duration,
    /// How long a role may take to report healthy at start-up.
    pub health_timeout: Duration,
}

/// How the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// Every chosen run is done, or being run by another process.
    Completed,
    /// Stopped by Ctrl-C/SIGTERM; the current run's roles have exited. `code` is the exit status.
    Stopped { code: i32 },
}

/// The campaign's stop, triggered by SIGTERM/Ctrl-C ([`transport::Shutdown::on_signals`]). Its
/// listener runs on a one-thread runtime kept for the whole campaign, so a signal between two
/// runs is not lost (each cluster also listens for the same signals while it runs, and stops its
/// roles).
struct CampaignStop {
    shutdown: transport::Shutdown,
    _listener: tokio::runtime::Runtime,
}

impl CampaignStop {
    fn on_signals() -> anyhow::Result<Self> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .context("starting the signal listener")?;
        let shutdown = rt
            .block_on(async { transport::Shutdown::on_signals() })
            .context("installing signal handlers")?;
        Ok(Self {
            shutdown,
            _listener: rt,
        })
    }
}

fn now_unix() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// The chosen runs, in their order; refuses a campaign whose runs cannot start here (a missing
/// CAE: not run from the checkout's root), before anything is written.
fn startable<'a>(c: &'a Campaign, only: &[String]) -> anyhow::Result<Vec<&'a PlannedRun>> {
    let chosen = c.chosen(only)?;
    for r in &c.runs {
        if !r.config.cae.weights.is_file() {
            bail!(
                "run {}: the CAE weights {} ([cae] weights) do not exist; run from the checkout's root",
                r.name,
                r.config.cae.weights.display()
            );
        }
    }
    Ok(chosen)
}

/// Runs the chosen runs of `c` one after another until every one is done (or held by another
/// process) or a stop. A failed run is an error naming it.
pub fn run(c: &Campaign, opts: &RunOptions) -> anyhow::Result<Ended> {
    let chosen = startable(c, &opts.only)?;
    std::fs::create_dir_all(&c.dir).with_context(|| format!("creating {}", c.dir.display()))?;
    let stop = CampaignStop::on_signals()?;
    let configs = c.dir.join(".configs");
    std::fs::create_dir_all(&configs).with_context(|| format!("creating {}", configs.display()))?;
    for run in chosen {
        if stop.shutdown.is_triggered() {
            return Ok(Ended::Stopped { code: 130 });
        }
        let dir = run.dir();
        let results_dir = super::results::run_results_dir(&opts.results, &c.name, &run.name);
        // Locked first, so that whether it is done is read once, by its only runner.
        let Some(_lock) = super::lock_run(c, &run.name)? else {
            let by = super::run_holder(c, &run.name)
                .map(|p| format!(" by process {p}"))
                .unwrap_or_default();
            eprintln!("run {}: being run{by}; skipped", run.name);
            continue;
        };
        if super::status::finished_step(&dir).is_some() {
            if !results_dir.join(super::results::SUMMARY).is_file() {
                let out = super::results::export(c, run, &opts.results)?;
                eprintln!("run {} was done; exported to {}", run.name, out.display());
            } else {
                eprintln!("run {}: done", run.name);
            }
            continue;
        }
        if let Some(done) = super::results::committed(c, run, &opts.results) {
            let step = done.learner_step;
            eprintln!(
                "run {}: done (its results, at step {step}, are in {}; its run folder is gone)",
                run.name,
                results_dir.display()
            );
            continue;
        }
        let checkpoint = system::rundir::learner_checkpoint(&dir)?;
        let attempts_path = c.attempts_path(&run.name);
        let mut attempts = match checkpoint {
            Some(_) => Attempts::read(&attempts_path),
            None => Attempts::default(),
        };
        attempts.attempts.push(Attempt {
            started_unix_s: now_unix(),
            wall_s: 0.0,
            resumed_from_step: checkpoint.as_ref().map(|c| c.0),
            ending: None,
        });
        system::files::write_json(&attempts_path, &attempts)?;
        let cfg_path = configs.join(format!("{}.toml", run.name));
        system::files::write_bytes(&cfg_path, run.config.to_toml().as_bytes())?;
        match &checkpoint {
            Some((step, _)) => eprintln!("run {}: resuming at learner step {step}", run.name),
            None => eprintln!("run {}: starting", run.name),
        }
        let started = Instant::now();
        let heartbeat = Heartbeat::start(
            attempts_path.clone(),
            attempts.clone(),
            started,
            Duration::from_secs(15),
        );
        let ended = cluster::up(
            UpOptions {
                actors: opts.actors,
                grace: opts.grace,
                health_timeout: opts.health_timeout,
                resume: checkpoint.is_some(),
                progress_bar: false,
                ..UpOptions::new(cfg_path)
            },
            None,
        );
        drop(heartbeat);
        if let Some(a) = attempts.attempts.last_mut() {
            a.wall_s = started.elapsed().as_secs_f64();
            a.ending = Some(match &ended {
                Ok(cluster::Ended::Completed { .. }) => "completed".into(),
                Ok(cluster::Ended::Stopped { .. }) => "stopped".into(),
                Err(e) => format!("failed: {}", system::error_chain(e)),
            });
        }
        system::files::write_json(&attempts_path, &attempts)?;
        match ended.with_context(|| format!("run {} of campaign {}", run.name, c.name))? {
            cluster::Ended::Completed { .. } => {
                let out = super::results::export(c, run, &opts.results)?;
                eprintln!(
                    "run {} done in {}; results in {}",
                    run.name,
                    super::status::human_duration(attempts.wall_s()),
                    out.display()
                );
            }
            cluster::Ended::Stopped { code } => return Ok(Ended::Stopped { code }),
        }
    }
    Ok(Ended::Completed)
}

/// The chosen runs that are not finished and that another process holds, as "run (process
/// pid)": what is left for others once this process has nothing more to do.
pub fn running_elsewhere(c: &Campaign, only: &[String]) -> Vec<String> {
    c.runs
        .iter()
        .filter(|r| only.is_empty() || only.contains(&r.name))
        .filter(|r| super::status::finished_step(&r.dir()).is_none())
        .filter_map(|r| super::run_holder(c, &r.name).map(|p| format!("{} (process {p})", r.name)))
        .collect()
}
