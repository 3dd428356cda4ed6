//! `hwr cluster up`: the local multi-process cluster. Replay-server, learner, N actors and the
//! evaluator run as separate OS processes (this same `hwr` binary) on free loopback ports, under
//! `deploy::Supervisor`.
//!
//! Layout: [`ClusterUpArgs`] → [`up`]: prepare the run folder, build the role specs with
//! `hwr::cluster::Plan` (three stages: replay-server; learner; evaluator + actors, each waited on
//! through gRPC health), run the supervisor beside `hwr::cluster::watch` (it polls the learner's
//! `GetStatus` and the replay server's `Info`), then write `summary.json`
//! (`hwr::summary::RunSummary`, with the cluster section from `hwr::cluster::accounts`) and
//! print the table.
//!
//! How the run ends: the evaluator exits 0 after the final evaluation (it has written
//! `summary.json`); the supervisor then stops every role (SIGTERM, grace, SIGKILL; actors and
//! evaluator first, then the learner, which writes a final checkpoint, then the replay server).
//! A crashed role is restarted with capped backoff (1 s doubling to 30 s), up to
//! `--max-restarts` (per kind: `--role-restarts`) times, after which the run stops with a message
//! naming it and its log:
//! - the replay server on the same port, from its newest checkpoint and the write-ahead log after
//!   it (`<run>/replay/` unless `[replay] checkpoint_dir` says otherwise), so nothing it
//!   acknowledged is lost; actors resend what it had not acknowledged, the learner's sampler
//!   reconnects;
//! - the learner with `--resume`: its newest checkpoint, weights versions numbered above the last
//!   ones it published (`learner/weights_version`); actors and the evaluator reconnect. With
//!   `[learner] checkpoint_every = 0` a learner crash ends the run;
//! - the evaluator, which continues the curve after its last line;
//! - an actor, with a fresh writer id; each appends its acknowledged counts to
//!   `actors/actor-<i>.acks`.
//!
//! Ctrl-C/SIGTERM stops every child the same way. Exit status: 0 completed, 1 a role failed,
//! 130 stopped on request.
//!
//! ```text
//! runs/<name>/config.toml        the effective experiment (every role reads this file)
//! runs/<name>/logs/<role>.log    each role's stdout and stderr, with supervisor lines
//! runs/<name>/learner/           metrics.jsonl, checkpoints/step-…/, learner.json
//! runs/<name>/actors/actor-<i>.json   each actor's summary when it stopped
//! runs/<name>/actors/actor-<i>.acks   each actor process's acknowledged counts, one line per advance
//! runs/<name>/replay/            the replay server's checkpoints and write-ahead log
//! runs/<name>/evaluations.jsonl  the learning curve (the evaluator)
//! runs/<name>/evaluation.txt     the final table (the evaluator)
//! runs/<name>/summary.json       hwr::summary::RunSummary (the evaluator's FinalEvaluation, completed here)
//! runs/<name>/cluster.json       hwr::summary::UnfinishedRun, when the run ended without a final evaluation
//! ```
//! A previous run folder of the same name is moved to `<name>.previous` first, unless `--resume`:
//! then the folder is kept, the learner continues from its newest complete checkpoint
//! (`hwr learner --resume`), the replay server restores its newest complete checkpoint and its
//! log, the learning curve is cut back to the learner's step and the
//! evaluator continues it, and the actors get fresh seeds derived from that step (see
//! [`hwr::rundir`]). With no learner checkpoint yet, `--resume` starts the run afresh.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use deploy::{Ending, Supervisor, SupervisorConfig};
use hwr::ExperimentConfig;
use hwr::cluster::{Observed, Plan, Ports, RoleKind, Seen, Watch};
use hwr::summary::{FinalEvaluation, RunSummary, SUMMARY_FILE, UNFINISHED_FILE, UnfinishedRun};
use replay_server::config::parse_duration;

use crate::cmd::roles::runtime;
use hwr::files::write_json;

/// `hwr cluster …`
#[derive(Args, Debug)]
pub struct ClusterArgs {
    #[command(subcommand)]
    pub which: ClusterCommand,
}

#[derive(Subcommand, Debug)]
pub enum ClusterCommand {
    /// Run an experiment as a local multi-process cluster until its final evaluation.
    Up(ClusterUpArgs),
}

