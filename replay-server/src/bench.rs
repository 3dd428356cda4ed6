//! The throughput benchmark behind `hwr bench replay`: a real server and real clients over
//! loopback TCP in this process. Inserts come as actor-shaped batches (a failed episode and its
//! hindsight copy, see `episode_batch`) from several concurrent streams, each on its own connection; then several sample streams, each on its own connection,
//! pull batches with K in flight. Reported in transitions per second, with the process's RSS once
//! the table holds all inserted transitions.
//!
//! Inserts are measured twice per round on fresh servers, with the write-ahead log on (every
//! acknowledgement waits for its fsync; the log in a temporary folder under `wal_dir`) and off,
//! so the cost of durability is one figure beside the other. Medians over `rounds`.

use std::sync::Arc;
use std::time::{Duration, Instant};

use proto::replay::{BatchError, TransitionBatch};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::ServerError;
use crate::config::{RateLimiterConfig, ReplayConfig, TableConfig};
use crate::server::ReplayServer;
use replay_client::{ClientError, ReplayClient};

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
    /// Insert rounds (each: log on, then log off); the figures are medians.
    pub rounds: usize,
    /// Where the log-on runs put their log (a fresh temporary folder inside); none = the
    /// system's temporary folder.
    pub wal_dir: Option<std::path::PathBuf>,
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
            rounds: 1,
            wal_dir: None,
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
    /// With the write-ahead log on: acknowledged = fsynced (median over rounds).
    pub insert_per_s: f64,
    /// With the log off (median over rounds).
    pub insert_per_s_no_wal: f64,
    pub insert_per_s_runs: Vec<f64>,
    pub insert_per_s_no_wal_runs: Vec<f64>,
    /// Where the log was written (its temporary folders are removed afterwards).
    pub wal_dir: String,
    /// Group commits (write + fsync) per log-on round, and inserted batches per group commit.
    pub wal_fsyncs: Vec<u64>,
    pub batches_per_fsync: f64,
    /// Log bytes written per inserted transition (records and headers; median over rounds).
    pub wal_bytes_per_transition: f64,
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
    pub rounds: usize,
}

/// Resident set size of this process in MB (10^6 bytes), from /proc (Linux only).
pub fn rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024.0 / 1e6)
}

