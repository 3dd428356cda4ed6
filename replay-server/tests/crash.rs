//! Real crashes: a server process killed with SIGKILL, then restarted on the same checkpoint dir.
//!
//! What survives is stated in `checkpoint`: everything as of the newest complete checkpoint.
//! Batches acknowledged after it are lost by a crash, and the server says how far durability
//! reaches: `Info.checkpointed_inserts`.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use proto::replay::TransitionBatch;
use replay_server::ReplayClient;

/// The `serve` example, built by `cargo test` next to this test's executable.
fn serve_exe() -> PathBuf {
    let mut p = std::env::current_exe().expect("current exe");
    p.pop(); // deps/
    p.pop(); // release/ (or debug/)
    p.join("examples").join("serve")
}

struct Proc(Child);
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

fn write_config(dir: &Path, capacity: usize, chunk_rows: usize) -> PathBuf {
    let cfg = format!(
        "listen = \"127.0.0.1:0\"\nmetrics_listen = \"\"\ncheckpoint_dir = \"{}\"\n\
         checkpoint_chunk_rows = {chunk_rows}\ncheckpoint_keep = 3\n\
         [[tables]]\nname = \"t\"\nobs_dim = 4\nact_dim = 2\ncapacity = {capacity}\n\
         rate_limiter = {{ enabled = false, min_size_to_sample = 0 }}\n",
        dir.join("ckpt").display()
    );
    let path = dir.join("replay.toml");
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_keeps_the_last_checkpoint_and_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), 10_000, 1024);
    let (mut p, uri) = spawn(&config);
    let c = ReplayClient::connect(&uri, Duration::from_secs(5))
        .await
        .expect("connects");
    insert(&c, 0..3000, 50).await;
    c.checkpoint().await.expect("checkpoint");
    // Acknowledged, but after the checkpoint: a crash loses these, and Info says so beforehand.
    insert(&c, 3000..3500, 50).await;
    let info = &c.info(Some("t")).await.expect("info")[0];
    assert_eq!((info.size, info.checkpointed_inserts), (3500, 3000));
    p.0.kill().expect("SIGKILL");
    p.0.wait().expect("reaped");

    let (_p, uri) = spawn(&config);
    let c = ReplayClient::connect(&uri, Duration::from_secs(5))
        .await
        .expect("connects");
    let info = &c.info(Some("t")).await.expect("info")[0];
    assert_eq!(
        (
            info.size,
            info.inserted_real,
            info.inserted_hindsight,
            info.checkpointed_inserts
        ),
        (3000, 1500, 1500, 3000)
    );
    let b = c
        .sample("t", 256, Duration::from_secs(2))
        .await
        .expect("sample");
    assert!(b.reward.iter().all(|&id| id < 3000.0));
    assert!(b.obs.chunks(4).zip(&b.reward).all(|(o, r)| o[0] == *r));
}

/// SIGKILL while a checkpoint is being written: the restart restores either the previous
/// checkpoint or the new one if it completed, never a torn one, and serves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_a_checkpoint_restores_a_complete_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    // 200k rows in chunks of 64 take a while to write.
    let config = write_config(dir.path(), 200_000, 64);
    let (mut p, uri) = spawn(&config);
    let c = ReplayClient::connect(&uri, Duration::from_secs(5))
        .await
        .expect("connects");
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
    p.0.kill().expect("SIGKILL");
    p.0.wait().expect("reaped");
    let _ = writing.await;

    let (_p, uri) = spawn(&config);
    let c = ReplayClient::connect(&uri, Duration::from_secs(5))
        .await
        .expect("connects");
    let info = &c.info(Some("t")).await.expect("info")[0];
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
    let b = c
        .sample("t", 64, Duration::from_secs(2))
        .await
        .expect("serves");
    assert!(b.reward.iter().all(|&id| (id as u64) < info.size));
}
