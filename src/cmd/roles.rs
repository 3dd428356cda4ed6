//! The roles as separate processes: `hwr learner` and `hwr actor` here, `hwr evaluate` in
//! `evaluate.rs`, and the flag groups and start-up helpers all three share (`hwr status` in
//! `status.rs` uses the client ones).
//!
//! Layout:
//! - the shared flag groups: [`ExperimentFlags`] (`--config`, `--run-dir`), [`ServerFlags`] /
//!   [`ClientFlags`] (token, TLS), [`ConnectFlags`] (how long to try a peer);
//! - one `run_*` function per role: load the experiment, connect the peers, serve (with an
//!   optional plaintext health port for Kubernetes probes), run the library loop, stop on
//!   SIGTERM/Ctrl-C;
//! - the evaluator writes `summary.json` (`hwr::summary::FinalEvaluation`) when the final
//!   evaluation is done.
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
use std::time::Duration;

use actor::SharedEncoder;
use anyhow::{Context, bail};
use clap::Args;
use hwr::ExperimentConfig;
use hwr::files::write_json;
use learner_client::LearnerClient;
use replay_client::ReplayClient;
use replay_server::config::parse_duration;
use tokio::sync::watch;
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

/// Where the replay server is (`hwr learner`, `hwr actor`).
#[derive(Args, Debug, Clone)]
pub struct ReplayFlag {
    /// The replay server's URL (https:// for TLS).
    #[arg(
        long = "replay",
        value_name = "URL",
        env = "HWR_REPLAY",
        default_value = "http://127.0.0.1:50051"
    )]
    pub url: String,
}

/// A role's plaintext health-only port (`hwr learner`, `hwr actor`, `hwr evaluate`).
#[derive(Args, Debug, Clone, Default)]
pub struct HealthFlag {
    /// Serve gRPC health alone, in plaintext, here, too (for Kubernetes probes).
    #[arg(long = "health-listen", value_name = "ADDR", env = "HWR_HEALTH_LISTEN")]
    pub addr: Option<String>,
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

/// A client role's security and patience with its peers (`hwr actor`, `hwr evaluate`, `hwr
/// status`): the token, TLS to the peers and the certificate shown to servers that require mTLS,
/// and how long to keep trying a peer at start-up.
#[derive(Args, Debug, Clone)]
pub struct PeerFlags {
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

impl PeerFlags {
    pub fn security(&self) -> anyhow::Result<ClientSecurity> {
        let identity = self.tls_cert.as_deref().zip(self.tls_key.as_deref());
        client_security(&self.client, self.token_file.as_deref(), identity)
    }

    /// Connects to the peer `url` (the error names the flag `what` it came from).
    pub async fn connect(
        &self,
        what: &str,
        url: &str,
        security: &ClientSecurity,
    ) -> anyhow::Result<AuthChannel> {
        connect_peer(what, url, security, &self.connect).await
    }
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
pub(crate) fn stop_on_signal() -> anyhow::Result<watch::Receiver<bool>> {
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

/// The health of a role that serves nothing else (`hwr actor`, `hwr evaluate`), on its
/// optional plaintext port (`--health-listen`, for Kubernetes probes): NOT_SERVING until the
/// role has reached its peers ([`serving`](Self::serving)) and again once it stops.
pub(crate) struct ProbePort {
    reporter: tonic_health::server::HealthReporter,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl ProbePort {
    pub(crate) async fn start(
        addr: Option<&str>,
        stop: watch::Receiver<bool>,
    ) -> anyhow::Result<Self> {
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter
            .set_service_status("", ServingStatus::NotServing)
            .await;
        let task = spawn_health(addr, health, stop).await?;
        Ok(ProbePort { reporter, task })
    }

    pub(crate) async fn serving(&self) {
        self.reporter
            .set_service_status("", ServingStatus::Serving)
            .await;
    }

    /// NOT_SERVING, then the port closes.
    pub(crate) async fn close(self) {
        self.reporter
            .set_service_status("", ServingStatus::NotServing)
            .await;
        if let Some(t) = self.task {
            t.abort();
        }
    }
}

/// Runs `f` unless `stop` turns true first (then `None`): a role that is told to stop while it
/// is still reaching its peers exits 0 at once.
pub(crate) async fn unless_stopped<T>(
    f: impl std::future::Future<Output = T>,
    stop: &watch::Receiver<bool>,
) -> Option<T> {
    tokio::select! {
        r = f => Some(r),
        _ = transport::triggered(stop.clone()) => None,
    }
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
    #[command(flatten)]
    pub health: HealthFlag,
    #[command(flatten)]
    pub replay: ReplayFlag,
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
        let state = learner::LearnerState::new()
            .with_levels(cfg.eval.levels.iter().map(|l| l.name()));
        let endpoint = std::sync::Arc::new(learner::LearnerEndpoint::new(state.clone()).await);
        let health_task =
            spawn_health(args.health.addr.as_deref(), endpoint.health_service(), stop.clone()).await?;
        let (serve_stop_tx, serve_stop_rx) = watch::channel(false);
        let server = tokio::spawn({
            let (endpoint, rx) = (endpoint.clone(), serve_stop_rx);
            async move { endpoint.serve(on, &server_sec, transport::triggered(rx)).await }
        });

        let connecting = connect_peer("--replay", &args.replay.url, &client_sec, &args.connect);
        let Some(replay) = unless_stopped(connecting, &stop).await else {
            return Ok(());
        };
        let replay = replay?;
        let replay = ReplayClient::new(replay);
        endpoint.ready().await;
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
    let encoder = load_encoder(&cfg)?;
    runtime()?.block_on(async move {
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
