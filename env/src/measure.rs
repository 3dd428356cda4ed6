//! Measurements over many episodes, behind `hwr workspaces stats`, `hwr relabel`, `hwr bench env`
//! and `hwr bench relabel`: a level's statistics, relabeling's counts over a batch of episodes,
//! and the world's and relabeling's speed on one thread.
//!
//! Seeding follows the commands': one seed gives everything. The episodes draw from
//! ChaCha8(seed) on stream 1 ([`stream`]), relabeling from stream 2.

use std::collections::BTreeMap;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::relabel::{GOAL_RETRIES, Method, Skip, Strategy, detour, path_clearance};
use crate::{Env, EnvError, Episode, Level, Policy, TestEpisode, TestLevel, WorkspaceBuffer};

/// ChaCha8(seed) on `stream`: stream 1 draws episodes, stream 2 relabels.
pub fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Runs `count` episodes with `policy` in workspaces drawn from `buffer`, calling `each` on every
/// one as it finishes.
pub fn run_episodes<E: From<EnvError>>(
    buffer: &WorkspaceBuffer,
    policy: Policy,
    count: usize,
    rng: &mut ChaCha8Rng,
    mut each: impl FnMut(usize, Episode) -> Result<(), E>,
) -> Result<(), E> {
    for i in 0..count {
        let (_, ws) = buffer.sample(rng);
        let mut env = Env::in_workspace(ws, rng)?;
        let mut act_rng = ChaCha8Rng::seed_from_u64(rng.random());
        let ep = crate::run_episode(&mut env, |e| policy.act(e, &mut act_rng))?;
        each(i, ep)?;
    }
    Ok(())
}

/// Runs `policy` on the first `count` test episodes of `test` with evaluation seed `seed`
/// ([`TestLevel::episodes`]: the episodes `hwr workspaces stats` measures, easy with its goal
/// cap, hard with a passage per episode), calling `each(i, episode)` in order.
pub fn run_test_episodes<E: From<EnvError>>(
    test: &TestLevel,
    policy: Policy,
    count: usize,
    seed: u64,
    mut each: impl FnMut(usize, Episode) -> Result<(), E>,
) -> Result<(), E> {
    let mut act_rng = stream(seed, 2);
    for (i, t) in test.episodes(count, seed)?.iter().enumerate() {
        let mut env = t.env()?;
        let ep = crate::run_episode(&mut env, |e| policy.act(e, &mut act_rng))?;
        each(i, ep)?;
    }
    Ok(())
}

/// A level's test episodes, as the evaluator draws them.
#[derive(Clone, Debug, Serialize)]
pub struct LevelStats {
    pub level: Level,
    pub count: usize,
    pub episodes: usize,
    pub seed: u64,
    /// The goal cap the episodes were drawn with (cells per axis); null for none.
    pub goal_cap: Option<f64>,
    /// Fraction of episodes the report's clearance-box walk calls feasible.
    pub sl_box_feasible: f64,
    /// Fraction of episodes the straight policy solves under the collision rule.
    pub sl_physical_feasible: f64,
    /// Rectangles drawn per episode's workspace (hard: the base's and the passage pair).
    pub mean_obstacles: f64,
    /// 4-connected obstacle regions per episode's workspace (overlapping rectangles merge).
    pub mean_obstacle_components: f64,
    pub mean_free_fraction: f64,
    pub mean_start_goal_distance: f64,
}

/// `episodes` test episodes of `level` on `count` base workspaces, drawn as the evaluator draws
/// them with evaluation seed `seed` ([`TestLevel::episodes`]).
pub fn level_stats(
    level: Level,
    count: usize,
    episodes: usize,
    seed: u64,
    goal_cap: Option<f64>,
) -> Result<LevelStats, EnvError> {
    let test = TestLevel::generate(level, count, seed, goal_cap);
    let eps = test.episodes(episodes, seed)?;
    let n = eps.len() as f64;
    let mean = |f: &dyn Fn(&TestEpisode) -> f64| eps.iter().map(f).sum::<f64>() / n;
    Ok(LevelStats {
        level,
        count,
        episodes,
        seed,
        goal_cap,
        sl_box_feasible: mean(&|e| crate::sl_box(&e.grid, e.start, e.goal) as u8 as f64),
        sl_physical_feasible: mean(&|e| crate::sl_physical(&e.grid, e.start, e.goal) as u8 as f64),
        mean_obstacles: mean(&|e| e.rects.len() as f64),
        mean_obstacle_components: mean(&|e| e.grid.obstacle_components() as f64),
        mean_free_fraction: mean(&|e| e.grid.free_fraction()),
        mean_start_goal_distance: mean(&|e| (e.goal[0] - e.start[0]).hypot(e.goal[1] - e.start[1])),
    })
}

