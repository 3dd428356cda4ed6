//! The replay service over real gRPC on loopback TCP: the happy path, every bad input, deadlines,
//! dead servers, graceful shutdown with a final checkpoint, and restore.

use std::ops::Range;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use proto::replay::v1::{
    self, InsertRequest, SampleRequest, SampleStreamRequest,
    replay_service_client::ReplayServiceClient,
};
use proto::replay::{TableInfo, TransitionBatch};
use replay_client::{ClientError, InsertStream, ReplayClient};
use replay_server::{RateLimiterConfig, ReplayConfig, ReplayServer, TableConfig};
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::Code;
use tonic::transport::Channel;

struct Running {
    server: Arc<ReplayServer>,
    uri: String,
    stop: Option<oneshot::Sender<()>>,
    task:
        JoinHandle<Result<Option<replay_server::checkpoint::Written>, replay_server::ServerError>>,
}

impl Running {
    async fn stop(mut self) -> Option<replay_server::checkpoint::Written> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        tokio::time::timeout(Duration::from_secs(20), self.task)
            .await
            .expect("shutdown finished in time")
            .expect("serve task joined")
            .expect("serve ended cleanly")
    }
}

fn table(name: &str, capacity: usize, limiter: RateLimiterConfig) -> TableConfig {
    TableConfig {
        name: name.into(),
        obs_dim: 4,
        act_dim: 2,
        capacity,
        seed: Some(3),
        rate_limiter: limiter,
    }
}

fn config(tables: Vec<TableConfig>) -> ReplayConfig {
    ReplayConfig {
        listen: "127.0.0.1:0".into(),
        metrics_listen: String::new(),
        max_message_bytes: 64 * 1024,
        max_wait: Duration::from_secs(5),
        shutdown_grace: Duration::from_secs(3),
        tables,
        ..ReplayConfig::default()
    }
}

/// `config(tables)`, checkpointing into `dir`.
fn checkpointed(dir: &Path, tables: Vec<TableConfig>) -> ReplayConfig {
    ReplayConfig {
        checkpoint_dir: Some(dir.to_owned()),
        ..config(tables)
    }
}

async fn start(cfg: ReplayConfig) -> Running {
    let server = Arc::new(ReplayServer::new(cfg).await.expect("server starts"));
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let uri = format!("http://{}", listener.local_addr().expect("addr"));
    let (tx, rx) = oneshot::channel::<()>();
    let s = server.clone();
    let task = tokio::spawn(async move {
        s.serve(
            listener.into(),
            &transport::ServerSecurity::insecure(),
            async move {
                let _ = rx.await;
            },
        )
        .await
    });
    Running {
        server,
        uri,
        stop: Some(tx),
        task,
    }
}

/// A batch whose rows carry their id in `reward`.
fn batch(ids: Range<u32>, obs_dim: usize, hindsight: bool) -> TransitionBatch {
    let mut b = TransitionBatch::with_capacity(obs_dim, 2, ids.len());
    for id in ids {
        let v = id as f32;
        let o: Vec<f32> = (0..obs_dim).map(|k| v + k as f32 * 0.1).collect();
        b.push(&o, &[v, -v], v, &o, id % 4 == 0, hindsight);
    }
    b
}

async fn client(uri: &str) -> ReplayClient {
    ReplayClient::connect(uri, Duration::from_secs(5))
        .await
        .expect("connects")
}

/// The wire form of `batch(ids, obs_dim, false)`.
fn wire(ids: Range<u32>, obs_dim: usize) -> v1::TransitionBatch {
    batch(ids, obs_dim, false).to_wire().expect("valid")
}

/// An insert stream into `table` that may keep `window` batches unacknowledged.
async fn insert_stream(
    c: &ReplayClient,
    table: &str,
    batch_timeout: Duration,
    window: usize,
) -> InsertStream {
    c.insert_stream(table, batch_timeout, window)
        .await
        .expect("stream")
}