/// An actor-shaped batch of `n` transitions: a failed episode and its hindsight copy (half each),
/// as an actor's drain sends them. Within an episode the position (the first 2 observation
/// numbers) moves by unit steps, while the goal and the workspace latent (the rest) stay the same;
/// rewards are the step cost but for the last step (a collision, or the relabeled goal). This
/// shape is what the log's run-length columns are for, so the bench must not use random rows.
fn episode_batch(obs_dim: usize, act_dim: usize, n: usize, seed: u64) -> TransitionBatch {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut b = TransitionBatch::with_capacity(obs_dim, act_dim, n);
    let real = n.div_ceil(2);
    for (len, hindsight) in [(real, false), (n - real, true)] {
        let fixed: Vec<f32> = (2..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut pos = [
            rng.random_range(0.0..32.0f32),
            rng.random_range(0.0..32.0f32),
        ];
        for i in 0..len {
            let angle = rng.random_range(0.0..std::f32::consts::TAU);
            let step = [angle.cos(), angle.sin()];
            let a: Vec<f32> = (0..act_dim).map(|k| step[k % 2]).collect();
            let o: Vec<f32> = pos.iter().chain(&fixed).copied().take(obs_dim).collect();
            pos = [pos[0] + step[0], pos[1] + step[1]];
            let no: Vec<f32> = pos.iter().chain(&fixed).copied().take(obs_dim).collect();
            let last = i + 1 == len;
            let reward = match (last, hindsight) {
                (false, _) => -0.06,
                (true, false) => -7.0,
                (true, true) => 8.0,
            };
            b.push(&o, &a, reward, &no, last, hindsight);
        }
    }
    b
}

fn joined<T>(r: Result<Result<T, BenchError>, tokio::task::JoinError>) -> Result<T, BenchError> {
    r.map_err(|e| BenchError::Failed(format!("bench task failed: {e}")))?
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// A server serving over loopback TCP.
struct Running {
    server: Arc<ReplayServer>,
    uri: String,
    stop: tokio::sync::oneshot::Sender<()>,
    serving: tokio::task::JoinHandle<Result<Option<crate::checkpoint::Written>, ServerError>>,
}

impl Running {
    async fn start(cfg: ReplayConfig) -> Result<Self, BenchError> {
        let server = Arc::new(ReplayServer::new(cfg).await?);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let uri = format!("http://{}", listener.local_addr()?);
        let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let srv = server.clone();
        let serving = tokio::spawn(async move {
            srv.serve(
                listener.into(),
                &transport::ServerSecurity::insecure(),
                async move {
                    let _ = stop_rx.await;
                },
            )
            .await
        });
        Ok(Self {
            server,
            uri,
            stop,
            serving,
        })
    }

    async fn stop(self) -> Result<(), BenchError> {
        let _ = self.stop.send(());
        self.serving
            .await
            .map_err(|e| BenchError::Failed(format!("server task failed: {e}")))??;
        Ok(())
    }
}

/// Inserts `o.transitions` over `o.streams` streams; returns (inserted, seconds).
async fn insert_phase(uri: &str, o: &BenchOptions) -> Result<(usize, f64), BenchError> {
    // Each stream sends pre-encoded episodes (an actor encodes each episode once; that cost is
    // the actor's, not the server's).
    let per_stream = o.transitions.div_ceil(o.streams);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for s in 0..o.streams {
        let uri = uri.to_string();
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
    Ok((inserted, started.elapsed().as_secs_f64()))
}

/// Runs the benchmark. Call inside a multi-threaded Tokio runtime.
pub async fn run(o: BenchOptions) -> Result<BenchReport, BenchError> {
    if o.streams == 0
        || o.sample_streams == 0
        || o.episode == 0
        || o.transitions == 0
        || o.batch == 0
        || o.rounds == 0
    {
        return Err(BenchError::Failed(
            "streams, sample streams, episode, batch, transitions and rounds must be at least 1"
                .into(),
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
    let wal_parent = o.wal_dir.clone().unwrap_or_else(std::env::temp_dir);
    let (mut on, mut off, mut fsyncs) = (Vec::new(), Vec::new(), Vec::new());
    let mut wal_bytes = Vec::new();
    let (mut rss_at, mut insert_seconds, mut batches) = (None, 0.0, 0usize);
    let mut sampled = None;
    for round in 0..o.rounds {
        for wal in [true, false] {
            let dir = tempfile::Builder::new()
                .prefix("hwr-bench-wal-")
                .tempdir_in(&wal_parent)?;
            let cfg = ReplayConfig {
                listen: "127.0.0.1:0".into(),
                metrics_listen: String::new(),
                max_message_bytes: 16 << 20,
                tables: vec![table.clone()],
                checkpoint_dir: wal.then(|| dir.path().to_owned()),
                wal,
                ..ReplayConfig::default()
            };
            let running = Running::start(cfg).await?;
            let (inserted, secs) = insert_phase(&running.uri, &o).await?;
            let size = running.server.info().first().map(|t| t.size).unwrap_or(0);
            if size as usize != o.transitions {
                return Err(BenchError::Failed(format!(
                    "table holds {size} transitions after inserting {inserted}"
                )));
            }
            let rate = inserted as f64 / secs;
            if wal {
                on.push(rate);
                insert_seconds = secs;
                batches = inserted.div_ceil(o.episode);
                if let Some(w) = running.server.wal() {
                    fsyncs.push(w.flushes());
                    wal_bytes.push(w.bytes_since_checkpoint() as f64 / inserted.max(1) as f64);
                }
                if round == 0 {
                    rss_at = rss_mb();
                }
                if round + 1 == o.rounds {
                    sampled = Some(sample_phase(&running.uri, &o).await?);
                }
            } else {
                off.push(rate);
            }
            running.stop().await?;
        }
    }
    let (sampled, sample_seconds) = sampled.unwrap_or((0, 1.0));
    let mean_fsyncs = fsyncs.iter().sum::<u64>() as f64 / fsyncs.len().max(1) as f64;
    Ok(BenchReport {
        insert_per_s: median(&on),
        insert_per_s_no_wal: median(&off),
        insert_per_s_runs: on,
        insert_per_s_no_wal_runs: off,
        wal_dir: wal_parent.display().to_string(),
        batches_per_fsync: batches as f64 / mean_fsyncs.max(1.0),
        wal_bytes_per_transition: median(&wal_bytes),
        wal_fsyncs: fsyncs,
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
        rounds: o.rounds,
    })
}

/// Samples for `o.sample_for` over `o.sample_streams` streams; returns (sampled, seconds). The
/// client decodes and validates every batch, as a learner would.
async fn sample_phase(uri: &str, o: &BenchOptions) -> Result<(usize, f64), BenchError> {
    let started = Instant::now();
    let until = started + o.sample_for;
    let mut tasks = Vec::new();
    for _ in 0..o.sample_streams {
        let uri = uri.to_string();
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
    Ok((sampled, started.elapsed().as_secs_f64()))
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
        assert!(r.insert_per_s_no_wal > 0.0, "{r:?}");
        assert_eq!(r.transitions, 20_000);
        // The log-on run really went through the log: at least one group commit, and never
        // more batches per fsync than batches.
        assert_eq!(r.wal_fsyncs.len(), 1);
        assert!(r.wal_fsyncs[0] >= 1, "{r:?}");
        assert!(
            r.batches_per_fsync >= 1.0 && r.batches_per_fsync <= 400.0,
            "{r:?}"
        );
    }
}
