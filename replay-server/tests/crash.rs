//! Real crashes: a server process killed with SIGKILL, then restarted on the same checkpoint dir.
//!
//! What survives is stated in the crate docs: with the write-ahead log on (the default), every
//! acknowledged batch; with it off, everything as of the newest complete checkpoint (batches
//! acknowledged after it are lost, and `Info.checkpointed_inserts` says how far durability
//! reaches).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use proto::replay::{TableInfo, TransitionBatch};
use replay_client::{InsertStream, ReplayClient};

/// The `serve` example, built by `cargo test` next to this test's executable.
fn serve_exe() -> PathBuf {
    let mut p = std::env::current_exe().expect("current exe");
    p.pop(); // deps/
    p.pop(); // release/ (or debug/)
    p.join("examples").join("serve")
}

struct Proc(Child);
impl Proc {
    /// SIGKILL, and wait until the process is gone.
    fn sigkill(&mut self) {
        self.0.kill().expect("SIGKILL");
        self.0.wait().expect("reaped");
    }
}
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(config: &Path) -> (Proc, String) {
    let mut child = Command::new(serve_exe())
        .arg(config)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the `serve` example runs: `cargo test -p replay-server` builds it (a lone `--test crash` does not)");
    let out = child.stdout.take().expect("stdout");
    let mut line = String::new();
    BufReader::new(out).read_line(&mut line).expect("reads");
    let addr = line
        .strip_prefix("LISTENING ")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .trim()
        .to_string();
    (Proc(child), format!("http://{addr}"))
}

/// Starts a server on `config` and connects a client to it.
async fn start(config: &Path) -> (Proc, ReplayClient) {
    let (p, uri) = spawn(config);
    let c = ReplayClient::connect(&uri, Duration::from_secs(5))
        .await
        .expect("connects");
    (p, c)
}

/// Table `t`'s counters.
async fn table_info(c: &ReplayClient) -> TableInfo {
    let tables = c.info(Some("t")).await.expect("info");
    tables.into_iter().next().expect("table t")
}

async fn sample(c: &ReplayClient, batch_size: usize, deadline: Duration) -> TransitionBatch {
    c.sample("t", batch_size, deadline).await.expect("sample")
}

/// Whether every row is whole: each observation starts with its row's reward, the id it was
/// made from.
fn rows_intact(b: &TransitionBatch) -> bool {
    b.obs.chunks(4).zip(&b.reward).all(|(o, r)| o[0] == *r)
}

/// An insert stream into `t` as `writer`, numbering batches from `first_seq`.
async fn writer_stream(c: &ReplayClient, writer: &str, first_seq: u64) -> InsertStream {
    c.insert_stream_as("t", writer, first_seq, Duration::from_secs(5), 4)
        .await
        .expect("writer stream")
}

fn batch(ids: std::ops::Range<u32>) -> TransitionBatch {
    let mut b = TransitionBatch::with_capacity(4, 2, ids.len());
    for id in ids {
        let v = id as f32;
        b.push(
            &[v, v, v, v],
            &[v, -v],
            v,
            &[v, v, v, v],
            false,
            id % 2 == 1,
        );
    }
    b
}

fn write_config(dir: &Path, capacity: usize, chunk_rows: usize, wal: bool) -> PathBuf {
    let cfg = format!(
        "listen = \"127.0.0.1:0\"\nmetrics_listen = \"\"\ncheckpoint_dir = \"{}\"\n\
         checkpoint_chunk_rows = {chunk_rows}\ncheckpoint_keep = 3\nwal = {wal}\n\
         [[tables]]\nname = \"t\"\nobs_dim = 4\nact_dim = 2\ncapacity = {capacity}\n\
         rate_limiter = {{ enabled = false, min_size_to_sample = 0 }}\n",
        dir.join("ckpt").display()
    );
    let path = dir.join("replay.toml");
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(&path, cfg).expect("config written");
    path
}

async fn insert(c: &ReplayClient, rows: std::ops::Range<u32>, per: u32) {
    let mut s = c
        .insert_stream("t", Duration::from_secs(5), 16)
        .await
        .expect("stream");
    let mut k = rows.start;
    while k < rows.end {
        s.send(&batch(k..(k + per).min(rows.end)))
            .await
            .expect("sent");
        k += per;
    }
    s.finish().await.expect("acknowledged");
}

/// Rows 0..3000, a checkpoint, then rows 3000..3500 after it.
async fn fill_past_a_checkpoint(c: &ReplayClient) {
    insert(c, 0..3000, 50).await;
    c.checkpoint().await.expect("checkpoint");
    insert(c, 3000..3500, 50).await;
}

/// With the log off: SIGKILL keeps the newest checkpoint, and Info said beforehand what a crash
/// would lose.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_the_log_sigkill_keeps_the_last_checkpoint_and_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), 10_000, 1024, false);
    let (mut p, c) = start(&config).await;
    // The 500 rows after the checkpoint are acknowledged, but a crash loses them, and Info says
    // so beforehand.
    fill_past_a_checkpoint(&c).await;
    let info = table_info(&c).await;
    assert_eq!((info.size, info.checkpointed_inserts), (3500, 3000));
    p.sigkill();

    let (_p, c) = start(&config).await;
    let info = table_info(&c).await;
    assert_eq!(
        (
            info.size,
            info.inserted_real,
            info.inserted_hindsight,
            info.checkpointed_inserts
        ),
        (3000, 1500, 1500, 3000)
    );
    let b = sample(&c, 256, Duration::from_secs(2)).await;
    assert!(b.reward.iter().all(|&id| id < 3000.0));
    assert!(rows_intact(&b));
}

