//! The roles as separate processes: `hwr learner`, `hwr actor`, `hwr evaluate` (online, following
//! a learner; or offline, on a checkpoint), and `hwr status` (a peek at a running replay server
//! and learner).
//!
//! Layout:
//! - the shared flag groups: [`ExperimentFlags`] (`--config`, `--run-dir`), [`ServerFlags`] /
//!   [`ClientFlags`] (token, TLS), [`ConnectFlags`] (how long to try a peer);
//! - one `run_*` function per role: load the experiment, connect the peers, serve (with an
//!   optional plaintext health port for Kubernetes probes), run the library loop, stop on
//!   SIGTERM/Ctrl-C;
//! - the evaluator writes `summary.json` ([`FinalEvaluation`]) when the final evaluation is done.
//!
//! How a run ends (what `hwr cluster up` and the Kubernetes manifests rely on):
//! - the learner does `learner.total_updates` updates, publishes its final weights, reports
//!   `finished`, and **keeps serving** (weights and status) until SIGTERM; it then exits 0;
//! - the evaluator sees `finished`, evaluates the final weights, writes `summary.json` and
//!   `evaluation.txt` in the run folder, prints the table and **exits 0**: that ends the run;
//! - actors run until SIGTERM (or `actor.max_env_steps`), then exit 0;
//! - any of them exits non-zero on an error (bad config, unreachable peer, …), with the reason on
//!   stderr.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use actor::SharedEncoder;
use anyhow::{Context, bail};
use clap::Args;
use env::Level;
use hwr::ExperimentConfig;
use hwr::files::{write_bytes, write_json};
use hwr::summary::{FinalEvaluation, SUMMARY_FILE};
use learner_client::LearnerClient;
use replay_client::ReplayClient;
use replay_server::config::parse_duration;
use serde::Serialize;
use tokio::sync::watch;
use tonic::service::Routes;
use tonic_health::ServingStatus;
use transport::{
    AuthChannel, ClientSecurity, ClientSecurityPaths, ConnectOptions, Listen, ServerSecurity,
    ServerSecurityPaths, Target,
};

/// The experiment file and the run folder.
#[derive(Args, Debug, Clone)]
pub struct ExperimentFlags {
    /// The experiment's TOML file (see configs/); every role of a run reads the same one.
    #[arg(long, value_name = "FILE.toml", env = "HWR_CONFIG_FILE")]
    pub config: PathBuf,
    /// The run folder [default: <runs_dir>/<name> from the config].
    #[arg(long, value_name = "DIR", env = "HWR_RUN_DIR")]
    pub run_dir: Option<PathBuf>,
}

impl ExperimentFlags {
    pub fn load(&self) -> anyhow::Result<(ExperimentConfig, PathBuf)> {
        let cfg = ExperimentConfig::from_file(&self.config)?;
        let dir = self.run_dir.clone().unwrap_or_else(|| cfg.run_dir());
        Ok((cfg, dir))
    }
}

/// Security of a role that serves.
#[derive(Args, Debug, Clone, Default)]
pub struct ServerFlags {
    /// File holding the bearer token every call must carry [else $HWR_TOKEN; neither: no token].
    #[arg(long, value_name = "FILE", env = "HWR_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// This server's TLS certificate chain (PEM); with --tls-key turns TLS on.
    #[arg(long, value_name = "PEM", env = "HWR_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
    /// This server's TLS private key (PEM).
    #[arg(long, value_name = "PEM", env = "HWR_TLS_KEY")]
    pub tls_key: Option<PathBuf>,
    /// Require client certificates signed by this CA (mTLS).
    #[arg(long, value_name = "PEM", env = "HWR_TLS_CLIENT_CA")]
    pub tls_client_ca: Option<PathBuf>,
}

impl ServerFlags {
    pub fn security(&self) -> anyhow::Result<ServerSecurity> {
        Ok(ServerSecurity::from_paths(&ServerSecurityPaths {
            tls_cert: self.tls_cert.clone(),
            tls_key: self.tls_key.clone(),
            tls_client_ca: self.tls_client_ca.clone(),
            token_file: self.token_file.clone(),
        })?)
    }
}

