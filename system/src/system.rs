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
//! runs/<name>/actors/            actor-<i>.metrics.jsonl: each actor's own metrics
//! runs/<name>/tb/<role>/          TensorBoard event files (learner, evaluator, actor-<i>)
//! runs/<name>/summary.json        crate::summary::RunSummary (no cluster section)
//! ```

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use actor::{ActorProgress, Evaluation, SharedEncoder};
use learner::{LearnerState, LearnerSummary};
use learner_client::{EvaluationReport, LearnerClient};
use replay_client::ReplayClient;
use replay_server::ReplayServer;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use transport::{AuthChannel, ClientSecurity, ConnectOptions, Listen, ServerSecurity, Target};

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
///
/// In stages: the run folder; the two servers; the learner, the actors and the evaluator as
/// tasks; waiting for the end; stopping in order; the summary.
pub async fn train(
    cfg: &ExperimentConfig,
    encoder: SharedEncoder,
    opts: TrainOptions,
) -> Result<RunSummary, SystemError> {
    let started = Instant::now();
    let run_dir = prepare_run_dir(cfg)?;
    let servers = Servers::start(cfg, &opts).await?;
    let learner = spawn_learner(cfg, &servers, &run_dir, opts.resume).await?;
    let mut actors = spawn_actors(cfg, &servers, &encoder, &run_dir).await?;
    let evaluator = spawn_evaluator(cfg, &servers, &encoder, &run_dir);
    let progress = tokio::spawn(progress_loop(
        opts.progress && std::io::stdout().is_terminal(),
        servers.state.clone(),
        std::mem::take(&mut actors.progress),
        cfg.learner.total_updates,
    ));
    let ending = wait_for_end(learner, evaluator, &mut actors, &run_dir, opts.stop.clone()).await?;
    let stopped = stop_in_order(ending, actors, servers, progress).await;
    let evaluation = stopped.outcome?;
    let learner = stopped
        .learner
        .ok_or(SystemError::Task("learner", "no summary".into()))?;
    let summary = RunSummary {
        final_evaluation: FinalEvaluation::new(&cfg.name, evaluation, stopped.eval_s),
        totals: RunTotals::new(
            run_dir.clone(),
            started.elapsed().as_secs_f64(),
            Some(learner),
            stopped.actors,
            &stopped.tables,
        ),
        cluster: None,
    };
    crate::files::write_json(&run_dir.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// The run folder, with the configuration used.
fn prepare_run_dir(cfg: &ExperimentConfig) -> Result<PathBuf, SystemError> {
    let run_dir = cfg.run_dir();
    std::fs::create_dir_all(&run_dir).map_err(io("create", &run_dir))?;
    let cfg_path = run_dir.join("config.toml");
    crate::files::write_bytes(&cfg_path, cfg.to_toml().as_bytes())?;
    eprintln!("{}", tensorboard::watch_hint(&run_dir));
    Ok(run_dir)
}

/// A task and the signal that stops it.
struct Stoppable<T> {
    stop: watch::Sender<bool>,
    task: JoinHandle<T>,
}

/// Spawns `f(stopped)`, where `stopped` resolves once [`Stoppable::stop`] is sent true.
fn stoppable<T: Send + 'static, F>(f: impl FnOnce(watch::Receiver<bool>) -> F) -> Stoppable<T>
where
    F: std::future::Future<Output = T> + Send + 'static,
{
    let (stop, rx) = watch::channel(false);
    Stoppable {
        stop,
        task: tokio::spawn(f(rx)),
    }
}

/// The replay server and the learner's endpoint, each serving on its own in-memory listener as
/// `hwr replay-server` and `hwr learner` do.
struct Servers {
    stop: watch::Sender<bool>,
    replay: std::sync::Arc<ReplayServer>,
    replay_task:
        JoinHandle<Result<Option<replay_server::checkpoint::Written>, replay_server::ServerError>>,
    replay_connector: transport::InMemoryConnector,
    state: LearnerState,
    endpoint: std::sync::Arc<learner::LearnerEndpoint>,
    learner_task: JoinHandle<Result<(), transport::ServeError>>,
    learner_channel: AuthChannel,
}

impl Servers {
    async fn start(cfg: &ExperimentConfig, opts: &TrainOptions) -> Result<Self, SystemError> {
        let (stop, stopped) = watch::channel(false);
        let replay = std::sync::Arc::new(ReplayServer::new(cfg.replay.clone()).await?);
        let (replay_listener, replay_connector) = transport::in_memory();
        // When `stop` fires the replay server turns NOT_SERVING, ends its streams, drains and
        // writes its final checkpoint.
        let replay_task = {
            let (replay, stop) = (replay.clone(), stopped.clone());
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
        // NOT_SERVING until the learner's replay client is up.
        let endpoint = std::sync::Arc::new(learner::LearnerEndpoint::new(state.clone()).await);
        let learner_task = {
            let (endpoint, stop) = (endpoint.clone(), stopped);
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
        let learner_channel = channel(learner_connector).await?;
        Ok(Servers {
            stop,
            replay,
            replay_task,
            replay_connector,
            state,
            endpoint,
            learner_task,
            learner_channel,
        })
    }

    async fn replay_client(&self) -> Result<ReplayClient, SystemError> {
        Ok(ReplayClient::new(
            channel(self.replay_connector.clone()).await?,
        ))
    }

    fn learner_client(&self) -> LearnerClient {
        LearnerClient::new(self.learner_channel.clone())
    }
}

async fn channel(c: transport::InMemoryConnector) -> Result<AuthChannel, SystemError> {
    Ok(transport::connect(
        Target::InMemory(c),
        &ClientSecurity::insecure(),
        ConnectOptions::default(),
    )
    .await?)
}

async fn spawn_learner(
    cfg: &ExperimentConfig,
    servers: &Servers,
    run_dir: &Path,
    resume: bool,
) -> Result<Stoppable<Result<LearnerSummary, learner::LearnerError>>, SystemError> {
    let replay = servers.replay_client().await?;
    servers.endpoint.ready().await;
    let opts = learner::train::RunOptions {
        dir: run_dir.join("learner"),
        resume,
        events: Some(tensorboard::role_dir(run_dir, "learner")),
    };
    let (lcfg, dcfg, state) = (cfg.learner.clone(), cfg.ddpg.clone(), servers.state.clone());
    Ok(stoppable(move |stop| {
        learner::run(lcfg, dcfg, replay, state, opts, transport::triggered(stop))
    }))
}

/// The actors' tasks, their live counters (for the progress line) and their failures: a failing
/// actor fails the run (in one process there is nothing to restart).
struct Actors {
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<Result<actor::ActorSummary, actor::ActorError>>>,
    progress: Vec<watch::Receiver<ActorProgress>>,
    failures: mpsc::Receiver<SystemError>,
}

async fn spawn_actors(
    cfg: &ExperimentConfig,
    servers: &Servers,
    encoder: &SharedEncoder,
    run_dir: &Path,
) -> Result<Actors, SystemError> {
    let (stop, stopped) = watch::channel(false);
    let (fail_tx, failures) = mpsc::channel::<SystemError>(cfg.actors.max(1));
    let mut tasks = Vec::new();
    let mut progress = Vec::new();
    for i in 0..cfg.actors as u64 {
        let (ptx, prx) = watch::channel(ActorProgress::default());
        progress.push(prx);
        let run = actor::ActorRun {
            cfg: cfg.actor.clone(),
            world: cfg.world.clone(),
            id: i,
            seed: cfg.seed.wrapping_add(i),
            cae: encoder.clone(),
            replay: servers.replay_client().await?,
            learner: servers.learner_client(),
            progress: Some(ptx),
            run_dir: Some(run_dir.to_path_buf()),
        };
        let (stop, fail) = (stopped.clone(), fail_tx.clone());
        tasks.push(tokio::spawn(async move {
            let r = actor::run_actor(run, transport::triggered(stop)).await;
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
    Ok(Actors {
        stop,
        tasks,
        progress,
        failures,
    })
}

/// The evaluator, and when it started (the final evaluation's time counts from there).
fn spawn_evaluator(
    cfg: &ExperimentConfig,
    servers: &Servers,
    encoder: &SharedEncoder,
    run_dir: &Path,
) -> (
    Stoppable<Result<Option<Evaluation>, actor::ActorError>>,
    Instant,
) {
    let (ecfg, world, enc, dir) = (
        cfg.eval.clone(),
        cfg.world.clone(),
        encoder.clone(),
        run_dir.to_path_buf(),
    );
    let client = servers.learner_client();
    let started = Instant::now();
    let task = stoppable(move |stop| {
        actor::run_evaluator(ecfg, world, enc, client, dir, transport::triggered(stop))
    });
    (task, started)
}

/// How the run's wait ended, with the tasks still to stop.
struct Ending {
    outcome: Result<Evaluation, SystemError>,
    learner: Stoppable<Result<LearnerSummary, learner::LearnerError>>,
    learner_summary: Option<LearnerSummary>,
    evaluator_stop: watch::Sender<bool>,
    eval_s: f64,
}

/// Waits for the final evaluation, a failure, Ctrl-C or the caller's stop. The learner finishing
/// its updates is not the end: the evaluator still evaluates its final weights.
async fn wait_for_end(
    mut learner: Stoppable<Result<LearnerSummary, learner::LearnerError>>,
    evaluator: (
        Stoppable<Result<Option<Evaluation>, actor::ActorError>>,
        Instant,
    ),
    actors: &mut Actors,
    run_dir: &Path,
    caller_stop: Option<watch::Receiver<bool>>,
) -> Result<Ending, SystemError> {
    let (mut evaluator, eval_started) = evaluator;
    let mut caller_stop = caller_stop;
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
            .map_err(io("listening for SIGINT and SIGTERM in", run_dir))?
    );
    let outcome: Result<Evaluation, SystemError> = loop {
        tokio::select! {
            r = &mut learner.task, if learner_summary.is_none() => match r {
                Ok(Ok(s)) => {
                    tracing::info!(step = s.learner_step, updates_per_s = s.updates_per_s, "learner finished its updates");
                    learner_summary = Some(s);
                }
                Ok(Err(e)) => break Err(e.into()),
                Err(e) => break Err(SystemError::Task("learner", e.to_string())),
            },
            r = &mut evaluator.task => match r {
                Ok(Ok(Some(e))) => break Ok(e),
                Ok(Ok(None)) => break Err(SystemError::NoFinalEvaluation),
                Ok(Err(e)) => break Err(SystemError::Evaluator(e)),
                Err(e) => break Err(SystemError::Task("evaluator", e.to_string())),
            },
            Some(e) = actors.failures.recv() => break Err(e),
            _ = &mut interrupted => break Err(SystemError::Interrupted(run_dir.join("learner").join("checkpoints"))),
            _ = &mut stopped_by_caller => break Err(SystemError::Stopped),
        }
    };
    Ok(Ending {
        outcome,
        learner,
        learner_summary,
        evaluator_stop: evaluator.stop,
        eval_s: eval_started.elapsed().as_secs_f64(),
    })
}

/// What stopping left: the outcome, every summary, the replay tables' last counts.
struct Stopped {
    outcome: Result<Evaluation, SystemError>,
    learner: Option<LearnerSummary>,
    actors: Vec<actor::ActorSummary>,
    tables: Vec<proto::replay::TableInfo>,
    eval_s: f64,
}

/// Stops in order: evaluator and actors, then the learner (its final checkpoint), then the
/// servers (the replay server's final checkpoint).
async fn stop_in_order(
    ending: Ending,
    actors: Actors,
    servers: Servers,
    progress: JoinHandle<()>,
) -> Stopped {
    let Ending {
        outcome,
        learner,
        mut learner_summary,
        evaluator_stop,
        eval_s,
    } = ending;
    let _ = evaluator_stop.send(true);
    let _ = actors.stop.send(true);
    let mut summaries = Vec::new();
    for t in actors.tasks {
        match t.await {
            Ok(Ok(s)) => summaries.push(s),
            Ok(Err(e)) => tracing::warn!(error = %e, "actor ended with an error"),
            Err(e) => tracing::warn!(error = %e, "actor task failed"),
        }
    }
    let _ = learner.stop.send(true);
    if learner_summary.is_none() {
        match learner.task.await {
            Ok(Ok(s)) => learner_summary = Some(s),
            Ok(Err(e)) => tracing::warn!(error = %e, "learner ended with an error"),
            Err(e) => tracing::warn!(error = %e, "learner task failed"),
        }
    }
    progress.abort();
    let tables = servers.replay.info();
    let _ = servers.stop.send(true);
    match servers.replay_task.await {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => tracing::warn!(error = %e, "replay server shutdown"),
        Err(e) => tracing::warn!(error = %e, "replay server task failed"),
    }
    let _ = servers.learner_task.await;
    Stopped {
        outcome,
        learner: learner_summary,
        actors: summaries,
        tables,
        eval_s,
    }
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
