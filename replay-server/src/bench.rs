//! The throughput benchmark behind `hwr bench replay`: a real server and real clients over
//! loopback TCP in this process. Inserts come as episode-sized batches from several concurrent
//! streams, each on its own connection; then several sample streams, each on its own connection,
//! pull batches with K in flight. Reported in transitions per second, with the process's RSS once
//! the table holds all inserted transitions.

use std::sync::Arc;
use std::time::{Duration, Instant};

use proto::replay::{BatchError, TransitionBatch};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::ServerError;
use crate::client::{ClientError, ReplayClient};
use crate::config::{RateLimiterConfig, ReplayConfig, TableConfig};
use crate::server::ReplayServer;

#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub transitions: usize,
    pub streams: usize,
    pub episode: usize,
    pub window: usize,
    pub batch: usize,
    pub sample_streams: usize,
    pub in_flight: usize,
    pub sample_for: Duration,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            transitions: 1_000_000,
            streams: 4,
            episode: 50,
            window: 16,
            batch: 256,
            sample_streams: 2,
            in_flight: 8,
            sample_for: Duration::from_secs(3),
            obs_dim: 20,
            act_dim: 2,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Server(#[from] ServerError),
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error(transparent)]
    Batch(#[from] BatchError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Failed(String),
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub insert_per_s: f64,
    pub sample_per_s: f64,
    /// Process RSS once the table holds `transitions` rows (the name assumes the default 1M).
    pub rss_mb_at_1m: Option<f64>,
    /// Process RSS before the server was created (the binary, its libraries, the runtime).
    pub rss_mb_before_server: Option<f64>,
    /// `rss_mb_at_1m - rss_mb_before_server`: what the server and its clients added.
    pub rss_mb_growth: Option<f64>,
    /// The table's payload: capacity x row bytes.
    pub table_mb: f64,
    pub transitions: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub streams: usize,
    pub episode: usize,
    pub batch: usize,
    pub sample_streams: usize,
    pub in_flight: usize,
    pub insert_seconds: f64,
    pub sample_seconds: f64,
}

/// Resident set size of this process in MB (10^6 bytes), from /proc (Linux only).
pub fn rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0 / 1e6)
}