/// Security of a role's client side (`https://` peers need --tls-ca).
#[derive(Args, Debug, Clone, Default)]
pub struct ClientFlags {
    /// The CA that peers' certificates must chain to (PEM); needed for https:// peers.
    #[arg(long, value_name = "PEM", env = "HWR_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// The name peers' certificates must carry [default: the host of each peer URL].
    #[arg(long, value_name = "NAME", env = "HWR_TLS_DOMAIN")]
    pub tls_domain: Option<String>,
}

/// How long a role keeps trying to reach a peer at start-up.
#[derive(Args, Debug, Clone)]
pub struct ConnectFlags {
    /// Give up on a peer that can't be reached within this (e.g. 500ms, 30s, 2m).
    #[arg(long, value_name = "DURATION", env = "HWR_CONNECT_TIMEOUT", default_value = "60s",
          value_parser = parse_duration)]
    pub connect_timeout: Duration,
}

/// Client settings from the flags. A serving role passes its own certificate, which is then also
/// shown to peers that require client certificates (mTLS).
fn client_security(
    client: &ClientFlags,
    token_file: Option<&Path>,
    identity: Option<(&Path, &Path)>,
) -> anyhow::Result<ClientSecurity> {
    let (tls_cert, tls_key) = match (identity, &client.tls_ca) {
        (Some((c, k)), Some(_)) => (Some(c.to_path_buf()), Some(k.to_path_buf())),
        _ => (None, None),
    };
    Ok(ClientSecurity::from_paths(&ClientSecurityPaths {
        tls_ca: client.tls_ca.clone(),
        tls_domain: client.tls_domain.clone(),
        tls_cert,
        tls_key,
        token_file: token_file.map(Path::to_path_buf),
    })?)
}

/// Connects to `url` (the error names the flag the URL came from).
async fn connect_peer(
    what: &str,
    url: &str,
    security: &ClientSecurity,
    connect: &ConnectFlags,
) -> anyhow::Result<AuthChannel> {
    let opts = ConnectOptions {
        deadline: connect.connect_timeout,
        connect_timeout: connect.connect_timeout.min(Duration::from_secs(5)),
        ..ConnectOptions::default()
    };
    tracing::info!(peer = what, %url, "connecting");
    transport::connect(Target::url(url), security, opts)
        .await
        .with_context(|| format!("{what} {url}"))
}

pub(crate) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// A watch that turns true on the first SIGTERM or Ctrl-C (`transport::Shutdown`). Installed at
/// once, so a signal that arrives during start-up is not lost.
fn stop_on_signal() -> anyhow::Result<watch::Receiver<bool>> {
    Ok(transport::Shutdown::on_signals()
        .context("listening for SIGTERM and SIGINT")?
        .receiver())
}

/// Binds a listen flag, naming it on failure. (`transport::serve` prints the exposure warnings
/// when it starts.)
async fn bind(flag: &str, addr: &str) -> anyhow::Result<Listen> {
    let l = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {flag} {addr}"))?;
    let local: SocketAddr = l.local_addr().with_context(|| format!("{flag} {addr}"))?;
    tracing::info!(%local, "{flag} bound");
    Ok(Listen::Tcp(l))
}

/// Loads the experiment's CAE (`[cae] weights`) on the CPU, shared by the tasks of a process.
pub fn load_encoder(cfg: &ExperimentConfig) -> anyhow::Result<SharedEncoder> {
    actor::load_encoder(&cfg.cae.weights).with_context(|| {
        format!(
            "loading the CAE from {} (the config's [cae] weights; make one with `hwr cae train --out {}`)",
            cfg.cae.weights.display(),
            cfg.cae.weights.display()
        )
    })
}

/// A plaintext, health-only port (`--health-listen`), serving until `stop`.
async fn spawn_health(
    addr: Option<&str>,
    health: tonic_health::pb::health_server::HealthServer<
        impl tonic_health::pb::health_server::Health,
    >,
    stop: watch::Receiver<bool>,
) -> anyhow::Result<Option<tokio::task::JoinHandle<()>>> {
    let Some(addr) = addr else { return Ok(None) };
    let on = bind("--health-listen", addr).await?;
    Ok(Some(tokio::spawn(async move {
        if let Err(e) = transport::serve_health(health, on, transport::triggered(stop)).await {
            tracing::error!(error = %e, "health port failed");
        }
    })))
}

