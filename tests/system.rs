//! Whole-system tests: every service in one process over in-memory gRPC channels
//! (`hwr::system::train` and hand-wired pieces), with the shipped CAE.

use std::path::Path;
use std::time::Duration;

mod common;

use actor::{ActorConfig, WorldConfig};
use common::{channel, in_memory_replay, silent_learner};
use hwr::ExperimentConfig;
use hwr::system::{TrainOptions, train};
use learner_client::LearnerClient;
use replay_client::ReplayClient;
use replay_server::{RateLimiterConfig, ReplayConfig, TableConfig};
use tokio::sync::watch;

fn repo(path: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn config(file: &str, runs: &Path) -> ExperimentConfig {
    let mut cfg = ExperimentConfig::from_file(&repo(file)).expect("config parses");
    cfg.runs_dir = runs.to_path_buf();
    cfg.cae.weights = repo("assets/cae.safetensors");
    cfg
}

fn encoder() -> actor::SharedEncoder {
    actor::load_encoder(&repo("assets/cae.safetensors")).expect("the shipped CAE loads")
}

/// The report's sanity check (Fig. 6): empty workspace with straight-line relabeling reaches
/// >= 95% success on the test workspaces within `learner.total_updates` of
/// `configs/empty-sl.toml`. Also checks the plumbing visible from outside: every actor acted
/// with published weights, and the rate limiter held one update per real env step.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn empty_workspace_with_sl_reaches_95_percent() {
    let runs = tempfile::tempdir().unwrap();
    let cfg = config("configs/empty-sl.toml", runs.path());
    let s = train(&cfg, encoder(), TrainOptions::default())
        .await
        .expect("training runs");
    let (fe, t) = (&s.final_evaluation, &s.totals);
    let learner = t
        .learner
        .as_ref()
        .expect("hwr train records the learner's summary");
    eprintln!("{}", fe.table);
    eprintln!(
        "wall {:.1} s, {} updates, {:.0} updates/s, {} env steps",
        t.wall_s, learner.learner_step, learner.updates_per_s, t.env_steps
    );
    let empty = &fe.evaluation.levels[0];
    assert_eq!(empty.level, env::Level::Empty);
    assert_eq!(empty.episodes, cfg.eval.episodes);
    assert!(empty.success >= 0.95, "success {:.3} < 0.95", empty.success);
    assert_eq!(learner.learner_step, cfg.learner.total_updates);

    // Weights reached every actor.
    assert_eq!(t.actors.len(), cfg.actors);
    for a in &t.actors {
        assert!(a.weights_version >= 1, "actor {} never got weights", a.id);
        assert!(a.stats.relabeled > 0, "actor {} relabeled nothing", a.id);
    }
    // Backpressure: the replay server's own counters show the configured ratio of learning to
    // acting. With diff = real inserts x samples_per_insert - samples, the rate limiter keeps
    // diff within its error buffer (plus at most one insert batch) of the warm-up offset.
    let t = &t.replay[0];
    let rl = &cfg.replay.tables[0].rate_limiter;
    let spi = rl.samples_per_insert;
    let diff = t.inserted_real as f64 * spi - t.sampled as f64;
    let offset = rl.min_size_to_sample as f64 * spi;
    let max_batch = (cfg.actor.flush_transitions + env::world::MAX_STEPS as usize) as f64;
    let bound = rl.error_buffer() + max_batch * spi;
    let per_step = t.sampled as f64 / spi / (t.inserted_real - rl.min_size_to_sample) as f64;
    eprintln!(
        "updates per real env step after warm-up: {per_step:.3} (diff - offset {:.0}, bound {bound:.0})",
        diff - offset
    );
    assert!(
        (diff - offset).abs() <= bound,
        "rate limiter out of bounds: diff {diff} offset {offset} bound {bound}"
    );
    assert!(t.inserted_hindsight > 0);
    // The run folder holds what the docs promise.
    let dir = runs.path().join(&cfg.name);
    for f in [
        "config.toml",
        "summary.json",
        "evaluations.jsonl",
        "learner/metrics.jsonl",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    assert!(actor::evaluate::CURVE_FILE == "evaluations.jsonl");
    // The learner's metrics hold update lines and replay-stats lines.
    let metrics = std::fs::read_to_string(dir.join("learner/metrics.jsonl")).unwrap();
    let kinds: Vec<String> = metrics
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).expect("metrics lines are JSON")["kind"]
                .to_string()
        })
        .collect();
    for kind in ["\"update\"", "\"replay\"", "\"end\""] {
        assert!(
            kinds.iter().any(|k| k == kind),
            "no {kind} line in metrics.jsonl"
        );
    }
    assert!(
        learner::checkpoint::latest(&dir.join("learner/checkpoints"))
            .unwrap()
            .is_some()
    );
}

