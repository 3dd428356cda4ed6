//! The server: tables restored from the newest checkpoint, the gRPC routes (replay + health), the
//! periodic checkpoint task, and graceful shutdown.
//!
//! Shutdown, in order: refuse new calls and mark health NOT_SERVING; end insert streams after the
//! batch they are storing (a batch still waiting on the rate limiter is refused, unacknowledged);
//! wait for in-flight calls (up to `shutdown_grace`); write a final checkpoint.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use proto::replay::v1::replay_service_server::ReplayServiceServer;
use tonic::service::Routes;
use tonic_health::server::HealthReporter;

use crate::ServerError;
use crate::checkpoint::{self, Checkpointer, Written};
use crate::config::ReplayConfig;
use crate::service::ReplayServiceImpl;
use crate::state::Core;
use crate::table::Table;
use crate::wal::{Wal, WalError};

/// The write-ahead log's folder inside the checkpoint dir.
pub const WAL_DIR: &str = "wal";

/// Replays the log in `dir` into `tables` (skipping records below `wal_from`, which the restored
/// checkpoint holds, and records each table already has) and opens it for appending.
pub(crate) fn recover(
    dir: &std::path::Path,
    tables: &[Table],
    wal_from: Option<u64>,
    checkpoint_bytes: u64,
) -> Result<(Wal, crate::wal::Recovery), WalError> {
    let from = wal_from.unwrap_or(0);
    let min_next = tables
        .iter()
        .filter_map(|t| t.lock().last_lsn)
        .map(|l| l + 1)
        .fold(from, u64::max);
    let mut applied = 0u64;
    let mut unknown = std::collections::BTreeSet::new();
    let (wal, rec) = Wal::open(dir, min_next, checkpoint_bytes, |r| {
        if r.lsn < from {
            return Ok(());
        }
        let Some(t) = tables.iter().find(|t| t.name() == r.table) else {
            unknown.insert(r.table.clone());
            return Ok(());
        };
        if t.replay(&r).map_err(|e| WalError::Invalid {
            path: dir.to_owned(),
            reason: format!("record {}: {e}", r.lsn),
        })? {
            applied += 1;
        }
        Ok(())
    })?;
    for name in unknown {
        tracing::warn!(table = %name, "the write-ahead log has records of a table that is not configured; dropping them");
    }
    if let Some(first) = rec.first_lsn
        && first > from
    {
        tracing::error!(
            first_lsn = first,
            checkpoint_covers_below = from,
            "the write-ahead log starts after what the restored checkpoint holds: records {from}..{first} \
             are lost (they were in a newer checkpoint that could not be restored)"
        );
    }
    tracing::info!(
        segments = rec.segments,
        records = rec.records,
        applied,
        cut_bytes = rec.cut_bytes,
        next_lsn = rec.next_lsn,
        "write-ahead log recovered"
    );
    Ok((wal, rec))
}

/// With the log off, a log holding records would be silently ignored: refuse instead.
fn refuse_stale_log(dir: &std::path::Path) -> Result<(), ServerError> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let holding = entries
        .flatten()
        .any(|e| e.metadata().map(|m| m.len() > 0).unwrap_or(true));
    if holding {
        return Err(ServerError::StaleLog(dir.to_owned()));
    }
    Ok(())
}

/// How long a failed log waits between checkpoints that would reset it.
const WAL_RETRY: Duration = Duration::from_secs(5);

