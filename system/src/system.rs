//! The whole system in one process: replay-server, learner, actors and evaluator as tokio tasks.
//! They still speak gRPC, over in-memory (`tokio::io::duplex`) connections from `transport`, so
//! this exercises the same services, clients, deadlines and streams as a multi-process run.
//!
//! The run ends when the evaluator has evaluated the learner's final weights. Then actors stop,
//! the servers drain, and `summary.json` is written into the run folder:
//!
//! ```text
//! runs/<name>/config.toml         the configuration used
//! runs/<name>/learner/            metrics.jsonl, checkpoints/step-…/
//! runs/<name>/evaluations.jsonl   one evaluation per line (the learning curve; the last is final)
//! runs/<name>/summary.json        crate::summary::RunSummary (no cluster section)
//! ```

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use actor::{Evaluation, SharedEncoder, runtime::ActorProgress};
use learner::{LearnerState, LearnerSummary};
use learner_client::{EvaluationReport, LearnerClient};
use replay_client::ReplayClient;
use replay_server::ReplayServer;
use tokio::sync::{mpsc, watch};
use transport::{ClientSecurity, ConnectOptions, Listen, ServerSecurity, Target};

use crate::config::ExperimentConfig;
use crate::files::io;
use crate::summary::{FinalEvaluation, RunSummary, RunTotals, SUMMARY_FILE};

