//! The gRPC edge: converts wire messages to domain types, calls the tables, and maps every
//! refusal to a precise status. Nothing else in this crate sees a `v1::` message.

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use proto::replay::v1::{
    self, InsertAck, InsertRequest, SampleRequest, SampleResponse, SampleStreamRequest,
    replay_service_server::ReplayService,
};
use proto::replay::{BatchError, TransitionBatch, WireBatchBuilder};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Response, Status, Streaming};

use crate::state::Core;
use crate::table::{Table, TableError};

/// The most batches a sample stream may keep in flight.
pub const MAX_IN_FLIGHT: u32 = 64;
/// Stored batches of one insert stream that may wait for the log before their acknowledgement.
const ACK_PIPELINE: usize = 1024;
/// Bytes a wire batch adds on top of its columns (field tags and lengths, generously).
const BATCH_OVERHEAD: usize = 128;

pub(crate) fn table_status(e: TableError) -> Status {
    let msg = e.to_string();
    match e {
        TableError::Dims { .. }
        | TableError::InsertTooLarge { .. }
        | TableError::ZeroBatch
        | TableError::SampleTooLarge { .. } => Status::invalid_argument(msg),
        TableError::DeadlineExceeded { .. } => Status::deadline_exceeded(msg),
        TableError::Closed { .. } => Status::unavailable(msg),
        TableError::WriterTooLong { .. } => Status::invalid_argument(msg),
        TableError::TooManyWriters { .. } => Status::resource_exhausted(msg),
        TableError::Log { .. } => Status::unavailable(msg),
    }
}

