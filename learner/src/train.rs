//! The learner loop: a sampler task keeps `prefetch` batches in flight on a replay sample stream
//! and queues them; a dedicated update thread (libtorch is synchronous) turns each batch into a
//! DDPG update, publishes weights every `publish_every` updates, writes metrics and checkpoints.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use model::{Batch, Columns, Ddpg, DdpgConfig};
use proto::replay::TransitionBatch;
use replay_client::ReplayClient;
use tensorboard::EventWriter;
use tokio::sync::{mpsc, watch};
use tonic::Code;
use transport::{Backoff, BackoffConfig};

use crate::checkpoint::{self, CheckpointError, Meta};
use crate::config::LearnerConfig;
use crate::service::LearnerState;

#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error("invalid learner configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Model(#[from] model::ModelError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Io(#[from] durable::IoError),
    #[error(transparent)]
    Events(#[from] tensorboard::Error),
    #[error("the update thread panicked: {0}")]
    Panicked(String),
}

/// Where the learner writes, and whether it resumes.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// `metrics.jsonl` and `checkpoints/` go here.
    pub dir: PathBuf,
    /// Continue from the newest complete checkpoint under `dir/checkpoints` if there is one.
    pub resume: bool,
    /// The TensorBoard event folder (`<run>/tb/learner`): every number of `metrics.jsonl` as a
    /// scalar, keyed by learner step (`learner/…`, `replay/…`). None writes no event files.
    pub events: Option<PathBuf>,
}

/// How a learner run ended.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct LearnerSummary {
    pub learner_step: u64,
    pub weights_version: u64,
    /// Updates done by this process (a resumed run counts from its checkpoint).
    pub updates_this_run: u64,
    pub elapsed_s: f64,
    pub updates_per_s: f64,
    /// True when `total_updates` was reached; false when stopped early by shutdown.
    pub finished: bool,
    pub last_checkpoint: Option<PathBuf>,
}

