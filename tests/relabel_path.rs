//! The relabeling data path end to end (issue 16): an actor streams `ct` or `rp` transitions to
//! a real replay server over in-memory gRPC; the test samples them back over the wire and checks
//! every sampled row against values it reconstructs on its own from the episodes the actor
//! logged ([`actor::ActorCore::log_episodes`]):
//! - each relabeled episode is checked against the relabeling rules (cut, wall shift, grid, the
//!   corridor of `rp`) and replayed in its own workspace through the world, which gives the
//!   positions, rewards and terminals it must have;
//! - the latent is encoded here, one workspace per forward, from the relabeled workspace (or
//!   the original one, for real rows and for the `original` ablation);
//! - observations are scaled here (`p·2/31 − 1`) from the relabeled positions and goal.
//!
//! A row matches when its action and hindsight flag find an expected row and all its other
//! columns agree. The checker is shown to fail on transitions that carry the original
//! workspace's latent (the `relabeled_latent = "original"` ablation).

mod common;

use std::collections::HashMap;
use std::path::Path;
use std::time::Duration;

use actor::{ActorConfig, ActorCore, EpisodeRecord, Latents, RelabeledLatent, WorldConfig};
use env::grid::{Rect, nearest_cell};
use env::world::{REWARD_COLLISION, REWARD_GOAL, REWARD_STEP};
use env::{Env, Episode, Grid, Method, Outcome};
use learner_client::LearnerClient;
use replay_client::ReplayClient;
use replay_server::{RateLimiterConfig, ReplayConfig, TableConfig};

const LATENT: usize = actor::LATENT_DIM;
const OBS: usize = actor::OBS_DIM;

fn repo(path: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// One transition, as the learner would see it.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    obs: Vec<f32>,
    action: [f32; 2],
    reward: f32,
    next_obs: Vec<f32>,
    terminal: f32,
    hindsight: bool,
}

type Key = (u32, u32, bool);

fn key(action: [f32; 2], hindsight: bool) -> Key {
    (action[0].to_bits(), action[1].to_bits(), hindsight)
}

fn scale(p: [f64; 2]) -> [f32; 2] {
    [
        (2.0 * p[0] / 31.0 - 1.0) as f32,
        (2.0 * p[1] / 31.0 - 1.0) as f32,
    ]
}

/// The rows an episode must produce with `latent`.
fn rows_of(ep: &Episode, rewards: &[f32], latent: &[f32; LATENT], hindsight: bool) -> Vec<Row> {
    let g = scale(ep.goal);
    let n = ep.actions.len();
    (0..n)
        .map(|i| {
            let (p, q) = (scale(ep.positions[i]), scale(ep.positions[i + 1]));
            let mut obs = vec![p[0], p[1], g[0], g[1]];
            obs.extend_from_slice(latent);
            let mut next_obs = vec![q[0], q[1], g[0], g[1]];
            next_obs.extend_from_slice(latent);
            let last = i + 1 == n;
            Row {
                obs,
                action: [ep.actions[i][0] as f32, ep.actions[i][1] as f32],
                reward: rewards[i],
                next_obs,
                terminal: if last && ep.outcome != Outcome::Timeout {
                    1.0
                } else {
                    0.0
                },
                hindsight,
            }
        })
        .collect()
}

/// What [`replay`] gives back: positions, rewards, outcome.
type Replayed = (Vec<[f64; 2]>, Vec<f32>, Option<Outcome>);

/// Replays `actions` from `start` in `grid` through the world: positions, rewards, outcome.
fn replay(
    grid: Grid,
    ep: &Episode,
    start: [f64; 2],
    goal: [f64; 2],
    actions: &[[f64; 2]],
) -> Result<Replayed, String> {
    let mut env = Env::new(grid, ep.level, ep.seed, start, goal).map_err(|e| e.to_string())?;
    let mut positions = vec![start];
    let mut rewards = Vec::new();
    let mut outcome = None;
    for (i, a) in actions.iter().enumerate() {
        let s = env.step(*a).map_err(|e| format!("step {i}: {e}"))?;
        positions.push(s.position);
        rewards.push(s.reward);
        if s.outcome.is_some() {
            if i + 1 != actions.len() {
                return Err(format!(
                    "ended ({:?}) at step {i} of {}",
                    s.outcome,
                    actions.len()
                ));
            }
            outcome = s.outcome;
        }
    }
    Ok((positions, rewards, outcome))
}

