//! The replay service's typed client, in its own crate so that actors and the learner do not build
//! the server, over a [`transport::AuthChannel`] (TCP, TLS, in-memory; with the bearer token and
//! default deadline that `transport::connect` sets up). Batches and counters are domain types
//! (`TransitionBatch`, `TableInfo`, `CheckpointInfo`); two wire types still cross this API:
//! acknowledgements (`v1::InsertAck`) and batches the caller encoded itself
//! ([`InsertStream::send_wire`], which saves the actor a copy).
//!
//! **Architecture Invariant:** every call has a deadline. Unary calls and every wait for a
//! streamed message are bounded by a client-side timer as well as by what the server is told,
//! so a dead or partitioned server produces an error, never a hang.
//!
//! Waits on the rate limiter: the server is asked to give up a little before the caller's
//! deadline (`deadline - min(deadline/5, 250ms)`), so a limiter that does not admit the call
//! comes back as the server's DEADLINE_EXCEEDED, with its reason, rather than as a local timeout.

use std::collections::VecDeque;
use std::time::Duration;

use proto::replay::v1::{
    self, InsertAck, InsertRequest, SampleRequest, SampleStreamRequest,
    replay_service_client::ReplayServiceClient,
};
use proto::replay::{BatchError, CheckpointInfo, TableInfo, TransitionBatch};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Status, Streaming};
use transport::{AuthChannel, ClientSecurity, ConnectOptions, Target};

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("replay server answered {}: {}", .0.code(), .0.message())]
    Rpc(#[from] Status),
    #[error("{op} got no answer within {after:?}")]
    Timeout { op: &'static str, after: Duration },
    #[error("connecting to {endpoint}: {source}")]
    Connect {
        endpoint: String,
        source: Box<transport::ConnectError>,
    },
    #[error("invalid batch: {0}")]
    Batch(#[from] BatchError),
    #[error("insert stream ended with {pending} batches unacknowledged")]
    StreamEnded { pending: usize },
    #[error("protocol error: {0}")]
    Protocol(String),
}

impl ClientError {
    /// The gRPC code this error amounts to (client-side timeouts are DEADLINE_EXCEEDED).
    pub fn code(&self) -> Code {
        match self {
            ClientError::Rpc(s) => s.code(),
            ClientError::Timeout { .. } => Code::DeadlineExceeded,
            ClientError::Connect { .. } | ClientError::StreamEnded { .. } => Code::Unavailable,
            ClientError::Batch(_) => Code::InvalidArgument,
            ClientError::Protocol(_) => Code::Internal,
        }
    }
}

/// Client settings.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Deadline of Info and of opening streams.
    pub call_timeout: Duration,
    /// Deadline of a Checkpoint call (it writes the whole table).
    pub checkpoint_timeout: Duration,
    /// Largest message sent or received.
    pub max_message_bytes: usize,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            call_timeout: Duration::from_secs(10),
            checkpoint_timeout: Duration::from_secs(300),
            max_message_bytes: 4 * 1024 * 1024,
        }
    }
}

fn server_budget(deadline: Duration) -> u32 {
    let margin = (deadline / 5).min(Duration::from_millis(250));
    deadline
        .saturating_sub(margin)
        .as_millis()
        .clamp(1, u32::MAX as u128) as u32
}

async fn bounded<T>(
    op: &'static str,
    after: Duration,
    f: impl Future<Output = Result<T, Status>>,
) -> Result<T, ClientError> {
    match tokio::time::timeout(after, f).await {
        Ok(r) => r.map_err(ClientError::Rpc),
        Err(_) => Err(ClientError::Timeout { op, after }),
    }
}

/// Streams live as long as their user keeps them; each message has its own client-side bound,
/// and keepalive notices a dead peer. This replaces the channel's default call deadline.
fn long_lived<T>(mut req: Request<T>) -> Request<T> {
    req.set_timeout(Duration::from_secs(7 * 24 * 3600));
    req
}

