//! The learner service's wire format: weight broadcast (`WatchWeights`), status, and evaluation
//! reports. Weights travel as opaque `model::Policy` bytes; this crate does not interpret them.

/// Generated messages and the tonic client and server for `hwr.learner.v1`.
pub mod v1 {
    tonic::include_proto!("hwr.learner.v1");
}
