//! What the roles as separate processes share: `hwr learner` (`learner.rs`), `hwr actor`
//! (`actor.rs`) and `hwr evaluate` (`evaluate.rs`) take these flag groups and start-up helpers
//! (`hwr status` in `status.rs` uses the client ones).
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

use anyhow::Context;
use clap::Args;
use hwr::ExperimentConfig;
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
    /// Serve gRPC health alone, in plaintext, on this address as well (for Kubernetes probes).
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
pub(crate) fn client_security(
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
pub(crate) async fn connect_peer(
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

/// A watch that turns true on the first SIGTERM or Ctrl-C (`transport::Shutdown`). Installed at
/// once, so a signal that arrives during start-up is not lost.
pub(crate) fn stop_on_signal() -> anyhow::Result<watch::Receiver<bool>> {
    Ok(transport::Shutdown::on_signals()
        .context("listening for SIGTERM and SIGINT")?
        .receiver())
}

/// Binds a listen flag, naming it on failure. (`transport::serve` prints the exposure warnings
/// when it starts.)
pub(crate) async fn bind(flag: &str, addr: &str) -> anyhow::Result<Listen> {
    let l = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {flag} {addr}"))?;
    let local: SocketAddr = l.local_addr().with_context(|| format!("{flag} {addr}"))?;
    tracing::info!(%local, "{flag} bound");
    Ok(Listen::Tcp(l))
}

/// A plaintext, health-only port (`--health-listen`), serving until `stop`.
pub(crate) async fn spawn_health(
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