/// Runs the learner until `total_updates` or until `shutdown` resolves. On either, it publishes
/// its final weights and writes a final checkpoint.
pub async fn run(
    cfg: LearnerConfig,
    ddpg_cfg: DdpgConfig,
    replay: ReplayClient,
    state: LearnerState,
    opts: RunOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<LearnerSummary, LearnerError> {
    cfg.validate().map_err(LearnerError::Config)?;
    ddpg_cfg
        .validate()
        .map_err(|e| LearnerError::Config(e.to_string()))?;
    let device = model::parse_device(&cfg.device)?;
    if let Some(n) = cfg.threads.resolve(device) {
        tch::set_num_threads(n);
    }
    model::tune_allocator_for_updates();
    fs::create_dir_all(&opts.dir).map_err(durable::io("create", &opts.dir))?;
    let ckpt_dir = opts.dir.join("checkpoints");

    let (ddpg, version) = match opts
        .resume
        .then(|| checkpoint::latest(&ckpt_dir))
        .transpose()?
    {
        Some(Some(path)) => {
            let (meta, ddpg) = checkpoint::load(&path, device)?;
            tracing::info!(path = %path.display(), step = meta.learner_step, "resuming learner");
            (ddpg, meta.weights_version)
        }
        Some(None) => {
            tracing::info!(dir = %ckpt_dir.display(), "no complete checkpoint to resume; starting fresh");
            (Ddpg::new(ddpg_cfg, device)?, 0)
        }
        None => (Ddpg::new(ddpg_cfg, device)?, 0),
    };
    tracing::info!(
        precision = ddpg.config().precision.name(),
        hidden = ?ddpg.config().hidden,
        device = %model::device_name(device),
        intra_op_threads = tch::get_num_threads(),
        "learner model ready"
    );
    let versions = VersionFile(opts.dir.join(VERSION_FILE));
    if opts.resume {
        // Above every version a previous process published, even one newer than the checkpoint
        // (actors and the evaluator hold those and take only higher ones).
        state.hub.continue_after(version.max(versions.read()));
    }
    if ddpg.step() > 0 {
        // A resumed learner publishes at once, so actors don't fall back to random actions.
        versions.record(state.hub.publish(ddpg.step(), ddpg.actor_bytes()?));
    }
    state.set_progress(|p| {
        p.learner_step = ddpg.step();
        p.target_updates = cfg.total_updates;
        p.finished = ddpg.step() >= cfg.total_updates;
    });

    let metrics = Metrics::open(&opts.dir, opts.events.as_deref())?;
    let (batch_tx, batch_rx) = mpsc::channel::<TransitionBatch>(cfg.prefetch);
    let (stop_tx, stop_rx) = watch::channel(false);
    let stop_flag = Arc::new(AtomicBool::new(false));
    let sampler = tokio::spawn(sample_loop(
        cfg.clone(),
        replay.clone(),
        batch_tx,
        stop_rx.clone(),
    ));
    let replay_stats = tokio::spawn(replay_stats_loop(
        cfg.table.clone(),
        replay,
        state.clone(),
        metrics.clone(),
        stop_rx,
    ));

    let update = {
        let (cfg, state, stop_flag) = (cfg.clone(), state.clone(), stop_flag.clone());
        let dir = opts.dir.clone();
        tokio::task::spawn_blocking(move || {
            update_loop(cfg, ddpg, batch_rx, state, &dir, metrics, &stop_flag)
        })
    };
    tokio::pin!(update);
    tokio::pin!(shutdown);
    let result = tokio::select! {
        r = &mut update => r,
        _ = &mut shutdown => {
            tracing::info!("learner stopping on shutdown; writing a final checkpoint");
            stop_flag.store(true, Ordering::SeqCst);
            let _ = stop_tx.send(true);
            update.await
        }
    };
    let _ = stop_tx.send(true);
    sampler.abort();
    replay_stats.abort();
    result.map_err(|e| LearnerError::Panicked(e.to_string()))?
}

/// Keeps a sample stream open and its batches queued. Reopens on deadline (the rate limiter held
/// the batch back, e.g. during warm-up) and on errors, with capped backoff for the latter.
/// The learner folder's record of the highest weights version it published (see
/// [`VersionFile`]).
pub const VERSION_FILE: &str = "weights_version";

/// `dir/weights_version`: rewritten (write, rename; no fsync: it has to survive the process, not
/// the machine) after each publication, read by a learner resumed in the same folder, which
/// then numbers its weights above it. A checkpoint's own version can be older: publications
/// happen more often than checkpoints.
struct VersionFile(PathBuf);

impl VersionFile {
    /// The recorded version; 0 if there is none (or it is unreadable, which a warning says).
    fn read(&self) -> u64 {
        match fs::read_to_string(&self.0) {
            Ok(text) => text.trim().parse().unwrap_or_else(|_| {
                tracing::warn!(path = %self.0.display(), "unreadable weights version record; ignoring it");
                0
            }),
            Err(_) => 0,
        }
    }

    fn record(&self, version: u64) {
        if let Err(e) = durable::write_atomic(&self.0, format!("{version}\n").as_bytes()) {
            tracing::warn!(path = %self.0.display(), error = %e, "cannot record the weights version");
        }
    }
}

async fn sample_loop(
    cfg: LearnerConfig,
    replay: ReplayClient,
    tx: mpsc::Sender<TransitionBatch>,
    mut stop: watch::Receiver<bool>,
) {
    let timeout = Duration::from_millis(cfg.sample_timeout_ms);
    let mut backoff = Backoff::new(BackoffConfig::default());
    let mut waits = 0u64;
    'outer: loop {
        if *stop.borrow() {
            return;
        }
        let mut stream = tokio::select! {
            s = replay.sample_stream(&cfg.table, cfg.batch_size, cfg.prefetch, timeout) => match s {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(error = %e, "cannot open a sample stream; retrying");
                    backoff.wait().await;
                    continue;
                }
            },
            _ = stop.changed() => return,
        };
        loop {
            let item = tokio::select! {
                item = stream.next() => item,
                _ = stop.changed() => return,
            };
            match item {
                None => continue 'outer,
                Some(Ok(batch)) => {
                    backoff.reset();
                    if tx.send(batch).await.is_err() {
                        return;
                    }
                }
                Some(Err(e)) if e.code() == Code::DeadlineExceeded => {
                    waits += 1;
                    if waits == 1 || waits.is_multiple_of(10) {
                        tracing::info!(
                            waits,
                            "waiting for the replay rate limiter (warm-up or actors behind)"
                        );
                    }
                    continue 'outer;
                }
                Some(Err(e)) => {
                    tracing::warn!(error = %e, "sample stream failed; reopening");
                    backoff.wait().await;
                    continue 'outer;
                }
            }
        }
    }
}

/// How often the learner records the replay table's counters in `metrics.jsonl`.
const REPLAY_STATS_EVERY: Duration = Duration::from_secs(10);