/// What relabeling did to a batch of episodes.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RelabelCounts {
    pub episodes: usize,
    pub failed: usize,
    pub relabeled: usize,
    pub skipped_zigzag: usize,
    pub skipped_no_goal_fitted: usize,
    pub skipped_too_short: usize,
    pub skipped_collides: usize,
    pub skipped_sl_infeasible: usize,
    /// `bend` strategies: relabeled episodes whose path was bent (the rest were too short for
    /// an arc and kept the flown path, as `rp` does).
    pub bent: usize,
    /// Relabeled episodes whose straight line from start to goal fails both straight-line
    /// tests (the report's box test and our physical one): successes a straight line could not
    /// have had. `+block` strategies aim for this; where it is not so, they fell back to the
    /// plain strategy (the path left no room for a blocking obstacle).
    pub straight_line_blocked: usize,
    /// Relabeled episodes: mean over episodes of the mean distance from path positions to the
    /// nearest blocked cell centre (walls included; collision is < 1.5).
    pub mean_path_clearance: Option<f64>,
    /// Relabeled episodes: mean of each episode's smallest clearance.
    pub mean_min_path_clearance: Option<f64>,
    pub mean_obstacle_cells: Option<f64>,
    pub mean_obstacle_components: Option<f64>,
    /// Relabeled episodes whose workspace has no obstacle cell at all.
    pub empty_workspaces: usize,
    pub mean_relabeled_steps: Option<f64>,
    /// Running sums behind the means.
    #[serde(skip)]
    sums: [f64; 5],
}

impl RelabelCounts {
    /// Counts one episode and what relabeling it gave (`None` for a success, which is not
    /// relabeled).
    pub fn add(&mut self, original: &Episode, result: Option<&Result<Episode, Skip>>) {
        self.episodes += 1;
        let Some(result) = result else { return };
        self.failed += 1;
        match result {
            Ok(r) => {
                self.relabeled += 1;
                let (mean, min) = path_clearance(r);
                let add = [
                    mean,
                    min,
                    r.grid.obstacle_cells() as f64,
                    r.grid.obstacle_components() as f64,
                    r.len() as f64,
                ];
                for (s, a) in self.sums.iter_mut().zip(add) {
                    *s += a;
                }
                self.empty_workspaces += (r.grid.obstacle_cells() == 0) as usize;
                if r.strategy
                    .as_ref()
                    .is_some_and(|s| s.method == Method::Bend)
                {
                    self.bent += detour::is_bent(original, r) as usize;
                }
                self.straight_line_blocked +=
                    detour::straight_line_blocked(&r.grid, r.start, r.goal) as usize;
            }
            Err(skip) => match skip {
                Skip::ZigZag { .. } => self.skipped_zigzag += 1,
                Skip::NoGoalFitted => self.skipped_no_goal_fitted += 1,
                Skip::TooShort { .. } => self.skipped_too_short += 1,
                Skip::Collides => self.skipped_collides += 1,
                Skip::SlInfeasible => self.skipped_sl_infeasible += 1,
                Skip::NotFailed | Skip::NoRelabeling | Skip::PerTransition => {}
            },
        }
        if self.relabeled > 0 {
            let n = self.relabeled as f64;
            let [c, m, o, k, s] = self.sums.map(|v| Some(v / n));
            self.mean_path_clearance = c;
            self.mean_min_path_clearance = m;
            self.mean_obstacle_cells = o;
            self.mean_obstacle_components = k;
            self.mean_relabeled_steps = s;
        }
    }
}

/// `hwr bench env`: the world's speed on one thread.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBench {
    /// Steps per second, one thread, random unit actions, resets (workspace, start, goal) included.
    pub env_steps_per_s: f64,
    /// Peer figure: episodes per second in the same run.
    pub episodes_per_s: f64,
    /// Peer figure: collision checks alone per second, on the same positions' kind of points.
    pub contact_checks_per_s: f64,
    pub steps: usize,
    pub episodes: usize,
    pub level: Level,
    pub seconds: f64,
}

