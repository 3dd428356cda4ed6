//! `hwr replay-server`: the replay service (`hwr bench replay`, its throughput over loopback, is
//! in `replay_bench.rs`).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use replay_server::config::parse_duration;
use replay_server::{ReplayConfig, ReplayServer, TableConfig};

use crate::cmd::roles::spawn_health;

/// Flags of `hwr replay-server`. Each has a TOML twin (same name, `_` for `-`) in the config
/// file's `[replay]` section; table flags have twins in `[[replay.tables]]`. Flags win.
#[derive(Args, Debug, Default)]
#[command(after_long_help = "\
TOML example (a [replay] section of an experiment file, or a file of only its contents):

  [replay]
  listen = \"0.0.0.0:50051\"
  metrics_listen = \"0.0.0.0:9464\"
  checkpoint_dir = \"runs/replay\"
  checkpoint_every = \"10m\"
  wal = true
  [[replay.tables]]
  name = \"transitions\"
  obs_dim = 20
  act_dim = 2
  capacity = 1000000
  rate_limiter = { samples_per_insert = 256, min_size_to_sample = 10000 }

Shutdown (SIGTERM or Ctrl-C): stop accepting, finish in-flight batches, write a final checkpoint.
On start the newest complete checkpoint in --checkpoint-dir is restored (incomplete ones are
skipped with a warning), then the write-ahead log after it is replayed.

Durability: with --checkpoint-dir and the log on (the default), a batch is acknowledged only once
its log record is fsynced, so every acknowledged batch survives a crash (SIGKILL, power loss).
With --no-wal, batches acknowledged since the newest checkpoint are lost on a crash.")]
pub struct ReplayServerArgs {
    /// TOML configuration file.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Print the effective configuration as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// gRPC listen address [default: 127.0.0.1:50051].
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<String>,
    /// Prometheus metrics at http://ADDR/metrics; "" disables [default: 127.0.0.1:9464].
    #[arg(long, value_name = "ADDR")]
    pub metrics_listen: Option<String>,
    /// Largest gRPC message, bytes; larger inserts get RESOURCE_EXHAUSTED [default: 4194304].
    #[arg(long, value_name = "BYTES")]
    pub max_message_bytes: Option<usize>,
    /// Longest any call waits on a rate limiter, whatever the client asks [default: 30s].
    #[arg(long, value_name = "DURATION", value_parser = parse_duration)]
    pub max_wait: Option<Duration>,
    /// Checkpoint folder; restored from on start. Without it nothing is checkpointed.
    #[arg(long, value_name = "DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Write a checkpoint this often, e.g. 10m (needs --checkpoint-dir).
    #[arg(long, value_name = "DURATION", value_parser = parse_duration)]
    pub checkpoint_every: Option<Duration>,
    /// Complete checkpoints to keep [default: 2].
    #[arg(long, value_name = "N")]
    pub checkpoint_keep: Option<usize>,
    /// Rows copied per checkpoint step; bounds checkpoint memory [default: 16384].
    #[arg(long, value_name = "ROWS")]
    pub checkpoint_chunk_rows: Option<usize>,
    /// On shutdown, how long to wait for in-flight calls [default: 10s].
    #[arg(long, value_name = "DURATION", value_parser = parse_duration)]
    pub shutdown_grace: Option<Duration>,
    /// No write-ahead log: faster acknowledgements, but a crash loses every batch acknowledged
    /// since the newest checkpoint. TOML: wal = false.
    #[arg(long)]
    pub no_wal: bool,
    /// Checkpoint (truncating the log) once the log has grown this many bytes [default: 1073741824].
    #[arg(long, value_name = "BYTES")]
    pub wal_checkpoint_bytes: Option<u64>,
    #[command(flatten)]
    pub health: crate::cmd::roles::HealthFlag,
    /// Token and TLS (--token-file / $HWR_TOKEN, --tls-cert, --tls-key, --tls-client-ca).
    #[command(flatten)]
    pub security: crate::cmd::roles::ServerFlags,
    #[command(flatten)]
    pub table: TableFlags,
}

/// Table flags: they apply to the table named by --table, or to the only table.
#[derive(Args, Debug, Default)]
pub struct TableFlags {
    /// Table the flags below apply to; renames the only table if none has this name
    /// [default: transitions].
    #[arg(long, value_name = "NAME")]
    pub table: Option<String>,
    /// Observation size [default: 20].
    #[arg(long)]
    pub obs_dim: Option<usize>,
    /// Action size [default: 2].
    #[arg(long)]
    pub act_dim: Option<usize>,
    /// Transitions held, FIFO eviction [default: 1000000].
    #[arg(long)]
    pub capacity: Option<usize>,
    /// Seed of the uniform selector [default: from the OS].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Sampled transitions per real inserted transition [default: 256].
    #[arg(long)]
    pub samples_per_insert: Option<f64>,
    /// Real transitions inserted before sampling starts [default: 10000].
    #[arg(long)]
    pub min_size_to_sample: Option<u64>,
    /// Slack around the target ratio, in sampled transitions [default: 1000 x samples_per_insert].
    #[arg(long)]
    pub error_buffer: Option<f64>,
    /// No sample/insert ratio (min_size_to_sample still applies). TOML: rate_limiter.enabled = false.
    #[arg(long)]
    pub no_rate_limit: bool,
}