/// Appends `{"kind":"replay", …}` lines (the learner step, size, inserts real/hindsight, samples,
/// insert and sample rates since the last line, blocked time, limiter state) to `metrics.jsonl`
/// every [`REPLAY_STATS_EVERY`].
async fn replay_stats_loop(
    table: String,
    replay: ReplayClient,
    state: LearnerState,
    metrics: Metrics,
    mut stop: watch::Receiver<bool>,
) {
    let started = Instant::now();
    let mut tick = tokio::time::interval(REPLAY_STATS_EVERY);
    // (when, inserted, sampled) of the last line, per table.
    let mut last: std::collections::HashMap<String, (Instant, u64, u64)> = Default::default();
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => return,
        }
        let Ok(tables) = replay.info(Some(&table)).await else {
            continue;
        };
        let step = state.progress().learner_step;
        for t in tables {
            let rl = &t.rate_limiter;
            let inserted = t.inserted_real + t.inserted_hindsight;
            let now = Instant::now();
            let rates =
                last.insert(t.name.clone(), (now, inserted, t.sampled))
                    .map(|(then, i0, s0)| {
                        let dt = now.duration_since(then).as_secs_f64().max(1e-9);
                        (
                            inserted.saturating_sub(i0) as f64 / dt,
                            t.sampled.saturating_sub(s0) as f64 / dt,
                        )
                    });
            let mut line = serde_json::json!({
                "kind": "replay",
                "step": step,
                "wall_s": started.elapsed().as_secs_f64(),
                "table": t.name,
                "size": t.size,
                "inserted_real": t.inserted_real,
                "inserted_hindsight": t.inserted_hindsight,
                "sampled": t.sampled,
                "insert_blocked_s": t.insert_blocked_seconds,
                "sample_blocked_s": t.sample_blocked_seconds,
                "limiter_diff": rl.diff,
                "can_insert": rl.can_insert,
                "can_sample": rl.can_sample,
            });
            if let Some((inserts, samples)) = rates {
                line["inserts_per_s"] = inserts.into();
                line["samples_per_s"] = samples.into();
            }
            if let Err(e) = metrics.line(Some("replay"), step, &line) {
                tracing::warn!(error = %e, "cannot record the replay table's counters; stopping that");
                return;
            }
        }
    }
}

/// The fields of a `metrics.jsonl` line that are not scalars of the event files.
const NOT_SCALARS: &[&str] = &[
    "kind",
    "step",
    "wall_s",
    "table",
    "can_insert",
    "can_sample",
];

/// `metrics.jsonl` and its TensorBoard twin, shared by the update thread and the replay-stats
/// task (one lock: a line and its event are written together).
#[derive(Clone)]
struct Metrics(Arc<Mutex<MetricsFiles>>);

struct MetricsFiles {
    path: PathBuf,
    file: fs::File,
    events: Option<EventWriter>,
}

impl Metrics {
    fn open(dir: &Path, events: Option<&Path>) -> Result<Self, LearnerError> {
        let path = dir.join("metrics.jsonl");
        let file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(durable::io("open", &path))?;
        let events = events.map(EventWriter::open).transpose()?;
        Ok(Metrics(Arc::new(Mutex::new(MetricsFiles {
            path,
            file,
            events,
        }))))
    }

    /// Appends `v` as one line (one write: a kill leaves at most a torn last line) and, with a
    /// prefix, its numbers as `<prefix>/<field>` scalars at `step`.
    fn line(
        &self,
        prefix: Option<&str>,
        step: u64,
        v: &serde_json::Value,
    ) -> Result<(), LearnerError> {
        let mut m = self.0.lock().unwrap_or_else(|p| p.into_inner());
        let MetricsFiles { path, file, events } = &mut *m;
        file.write_all(format!("{v}\n").as_bytes())
            .map_err(durable::io("write", path))?;
        if let (Some(events), Some(prefix)) = (events, prefix) {
            let step = i64::try_from(step).unwrap_or(i64::MAX);
            events.write(
                step,
                &tensorboard::scalars_from_json(prefix, v, NOT_SCALARS),
            )?;
        }
        Ok(())
    }
}

/// The update thread's name (`/proc/…/comm`), by which `hwr bench system --in-process` tells the
/// learner's CPU time from the rest of the process.
pub const UPDATE_THREAD_NAME: &str = "hwr-learner";