#[derive(Clone)]
pub struct ReplayClient {
    inner: ReplayServiceClient<AuthChannel>,
    cfg: ClientConfig,
}

impl ReplayClient {
    pub fn new(channel: AuthChannel) -> Self {
        Self::with_config(channel, ClientConfig::default())
    }

    pub fn with_config(channel: AuthChannel, cfg: ClientConfig) -> Self {
        let inner = ReplayServiceClient::new(channel)
            .max_decoding_message_size(cfg.max_message_bytes)
            .max_encoding_message_size(cfg.max_message_bytes);
        Self { inner, cfg }
    }

    /// The same connection with other settings (deadlines, message limit).
    pub fn configured(self, cfg: ClientConfig) -> Self {
        let inner = self
            .inner
            .max_decoding_message_size(cfg.max_message_bytes)
            .max_encoding_message_size(cfg.max_message_bytes);
        Self { inner, cfg }
    }

    /// Connects over plain TCP (`http://host:port`), without token, with `transport`'s
    /// keepalives (a dead peer is noticed within about 30 s even on an idle stream). For TLS, a
    /// token or in-memory connections, use `transport::connect` and [`ReplayClient::new`].
    pub async fn connect(uri: &str, connect_timeout: Duration) -> Result<Self, ClientError> {
        let opts = ConnectOptions {
            connect_timeout,
            deadline: connect_timeout,
            max_attempts: Some(1),
            ..ConnectOptions::default()
        };
        let channel = transport::connect(Target::url(uri), &ClientSecurity::insecure(), opts)
            .await
            .map_err(|e| ClientError::Connect {
                endpoint: uri.to_string(),
                source: Box::new(e),
            })?;
        Ok(Self::new(channel))
    }

    /// Opens an insert stream into `table`. Each batch may wait on the server's rate limiter for
    /// up to `batch_timeout`; each acknowledgement is awaited for at most `batch_timeout` plus the
    /// call timeout. At most `window` batches are sent ahead of their acknowledgements.
    pub async fn insert_stream(
        &self,
        table: &str,
        batch_timeout: Duration,
        window: usize,
    ) -> Result<InsertStream, ClientError> {
        self.insert_stream_as(table, "", 1, batch_timeout, window)
            .await
    }

    /// Like [`insert_stream`](Self::insert_stream), as writer `writer` (empty: none), numbering
    /// batches from `first_seq`. A writer that reopens its stream after a failure continues with
    /// [`InsertStream::next_sequence`] of the old one minus its unacknowledged batches, resends
    /// those, and the server stores each batch once: resends it already stored come back with
    /// `duplicate = true`.
    pub async fn insert_stream_as(
        &self,
        table: &str,
        writer: &str,
        first_seq: u64,
        batch_timeout: Duration,
        window: usize,
    ) -> Result<InsertStream, ClientError> {
        let window = window.max(1);
        let (tx, rx) = mpsc::channel(window);
        let mut inner = self.inner.clone();
        let acks = bounded(
            "opening an insert stream",
            self.cfg.call_timeout,
            inner.insert(long_lived(Request::new(ReceiverStream::new(rx)))),
        )
        .await?
        .into_inner();
        Ok(InsertStream {
            tx: Some(tx),
            acks,
            table: table.to_string(),
            writer: writer.to_string(),
            next_seq: first_seq.max(1),
            pending: VecDeque::new(),
            acked: Vec::new(),
            window,
            batch_timeout,
            ack_timeout: batch_timeout + self.cfg.call_timeout,
        })
    }

    /// One batch of `batch_size` transitions. Fails with DEADLINE_EXCEEDED if the rate limiter
    /// does not admit it within `deadline`.
    pub async fn sample(
        &self,
        table: &str,
        batch_size: usize,
        deadline: Duration,
    ) -> Result<TransitionBatch, ClientError> {
        let mut req = Request::new(SampleRequest {
            table: table.to_string(),
            batch_size: u32::try_from(batch_size).unwrap_or(u32::MAX),
            timeout_ms: server_budget(deadline),
        });
        req.set_timeout(deadline);
        let mut inner = self.inner.clone();
        let resp = bounded("sample", deadline, inner.sample(req))
            .await?
            .into_inner();
        let wire = resp
            .batch
            .ok_or_else(|| ClientError::Protocol("sample response without a batch".into()))?;
        Ok(TransitionBatch::from_wire(&wire)?)
    }