/// An insert stream into `t` as `writer`, numbering batches from `first_seq`.
async fn writer_stream(
    c: &ReplayClient,
    writer: &str,
    first_seq: u64,
    batch_timeout: Duration,
) -> InsertStream {
    c.insert_stream_as("t", writer, first_seq, batch_timeout, 4)
        .await
        .expect("stream")
}

/// Sends `count` batches of ten rows, ids 0..10, 10..20, …; batch `k` is hindsight when
/// `hindsight(k)`. Acknowledgements are not awaited.
async fn send_tens(s: &mut InsertStream, count: u32, hindsight: impl Fn(u32) -> bool) {
    for k in 0..count {
        s.send(&batch(k * 10..k * 10 + 10, 4, hindsight(k)))
            .await
            .expect("sent");
    }
}

/// Inserts the real rows `ids` and says whether the server had stored them already.
async fn is_duplicate(s: &mut InsertStream, ids: Range<u32>) -> bool {
    s.insert(&batch(ids, 4, false))
        .await
        .expect("ack")
        .duplicate
}

async fn channel(uri: &str) -> Channel {
    Channel::from_shared(uri.to_string())
        .expect("uri")
        .connect()
        .await
        .expect("connects")
}

async fn raw(uri: &str) -> ReplayServiceClient<Channel> {
    ReplayServiceClient::new(channel(uri).await)
        .max_encoding_message_size(8 << 20)
        .max_decoding_message_size(8 << 20)
}

use tonic_health::ServingStatus;

/// The replay service's status as the extra health service reports it.
async fn health(server: &ReplayServer) -> ServingStatus {
    use tonic_health::pb::health_server::Health;
    let svc = tonic_health::server::HealthService::from_health_reporter(server.health_reporter());
    let r = svc
        .check(tonic::Request::new(tonic_health::pb::HealthCheckRequest {
            service: "hwr.replay.v1.ReplayService".into(),
        }))
        .await
        .expect("health")
        .into_inner();
    match r.status {
        1 => ServingStatus::Serving,
        2 => ServingStatus::NotServing,
        _ => ServingStatus::Unknown,
    }
}

async fn table_info(c: &ReplayClient, table: &str) -> TableInfo {
    let tables = c.info(Some(table)).await.expect("info");
    tables.into_iter().next().expect("the table")
}

async fn size(c: &ReplayClient, table: &str) -> u64 {
    table_info(c, table).await.size
}