/// Flags of `hwr cluster up`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Starts replay-server, learner, N actors and the evaluator as separate processes on free loopback
ports, waits for each to report healthy, and supervises them: a crashed role is restarted with
backoff (1 s doubling to 30 s) up to --max-restarts times (--role-restarts per kind), then the
run stops, naming the role and its log. The replay server comes back on its port from its
checkpoint and write-ahead log (runs/<name>/replay/ unless [replay] checkpoint_dir is set; with
[replay] wal = false what it acknowledged after its newest checkpoint is lost), the learner with
--resume from its newest checkpoint (needs [learner] checkpoint_every > 0, otherwise a learner
crash ends the run), the evaluator continuing its curve, actors resending what was not
acknowledged.
The run ends when the evaluator has evaluated the learner's final weights; then every process is
stopped (SIGTERM, a grace period, SIGKILL), the table is printed and runs/<name>/summary.json is
written. Ctrl-C stops every process the same way. No process outlives the cluster: if it is
killed, the kernel kills its children (PR_SET_PDEATHSIG).

Exit status: 0 completed, 1 a role failed (or bad input), 130 stopped by Ctrl-C/SIGTERM.

Every role gets a fresh random token ($HWR_TOKEN); the ports are loopback only.

Example:
  hwr cluster up --config configs/empty-sl.toml --actors 2")]
pub struct ClusterUpArgs {
    /// The experiment's TOML file (see configs/).
    #[arg(long, short, value_name = "FILE.toml")]
    pub config: PathBuf,
    /// Actor processes [default: `actors` from the config].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub actors: Option<u16>,
    /// Folder holding run folders [default: `runs_dir` from the config].
    #[arg(long, value_name = "DIR")]
    pub runs_dir: Option<PathBuf>,
    /// Override the run's name (its folder is <runs-dir>/<name>).
    #[arg(long)]
    pub name: Option<String>,
    /// How long a role has after SIGTERM before SIGKILL.
    #[arg(long, value_name = "DURATION", default_value = "10s", value_parser = parse_duration)]
    pub grace: Duration,
    /// How long a role may take to report healthy at start-up.
    #[arg(long, value_name = "DURATION", default_value = "120s", value_parser = parse_duration)]
    pub health_timeout: Duration,
    /// Restarts each role gets over the run before its next crash fails the run (each actor
    /// counts on its own). `--role-restarts` overrides it for one kind of role.
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub max_restarts: u32,
    /// Restarts for one kind of role: `replay-server=N`, `learner=N`, `evaluator=N` or
    /// `actor=N` (each actor). Repeatable. 0 makes a crash of that role end the run.
    #[arg(long, value_name = "ROLE=N", value_parser = parse_role_restarts)]
    pub role_restarts: Vec<(RoleKind, u32)>,
    /// Continue a stopped run in its folder: the learner's and the replay server's newest
    /// checkpoints (the replay server's are in <run>/replay/ unless `[replay] checkpoint_dir`
    /// says otherwise), the same config (refused if it differs). Without a learner checkpoint
    /// yet, the run starts afresh.
    #[arg(long)]
    pub resume: bool,
    /// Print the summary as one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

fn parse_role_restarts(s: &str) -> Result<(RoleKind, u32), String> {
    let (role, n) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected ROLE=N, e.g. learner=3"))?;
    let n = n
        .trim()
        .parse()
        .map_err(|e| format!("{s:?}: the restart count: {e}"))?;
    Ok((role.parse()?, n))
}

impl ClusterUpArgs {
    /// How many restarts a role of this kind gets.
    fn restarts_for(&self, kind: RoleKind) -> u32 {
        self.role_restarts
            .iter()
            .rev()
            .find(|(k, _)| *k == kind)
            .map_or(self.max_restarts, |(_, n)| *n)
    }
}

/// How a cluster run that did not fail ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// The final evaluation is in `summary.json`.
    Completed,
    /// Stopped by Ctrl-C/SIGTERM; every role has exited. `code` is the exit status to use.
    Stopped { code: i32 },
}

pub fn run(args: ClusterArgs) -> anyhow::Result<()> {
    match args.which {
        ClusterCommand::Up(a) => match up(a)? {
            Ended::Completed => Ok(()),
            Ended::Stopped { code } => std::process::exit(code),
        },
    }
}