fn close(a: [f64; 2], b: [f64; 2]) -> bool {
    (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9
}

/// Checks `r` against the relabeling rules for its original `o`; returns the rewards the world
/// gives it in its own workspace.
fn check_relabeled(
    o: &Episode,
    r: &Episode,
    method: Method,
    clear_half: i32,
) -> Result<Vec<f32>, String> {
    if r.outcome != Outcome::Goal {
        return Err(format!("relabeled outcome {:?}", r.outcome));
    }
    let n = o.actions.len();
    let kept = match o.outcome {
        Outcome::Collision => n - 3,
        Outcome::Wall | Outcome::Timeout => n,
        Outcome::Goal => return Err("a success was relabeled".into()),
    };
    if r.actions[..] != o.actions[..kept] {
        return Err(format!(
            "actions: {} kept of {n}, expected {kept}",
            r.actions.len()
        ));
    }
    // The shift: whole cells, away from a wall within 1.5 of the last position, only on a wall hit.
    let raw = [r.start[0] - o.start[0], r.start[1] - o.start[1]];
    let s = [raw[0].round(), raw[1].round()];
    if (raw[0] - s[0]).abs() > 1e-9 || (raw[1] - s[1]).abs() > 1e-9 {
        return Err(format!("shift {raw:?} is not whole cells"));
    }
    let last = o.positions[n];
    for (axis, &d) in s.iter().enumerate() {
        let v = last[axis];
        let ok = if o.outcome != Outcome::Wall {
            d == 0.0
        } else if v < 0.5 {
            [1.0, 2.0, 3.0].contains(&d)
        } else if v > env::grid::SIZE as f64 - 1.5 {
            [-1.0, -2.0, -3.0].contains(&d)
        } else {
            d == 0.0
        };
        if !ok {
            return Err(format!(
                "shift {s:?} after {:?} ending at {last:?}",
                o.outcome
            ));
        }
    }
    for (i, (a, b)) in r.positions.iter().zip(&o.positions).enumerate() {
        if !close(*a, [b[0] + s[0], b[1] + s[1]]) {
            return Err(format!("position {i}: {a:?} is not {b:?} shifted by {s:?}"));
        }
    }
    match method {
        Method::Ct => {
            if r.grid != o.grid.shifted(s[0] as i32, s[1] as i32) {
                return Err("ct: the grid is not the original shifted with the path".into());
            }
        }
        Method::Rp => {
            let side = 2 * clear_half + 1;
            for &p in &r.positions {
                let (cx, cy) = nearest_cell(p);
                let block = Rect {
                    x: cx - clear_half,
                    y: cy - clear_half,
                    w: side,
                    h: side,
                };
                if r.grid.rect_has_obstacle(block) {
                    return Err(format!(
                        "rp: obstacle in the {side}x{side} block around {p:?}"
                    ));
                }
            }
            if !env::relabel::goal_is_clear(&r.grid, r.goal) {
                return Err("rp: the goal's 5x5 block is not clear".into());
            }
        }
        _ => return Err(format!("unexpected method {method:?}")),
    }
    // The world's rules in the relabeled workspace.
    let (positions, rewards, outcome) = replay(r.grid, r, r.start, r.goal, &r.actions)?;
    if outcome != Some(Outcome::Goal) {
        return Err(format!("replayed outcome {outcome:?}"));
    }
    for (i, (a, b)) in positions.iter().zip(&r.positions).enumerate() {
        if !close(*a, *b) {
            return Err(format!("replayed position {i}: {a:?} vs {b:?}"));
        }
    }
    let mut expected = vec![REWARD_STEP; kept];
    expected[kept - 1] = REWARD_GOAL;
    if rewards != expected || r.rewards != expected {
        return Err("rewards are not -0.06 per step and +8 at the goal".into());
    }
    Ok(rewards)
}

/// Everything the replay server should hold, by key, plus what the reconstruction found wrong.
struct Expected {
    rows: HashMap<Key, Row>,
    problems: Vec<String>,
    /// Hindsight rows whose relabeled latent differs from the original's (the ones a wrong
    /// latent would show on), and all hindsight rows.
    hindsight_new_latent: usize,
    hindsight: usize,
    relabeled: usize,
    shifted: usize,
}

fn expect(
    records: &[EpisodeRecord],
    buffer: &env::WorkspaceBuffer,
    cae: &model::Cae,
    method: Method,
    clear_half: i32,
    latent_of_relabeled: RelabeledLatent,
) -> Expected {
    let encode = |g: &Grid| -> [f32; LATENT] { cae.encode(std::slice::from_ref(g)).unwrap()[0] };
    let mut e = Expected {
        rows: HashMap::new(),
        problems: Vec::new(),
        hindsight_new_latent: 0,
        hindsight: 0,
        relabeled: 0,
        shifted: 0,
    };
    let add = |e: &mut Expected, rows: Vec<Row>| {
        for row in rows {
            if let Some(old) = e.rows.insert(key(row.action, row.hindsight), row) {
                e.problems
                    .push(format!("two rows share the key of {old:?}"));
            }
        }
    };
    for rec in records {
        let o = &rec.original;
        let grid = buffer.workspaces[rec.workspace].grid;
        if o.grid != grid {
            e.problems
                .push("an episode's grid is not its buffer workspace's".into());
            continue;
        }
        // The original, replayed in its workspace.
        match replay(grid, o, o.start, o.goal, &o.actions) {
            Ok((positions, rewards, outcome)) => {
                let last = match o.outcome {
                    Outcome::Goal => REWARD_GOAL,
                    Outcome::Collision | Outcome::Wall => REWARD_COLLISION,
                    Outcome::Timeout => REWARD_STEP,
                };
                let ended = outcome == Some(o.outcome);
                let same = positions
                    .iter()
                    .zip(&o.positions)
                    .all(|(a, b)| close(*a, *b));
                if !ended || !same || rewards != o.rewards || *rewards.last().unwrap() != last {
                    e.problems
                        .push(format!("original {:?} does not replay", o.outcome));
                }
            }
            Err(err) => e.problems.push(format!("original: {err}")),
        }
        let original_latent = encode(&grid);
        add(&mut e, rows_of(o, &o.rewards, &original_latent, false));
        let Some(r) = &rec.relabeled else { continue };
        e.relabeled += 1;
        if r.start != o.start {
            e.shifted += 1;
        }
        match check_relabeled(o, r, method, clear_half) {
            Ok(rewards) => {
                let latent = match latent_of_relabeled {
                    RelabeledLatent::Relabeled => encode(&r.grid),
                    RelabeledLatent::Original => original_latent,
                };
                let differs = encode(&r.grid)
                    .iter()
                    .zip(&original_latent)
                    .any(|(a, b)| (a - b).abs() > 1e-3);
                e.hindsight += r.actions.len();
                if differs {
                    e.hindsight_new_latent += r.actions.len();
                }
                add(&mut e, rows_of(r, &rewards, &latent, true));
            }
            Err(err) => e.problems.push(format!("relabeled: {err}")),
        }
    }
    e
}

fn row_matches(got: &Row, want: &Row) -> Result<(), String> {
    let near = |a: &[f32], b: &[f32], tol: f32| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol);
    // Positions and goal: f64 → f32 either way (≤ 1 ulp apart); the latent: one forward here,
    // a batched one in the actor (a few ulps apart at most).
    for (name, g, w) in [
        ("obs", &got.obs, &want.obs),
        ("next_obs", &got.next_obs, &want.next_obs),
    ] {
        if !near(&g[..4], &w[..4], 1e-6) {
            return Err(format!(
                "{name} position/goal {:?} vs {:?}",
                &g[..4],
                &w[..4]
            ));
        }
        if !near(&g[4..], &w[4..], 1e-4) {
            return Err(format!("{name} latent {:?} vs {:?}", &g[4..], &w[4..]));
        }
    }
    if got.reward != want.reward || got.terminal != want.terminal {
        return Err(format!(
            "reward/terminal {}/{} vs {}/{}",
            got.reward, got.terminal, want.reward, want.terminal
        ));
    }
    Ok(())
}

