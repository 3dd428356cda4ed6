//! The chaos test: one short `hwr cluster up` run (real processes, real sockets) during which
//! an actor, then the replay server, then the learner, then the evaluator are killed with
//! SIGKILL, each at a random learner step (the learner held with SIGSTOP while an actor or the
//! evaluator restarts, so that a fast machine cannot finish the run before the last kill). The
//! run must still finish, and:
//! - it exits 0 with a final evaluation of the last step;
//! - every transition the replay server acknowledged to any actor process is still in its table:
//!   each actor process appends its acknowledged counts to `actors/actor-<i>.acks`; the replay
//!   server's state, reopened from its checkpoint and write-ahead log as a restart would, holds
//!   at least that sequence number for every writer and at least that many transitions in all,
//!   and its log reports no writer whose sequence numbers skipped (a live writer resends from its
//!   oldest unacknowledged batch, so lost acknowledged batches would leave a gap). With
//!   `[replay] wal = false` this test fails, as it should;
//! - the restarted learner resumed from a checkpoint, and its step never goes back by more than
//!   one checkpoint interval;
//! - weights versions in the learning curve only increase, across the learner's restart;
//! - every role's TensorBoard curves continue across its restart: no tag's step goes back or
//!   repeats, and the learner's losses have a point every `metrics_every` updates, no gap;
//! - no process of the run is left behind.
//!
//! `HWR_CHAOS_RUNS=N` repeats it N times (default 1); `HWR_CHAOS_SEED` fixes the kill points
//! (each run prints its seed and the restarts it saw).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;

const HWR: &str = env!("CARGO_BIN_EXE_hwr");
const UPDATES: u64 = 4_000;
const CKPT_EVERY: u64 = 500;
/// `tiny_config`'s `[learner] metrics_every`.
const METRICS_EVERY: u64 = 50;
/// How long one run may take, kills and restarts included.
const RUN_LIMIT: Duration = Duration::from_secs(300);

fn write_config(dir: &Path, cae: &Path) -> PathBuf {
    let file = dir.join("chaos.toml");
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(
        &file,
        common::tiny_config(
            cae,
            &format!(
                r#"
name = "chaos"
actors = 2

[ddpg]
hidden = [16, 16]

[learner]
total_updates = {UPDATES}
checkpoint_every = {CKPT_EVERY}

[eval]
every_updates = 500

[replay]
checkpoint_dir = "{replay}"
checkpoint_every = "2s"

[[replay.tables]]
capacity = 50000
"#,
                replay = dir.join("runs").join("chaos").join("replay").display(),
            ),
        ),
    )
    .expect("write the config");
    file
}

/// A small deterministic generator for the kill points (xorshift64*).
struct Rng(u64);
impl Rng {
    /// Seeds through splitmix64, so that neighbouring seeds (run i of `HWR_CHAOS_RUNS` takes
    /// base + i) give unrelated kill points; the state is never 0.
    fn new(seed: u64) -> Rng {
        let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        Rng((z ^ (z >> 31)) | 1)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) % n
    }
    fn between(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.below(hi - lo)
    }
}

/// Learner steps as `metrics.jsonl` recorded them, in order (every process of the learner).
fn learner_steps(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("learner").join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "update")
        .filter_map(|v| v["step"].as_u64())
        .collect()
}

fn assert_running(cluster: &mut Child, what: &str) {
    if let Some(status) = cluster.try_wait().expect("try_wait") {
        let stderr = STDERR.with(|p| std::fs::read_to_string(&*p.borrow()).unwrap_or_default());
        panic!("the cluster ended ({status}) {what}:\n{stderr}");
    }
}

thread_local! {
    /// Where the running cluster's stderr goes, for failure messages.
    static STDERR: std::cell::RefCell<PathBuf> = const { std::cell::RefCell::new(PathBuf::new()) };
}