#[tokio::test]
async fn insert_sample_info_over_grpc() {
    let run = start(config(vec![table("t", 100, RateLimiterConfig::disabled())])).await;
    let c = client(&run.uri).await;
    let mut s = insert_stream(&c, "t", Duration::from_secs(2), 4).await;
    send_tens(&mut s, 6, |k| k % 2 == 1).await;
    let acks = s.finish().await.expect("all acknowledged");
    assert_eq!(
        acks.iter().map(|a| a.sequence).collect::<Vec<_>>(),
        vec![1, 2, 3, 4, 5, 6]
    );
    assert!(acks.iter().all(|a| a.stored == 10));
    assert_eq!(acks[5].table_size, 60);

    let info = table_info(&c, "t").await;
    assert_eq!((info.size, info.capacity), (60, 100));
    assert_eq!((info.inserted_real, info.inserted_hindsight), (30, 30));

    let b = c
        .sample("t", 32, Duration::from_secs(2))
        .await
        .expect("sample");
    assert_eq!(b.len(), 32);
    b.validate().expect("valid");
    for i in 0..32 {
        // Rows come back intact: every column agrees with the id.
        let id = b.reward[i];
        assert_eq!(b.obs[i * 4], id);
        assert_eq!(b.action[i * 2 + 1], -id);
        assert_eq!(b.hindsight[i], (id as u32 / 10) % 2 == 1);
    }
    let mut st = c
        .sample_stream("t", 16, 2, Duration::from_secs(2))
        .await
        .expect("stream");
    for _ in 0..5 {
        let b = st.next().await.expect("a batch").expect("ok");
        assert_eq!(b.len(), 16);
    }
    drop(st);
    let info = &c.info(None).await.expect("info")[0];
    assert!(info.sampled >= 32 + 5 * 16);

    // Health says SERVING; metrics show the counters.
    let mut h = tonic_health::pb::health_client::HealthClient::new(channel(&run.uri).await);
    let r = h
        .check(tonic_health::pb::HealthCheckRequest {
            service: "hwr.replay.v1.ReplayService".into(),
        })
        .await
        .expect("health")
        .into_inner();
    assert_eq!(
        r.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    let m = run.server.metrics_text();
    assert!(
        m.contains("hwr_replay_inserted_total{table=\"t\",kind=\"real\"} 30"),
        "{m}"
    );
    assert!(m.contains("hwr_replay_size{table=\"t\"} 60"), "{m}");
    assert!(
        run.stop().await.is_none(),
        "no checkpoint dir, no final checkpoint"
    );
}

/// Sends one request on a fresh insert stream and returns the status the stream ends with.
async fn insert_status(
    raw: &mut ReplayServiceClient<Channel>,
    req: InsertRequest,
) -> tonic::Status {
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    tx.send(req).await.expect("queued");
    let mut acks = raw
        .insert(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .expect("stream opens")
        .into_inner();
    let r = tokio::time::timeout(Duration::from_secs(5), acks.message())
        .await
        .expect("answered in time");
    drop(tx);
    match r {
        Err(s) => s,
        Ok(other) => panic!("expected an error status, got {other:?}"),
    }
}

/// `wire` with `change` applied, in a request to table `t`.
fn changed(
    wire: &v1::TransitionBatch,
    change: impl FnOnce(&mut v1::TransitionBatch),
) -> InsertRequest {
    let mut w = wire.clone();
    change(&mut w);
    req("t", 1, w)
}

/// `column` with its `index`-th f32 replaced by `value`.
fn with_f32(column: &bytes::Bytes, index: usize, value: f32) -> bytes::Bytes {
    let mut c = column.to_vec();
    c[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes());
    c.into()
}

fn req(table: &str, seq: u64, wire: v1::TransitionBatch) -> InsertRequest {
    InsertRequest {
        table: table.into(),
        sequence: seq,
        batch: Some(wire),
        timeout_ms: 1000,
        writer: String::new(),
    }
}

#[tokio::test]
async fn every_bad_input_gets_a_precise_error_and_stores_nothing() {
    let run = start(config(vec![table("t", 100, RateLimiterConfig::disabled())])).await;
    let c = client(&run.uri).await;
    let mut r = raw(&run.uri).await;
    insert_stream(&c, "t", Duration::from_secs(2), 1)
        .await
        .insert(&batch(0..10, 4, false))
        .await
        .expect("seed rows");
    let good = wire(0..5, 4);
    let before = c.info(Some("t")).await.expect("info");

    let empty = v1::TransitionBatch {
        count: 0,
        obs_dim: 4,
        act_dim: 2,
        ..Default::default()
    };
    let no_batch = InsertRequest {
        table: "t".into(),
        sequence: 1,
        batch: None,
        timeout_ms: 0,
        writer: String::new(),
    };
    let cases: Vec<(&str, InsertRequest, Code, &str)> = vec![
        (
            "wrong obs_dim",
            req("t", 1, wire(0..5, 3)),
            Code::InvalidArgument,
            "table `t` has obs_dim 4, the batch has 3",
        ),
        (
            "wrong act_dim",
            changed(&good, |w| {
                w.act_dim = 3;
                w.action = vec![0u8; 5 * 3 * 4].into();
            }),
            Code::InvalidArgument,
            "act_dim 2, the batch has 3",
        ),
        (
            "lengths disagree",
            changed(&good, |w| {
                w.next_obs = w.next_obs.slice(..w.next_obs.len() - 4)
            }),
            Code::InvalidArgument,
            "column `next_obs` has 76 bytes, expected 80",
        ),
        (
            "count disagrees",
            changed(&good, |w| w.count = 6),
            Code::InvalidArgument,
            "column `obs` has 80 bytes, expected 96",
        ),
        (
            "NaN",
            changed(&good, |w| w.obs = with_f32(&w.obs, 2, f32::NAN)),
            Code::InvalidArgument,
            "column `obs` row 0 element 2 is NaN",
        ),
        (
            "inf",
            changed(&good, |w| {
                w.reward = with_f32(&w.reward, 3, f32::NEG_INFINITY)
            }),
            Code::InvalidArgument,
            "column `reward` row 3 element 0 is -inf",
        ),
        (
            "empty batch",
            req("t", 1, empty),
            Code::InvalidArgument,
            "empty batch",
        ),
        ("no batch", no_batch, Code::InvalidArgument, "no batch"),
        (
            "unknown table",
            req("nope", 1, good.clone()),
            Code::NotFound,
            "unknown table `nope`; this server has: t",
        ),
        (
            "over capacity",
            req("t", 1, wire(0..101, 4)),
            Code::InvalidArgument,
            "batch of 101 transitions exceeds table `t`'s capacity of 100",
        ),
        // 1000 rows x 4 obs: about 48 KB of columns fits under 64 KiB; 2000 rows does not.
        (
            "oversize message",
            req("t", 1, wire(0..2000, 4)),
            Code::ResourceExhausted,
            "exceeds the server's message limit of 65536 bytes",
        ),
    ];
    for (what, request, code, needle) in cases {
        let s = insert_status(&mut r, request).await;
        assert_eq!(s.code(), code, "{what}: {s:?}");
        assert!(
            s.message().contains(needle),
            "{what}: {:?} lacks {needle:?}",
            s.message()
        );
        assert_eq!(
            c.info(Some("t")).await.expect("info"),
            before,
            "{what} changed the table"
        );
    }

    // A bad batch in the middle of a stream: the ones before it stay, the stream ends.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(req("t", 7, good.clone())).await.expect("q");
    tx.send(req("t", 7, good.clone())).await.expect("q");
    let mut acks = r
        .insert(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .expect("opens")
        .into_inner();
    assert_eq!(
        acks.message().await.expect("ack").expect("some").sequence,
        7
    );
    let s = acks.message().await.expect_err("repeat seq refused");
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(
        s.message().contains("sequence numbers must increase"),
        "{s:?}"
    );
    assert_eq!(size(&c, "t").await, 15);

    // Sampling mistakes.
    let sample = |table: &str, n: u32| SampleRequest {
        table: table.into(),
        batch_size: n,
        timeout_ms: 500,
    };
    for (what, rq, code, needle) in [
        (
            "batch 0",
            sample("t", 0),
            Code::InvalidArgument,
            "batch_size must be at least 1",
        ),
        (
            "above capacity",
            sample("t", 101),
            Code::InvalidArgument,
            "batch_size 101 exceeds table `t`'s capacity of 100",
        ),
        (
            "unknown table",
            sample("nope", 1),
            Code::NotFound,
            "unknown table `nope`",
        ),
    ] {
        let s = r.sample(rq).await.expect_err(what);
        assert_eq!(s.code(), code, "{what}: {s:?}");
        assert!(s.message().contains(needle), "{what}: {:?}", s.message());
    }
    // A batch too large for one message (capacity allows it, the message limit does not).
    let big = start(config(vec![table(
        "big",
        10_000,
        RateLimiterConfig::disabled(),
    )]))
    .await;
    let mut rb = raw(&big.uri).await;
    let s = rb.sample(sample("big", 5000)).await.expect_err("too big");
    assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
    assert!(
        s.message()
            .contains("over the message limit of 65536 bytes"),
        "{s:?}"
    );
    big.stop().await;
    let s = r
        .sample_stream(SampleStreamRequest {
            table: "t".into(),
            batch_size: 4,
            timeout_ms: 100,
            max_in_flight: 65,
            max_batches: 1,
        })
        .await
        .expect_err("too many in flight");
    assert_eq!(s.code(), Code::InvalidArgument);

    // The server kept serving throughout.
    let b = c
        .sample("t", 8, Duration::from_secs(2))
        .await
        .expect("still serving");
    assert_eq!(b.len(), 8);
    let s = c.checkpoint().await.expect_err("no checkpoint dir");
    assert_eq!(s.code(), Code::FailedPrecondition, "{s:?}");
    run.stop().await;
}

#[tokio::test]
async fn blocked_calls_end_with_deadline_exceeded() {
    let lim = RateLimiterConfig {
        enabled: true,
        samples_per_insert: 1.0,
        min_size_to_sample: 4,
        error_buffer: Some(1.0),
    };
    let run = start(config(vec![table("t", 100, lim)])).await;
    let c = client(&run.uri).await;

    // Warming up: a sample waits, then DEADLINE_EXCEEDED from the server, with the reason.
    let t0 = Instant::now();
    let e = c
        .sample("t", 2, Duration::from_millis(400))
        .await
        .expect_err("warming up");
    let took = t0.elapsed();
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e}");
    assert!(
        matches!(&e, ClientError::Rpc(s) if s.message().contains("warming up")),
        "{e}"
    );
    assert!(took < Duration::from_secs(3), "took {took:?}");
    // The sample stream variant too.
    let mut st = c
        .sample_stream("t", 2, 2, Duration::from_millis(400))
        .await
        .expect("opens");
    let e = st.next().await.expect("an item").expect_err("warming up");
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e}");

    // Fill past the ratio: the next real insert waits for the learner, then gives up.
    let mut s = insert_stream(&c, "t", Duration::from_millis(300), 4).await;
    s.insert(&batch(0..4, 4, false)).await.expect("warm-up");
    s.insert(&batch(4..5, 4, false))
        .await
        .expect("within the buffer");
    // Hindsight-only batches are never held back.
    s.insert(&batch(100..110, 4, true))
        .await
        .expect("hindsight passes");
    let t0 = Instant::now();
    let e = s
        .insert(&batch(5..6, 4, false))
        .await
        .expect_err("learner behind");
    assert_eq!(e.code(), Code::DeadlineExceeded, "{e}");
    assert!(e.to_string().contains("the learner is behind"), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(3));
    let info = table_info(&c, "t").await;
    assert_eq!((info.inserted_real, info.inserted_hindsight), (5, 10));
    assert!(
        info.insert_blocked_seconds > 0.2 && info.sample_blocked_seconds > 0.5,
        "{info:?}"
    );

    // A sample makes room; a fresh stream's insert now goes through.
    c.sample("t", 1, Duration::from_secs(1))
        .await
        .expect("admitted");
    let mut s = insert_stream(&c, "t", Duration::from_secs(1), 1).await;
    s.insert(&batch(5..6, 4, false))
        .await
        .expect("admitted after the sample");
    run.stop().await;
}

#[tokio::test]
async fn a_dead_server_gives_errors_not_hangs() {
    // Nothing listening: a refused connection.
    let l = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = l.local_addr().expect("addr");
    drop(l);
    let t0 = Instant::now();
    let r = ReplayClient::connect(&format!("http://{addr}"), Duration::from_secs(1)).await;
    assert!(r.is_err());
    assert!(t0.elapsed() < Duration::from_secs(5));

    // A black hole: accepts TCP, never speaks HTTP/2.
    let hole = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = hole.local_addr().expect("addr");
    let holder = tokio::spawn(async move {
        let mut keep = Vec::new();
        while let Ok((s, _)) = hole.accept().await {
            keep.push(s);
        }
    });
    // Connecting may succeed (HTTP/2 is set up lazily); the first call must then fail in time.
    let t0 = Instant::now();
    let outcome = tokio::time::timeout(Duration::from_secs(20), async {
        let c = ReplayClient::connect(&format!("http://{addr}"), Duration::from_secs(1)).await?;
        let c = c.configured(replay_client::ClientConfig {
            call_timeout: Duration::from_secs(1),
            ..Default::default()
        });
        c.info(None).await
    })
    .await
    .expect("the client itself gave up");
    assert!(outcome.is_err(), "got an answer from a black hole?");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "took {:?}",
        t0.elapsed()
    );
    holder.abort();

    // A server that goes away under an open stream and a waiting sample.
    let run = start(config(vec![table("t", 100, RateLimiterConfig::default())])).await;
    let c = client(&run.uri).await;
    let mut s = insert_stream(&c, "t", Duration::from_secs(2), 2).await;
    s.insert(&batch(0..3, 4, false)).await.expect("stored");
    let c2 = c.clone();
    let waiting = tokio::spawn(async move { c2.sample("t", 1, Duration::from_secs(30)).await });
    tokio::time::sleep(Duration::from_millis(100)).await;
    run.stop().await;
    let e = tokio::time::timeout(Duration::from_secs(10), waiting)
        .await
        .expect("the waiting sample returned")
        .expect("joined")
        .expect_err("server gone");
    assert!(
        matches!(e.code(), Code::Unavailable | Code::Cancelled),
        "{e}"
    );
    let e = tokio::time::timeout(Duration::from_secs(10), s.insert(&batch(3..4, 4, false)))
        .await
        .expect("the insert returned")
        .expect_err("server gone");
    assert_eq!(e.code(), Code::Unavailable, "{e}");
    let e = tokio::time::timeout(Duration::from_secs(15), c.info(None))
        .await
        .expect("info returned")
        .expect_err("server gone");
    assert!(
        matches!(e.code(), Code::Unavailable | Code::DeadlineExceeded),
        "{e}"
    );
}