/// Killing an actor task mid-stream loses none of the transitions the replay server
/// acknowledged to it: the table holds at least everything both actors were told was stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn killing_an_actor_loses_no_acknowledged_transitions() {
    let table = TableConfig {
        capacity: 1_000_000,
        rate_limiter: RateLimiterConfig::disabled(),
        ..TableConfig::default()
    };
    let (server, replay_conn, stop) = in_memory_replay(ReplayConfig {
        tables: vec![table],
        metrics_listen: String::new(),
        ..ReplayConfig::default()
    })
    .await;
    // A learner service that never publishes: the actors act randomly, as in warm-up.
    let lc = silent_learner();

    let world = WorldConfig {
        train_level: env::Level::Medium,
        ..WorldConfig::default()
    };
    let cfg = ActorConfig {
        envs: 8,
        flush_transitions: 64,
        strategy: "ct".parse().unwrap(),
        ..ActorConfig::default()
    };
    let enc = encoder();
    let mut progress = Vec::new();
    let mut tasks = Vec::new();
    let mut stops = Vec::new();
    for id in 0..2u64 {
        let (ptx, prx) = watch::channel(Default::default());
        progress.push(prx);
        let (stx, mut srx) = watch::channel(false);
        stops.push(stx);
        let replay = ReplayClient::new(channel(&replay_conn).await);
        let learner = LearnerClient::new(channel(&lc).await);
        let (cfg, world, enc) = (cfg.clone(), world.clone(), enc.clone());
        tasks.push(tokio::spawn(async move {
            let stop = async move {
                let _ = srx.wait_for(|v| *v).await;
            };
            actor::run_actor(
                actor::ActorRun {
                    cfg,
                    world,
                    id,
                    seed: 100 + id,
                    cae: enc,
                    replay,
                    learner,
                    progress: Some(ptx),
                    run_dir: None,
                },
                stop,
            )
            .await
        }));
    }
    // Let both stream for a while, then kill actor 0 without warning.
    let wait_for = |p: watch::Receiver<actor::ActorProgress>, n: u64| async move {
        let mut p = p;
        let _ = tokio::time::timeout(
            Duration::from_secs(60),
            p.wait_for(|v| v.transitions_acked >= n),
        )
        .await;
    };
    wait_for(progress[0].clone(), 5_000).await;
    tasks.remove(0).abort();
    let acked_killed = progress[0].borrow().transitions_acked;
    assert!(
        acked_killed >= 5_000,
        "actor 0 got only {acked_killed} transitions acknowledged"
    );
    wait_for(progress[1].clone(), 10_000).await;
    let _ = stops[1].send(true);
    let survivor = tasks
        .remove(0)
        .await
        .unwrap()
        .expect("actor 1 stops cleanly");
    let info = &server.info()[0];
    let stored = info.inserted_real + info.inserted_hindsight;
    assert!(
        stored >= acked_killed + survivor.transitions_acked,
        "stored {stored} < acknowledged {} + {}",
        acked_killed,
        survivor.transitions_acked
    );
    assert!(survivor.stats.hindsight_transitions > 0 && info.inserted_hindsight > 0);
    let _ = stop.send(true);
}

/// Bad configurations are refused before anything runs, with the problem named.
#[test]
fn shipped_configs_parse_and_validate() {
    let mut n = 0;
    for dir in ["configs", "configs/paper", "configs/evidence"] {
        for entry in std::fs::read_dir(repo(dir)).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") {
                ExperimentConfig::from_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                n += 1;
            }
        }
    }
    assert!(
        n >= 15,
        "expected the two quick configs, the nine paper ones and the four evidence ones, found {n}"
    );
}

/// Learning on obstacles: a short medium run with cutting-trajectory relabeling beats the
/// untrained policy's success on the medium test buffer by a clear margin (the same episodes:
/// the evaluator's seed and test buffer).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn medium_ct_beats_the_untrained_policy() {
    let runs = tempfile::tempdir().unwrap();
    let cfg = config("configs/medium-ct-short.toml", runs.path());
    let enc = encoder();
    let cpu = model::Device::Cpu;
    let untrained = model::Ddpg::new(cfg.ddpg.clone(), cpu)
        .unwrap()
        .policy(cpu)
        .unwrap();
    let test = cfg.world.test_level(env::Level::Medium);
    let latents = actor::Latents::for_buffer(enc.clone(), test.bases()).unwrap();
    let (before, _) = actor::evaluate_level(
        &untrained,
        cfg.world.observation(),
        &test,
        &latents,
        actor::Rollouts::deterministic(cfg.eval.episodes, cfg.eval.parallel_envs, cfg.eval.seed),
    )
    .unwrap();
    let s = train(&cfg, enc, TrainOptions::default())
        .await
        .expect("training runs");
    eprintln!("untrained: medium success {:.3}", before.success);
    eprintln!("{}", s.final_evaluation.table);
    let after = s
        .final_evaluation
        .evaluation
        .levels
        .iter()
        .find(|l| l.level == env::Level::Medium)
        .expect("medium is evaluated");
    assert_eq!(after.episodes, before.episodes);
    assert!(
        after.success >= before.success + 0.25,
        "trained {:.3} vs untrained {:.3}: not a clear margin",
        after.success,
        before.success
    );
}