// ---------------------------------------------------------------------------------------------
// hwr learner

/// Flags of `hwr learner`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
The learner samples from the replay server, runs DDPG updates and serves WatchWeights, GetStatus
and ReportEvaluation. After learner.total_updates it publishes its final weights, reports
`finished` and keeps serving until SIGTERM/Ctrl-C, so that the evaluator and actors can still
fetch the final weights; then it writes a final checkpoint and exits 0.

Writes metrics.jsonl, checkpoints/step-*/ and learner.json (its summary) into --checkpoint-dir
(default <run-dir>/learner, as `hwr train` does).

Example:
  hwr learner --config configs/empty-sl.toml --listen 0.0.0.0:50052 \\
    --replay https://replay:50051 --tls-ca ca.pem --tls-cert learner.pem --tls-key learner.key \\
    --token-file token")]
pub struct LearnerArgs {
    #[command(flatten)]
    pub experiment: ExperimentFlags,
    /// Where to serve gRPC (WatchWeights, GetStatus, ReportEvaluation, health).
    #[arg(
        long,
        value_name = "ADDR",
        env = "HWR_LISTEN",
        default_value = "127.0.0.1:50052"
    )]
    pub listen: String,
    /// Also serve gRPC health alone, in plaintext, here (for Kubernetes probes).
    #[arg(long, value_name = "ADDR", env = "HWR_HEALTH_LISTEN")]
    pub health_listen: Option<String>,
    /// The replay server's URL (https:// for TLS).
    #[arg(
        long,
        value_name = "URL",
        env = "HWR_REPLAY",
        default_value = "http://127.0.0.1:50051"
    )]
    pub replay: String,
    /// The learner's state folder: metrics.jsonl, checkpoints/, learner.json
    /// [default: <run-dir>/learner].
    #[arg(long, value_name = "DIR", env = "HWR_CHECKPOINT_DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the newest complete checkpoint in the state folder, if there is one.
    #[arg(long, env = "HWR_RESUME")]
    pub resume: bool,
    /// Override learner.total_updates.
    #[arg(long, value_name = "N")]
    pub total_updates: Option<u64>,
    #[command(flatten)]
    pub server: ServerFlags,
    #[command(flatten)]
    pub client: ClientFlags,
    #[command(flatten)]
    pub connect: ConnectFlags,
}