fn episode_batch(obs_dim: usize, act_dim: usize, n: usize, seed: u64) -> TransitionBatch {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut b = TransitionBatch::with_capacity(obs_dim, act_dim, n);
    for i in 0..n {
        let o: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let a: Vec<f32> = (0..act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let no: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.push(&o, &a, -0.06, &no, i + 1 == n, i % 2 == 1);
    }
    b
}

fn joined<T>(r: Result<Result<T, BenchError>, tokio::task::JoinError>) -> Result<T, BenchError> {
    r.map_err(|e| BenchError::Failed(format!("bench task failed: {e}")))?
}

/// Runs the benchmark. Call inside a multi-threaded Tokio runtime.
pub async fn run(o: BenchOptions) -> Result<BenchReport, BenchError> {
    if o.streams == 0
        || o.sample_streams == 0
        || o.episode == 0
        || o.transitions == 0
        || o.batch == 0
    {
        return Err(BenchError::Failed(
            "streams, sample streams, episode, batch and transitions must be at least 1".into(),
        ));
    }
    let rss_before = rss_mb();
    let table = TableConfig {
        name: "bench".into(),
        obs_dim: o.obs_dim,
        act_dim: o.act_dim,
        capacity: o.transitions,
        seed: Some(1),
        rate_limiter: RateLimiterConfig::disabled(),
    };
    let table_mb = (table.row_bytes() * table.capacity) as f64 / 1e6;
    let cfg = ReplayConfig {
        listen: "127.0.0.1:0".into(),
        metrics_listen: String::new(),
        max_message_bytes: 16 << 20,
        tables: vec![table],
        ..ReplayConfig::default()
    };
    let server = Arc::new(ReplayServer::new(cfg).await?);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let uri = format!("http://{}", listener.local_addr()?);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let srv = server.clone();
    let serving = tokio::spawn(async move {
        srv.serve(listener, async move {
            let _ = stop_rx.await;
        })
        .await
    });

    // Inserts: each stream sends pre-encoded episodes (an actor encodes each episode once; that
    // cost is the actor's, not the server's).
    let per_stream = o.transitions.div_ceil(o.streams);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for s in 0..o.streams {
        let uri = uri.clone();
        let o = o.clone();
        let quota = per_stream.min(o.transitions.saturating_sub(s * per_stream));
        tasks.push(tokio::spawn(async move {
            let client = ReplayClient::connect(&uri, Duration::from_secs(5)).await?;
            let wires: Vec<_> = (0..8)
                .map(|k| {
                    episode_batch(o.obs_dim, o.act_dim, o.episode, (s * 8 + k) as u64).to_wire()
                })
                .collect::<Result<_, _>>()?;
            let mut stream = client
                .insert_stream("bench", Duration::from_secs(10), o.window)
                .await?;
            let mut sent = 0usize;
            let mut k = 0;
            while sent < quota {
                let n = o.episode.min(quota - sent);
                let wire = if n == o.episode {
                    wires[k % wires.len()].clone()
                } else {
                    episode_batch(o.obs_dim, o.act_dim, n, 99).to_wire()?
                };
                stream.send_wire(wire).await?;
                stream.take_acks();
                sent += n;
                k += 1;
            }
            stream.finish().await?;
            Ok::<_, BenchError>(sent)
        }));
    }
    let mut inserted = 0;
    for t in tasks {
        inserted += joined(t.await)?;
    }
    let insert_seconds = started.elapsed().as_secs_f64();
    let rss_at = rss_mb();
    let size = server.info().first().map(|t| t.size).unwrap_or(0);
    if size as usize != o.transitions {
        return Err(BenchError::Failed(format!(
            "table holds {size} transitions after inserting {inserted}"
        )));
    }

    // Samples: the client decodes and validates every batch, as a learner would.
    let started = Instant::now();
    let until = started + o.sample_for;
    let mut tasks = Vec::new();
    for _ in 0..o.sample_streams {
        let uri = uri.clone();
        let (batch, k) = (o.batch, o.in_flight);
        tasks.push(tokio::spawn(async move {
            let client = ReplayClient::connect(&uri, Duration::from_secs(5)).await?;
            let mut stream = client
                .sample_stream("bench", batch, k, Duration::from_secs(10))
                .await?;
            let mut got = 0usize;
            while Instant::now() < until {
                match stream.next().await {
                    Some(b) => got += b?.len(),
                    None => return Err(BenchError::Failed("sample stream ended early".into())),
                }
            }
            Ok::<_, BenchError>(got)
        }));
    }
    let mut sampled = 0;
    for t in tasks {
        sampled += joined(t.await)?;
    }
    let sample_seconds = started.elapsed().as_secs_f64();
    let _ = stop_tx.send(());
    serving
        .await
        .map_err(|e| BenchError::Failed(format!("server task failed: {e}")))??;
    Ok(BenchReport {
        insert_per_s: inserted as f64 / insert_seconds,
        sample_per_s: sampled as f64 / sample_seconds,
        rss_mb_at_1m: rss_at,
        rss_mb_before_server: rss_before,
        rss_mb_growth: rss_at.zip(rss_before).map(|(a, b)| a - b),
        table_mb,
        transitions: o.transitions,
        obs_dim: o.obs_dim,
        act_dim: o.act_dim,
        streams: o.streams,
        episode: o.episode,
        batch: o.batch,
        sample_streams: o.sample_streams,
        in_flight: o.in_flight,
        insert_seconds,
        sample_seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small run end to end: the figures are positive and every inserted row was stored.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn small_run_reports_real_figures() {
        let r = run(BenchOptions {
            transitions: 20_000,
            streams: 2,
            sample_for: Duration::from_millis(200),
            ..BenchOptions::default()
        })
        .await
        .expect("bench runs");
        assert!(r.insert_per_s > 0.0 && r.sample_per_s > 0.0, "{r:?}");
        assert_eq!(r.transitions, 20_000);
    }
}