/// How a run failed.
#[derive(Debug, thiserror::Error)]
pub enum SystemError {
    #[error(transparent)]
    Io(#[from] crate::files::IoError),
    #[error(transparent)]
    Write(#[from] crate::files::WriteError),
    #[error("replay server: {0}")]
    Replay(#[from] replay_server::ServerError),
    #[error("connecting in memory: {0}")]
    Connect(#[from] transport::ConnectError),
    #[error("learner: {0}")]
    Learner(#[from] learner::LearnerError),
    #[error("actor {id}: {message}")]
    Actor { id: u64, message: String },
    #[error("evaluator: {0}")]
    Evaluator(actor::ActorError),
    #[error("the evaluator stopped before the final evaluation")]
    NoFinalEvaluation,
    #[error("{0} task panicked or was cancelled: {1}")]
    Task(&'static str, String),
    #[error("interrupted (Ctrl-C or SIGTERM); the learner wrote a final checkpoint under {0}")]
    Interrupted(PathBuf),
    #[error("stopped by the caller before the final evaluation")]
    Stopped,
}

/// Options of one in-process run.
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// Continue the learner from its newest complete checkpoint in the run folder.
    pub resume: bool,
    /// Draw a progress bar (only when stdout is a terminal).
    pub progress: bool,
    /// Stop the run when this turns true (every task stops in order; the result is
    /// [`SystemError::Stopped`]).
    pub stop: Option<watch::Receiver<bool>>,
    /// Filled with handles on the running system once it is up, for a caller that watches it
    /// (`hwr bench system --in-process`).
    pub handles: Option<std::sync::Arc<std::sync::OnceLock<SystemHandles>>>,
}

/// Handles on a running in-process system.
#[derive(Clone)]
pub struct SystemHandles {
    pub learner: LearnerState,
    pub replay: std::sync::Arc<ReplayServer>,
}

impl std::fmt::Debug for SystemHandles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SystemHandles").finish_non_exhaustive()
    }
}

/// Runs the experiment in this process until the final evaluation; see the module header.
pub async fn train(
    cfg: &ExperimentConfig,
    encoder: SharedEncoder,
    opts: TrainOptions,
) -> Result<RunSummary, SystemError> {
    let started = Instant::now();
    let run_dir = cfg.run_dir();
    std::fs::create_dir_all(&run_dir).map_err(io("create", &run_dir))?;
    let cfg_path = run_dir.join("config.toml");
    crate::files::write_bytes(&cfg_path, cfg.to_toml().as_bytes())?;

    // Servers, each on its own in-memory listener.
    let (servers_tx, servers_rx) = watch::channel(false);
    let replay = std::sync::Arc::new(ReplayServer::new(cfg.replay.clone()).await?);
    let (replay_listener, replay_connector) = transport::in_memory();
    // The replay server serves as `hwr replay-server` does; when `servers_tx` fires it turns
    // NOT_SERVING, ends its streams, drains and writes its final checkpoint.
    let replay_task = {
        let (replay, stop) = (replay.clone(), servers_rx.clone());
        tokio::spawn(async move {
            replay
                .serve(
                    Listen::InMemory(replay_listener),
                    &ServerSecurity::insecure(),
                    transport::triggered(stop),
                )
                .await
        })
    };
    let state = LearnerState::new().with_levels(cfg.eval.levels.iter().map(|l| l.name()));
    if let Some(h) = &opts.handles {
        let _ = h.set(SystemHandles {
            learner: state.clone(),
            replay: replay.clone(),
        });
    }
    let (learner_listener, learner_connector) = transport::in_memory();
    // The learner serves as `hwr learner` does: NOT_SERVING until its replay client is up.
    let endpoint = std::sync::Arc::new(learner::LearnerEndpoint::new(state.clone()).await);
    let learner_server_task = {
        let (endpoint, stop) = (endpoint.clone(), servers_rx.clone());
        tokio::spawn(async move {
            endpoint
                .serve(
                    Listen::InMemory(learner_listener),
                    &ServerSecurity::insecure(),
                    transport::triggered(stop),
                )
                .await
        })
    };
    let insecure = ClientSecurity::insecure();
    let replay_channel = |c: transport::InMemoryConnector| {
        let insecure = insecure.clone();
        async move {
            transport::connect(Target::InMemory(c), &insecure, ConnectOptions::default()).await
        }
    };
    let learner_channel = replay_channel(learner_connector.clone()).await?;

    // The learner.
    let (learner_stop_tx, learner_stop_rx) = watch::channel(false);
    let mut learner_task = {
        let replay_client = ReplayClient::new(replay_channel(replay_connector.clone()).await?);
        endpoint.ready().await;
        let opts = learner::train::RunOptions {
            dir: run_dir.join("learner"),
            resume: opts.resume,
        };
        let (lcfg, dcfg, state) = (cfg.learner.clone(), cfg.ddpg.clone(), state.clone());
        tokio::spawn(learner::run(
            lcfg,
            dcfg,
            replay_client,
            state,
            opts,
            transport::triggered(learner_stop_rx),
        ))
    };

    // Actors. A failing actor fails the run (in one process there is nothing to restart).
    let (actors_tx, actors_rx) = watch::channel(false);
    let (fail_tx, mut fail_rx) = mpsc::channel::<SystemError>(cfg.actors);
    let mut actor_tasks = Vec::new();
    let mut actor_progress = Vec::new();
    for i in 0..cfg.actors as u64 {
        let replay_client = ReplayClient::new(replay_channel(replay_connector.clone()).await?);
        let learner_client = LearnerClient::new(learner_channel.clone());
        let (ptx, prx) = watch::channel(ActorProgress::default());
        actor_progress.push(prx);
        let (acfg, world, enc, stop, fail) = (
            cfg.actor.clone(),
            cfg.world.clone(),
            encoder.clone(),
            actors_rx.clone(),
            fail_tx.clone(),
        );
        let seed = cfg.seed.wrapping_add(i);
        actor_tasks.push(tokio::spawn(async move {
            let r = actor::run_actor(
                actor::ActorRun {
                    cfg: acfg,
                    world,
                    id: i,
                    seed,
                    cae: enc,
                    replay: replay_client,
                    learner: learner_client,
                    progress: Some(ptx),
                },
                transport::triggered(stop),
            )
            .await;
            if let Err(e) = &r {
                let _ = fail
                    .send(SystemError::Actor {
                        id: i,
                        message: e.to_string(),
                    })
                    .await;
            }
            r
        }));
    }
    drop(fail_tx);

    // The evaluator.
    let (eval_stop_tx, eval_stop_rx) = watch::channel(false);
    let eval_started = Instant::now();
    let mut eval_task = {
        let (ecfg, world, enc, dir) = (
            cfg.eval.clone(),
            cfg.world.clone(),
            encoder.clone(),
            run_dir.clone(),
        );
        let client = LearnerClient::new(learner_channel.clone());
        tokio::spawn(actor::run_evaluator(
            ecfg,
            world,
            enc,
            client,
            dir,
            transport::triggered(eval_stop_rx),
        ))
    };

    let progress_task = tokio::spawn(progress_loop(
        opts.progress && std::io::stdout().is_terminal(),
        state.clone(),
        actor_progress,
        cfg.learner.total_updates,
    ));

    // Wait for the final evaluation, a failure, Ctrl-C or the caller's stop.
    let mut caller_stop = opts.stop.clone();
    let stopped_by_caller = async move {
        match &mut caller_stop {
            Some(rx) => {
                let _ = rx.wait_for(|v| *v).await;
            }
            None => std::future::pending::<()>().await,
        }
    };
    tokio::pin!(stopped_by_caller);
    let mut learner_summary: Option<LearnerSummary> = None;
    let mut interrupted = std::pin::pin!(
        transport::termination_signal()
            .map_err(io("listening for SIGINT and SIGTERM in", &run_dir))?
    );
    let outcome: Result<Evaluation, SystemError> = loop {
        tokio::select! {
            r = &mut learner_task, if learner_summary.is_none() => match r {
                Ok(Ok(s)) => {
                    tracing::info!(step = s.learner_step, updates_per_s = s.updates_per_s, "learner finished its updates");
                    learner_summary = Some(s);
                }
                Ok(Err(e)) => break Err(e.into()),
                Err(e) => break Err(SystemError::Task("learner", e.to_string())),
            },
            r = &mut eval_task => match r {
                Ok(Ok(Some(e))) => break Ok(e),
                Ok(Ok(None)) => break Err(SystemError::NoFinalEvaluation),
                Ok(Err(e)) => break Err(SystemError::Evaluator(e)),
                Err(e) => break Err(SystemError::Task("evaluator", e.to_string())),
            },
            Some(e) = fail_rx.recv() => break Err(e),
            _ = &mut interrupted => break Err(SystemError::Interrupted(run_dir.join("learner").join("checkpoints"))),
            _ = &mut stopped_by_caller => break Err(SystemError::Stopped),
        }
    };

    // Stop in order: evaluator and actors, then the learner (final checkpoint), then servers.
    let _ = eval_stop_tx.send(true);
    let _ = actors_tx.send(true);
    let mut actors = Vec::new();
    for t in actor_tasks {
        match t.await {
            Ok(Ok(s)) => actors.push(s),
            Ok(Err(e)) => tracing::warn!(error = %e, "actor ended with an error"),
            Err(e) => tracing::warn!(error = %e, "actor task failed"),
        }
    }
    let _ = learner_stop_tx.send(true);
    if learner_summary.is_none() {
        match learner_task.await {
            Ok(Ok(s)) => learner_summary = Some(s),
            Ok(Err(e)) => tracing::warn!(error = %e, "learner ended with an error"),
            Err(e) => tracing::warn!(error = %e, "learner task failed"),
        }
    }
    progress_task.abort();
    let tables = replay.info();
    let _ = servers_tx.send(true);
    match replay_task.await {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => tracing::warn!(error = %e, "replay server shutdown"),
        Err(e) => tracing::warn!(error = %e, "replay server task failed"),
    }
    let _ = learner_server_task.await;

    let evaluation = outcome?;
    let learner = learner_summary.ok_or(SystemError::Task("learner", "no summary".into()))?;
    let summary = RunSummary {
        final_evaluation: FinalEvaluation::new(
            &cfg.name,
            evaluation,
            eval_started.elapsed().as_secs_f64(),
        ),
        totals: RunTotals::new(
            run_dir.clone(),
            started.elapsed().as_secs_f64(),
            Some(learner),
            actors,
            &tables,
        ),
        cluster: None,
    };
    crate::files::write_json(&run_dir.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// One line of progress: learner step, rates, latest success per evaluated level.
pub fn progress_line(
    step: u64,
    target: u64,
    env_steps_per_s: f64,
    updates_per_s: f64,
    latest: Option<&EvaluationReport>,
) -> String {
    let success = match latest {
        Some(e) if !e.levels.is_empty() => e
            .levels
            .iter()
            .map(|l| format!("{} {:.0}%", l.level, 100.0 * l.success))
            .collect::<Vec<_>>()
            .join(" "),
        _ => "no evaluation yet".into(),
    };
    format!(
        "step {step}/{target} | {env_steps_per_s:.0} env steps/s | {updates_per_s:.0} updates/s | {success}"
    )
}

async fn progress_loop(
    bar: bool,
    state: LearnerState,
    actors: Vec<watch::Receiver<ActorProgress>>,
    target: u64,
) {
    let pb = bar.then(|| {
        let pb = indicatif::ProgressBar::new(target);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{bar:30} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb
    });
    let mut last = (Instant::now(), 0u64);
    let mut tick = tokio::time::interval(if bar {
        Duration::from_millis(500)
    } else {
        Duration::from_secs(10)
    });
    tick.tick().await;
    loop {
        tick.tick().await;
        let steps: u64 = actors.iter().map(|a| a.borrow().env_steps).sum();
        let dt = last.0.elapsed().as_secs_f64().max(1e-9);
        let rate = steps.saturating_sub(last.1) as f64 / dt;
        last = (Instant::now(), steps);
        let p = state.progress();
        let latest = state.latest_evaluation();
        let line = progress_line(
            p.learner_step,
            target,
            rate,
            p.updates_per_s,
            latest.as_ref(),
        );
        match &pb {
            Some(pb) => {
                pb.set_position(p.learner_step);
                pb.set_message(line);
            }
            None => tracing::info!("{line}"),
        }
    }
}
