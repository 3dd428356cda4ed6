//! TensorBoard's own reader on a real run's event files: a tiny `hwr train` (the whole system in
//! one process), then `scripts/tensorboard_scalars.py` (TensorBoard's `EventAccumulator`, from
//! the virtualenv `scripts/setup-tensorboard` installs from PyPI) reads `<run>/tb`, and every
//! scalar it shows must be the number of the run's JSON lines at the same step:
//! `learner/metrics.jsonl` (`learner/…`, `replay/…`), `evaluations.jsonl` (`eval/<level>/…`,
//! `final/<level>/…`) and `actors/actor-<i>.metrics.jsonl` (`actor/…`).
//!
//! Skipped, saying so, only where python3 is missing. That a resumed run's curves continue
//! without a gap or a step back is checked in the chaos test (tests/chaos.rs), where every role
//! is killed and restarted.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

const HWR: &str = env!("CARGO_BIN_EXE_hwr");

type Series = BTreeMap<String, Vec<(i64, f64)>>;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The python of TensorBoard's virtualenv, or None where python3 is missing.
fn tensorboard_python() -> Option<PathBuf> {
    let o = Command::new(repo().join("scripts/setup-tensorboard"))
        .output()
        .expect("run scripts/setup-tensorboard");
    if o.status.code() == Some(3) {
        return None;
    }
    assert!(
        o.status.success(),
        "scripts/setup-tensorboard failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    Some(PathBuf::from(
        String::from_utf8(o.stdout).expect("utf-8").trim(),
    ))
}

