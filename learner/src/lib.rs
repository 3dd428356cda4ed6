//! The learner service: samples batches from the replay server through a prefetching pipeline,
//! runs DDPG updates, publishes actor weights, writes metrics and checkpoints.
//!
//! # Layout
//! - [`config`]: [`LearnerConfig`] (serde; every field has a default and a TOML twin).
//! - [`hub`]: [`WeightsHub`], the newest-wins weight broadcast behind `WatchWeights`.
//! - [`service`]: the gRPC edge ([`LearnerService`]): `WatchWeights`, `GetStatus`,
//!   `ReportEvaluation`; [`LearnerEndpoint`] serves it with health, the one way it is served.
//! - [`checkpoint`]: crash-safe learner checkpoints (temp folder, fsync, rename, `DONE`).
//! - [`train`]: [`run`], the loop: sampler task → bounded prefetch queue → update thread.
//!
//! # Architecture invariants
//! - **The rate limiter sets the pace.** The learner never sleeps to keep a ratio: it asks the
//!   replay server for batches and the server's limiter admits them.
//! - **The update thread never waits on the network while batches are queued**: a sampler task
//!   keeps `prefetch` batches in flight on a server stream and queues them.
//! - **A watcher always gets the newest weights**; versions it missed are skipped, never queued.
//! - A checkpoint folder is either complete (has `DONE`) or ignored.

pub mod checkpoint;
pub mod config;
pub mod hub;
pub mod service;
pub mod train;

pub use config::{LearnerConfig, Threads};
pub use hub::WeightsHub;
pub use service::{LearnerEndpoint, LearnerService, LearnerState};
pub use train::{LearnerError, LearnerSummary, run};
