//! The async actor: a core thread steps the environments and hands over batches of transitions;
//! this task streams them to the replay server, resending what was not acknowledged after a
//! reconnect. Weights are followed in the background.

use std::collections::VecDeque;
use std::time::Duration;

use learner_client::{LearnerClient, Weights};
use model::Policy;
use proto::replay::TransitionBatch;
use replay_client::{InsertStream, ReplayClient};
use serde::{Deserialize, Serialize};
use tokio::sync::{mpsc, watch};
use transport::{Backoff, BackoffConfig};

use crate::ActorError;
use crate::config::{ActorConfig, WorldConfig};
use crate::core::{ActorCore, ActorStats, empty_batch};
use crate::latent::{Latents, SharedEncoder};
use crate::metrics::ActorProgress;
use crate::weights::watch_weights;

/// How long a stopping actor waits for its last acknowledgements.
const FLUSH_ON_SHUTDOWN: Duration = Duration::from_secs(2);

/// How an actor run ended.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ActorSummary {
    pub id: u64,
    pub stats: ActorStats,
    /// Batches and transitions the replay server acknowledged (stored).
    pub batches_acked: u64,
    pub transitions_acked: u64,
    /// Insert streams reopened after a failure.
    pub reconnects: u64,
    /// Batches handed to the sender but not acknowledged when the actor stopped.
    pub batches_unacked: u64,
    /// The newest weights version the actor acted with (0 = only random actions).
    pub weights_version: u64,
}

/// Everything one actor needs: what [`run_actor`] takes besides its stop signal.
pub struct ActorRun {
    pub cfg: ActorConfig,
    pub world: WorldConfig,
    /// The actor's id: its writer name and its summary's.
    pub id: u64,
    /// Decides every start, goal, exploration draw and relabeling of this actor.
    pub seed: u64,
    /// The frozen workspace encoder, shared by the process's tasks.
    pub cae: SharedEncoder,
    pub replay: ReplayClient,
    pub learner: LearnerClient,
    /// Live counters for whoever watches (progress bars, acks files, tests).
    pub progress: Option<watch::Sender<ActorProgress>>,
    /// The run folder, if the actor records its metrics there ([`crate::metrics`]).
    pub run_dir: Option<std::path::PathBuf>,
}

/// Runs one actor until `shutdown` resolves or `cfg.max_env_steps` real steps are done.
pub async fn run_actor(
    run: ActorRun,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    let ActorRun {
        cfg,
        world,
        id,
        seed,
        cae,
        replay,
        learner,
        progress,
        run_dir,
    } = run;
    cfg.validate().map_err(ActorError::Config)?;
    world.validate().map_err(ActorError::Config)?;
    let progress = progress.unwrap_or_else(|| watch::channel(ActorProgress::default()).0);
    let recording = match &run_dir {
        Some(dir) => Some(tokio::spawn(crate::metrics::record_until_done(
            crate::metrics::ActorMetrics::open(dir, id)?,
            progress.subscribe(),
        ))),
        None => None,
    };
    let buffer = world.train_buffer();
    let latents = Latents::for_buffer(cae, &buffer)?;
    let core = ActorCore::from_config(&cfg, buffer, latents, seed)?
        .with_observation(world.observation())
        .with_raw_steps(!world.unit_steps);
    let summary = run_actor_core(cfg, id, core, replay, learner, Some(progress), shutdown).await;
    if let Some(r) = recording {
        // It writes the last counts once the progress sender (dropped with the core) is gone.
        let _ = r.await;
    }
    summary
}