/// SIGKILL while a checkpoint is being written: the restart restores either the previous
/// checkpoint or the new one if it completed, never a torn one, and serves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_a_checkpoint_restores_a_complete_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    // 200k rows in chunks of 64 take a while to write.
    let config = write_config(dir.path(), 200_000, 64, false);
    let (mut p, c) = start(&config).await;
    insert(&c, 0..1000, 100).await;
    c.checkpoint().await.expect("first checkpoint");
    insert(&c, 1000..200_000, 1000).await;
    let c2 = c.clone();
    let writing = tokio::spawn(async move { c2.checkpoint().await });
    // Kill once the second checkpoint's temporary folder exists, i.e. mid-write.
    let ckpt = dir.path().join("ckpt");
    let t0 = std::time::Instant::now();
    loop {
        let tmp = std::fs::read_dir(&ckpt)
            .expect("ls")
            .filter_map(|e| e.ok())
            .any(|e| e.file_name().to_string_lossy().starts_with(".tmp-"));
        if tmp || writing.is_finished() || t0.elapsed() > Duration::from_secs(10) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    p.sigkill();
    let _ = writing.await;

    let (_p, c) = start(&config).await;
    let info = table_info(&c).await;
    assert!(
        info.size == 1000 || info.size == 200_000,
        "restored a torn checkpoint: size {}",
        info.size
    );
    assert_eq!(info.checkpointed_inserts, info.size);
    eprintln!(
        "restored {} rows after SIGKILL during a checkpoint",
        info.size
    );
    let b = sample(&c, 64, Duration::from_secs(2)).await;
    assert!(b.reward.iter().all(|&id| (id as u64) < info.size));
}

/// With the log on: after SIGKILL every acknowledged batch is back, those after the checkpoint
/// from the log, with the writer's sequence numbers (a resend is a duplicate).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_the_log_sigkill_loses_nothing_acknowledged() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), 10_000, 1024, true);
    let (mut p, c) = start(&config).await;
    fill_past_a_checkpoint(&c).await;
    let mut w = writer_stream(&c, "actor-7", 1).await;
    w.insert(&batch(3500..3510)).await.expect("acknowledged");
    p.sigkill();

    let (_p, c) = start(&config).await;
    let info = table_info(&c).await;
    assert_eq!(
        (info.size, info.inserted_real, info.inserted_hindsight),
        (3510, 1755, 1755)
    );
    // The writer's resend of its acknowledged batch is recognised after the crash.
    let mut w = writer_stream(&c, "actor-7", 1).await;
    let ack = w.insert(&batch(3500..3510)).await.expect("acknowledged");
    assert!(ack.duplicate, "{ack:?}");
    let b = sample(&c, 256, Duration::from_secs(2)).await;
    assert!(rows_intact(&b));
}

/// SIGKILL while four writers stream as fast as they can: every batch any of them saw
/// acknowledged is in the restarted server, each exactly once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_mid_stream_loses_no_acknowledged_batch() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), 1_000_000, 4096, true);
    let (mut p, c) = start(&config).await;
    let acked = std::sync::Arc::new(std::sync::Mutex::new(Vec::<u32>::new()));
    let mut writers = Vec::new();
    for k in 0..4u32 {
        let (c, acked) = (c.clone(), acked.clone());
        writers.push(tokio::spawn(async move {
            let Ok(mut s) = c
                .insert_stream_as("t", &format!("w{k}"), 1, Duration::from_secs(5), 8)
                .await
            else {
                return;
            };
            // Batch i of writer k holds ids (k * 100_000 + i * 20)..+20.
            for i in 0..5000u32 {
                let start = k * 100_000 + i * 20;
                if s.send(&batch(start..start + 20)).await.is_err() {
                    break;
                }
                for a in s.take_acks() {
                    let id = k * 100_000 + (a.sequence as u32 - 1) * 20;
                    acked.lock().expect("lock").push(id);
                }
            }
        }));
    }
    tokio::time::sleep(Duration::from_millis(400)).await;
    p.sigkill();
    for w in writers {
        let _ = w.await;
    }
    let acked = std::mem::take(&mut *acked.lock().expect("lock"));
    assert!(
        !acked.is_empty(),
        "nothing was acknowledged before the kill"
    );

    let (_p, c) = start(&config).await;
    let info = table_info(&c).await;
    assert!(
        info.size >= 20 * acked.len() as u64,
        "{} rows restored, {} batches were acknowledged",
        info.size,
        acked.len()
    );
    // Each acknowledged batch is there: its writer's resend is a duplicate.
    for k in 0..4u32 {
        let mine: Vec<u32> = acked
            .iter()
            .copied()
            .filter(|id| id / 100_000 == k)
            .collect();
        let Some(&last) = mine.iter().max() else {
            continue;
        };
        let seq = u64::from((last - k * 100_000) / 20 + 1);
        let mut s = writer_stream(&c, &format!("w{k}"), seq).await;
        let ack = s
            .insert(&batch(last..last + 20))
            .await
            .expect("acknowledged");
        assert!(
            ack.duplicate,
            "writer w{k}'s acknowledged seq {seq} was lost"
        );
    }
    // Rows are intact.
    let all = sample(&c, 256, Duration::from_secs(5)).await;
    assert!(rows_intact(&all));
    eprintln!(
        "SIGKILL mid-stream: {} batches acknowledged, {} rows restored",
        acked.len(),
        info.size
    );
}