/// A cluster run watched and stopped by its caller (`hwr bench system`): `seen` is kept current
/// (learner status, replay tables, role pids, about once a second) and the run stops, with every
/// role, when `stop` turns true; [`up_observed`] then returns `Ok` without a summary.
pub(crate) struct Observer {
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

/// Runs one experiment as a local cluster (what `hwr cluster up` does; `hwr campaign run` calls
/// it for each run). A failed role is an error.
pub fn up(args: ClusterUpArgs) -> anyhow::Result<Ended> {
    up_observed(args, None)
}

/// [`up`], watched and stoppable by an [`Observer`] (`hwr bench system`). A run stopped by its
/// observer ends `Stopped { code: 0 }` without a summary.
pub(crate) fn up_observed(
    args: ClusterUpArgs,
    observer: Option<Observer>,
) -> anyhow::Result<Ended> {
    let mut cfg = ExperimentConfig::from_file(&args.config)?;
    if let Some(n) = args.actors {
        cfg.actors = n as usize;
    }
    if let Some(d) = &args.runs_dir {
        cfg.runs_dir = d.clone();
    }
    if let Some(n) = &args.name {
        cfg.name = n.clone();
    }
    let run_dir = cfg.run_dir();
    // The replay server keeps its checkpoints and write-ahead log in the run folder unless the
    // config says where: a restarted replay server (or a resumed run) continues from them.
    if cfg.replay.checkpoint_dir.is_none() {
        cfg.replay.checkpoint_dir = Some(run_dir.join("replay"));
    }
    cfg.validate()
        .map_err(|m| anyhow::anyhow!("{}: {m}", args.config.display()))?;
    if !cfg.cae.weights.is_file() {
        bail!(
            "{}: the CAE weights {} ([cae] weights) do not exist; make them with `hwr cae train --out {}`",
            args.config.display(),
            cfg.cae.weights.display(),
            cfg.cae.weights.display()
        );
    }
    let hwr = std::env::current_exe().context("finding the hwr executable")?;
    let resumed = if args.resume {
        hwr::rundir::prepare_resume(&run_dir, &cfg)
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
            let moved = hwr::cluster::fresh_run_dir(&run_dir)
                .with_context(|| format!("preparing the run folder {}", run_dir.display()))?;
            if let Some(prev) = moved {
                eprintln!("moved the previous run folder to {}", prev.display());
            }
        }
    }
    let cfg_path = run_dir.join("config.toml");
    hwr::files::write_bytes(&cfg_path, cfg.to_toml().as_bytes())?;
    let token = random_token();

    let started = Instant::now();
    let rt = runtime()?;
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
            restarts: &|kind| args.restarts_for(kind),
            resumed_at: resumed.as_ref().map(|r| r.learner_step),
        }
        .stages();
        let (replay, learner) = (ports.replay, ports.learner);
        let (replay_url, learner_url) = (ports.replay_url(), ports.learner_url());
        let log_dir = run_dir.join("logs");
        std::fs::create_dir_all(run_dir.join("actors"))
            .with_context(|| format!("creating {}", run_dir.join("actors").display()))?;
        let n_roles: usize = stages.iter().map(Vec::len).sum();

        let supervisor = Supervisor::new(
            SupervisorConfig::new(&log_dir)
                .grace(args.grace)
                .health_timeout(args.health_timeout),
        )?;
        let snapshots = supervisor.subscribe();
        let (seen, mut stop) = match observer {
            Some(o) => (o.seen, Some(o.stop)),
            None => (Arc::new(Mutex::new(Seen::default())), None),
        };
        let progress = tokio::spawn(hwr::cluster::watch(
            Watch {
                bar: std::io::stdout().is_terminal() && !args.json,
                replay_url: replay_url.clone(),
                learner_url: learner_url.clone(),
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
    let (totals, cluster) = hwr::cluster::accounts(&run_dir, cfg.actors, &observed, &outcome);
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
    if args.json {
        crate::cmd::print_json(&summary)?;
        return Ok(Ended::Completed);
    }
    let (fe, t) = (&summary.final_evaluation, &summary.totals);
    println!(
        "final evaluation at learner step {} ({:.0} s, {} env steps, {:.0} env steps/s):",
        fe.learner_step, t.wall_s, t.env_steps, t.env_steps_per_s
    );
    print!("{}", fe.table);
    println!("summary: {}", summary_path.display());
    Ok(Ended::Completed)
}