#[tokio::test]
async fn shutdown_checkpoints_and_restart_restores() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = checkpointed(
        dir.path(),
        vec![
            table("a", 50, RateLimiterConfig::disabled()),
            table("b", 50, RateLimiterConfig::disabled()),
        ],
    );
    let run = start(cfg.clone()).await;
    let c = client(&run.uri).await;
    let mut s = insert_stream(&c, "a", Duration::from_secs(2), 8).await;
    send_tens(&mut s, 8, |k| k % 3 == 0).await;
    s.flush().await.expect("acknowledged");
    // An explicit checkpoint, then more data that only the final checkpoint holds.
    let ck = c.checkpoint().await.expect("checkpoint");
    assert_eq!(ck.transitions, 50);
    let mut s2 = insert_stream(&c, "b", Duration::from_secs(2), 1).await;
    s2.insert(&batch(0..7, 4, true)).await.expect("stored");
    c.sample("a", 20, Duration::from_secs(1))
        .await
        .expect("sample");
    let before = c.info(None).await.expect("info");
    let server = run.server.clone();
    assert_eq!(health(&server).await, ServingStatus::Serving);
    // The open stream is ended by the shutdown, not left hanging.
    let w = run.stop().await.expect("final checkpoint written");
    assert_eq!(health(&server).await, ServingStatus::NotServing);
    assert_eq!(w.transitions, 57);
    let e = s
        .insert(&batch(80..81, 4, false))
        .await
        .expect_err("stream ended");
    assert_eq!(e.code(), Code::Unavailable, "{e}");

    let run = start(cfg).await;
    let c = client(&run.uri).await;
    let after = c.info(None).await.expect("info");
    for (b, a) in before.iter().zip(&after) {
        assert_eq!(
            (
                b.size,
                b.inserted_real,
                b.inserted_hindsight,
                b.sampled,
                b.evicted
            ),
            (
                a.size,
                a.inserted_real,
                a.inserted_hindsight,
                a.sampled,
                a.evicted
            ),
            "table {}",
            b.name
        );
        assert_eq!(
            a.checkpointed_inserts,
            b.inserted_real + b.inserted_hindsight
        );
    }
    // The newest 50 of a's 80 rows survived, intact.
    let got = c
        .sample("a", 50, Duration::from_secs(1))
        .await
        .expect("sample");
    assert!(
        got.reward.iter().all(|&id| (30.0..80.0).contains(&id)),
        "{:?}",
        got.reward
    );
    for i in 0..50 {
        assert_eq!(got.obs[i * 4 + 1], got.reward[i] + 0.1);
    }
    run.stop().await;
}

