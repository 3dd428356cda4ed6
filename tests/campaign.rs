//! `hwr campaign` end to end as real processes: a two-run campaign of tiny networks is started,
//! stopped in the middle of its first run (SIGTERM: graceful, final checkpoints) and of its second
//! (SIGKILL of the campaign process: the periodic checkpoints), resumed each time, and finished;
//! `hwr campaign status` says what state each run is in; the results hold what they should; the
//! shipped policy re-evaluates to its committed row with `hwr evaluate --policy`. And two
//! `hwr campaign run` processes started at once share out the runs, each run done once. And the
//! offline evaluation's diagnostics (`--workspaces train`, `--sigma`) on a shipped policy. And
//! campaign files given together run as a queue.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;

const HWR: &str = env!("CARGO_BIN_EXE_hwr");

/// Updates of each run: enough for the stop to land in the middle.
const UPDATES: u64 = 3_000;
/// The learner's checkpoint interval.
const CKPT_EVERY: u64 = 500;

fn write_campaign(dir: &Path) -> PathBuf {
    let base = dir.join("tiny.toml");
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(
        &base,
        common::tiny_config(
            &common::tiny_cae(dir),
            r#"
[ddpg]
hidden = [16, 16]

[eval]
every_updates = 250
"#,
        ),
    )
    .expect("write base config");
    let file = dir.join("twoseeds.toml");
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(
        &file,
        format!(
            r#"
description = "two seeds of a tiny run"

[set.learner]
checkpoint_every = {CKPT_EVERY}
[set.replay]
checkpoint_every = "1s"

[[runs]]
name = "sl"
config = "{base}"
seeds = [1, 2]
total_updates = {UPDATES}
set = {{ actor = {{ strategy = "sl" }} }}
"#,
            base = base.display()
        ),
    )
    .expect("write campaign");
    file
}

struct Env {
    dir: tempfile::TempDir,
    file: PathBuf,
}