/// [`run_actor`] with a core built by the caller (tests use it to log the episodes behind the
/// transitions they read back from the replay server).
pub async fn run_actor_core(
    cfg: ActorConfig,
    id: u64,
    core: ActorCore,
    replay: ReplayClient,
    learner: LearnerClient,
    progress: Option<watch::Sender<ActorProgress>>,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    cfg.validate().map_err(ActorError::Config)?;
    let progress = progress.unwrap_or_else(|| watch::channel(ActorProgress::default()).0);

    let (stop_tx, stop_rx) = watch::channel(false);
    let (weights_tx, weights_rx) = watch::channel::<Option<Weights>>(None);
    let watcher = tokio::spawn(watch_weights(learner, weights_tx, stop_rx.clone()));

    // Capacity 1: the core thread blocks as soon as the sender is behind, so backpressure from
    // the replay server reaches the environments.
    let (batch_tx, mut batch_rx) = mpsc::channel::<TransitionBatch>(1);
    let core_task = {
        let (cfg, stop_rx, progress) = (cfg.clone(), stop_rx.clone(), progress.clone());
        tokio::task::spawn_blocking(move || {
            core_loop(cfg, core, weights_rx, batch_tx, stop_rx, progress)
        })
    };

    let mut sender = Sender::new(&cfg, replay, id);
    progress.send_modify(|p| p.writer = sender.writer.clone());
    tokio::pin!(shutdown);
    let mut stopping = false;
    loop {
        tokio::select! {
            b = batch_rx.recv() => match b {
                // Once stopping, batches still coming from the core thread are dropped: the
                // replay server may be holding inserts back (a finished learner samples no more).
                Some(_) if stopping => {}
                Some(batch) => {
                    tokio::select! {
                        r = sender.send(batch, &stop_rx) => r?,
                        // A send can wait on the rate limiter; shutdown must not wait behind it.
                        // The batch stays unacknowledged and is counted as such.
                        _ = &mut shutdown, if !stopping => {
                            stopping = true;
                            let _ = stop_tx.send(true);
                        }
                    }
                    progress.send_modify(|p| {
                        p.batches_acked = sender.batches_acked;
                        p.transitions_acked = sender.transitions_acked;
                    });
                }
                None => break,
            },
            _ = &mut shutdown, if !stopping => {
                stopping = true;
                let _ = stop_tx.send(true);
            }
        }
    }
    let _ = stop_tx.send(true);
    let (stats, version) = core_task
        .await
        .map_err(|e| ActorError::Join(e.to_string()))??;
    // Whatever was sent gets its acknowledgement before the actor reports, if the server answers
    // soon; after a shutdown the rate limiter may hold inserts back for good, so this is bounded.
    let flush_for = if stopping {
        FLUSH_ON_SHUTDOWN
    } else {
        Duration::from_millis(cfg.insert_timeout_ms) * 2
    };
    match tokio::time::timeout(flush_for, sender.finish()).await {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            tracing::warn!(actor = id, error = %e, unacked = sender.unacked.len(), "could not flush the last batches")
        }
        Err(_) => tracing::info!(
            actor = id,
            unacked = sender.unacked.len(),
            "stopped with batches not acknowledged"
        ),
    }
    watcher.abort();
    progress.send_modify(|p| {
        p.batches_acked = sender.batches_acked;
        p.transitions_acked = sender.transitions_acked;
    });
    Ok(ActorSummary {
        id,
        stats,
        batches_acked: sender.batches_acked,
        transitions_acked: sender.transitions_acked,
        reconnects: sender.reconnects,
        batches_unacked: sender.unacked.len() as u64,
        weights_version: version,
    })
}

/// The core thread's name (`/proc/…/comm`), by which `hwr bench system --in-process` tells the
/// actors' CPU time from the rest of the process.
pub const CORE_THREAD_NAME: &str = "hwr-actor";

fn core_loop(
    cfg: ActorConfig,
    mut core: ActorCore,
    mut weights: watch::Receiver<Option<Weights>>,
    tx: mpsc::Sender<TransitionBatch>,
    stop: watch::Receiver<bool>,
    progress: watch::Sender<ActorProgress>,
) -> Result<(ActorStats, u64), ActorError> {
    let _name = model::os::ThreadName::set(CORE_THREAD_NAME);
    // One libtorch thread for this thread's small forwards, as the cluster gives actor
    // processes (OpenMP's count is per thread; an in-process system's would default to every
    // core, and idle team members spin beside the learner).
    tch::set_num_threads(1);
    let mut policy: Option<Policy> = None;
    let mut version = 0;
    let observation = core.observation();
    let mut out = empty_batch(observation, cfg.flush_transitions * 2);
    loop {
        if *stop.borrow() {
            break;
        }
        if weights.has_changed().unwrap_or(false) {
            let w = weights.borrow_and_update().clone();
            if let Some(w) = w {
                match Policy::from_bytes(&w.actor, model::Device::Cpu) {
                    Ok(p) => {
                        if version == 0 {
                            tracing::info!(
                                version = w.version,
                                step = w.learner_step,
                                "first weights: acting with the policy"
                            );
                        }
                        policy = Some(p);
                        version = w.version;
                    }
                    Err(e) => {
                        tracing::warn!(version = w.version, error = %e, "ignoring undecodable weights")
                    }
                }
            }
        }
        core.step(policy.as_ref())?;
        let done = cfg.max_env_steps > 0 && core.stats.env_steps >= cfg.max_env_steps;
        if core.pending_episodes() > 0 {
            core.drain(&mut out)?;
        }
        if out.len() >= cfg.flush_transitions || (done && !out.is_empty()) {
            let fresh = empty_batch(observation, cfg.flush_transitions * 2);
            let batch = std::mem::replace(&mut out, fresh);
            if tx.blocking_send(batch).is_err() {
                break;
            }
        }
        progress.send_modify(|p| {
            p.env_steps = core.stats.env_steps;
            p.weights_version = version;
            if p.stats.episodes != core.stats.episodes {
                p.stats = core.stats.clone();
            }
        });
        if done {
            break;
        }
    }
    progress.send_modify(|p| p.stats = core.stats.clone());
    Ok((core.stats, version))
}