#[tokio::test]
async fn periodic_checkpoints_and_the_metrics_endpoint() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let dir = tempfile::tempdir().expect("tempdir");
    let mut cfg = checkpointed(
        dir.path(),
        vec![table("t", 100, RateLimiterConfig::disabled())],
    );
    cfg.checkpoint_every = Some(Duration::from_millis(150));
    cfg.checkpoint_keep = 3;
    let run = start(cfg).await;
    let c = client(&run.uri).await;
    insert_stream(&c, "t", Duration::from_secs(1), 1)
        .await
        .insert(&batch(0..9, 4, false))
        .await
        .expect("stored");
    // Within a few periods a checkpoint holds the 9 rows, without anyone asking.
    let t0 = Instant::now();
    loop {
        let info = table_info(&c, "t").await;
        if info.checkpointed_inserts == 9 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "no periodic checkpoint: {info:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let complete = || {
        let mut v: Vec<String> = std::fs::read_dir(dir.path())
            .expect("ls")
            .filter_map(|e| e.ok())
            .filter(|e| e.path().join("DONE").exists())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    let done = complete();
    assert!(
        !done.is_empty() && done.len() <= 3,
        "{} complete checkpoints",
        done.len()
    );
    // Nothing changes: several periods pass without a new checkpoint.
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(complete(), done, "checkpoints of an unchanged table");

    let ml = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let maddr = ml.local_addr().expect("addr");
    let (mtx, mrx) = oneshot::channel::<()>();
    let metrics = tokio::spawn(replay_server::metrics::serve_metrics(
        run.server.clone(),
        ml,
        async move {
            let _ = mrx.await;
        },
    ));
    let get = |path: &'static str| async move {
        let mut s = tokio::net::TcpStream::connect(maddr)
            .await
            .expect("connect");
        s.write_all(
            format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes(),
        )
        .await
        .expect("write");
        let mut out = String::new();
        tokio::time::timeout(Duration::from_secs(5), s.read_to_string(&mut out))
            .await
            .expect("answered")
            .expect("read");
        out
    };
    let page = get("/metrics").await;
    assert!(page.starts_with("HTTP/1.1 200"), "{page}");
    assert!(
        page.contains("# TYPE hwr_replay_inserted_total counter"),
        "{page}"
    );
    assert!(
        page.contains("hwr_replay_inserted_total{table=\"t\",kind=\"real\"} 9"),
        "{page}"
    );
    assert!(
        page.contains("hwr_replay_blocked_seconds_total{table=\"t\",op=\"insert\"}"),
        "{page}"
    );
    assert!(
        page.contains("hwr_replay_checkpointed_inserts{table=\"t\"} 9"),
        "{page}"
    );
    assert!(get("/nope").await.starts_with("HTTP/1.1 404"));
    let _ = mtx.send(());
    metrics
        .await
        .expect("joined")
        .expect("metrics server ended cleanly");
    run.stop().await.expect("final checkpoint");
}