impl Env {
    fn runs(&self) -> PathBuf {
        self.dir.path().join("runs")
    }
    fn results(&self) -> PathBuf {
        self.dir.path().join("results")
    }
    fn run_dir(&self, run: &str) -> PathBuf {
        self.runs().join("twoseeds").join(run)
    }
    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(HWR);
        c.args(args)
            .env("HWR_RUNS", self.runs())
            .current_dir(self.dir.path());
        c
    }
    fn start(&self) -> Child {
        self.cmd(&["campaign", "run"])
            .arg(&self.file)
            .arg("--results")
            .arg(self.results())
            .args(["--grace", "10s"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn hwr campaign run")
    }
    fn status(&self) -> serde_json::Value {
        let o = self
            .cmd(&["campaign", "status", "--json"])
            .arg(&self.file)
            .output()
            .expect("hwr campaign status");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("one JSON object")
    }
}

fn states(s: &serde_json::Value) -> Vec<String> {
    s["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r["state"].as_str().unwrap_or("?").to_string())
        .collect()
}

/// The newest learner checkpoint step in a run folder.
fn checkpoint_step(run: &Path) -> Option<u64> {
    std::fs::read_dir(run.join("learner").join("checkpoints"))
        .ok()?
        .flatten()
        .filter(|e| e.path().join("DONE").is_file())
        .filter_map(|e| e.file_name().to_str()?.strip_prefix("step-")?.parse().ok())
        .max()
}

fn replay_checkpointed(run: &Path) -> bool {
    std::fs::read_dir(run.join("replay"))
        .map(|d| d.flatten().any(|e| e.path().join("DONE").is_file()))
        .unwrap_or(false)
}

/// Waits until `run` has a learner checkpoint (and a replay one) but is far from done, and
/// returns with its learner held ([`common::Paused`]) until the caller has stopped the campaign.
/// Held from its first checkpoint on, the learner cannot finish the run while the replay
/// server's timed checkpoint is awaited: on a quiet machine the tiny learner otherwise did, and
/// the campaign ended before the stop.
fn wait_mid_run(child: &mut Child, run: &Path) -> common::Paused {
    let start = Instant::now();
    let mut held = None;
    loop {
        assert!(
            child.try_wait().expect("try_wait").is_none(),
            "the campaign ended before the stop"
        );
        if held.is_none() && checkpoint_step(run).is_some_and(|s| s >= CKPT_EVERY) {
            held = Some(common::Paused::role(child.id(), "learner"));
        }
        if let Some(h) = held.take_if(|_| replay_checkpointed(run)) {
            return h;
        }
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "no checkpoint in {}",
            run.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn finish(child: Child, limit: Duration) -> (Option<i32>, String) {
    let start = Instant::now();
    let mut child = child;
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            let o = child.wait_with_output().expect("output");
            return (s.code(), String::from_utf8_lossy(&o.stderr).into_owned());
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("the campaign did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn curve_steps(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("evaluations.jsonl"))
        .expect("evaluations.jsonl")
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).expect("JSON")["learner_step"]
                .as_u64()
                .expect("learner_step")
        })
        .collect()
}

fn pct(v: &serde_json::Value) -> String {
    format!("{:.1}", 100.0 * v.as_f64().expect("a fraction"))
}

#[test]
fn a_campaign_runs_stops_resumes_and_reports() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path());
    let env = Env { dir, file };
    let (r1, r2) = (env.run_dir("sl-seed1"), env.run_dir("sl-seed2"));
    let all_not_started = env.status();
    assert_eq!(states(&all_not_started), ["not_started", "not_started"]);

    // 1. Start; SIGTERM the campaign in the middle of its first run: graceful stop, exit 130.
    let mut c = env.start();
    let held = wait_mid_run(&mut c, &r1);
    common::send_signal(c.id(), "TERM");
    drop(held);
    let (code, stderr) = finish(c, Duration::from_secs(60));
    assert_eq!(code, Some(130), "stopped on request:\n{stderr}");
    let s = env.status();
    assert_eq!(states(&s), ["stopped", "not_started"], "{s}");
    let stopped_at = s["runs"][0]["checkpoint_step"]
        .as_u64()
        .expect("a checkpoint");
    assert!(
        (CKPT_EVERY..UPDATES).contains(&stopped_at),
        "stopped in the middle: {s}"
    );
    assert_eq!(s["runs"][0]["attempts"], 1, "{s}");

    // 2. Run again: the first run resumes; SIGKILL the campaign in the middle of the second.
    let mut c = env.start();
    let held = wait_mid_run(&mut c, &r2);
    common::send_signal(c.id(), "KILL");
    drop(held);
    let _ = finish(c, Duration::from_secs(30));
    // The killed campaign's clusters die with it (PR_SET_PDEATHSIG); give them a moment.
    std::thread::sleep(Duration::from_millis(500));
    let s = env.status();
    assert_eq!(states(&s), ["done", "stopped"], "{s}");
    let learner_log = std::fs::read_to_string(r1.join("logs").join("learner.log")).expect("log");
    assert!(
        learner_log.contains("resuming learner"),
        "the first run's learner resumed:\n{learner_log}"
    );

    // 3. Run again: the second run resumes from its periodic checkpoints, and every run is done.
    let (code, stderr) = finish(env.start(), Duration::from_secs(120));
    assert_eq!(code, Some(0), "{stderr}");
    let s = env.status();
    assert_eq!(states(&s), ["done", "done"], "{s}");
    assert_eq!(s["eta_s"], 0.0, "{s}");
    assert_eq!(s["runs"][0]["attempts"], 2, "{s}");
    assert_eq!(s["runs"][1]["attempts"], 2, "{s}");

    for (name, run) in [("sl-seed1", &r1), ("sl-seed2", &r2)] {
        // The curve continues through the resume: steps increase (the final evaluation may
        // repeat the last periodic one's step), the last is the final one.
        let steps = curve_steps(run);
        assert!(
            steps
                .windows(2)
                .all(|w| w[0] < w[1] || (w[0] == w[1] && w[1] == UPDATES)),
            "{name}: the curve restarted or repeated: {steps:?}"
        );
        assert_eq!(steps.last(), Some(&UPDATES), "{name}: {steps:?}");
        // Results: summary, curve, config, policy; never checkpoints or logs.
        let res = env.results().join("twoseeds").join(name);
        let mut files: Vec<String> = std::fs::read_dir(&res)
            .expect("results folder")
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert_eq!(
            files,
            [
                "config.toml",
                "evaluations.jsonl",
                "policy.safetensors",
                "summary.json"
            ]
        );
        let summary = common::read_json(&res.join("summary.json"));
        assert_eq!(summary["learner_step"], UPDATES);
        assert_eq!(summary["campaign"]["attempts"], 2, "{summary}");
        assert!(summary["campaign"]["wall_s"].as_f64().unwrap_or(0.0) > 0.0);
        let config = std::fs::read_to_string(res.join("config.toml")).expect("config");
        assert!(
            !config.contains(&env.runs().display().to_string()) || config.starts_with('#'),
            "the config is portable"
        );

        // The shipped policy re-evaluates to its committed row.
        let o = env
            .cmd(&["evaluate", "--policy"])
            .arg(res.join("policy.safetensors"))
            .args(["--level", "empty", "--episodes", "20", "--json"])
            .output()
            .expect("hwr evaluate --policy");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let again: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
        let committed = &summary["evaluation"]["levels"][0];
        assert_eq!(again["learner_step"], UPDATES, "{again}");
        assert_eq!(
            again["result"]["success"], committed["success"],
            "{name}: re-evaluated {again} vs committed {committed}"
        );
        assert_eq!(again["result"]["outcomes"], committed["outcomes"]);
    }

    // 4. The report: its tables hold the runs' JSON figures, and its figure is drawn.
    // `hwr campaign report <which…> --results … --out docs/<name>`, which must succeed; the
    // markdown it wrote.
    let report = |which: &[&std::ffi::OsStr], name: &str| -> String {
        let out = env.dir.path().join("docs").join(name);
        let o = env
            .cmd(&["campaign", "report"])
            .args(which)
            .arg("--results")
            .arg(env.results())
            .arg("--out")
            .arg(&out)
            .output()
            .expect("hwr campaign report");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::read_to_string(&out).expect("the report")
    };
    let md = report(&[env.file.as_os_str()], "results.md");
    assert!(
        md.contains("never edit") || md.contains("Never edit"),
        "{md}"
    );
    let mut successes = Vec::new();
    for name in ["sl-seed1", "sl-seed2"] {
        let summary = common::read_json(
            &env.results()
                .join("twoseeds")
                .join(name)
                .join("summary.json"),
        );
        let l = &summary["evaluation"]["levels"][0];
        successes.push(l["success"].as_f64().expect("success"));
        let row = format!("| {name} | {} | {} |", pct(&l["success"]), l["episodes"]);
        assert!(md.contains(&row), "the report lacks {row:?}:\n{md}");
        let wall = summary["campaign"]["wall_s"].as_f64().expect("wall_s");
        assert!(wall > 0.0);
        assert!(
            md.contains(&format!("| {name} | `")),
            "runs table row of {name}"
        );
    }
    let mean = 100.0 * (successes[0] + successes[1]) / 2.0;
    let line = format!("- Empty workspace, `sl`: {mean:.1}% final success");
    assert!(md.contains(&line), "the report lacks {line:?}:\n{md}");
    let fig = env
        .dir
        .path()
        .join("docs")
        .join("figures")
        .join("twoseeds-fig6.png");
    assert!(
        std::fs::metadata(&fig).is_ok_and(|m| m.len() > 1000),
        "{} drawn",
        fig.display()
    );
    assert!(md.contains("figures/twoseeds-fig6.png"), "{md}");

    // With no file named, the report reads every campaign file of --campaigns: the same report
    // (but for the command and the campaign file's path it names).
    let folder = env.dir.path().join("campaigns");
    std::fs::create_dir_all(&folder).expect("campaigns folder");
    std::fs::copy(&env.file, folder.join("twoseeds.toml")).expect("copy the campaign");
    let again = report(&["--campaigns".as_ref(), folder.as_os_str()], "again.md").replace(
        &folder.join("twoseeds.toml").display().to_string(),
        &env.file.display().to_string(),
    );
    let body = |m: &str| -> String {
        m.lines()
            .filter(|l| !l.contains("hwr campaign report"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(body(&again), body(&md));
    assert!(again.contains("hwr campaign report --campaigns"), "{again}");
}

#[test]
fn two_campaign_processes_share_out_the_runs() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path());
    let env = Env { dir, file };
    let (a, b) = (env.start(), env.start());
    let (ca, ea) = finish(a, Duration::from_secs(180));
    let (cb, eb) = finish(b, Duration::from_secs(180));
    assert_eq!((ca, cb), (Some(0), Some(0)), "{ea}\n-----\n{eb}");
    for run in ["sl-seed1", "sl-seed2"] {
        let started = format!("run {run}: starting");
        let by = [&ea, &eb].iter().filter(|e| e.contains(&started)).count();
        assert_eq!(
            by, 1,
            "{run} started by exactly one process:\n{ea}\n-----\n{eb}"
        );
    }
    let s = env.status();
    assert_eq!(states(&s), ["done", "done"], "{s}");
    assert_eq!(s["runs"][0]["attempts"], 1, "{s}");
    assert_eq!(s["runs"][1]["attempts"], 1, "{s}");
    assert_eq!(s["runner_pids"], serde_json::json!([]), "{s}");
    for run in ["sl-seed1", "sl-seed2"] {
        assert!(
            env.results()
                .join("twoseeds")
                .join(run)
                .join("summary.json")
                .is_file(),
            "{run} exported"
        );
    }
}

/// Campaign files given together are a queue: one that does not load stops the command before
/// any run starts; then each runs in turn, the first file's campaign to the end before the
/// second's begins.
#[test]
fn campaign_files_given_together_run_as_a_queue_checked_first() {
    let dir = tempfile::tempdir().expect("tempdir");
    let two = write_campaign(dir.path());
    let one = std::fs::read_to_string(&two)
        .expect("campaign text")
        .replace("seeds = [1, 2]", "seed = 1")
        .replace(
            &format!("total_updates = {UPDATES}"),
            "total_updates = 1000",
        );
    let (first, second) = (
        dir.path().join("first.toml"),
        dir.path().join("second.toml"),
    );
    for f in [&first, &second] {
        #[allow(clippy::disallowed_methods)] // a test fixture, written directly
        std::fs::write(f, &one).expect("write campaign");
    }
    let env = Env {
        dir,
        file: first.clone(),
    };
    let queue = |files: &[&Path]| {
        env.cmd(&["campaign", "run"])
            .args(files)
            .arg("--results")
            .arg(env.results())
            .args(["--grace", "10s"])
            .output()
            .expect("hwr campaign run")
    };
    let missing = env.dir.path().join("missing.toml");
    let bad = queue(&[&first, &missing]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(1), "{err}");
    assert!(err.contains("missing.toml"), "{err}");
    assert!(
        !env.runs().join("first").join("sl").exists(),
        "nothing started before the queue was checked: {err}"
    );
    let o = queue(&[&first, &second]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let done_first = err.find("campaign first: every run is done");
    let second_starts = err.rfind("run sl: starting");
    assert!(
        done_first.is_some() && second_starts.is_some() && done_first < second_starts,
        "first ends before second starts:\n{err}"
    );
    assert!(err.contains("campaign second: every run is done"), "{err}");
    for c in ["first", "second"] {
        let summary = env.results().join(c).join("sl").join("summary.json");
        assert!(summary.is_file(), "{} exported", summary.display());
    }
}

/// `hwr evaluate --policy` at the repository root on a shipped quick-campaign policy (final data).
fn evaluate_shipped(extra: &[&str]) -> std::process::Output {
    Command::new(HWR)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "evaluate",
            "--policy",
            "results/quick/ct-seed0/policy.safetensors",
        ])
        .args(["--episodes", "30", "--json"])
        .args(extra)
        .output()
        .expect("hwr evaluate")
}