/// What the replay server gave back.
struct Readback {
    table_size: u64,
    inserted_hindsight: u64,
    sampled: usize,
    sampled_hindsight: usize,
    /// Sampled rows that found no expected row, or disagreed with it.
    mismatches: Vec<String>,
    /// Distinct expected rows seen.
    covered: usize,
}

async fn read_back(client: &ReplayClient, expected: &Expected, draws: usize) -> Readback {
    let info = client.info(Some("transitions")).await.unwrap().remove(0);
    let mut seen = std::collections::HashSet::new();
    let mut out = Readback {
        table_size: info.size,
        inserted_hindsight: info.inserted_hindsight,
        sampled: 0,
        sampled_hindsight: 0,
        mismatches: Vec::new(),
        covered: 0,
    };
    while out.sampled < draws {
        let b = client
            .sample("transitions", 1024, Duration::from_secs(30))
            .await
            .unwrap();
        assert_eq!(b.obs_dim, OBS);
        for i in 0..b.len() {
            let got = Row {
                obs: b.obs[i * OBS..(i + 1) * OBS].to_vec(),
                action: [b.action[2 * i], b.action[2 * i + 1]],
                reward: b.reward[i],
                next_obs: b.next_obs[i * OBS..(i + 1) * OBS].to_vec(),
                terminal: b.terminal[i],
                hindsight: b.hindsight[i],
            };
            out.sampled += 1;
            out.sampled_hindsight += got.hindsight as usize;
            let k = key(got.action, got.hindsight);
            match expected.rows.get(&k) {
                None => out.mismatches.push(format!(
                    "{} row: no expected row for {got:?}",
                    if got.hindsight { "hindsight" } else { "real" }
                )),
                Some(want) => {
                    if let Err(e) = row_matches(&got, want) {
                        out.mismatches.push(format!(
                            "{} row: {e}",
                            if got.hindsight { "hindsight" } else { "real" }
                        ));
                    }
                    seen.insert(k);
                }
            }
        }
    }
    out.covered = seen.len();
    out
}