/// Waits until the learner has reached `step` (the highest step any of its processes logged).
fn wait_step(cluster: &mut Child, run: &Path, step: u64, started: Instant) {
    loop {
        assert_running(cluster, &format!("before learner step {step}"));
        if learner_steps(run)
            .into_iter()
            .max()
            .is_some_and(|s| s >= step)
        {
            return;
        }
        assert!(
            started.elapsed() < RUN_LIMIT,
            "learner step {step} not reached"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until `actors/<role>.acks` holds an acknowledgement. Called before the role's only kill,
/// so every line in it is the running process's.
fn wait_first_ack(cluster: &mut Child, run: &Path, role: &str, started: Instant) {
    let file = run.join("actors").join(format!("{role}.acks"));
    loop {
        assert_running(cluster, &format!("before {role}'s first acknowledgement"));
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        if text.lines().any(|l| l.split(' ').count() == 3) {
            return;
        }
        assert!(started.elapsed() < RUN_LIMIT, "{role} acknowledged nothing");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// SIGKILLs the role's process and waits until the supervisor has started another. For an actor
/// or the evaluator the learner is held meanwhile ([`common::Paused`]): neither role's absence
/// stops it, and in the supervisor's 1 s restart backoff a quiet machine learned past the later
/// kill points (CI failed so). Killing the replay server or the learner stops learning itself.
fn kill_and_wait_restart(cluster: &mut Child, role: &str, started: Instant) {
    let _held = (role.starts_with("actor-") || role == "evaluate")
        .then(|| common::Paused::role(cluster.id(), "learner"));
    let pid = common::pid_of(cluster.id(), role).unwrap_or_else(|| panic!("no {role} process"));
    common::send_signal(pid, "KILL");
    loop {
        assert_running(cluster, &format!("after {role} was killed"));
        if common::pid_of(cluster.id(), role).is_some_and(|p| p != pid) {
            return;
        }
        assert!(started.elapsed() < RUN_LIMIT, "{role} was not restarted");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Each writer's highest acknowledged (batches, transitions), from every `actors/*.acks` file.
/// A torn last line (the process was killed mid-write) is skipped: what it would have said is
/// at most one acknowledgement more.
fn acknowledged(run: &Path) -> HashMap<String, (u64, u64)> {
    let mut acked: HashMap<String, (u64, u64)> = HashMap::new();
    for e in std::fs::read_dir(run.join("actors"))
        .expect("actors folder")
        .flatten()
    {
        if e.path().extension().is_none_or(|x| x != "acks") {
            continue;
        }
        let text = std::fs::read_to_string(e.path()).expect("read acks");
        for line in text.lines() {
            let f: Vec<&str> = line.split(' ').collect();
            let (Some(w), Some(b), Some(t)) = (f.first(), f.get(1), f.get(2)) else {
                continue;
            };
            let (Ok(b), Ok(t)) = (b.parse::<u64>(), t.parse::<u64>()) else {
                continue;
            };
            let entry = acked.entry(w.to_string()).or_default();
            *entry = (entry.0.max(b), entry.1.max(t));
        }
    }
    acked
}

/// Every live process whose command line mentions `needle`.
fn processes_mentioning(needle: &str) -> Vec<(u32, String)> {
    common::processes()
        .into_iter()
        .filter(|p| !p.zombie)
        .map(|p| (p.pid, p.args.join(" ")))
        .filter(|(_, cmd)| cmd.contains(needle))
        .collect()
}

/// One chaos run; returns the restarts each role saw.
fn chaos_run(dir: &Path, cae: &Path, seed: u64) -> Vec<(String, u64)> {
    let mut rng = Rng::new(seed);
    let config = write_config(dir, cae);
    let runs = dir.join("runs");
    let run = runs.join("chaos");
    let err = std::fs::File::create(dir.join("cluster.stderr")).expect("stderr file");
    STDERR.with(|p| *p.borrow_mut() = dir.join("cluster.stderr"));
    let started = Instant::now();
    let mut cluster = Command::new(HWR)
        .args(["cluster", "up", "--config"])
        .arg(&config)
        .arg("--runs-dir")
        .arg(&runs)
        .args(["--grace", "10s"])
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .expect("spawn hwr cluster up");

    // The kill points, each in its own quarter of the run (the learner's after a checkpoint).
    let plan = [
        ("actor-0", rng.between(200, 900)),
        ("replay-server", rng.between(1_000, 1_800)),
        ("learner", rng.between(2_000, 2_800)),
        ("evaluate", rng.between(3_000, 3_600)),
    ];
    eprintln!("chaos run, seed {seed}: kill points {plan:?}");
    for (role, step) in plan {
        wait_step(&mut cluster, &run, step, started);
        if role.starts_with("actor-") {
            // Killing an actor tests that its acknowledged transitions survive only if it has some:
            // on a fast learner the step can come before the first acknowledgement.
            wait_first_ack(&mut cluster, &run, role, started);
        }
        kill_and_wait_restart(&mut cluster, role, started);
    }
    let status = common::wait_for_exit(&mut cluster, started, RUN_LIMIT, "the run", |_| {});
    let stderr = std::fs::read_to_string(dir.join("cluster.stderr")).unwrap_or_default();
    assert_eq!(status.code(), Some(0), "the run failed:\n{stderr}");

    // The final evaluation, of the last step.
    let summary = common::read_json(&run.join("summary.json"));
    assert_eq!(summary["learner_step"], UPDATES, "{summary}");
    assert_eq!(summary["evaluation"]["final"], true, "{summary}");
    let restarts: Vec<(String, u64)> = summary["cluster"]["roles"]
        .as_array()
        .expect("roles")
        .iter()
        .map(|r| {
            (
                r["name"].as_str().unwrap_or("?").to_string(),
                r["restarts"].as_u64().unwrap_or(0),
            )
        })
        .collect();
    for role in ["actor-0", "replay-server", "learner", "evaluator"] {
        assert!(
            restarts.iter().any(|(r, n)| r == role && *n >= 1),
            "{role} was killed but not restarted: {restarts:?}"
        );
    }

    // Not one acknowledged transition lost: reopen the replay server's state as a restart would.
    let acked = acknowledged(&run);
    assert!(
        acked.len() >= 3,
        "at least three actor processes acknowledged: {acked:?}"
    );
    let cfg = hwr::ExperimentConfig::from_file(&run.join("config.toml")).expect("config.toml");
    let stored = tokio::runtime::Runtime::new()
        .expect("runtime")
        .block_on(async {
            let server = replay_server::ReplayServer::new(cfg.replay.clone())
                .await
                .expect("reopen the replay server's checkpoint and log");
            let seqs = server.writer_sequences();
            let info = server.info();
            server.shutdown().await.expect("close");
            (seqs, info)
        });
    let (seqs, info) = stored;
    let table = &seqs
        .iter()
        .find(|(t, _)| t == "transitions")
        .expect("table")
        .1;
    for (writer, (batches, _)) in &acked {
        let kept = table.get(writer).copied().unwrap_or(0);
        assert!(
            kept >= *batches,
            "writer {writer}: {batches} batches acknowledged, the replay server kept {kept}"
        );
    }
    // A live writer resends from its oldest unacknowledged batch, so acknowledged batches the
    // server lost show up as a gap in its sequence numbers, which the server logs.
    let replay_log = std::fs::read_to_string(run.join("logs").join("replay-server.log"))
        .expect("replay-server.log");
    let gaps: Vec<&str> = replay_log
        .lines()
        .filter(|l| l.contains("writer skipped sequence numbers"))
        .collect();
    assert!(
        gaps.is_empty(),
        "acknowledged batches went missing: {gaps:#?}"
    );
    let acked_transitions: u64 = acked.values().map(|(_, t)| t).sum();
    let inserted: u64 = info
        .iter()
        .map(|t| t.inserted_real + t.inserted_hindsight)
        .sum();
    assert!(
        inserted >= acked_transitions,
        "{acked_transitions} transitions acknowledged, {inserted} inserted"
    );

    // The learner's step went back by at most one checkpoint interval, once.
    let steps = learner_steps(&run);
    for w in steps.windows(2) {
        assert!(
            w[1] + CKPT_EVERY >= w[0],
            "the learner went back from {} to {}: {steps:?}",
            w[0],
            w[1]
        );
    }
    // (Its metrics need not step back: killed within 50 updates of a checkpoint, it resumes
    // past its last metrics line.)
    let learner_log =
        std::fs::read_to_string(run.join("logs").join("learner.log")).expect("learner.log");
    assert!(
        learner_log.contains("resuming learner"),
        "the restarted learner resumed from a checkpoint:\n{learner_log}"
    );

    // Weights versions only increase along the curve (the final may repeat the last version).
    let versions: Vec<u64> = std::fs::read_to_string(run.join("evaluations.jsonl"))
        .expect("evaluations.jsonl")
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["weights_version"].as_u64())
        .collect();
    assert!(
        versions.windows(2).all(|w| w[0] <= w[1]),
        "weights versions went back: {versions:?}"
    );

    // TensorBoard: every role's curves continue across its restarts, no step going back or
    // repeating, and the learner's losses without a gap (a point every `metrics_every`).
    for role in ["learner", "evaluator", "actor-0", "actor-1"] {
        let folder = tensorboard::role_dir(&run, role);
        let mut by_tag: HashMap<String, Vec<i64>> = HashMap::new();
        for s in tensorboard::read_dir(&folder).expect("readable event files") {
            by_tag.entry(s.tag).or_default().push(s.step);
        }
        assert!(
            !by_tag.is_empty(),
            "{role}: no scalars in {}",
            folder.display()
        );
        for (tag, steps) in &by_tag {
            assert!(
                steps.windows(2).all(|w| w[0] < w[1]),
                "{role} {tag}: steps go back or repeat: {steps:?}"
            );
        }
    }
    let losses: Vec<i64> = tensorboard::read_dir(&tensorboard::role_dir(&run, "learner"))
        .expect("learner events")
        .into_iter()
        .filter(|s| s.tag == "learner/critic_loss")
        .map(|s| s.step)
        .collect();
    let every = METRICS_EVERY as i64;
    assert!(
        losses.first() == Some(&every)
            && losses.windows(2).all(|w| w[1] - w[0] == every)
            && losses.last().is_some_and(|&l| l + every > UPDATES as i64),
        "the learner's curve has a gap across its restart: {losses:?}"
    );

    // Nothing left behind.
    let left = processes_mentioning(&run.display().to_string());
    assert!(left.is_empty(), "processes left behind: {left:?}");
    eprintln!(
        "chaos run, seed {seed}: {} s, {} writers checked, {acked_transitions} transitions acknowledged, \
         {inserted} inserted, restarts {restarts:?}",
        started.elapsed().as_secs(),
        acked.len()
    );
    restarts
}

#[test]
fn a_run_survives_kill_9_of_every_role() {
    let runs: u64 = std::env::var("HWR_CHAOS_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let base_seed: u64 = std::env::var("HWR_CHAOS_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64)
        });
    let cae_dir = tempfile::tempdir().expect("tempdir");
    let cae = common::tiny_cae(cae_dir.path());
    let mut total: HashMap<String, u64> = HashMap::new();
    for i in 0..runs {
        let dir = tempfile::tempdir().expect("tempdir");
        for (role, n) in chaos_run(dir.path(), &cae, base_seed.wrapping_add(i)) {
            *total.entry(role).or_default() += n;
        }
    }
    eprintln!("{runs} chaos runs in a row passed; restarts over all of them: {total:?}");
}