fn json_of(o: &std::process::Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

#[test]
fn offline_evaluation_runs_on_the_training_workspaces_or_with_noise_and_refuses_bad_input() {
    let dir = tempfile::tempdir().expect("tempdir");
    let grids = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let mut args = vec!["--level", "medium", "--episodes-out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        let v = json_of(&evaluate_shipped(&args));
        let text = std::fs::read_to_string(&out).expect("episodes");
        let grids: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("JSONL")["grid"].clone())
            .collect();
        (v, grids)
    };
    let (test, test_grids) = grids("test.jsonl", &[]);
    assert_eq!(test["workspaces"], "test", "{test}");
    assert_eq!(test["sigma"], 0.0, "{test}");
    let timeouts = test["result"]["outcomes"]["timeout"].as_u64().unwrap_or(0);
    let (circled, stalled) = (
        test["circled_the_goal"].as_u64().expect("a count"),
        test["stalled_elsewhere"].as_u64().expect("a count"),
    );
    assert!(circled + stalled <= timeouts, "{test}");
    // The training buffer's workspaces: none of them is a test workspace; the same count.
    let (train, train_grids) = grids("train.jsonl", &["--workspaces", "train"]);
    assert_eq!(train["workspaces"], "train", "{train}");
    assert_eq!(train["result"]["episodes"], 30);
    assert_eq!(train_grids.len(), 30);
    assert!(
        train_grids.iter().all(|g| !test_grids.contains(g)),
        "the training workspaces are not the test ones"
    );
    // Noise: the same episodes, its own figures, and the same ones again (the draws follow the
    // test seed).
    let (noisy, noisy_grids) = grids("noisy.jsonl", &["--sigma", "0.5"]);
    assert_eq!(noisy["sigma"], 0.5);
    assert_eq!(noisy_grids, test_grids, "the same episodes");
    let again = json_of(&evaluate_shipped(&["--level", "medium", "--sigma", "0.5"]));
    assert_eq!(noisy["result"], again["result"]);
    assert_ne!(
        noisy["result"]["mean_length"], test["result"]["mean_length"],
        "the noise moved the robot"
    );
    // Borrowed latents: the same episodes, another level's workspace summaries.
    let (borrowed, borrowed_grids) = grids("borrowed.jsonl", &["--latents-of", "easy"]);
    assert_eq!(borrowed["latents_of"], "easy", "{borrowed}");
    assert!(test.get("latents_of").is_none(), "{test}");
    assert_eq!(borrowed_grids, test_grids, "the same episodes");
    // Bad input: a clear error, exit 1 (2 for what clap refuses), nothing on stdout.
    let refused: [(&[&str], &str); 6] = [
        (
            &["--level", "easy", "--workspaces", "train"],
            "give --level medium",
        ),
        (
            &["--level", "hard", "--latents-of", "medium"],
            "--latents-of: not on hard",
        ),
        (
            &["--level", "medium", "--latents-of", "mars"],
            "--latents-of",
        ),
        (&["--level", "medium", "--sigma", "-1"], "--sigma -1"),
        (&["--level", "medium", "--sigma", "NaN"], "--sigma NaN"),
        (
            &["--level", "medium", "--workspaces", "mine"],
            "--workspaces",
        ),
    ];
    for (args, says) in refused {
        let o = evaluate_shipped(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(says), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?}");
    }
    // The evaluator role takes neither.
    let o = Command::new(HWR)
        .args(["evaluate", "--config", "configs/paper/medium-ct.toml"])
        .args(["--learner", "http://127.0.0.1:9", "--sigma", "0.1"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("hwr evaluate");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("offline"), "{err}");
}

/// `scripts/reeval-check` refuses, with exit status 2 and a message, what it cannot check: a
/// path that is not a folder, and a folder where no run ships a policy (a run folder with
/// `summary.json` but no `policy.safetensors`, as in `results/rp-ablations`).
#[test]
fn reeval_check_refuses_a_folder_without_shipped_policies() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/reeval-check");
    let dir = tempfile::tempdir().expect("tempdir");
    let run = dir.path().join("ct-s0");
    std::fs::create_dir(&run).expect("run folder");
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(run.join("summary.json"), "{}").expect("write summary");
    for (target, says) in [
        (dir.path().to_path_buf(), "ships a policy"),
        (dir.path().join("missing"), "is not a folder"),
    ] {
        let out = Command::new(&script)
            .arg(&target)
            .arg(HWR)
            .output()
            .expect("run scripts/reeval-check");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{}: {stderr}", target.display());
        assert!(stderr.contains(says), "{}: {stderr}", target.display());
        assert!(out.stdout.is_empty(), "nothing is claimed on stdout");
    }
}
