//! `hwr actor`: one actor process. How a run ends is in `roles.rs`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use hwr::ExperimentConfig;
use hwr::files::write_json;
use learner_client::LearnerClient;
use replay_client::ReplayClient;
use replay_server::config::parse_duration;
use tokio::sync::watch;

use crate::cmd::roles::{
    HealthFlag, PeerFlags, ProbePort, ReplayFlag, stop_on_signal, unless_stopped,
};

/// Flags of `hwr actor`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
An actor steps actor.envs environments with the newest policy plus exploration noise (random
unit actions until the first weights arrive), relabels finished episodes with actor.strategy and
streams the transitions to the replay server. It runs until SIGTERM/Ctrl-C (or
actor.max_env_steps real steps), then flushes what it sent and exits 0.

Seeds: --seed, else the config's seed + --id, else one from the OS (logged). Give every actor of
a run its own --id (or nothing, on Kubernetes).")]
pub struct ActorArgs {
    /// The experiment's TOML file (see configs/); every role of a run reads the same one.
    #[arg(long, value_name = "FILE.toml", env = "HWR_CONFIG_FILE")]
    pub config: PathBuf,
    #[command(flatten)]
    pub replay: ReplayFlag,
    /// The learner's URL (https:// for TLS).
    #[arg(
        long,
        value_name = "URL",
        env = "HWR_LEARNER",
        default_value = "http://127.0.0.1:50052"
    )]
    pub learner: String,
    #[command(flatten)]
    pub health: HealthFlag,
    /// This actor's number in the run (logs; seeds the actor as config seed + id).
    #[arg(long, value_name = "N", env = "HWR_ACTOR_ID")]
    pub id: Option<u64>,
    /// The actor's seed [default: config seed + --id, else from the OS].
    #[arg(long, value_name = "N", env = "HWR_ACTOR_SEED")]
    pub seed: Option<u64>,
    /// Override actor.envs.
    #[arg(long, value_name = "N")]
    pub envs: Option<usize>,
    /// Override actor.max_env_steps (0 = until stopped).
    #[arg(long, value_name = "N")]
    pub max_env_steps: Option<u64>,
    /// On exit, write the actor's summary (steps, episodes, acknowledged transitions) here as
    /// JSON; it is printed on stdout either way.
    #[arg(long, value_name = "FILE.json")]
    pub summary_out: Option<PathBuf>,
    /// Append a line `<writer> <batches> <transitions>` to this file each time the replay
    /// server's acknowledgements advance (cumulative counts of this process; batches is also
    /// the writer's last acknowledged sequence number). An audit trail that survives kill -9:
    /// `hwr cluster up` gives each actor one, and its chaos test checks that the replay server
    /// kept everything in it.
    #[arg(long, value_name = "FILE")]
    pub acks_out: Option<PathBuf>,
    /// Record the actor's metrics in this run folder every 10 s: a line in
    /// actors/actor-<id>.metrics.jsonl (env steps/s, training success since the last line,
    /// relabeled and skipped episodes, outcomes) and the same numbers as TensorBoard scalars in
    /// tb/actor-<id>/, keyed by env steps. `hwr cluster up` gives each actor its run folder.
    #[arg(long, value_name = "DIR")]
    pub run_dir: Option<PathBuf>,
    /// After SIGTERM/Ctrl-C, how long the actor may spend flushing unacknowledged batches (the
    /// replay server's rate limiter may hold them when the learner has stopped sampling) before
    /// it exits anyway; what was not acknowledged by then is not stored.
    #[arg(long, value_name = "DURATION", default_value = "5s", value_parser = parse_duration)]
    pub stop_grace: Duration,
    #[command(flatten)]
    pub peers: PeerFlags,
}

fn os_seed() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.finish()
}