    /// A stream of batches with up to `in_flight` sampled ahead on the server. Each batch is
    /// awaited for at most `per_batch_deadline`.
    pub async fn sample_stream(
        &self,
        table: &str,
        batch_size: usize,
        in_flight: usize,
        per_batch_deadline: Duration,
    ) -> Result<SampleStream, ClientError> {
        let req = long_lived(Request::new(SampleStreamRequest {
            table: table.to_string(),
            batch_size: u32::try_from(batch_size).unwrap_or(u32::MAX),
            timeout_ms: server_budget(per_batch_deadline),
            max_in_flight: u32::try_from(in_flight).unwrap_or(u32::MAX),
            max_batches: 0,
        }));
        let mut inner = self.inner.clone();
        let inner = bounded(
            "opening a sample stream",
            self.cfg.call_timeout,
            inner.sample_stream(req),
        )
        .await?
        .into_inner();
        Ok(SampleStream {
            inner,
            deadline: per_batch_deadline,
        })
    }

    /// Counters of `table`, or of every table when `None`.
    pub async fn info(&self, table: Option<&str>) -> Result<Vec<TableInfo>, ClientError> {
        let mut req = Request::new(v1::InfoRequest {
            table: table.unwrap_or_default().to_string(),
        });
        req.set_timeout(self.cfg.call_timeout);
        let mut inner = self.inner.clone();
        Ok(bounded("info", self.cfg.call_timeout, inner.info(req))
            .await?
            .into_inner()
            .tables
            .into_iter()
            .map(TableInfo::from)
            .collect())
    }

    /// Asks the server to write a checkpoint and waits until it is durable.
    pub async fn checkpoint(&self) -> Result<CheckpointInfo, ClientError> {
        let t = self.cfg.checkpoint_timeout;
        let mut req = Request::new(v1::CheckpointRequest {});
        req.set_timeout(t);
        let mut inner = self.inner.clone();
        Ok(bounded("checkpoint", t, inner.checkpoint(req))
            .await?
            .into_inner()
            .into())
    }
}

/// An open insert stream. Batches are numbered consecutively from the first sequence (1 for
/// [`ReplayClient::insert_stream`]) in the order sent; the server acknowledges them in that
/// order once stored.
pub struct InsertStream {
    tx: Option<mpsc::Sender<InsertRequest>>,
    acks: Streaming<InsertAck>,
    table: String,
    writer: String,
    next_seq: u64,
    /// Sequence numbers sent and not yet acknowledged, oldest first, with their row counts.
    pending: VecDeque<(u64, usize)>,
    acked: Vec<InsertAck>,
    window: usize,
    batch_timeout: Duration,
    ack_timeout: Duration,
}

impl InsertStream {
    /// Sends a batch, first waiting for an acknowledgement if `window` batches are already
    /// unacknowledged. Returns the batch's sequence number.
    pub async fn send(&mut self, batch: &TransitionBatch) -> Result<u64, ClientError> {
        let wire = batch.to_wire()?;
        self.send_wire(wire).await
    }

    /// Like [`send`](Self::send), for an already encoded batch (lets a caller encode once).
    pub async fn send_wire(&mut self, wire: v1::TransitionBatch) -> Result<u64, ClientError> {
        while self.pending.len() >= self.window {
            self.wait_ack().await?;
        }
        let seq = self.next_seq;
        let rows = wire.count as usize;
        let req = InsertRequest {
            table: self.table.clone(),
            sequence: seq,
            batch: Some(wire),
            timeout_ms: self.batch_timeout.as_millis().clamp(1, u32::MAX as u128) as u32,
            writer: self.writer.clone(),
        };
        let tx = self.tx.as_ref().ok_or(ClientError::StreamEnded {
            pending: self.pending.len(),
        })?;
        if tx.send(req).await.is_err() {
            // The request stream is gone: the call ended. Its status is on the ack side.
            return Err(self
                .wait_ack()
                .await
                .err()
                .unwrap_or(ClientError::StreamEnded {
                    pending: self.pending.len(),
                }));
        }
        self.next_seq += 1;
        self.pending.push_back((seq, rows));
        Ok(seq)
    }

