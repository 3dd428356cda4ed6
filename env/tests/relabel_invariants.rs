//! Issue 3's invariants, checked over thousands of random episodes per strategy and level.
//!
//! 1. A relabeled episode is a valid episode of the world: replaying its actions from its start,
//!    in its workspace, towards its goal gives exactly its positions; no collision anywhere; the
//!    goal is reached at the last step and not before.
//! 2. Rewards are recomputed: −0.06 per step, then +8 and terminal at the last step.
//! 3. Relabeling never mutates the original, and it is deterministic given the rng seed.
//! 4. The new workspace stays 32×32 binary and keeps start and goal clear.
//!
//! The replay here is written out from the rules, not taken from `Env`, so a bug shared by `Env`
//! and `relabel` would still show.

use std::collections::BTreeMap;

use env::relabel::detour::{is_bent, straight_line_blocked};
use env::relabel::{CUT_STEPS, goal_is_clear, mean_turn_angle};
use env::world::MAX_STEPS;
use env::{
    Env, Episode, Grid, Level, Method, Outcome, Skip, Strategy, WorkspaceBuffer, relabel,
    run_episode,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const EPISODES: usize = 3000;

/// The rules, written out: collision is clearance < 1.5 by a full scan, goal is ‖p − g‖ ≤ 1.
fn replay_from_rules(r: &Episode) {
    assert!(!r.actions.is_empty());
    assert_eq!(r.positions.len(), r.actions.len() + 1);
    assert_eq!(r.rewards.len(), r.actions.len());
    assert_eq!(r.positions[0], r.start);
    assert!(r.grid.clearance(r.start) >= 1.5, "start in collision");
    let n = r.actions.len();
    let mut p = r.start;
    for (i, a) in r.actions.iter().enumerate() {
        let norm = a[0].hypot(a[1]);
        assert!((norm - 1.0).abs() < 1e-9, "actions are unit steps");
        p = [p[0] + a[0] / norm, p[1] + a[1] / norm];
        let q = r.positions[i + 1];
        assert!(
            (p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9,
            "step {i}: {p:?} vs {q:?}"
        );
        p = q;
        let d_goal = (p[0] - r.goal[0]).hypot(p[1] - r.goal[1]);
        if i + 1 < n {
            assert!(d_goal > 1.0, "goal reached early, at step {} of {n}", i + 1);
            assert!(r.grid.clearance(p) >= 1.5, "collision at step {}", i + 1);
            assert_eq!(r.rewards[i], -0.06);
        } else {
            assert!(d_goal <= 1.0, "goal not reached at the last step");
            assert_eq!(r.rewards[i], 8.0);
        }
    }
    assert_eq!(r.outcome, Outcome::Goal);
    let tr: Vec<_> = r.transitions().collect();
    assert!(tr[..n - 1].iter().all(|t| !t.terminal && !t.truncated));
    assert!(tr[n - 1].terminal && !tr[n - 1].truncated);
}

/// `keeps_goal`: the strategy keeps the original's goal (`sl`, checked by the caller), which the
/// world drew by its own rule (a free window around the goal's cell, clipped, never the last row
/// or column; on hard, cleared only where the passage blocked it); every other strategy fits a
/// new goal with a clear 5×5 block.
fn check_workspace(r: &Episode, keeps_goal: bool) {
    let rows = r.grid.to_rows();
    assert_eq!(rows.len(), 32);
    assert!(
        rows.iter()
            .all(|row| row.len() == 32 && row.bytes().all(|c| c == b'0' || c == b'1'))
    );
    assert!(r.grid.to_bytes().iter().all(|&b| b <= 1));
    let (sx, sy) = (r.start[0].round() as usize, r.start[1].round() as usize);
    assert!(!r.grid.get(sx, sy), "start cell is an obstacle");
    assert!(
        keeps_goal || goal_is_clear(&r.grid, r.goal),
        "goal not clear: {:?}\n{:?}",
        r.goal,
        r.grid
    );
}

#[derive(Clone, Copy)]
enum Pol {
    Random,
    Straight,
    NoisyStraight,
}

fn episode(buf: &WorkspaceBuffer, pol: Pol, rng: &mut ChaCha8Rng) -> Episode {
    let (_, ws) = buf.sample(rng);
    let mut env = Env::in_workspace(ws, rng).unwrap();
    let mut r2 = ChaCha8Rng::seed_from_u64(rng.random());
    run_episode(&mut env, |e| {
        let (p, g) = (e.position(), e.goal());
        match pol {
            Pol::Random => env::random_action(&mut r2),
            Pol::Straight => [g[0] - p[0], g[1] - p[1]],
            Pol::NoisyStraight => {
                let z: f64 = r2.sample(StandardNormal);
                let (s, c) = ((g[1] - p[1]).atan2(g[0] - p[0]) + 0.8 * z).sin_cos();
                [c, s]
            }
        }
    })
    .unwrap()
}

#[test]
fn relabeled_episodes_keep_every_invariant() {
    let strategies: Vec<Strategy> = [
        "ct",
        "ct+zigzag-filter",
        "rp",
        "rp+zigzag-filter",
        "sl",
        "rp+block",
        "bend",
        "bend+block",
    ]
    .iter()
    .map(|s| s.parse().unwrap())
    .collect();
    let mut summary = BTreeMap::new();
    for level in Level::ALL {
        let buf = WorkspaceBuffer::generate(level, 100, 11);
        for (si, strategy) in strategies.iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + si as u64);
            let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
            let mut rp_obstacles = 0u64;
            let (mut blocked, mut added_block, mut bent) = (0usize, 0usize, 0usize);
            for i in 0..EPISODES {
                let pol = [Pol::Random, Pol::NoisyStraight, Pol::Random, Pol::Straight][i % 4];
                let ep = episode(&buf, pol, &mut rng);
                let before = ep.clone();
                let seed: u64 = rng.random();
                let result = relabel(&ep, strategy, &mut ChaCha8Rng::seed_from_u64(seed));
                // 3. Unchanged original; same seed, same result.
                assert_eq!(ep, before);
                assert_eq!(
                    result,
                    relabel(&ep, strategy, &mut ChaCha8Rng::seed_from_u64(seed))
                );
                let r = match result {
                    Ok(r) => r,
                    Err(skip) => {
                        match skip {
                            Skip::NotFailed => assert_eq!(ep.outcome, Outcome::Goal),
                            Skip::ZigZag { mean_angle } => {
                                assert!(
                                    strategy.zigzag_filter
                                        && mean_angle > std::f64::consts::FRAC_PI_2
                                )
                            }
                            Skip::TooShort { steps } => {
                                assert!(ep.outcome == Outcome::Collision && steps <= CUT_STEPS)
                            }
                            Skip::SlInfeasible => assert_eq!(strategy.method, Method::Sl),
                            Skip::Collides | Skip::NoGoalFitted => {
                                assert_ne!(strategy.method, Method::Sl)
                            }
                            Skip::NoRelabeling => panic!("only `none` skips everything"),
                            Skip::PerTransition => panic!("only `her-future` skips episodes"),
                        }
                        *counts.entry(skip.name()).or_default() += 1;
                        continue;
                    }
                };
                *counts.entry("relabeled").or_default() += 1;
                assert_ne!(
                    ep.outcome,
                    Outcome::Goal,
                    "only failed episodes are relabeled"
                );
                assert_eq!(r.strategy, Some(*strategy));
                // 1, 2.
                r.validate().unwrap();
                replay_from_rules(&r);
                // 4.
                let keeps_goal = strategy.method == Method::Sl;
                if keeps_goal {
                    assert_eq!(
                        (r.goal, r.grid),
                        (ep.goal, ep.grid),
                        "sl keeps goal and workspace"
                    );
                }
                check_workspace(&r, keeps_goal);
                // JSONL round trip, bit for bit.
                let back: Episode =
                    serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
                assert_eq!(back, r);
                if strategy.zigzag_filter {
                    assert!(mean_turn_angle(&ep.actions) <= strategy.zigzag_threshold);
                }
                let n = ep.len();
                if matches!(strategy.method, Method::Rp | Method::Bend) {
                    rp_obstacles += r.grid.obstacle_cells() as u64;
                    let is_blocked = straight_line_blocked(&r.grid, r.start, r.goal);
                    blocked += is_blocked as usize;
                    if strategy.block {
                        // The same relabeling without the modifier, from the same seed: the
                        // blocking obstacle only adds cells, and only where it blocks the line.
                        let twin = Strategy {
                            block: false,
                            ..*strategy
                        };
                        let plain = relabel(&ep, &twin, &mut ChaCha8Rng::seed_from_u64(seed))
                            .expect("the twin relabels what the blocked strategy relabels");
                        assert_eq!((&plain.positions, plain.goal), (&r.positions, r.goal));
                        assert!(r.grid.contains(&plain.grid));
                        if r.grid != plain.grid {
                            assert!(is_blocked);
                            assert!(!straight_line_blocked(&plain.grid, r.start, r.goal));
                            added_block += 1;
                        }
                    }
                }
                match strategy.method {
                    Method::Ct => {
                        let dx = (r.start[0] - ep.start[0]).round();
                        let dy = (r.start[1] - ep.start[1]).round();
                        assert_eq!(
                            r.grid,
                            ep.grid.shifted(dx as i32, dy as i32),
                            "ct keeps the workspace, shifted"
                        );
                        match ep.outcome {
                            Outcome::Collision => {
                                assert_eq!((r.len(), dx, dy), (n - CUT_STEPS, 0.0, 0.0));
                                assert_eq!(&r.positions[..], &ep.positions[..n - CUT_STEPS + 1]);
                            }
                            Outcome::Wall => {
                                assert_eq!(r.len(), n);
                                assert!((1.0..=3.0).contains(&dx.abs().max(dy.abs())));
                            }
                            Outcome::Timeout => assert_eq!(&r.positions[..], &ep.positions[..]),
                            Outcome::Goal => unreachable!(),
                        }
                    }
                    Method::Rp => {
                        let expect = if ep.outcome == Outcome::Collision {
                            n - CUT_STEPS
                        } else {
                            n
                        };
                        assert_eq!(r.len(), expect);
                    }
                    Method::Bend => {
                        // The episode fits the step limit; where no section was bent, it is
                        // what `rp` makes of the episode (same steps, cut as rp cuts).
                        assert!(r.len() <= MAX_STEPS as usize);
                        if is_bent(&ep, &r) {
                            bent += 1;
                        } else {
                            let cut = if ep.outcome == Outcome::Collision {
                                n - CUT_STEPS
                            } else {
                                n
                            };
                            assert_eq!(&r.actions[..], &ep.actions[..cut]);
                        }
                    }
                    Method::Sl => {
                        assert_eq!((r.start, r.goal, r.grid), (ep.start, ep.goal, ep.grid));
                        assert!(env::sl_physical(&ep.grid, ep.start, ep.goal));
                    }
                    Method::None | Method::HerFuture => unreachable!(),
                }
            }
            let relabeled = counts.get("relabeled").copied().unwrap_or(0);
            // Not vacuous: every strategy relabels many episodes on every level.
            assert!(
                relabeled >= 300,
                "{level} {strategy}: only {relabeled} relabeled: {counts:?}"
            );
            if strategy.method == Method::Bend {
                let share = bent as f64 / relabeled as f64;
                eprintln!("{level} {strategy}: bent {share:.3}");
                assert!(share > 0.5, "{level} {strategy}: bent only {share}");
            }
            if matches!(strategy.method, Method::Rp | Method::Bend) {
                let share = blocked as f64 / relabeled as f64;
                let added = added_block as f64 / relabeled as f64;
                eprintln!(
                    "{level} {strategy}: straight line blocked in {share:.3}, by the added obstacle in {added:.3}"
                );
                // Not vacuous: the obstacle is added often, and more often after a bend, which
                // takes the path away from the straight line.
                match (strategy.method, strategy.block) {
                    (Method::Rp, true) => assert!(added > 0.08, "{level} {strategy}: {added}"),
                    (Method::Bend, true) => assert!(added > 0.15, "{level} {strategy}: {added}"),
                    _ => {}
                }
            }
            if matches!(strategy.method, Method::Rp | Method::Bend) {
                let mean = rp_obstacles as f64 / relabeled as f64;
                assert!(
                    mean > 50.0,
                    "{level} {strategy}: rp leaves {mean} obstacle cells on average"
                );
            }
            summary.insert(format!("{level} {strategy}"), counts);
        }
    }
    for (k, v) in &summary {
        eprintln!("{k}: {v:?}");
    }
}