impl TableFlags {
    fn any(&self) -> bool {
        self.obs_dim.is_some()
            || self.act_dim.is_some()
            || self.capacity.is_some()
            || self.seed.is_some()
            || self.samples_per_insert.is_some()
            || self.min_size_to_sample.is_some()
            || self.error_buffer.is_some()
            || self.no_rate_limit
    }

    fn apply(&self, tables: &mut [TableConfig]) -> anyhow::Result<()> {
        if self.table.is_none() && !self.any() {
            return Ok(());
        }
        let idx = match &self.table {
            Some(name) => match tables.iter().position(|t| &t.name == name) {
                Some(i) => i,
                None if tables.len() == 1 => {
                    tables[0].name = name.clone();
                    0
                }
                None => bail!("--table {name}: no such table in the configuration"),
            },
            None if tables.len() == 1 => 0,
            None => bail!(
                "table flags given but the configuration has several tables: name one with --table"
            ),
        };
        let t = &mut tables[idx];
        if let Some(v) = self.obs_dim {
            t.obs_dim = v;
        }
        if let Some(v) = self.act_dim {
            t.act_dim = v;
        }
        if let Some(v) = self.capacity {
            t.capacity = v;
        }
        if self.seed.is_some() {
            t.seed = self.seed;
        }
        let l = &mut t.rate_limiter;
        if let Some(v) = self.samples_per_insert {
            l.samples_per_insert = v;
        }
        if let Some(v) = self.min_size_to_sample {
            l.min_size_to_sample = v;
        }
        if self.error_buffer.is_some() {
            l.error_buffer = self.error_buffer;
        }
        if self.no_rate_limit {
            l.enabled = false;
        }
        Ok(())
    }
}

impl ReplayServerArgs {
    /// The file (or defaults), then the flags.
    pub fn resolve(&self) -> anyhow::Result<ReplayConfig> {
        let mut cfg = match &self.config {
            Some(p) => ReplayConfig::from_toml_file(p)?,
            None => ReplayConfig::default(),
        };
        if let Some(v) = &self.listen {
            cfg.listen = v.clone();
        }
        if let Some(v) = &self.metrics_listen {
            cfg.metrics_listen = v.clone();
        }
        if let Some(v) = self.max_message_bytes {
            cfg.max_message_bytes = v;
        }
        if let Some(v) = self.max_wait {
            cfg.max_wait = v;
        }
        if self.checkpoint_dir.is_some() {
            cfg.checkpoint_dir = self.checkpoint_dir.clone();
        }
        if self.checkpoint_every.is_some() {
            cfg.checkpoint_every = self.checkpoint_every;
        }
        if let Some(v) = self.checkpoint_keep {
            cfg.checkpoint_keep = v;
        }
        if let Some(v) = self.checkpoint_chunk_rows {
            cfg.checkpoint_chunk_rows = v;
        }
        if let Some(v) = self.shutdown_grace {
            cfg.shutdown_grace = v;
        }
        if self.no_wal {
            cfg.wal = false;
        }
        if let Some(v) = self.wal_checkpoint_bytes {
            cfg.wal_checkpoint_bytes = v;
        }
        self.table.apply(&mut cfg.tables)?;
        cfg.validate()?;
        Ok(cfg)
    }
}

pub fn run_server(args: ReplayServerArgs) -> anyhow::Result<()> {
    let cfg = args.resolve()?;
    if args.print_config {
        print!(
            "{}",
            toml::to_string(&toml::Table::from_iter([(
                "replay".to_string(),
                toml::Value::try_from(&cfg)?
            )]))?
        );
        return Ok(());
    }
    let security = args.security.security()?;
    hwr::runtime()?.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&cfg.listen)
            .await
            .with_context(|| format!("binding --listen {}", cfg.listen))?;
        let metrics = if cfg.metrics_listen.is_empty() {
            None
        } else {
            Some(
                tokio::net::TcpListener::bind(&cfg.metrics_listen)
                    .await
                    .with_context(|| format!("binding --metrics-listen {}", cfg.metrics_listen))?,
            )
        };
        let server = Arc::new(ReplayServer::new(cfg.clone()).await?);
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        if let Some(m) = metrics {
            tracing::info!(addr = %m.local_addr()?, "metrics at http://{}/metrics", m.local_addr()?);
            let mut rx = stop_rx.clone();
            tokio::spawn(replay_server::metrics::serve_metrics(server.clone(), m, async move {
                let _ = rx.wait_for(|s| *s).await;
            }));
        }
        tracing::info!(addr = %listener.local_addr()?, tables = cfg.tables.len(), "replay server listening");
        let health_task =
            spawn_health(args.health.addr.as_deref(), server.health_service(), stop_rx.clone()).await?;
        // The one serve path (token, TLS, the non-loopback warning, the HTTP/2 windows); on
        // SIGTERM/Ctrl-C health goes NOT_SERVING, streams end, in-flight calls drain and the final
        // checkpoint is written.
        let signal = transport::termination_signal().context("listening for SIGTERM and SIGINT")?;
        let done = server
            .serve(listener.into(), &security, async move {
                let got = signal.await;
                tracing::info!("{} received; stopping", got.name());
                let _ = stop_tx.send(true);
            })
            .await?;
        if let Some(w) = done {
            tracing::info!(path = %w.path.display(), transitions = w.transitions, "final checkpoint written");
        }
        if let Some(h) = health_task {
            h.await.context("the health port's task")?;
        }
        drop(stop_rx);
        Ok(())
    })
}