pub fn run_learner(args: LearnerArgs) -> anyhow::Result<()> {
    let (mut cfg, run_dir) = args.experiment.load()?;
    if let Some(n) = args.total_updates {
        cfg.learner.total_updates = n;
        cfg.validate()
            .map_err(anyhow::Error::msg)
            .context("--total-updates")?;
    }
    let dir = args
        .checkpoint_dir
        .clone()
        .unwrap_or_else(|| run_dir.join("learner"));
    let server_sec = args.server.security()?;
    let identity = args
        .server
        .tls_cert
        .as_deref()
        .zip(args.server.tls_key.as_deref());
    let client_sec = client_security(&args.client, args.server.token_file.as_deref(), identity)?;
    runtime()?.block_on(async move {
        let stop = stop_on_signal()?;
        let on = bind("--listen", &args.listen).await?;
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter.set_service_status("", ServingStatus::NotServing).await;
        let health_task = spawn_health(args.health_listen.as_deref(), health.clone(), stop.clone()).await?;

        let replay = tokio::select! {
            r = connect_peer("--replay", &args.replay, &client_sec, &args.connect) => r?,
            _ = transport::triggered(stop.clone()) => return Ok(()),
        };
        let replay = ReplayClient::new(replay);

        let state = learner::LearnerState::new()
            .with_levels(cfg.eval.levels.iter().map(|l| l.name()));
        let svc = learner::service::server(state.clone());
        reporter.set_serving::<learner::service::Server>().await;
        let routes = Routes::new(health).add_service(svc);
        let (serve_stop_tx, serve_stop_rx) = watch::channel(false);
        let server = tokio::spawn({
            let rx = serve_stop_rx.clone();
            async move { transport::serve(routes, on, &server_sec, transport::triggered(rx)).await }
        });
        reporter.set_service_status("", ServingStatus::Serving).await;
        tracing::info!(dir = %dir.display(), total_updates = cfg.learner.total_updates, "learner running");

        let summary = learner::run(
            cfg.learner.clone(),
            cfg.ddpg.clone(),
            replay,
            state.clone(),
            learner::train::RunOptions { dir: dir.clone(), resume: args.resume },
            transport::triggered(stop.clone()),
        )
        .await;
        let summary = match summary {
            Ok(s) => s,
            Err(e) => {
                let _ = serve_stop_tx.send(true);
                state.close_streams();
                return Err(e).context("the learner failed");
            }
        };
        write_json(&dir.join("learner.json"), &summary)?;
        tracing::info!(step = summary.learner_step, updates_per_s = format!("{:.1}", summary.updates_per_s),
            finished = summary.finished, "learner done with its updates");
        if summary.finished && !*stop.borrow() {
            tracing::info!("final weights published; serving them until SIGTERM/Ctrl-C");
            transport::triggered(stop.clone()).await;
        }
        reporter.set_service_status("", ServingStatus::NotServing).await;
        state.close_streams();
        let _ = serve_stop_tx.send(true);
        match server.await {
            Ok(r) => r.context("serving the learner")?,
            Err(e) => bail!("the learner's server task failed: {e}"),
        }
        if let Some(h) = health_task {
            let _ = h.await;
        }
        Ok(())
    })
}

