//! The state one replay server's parts share: the tables, the write-ahead log, the
//! checkpointer, the calls in flight and the stop flag ([`Core`]). The gRPC service
//! (`service.rs`) answers calls on it; [`crate::ReplayServer`] (`server.rs`) builds it, runs its
//! periodic checkpoints and shuts it down.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{Mutex as AsyncMutex, Notify, watch};
use tonic::Status;

use crate::ServerError;
use crate::checkpoint::{Checkpointer, Written};
use crate::config::ReplayConfig;
use crate::table::Table;
use crate::wal::Wal;

pub(crate) struct Core {
    pub cfg: ReplayConfig,
    pub tables: Vec<Arc<Table>>,
    closing: watch::Sender<bool>,
    inflight: AtomicUsize,
    drained: Notify,
    pub checkpointer: Option<Arc<std::sync::Mutex<Checkpointer>>>,
    pub wal: Option<Arc<Wal>>,
    /// Set once the final checkpoint of a shutdown is written (shutdown is idempotent).
    pub finished: AsyncMutex<bool>,
    pub started: Instant,
}

/// Counts a call in flight until dropped.
pub(crate) struct InflightGuard(Arc<Core>);
impl Drop for InflightGuard {
    fn drop(&mut self) {
        if self.0.inflight.fetch_sub(1, Ordering::AcqRel) == 1 {
            self.0.drained.notify_waiters();
        }
    }
}

impl Core {
    /// The state of a server that starts now, open for calls.
    pub fn new(
        cfg: ReplayConfig,
        tables: Vec<Arc<Table>>,
        checkpointer: Option<Arc<std::sync::Mutex<Checkpointer>>>,
        wal: Option<Arc<Wal>>,
    ) -> Core {
        let (closing, _) = watch::channel(false);
        Core {
            cfg,
            tables,
            closing,
            inflight: AtomicUsize::new(0),
            drained: Notify::new(),
            checkpointer,
            wal,
            finished: AsyncMutex::new(false),
            started: Instant::now(),
        }
    }

    pub fn table(&self, name: &str) -> Result<&Arc<Table>, Status> {
        self.tables
            .iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = self.tables.iter().map(|t| t.name()).collect();
                Status::not_found(format!(
                    "unknown table `{name}`; this server has: {}",
                    names.join(", ")
                ))
            })
    }

    pub fn closing(&self) -> watch::Receiver<bool> {
        self.closing.subscribe()
    }

    pub fn enter(self: &Arc<Self>) -> Result<InflightGuard, Status> {
        self.inflight.fetch_add(1, Ordering::AcqRel);
        let guard = InflightGuard(self.clone());
        if *self.closing.borrow() {
            return Err(Status::unavailable("replay server is shutting down"));
        }
        Ok(guard)
    }

    pub async fn checkpoint(&self) -> Result<Written, ServerError> {
        let ck = self
            .checkpointer
            .clone()
            .ok_or(ServerError::NoCheckpointDir)?;
        let tables = self.tables.clone();
        // Blocking I/O on a blocking thread; the std mutex keeps checkpoints serial.
        let w = tokio::task::spawn_blocking(move || {
            let mut ck = ck.lock().unwrap_or_else(|p| p.into_inner());
            ck.write(&tables)
        })
        .await
        .map_err(|e| ServerError::Join(e.to_string()))??;
        tracing::info!(path = %w.path.display(), transitions = w.transitions,
            seconds = w.elapsed.as_secs_f64(), "checkpoint written");
        Ok(w)
    }

    /// (rows ever inserted, sampled, duplicates) per table: equal fingerprints, equal state.
    pub fn fingerprint(&self) -> Vec<(u64, u64, u64)> {
        self.tables
            .iter()
            .map(|t| {
                let st = t.lock();
                (st.store.total, st.limiter.samples(), st.duplicates)
            })
            .collect()
    }

    pub fn begin_shutdown(&self) {
        if self.closing.send_replace(true) {
            return;
        }
        tracing::info!("replay server shutting down: refusing new calls, draining");
        for t in &self.tables {
            t.close();
        }
    }

    pub async fn drain(&self, grace: Duration) {
        let deadline = tokio::time::Instant::now() + grace;
        loop {
            let notified = self.drained.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            let n = self.inflight.load(Ordering::Acquire);
            if n == 0 {
                return;
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                tracing::warn!(
                    inflight = n,
                    "shutdown grace expired with calls still in flight"
                );
                return;
            }
        }
    }
}
