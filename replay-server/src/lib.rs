//! The replay service: tables of transitions with FIFO eviction, a uniform selector, a Reverb-style
//! rate limiter, and crash-safe checkpoints, served over gRPC.
//!
//! Layout:
//! - [`config`]: server, table and rate-limiter settings (TOML + flags), validation.
//! - [`limiter`]: the rate limiter's pure logic (property-tested).
//! - [`table`]: the columnar ring buffer, uniform sampling and the blocking insert/sample waits.
//! - [`checkpoint`]: snapshot to disk (temp folder, fsync, rename, DONE) and restore.
//! - `service`: the gRPC edge, wire ↔ domain, errors → status codes.
//! - [`server`]: [`ReplayServer`]: construction (with restore), routes, shutdown, `serve`.
//! - [`metrics`]: Prometheus text and its HTTP listener.
//! - [`client`]: [`ReplayClient`], with a deadline on every call.
//! - [`bench`](mod@bench): the loopback throughput benchmark behind `hwr bench replay`.
//!
//! What survives a crash (SIGKILL, power loss): every table exactly as of the start of the
//! newest checkpoint with a `DONE` marker: rows, counters, rate-limiter state and each writer's
//! last sequence. Batches acknowledged after that checkpoint began are lost, and not silently:
//! `Info.checkpointed_inserts` (and the `hwr_replay_checkpointed_inserts` metric) says how many
//! inserts are durable. A graceful shutdown (SIGTERM, Ctrl-C) writes a final checkpoint, so
//! nothing acknowledged is lost. Tested in `checkpoint` (crash at each stage, truncated files)
//! and `tests/crash.rs` (SIGKILL of a real server process, also mid-checkpoint).

pub mod bench;
pub mod checkpoint;
pub mod client;
pub mod config;
pub mod limiter;
pub mod metrics;
pub mod server;
mod service;
pub mod table;
pub mod wal;

pub use client::{ClientConfig, ClientError, InsertStream, ReplayClient, SampleStream};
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