fn update_loop(
    cfg: LearnerConfig,
    mut ddpg: Ddpg,
    mut rx: mpsc::Receiver<TransitionBatch>,
    state: LearnerState,
    dir: &Path,
    metrics: Metrics,
    stop: &AtomicBool,
) -> Result<LearnerSummary, LearnerError> {
    let _name = model::os::ThreadName::set(UPDATE_THREAD_NAME);
    // OpenMP's thread count is per thread: set where the updates run, not only where `run` was
    // called (a tokio worker). Without this the update thread of an in-process system (`hwr
    // train`, whose process has no OMP_NUM_THREADS) ran a team of every core whatever
    // `learner.threads` said.
    if let Some(n) = cfg.threads.resolve(ddpg.device()) {
        tch::set_num_threads(n);
    }
    let ckpt_dir = dir.join("checkpoints");
    let versions = VersionFile(dir.join(VERSION_FILE));
    let (obs_dim, act_dim) = (ddpg.config().obs_dim, ddpg.config().act_dim);
    let device = ddpg.device();
    let started = Instant::now();
    let start_step = ddpg.step();
    let mut window = (Instant::now(), ddpg.step());
    let mut last_ckpt = None;
    let mut last_published = 0;
    let write_ckpt = |ddpg: &Ddpg, version: u64| -> Result<PathBuf, LearnerError> {
        let meta = Meta {
            learner_step: ddpg.step(),
            weights_version: version,
        };
        Ok(checkpoint::write(
            &ckpt_dir,
            ddpg,
            &meta,
            cfg.keep_checkpoints,
        )?)
    };

    while ddpg.step() < cfg.total_updates && !stop.load(Ordering::SeqCst) {
        let Some(tb) = rx.blocking_recv() else { break };
        if tb.obs_dim != obs_dim || tb.act_dim != act_dim {
            return Err(LearnerError::Config(format!(
                "replay table holds obs_dim {} act_dim {}, the networks expect {obs_dim} and {act_dim}",
                tb.obs_dim, tb.act_dim
            )));
        }
        let batch = Batch::from_columns(
            Columns {
                obs: &tb.obs,
                action: &tb.action,
                reward: &tb.reward,
                next_obs: &tb.next_obs,
                terminal: &tb.terminal,
            },
            obs_dim,
            act_dim,
            device,
        )?;
        let m = ddpg.update(&batch)?;
        let step = m.step;
        if step.is_multiple_of(cfg.publish_every) {
            last_published = state.hub.publish(step, ddpg.actor_bytes()?);
            versions.record(last_published);
        }
        if step.is_multiple_of(cfg.metrics_every) {
            let (t0, s0) = window;
            let rate = (step - s0) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
            window = (Instant::now(), step);
            state.set_progress(|p| {
                p.learner_step = step;
                p.updates_per_s = rate;
                p.critic_loss = m.critic_loss;
                p.actor_loss = m.actor_loss;
                p.mean_q = m.mean_q;
            });
            let (actor_lr, critic_lr) = ddpg.config().learning_rates(step);
            metrics.line(
                Some("learner"),
                step,
                &serde_json::json!({
                    "kind": "update",
                    "step": step,
                    "wall_s": started.elapsed().as_secs_f64(),
                    "updates_per_s": rate,
                    "critic_loss": m.critic_loss,
                    "actor_loss": m.actor_loss,
                    "mean_q": m.mean_q,
                    "critic_grad_norm": m.critic_grad_norm,
                    "actor_grad_norm": m.actor_grad_norm,
                    "actor_lr": actor_lr,
                    "critic_lr": critic_lr,
                }),
            )?;
            tracing::debug!(
                step,
                rate,
                critic_loss = m.critic_loss,
                mean_q = m.mean_q,
                "learner"
            );
        } else {
            state.set_progress(|p| p.learner_step = step);
        }
        if cfg.checkpoint_every > 0 && step.is_multiple_of(cfg.checkpoint_every) {
            last_ckpt = Some(write_ckpt(&ddpg, state.hub.version())?);
        }
    }

    // Final weights and checkpoint, unless this exact state is already out.
    let step = ddpg.step();
    if step > 0
        && (last_published == 0 || state.hub.latest().is_none_or(|w| w.learner_step != step))
    {
        versions.record(state.hub.publish(step, ddpg.actor_bytes()?));
    }
    if step > start_step || last_ckpt.is_none() {
        last_ckpt = Some(write_ckpt(&ddpg, state.hub.version())?);
    }
    let finished = step >= cfg.total_updates;
    let elapsed = started.elapsed().as_secs_f64();
    let done = step - start_step;
    state.set_progress(|p| {
        p.learner_step = step;
        p.finished = finished;
    });
    // The run's average rate is not a point of the `learner/updates_per_s` curve.
    metrics.line(
        None,
        step,
        &serde_json::json!({
            "kind": "end",
            "step": step,
            "finished": finished,
            "wall_s": elapsed,
            "updates_per_s": done as f64 / elapsed.max(1e-9),
        }),
    )?;
    Ok(LearnerSummary {
        learner_step: step,
        weights_version: state.hub.version(),
        updates_this_run: done,
        elapsed_s: elapsed,
        updates_per_s: done as f64 / elapsed.max(1e-9),
        finished,
        last_checkpoint: last_ckpt,
    })
}