/// A writer that loses its stream resends what was not acknowledged on a new one; the server
/// stores each batch once, also across a restart from a checkpoint.
#[tokio::test]
async fn writer_resends_are_stored_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = checkpointed(
        dir.path(),
        vec![table("t", 1000, RateLimiterConfig::disabled())],
    );
    let run = start(cfg.clone()).await;
    let c = client(&run.uri).await;
    let mut s = writer_stream(&c, "actor-7", 1, Duration::from_secs(1)).await;
    send_tens(&mut s, 4, |_| false).await;
    s.flush().await.expect("acknowledged");
    assert_eq!(s.next_sequence(), 5);
    // Pretend the acks of 3 and 4 were lost: a new stream resends them, then sends 5.
    let mut s2 = writer_stream(&c, "actor-7", 3, Duration::from_secs(1)).await;
    let a3 = s2.insert(&batch(20..30, 4, false)).await.expect("ack");
    let a4 = s2.insert(&batch(30..40, 4, false)).await.expect("ack");
    let a5 = s2.insert(&batch(40..50, 4, false)).await.expect("ack");
    assert!(
        a3.duplicate && a4.duplicate && !a5.duplicate,
        "{a3:?} {a4:?} {a5:?}"
    );
    assert_eq!((a3.stored, a5.stored), (0, 10));
    let info = table_info(&c, "t").await;
    assert_eq!(
        (info.size, info.inserted_real, info.duplicates, info.writers),
        (50, 50, 2, 1)
    );
    drop((s, s2));
    run.stop().await.expect("final checkpoint");

    let run = start(cfg).await;
    let c = client(&run.uri).await;
    let mut s = writer_stream(&c, "actor-7", 5, Duration::from_secs(1)).await;
    assert!(is_duplicate(&mut s, 40..50).await);
    assert!(!is_duplicate(&mut s, 50..60).await);
    assert_eq!(size(&c, "t").await, 60);
    // An oversize writer id is refused.
    let mut r = raw(&run.uri).await;
    let mut rq = req("t", 1, wire(0..1, 4));
    rq.writer = "w".repeat(300);
    let st = insert_status(&mut r, rq).await;
    assert_eq!(st.code(), Code::InvalidArgument, "{st:?}");
    assert!(st.message().contains("writer id of 300 bytes"), "{st:?}");
    run.stop().await;
}