// ---------------------------------------------------------------------------------------------
// hwr actor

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
    /// The replay server's URL (https:// for TLS).
    #[arg(
        long,
        value_name = "URL",
        env = "HWR_REPLAY",
        default_value = "http://127.0.0.1:50051"
    )]
    pub replay: String,
    /// The learner's URL (https:// for TLS).
    #[arg(
        long,
        value_name = "URL",
        env = "HWR_LEARNER",
        default_value = "http://127.0.0.1:50052"
    )]
    pub learner: String,
    /// Serve gRPC health alone, in plaintext, here (for Kubernetes probes).
    #[arg(long, value_name = "ADDR", env = "HWR_HEALTH_LISTEN")]
    pub health_listen: Option<String>,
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
    /// After SIGTERM/Ctrl-C, how long the actor may spend flushing unacknowledged batches (the
    /// replay server's rate limiter may hold them when the learner has stopped sampling) before
    /// it exits anyway; what was not acknowledged by then is not stored.
    #[arg(long, value_name = "DURATION", default_value = "5s", value_parser = parse_duration)]
    pub stop_grace: Duration,
    /// File holding the bearer token [else $HWR_TOKEN].
    #[arg(long, value_name = "FILE", env = "HWR_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    #[command(flatten)]
    pub client: ClientFlags,
    /// Client certificate for servers that require mTLS (PEM).
    #[arg(long, value_name = "PEM", env = "HWR_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// Its private key (PEM).
    #[arg(long, value_name = "PEM", env = "HWR_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    #[command(flatten)]
    pub connect: ConnectFlags,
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
    let identity = args.tls_cert.as_deref().zip(args.tls_key.as_deref());
    let sec = client_security(&args.client, args.token_file.as_deref(), identity)?;
    let encoder = load_encoder(&cfg)?;
    runtime()?.block_on(async move {
        let stop = stop_on_signal()?;
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter.set_service_status("", ServingStatus::NotServing).await;
        let health_task = spawn_health(args.health_listen.as_deref(), health, stop.clone()).await?;
        let peers = async {
            let replay = connect_peer("--replay", &args.replay, &sec, &args.connect).await?;
            let learner = connect_peer("--learner", &args.learner, &sec, &args.connect).await?;
            anyhow::Ok((replay, learner))
        };
        let (replay, learner) = tokio::select! {
            p = peers => p?,
            _ = transport::triggered(stop.clone()) => return Ok(()),
        };
        reporter.set_service_status("", ServingStatus::Serving).await;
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
        reporter.set_service_status("", ServingStatus::NotServing).await;
        tracing::info!(id, env_steps = summary.stats.env_steps, transitions_acked = summary.transitions_acked,
            reconnects = summary.reconnects, weights_version = summary.weights_version, "actor stopped");
        println!("{}", serde_json::to_string(&summary)?);
        if let Some(p) = &args.summary_out {
            write_json(p, &summary)?;
        }
        drop(stop);
        if let Some(h) = health_task {
            h.abort();
        }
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

// ---------------------------------------------------------------------------------------------
// hwr evaluate

/// Flags of `hwr evaluate`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Two forms.

Online, the evaluator role of a run (--learner URL): follows the learner's weights, evaluates on
the test workspaces every eval.every_updates updates (appending to <run-dir>/evaluations.jsonl and
reporting to the learner), and when the learner reports `finished` evaluates the final weights
with eval.episodes per level, writes <run-dir>/summary.json and <run-dir>/evaluation.txt, prints
the table and exits 0 — which ends a `hwr cluster up` run.

Offline (--checkpoint DIR --level L): loads a learner checkpoint (a step-* folder, a checkpoints/
folder or a run folder: the newest complete checkpoint in it), runs --episodes deterministic
test episodes of level L (the same ones the run's evaluator used: eval.seed, world settings) and
prints the table (or one JSON object with --json).
Without --config it uses the config.toml of the run folder the checkpoint is in, if any.
--policy FILE instead of --checkpoint evaluates a shipped policy (results/<campaign>/<run>/
policy.safetensors), without a checkpoint folder; without --config it uses the config.toml
beside the file (or above it), if any. The same config and eval.seed give the same episodes as
the run's final evaluation.

The table and JSON split success by two straight-line tests: the report's clearance-box walk
(sl_box: the report's SL and No SL columns) and the straight policy under the collision rule
(sl_physical, ours). docs/levels.md describes the test episodes.

Examples:
  hwr evaluate --config configs/empty-sl.toml --learner https://learner:50052 --tls-ca ca.pem
  hwr evaluate --checkpoint runs/empty-sl --level medium --episodes 1000 --json \\
    --episodes-out medium.jsonl
  hwr evaluate --policy results/report/medium-rp/policy.safetensors --level hard \\
    --episodes 1000 --episodes-out hard.jsonl")]
pub struct EvaluateArgs {
    /// The experiment's TOML file [offline: default the checkpoint's run folder's config.toml].
    #[arg(long, value_name = "FILE.toml", env = "HWR_CONFIG_FILE")]
    pub config: Option<PathBuf>,
    /// The run folder [default: <runs_dir>/<name> from the config].
    #[arg(long, value_name = "DIR", env = "HWR_RUN_DIR")]
    pub run_dir: Option<PathBuf>,
    /// Online: the learner's URL (https:// for TLS).
    #[arg(
        long,
        value_name = "URL",
        env = "HWR_LEARNER",
        conflicts_with_all = ["checkpoint", "policy"],
        required_unless_present_any = ["checkpoint", "policy"]
    )]
    pub learner: Option<String>,
    /// Online: serve gRPC health alone, in plaintext, here (for Kubernetes probes).
    #[arg(long, value_name = "ADDR", env = "HWR_HEALTH_LISTEN")]
    pub health_listen: Option<String>,
    /// File holding the bearer token [else $HWR_TOKEN].
    #[arg(long, value_name = "FILE", env = "HWR_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    #[command(flatten)]
    pub client: ClientFlags,
    /// Client certificate for servers that require mTLS (PEM).
    #[arg(long, value_name = "PEM", env = "HWR_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// Its private key (PEM).
    #[arg(long, value_name = "PEM", env = "HWR_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    #[command(flatten)]
    pub connect: ConnectFlags,
    /// Offline: a learner checkpoint folder, a checkpoints/ folder or a run folder.
    #[arg(
        long,
        value_name = "DIR",
        requires = "level",
        conflicts_with = "policy"
    )]
    pub checkpoint: Option<PathBuf>,
    /// Offline: a policy file (`model::Policy` bytes, e.g. results/<campaign>/<run>/policy.safetensors).
    #[arg(long, value_name = "FILE", requires = "level")]
    pub policy: Option<PathBuf>,
    /// Offline: the level whose test episodes are evaluated (empty, easy, medium, hard).
    #[arg(long)]
    pub level: Option<Level>,
    /// Offline: episodes [default: eval.episodes from the config].
    #[arg(long, value_name = "N")]
    pub episodes: Option<usize>,
    /// Offline: write the evaluated episodes here (episode JSONL with the per-episode booleans
    /// sl_box and sl_physical, docs/episode-jsonl.md).
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes_out: Option<PathBuf>,
    /// Offline: print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run_evaluate(args: EvaluateArgs) -> anyhow::Result<()> {
    if args.checkpoint.is_some() || args.policy.is_some() {
        return offline(args);
    }
    let Some(config) = args.config.clone() else {
        bail!("the online evaluator needs --config FILE.toml (the experiment)");
    };
    let Some(url) = args.learner.clone() else {
        bail!("give --learner URL (online) or --checkpoint DIR --level L (offline)");
    };
    let flags = ExperimentFlags {
        config,
        run_dir: args.run_dir.clone(),
    };
    let (cfg, dir) = flags.load()?;
    let identity = args.tls_cert.as_deref().zip(args.tls_key.as_deref());
    let sec = client_security(&args.client, args.token_file.as_deref(), identity)?;
    let encoder = load_encoder(&cfg)?;
    let started = Instant::now();
    runtime()?.block_on(async move {
        let stop = stop_on_signal()?;
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter.set_service_status("", ServingStatus::NotServing).await;
        let health_task = spawn_health(args.health_listen.as_deref(), health, stop.clone()).await?;
        let learner = tokio::select! {
            r = connect_peer("--learner", &url, &sec, &args.connect) => r?,
            _ = transport::triggered(stop.clone()) => return Ok(()),
        };
        reporter.set_service_status("", ServingStatus::Serving).await;
        tracing::info!(dir = %dir.display(), levels = ?cfg.eval.levels, episodes = cfg.eval.episodes,
            every_updates = cfg.eval.every_updates, "evaluator running");
        let result = actor::run_evaluator(
            cfg.eval.clone(),
            cfg.world.clone(),
            encoder,
            LearnerClient::new(learner),
            dir.clone(),
            transport::triggered(stop.clone()),
        )
        .await
        .context("the evaluator failed")?;
        reporter.set_service_status("", ServingStatus::NotServing).await;
        if let Some(h) = health_task {
            h.abort();
        }
        let Some(e) = result else {
            tracing::info!("stopped before the final evaluation");
            return Ok(());
        };
        let summary = FinalEvaluation::new(&cfg.name, e, started.elapsed().as_secs_f64());
        let table = summary.table.clone();
        write_json(&dir.join(SUMMARY_FILE), &summary)?;
        write_bytes(&dir.join("evaluation.txt"), table.as_bytes())?;
        tracing::info!(path = %dir.join(SUMMARY_FILE).display(), step = summary.learner_step, "final evaluation written");
        println!("final evaluation at learner step {}:\n{table}", summary.learner_step);
        Ok(())
    })
}