/// Reads the `grpc-timeout` header (`<digits><H|M|S|m|u|n>`).
fn header_timeout<T>(req: &Request<T>) -> Option<Duration> {
    let v = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    let (num, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = num.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

pub struct ReplayServiceImpl {
    pub(crate) core: Arc<Core>,
}

impl ReplayServiceImpl {
    /// When a wait must give up: the request's `timeout_ms` (0 = server max), capped by the
    /// server's `max_wait`, and answered a little before the caller's own gRPC deadline so the
    /// caller sees DEADLINE_EXCEEDED from us rather than a cancellation.
    fn deadline(&self, timeout_ms: u32, header: Option<Duration>) -> Instant {
        let max = self.core.cfg.max_wait;
        let mut wait = if timeout_ms == 0 {
            max
        } else {
            Duration::from_millis(timeout_ms as u64).min(max)
        };
        if let Some(h) = header {
            let margin = (h / 10).min(Duration::from_millis(200));
            wait = wait.min(h.saturating_sub(margin));
        }
        Instant::now() + wait
    }

    fn check_sample_size(&self, table: &Table, batch_size: u32) -> Result<(), Status> {
        let row = table.config().wire_row_bytes() + 3; // and a little slack for framing
        let bytes = (batch_size as usize).saturating_mul(row) + BATCH_OVERHEAD;
        if batch_size as usize <= table.config().capacity && bytes > self.core.cfg.max_message_bytes
        {
            return Err(Status::resource_exhausted(format!(
                "a batch of {batch_size} from table `{}` would be about {bytes} bytes, over the \
                 message limit of {} bytes (--max-message-bytes)",
                table.name(),
                self.core.cfg.max_message_bytes
            )));
        }
        Ok(())
    }
}

fn batch_status(seq: u64, table: &str, e: BatchError) -> Status {
    Status::invalid_argument(format!(
        "insert seq {seq} into table `{table}`: {e}; nothing from this batch was stored"
    ))
}

/// Turns tonic's decode error for an oversize message (OUT_OF_RANGE) into RESOURCE_EXHAUSTED.
fn inbound_status(s: Status, last_seq: Option<u64>, limit: usize) -> Status {
    let after = match last_seq {
        Some(q) => format!("the message after seq {q}"),
        None => "the first message".to_string(),
    };
    if s.code() == Code::OutOfRange && s.message().contains("too large") {
        Status::resource_exhausted(format!(
            "{after} exceeds the server's message limit of {limit} bytes (--max-message-bytes): {}; \
             nothing from it was stored",
            s.message()
        ))
    } else {
        s
    }
}

impl ReplayServiceImpl {
    /// Stores one batch; returns its acknowledgement and, with a log, the record to wait for
    /// before sending it.
    async fn insert_one(
        &self,
        req: InsertRequest,
        last_seq: Option<u64>,
    ) -> Result<(InsertAck, Option<u64>), Status> {
        let table = self.core.table(&req.table)?;
        let seq = req.sequence;
        if let Some(last) = last_seq
            && seq <= last
        {
            return Err(Status::invalid_argument(format!(
                "insert seq {seq} into table `{}`: sequence numbers must increase within a \
                 stream, the previous was {last}; nothing from this batch was stored",
                req.table
            )));
        }
        let wire = req.batch.as_ref().ok_or_else(|| {
            Status::invalid_argument(format!(
                "insert seq {seq} into table `{}`: no batch; nothing was stored",
                req.table
            ))
        })?;
        let batch =
            TransitionBatch::from_wire(wire).map_err(|e| batch_status(seq, &req.table, e))?;
        let deadline = self.deadline(req.timeout_ms, None);
        let writer = (!req.writer.is_empty()).then_some((req.writer.as_str(), seq));
        let done = table
            .insert_staged(&batch, Some(wire.into()), writer, deadline)
            .await
            .map_err(|e| {
                let s = table_status(e);
                Status::new(
                    s.code(),
                    format!(
                        "insert seq {seq}: {}; nothing from this batch was stored",
                        s.message()
                    ),
                )
            })?;
        let ack = InsertAck {
            sequence: seq,
            stored: done.rows as u32,
            table_size: done.size as u64,
            duplicate: done.duplicate,
        };
        Ok((ack, done.lsn))
    }
}

type BoxStream<T> = Pin<Box<dyn tokio_stream::Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl ReplayService for ReplayServiceImpl {
    type InsertStream = BoxStream<InsertAck>;

    async fn insert(
        &self,
        request: Request<Streaming<InsertRequest>>,
    ) -> Result<Response<Self::InsertStream>, Status> {
        let guard = self.core.enter()?;
        let ack_guard = self.core.enter()?;
        let mut inbound = request.into_inner();
        let (tx, rx) = mpsc::channel(64);
        // Stored batches (and the stream's final error) in order; the acknowledger sends each
        // acknowledgement once the batch's log record is on disk, while this stream goes on
        // reading, so one fsync covers many batches of every stream (group commit).
        let (stored_tx, mut stored_rx) =
            mpsc::channel::<Result<(InsertAck, Option<u64>), Status>>(ACK_PIPELINE);
        let mut durable = self.core.wal.as_ref().map(|w| w.watcher());
        tokio::spawn(async move {
            let _guard = ack_guard;
            while let Some(item) = stored_rx.recv().await {
                let (ack, lsn) = match item {
                    Ok(a) => a,
                    Err(status) => {
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                };
                if let (Some(d), Some(lsn)) = (durable.as_mut(), lsn)
                    && let Err(e) = d.wait(lsn).await
                {
                    let _ = tx
                        .send(Err(Status::unavailable(format!(
                            "insert seq {}: {e}",
                            ack.sequence
                        ))))
                        .await;
                    break;
                }
                if tx.send(Ok(ack)).await.is_err() {
                    break;
                }
            }
        });
        let me = ReplayServiceImpl {
            core: self.core.clone(),
        };
        let closing = self.core.closing();
        tokio::spawn(async move {
            let _guard = guard;
            let limit = me.core.cfg.max_message_bytes;
            let mut last_seq = None;
            loop {
                let msg = tokio::select! {
                    biased;
                    _ = transport::triggered(closing.clone()) => {
                        let after = last_seq.map(|q| format!(" after seq {q}")).unwrap_or_default();
                        let _ = stored_tx.send(Err(Status::unavailable(format!(
                            "replay server is shutting down; batches{after} were not stored"
                        )))).await;
                        break;
                    }
                    m = inbound.message() => m,
                };
                match msg {
                    Ok(Some(req)) => match me.insert_one(req, last_seq).await {
                        Ok((ack, lsn)) => {
                            last_seq = Some(ack.sequence);
                            if stored_tx.send(Ok((ack, lsn))).await.is_err() {
                                break;
                            }
                        }
                        Err(status) => {
                            let _ = stored_tx.send(Err(status)).await;
                            break;
                        }
                    },
                    Ok(None) => break,
                    Err(status) => {
                        let _ = stored_tx
                            .send(Err(inbound_status(status, last_seq, limit)))
                            .await;
                        break;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn sample(
        &self,
        request: Request<SampleRequest>,
    ) -> Result<Response<SampleResponse>, Status> {
        let _guard = self.core.enter()?;
        let header = header_timeout(&request);
        let req = request.into_inner();
        let table = self.core.table(&req.table)?;
        self.check_sample_size(table, req.batch_size)?;
        let deadline = self.deadline(req.timeout_ms, header);
        let wire = sample_wire(table, req.batch_size as usize, deadline)
            .await
            .map_err(table_status)?;
        Ok(Response::new(SampleResponse { batch: Some(wire) }))
    }

    type SampleStreamStream = BoxStream<SampleResponse>;

    async fn sample_stream(
        &self,
        request: Request<SampleStreamRequest>,
    ) -> Result<Response<Self::SampleStreamStream>, Status> {
        let guard = self.core.enter()?;
        let req = request.into_inner();
        let table = self.core.table(&req.table)?.clone();
        if req.batch_size == 0 {
            return Err(table_status(TableError::ZeroBatch));
        }
        if req.batch_size as usize > table.config().capacity {
            return Err(table_status(TableError::SampleTooLarge {
                table: req.table.clone(),
                batch_size: req.batch_size as usize,
                capacity: table.config().capacity,
            }));
        }
        self.check_sample_size(&table, req.batch_size)?;
        let k = match req.max_in_flight {
            0 => 4,
            k if k > MAX_IN_FLIGHT => {
                return Err(Status::invalid_argument(format!(
                    "max_in_flight {k} is above the limit of {MAX_IN_FLIGHT}"
                )));
            }
            k => k,
        };
        let (tx, rx) = mpsc::channel::<Result<SampleResponse, Status>>(k as usize);
        let core = self.core.clone();
        let closing = self.core.closing();
        let me = ReplayServiceImpl { core: core.clone() };
        tokio::spawn(async move {
            let _guard = guard;
            let mut sent = 0u64;
            while req.max_batches == 0 || sent < req.max_batches {
                // Take a slot first, so at most k batches are ever sampled ahead of the client.
                let permit = tokio::select! {
                    biased;
                    _ = transport::triggered(closing.clone()) => break,
                    p = tx.reserve() => match p { Ok(p) => p, Err(_) => break },
                };
                let deadline = me.deadline(req.timeout_ms, None);
                let result = tokio::select! {
                    biased;
                    _ = tx.closed() => break,
                    r = table.sample(req.batch_size as usize, deadline) => r,
                };
                match result.map_err(table_status).and_then(|b| {
                    b.to_wire().map_err(|e| {
                        Status::internal(format!("stored rows failed validation: {e}"))
                    })
                }) {
                    Ok(wire) => permit.send(Ok(SampleResponse { batch: Some(wire) })),
                    Err(status) => {
                        permit.send(Err(status));
                        break;
                    }
                }
                sent += 1;
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn info(
        &self,
        request: Request<v1::InfoRequest>,
    ) -> Result<Response<v1::InfoResponse>, Status> {
        let req = request.into_inner();
        let tables: Vec<&Arc<Table>> = if req.table.is_empty() {
            self.core.tables.iter().collect()
        } else {
            vec![self.core.table(&req.table)?]
        };
        Ok(Response::new(v1::InfoResponse {
            tables: tables.into_iter().map(|t| t.info().into()).collect(),
        }))
    }

    async fn checkpoint(
        &self,
        _request: Request<v1::CheckpointRequest>,
    ) -> Result<Response<v1::CheckpointResponse>, Status> {
        let _guard = self.core.enter()?;
        let w = self.core.checkpoint().await.map_err(|e| match e {
            crate::ServerError::NoCheckpointDir => Status::failed_precondition(e.to_string()),
            other => Status::internal(other.to_string()),
        })?;
        Ok(Response::new(w.info().into()))
    }
}

/// Samples straight into wire columns: rows were validated on the way in.
async fn sample_wire(
    table: &Table,
    batch_size: usize,
    deadline: Instant,
) -> Result<v1::TransitionBatch, TableError> {
    let c = table.config();
    let b = WireBatchBuilder::with_capacity(c.obs_dim, c.act_dim, batch_size);
    Ok(table.sample_into(batch_size, deadline, b).await?.finish())
}