/// The insert side: one stream, reopened on failure, with every unacknowledged batch kept for
/// resending. The actor inserts as a named writer with its own sequence numbers that survive
/// reconnects, so a resent batch the server had already stored (its acknowledgement was lost) is
/// recognised as a duplicate and stored once: exactly-once delivery per actor process.
struct Sender {
    replay: ReplayClient,
    table: String,
    /// Unique per actor process: `actor-<id>-<nonce>`.
    writer: String,
    timeout: Duration,
    window: usize,
    stream: Option<InsertStream>,
    /// The sequence number the next new batch gets.
    next_seq: u64,
    /// Not yet acknowledged, oldest first: (sequence, batch, sent on the current stream).
    /// Acknowledgements come in order, so these are always consecutive sequence numbers.
    unacked: VecDeque<(u64, TransitionBatch, bool)>,
    backoff: Backoff,
    batches_acked: u64,
    transitions_acked: u64,
    reconnects: u64,
}

impl Sender {
    fn new(cfg: &ActorConfig, replay: ReplayClient, id: u64) -> Self {
        let nonce = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0)
            ^ ((std::process::id() as u64) << 32);
        Sender {
            replay,
            table: cfg.table.clone(),
            writer: format!("actor-{id}-{nonce:016x}"),
            timeout: Duration::from_millis(cfg.insert_timeout_ms),
            window: cfg.insert_window,
            stream: None,
            next_seq: 1,
            unacked: VecDeque::new(),
            backoff: Backoff::new(BackoffConfig::default()),
            batches_acked: 0,
            transitions_acked: 0,
            reconnects: 0,
        }
    }

    fn settle(&mut self) {
        if let Some(s) = self.stream.as_mut() {
            for ack in s.take_acks() {
                while self
                    .unacked
                    .front()
                    .is_some_and(|(seq, _, _)| *seq <= ack.sequence)
                {
                    if let Some((_, b, _)) = self.unacked.pop_front() {
                        self.batches_acked += 1;
                        self.transitions_acked += b.len() as u64;
                    }
                }
            }
        }
    }

    /// Sends `batch`, reconnecting and resending until it is handed to a live stream. Gives up
    /// only when `stop` turns true (the batch then stays unacknowledged and is reported).
    async fn send(
        &mut self,
        batch: TransitionBatch,
        stop: &watch::Receiver<bool>,
    ) -> Result<(), ActorError> {
        self.unacked.push_back((self.next_seq, batch, false));
        self.next_seq += 1;
        loop {
            match self.try_send_pending().await {
                Ok(()) => {
                    self.backoff.reset();
                    return Ok(());
                }
                Err(e) => {
                    if *stop.borrow() {
                        return Ok(());
                    }
                    if matches!(e, replay_client::ClientError::Batch(_)) {
                        // The batch itself is invalid: resending cannot help. A bug, not a peer.
                        return Err(e.into());
                    }
                    if e.code() == tonic::Code::DeadlineExceeded {
                        // Backpressure: the rate limiter held the batch back (learner behind).
                        tracing::debug!(error = %e, "insert held back by the rate limiter; retrying");
                    } else {
                        tracing::warn!(error = %e, unacked = self.unacked.len(), "insert stream failed; reconnecting");
                    }
                    self.stream = None;
                    self.reconnects += 1;
                    self.backoff.wait().await;
                }
            }
        }
    }

    /// Opens a stream if needed (numbering from the oldest unacknowledged batch) and sends every
    /// batch not yet sent on it.
    async fn try_send_pending(&mut self) -> Result<(), replay_client::ClientError> {
        if self.stream.is_none() {
            let first = self
                .unacked
                .front()
                .map_or(self.next_seq, |(seq, _, _)| *seq);
            let s = self
                .replay
                .insert_stream_as(&self.table, &self.writer, first, self.timeout, self.window)
                .await?;
            self.stream = Some(s);
            for entry in self.unacked.iter_mut() {
                entry.2 = false;
            }
        }
        for i in 0..self.unacked.len() {
            if self.unacked[i].2 {
                continue;
            }
            let stream = self.stream.as_mut().expect("opened above");
            let seq = stream.send(&self.unacked[i].1).await?;
            if seq != self.unacked[i].0 {
                return Err(replay_client::ClientError::Protocol(format!(
                    "insert stream numbered a batch {seq}, expected {}",
                    self.unacked[i].0
                )));
            }
            self.unacked[i].2 = true;
        }
        self.settle();
        Ok(())
    }

    async fn finish(&mut self) -> Result<(), replay_client::ClientError> {
        if self.unacked.iter().any(|(_, _, sent)| !sent) {
            self.try_send_pending().await?;
        }
        if let Some(mut s) = self.stream.take() {
            s.flush().await?;
            self.stream = Some(s);
            self.settle();
            if let Some(s) = self.stream.take() {
                s.finish().await?;
            }
        }
        Ok(())
    }
}