/// A checkpoint folder from what the user pointed at.
fn resolve_checkpoint(p: &Path) -> anyhow::Result<PathBuf> {
    if p.join("DONE").is_file() {
        return Ok(p.to_path_buf());
    }
    for dir in [p.join("checkpoints"), p.to_path_buf()] {
        if let Some(c) = learner::checkpoint::latest(&dir)? {
            return Ok(c);
        }
    }
    if !p.exists() {
        bail!("--checkpoint {}: no such folder", p.display());
    }
    bail!(
        "--checkpoint {}: no complete learner checkpoint there (a step-*/ folder with DONE, \
         or checkpoints/ holding some)",
        p.display()
    )
}

#[derive(Serialize)]
struct OfflineResult<'a> {
    /// The checkpoint folder or the policy file evaluated.
    checkpoint: String,
    learner_step: u64,
    result: &'a actor::LevelResult,
    seconds: f64,
}

/// What an offline evaluation evaluates.
enum Offline {
    Checkpoint(PathBuf),
    Policy(PathBuf),
}

fn offline(args: EvaluateArgs) -> anyhow::Result<()> {
    let Some(level) = args.level else {
        bail!("--level is required with --checkpoint or --policy");
    };
    let source = match (&args.checkpoint, &args.policy) {
        (Some(c), None) => Offline::Checkpoint(resolve_checkpoint(c)?),
        (None, Some(p)) => {
            if !p.is_file() {
                bail!("--policy {}: no such file", p.display());
            }
            Offline::Policy(p.clone())
        }
        _ => bail!("give one of --checkpoint DIR and --policy FILE"),
    };
    let origin = match &source {
        Offline::Checkpoint(c) | Offline::Policy(c) => c.clone(),
    };
    let cfg = match &args.config {
        Some(p) => ExperimentConfig::from_file(p)?,
        None => match origin
            .ancestors()
            .skip(1)
            .map(|a| a.join("config.toml"))
            .find(|c| c.is_file())
        {
            Some(c) => {
                tracing::info!(config = %c.display(), "using the config beside it");
                ExperimentConfig::from_file(&c)?
            }
            None => {
                tracing::warn!(
                    "no --config and no config.toml beside or above it: using the defaults"
                );
                ExperimentConfig::default()
            }
        },
    };
    let episodes = args.episodes.unwrap_or(cfg.eval.episodes);
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if let Some(out) = &args.episodes_out
        && let Some(parent) = out.parent()
        && !parent.as_os_str().is_empty()
        && !parent.is_dir()
    {
        bail!(
            "--episodes-out {}: the folder {} does not exist",
            out.display(),
            parent.display()
        );
    }
    let started = Instant::now();
    let (policy, meta) = match &source {
        Offline::Checkpoint(ckpt) => {
            let (meta, ddpg) = learner::checkpoint::load(ckpt, model::Device::Cpu)
                .with_context(|| format!("loading the checkpoint {}", ckpt.display()))?;
            (ddpg.policy(model::Device::Cpu)?, meta)
        }
        Offline::Policy(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            let policy = model::Policy::from_bytes(&bytes, model::Device::Cpu)
                .with_context(|| format!("--policy {}: not policy weights", p.display()))?;
            let meta = learner::checkpoint::Meta {
                learner_step: policy.step(),
                weights_version: 0,
            };
            (policy, meta)
        }
    };
    let ckpt = origin;
    let encoder = load_encoder(&cfg)?;
    let test = cfg.world.test_level(level);
    let latents = actor::Latents::for_buffer(encoder, test.bases())?;
    tracing::info!(source = %ckpt.display(), step = meta.learner_step, %level, episodes, "evaluating");
    let (result, eps) = actor::evaluate_level(
        &policy,
        &test,
        &latents,
        episodes,
        cfg.eval.parallel_envs,
        cfg.eval.seed,
    )?;
    if let Some(out) = &args.episodes_out {
        use std::io::Write;
        let f =
            std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?;
        let mut w = std::io::BufWriter::new(f);
        for ep in &eps {
            serde_json::to_writer(&mut w, ep)?;
            w.write_all(b"\n")?;
        }
        w.flush()
            .with_context(|| format!("writing {}", out.display()))?;
        tracing::info!(out = %out.display(), episodes = eps.len(), "episodes written");
    }
    let seconds = started.elapsed().as_secs_f64();
    if args.json {
        return crate::cmd::print_json(&OfflineResult {
            checkpoint: ckpt.display().to_string(),
            learner_step: meta.learner_step,
            result: &result,
            seconds,
        });
    }
    let e = actor::Evaluation {
        learner_step: meta.learner_step,
        weights_version: meta.weights_version,
        levels: vec![result],
        is_final: false,
    };
    println!(
        "{} {} (learner step {}), test episodes:",
        if args.policy.is_some() {
            "policy"
        } else {
            "checkpoint"
        },
        ckpt.display(),
        meta.learner_step
    );
    print!("{}", e.table());
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// hwr status

/// Flags of `hwr status`.
#[derive(Args, Debug)]
pub struct StatusArgs {
    /// The replay server's URL; its tables' counters (Info).
    #[arg(long, value_name = "URL", env = "HWR_REPLAY")]
    pub replay: Option<String>,
    /// The learner's URL; its step, progress and latest evaluation (GetStatus).
    #[arg(long, value_name = "URL", env = "HWR_LEARNER")]
    pub learner: Option<String>,
    /// File holding the bearer token [else $HWR_TOKEN].
    #[arg(long, value_name = "FILE", env = "HWR_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    #[command(flatten)]
    pub client: ClientFlags,
    #[command(flatten)]
    pub connect: ConnectFlags,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize, Default)]
