//! The learner service's typed client, in its own crate so that actors, the evaluator and the
//! CLI do not build the learner, over a [`transport::AuthChannel`] (TCP, TLS, in-memory; with the
//! bearer token and default deadline that `transport::connect` sets up). What crosses this API
//! is domain types ([`Weights`], [`LearnerStatus`], [`EvaluationReport`]); the generated
//! `proto::learner::v1` stays behind it.
//!
//! **Architecture Invariant:** every call has a deadline. Unary calls are bounded by a
//! client-side timer as well as by the channel's default deadline; the weights stream is
//! long-lived (keepalive notices a dead learner), and its user bounds each wait.

use std::time::Duration;

use proto::learner::ShapeError;
use proto::learner::v1::{self, GetStatusRequest, WatchWeightsRequest};
use tonic::{Code, Request, Status, Streaming};
use transport::AuthChannel;

pub use proto::learner::{EvaluationReport, LearnerStatus, LevelReport, SlSplit, Weights};

pub use proto::learner::MAX_MESSAGE_BYTES;

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("learner answered {}: {}", .0.code(), .0.message())]
    Rpc(#[from] Status),
    #[error("{op} got no answer within {after:?}")]
    Timeout { op: &'static str, after: Duration },
    #[error("protocol error: {0}")]
    Protocol(#[from] ShapeError),
}

impl ClientError {
    /// The gRPC code this error amounts to (client-side timeouts are DEADLINE_EXCEEDED).
    pub fn code(&self) -> Code {
        match self {
            ClientError::Rpc(s) => s.code(),
            ClientError::Timeout { .. } => Code::DeadlineExceeded,
            ClientError::Protocol(_) => Code::Internal,
        }
    }
}

async fn bounded<T>(
    op: &'static str,
    after: Duration,
    f: impl Future<Output = Result<tonic::Response<T>, Status>>,
) -> Result<T, ClientError> {
    match tokio::time::timeout(after, f).await {
        Ok(r) => Ok(r?.into_inner()),
        Err(_) => Err(ClientError::Timeout { op, after }),
    }
}

/// A client of one learner. Cheap to clone: clones share the connection.
#[derive(Clone)]
pub struct LearnerClient {
    inner: v1::learner_client::LearnerClient<AuthChannel>,
    call_timeout: Duration,
}

impl LearnerClient {
    /// A client whose unary calls wait at most 10 s.
    pub fn new(channel: AuthChannel) -> Self {
        let inner = v1::learner_client::LearnerClient::new(channel)
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        LearnerClient {
            inner,
            call_timeout: Duration::from_secs(10),
        }
    }

    /// The same connection, with unary calls waiting at most `after`.
    pub fn call_timeout(mut self, after: Duration) -> Self {
        self.call_timeout = after;
        self
    }

    /// The learner's step, progress and latest evaluation.
    pub async fn status(&mut self) -> Result<LearnerStatus, ClientError> {
        let mut req = Request::new(GetStatusRequest {});
        req.set_timeout(self.call_timeout);
        let s = bounded("GetStatus", self.call_timeout, self.inner.get_status(req)).await?;
        Ok(LearnerStatus::try_from(s)?)
    }

    /// Reports an evaluation; the learner refuses an inconsistent one with INVALID_ARGUMENT.
    pub async fn report_evaluation(&mut self, e: EvaluationReport) -> Result<(), ClientError> {
        let mut req = Request::new(v1::Evaluation::from(e));
        req.set_timeout(self.call_timeout);
        bounded(
            "ReportEvaluation",
            self.call_timeout,
            self.inner.report_evaluation(req),
        )
        .await?;
        Ok(())
    }

    /// Opens the weights broadcast from version `min_version` on: the newest version at once if
    /// it is that new, then each newer one (versions a slow reader missed are skipped).
    pub async fn watch_weights(&mut self, min_version: u64) -> Result<WeightsStream, ClientError> {
        let mut req = Request::new(WatchWeightsRequest { min_version });
        // A long-lived stream: its deadline is a day; keepalive notices a dead learner sooner.
        req.set_timeout(Duration::from_secs(24 * 3600));
        let inner = bounded(
            "WatchWeights",
            self.call_timeout,
            self.inner.watch_weights(req),
        )
        .await?;
        Ok(WeightsStream { inner })
    }
}

/// An open weights broadcast.
pub struct WeightsStream {
    inner: Streaming<v1::Weights>,
}

impl WeightsStream {
    /// The next version; `None` when the learner ended the stream.
    pub async fn next(&mut self) -> Result<Option<Weights>, ClientError> {
        Ok(self.inner.message().await?.map(Weights::from))
    }
}