/// Writes a checkpoint every `checkpoint_every` (if something changed), whenever the log grew
/// past `wal_checkpoint_bytes`, and, after a log failure, every [`WAL_RETRY`] until one succeeds
/// (which restarts the log).
async fn checkpoint_task(core: Arc<Core>) {
    let closing = core.closing();
    let every = core.cfg.checkpoint_every;
    let mut tick = every.map(|e| {
        let mut t = tokio::time::interval_at(tokio::time::Instant::now() + e, e);
        t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        t
    });
    // Starting state is either empty or the restored checkpoint plus the log.
    let mut last = Some(core.fingerprint());
    loop {
        let ticked = async {
            match tick.as_mut() {
                Some(t) => {
                    t.tick().await;
                }
                None => std::future::pending().await,
            }
        };
        let wal_wants = async {
            match &core.wal {
                Some(w) => w.wants_checkpoint().await,
                None => std::future::pending().await,
            }
        };
        let forced = tokio::select! {
            _ = transport::triggered(closing.clone()) => break,
            _ = ticked => false,
            _ = wal_wants => true,
        };
        // Nothing inserted or sampled since the last one: nothing to write.
        let now = core.fingerprint();
        if !forced && last.as_ref() == Some(&now) {
            continue;
        }
        loop {
            match core.checkpoint().await {
                Ok(w) => {
                    last = Some(w.fingerprint);
                    break;
                }
                Err(e) => tracing::error!(error = %e, "periodic checkpoint failed"),
            }
            if !core.wal.as_ref().is_some_and(|w| w.is_failed()) {
                break;
            }
            tokio::select! {
                _ = transport::triggered(closing.clone()) => return,
                _ = tokio::time::sleep(WAL_RETRY) => {}
            }
        }
    }
}

/// The replay service, ready to mount. Must be created inside a Tokio runtime.
pub struct ReplayServer {
    core: Arc<Core>,
    routes: Routes,
    health: HealthReporter,
}

impl ReplayServer {
    /// Validates `cfg`, restores the newest complete checkpoint from `cfg.checkpoint_dir` (skipping
    /// incomplete ones with a warning), and starts the periodic checkpoint task.
    pub async fn new(cfg: ReplayConfig) -> Result<Self, ServerError> {
        cfg.validate()?;
        let mut tables: Vec<Arc<Table>> = Vec::with_capacity(cfg.tables.len());
        let mut checkpointer = None;
        let mut wal_handle: Option<Arc<Wal>> = None;
        if let Some(dir) = cfg.checkpoint_dir.clone() {
            let configs = cfg.tables.clone();
            let chunk = cfg.checkpoint_chunk_rows;
            let dir2 = dir.clone();
            let restored = tokio::task::spawn_blocking(move || {
                checkpoint::restore_latest(&dir2, &configs, chunk)
            })
            .await
            .map_err(|e| ServerError::Join(e.to_string()))??;
            let mut by_name = std::collections::HashMap::new();
            let wal_from = restored.as_ref().and_then(|r| r.wal_from);
            if let Some(r) = restored {
                for rt in r.tables {
                    tracing::info!(checkpoint = %r.path.display(), table = %rt.meta.name,
                        rows = rt.meta.rows, inserted_real = rt.meta.inserted_real,
                        sampled = rt.meta.sampled, "restored table");
                    by_name.insert(rt.meta.name.clone(), rt.table);
                }
                for m in r.missing {
                    tracing::info!(checkpoint = %r.path.display(), table = %m,
                        "table not in checkpoint; starting empty");
                }
            }
            let mut plain: Vec<Table> = cfg
                .tables
                .iter()
                .map(|tc| {
                    by_name
                        .remove(&tc.name)
                        .unwrap_or_else(|| Table::new(tc.clone()))
                })
                .collect();
            let mut ck =
                Checkpointer::new(dir.clone(), cfg.checkpoint_keep, cfg.checkpoint_chunk_rows)?;
            let wal_dir = dir.join(WAL_DIR);
            if cfg.wal {
                let bytes = cfg.wal_checkpoint_bytes;
                let (back, opened) = tokio::task::spawn_blocking(move || {
                    let r = recover(&wal_dir, &plain, wal_from, bytes);
                    (plain, r)
                })
                .await
                .map_err(|e| ServerError::Join(e.to_string()))?;
                plain = back;
                let wal = Arc::new(opened?.0);
                for t in &mut plain {
                    t.set_wal(wal.clone());
                }
                ck = ck.with_wal(wal.clone());
                wal_handle = Some(wal);
            } else {
                refuse_stale_log(&wal_dir)?;
            }
            tables.extend(plain.into_iter().map(Arc::new));
            checkpointer = Some(Arc::new(std::sync::Mutex::new(ck)));
        } else {
            if cfg.wal {
                tracing::info!(
                    "no checkpoint_dir: nothing is durable (no checkpoints, no write-ahead log)"
                );
            }
            tables.extend(cfg.tables.iter().map(|tc| Arc::new(Table::new(tc.clone()))));
        }
        let core = Arc::new(Core::new(cfg, tables, checkpointer, wal_handle));
        let limit = core.cfg.max_message_bytes;
        let svc = ReplayServiceServer::new(ReplayServiceImpl { core: core.clone() })
            .max_decoding_message_size(limit)
            .max_encoding_message_size(limit);
        let (health, health_svc) = tonic_health::server::health_reporter();
        health
            .set_serving::<ReplayServiceServer<ReplayServiceImpl>>()
            .await;
        let routes = Routes::new(health_svc).add_service(svc);
        if core.checkpointer.is_some()
            && (core.cfg.checkpoint_every.is_some() || core.wal.is_some())
        {
            tokio::spawn(checkpoint_task(core.clone()));
        }
        Ok(Self {
            core,
            routes,
            health,
        })
    }