/// Times `steps` random-action steps (resets included) in a buffer of 100 `level` workspaces,
/// then as many collision checks alone.
pub fn bench_env(level: Level, steps: usize, seed: u64) -> Result<EnvBench, EnvError> {
    let buffer = WorkspaceBuffer::generate(level, 100, seed);
    let mut rng = stream(seed, 1);
    let mut env = Env::in_workspace(&buffer.workspaces[0], &mut rng)?;
    let (mut done, mut episodes) = (0usize, 0usize);
    let t0 = Instant::now();
    while done < steps {
        env.reset(&buffer, &mut rng)?;
        episodes += 1;
        loop {
            let s = env.step(crate::random_action(&mut rng))?;
            done += 1;
            if s.outcome.is_some() {
                break;
            }
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(env.position());
    // Peer: Grid::contact alone, on random points of the grid's box.
    let grids: Vec<_> = buffer.workspaces.iter().map(|w| w.grid).collect();
    let t1 = Instant::now();
    let mut hits = 0usize;
    for i in 0..steps {
        let p = [rng.random_range(0.0..31.0), rng.random_range(0.0..31.0)];
        hits += grids[i % grids.len()]
            .contact(std::hint::black_box(p))
            .is_some() as usize;
    }
    let check_s = t1.elapsed().as_secs_f64();
    std::hint::black_box(hits);
    Ok(EnvBench {
        env_steps_per_s: done as f64 / seconds,
        episodes_per_s: episodes as f64 / seconds,
        contact_checks_per_s: steps as f64 / check_s,
        steps: done,
        episodes,
        level,
        seconds,
    })
}

/// One strategy's row of [`RelabelBench`].
#[derive(Clone, Debug, Serialize)]
pub struct StrategyBench {
    pub goal_retries: usize,
    /// Relabeled episodes produced per second (skips not counted), one thread.
    pub relabeled_per_s: f64,
    /// relabel() calls per second, skips included.
    pub calls_per_s: f64,
    pub relabeled_fraction: f64,
}

/// `hwr bench relabel`: relabeling's speed on one thread.
#[derive(Clone, Debug, Serialize)]
pub struct RelabelBench {
    pub level: Level,
    pub policy: Policy,
    pub failed_episodes: usize,
    pub passes: usize,
    pub strategies: BTreeMap<String, StrategyBench>,
    /// Peer figure: failed episodes generated per second (running the env), one thread.
    pub episodes_generated_per_s: f64,
}

/// Why [`bench_relabel`] could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchRelabelError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("the {policy} policy almost never fails on {level}: no pool to relabel")]
    NoFailures { policy: Policy, level: Level },
}

/// Relabels a pool of `episodes` failed `policy` episodes `passes` times with each of the
/// report's strategies, and ct and rp with the authors' 1000 goal retries (the peer rows).
pub fn bench_relabel(
    level: Level,
    policy: Policy,
    episodes: usize,
    passes: usize,
    seed: u64,
) -> Result<RelabelBench, BenchRelabelError> {
    let buffer = WorkspaceBuffer::generate(level, 100, seed);
    let mut rng = stream(seed, 1);
    let mut pool = Vec::with_capacity(episodes);
    let t0 = Instant::now();
    let mut generated = 0usize;
    while pool.len() < episodes {
        run_episodes(&buffer, policy, 1, &mut rng, |_, ep| {
            generated += 1;
            if !ep.is_success() {
                pool.push(ep);
            }
            Ok::<_, EnvError>(())
        })?;
        if generated > 100 * episodes {
            return Err(BenchRelabelError::NoFailures { policy, level });
        }
    }
    let gen_s = t0.elapsed().as_secs_f64();
    let mut strategies = BTreeMap::new();
    let runs = [
        ("ct", GOAL_RETRIES),
        ("ct+zigzag-filter", GOAL_RETRIES),
        ("rp", GOAL_RETRIES),
        ("rp+zigzag-filter", GOAL_RETRIES),
        ("sl", GOAL_RETRIES),
        ("ct", 1000),
        ("rp", 1000),
    ];
    for (name, retries) in runs {
        let strategy = name
            .parse::<Strategy>()
            .expect("the bench's strategy names parse")
            .with_goal_retries(retries);
        let key = if retries == GOAL_RETRIES || strategy.method == Method::Sl {
            name.to_string()
        } else {
            format!("{name}@{retries}-retries")
        };
        let mut relabel_rng = stream(seed, 2);
        let mut ok = 0usize;
        let t = Instant::now();
        for _ in 0..passes {
            for ep in &pool {
                ok += crate::relabel(std::hint::black_box(ep), &strategy, &mut relabel_rng).is_ok()
                    as usize;
            }
        }
        let secs = t.elapsed().as_secs_f64();
        let calls = passes * pool.len();
        strategies.insert(
            key,
            StrategyBench {
                goal_retries: retries,
                relabeled_per_s: ok as f64 / secs,
                calls_per_s: calls as f64 / secs,
                relabeled_fraction: ok as f64 / calls as f64,
            },
        );
    }
    Ok(RelabelBench {
        level,
        policy,
        failed_episodes: pool.len(),
        passes,
        strategies,
        episodes_generated_per_s: generated as f64 / gen_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_stats_match_the_level_and_are_seeded() {
        let a = level_stats(Level::Medium, 20, 200, 3, None).unwrap();
        assert_eq!(a.episodes, 200);
        for f in [
            a.sl_box_feasible,
            a.sl_physical_feasible,
            a.mean_free_fraction,
        ] {
            assert!((0.0..=1.0).contains(&f), "{a:?}");
        }
        assert!(a.mean_obstacles >= 1.0, "medium has obstacles: {a:?}");
        let empty = level_stats(Level::Empty, 5, 50, 3, None).unwrap();
        assert_eq!(
            empty.sl_physical_feasible, 1.0,
            "a straight line solves an empty workspace"
        );
        assert_eq!(empty.mean_obstacles, 0.0);
        let b = level_stats(Level::Medium, 20, 200, 3, None).unwrap();
        assert_eq!(a.sl_box_feasible, b.sl_box_feasible);
        assert_eq!(a.mean_start_goal_distance, b.mean_start_goal_distance);
    }

    #[test]
    fn relabel_counts_add_up() {
        let buffer = WorkspaceBuffer::generate(Level::Medium, 20, 1);
        let strategy: Strategy = "rp".parse().unwrap();
        let (mut rng, mut relabel_rng) = (stream(1, 1), stream(1, 2));
        let mut c = RelabelCounts::default();
        run_episodes(&buffer, Policy::Random, 200, &mut rng, |_, ep| {
            let r = (!ep.is_success()).then(|| crate::relabel(&ep, &strategy, &mut relabel_rng));
            c.add(&ep, r.as_ref());
            Ok::<_, EnvError>(())
        })
        .unwrap();
        assert_eq!(c.episodes, 200);
        let skipped = c.skipped_zigzag
            + c.skipped_no_goal_fitted
            + c.skipped_too_short
            + c.skipped_collides
            + c.skipped_sl_infeasible;
        assert_eq!(c.relabeled + skipped, c.failed, "{c:?}");
        assert!(c.relabeled > 0, "{c:?}");
        let steps = c.mean_relabeled_steps.unwrap();
        assert!(steps >= 1.0, "{c:?}");
        assert!(c.mean_min_path_clearance.unwrap() <= c.mean_path_clearance.unwrap());
    }

    #[test]
    fn benches_measure_and_refuse_a_policy_that_never_fails() {
        let b = bench_env(Level::Medium, 2_000, 0).unwrap();
        assert!(b.steps >= 2_000, "{b:?}");
        assert!(b.episodes >= 1 && b.env_steps_per_s > 0.0 && b.contact_checks_per_s > 0.0);
        let r = bench_relabel(Level::Medium, Policy::Random, 20, 1, 0).unwrap();
        assert_eq!(r.failed_episodes, 20);
        assert_eq!(r.strategies.len(), 7);
        assert!(r.strategies.values().all(|s| s.calls_per_s > 0.0));
        let err = bench_relabel(Level::Empty, Policy::Straight, 5, 1, 0).unwrap_err();
        assert!(matches!(err, BenchRelabelError::NoFailures { .. }), "{err}");
    }

    /// `hwr episodes --test`: the test episodes themselves (easy with its cap), flown in order.
    #[test]
    fn test_episodes_are_the_evaluators_and_keep_the_easy_cap() {
        let test = TestLevel::generate(Level::Easy, 20, 4, Level::Easy.default_goal_cap());
        let want = test.episodes(40, 4).unwrap();
        let mut got = Vec::new();
        run_test_episodes::<EnvError>(&test, Policy::Straight, 40, 4, |i, ep| {
            got.push((i, ep));
            Ok(())
        })
        .unwrap();
        assert_eq!(got.len(), 40);
        for ((i, ep), t) in got.iter().zip(&want) {
            assert_eq!(
                (ep.start, ep.goal, ep.grid),
                (t.start, t.goal, t.grid),
                "episode {i}"
            );
            assert!(
                (ep.goal[0] - ep.start[0]).abs() <= 15.0
                    && (ep.goal[1] - ep.start[1]).abs() <= 15.0
            );
            ep.validate().unwrap();
        }
    }
}