struct StatusOut {
    #[serde(skip_serializing_if = "Option::is_none")]
    replay: Option<Vec<TableOut>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    learner: Option<LearnerOut>,
}

#[derive(Serialize)]
struct TableOut {
    name: String,
    size: u64,
    capacity: u64,
    inserted_real: u64,
    inserted_hindsight: u64,
    sampled: u64,
}

#[derive(Serialize)]
struct LearnerOut {
    learner_step: u64,
    target_updates: u64,
    weights_version: u64,
    finished: bool,
    updates_per_s: f64,
    latest_success: Option<Vec<(String, f64)>>,
}

pub fn run_status(args: StatusArgs) -> anyhow::Result<()> {
    if args.replay.is_none() && args.learner.is_none() {
        bail!("give --replay URL and/or --learner URL");
    }
    let sec = client_security(&args.client, args.token_file.as_deref(), None)?;
    let out = runtime()?.block_on(async {
        let mut out = StatusOut::default();
        if let Some(url) = &args.replay {
            let ch = connect_peer("--replay", url, &sec, &args.connect).await?;
            let tables = ReplayClient::new(ch)
                .info(None)
                .await
                .with_context(|| format!("Info from {url}"))?;
            out.replay = Some(
                tables
                    .into_iter()
                    .map(|t| TableOut {
                        name: t.name,
                        size: t.size,
                        capacity: t.capacity,
                        inserted_real: t.inserted_real,
                        inserted_hindsight: t.inserted_hindsight,
                        sampled: t.sampled,
                    })
                    .collect(),
            );
        }
        if let Some(url) = &args.learner {
            let ch = connect_peer("--learner", url, &sec, &args.connect).await?;
            let s = LearnerClient::new(ch)
                .status()
                .await
                .with_context(|| format!("GetStatus from {url}"))?;
            out.learner = Some(LearnerOut {
                learner_step: s.learner_step,
                target_updates: s.target_updates,
                weights_version: s.weights_version,
                finished: s.finished,
                updates_per_s: s.updates_per_s,
                latest_success: s
                    .latest_evaluation
                    .map(|e| e.levels.into_iter().map(|l| (l.level, l.success)).collect()),
            });
        }
        anyhow::Ok(out)
    })?;
    if args.json {
        return crate::cmd::print_json(&out);
    }
    if let Some(tables) = &out.replay {
        for t in tables {
            println!(
                "replay table {}: {} / {} stored, {} real + {} hindsight inserted, {} sampled",
                t.name, t.size, t.capacity, t.inserted_real, t.inserted_hindsight, t.sampled
            );
        }
    }
    if let Some(l) = &out.learner {
        println!(
            "learner: step {} / {}{}, weights v{}, {:.1} updates/s",
            l.learner_step,
            l.target_updates,
            if l.finished { " (finished)" } else { "" },
            l.weights_version,
            l.updates_per_s
        );
        if let Some(s) = &l.latest_success {
            let parts: Vec<String> = s
                .iter()
                .map(|(n, v)| format!("{n} {:.1}%", 100.0 * v))
                .collect();
            println!("latest evaluation: {}", parts.join(", "));
        }
    }
    Ok(())
}