    /// The replay service and the gRPC health service, to mount on any tonic server (TCP, TLS,
    /// in-memory duplex).
    pub fn routes(&self) -> Routes {
        self.routes.clone()
    }

    /// Another health service backed by the same statuses as the one in [`routes`](Self::routes)
    /// (SERVING until shutdown begins), e.g. for a plaintext probe-only port.
    pub fn health_service(
        &self,
    ) -> tonic_health::pb::health_server::HealthServer<tonic_health::server::HealthService> {
        tonic_health::pb::health_server::HealthServer::new(
            tonic_health::server::HealthService::from_health_reporter(self.health.clone()),
        )
    }

    /// The reporter behind the health statuses.
    pub fn health_reporter(&self) -> HealthReporter {
        self.health.clone()
    }

    pub fn config(&self) -> &ReplayConfig {
        &self.core.cfg
    }

    /// Writes a checkpoint now.
    pub async fn checkpoint(&self) -> Result<Written, ServerError> {
        self.core.checkpoint().await
    }

    /// The write-ahead log, if it is on.
    pub fn wal(&self) -> Option<&Arc<Wal>> {
        self.core.wal.as_ref()
    }

    /// Table counters, for metrics and tests.
    pub fn info(&self) -> Vec<proto::replay::TableInfo> {
        self.core.tables.iter().map(|t| t.info()).collect()
    }

    /// Each table's last stored sequence number per writer id, by table name.
    pub fn writer_sequences(&self) -> Vec<(String, std::collections::HashMap<String, u64>)> {
        self.core
            .tables
            .iter()
            .map(|t| (t.name().to_string(), t.writer_sequences()))
            .collect()
    }

    /// How long ago the server started.
    pub fn uptime(&self) -> Duration {
        self.core.started.elapsed()
    }

    /// Stops accepting calls, ends streams, waits for in-flight calls (up to `shutdown_grace`),
    /// and writes a final checkpoint if a checkpoint dir is configured. Idempotent.
    pub async fn shutdown(&self) -> Result<Option<Written>, ServerError> {
        self.health
            .set_not_serving::<ReplayServiceServer<ReplayServiceImpl>>()
            .await;
        self.core.begin_shutdown();
        let mut finished = self.core.finished.lock().await;
        if *finished {
            return Ok(None);
        }
        self.core.drain(self.core.cfg.shutdown_grace).await;
        let w = if self.core.checkpointer.is_some() {
            Some(self.core.checkpoint().await?)
        } else {
            None
        };
        *finished = true;
        Ok(w)
    }

    /// Serves on `on` through `transport::serve` (the token check, TLS, keepalive, the
    /// non-loopback warning and the HTTP/2 windows every role gets) until `signal` resolves:
    /// health turns NOT_SERVING, streams end, new calls are refused; then in-flight calls drain
    /// and the final checkpoint is written ([`shutdown`](Self::shutdown)). The one way the
    /// replay server serves.
    pub async fn serve(
        &self,
        on: transport::Listen,
        security: &transport::ServerSecurity,
        signal: impl Future<Output = ()> + Send,
    ) -> Result<Option<Written>, ServerError> {
        let core = self.core.clone();
        let health = self.health.clone();
        let signal = async move {
            signal.await;
            health
                .set_not_serving::<ReplayServiceServer<ReplayServiceImpl>>()
                .await;
            health
                .set_service_status("", tonic_health::ServingStatus::NotServing)
                .await;
            core.begin_shutdown();
        };
        transport::serve(self.routes(), on, security, signal).await?;
        self.shutdown().await
    }
}
