//! The replay service: tables of transitions with FIFO eviction, a uniform selector, a Reverb-style
//! rate limiter, and crash-safe checkpoints, served over gRPC.
//!
//! Layout:
//! - [`config`]: server, table and rate-limiter settings (TOML + flags), validation.
//! - [`limiter`]: the rate limiter's pure logic (property-tested).
//! - [`table`]: the columnar ring buffer, uniform sampling and the blocking insert/sample waits.
//! - [`checkpoint`]: snapshot to disk (temp folder, fsync, rename, DONE) and restore.
//! - [`wal`]: the write-ahead log: group commit, checksummed records, recovery (torn tails cut,
//!   damage refused), rotation and truncation by checkpoints.
//! - `state`: what the server's parts share (tables, log, checkpointer, calls in flight, the
//!   stop flag).
//! - `service`: the gRPC edge, wire ↔ domain, errors → status codes.
//! - [`server`]: [`ReplayServer`]: construction (with restore), routes, shutdown, `serve`.
//! - [`metrics`]: Prometheus text (`ReplayServer::metrics_text`) and its HTTP listener.
//! - [`bench`](mod@bench): the loopback throughput benchmark behind `hwr bench replay`.
//!
//! What survives a crash (SIGKILL, power loss), with a checkpoint dir and the write-ahead log on
//! (`wal = true`, the default): **every acknowledged batch**. A batch is acknowledged only after
//! its log record (rows, writer id and sequence, the table's sample counter) is written and
//! fsynced; on start the newest complete checkpoint is restored, then the log after it is
//! replayed, so rows, counters and each writer's last sequence (exactly-once resends) come back.
//! Batches stored but not yet acknowledged may or may not come back; their writers resend them,
//! and a resend of one that did is a duplicate. Samples taken after the last logged batch are not
//! logged (the rate limiter's sample count resumes from the last record). If the log cannot be
//! written (a full disk), inserts fail with UNAVAILABLE and nothing is acknowledged until a
//! checkpoint succeeds. Tested in `wal` (kill between write and fsync, mid-record, a corrupt byte,
//! a full disk) and `tests/crash.rs` (SIGKILL of a real server process mid-stream).
//!
//! With the log off (`wal = false`, `--no-wal`): every table as of the start of the newest
//! checkpoint with a `DONE` marker. Batches acknowledged after that checkpoint began are lost,
//! and not silently: `Info.checkpointed_inserts` (and the `hwr_replay_checkpointed_inserts`
//! metric) says how many inserts are durable. Without a checkpoint dir nothing is durable. In
//! every case a graceful shutdown (SIGTERM, Ctrl-C) writes a final checkpoint, so nothing
//! acknowledged is lost.

pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod limiter;
pub mod metrics;
pub mod server;
mod service;
mod state;
pub mod table;
pub mod wal;

pub use config::{RateLimiterConfig, ReplayConfig, TableConfig};
pub use proto::replay::TransitionBatch;
pub use server::ReplayServer;

/// Why the server could not start, checkpoint or serve.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    #[error("serving gRPC: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error(transparent)]
    Serve(#[from] transport::ServeError),
    #[error("no checkpoint dir is configured (--checkpoint-dir)")]
    NoCheckpointDir,
    #[error("background task failed: {0}")]
    Join(String),
    #[error(transparent)]
    Wal(#[from] wal::WalError),
    #[error(
        "the write-ahead log in {0} holds records but the log is off (wal = false): start once \
         with the log on to recover them, or delete that folder to drop those batches"
    )]
    StaleLog(std::path::PathBuf),
}