#[test]
fn none_relabels_nothing() {
    let buf = WorkspaceBuffer::generate(Level::Train, 100, 3);
    let none: Strategy = "none".parse().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for _ in 0..EPISODES {
        let ep = episode(&buf, Pol::Random, &mut rng);
        assert_eq!(relabel(&ep, &none, &mut rng), Err(Skip::NoRelabeling));
    }
}

#[test]
fn relabeling_is_different_for_different_seeds() {
    // Determinism is not constancy: rp draws a new workspace per seed.
    let buf = WorkspaceBuffer::generate(Level::Medium, 100, 4);
    let rp: Strategy = "rp".parse().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut distinct = 0;
    let mut tried = 0;
    while tried < 200 {
        let ep = episode(&buf, Pol::NoisyStraight, &mut rng);
        let (Ok(a), Ok(b)) = (
            relabel(&ep, &rp, &mut ChaCha8Rng::seed_from_u64(1)),
            relabel(&ep, &rp, &mut ChaCha8Rng::seed_from_u64(2)),
        ) else {
            continue;
        };
        tried += 1;
        distinct += (a.grid != b.grid) as usize;
    }
    assert!(distinct > 190, "{distinct}");
}

#[test]
fn grids_stay_binary_after_shifts() {
    // Shifting never produces anything but 0/1 cells and keeps the obstacle count or loses some.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for seed in 0..500 {
        let g: Grid = Level::Train.generate(seed).grid;
        let (dx, dy) = (rng.random_range(-3..=3), rng.random_range(-3..=3));
        let s = g.shifted(dx, dy);
        assert!(s.obstacle_cells() <= g.obstacle_cells());
        assert!(Grid::from_bytes(&s.to_bytes()).is_ok());
    }
}
