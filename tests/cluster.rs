//! `hwr cluster up` as a real process: a tiny run completes with `summary.json` and leaves no
//! process behind, also after one of its actors is SIGKILLed mid-run; SIGTERM mid-run stops every
//! child with exit status 130; bad input fails fast with a message naming what was wrong.
//!
//! Every child of the cluster is recorded while it runs by walking `/proc` for processes whose
//! parent is the cluster; afterwards each recorded pid must be gone (an orphan would have been
//! re-parented and still be alive).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

mod common;

const HWR: &str = env!("CARGO_BIN_EXE_hwr");

/// A small CAE, trained once per test binary (its quality doesn't matter here).
fn cae() -> &'static Path {
    static CAE: OnceLock<PathBuf> = OnceLock::new();
    CAE.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("hwr-cluster-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        common::tiny_cae(&dir)
    })
}

fn config(dir: &Path, name: &str, total_updates: u64) -> PathBuf {
    let text = common::tiny_config(
        cae(),
        &format!(
            r#"
name = "{name}"
runs_dir = "{runs}"
seed = 7
actors = 2

[learner]
total_updates = {total_updates}
checkpoint_every = 0
metrics_every = 100

[actor]
strategy = "sl"

[eval]
every_updates = 0
"#,
            runs = dir.join("runs").display(),
        ),
    );
    let path = dir.join(format!("{name}.toml"));
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(&path, text).expect("write config");
    path
}

/// Direct children of `pid`, zombies included.
fn children_of(pid: u32) -> BTreeSet<u32> {
    common::processes()
        .into_iter()
        .filter(|p| p.ppid == pid)
        .map(|p| p.pid)
        .collect()
}

/// Waits for `child`, recording its children meanwhile. Kills it and panics after `limit`.
fn wait_recording(
    child: &mut Child,
    seen: &mut BTreeSet<u32>,
    limit: Duration,
) -> std::process::ExitStatus {
    common::wait_for_exit(child, Instant::now(), limit, "the cluster", |c| {
        seen.extend(children_of(c.id()))
    })
}