/// A full disk under the write-ahead log: the insert that hit it and every later one get
/// UNAVAILABLE naming the cause, nothing is acknowledged; a checkpoint (once there is room)
/// makes what is in memory durable and inserts are accepted again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_fails_inserts_with_a_clear_status() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = checkpointed(
        dir.path(),
        vec![table("t", 1000, RateLimiterConfig::disabled())],
    );
    let run = start(cfg).await;
    let c = client(&run.uri).await;
    let mut s = writer_stream(&c, "a", 1, Duration::from_secs(2)).await;
    s.insert(&batch(0..10, 4, false)).await.expect("durable");
    let wal = run.server.wal().expect("the log is on by default").clone();
    wal.inject(replay_server::wal::WalFailPoint::DiskFull);
    let err = s
        .insert(&batch(10..20, 4, false))
        .await
        .expect_err("not acknowledged");
    let ClientError::Rpc(st) = &err else {
        panic!("not a status: {err}")
    };
    assert_eq!(st.code(), Code::Unavailable, "{st:?}");
    assert!(st.message().contains("No space left on device"), "{st:?}");
    assert!(st.message().contains("not acknowledged"), "{st:?}");
    let mut s = writer_stream(&c, "a", 3, Duration::from_secs(2)).await;
    let err = s
        .insert(&batch(20..30, 4, false))
        .await
        .expect_err("refused");
    assert!(err.to_string().contains("No space left on device"), "{err}");
    c.checkpoint().await.expect("a checkpoint resets the log");
    let mut s = writer_stream(&c, "a", 2, Duration::from_secs(2)).await;
    assert!(is_duplicate(&mut s, 10..20).await);
    assert!(!is_duplicate(&mut s, 20..30).await);
    assert_eq!(size(&c, "t").await, 30);
    run.stop().await;
}