/// Runs one actor (random actions: no weights are published) for `steps` real steps against an
/// in-memory replay server; returns its logged episodes and the replay client.
async fn stream(
    cfg: ActorConfig,
    steps: u64,
) -> (
    Vec<EpisodeRecord>,
    env::WorkspaceBuffer,
    ReplayClient,
    actor::ActorSummary,
    tokio::sync::watch::Sender<bool>,
) {
    let table = TableConfig {
        capacity: 1_000_000,
        seed: Some(5),
        rate_limiter: RateLimiterConfig {
            min_size_to_sample: 1,
            ..RateLimiterConfig::disabled()
        },
        ..TableConfig::default()
    };
    let (_server, replay_conn, stop) = common::in_memory_replay(ReplayConfig {
        tables: vec![table],
        metrics_listen: String::new(),
        ..ReplayConfig::default()
    })
    .await;
    let lc = common::silent_learner();
    let world = WorldConfig {
        train_level: env::Level::Medium,
        buffer_size: 20,
        ..WorldConfig::default()
    };
    let cfg = ActorConfig {
        envs: 8,
        flush_transitions: 256,
        max_env_steps: steps,
        ..cfg
    };
    let enc = actor::load_encoder(&repo("assets/cae.safetensors")).unwrap();
    let buffer = world.train_buffer();
    let latents = Latents::for_buffer(enc, &buffer).unwrap();
    let mut core = ActorCore::from_config(&cfg, buffer.clone(), latents, 42).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    core.log_episodes(tx);
    let replay = ReplayClient::new(common::channel(&replay_conn).await);
    let learner = LearnerClient::new(common::channel(&lc).await);
    let summary = actor::run_actor_core(
        cfg,
        0,
        core,
        replay.clone(),
        learner,
        None,
        std::future::pending(),
    )
    .await
    .expect("the actor runs");
    assert_eq!(summary.batches_unacked, 0, "every batch was acknowledged");
    let records: Vec<EpisodeRecord> = rx.try_iter().collect();
    (records, buffer, replay, summary, stop)
}

fn cae() -> model::Cae {
    model::Cae::load(repo("assets/cae.safetensors"), model::Device::Cpu).unwrap()
}

/// The default actor with `strategy`.
fn with_strategy(strategy: &str) -> ActorConfig {
    ActorConfig {
        strategy: strategy.parse().unwrap(),
        ..ActorConfig::default()
    }
}