fn output_of(child: Child) -> (String, String) {
    let o: Output = child.wait_with_output().expect("output");
    (
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

fn assert_all_gone(pids: &BTreeSet<u32>) {
    // The cluster reaps every child before it exits, so none may still be alive.
    let left: Vec<u32> = pids
        .iter()
        .copied()
        .filter(|&p| lab::campaign::process_alive(p))
        .collect();
    assert!(
        left.is_empty(),
        "children still alive after the cluster exited: {left:?}"
    );
}

fn cluster(cfg: &Path) -> Command {
    let mut c = Command::new(HWR);
    c.args(["cluster", "up", "--config"])
        .arg(cfg)
        .args(["--grace", "5s"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn log_has(path: &Path, needle: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle))
}

/// Waits until learning is under way (the learner has logged updates), recording the cluster's
/// children in `seen`; fails if the cluster exits first or nothing is learned within 90 s.
fn wait_until_learning(child: &mut Child, run: &Path, seen: &mut BTreeSet<u32>) {
    let start = Instant::now();
    // An update line (the replay table's counters are recorded from the start, before learning).
    while !log_has(
        &run.join("learner").join("metrics.jsonl"),
        r#""kind":"update""#,
    ) {
        seen.extend(children_of(child.id()));
        assert!(
            child.try_wait().expect("try_wait").is_none(),
            "cluster exited early"
        );
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "learning never started"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Starts `hwr cluster up` with `actors` actors on a run `name` too long to end on its own, and
/// waits until it is learning. Returns the cluster, its run folder, and its children so far.
fn start_learning(dir: &Path, name: &str, actors: u32) -> (Child, PathBuf, BTreeSet<u32>) {
    let cfg = config(dir, name, 1_000_000);
    let run = dir.join("runs").join(name);
    let mut child = cluster(&cfg)
        .args(["--actors", &actors.to_string()])
        .spawn()
        .expect("spawn");
    let mut seen = BTreeSet::new();
    wait_until_learning(&mut child, &run, &mut seen);
    (child, run, seen)
}

/// Updates of the tiny run.
const TINY_UPDATES: u64 = 2_000;

/// Every role log of a run folder, for a failure message (the folder is a tempdir, gone after
/// the test).
fn role_logs(run: &Path) -> String {
    let mut out = String::new();
    let mut logs: Vec<_> = std::fs::read_dir(run.join("logs"))
        .map(|d| d.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    logs.sort();
    for log in logs {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(40).collect();
        out.push_str(&format!(
            "--- {} (last {} lines)\n",
            log.display(),
            tail.len()
        ));
        for l in tail.into_iter().rev() {
            out.push_str(l);
            out.push('\n');
        }
    }
    out
}

#[test]
fn a_tiny_run_completes_with_a_summary_survives_an_actor_crash_and_leaves_no_process() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Long enough that the run outlives actor-0's restart (1 s backoff plus a process start) on
    // a fast learner: with 300 updates the run once ended during the backoff, unrestarted.
    let cfg = config(dir.path(), "tiny", TINY_UPDATES);
    let run = dir.path().join("runs").join("tiny");
    let started = Instant::now();
    let mut child = cluster(&cfg)
        .args(["--actors", "2"])
        .spawn()
        .expect("spawn hwr cluster up");

    // Once actor-0 is running (past its health check), SIGKILL it: the cluster must restart it.
    let mut seen = BTreeSet::new();
    let actor_log = run.join("logs").join("actor-0.log");
    let mut killed = None;
    while killed.is_none() && started.elapsed() < Duration::from_secs(90) {
        seen.extend(children_of(child.id()));
        if child.try_wait().expect("try_wait").is_some() {
            break;
        }
        if log_has(&actor_log, "actor running") {
            std::thread::sleep(Duration::from_millis(500));
            let pid = common::pid_of(child.id(), "actor-0");
            if let Some(pid) = pid {
                common::send_signal(pid, "KILL");
                killed = Some(pid);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        killed.is_some(),
        "actor-0 never came up (see {})",
        actor_log.display()
    );

    let status = wait_recording(&mut child, &mut seen, Duration::from_secs(120));
    let (stdout, stderr) = output_of(child);
    let secs = started.elapsed().as_secs_f64();
    assert!(
        status.success(),
        "cluster failed ({status}):\n{stderr}\n{}",
        role_logs(&run)
    );
    eprintln!("tiny cluster run: {secs:.1} s");

    let summary = common::read_json(&run.join("summary.json"));
    let levels = summary["evaluation"]["levels"].as_array().expect("levels");
    assert_eq!(levels.len(), 1, "{summary}");
    assert_eq!(levels[0]["level"], "empty");
    assert_eq!(levels[0]["episodes"], 20);
    assert!(summary["evaluation"]["final"].as_bool().unwrap_or(false));
    assert!(
        summary["learner_step"].as_u64().unwrap_or(0) >= TINY_UPDATES,
        "{summary}"
    );
    assert!(
        summary["env_steps"].as_u64().unwrap_or(0) >= 500,
        "fewer env steps than the warm-up: {summary}"
    );
    let cl = &summary["cluster"];
    let roles = cl["roles"].as_array().expect("roles");
    let names: Vec<&str> = roles.iter().filter_map(|r| r["name"].as_str()).collect();
    assert_eq!(
        names,
        [
            "replay-server",
            "learner",
            "evaluator",
            "actor-0",
            "actor-1"
        ]
    );
    let actor0 = roles
        .iter()
        .find(|r| r["name"] == "actor-0")
        .expect("actor-0");
    assert_eq!(
        actor0["restarts"], 1,
        "the SIGKILLed actor was restarted once: {actor0}"
    );
    assert!(
        stdout.contains("SL feasible"),
        "the table is printed: {stdout}"
    );
    assert!(run.join("config.toml").is_file());
    assert!(run.join("learner").join("metrics.jsonl").is_file());
    for r in [
        "replay-server",
        "learner",
        "evaluator",
        "actor-0",
        "actor-1",
    ] {
        assert!(
            run.join("logs").join(format!("{r}.log")).is_file(),
            "{r}.log"
        );
    }

    // Offline evaluation of the learner's final checkpoint, with its episodes written out.
    let eps = dir.path().join("episodes.jsonl");
    let o = Command::new(HWR)
        .args(["evaluate", "--checkpoint"])
        .arg(run.join("learner"))
        .args([
            "--level",
            "empty",
            "--episodes",
            "10",
            "--json",
            "--episodes-out",
        ])
        .arg(&eps)
        .output()
        .expect("hwr evaluate --checkpoint");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let offline: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
    assert_eq!(offline["result"]["episodes"], 10, "{offline}");
    assert_eq!(offline["learner_step"], TINY_UPDATES, "{offline}");
    let lines = std::fs::read_to_string(&eps).expect("episodes file");
    assert_eq!(lines.lines().count(), 10);
    for l in lines.lines() {
        let ep: serde_json::Value = serde_json::from_str(l).expect("episode JSON");
        assert!(ep.get("outcome").is_some(), "{l}");
    }

    // Every process the cluster started: replay, learner, evaluator, 2 actors, 1 restart.
    assert!(seen.len() >= 6, "recorded only {seen:?}");
    for r in roles {
        if let Some(p) = r["last_pid"].as_u64() {
            seen.insert(p as u32);
        }
    }
    assert_all_gone(&seen);
}

#[test]
fn sigterm_mid_run_stops_every_child_and_exits_130() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut child, run, mut seen) = start_learning(dir.path(), "long", 2);
    seen.extend(children_of(child.id()));
    assert!(seen.len() >= 5, "expected 5 children, saw {seen:?}");
    let t = Instant::now();
    common::send_signal(child.id(), "TERM");
    let status = wait_recording(&mut child, &mut seen, Duration::from_secs(60));
    let stop_s = t.elapsed().as_secs_f64();
    let (_, stderr) = output_of(child);
    assert_eq!(
        status.code(),
        Some(130),
        "exit status after SIGTERM:\n{stderr}"
    );
    assert!(stderr.contains("stopped on request"), "{stderr}");
    eprintln!("stopped {} children in {stop_s:.1} s", seen.len());
    assert_all_gone(&seen);
    let cl = common::read_json(&run.join("cluster.json"));
    assert!(
        cl["ending"]
            .as_str()
            .unwrap_or("")
            .contains("stopped on request"),
        "{cl}"
    );
    assert!(
        !run.join("summary.json").exists(),
        "no final evaluation, so no summary"
    );
    // The learner wrote its final checkpoint on SIGTERM.
    assert!(run.join("learner").join("learner.json").is_file());
}

/// Runs `hwr args`, which must end within `limit` with exit status `code`; returns its stderr.
fn exits_with(code: i32, args: &[&str], limit: Duration) -> String {
    let mut child = Command::new(HWR)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let what = format!("hwr {args:?}");
    common::wait_for_exit(&mut child, Instant::now(), limit, &what, |_| {});
    let o = child.wait_with_output().expect("output");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "{what}: {err}");
    err
}

#[test]
fn bad_input_fails_fast_and_says_why() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.toml");
    let missing = missing.to_str().expect("utf-8");
    let err = exits_with(
        1,
        &["cluster", "up", "--config", missing],
        Duration::from_secs(10),
    );
    assert!(err.contains("nope.toml"), "{err}");

    let cfg = config(dir.path(), "bad", 300);
    let cfg = cfg.to_str().expect("utf-8");
    let err = exits_with(
        2,
        &["cluster", "up", "--config", cfg, "--actors", "0"],
        Duration::from_secs(10),
    );
    assert!(err.contains("--actors"), "{err}");
    for bad in ["replay=1", "learner", "learner=-1"] {
        let err = exits_with(
            2,
            &["cluster", "up", "--config", cfg, "--role-restarts", bad],
            Duration::from_secs(10),
        );
        assert!(err.contains("--role-restarts"), "{err}");
    }
    assert!(
        !dir.path().join("runs").join("bad").exists(),
        "bad flags changed nothing"
    );

    // A peer that is not there: a clear error within the connect timeout, not a hang.
    let cases: [(&[&str], &str); 4] = [
        (
            &[
                "actor",
                "--config",
                cfg,
                "--replay",
                "http://127.0.0.1:9",
                "--learner",
                "http://127.0.0.1:9",
                "--connect-timeout",
                "1s",
            ],
            "--replay http://127.0.0.1:9",
        ),
        (
            &[
                "evaluate",
                "--config",
                cfg,
                "--learner",
                "http://127.0.0.1:9",
                "--connect-timeout",
                "1s",
            ],
            "--learner http://127.0.0.1:9",
        ),
        // https without a CA is refused.
        (
            &[
                "learner",
                "--config",
                cfg,
                "--listen",
                "127.0.0.1:0",
                "--replay",
                "https://127.0.0.1:9",
            ],
            "--tls-ca",
        ),
        // A folder without a checkpoint.
        (
            &[
                "evaluate",
                "--checkpoint",
                dir.path().to_str().expect("utf-8"),
                "--level",
                "empty",
            ],
            "no complete learner checkpoint",
        ),
    ];
    for (args, needle) in cases {
        let err = exits_with(1, args, Duration::from_secs(20));
        assert!(err.contains(needle), "hwr {args:?}: {err}");
    }
}

#[test]
fn a_learner_crash_stops_the_run_naming_the_role_and_its_log() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mut child, _run, mut seen) = start_learning(dir.path(), "crash", 1);
    let learner = common::pid_of(child.id(), "learner").expect("the learner process");
    common::send_signal(learner, "KILL");
    let status = wait_recording(&mut child, &mut seen, Duration::from_secs(60));
    let (_, stderr) = output_of(child);
    assert_eq!(status.code(), Some(1), "{stderr}");
    let last = stderr.lines().last().unwrap_or("");
    assert!(
        last.contains("learner") && last.contains("learner.log") && last.contains("SIGKILL"),
        "the last line names the role, how it died and its log: {last}"
    );
    eprintln!("{last}");
    assert_all_gone(&seen);
}

/// `hwr bench system` on the tiny config, as a cluster and in process: it measures a window
/// after the warm-up (updates and env steps happened, CPU per role, the learner bench beside it)
/// and leaves no process behind; bad input fails fast. Nothing here asserts on speed.
#[test]
fn bench_system_measures_a_window_in_both_modes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = config(dir.path(), "bench", 1_000_000);
    for mode in [None, Some("--in-process")] {
        let mut cmd = Command::new(HWR);
        cmd.args(["bench", "system", "--config"])
            .arg(&cfg)
            .args(["--duration", "2s", "--settle", "0s", "--max-warmup", "120s"])
            .args(["--learner-rounds", "1", "--no-peer", "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        cmd.args(mode);
        let child = cmd.spawn().expect("spawn hwr bench system");
        let pid = child.id();
        let mut seen = BTreeSet::new();
        let mut child = child;
        let status = wait_recording(&mut child, &mut seen, Duration::from_secs(240));
        let (out, err) = output_of(child);
        assert!(status.success(), "{mode:?}: {err}");
        let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
        let num = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {out}"));
        assert!(num("updates") > 0.0 && num("env_steps") > 0.0, "{out}");
        assert!(num("seconds") >= 2.0, "{out}");
        assert!(num("system_vs_learner_bench") > 0.0, "{out}");
        assert!(
            v["learner_bench"]["updates_per_s"].as_f64().is_some(),
            "{out}"
        );
        assert_eq!(v["learner"]["threads"], 1, "auto is one thread: {out}");
        let roles: Vec<&str> = v["cpu"]
            .as_array()
            .expect("cpu")
            .iter()
            .filter_map(|r| r["role"].as_str())
            .collect();
        assert!(roles.iter().any(|r| r.starts_with("learner")), "{roles:?}");
        assert!(roles.iter().any(|r| r.starts_with("actors")), "{roles:?}");
        assert!(
            v.get("peer").is_some_and(|p| p.is_null()),
            "--no-peer: {out}"
        );
        assert_all_gone(&seen);
        eprintln!("{mode:?}: pid {pid}, {} updates", num("updates"));
    }
    let cfg = cfg.to_str().expect("utf-8");
    for (args, needle) in [
        (
            &["bench", "system", "--config", cfg, "--duration", "0s"][..],
            "--duration",
        ),
        (
            &["bench", "system", "--config", "/nonexistent/x.toml"],
            "/nonexistent/x.toml",
        ),
    ] {
        let err = exits_with(1, args, Duration::from_secs(20));
        assert!(err.contains(needle), "{err}");
    }
}

/// The fixture helper the process tests share.
#[test]
fn tiny_config_merges_overrides() {
    let text = common::tiny_config(
        std::path::Path::new("/x/cae.safetensors"),
        "actors = 2\n[learner]\nthreads = 2\n[[replay.tables]]\ncapacity = 5\n",
    );
    let t: toml::Table = toml::from_str(&text).unwrap();
    assert_eq!(t["actors"].as_integer(), Some(2));
    assert_eq!(t["learner"]["threads"].as_integer(), Some(2));
    assert_eq!(t["learner"]["batch_size"].as_integer(), Some(32), "kept");
    let table = &t["replay"]["tables"][0];
    assert_eq!(table["capacity"].as_integer(), Some(5));
    assert_eq!(table["name"].as_str(), Some("transitions"), "kept");
    assert_eq!(t["cae"]["weights"].as_str(), Some("/x/cae.safetensors"));
}