    /// Sends a batch and waits until it (and every batch before it) is acknowledged.
    pub async fn insert(&mut self, batch: &TransitionBatch) -> Result<InsertAck, ClientError> {
        let seq = self.send(batch).await?;
        loop {
            let ack = self.wait_ack().await?;
            if ack.sequence == seq {
                return Ok(ack);
            }
        }
    }

    async fn wait_ack(&mut self) -> Result<InsertAck, ClientError> {
        let ack = match tokio::time::timeout(self.ack_timeout, self.acks.message()).await {
            Err(_) => {
                return Err(ClientError::Timeout {
                    op: "insert acknowledgement",
                    after: self.ack_timeout,
                });
            }
            Ok(Err(status)) => return Err(ClientError::Rpc(status)),
            Ok(Ok(None)) => {
                return Err(ClientError::StreamEnded {
                    pending: self.pending.len(),
                });
            }
            Ok(Ok(Some(ack))) => ack,
        };
        match self.pending.pop_front() {
            Some((seq, _)) if seq == ack.sequence => {
                self.acked.push(ack);
                Ok(ack)
            }
            other => Err(ClientError::Protocol(format!(
                "acknowledgement for seq {} while expecting {:?}",
                ack.sequence,
                other.map(|o| o.0)
            ))),
        }
    }

    /// The sequence number the next batch will get.
    pub fn next_sequence(&self) -> u64 {
        self.next_seq
    }

    /// Batches sent and not yet acknowledged.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Acknowledgements received so far, drained.
    pub fn take_acks(&mut self) -> Vec<InsertAck> {
        std::mem::take(&mut self.acked)
    }

    /// Waits until every sent batch is acknowledged.
    pub async fn flush(&mut self) -> Result<(), ClientError> {
        while !self.pending.is_empty() {
            self.wait_ack().await?;
        }
        Ok(())
    }

    /// Flushes, then closes the stream cleanly.
    pub async fn finish(mut self) -> Result<Vec<InsertAck>, ClientError> {
        self.flush().await?;
        self.tx = None;
        match tokio::time::timeout(self.ack_timeout, self.acks.message()).await {
            Ok(Ok(None)) => Ok(self.acked),
            Ok(Ok(Some(a))) => Err(ClientError::Protocol(format!(
                "unexpected acknowledgement for seq {} after the last batch",
                a.sequence
            ))),
            Ok(Err(status)) => Err(ClientError::Rpc(status)),
            Err(_) => Err(ClientError::Timeout {
                op: "closing an insert stream",
                after: self.ack_timeout,
            }),
        }
    }
}

/// Batches from [`ReplayClient::sample_stream`].
pub struct SampleStream {
    inner: Streaming<v1::SampleResponse>,
    deadline: Duration,
}

impl SampleStream {
    /// The next batch; `None` when the server ended the stream cleanly.
    pub async fn next(&mut self) -> Option<Result<TransitionBatch, ClientError>> {
        let msg = match tokio::time::timeout(self.deadline, self.inner.message()).await {
            Err(_) => {
                return Some(Err(ClientError::Timeout {
                    op: "sample stream batch",
                    after: self.deadline,
                }));
            }
            Ok(Err(status)) => return Some(Err(ClientError::Rpc(status))),
            Ok(Ok(None)) => return None,
            Ok(Ok(Some(m))) => m,
        };
        Some(match msg.batch {
            Some(w) => TransitionBatch::from_wire(&w).map_err(ClientError::from),
            None => Err(ClientError::Protocol(
                "sample response without a batch".into(),
            )),
        })
    }
}