/// Streams with `cfg`, reconstructs expecting the relabeled latent, reads back, and asserts that
/// everything agrees (`assert_clean`); returns the reconstruction and the actor's summary.
async fn check_clean(cfg: ActorConfig) -> (Expected, actor::ActorSummary) {
    let method = cfg.strategy.method;
    let clear_half = (cfg.rp_clear / 2) as i32;
    let (records, buffer, client, summary, stop) = stream(cfg, 2400).await;
    let latent = RelabeledLatent::Relabeled;
    let e = expect(&records, &buffer, &cae(), method, clear_half, latent);
    let r = read_back(&client, &e, 5 * e.rows.len()).await;
    let _ = stop.send(true);
    let st = &summary.stats;
    eprintln!(
        "{method:?}: {} episodes, {} failed, {} relabeled ({:.1}%), {} shifted; hindsight share \
         stored {:.3}, sampled {:.3} ({} rows drawn)",
        st.episodes,
        st.episodes - st.successes,
        e.relabeled,
        100.0 * e.relabeled as f64 / (st.episodes - st.successes).max(1) as f64,
        e.shifted,
        e.hindsight as f64 / e.rows.len() as f64,
        r.sampled_hindsight as f64 / r.sampled as f64,
        r.sampled
    );
    assert_clean(&e, &r, &summary);
    (e, summary)
}

