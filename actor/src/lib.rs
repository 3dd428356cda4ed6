//! The actor runtime and the evaluator.
//!
//! # Layout
//! - [`config`]: [`WorldConfig`] (train level, buffers, the observation's range readings),
//!   [`ActorConfig`], [`EvalConfig`].
//! - [`observation`]: [`Observation`], the one place an observation row is built (acting,
//!   storing real and relabeled transitions, evaluating, imitating).
//! - [`latent`]: [`Latents`], the CAE latent of each workspace, encoded in batches.
//! - [`core`]: [`ActorCore`], synchronous: K environments, one batched policy forward per step,
//!   exploration noise, relabeling of finished episodes, transitions into columnar batches.
//! - [`weights`]: [`watch_weights`], the background task that follows the learner's broadcast.
//! - [`metrics`]: an actor's own metrics (`actors/actor-<i>.metrics.jsonl` and its TensorBoard
//!   folder `tb/actor-<i>`): env steps/s, training success, relabeling's counts.
//! - [`runtime`]: [`run_actor`], the async actor: core thread → insert stream, with backpressure,
//!   reconnects and resends of unacknowledged batches.
//! - [`evaluate`]: deterministic evaluation on the test episodes ([`evaluate_level`] on an
//!   [`env::TestLevel`]), the report's table columns ([`LevelResult`], with the SL columns split
//!   by both straight-line tests, [`SlSplit`]), episodes with both verdicts
//!   ([`EvaluatedEpisode`]), and the evaluator role ([`run_evaluator`]).
//!
//! # Architecture invariants
//! - **One batched forward per step** over all of an actor's environments.
//! - **Backpressure reaches the environments**: the core thread blocks when the insert stream's
//!   window is full, and the window fills when the replay server's rate limiter holds inserts.
//! - **A batch is forgotten only once acknowledged**: unacknowledged batches are resent after a
//!   reconnect (at-least-once delivery).
//! - Real and hindsight transitions are flagged as such, so the rate limiter counts only real ones.

pub mod config;
pub mod core;
pub mod evaluate;
pub mod imitate;
pub mod latent;
pub mod metrics;
pub mod observation;
pub mod runtime;
pub mod weights;

pub use config::{ActorConfig, EvalConfig, RelabeledLatent, WorldConfig};
pub use core::{ActorCore, ActorStats, EpisodeRecord};
pub use evaluate::{
    EvaluatedEpisode, Evaluation, LevelResult, Rollouts, SlSplit, evaluate_level, run_evaluator,
};
pub use latent::{Encoder, Latents, SharedEncoder, load_encoder};
pub use metrics::ActorProgress;
pub use observation::Observation;
pub use runtime::{ActorRun, ActorSummary, run_actor, run_actor_core};
pub use weights::watch_weights;

/// The report's observation size: scaled position (2) + scaled goal (2) + CAE latent. With
/// `[world] rays` the observation is longer: [`Observation::dim`].
pub const OBS_DIM: usize = 4 + LATENT_DIM;
/// Size of the CAE's workspace summary.
pub const LATENT_DIM: usize = 16;
pub const ACT_DIM: usize = 2;

/// Why an actor or evaluator stopped.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Env(#[from] env::EnvError),
    #[error(transparent)]
    Model(#[from] model::ModelError),
    #[error(transparent)]
    Replay(#[from] replay_client::ClientError),
    #[error("learner: {0}")]
    Learner(#[from] tonic::Status),
    #[error(transparent)]
    Io(#[from] durable::IoError),
    #[error(transparent)]
    Events(#[from] tensorboard::Error),
    #[error("a worker thread failed: {0}")]
    Join(String),
}
