//! The wire format. Only this crate knows it: services convert to and from domain types at the edge.
//!
//! Layout:
//! - `proto/hwr/<service>/v1/*.proto`: the service definitions, compiled by `build.rs` (protox,
//!   no system `protoc`).
//! - [`replay`]: the replay service. `replay::v1` is the generated code (messages, tonic client
//!   and server); [`replay::TransitionBatch`] is the columnar domain batch, with checked
//!   conversions to and from the wire's little-endian `bytes` columns.
//! - [`replay_info`]: the replay service's counters (`TableInfo`, `CheckpointInfo`) in domain form,
//!   re-exported from [`replay`].
//! - [`learner`]: the learner service (weight broadcast, status, evaluation reports);
//!   `learner::v1` is the generated code; [`learner::Weights`], [`learner::LearnerStatus`] and
//!   [`learner::EvaluationReport`] are its domain types, with the conversions.
//! - [`tensorboard`]: TensorBoard's event-file records (`proto/tensorboard/event.proto`, its own
//!   field numbers) and their framing; the `tensorboard` crate writes and reads the files.

pub mod learner;
pub mod replay;
pub mod replay_info;
pub mod tensorboard;