fn assert_clean(e: &Expected, r: &Readback, s: &actor::ActorSummary) {
    assert!(
        e.problems.is_empty(),
        "reconstruction: {:?}",
        &e.problems[..e.problems.len().min(5)]
    );
    // Everything the actor streamed is in the table, and the log covers all of it.
    assert_eq!(r.table_size as usize, e.rows.len());
    assert_eq!(
        s.stats.real_transitions + s.stats.hindsight_transitions,
        e.rows.len() as u64
    );
    assert_eq!(r.inserted_hindsight as usize, e.hindsight);
    assert!(
        r.mismatches.is_empty(),
        "{} of {} sampled rows disagree, e.g. {:?}",
        r.mismatches.len(),
        r.sampled,
        &r.mismatches[..r.mismatches.len().min(3)]
    );
    // 5 draws per row: each row is missed with probability e^-5.
    assert!(
        r.covered as f64 >= 0.97 * e.rows.len() as f64,
        "{} of {} rows sampled",
        r.covered,
        e.rows.len()
    );
    // Uniform sampling: the sampled mix of hindsight rows is the stored mix (within 5 sd).
    let p = e.hindsight as f64 / e.rows.len() as f64;
    let n = r.sampled as f64;
    let got = r.sampled_hindsight as f64 / n;
    assert!(
        (got - p).abs() <= 5.0 * (p * (1.0 - p) / n).sqrt(),
        "sampled hindsight fraction {got:.4} vs stored {p:.4}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rp_transitions_reach_the_replay_server_in_the_relabeled_workspace() {
    let (e, _) = check_clean(with_strategy("rp")).await;
    assert!(
        e.relabeled >= 30 && e.shifted >= 5,
        "{} relabeled, {} shifted",
        e.relabeled,
        e.shifted
    );
    // Every rp workspace is new: its latent is not the original's, so a wrong one would show.
    assert!(
        e.hindsight_new_latent as f64 >= 0.99 * e.hindsight as f64,
        "{} of {}",
        e.hindsight_new_latent,
        e.hindsight
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ct_transitions_reach_the_replay_server_shifted_only_after_a_wall_hit() {
    let (e, _) = check_clean(with_strategy("ct")).await;
    // Both kinds occur: wall shifts (a new latent) and unshifted cuts (the original's).
    assert!(
        e.shifted >= 5 && e.relabeled > e.shifted,
        "{} relabeled, {} shifted",
        e.relabeled,
        e.shifted
    );
    assert!(e.hindsight_new_latent > 0 && e.hindsight_new_latent < e.hindsight);
}

/// The `original` ablation stores the original workspace's latent with relabeled `rp`
/// transitions, and the checker above notices exactly that: it is the mistake the checks are
/// there to catch.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_original_latent_ablation_is_what_the_checks_catch() {
    let cfg = ActorConfig {
        relabeled_latent: RelabeledLatent::Original,
        ..with_strategy("rp")
    };
    let (records, buffer, client, summary, stop) = stream(cfg, 1200).await;
    let cae = cae();
    let right = expect(
        &records,
        &buffer,
        &cae,
        Method::Rp,
        3,
        RelabeledLatent::Relabeled,
    );
    let r = read_back(&client, &right, 3 * right.rows.len()).await;
    let wrong_latent = r.mismatches.iter().filter(|m| m.contains("latent")).count();
    assert!(
        wrong_latent as f64 >= 0.9 * r.sampled_hindsight as f64 && r.sampled_hindsight > 0,
        "{wrong_latent} latent mismatches in {} sampled hindsight rows",
        r.sampled_hindsight
    );
    assert!(
        r.mismatches.iter().all(|m| m.starts_with("hindsight")),
        "real rows are unaffected"
    );
    // With the original latent expected, everything agrees.
    let as_configured = expect(
        &records,
        &buffer,
        &cae,
        Method::Rp,
        3,
        RelabeledLatent::Original,
    );
    let r = read_back(&client, &as_configured, 5 * as_configured.rows.len()).await;
    assert_clean(&as_configured, &r, &summary);
    let _ = stop.send(true);
}

/// The other two ablation knobs: a 5×5 `rp` corridor (checked above with half-width 2) and a
/// relabeling probability, which drops about that share of the relabeled episodes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_narrow_corridor_and_a_relabeling_probability_reach_the_replay_server() {
    let cfg = ActorConfig {
        rp_clear: 5,
        relabel_probability: 0.6,
        ..with_strategy("rp")
    };
    let (e, s) = check_clean(cfg).await;
    let dropped = s
        .stats
        .skipped
        .get(actor::core::SKIP_PROBABILITY)
        .copied()
        .unwrap_or(0);
    let candidates = (s.stats.relabeled + dropped) as f64;
    let kept = s.stats.relabeled as f64 / candidates;
    assert!(
        (kept - 0.6).abs() <= 5.0 * (0.6 * 0.4 / candidates).sqrt(),
        "kept {kept:.3} of {candidates} relabeled episodes"
    );
    assert_eq!(e.relabeled as u64, s.stats.relabeled);
}

/// The ablation settings parse from TOML, default to the report's behaviour, and bad values are
/// refused with the setting named.
#[test]
fn ablation_settings_parse_default_and_refuse_bad_values() {
    let d = ActorConfig::default();
    assert_eq!(
        (d.relabeled_latent, d.rp_clear, d.relabel_probability),
        (RelabeledLatent::Relabeled, 7, 1.0)
    );
    assert_eq!(d.strategy().rp_clear_half, env::relabel::RP_CLEAR_HALF);
    let c: ActorConfig = toml::from_str(
        "strategy = \"rp\"\nrelabeled_latent = \"original\"\nrp_clear = 5\nrelabel_probability = 0.9",
    )
    .unwrap();
    c.validate().unwrap();
    assert_eq!(c.relabeled_latent, RelabeledLatent::Original);
    assert_eq!(c.strategy().rp_clear_half, 2);
    assert_eq!(c.relabel_probability, 0.9);
    let text = toml::to_string(&c).unwrap();
    assert_eq!(toml::from_str::<ActorConfig>(&text).unwrap(), c);
    assert!(toml::from_str::<ActorConfig>("relabeled_latent = \"new\"").is_err());
    assert!(toml::from_str::<ActorConfig>("rp_corridor = 5").is_err());
    for (field, bad) in [
        ("rp_clear", "rp_clear = 6"),
        ("rp_clear", "rp_clear = 3"),
        ("rp_clear", "rp_clear = 33"),
        ("relabel_probability", "relabel_probability = 0.0"),
        ("relabel_probability", "relabel_probability = 1.5"),
        ("relabel_probability", "relabel_probability = nan"),
    ] {
        let c: ActorConfig = toml::from_str(bad).unwrap();
        let err = c.validate().unwrap_err();
        assert!(err.contains(field), "{bad}: {err}");
        let buffer = env::WorkspaceBuffer::generate(env::Level::Medium, 2, 0);
        let enc = actor::load_encoder(&repo("assets/cae.safetensors")).unwrap();
        let latents = Latents::for_buffer(enc, &buffer).unwrap();
        assert!(ActorCore::from_config(&c, buffer, latents, 0).is_err());
    }
    // The experiment file carries them under [actor].
    let exp: hwr::ExperimentConfig =
        toml::from_str("[actor]\nstrategy = \"rp\"\nrelabeled_latent = \"original\"\nrp_clear = 5")
            .unwrap();
    assert_eq!(exp.actor.rp_clear, 5);
}