pub fn run_actor(args: ActorArgs) -> anyhow::Result<()> {
    let mut cfg = ExperimentConfig::from_file(&args.config)?;
    if let Some(n) = args.envs {
        cfg.actor.envs = n;
    }
    if let Some(n) = args.max_env_steps {
        cfg.actor.max_env_steps = n;
    }
    cfg.validate()
        .map_err(anyhow::Error::msg)
        .context("--envs / --max-env-steps")?;
    let id = args.id.unwrap_or(0);
    let seed = match (args.seed, args.id) {
        (Some(s), _) => s,
        (None, Some(id)) => cfg.seed.wrapping_add(id),
        (None, None) => os_seed(),
    };
    let sec = args.peers.security()?;
    let encoder = cfg.load_encoder()?;
    hwr::runtime()?.block_on(async move {
        let stop = stop_on_signal()?;
        let probe = ProbePort::start(args.health.addr.as_deref(), stop.clone()).await?;
        let peers = async {
            let replay = args.peers.connect("--replay", &args.replay.url, &sec).await?;
            let learner = args.peers.connect("--learner", &args.learner, &sec).await?;
            anyhow::Ok((replay, learner))
        };
        let Some(peers) = unless_stopped(peers, &stop).await else {
            return Ok(());
        };
        let (replay, learner) = peers?;
        probe.serving().await;
        tracing::info!(id, seed, envs = cfg.actor.envs, strategy = %cfg.actor.strategy, "actor running");
        let (progress, watched) = watch::channel(actor::ActorProgress::default());
        let acks_task = match &args.acks_out {
            Some(path) => Some(tokio::spawn(log_acks(path.clone(), watched)?)),
            None => None,
        };
        let running = actor::run_actor(
            actor::ActorRun {
                cfg: cfg.actor.clone(),
                world: cfg.world.clone(),
                id,
                seed,
                cae: encoder,
                replay: ReplayClient::new(replay),
                learner: LearnerClient::new(learner),
                progress: Some(progress),
                run_dir: args.run_dir.clone(),
            },
            transport::triggered(stop.clone()),
        );
        let grace = args.stop_grace;
        let overdue = async {
            transport::triggered(stop.clone()).await;
            tokio::time::sleep(grace).await;
        };
        let summary = tokio::select! {
            r = running => r.context("the actor failed")?,
            _ = overdue => {
                tracing::warn!(id, ?grace, "still flushing after the stop grace (the replay server holds \
                    the inserts); exiting without the last acknowledgements");
                return Ok(());
            }
        };
        probe.close().await;
        tracing::info!(id, env_steps = summary.stats.env_steps, transitions_acked = summary.transitions_acked,
            reconnects = summary.reconnects, weights_version = summary.weights_version, "actor stopped");
        println!("{}", serde_json::to_string(&summary)?);
        if let Some(p) = &args.summary_out {
            write_json(p, &summary)?;
        }
        drop(stop);
        if let Some(t) = acks_task {
            // It ends when the progress sender (dropped with the actor) is gone.
            let _ = t.await;
        }
        Ok(())
    })
}

/// `--acks-out`: opens `path` for appending (an error here is the user's, reported at once) and
/// returns the task that appends a line whenever the acknowledged counts advance.
fn log_acks(
    path: PathBuf,
    mut progress: watch::Receiver<actor::ActorProgress>,
) -> anyhow::Result<impl std::future::Future<Output = ()>> {
    use std::io::Write;
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("--acks-out {}", path.display()))?;
    Ok(async move {
        let mut logged = 0;
        while progress.changed().await.is_ok() {
            let line = {
                let p = progress.borrow_and_update();
                (p.batches_acked > logged).then(|| {
                    logged = p.batches_acked;
                    format!("{} {} {}\n", p.writer, p.batches_acked, p.transitions_acked)
                })
            };
            // One write per line, unbuffered: a kill -9 leaves at most a torn last line.
            if let Some(line) = line
                && let Err(e) = file.write_all(line.as_bytes())
            {
                tracing::warn!(path = %path.display(), error = %e, "cannot append to --acks-out");
                return;
            }
        }
    })
}
