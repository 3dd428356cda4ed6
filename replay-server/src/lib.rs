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
//! - [`bench`]: the loopback throughput benchmark behind `hwr bench replay`.

pub mod bench;
pub mod checkpoint;
pub mod client;
pub mod config;
pub mod limiter;
pub mod metrics;
pub mod server;
mod service;
pub mod table;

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
}