/// What TensorBoard shows: folder → tag → (step, value).
fn read_with_tensorboard(python: &Path, tb: &Path) -> BTreeMap<String, Series> {
    let o = Command::new(python)
        .arg(repo().join("scripts/tensorboard_scalars.py"))
        .arg(tb)
        .output()
        .expect("run tensorboard_scalars.py");
    assert!(
        o.status.success(),
        "TensorBoard's reader failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: BTreeMap<String, BTreeMap<String, Vec<(i64, f64)>>> =
        serde_json::from_slice(&o.stdout).expect("one JSON object");
    v
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

/// The series a tag must show: the lines' values at their steps, where a step not after the
/// tag's previous one is left out (the writer's rule).
fn expected(points: impl IntoIterator<Item = (i64, f64)>) -> Vec<(i64, f64)> {
    let mut out: Vec<(i64, f64)> = Vec::new();
    for (step, v) in points {
        if out.last().is_none_or(|&(s, _)| step > s) {
            out.push((step, v));
        }
    }
    out
}

fn field(v: &serde_json::Value, path: &str) -> Option<f64> {
    path.split('/').try_fold(v, |v, k| v.get(k)).and_then(|x| {
        x.as_f64()
            .or_else(|| x.as_bool().map(|b| f64::from(u8::from(b))))
    })
}

/// `tag` in `shown` equals `want` (values as the f32 TensorBoard stores), and is not empty.
fn assert_series(shown: &Series, folder: &str, tag: &str, want: Vec<(i64, f64)>) {
    assert!(
        !want.is_empty(),
        "{folder} {tag}: the JSON lines hold no value"
    );
    let got = shown
        .get(tag)
        .unwrap_or_else(|| panic!("{folder}: no tag {tag}; it has {:?}", shown.keys()));
    let steps = |s: &[(i64, f64)]| s.iter().map(|p| p.0).collect::<Vec<_>>();
    assert_eq!(steps(got), steps(&want), "{folder} {tag}: steps");
    for ((s, g), (_, w)) in got.iter().zip(&want) {
        assert_eq!(*g as f32, *w as f32, "{folder} {tag} at step {s}");
    }
}

#[test]
fn tensorboard_reads_every_scalar_of_a_run_as_its_json_lines_say() {
    let Some(python) = tensorboard_python() else {
        eprintln!("SKIPPED: python3 is not installed, so TensorBoard's reader cannot run");
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let cae = common::tiny_cae(dir.path());
    let cfg = dir.path().join("tb.toml");
    let text = common::tiny_config(
        &cae,
        &format!(
            r#"
name = "tb"
runs_dir = "{runs}"
seed = 3

[learner]
total_updates = 600
metrics_every = 50

[actor]
strategy = "sl"

[eval]
every_updates = 200
"#,
            runs = dir.path().join("runs").display()
        ),
    );
    #[allow(clippy::disallowed_methods)] // a test fixture, written directly
    std::fs::write(&cfg, text).expect("write config");
    let o = Command::new(HWR)
        .args(["train", "--json", "--config"])
        .arg(&cfg)
        .output()
        .expect("hwr train");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "hwr train failed: {stderr}");
    let run = dir.path().join("runs").join("tb");
    let tb = run.join("tb");
    assert!(
        stderr.contains(&format!("tensorboard --logdir {}", tb.display())),
        "hwr train prints how to watch the run: {stderr}"
    );
    let shown = read_with_tensorboard(&python, &tb);
    assert_eq!(
        shown.keys().collect::<Vec<_>>(),
        ["actor-0", "evaluator", "learner"],
        "one TensorBoard run per role"
    );

    // The learner: every number of every update line, and the replay table's counters.
    let metrics = lines(&run.join("learner").join("metrics.jsonl"));
    let kind = |k: &'static str| metrics.iter().filter(move |l| l["kind"] == k);
    let learner = &shown["learner"];
    for f in [
        "critic_loss",
        "actor_loss",
        "mean_q",
        "updates_per_s",
        "critic_grad_norm",
        "actor_grad_norm",
        "actor_lr",
        "critic_lr",
    ] {
        let want =
            expected(kind("update").filter_map(|l| Some((l["step"].as_i64()?, field(l, f)?))));
        assert_series(learner, "learner", &format!("learner/{f}"), want);
    }
    for f in ["size", "inserted_real", "sampled", "insert_blocked_s"] {
        let want =
            expected(kind("replay").filter_map(|l| Some((l["step"].as_i64()?, field(l, f)?))));
        assert_series(learner, "learner", &format!("replay/{f}"), want);
    }
    // Rates need two readings of the table; a short run may have one. Where there are two, the
    // rate is a tag too.
    if kind("replay")
        .filter(|l| l.get("inserts_per_s").is_some())
        .count()
        > 0
    {
        for f in ["inserts_per_s", "samples_per_s"] {
            let want =
                expected(kind("replay").filter_map(|l| Some((l["step"].as_i64()?, field(l, f)?))));
            assert_series(learner, "learner", &format!("replay/{f}"), want);
        }
    }
    assert!(
        !learner
            .keys()
            .any(|t| t.ends_with("/step") || t.ends_with("/kind")),
        "the step is the x axis, not a tag: {:?}",
        learner.keys()
    );

    // The evaluator: each level's success with both SL splits, at each curve point and at the end.
    let curve = lines(&run.join("evaluations.jsonl"));
    assert!(curve.len() >= 2, "a curve point and the final: {curve:?}");
    let evaluator = &shown["evaluator"];
    for (kind, is_final) in [("eval", false), ("final", true)] {
        for f in [
            "success",
            "mean_length",
            "sl_box/success_sl",
            "sl_box/feasible",
            "sl_physical/feasible",
            "sl_physical/success_sl",
            "outcomes/goal",
        ] {
            let want = expected(
                curve
                    .iter()
                    .filter(|e| e["final"].as_bool() == Some(is_final))
                    .filter_map(|e| {
                        let l = e["levels"]
                            .as_array()?
                            .iter()
                            .find(|l| l["level"] == "empty")?;
                        Some((e["learner_step"].as_i64()?, field(l, f)?))
                    }),
            );
            if want.is_empty() && f.starts_with("outcomes/") {
                continue; // no episode reached the goal in this tiny run
            }
            assert_series(evaluator, "evaluator", &format!("{kind}/empty/{f}"), want);
        }
    }

    // The actor: env steps/s, training success, relabeling's counts, keyed by env steps.
    let actor = lines(&run.join("actors").join("actor-0.metrics.jsonl"));
    for f in [
        "env_steps_per_s",
        "episodes",
        "relabeled",
        "relabeled_since_last",
        "hindsight_transitions",
        "weights_version",
    ] {
        let want = expected(
            actor
                .iter()
                .filter_map(|l| Some((l["step"].as_i64()?, field(l, f)?))),
        );
        assert_series(&shown["actor-0"], "actor-0", &format!("actor/{f}"), want);
    }
    // Every tag TensorBoard shows has a step that only goes forward.
    for (folder, tags) in &shown {
        for (tag, points) in tags {
            assert!(
                points.windows(2).all(|w| w[0].0 < w[1].0),
                "{folder} {tag}: steps go back or repeat: {points:?}"
            );
        }
    }
}
