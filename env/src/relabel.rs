//! Hindsight relabeling of failed episodes: `none`, cutting trajectory (`ct`), random passage
//! (`rp`), straight line (`sl`), and the zig-zag filter modifier (`ct+zigzag-filter`,
//! `rp+zigzag-filter`): the report's. Ours, beyond it ([`detour`]): the blocking obstacle
//! (`rp+block`), the bent trajectory (`bend`, `bend+block`) and synthetic detour episodes for
//! pre-filling the replay ([`prefill::synthetic`]); and standard goal-only HER (`her-future`,
//! [`her_future`], per transition). [`strategy`]: what a [`Strategy`] is and its names.
//!
//! [`relabel`] is a pure function of the episode, the strategy and an rng. It never changes the
//! original, and it returns either the relabeled episode or why there is none ([`Skip`]). The
//! relabeled episode is built by replaying its actions in its new workspace through [`Env::step`],
//! so it is a valid episode of the world by construction: same positions, no collision, the goal
//! reached at the last step and not before, rewards −0.06 per step and +8 (terminal) at the end.
//!
//! `ct` and `rp`, step by step:
//! 1. Zig-zag filter (if on): skip when the mean angle between successive actions of the
//!    original episode exceeds the threshold (default π/2).
//! 2. Cut and shift by outcome. Collision with an obstacle: drop the last radius + 2 = 3 steps.
//!    Wall: shift workspace (for `ct`), start and trajectory 1–3 cells (uniform, per axis) away
//!    from each wall closer than 1.5 to the last position; cells shifted in are free. Time-out:
//!    keep the trajectory.
//! 3. New goal: the last position + 0.99·R along the last motion; if that one does not fit, up
//!    to [`GOAL_RETRIES`] (100; configurable) random retries, uniform over the half annulus
//!    0.5–0.99·R from the last position ahead of the last motion (within ±90° of it).
//!    It fits when no earlier position (start included) is within R of it, it lies inside the
//!    grid, and the 5×5 block around its nearest cell is free (see [`goal_is_clear`]).
//! 4. `rp` only, new workspace: 5 rectangles with sides ~ N(8, 2) (whole cells, at least 1) centred
//!    uniformly in the path's bounding box grown by 4 cells; then the 7×7 block around every
//!    path position's nearest cell is cleared (and the goal's 5×5), which leaves a corridor along
//!    the path, narrow where the path is straight and wider at its bends. The block's half-width
//!    is [`Strategy::rp_clear_half`] (default [`RP_CLEAR_HALF`] = 3, the report's 7×7;
//!    [`Strategy::with_rp_clear_half`] sets another, for ablations).
//!
//! `bend` runs as `rp`, with one more step between 2 and 3: a middle section of the path is
//! replaced by a circular arc of unit steps between the same two positions ([`detour::bend`]);
//! a path too short for one (under 4 steps after the cut), or whose arcs all leave the grid,
//! stays as flown, so `bend` relabels what `rp` relabels ([`detour::is_bent`] tells which).
//! `+block` adds one more after 4: an obstacle across the straight line from start to goal, at
//! least 1.5 (the collision distance) from every path position
//! ([`detour::block_straight_line`]); when the path runs close to that line, as a straight path
//! does, there is no room for one, and the episode stays as `rp` made it.

use rand::Rng;

use crate::episode::{Episode, Recorder, run_episode, straight_action};
use crate::grid::{Grid, Rect, SIZE, nearest_cell};
use crate::level::rect_side;
use crate::world::{Env, Outcome, RADIUS, reached, trace, unit_action};

pub mod detour;
mod her;
pub mod prefill;
pub mod strategy;
pub use her::her_future;
pub use strategy::{
    DEFAULT_ZIGZAG_THRESHOLD, GOAL_BLOCK_HALF, GOAL_RETRIES, HER_K, Method, RP_CLEAR_HALF,
    RP_CLEAR_HALF_MIN, Strategy, UnknownStrategy,
};

/// Steps cut after an obstacle collision: radius + 2.
pub const CUT_STEPS: usize = 3;
/// The first goal candidate's distance from the last position, in radii.
pub const GOAL_DISTANCE: f64 = 0.99;
/// A wall shift moves this many cells (uniform, inclusive).
pub const WALL_SHIFT: std::ops::RangeInclusive<i32> = 1..=3;
/// Random passage: rectangles dropped, their side mean and sd, and the bounding-box margin (the
/// half-width of the block cleared around each path position is [`RP_CLEAR_HALF`], 7×7).
pub const RP_RECTS: usize = 5;
pub const RP_SIDE_MEAN: f64 = 8.0;
pub const RP_SIDE_SD: f64 = 2.0;
pub const RP_MARGIN: f64 = 4.0;

/// Why an episode was not relabeled.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Skip {
    #[error("strategy none relabels nothing")]
    NoRelabeling,
    #[error("the episode reached its goal; only failed episodes are relabeled")]
    NotFailed,
    #[error(
        "zig-zag: mean angle between successive actions {mean_angle:.3} rad exceeds the threshold"
    )]
    ZigZag { mean_angle: f64 },
    #[error("only {steps} steps: nothing is left after cutting {CUT_STEPS}")]
    TooShort { steps: usize },
    #[error("the cut or shifted trajectory collides in the new workspace")]
    Collides,
    #[error("no new goal fitted within the retries")]
    NoGoalFitted,
    #[error("the straight line from start to goal is not feasible")]
    SlInfeasible,
    #[error("her-future relabels each transition's goal (relabel::her_future), not episodes")]
    PerTransition,
}

impl Skip {
    /// A short snake_case name, for counters and logs.
    pub fn name(&self) -> &'static str {
        match self {
            Skip::NoRelabeling => "no_relabeling",
            Skip::NotFailed => "not_failed",
            Skip::ZigZag { .. } => "zigzag",
            Skip::TooShort { .. } => "too_short",
            Skip::Collides => "collides",
            Skip::NoGoalFitted => "no_goal_fitted",
            Skip::SlInfeasible => "sl_infeasible",
            Skip::PerTransition => "per_transition",
        }
    }
}

/// Mean angle (radians, in [0, π]) between successive actions; 0 with fewer than two.
pub fn mean_turn_angle(actions: &[[f64; 2]]) -> f64 {
    if actions.len() < 2 {
        return 0.0;
    }
    let sum: f64 = actions
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let na = a[0].hypot(a[1]);
            let nb = b[0].hypot(b[1]);
            ((a[0] * b[0] + a[1] * b[1]) / (na * nb))
                .clamp(-1.0, 1.0)
                .acos()
        })
        .sum();
    sum / (actions.len() - 1) as f64
}

/// Relabels a failed episode with `strategy`. Pure: `ep` is not changed, and the result depends
/// only on `ep`, `strategy` and the rng's state.
pub fn relabel<R: Rng + ?Sized>(
    ep: &Episode,
    strategy: &Strategy,
    rng: &mut R,
) -> Result<Episode, Skip> {
    match strategy.method {
        Method::None => return Err(Skip::NoRelabeling),
        Method::HerFuture => return Err(Skip::PerTransition),
        _ => {}
    }
    if ep.outcome == Outcome::Goal {
        return Err(Skip::NotFailed);
    }
    if strategy.method == Method::Sl {
        let sl = Env::new(ep.grid, ep.level, ep.seed, ep.start, ep.goal)
            .and_then(|mut env| run_episode(&mut env, straight_action));
        return match sl {
            Ok(sl) if sl.outcome == Outcome::Goal => Ok(Episode {
                strategy: Some(*strategy),
                relabeled_from: None,
                ..sl
            }),
            _ => Err(Skip::SlInfeasible),
        };
    }
    if strategy.zigzag_filter {
        let mean_angle = mean_turn_angle(&ep.actions);
        if mean_angle > strategy.zigzag_threshold {
            return Err(Skip::ZigZag { mean_angle });
        }
    }
    let n = ep.actions.len();
    // 2. Cut and shift.
    let (actions, shift) = match ep.outcome {
        Outcome::Collision => {
            if n <= CUT_STEPS {
                return Err(Skip::TooShort { steps: n });
            }
            (&ep.actions[..n - CUT_STEPS], (0, 0))
        }
        Outcome::Wall => {
            let last = ep.positions[n];
            (&ep.actions[..], wall_shift(last, rng))
        }
        Outcome::Timeout | Outcome::Goal => (&ep.actions[..], (0, 0)),
    };
    let start = [ep.start[0] + shift.0 as f64, ep.start[1] + shift.1 as f64];
    let base = match strategy.method {
        Method::Ct => ep.grid.shifted(shift.0, shift.1),
        _ => Grid::empty(),
    };
    let mut positions = trace(&base, start, actions, ep.raw_steps).ok_or(Skip::Collides)?;
    // 2b. `bend`: a middle section becomes an arc, where one fits (else the path as flown).
    let bent;
    let actions = match strategy.method {
        Method::Bend => match detour::bend(&base, &positions, actions, ep.raw_steps, rng) {
            Some(b) => {
                bent = b.actions;
                positions = b.positions;
                &bent[..]
            }
            None => actions,
        },
        _ => actions,
    };
    // 3. New goal.
    let goal = fit_goal(
        &base,
        &positions,
        actions[actions.len() - 1],
        strategy.goal_retries,
        rng,
    )
    .ok_or(Skip::NoGoalFitted)?;
    // 4. New workspace.
    let grid = match strategy.method {
        Method::Rp | Method::Bend => {
            let mut grid = random_passage(
                &positions,
                goal,
                strategy.rp_clear_half.max(RP_CLEAR_HALF_MIN),
                rng,
            );
            if strategy.block {
                detour::block_straight_line(&mut grid, &positions, goal);
            }
            grid
        }
        _ => base,
    };
    build(ep, grid, start, goal, actions, strategy)
}

/// Cells to shift by, away from every wall closer than 1.5 to `last`.
fn wall_shift<R: Rng + ?Sized>(last: [f64; 2], rng: &mut R) -> (i32, i32) {
    let hi = SIZE as f64 - 1.5;
    let mut axis = |v: f64| {
        if v < 0.5 {
            rng.random_range(WALL_SHIFT)
        } else if v > hi {
            -rng.random_range(WALL_SHIFT)
        } else {
            0
        }
    };
    let dx = axis(last[0]);
    let dy = axis(last[1]);
    (dx, dy)
}

/// A goal reached from the last position and from no earlier one, with a free 5×5 block.
fn fit_goal<R: Rng + ?Sized>(
    grid: &Grid,
    positions: &[[f64; 2]],
    last_action: [f64; 2],
    retries: usize,
    rng: &mut R,
) -> Option<[f64; 2]> {
    let (&last, earlier) = positions.split_last()?;
    let u = unit_action(last_action).ok()?;
    let d2 =
        |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]);
    // A goal within R of the last position can only be within R of earlier positions that are
    // within 2R of the last one; those are the only ones to check.
    let near: Vec<[f64; 2]> = earlier
        .iter()
        .copied()
        .filter(|&p| d2(p, last) <= 4.0 * RADIUS * RADIUS)
        .collect();
    // An earlier position within 0.0099 of the last is within 1 of every candidate (≤ 0.99 R
    // away): nothing can fit.
    if near.iter().any(|&p| d2(p, last) <= 0.0099 * 0.0099) {
        return None;
    }
    // Every candidate is within 0.99 R of `last`, so its nearest cell is within one cell of
    // `last`'s nearest cell c (c ≥ 1 on both axes: `last` is collision-free). Whether each of
    // those 3×3 cells has a clear 5×5 block is worked out once.
    let (cx, cy) = nearest_cell(last);
    let mut clear = [[false; 3]; 3];
    for (j, row) in clear.iter_mut().enumerate() {
        for (i, c) in row.iter_mut().enumerate() {
            let (x, y) = (cx + i as i32 - 1, cy + j as i32 - 1);
            *c = goal_is_clear(grid, [x as f64, y as f64]);
        }
    }
    if clear.iter().flatten().all(|c| !c) {
        return None;
    }
    let max = (SIZE - 1) as f64;
    let cell_is_clear = |g: [f64; 2]| {
        let step = |o: f64| {
            if o < -0.5 {
                0
            } else if o >= 0.5 {
                2
            } else {
                1
            }
        };
        (0.0..=max).contains(&g[0])
            && (0.0..=max).contains(&g[1])
            && clear[step(g[1] - cy as f64)][step(g[0] - cx as f64)]
    };
    let fits = |g: [f64; 2]| {
        let ok = reached(last, g) && cell_is_clear(g) && !near.iter().any(|&p| reached(p, g));
        debug_assert_eq!(
            ok,
            reached(last, g) && goal_is_clear(grid, g) && !near.iter().any(|&p| reached(p, g))
        );
        ok
    };
    let first = [
        last[0] + GOAL_DISTANCE * RADIUS * u[0],
        last[1] + GOAL_DISTANCE * RADIUS * u[1],
    ];
    if fits(first) {
        return Some(first);
    }
    // Retries: uniform over the half annulus 0.5 R..0.99 R ahead of the last motion (within ±90°
    // of it), by rejection from its bounding box; a = along the motion, b = across it.
    let hi = GOAL_DISTANCE * RADIUS;
    let (lo2, hi2) = ((0.5 * RADIUS).powi(2), hi * hi);
    const TO_UNIT: f64 = 1.0 / 4_294_967_296.0;
    for _ in 0..retries {
        let (a, b) = loop {
            let bits = rng.next_u64();
            let a = (bits >> 32) as f64 * TO_UNIT * hi;
            let b = ((bits as u32) as f64 * TO_UNIT * 2.0 - 1.0) * hi;
            let r2 = a * a + b * b;
            if r2 >= lo2 && r2 < hi2 {
                break (a, b);
            }
        };
        let g = [last[0] + a * u[0] - b * u[1], last[1] + a * u[1] + b * u[0]];
        if fits(g) {
            return Some(g);
        }
    }
    None
}

/// A goal is clear when it lies inside the grid (0 ≤ x, y ≤ 31) and the cells of the 5×5 block
/// around its nearest cell that lie inside the grid are free. (Requiring the whole block inside
/// the grid would rule out most goals after a wall hit, whose path ends within 1.5–4.5 cells of
/// the wall.)
pub fn goal_is_clear(grid: &Grid, g: [f64; 2]) -> bool {
    let max = (SIZE - 1) as f64;
    let (cx, cy) = nearest_cell(g);
    let side = 2 * GOAL_BLOCK_HALF + 1;
    (0.0..=max).contains(&g[0])
        && (0.0..=max).contains(&g[1])
        && !grid.rect_has_obstacle(Rect::new(
            cx - GOAL_BLOCK_HALF,
            cy - GOAL_BLOCK_HALF,
            side,
            side,
        ))
}

/// The random-passage workspace around `positions`, with the `2·clear_half + 1` square around
/// every position's nearest cell cleared.
fn random_passage<R: Rng + ?Sized>(
    positions: &[[f64; 2]],
    goal: [f64; 2],
    clear_half: i32,
    rng: &mut R,
) -> Grid {
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for p in positions {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let mut grid = Grid::empty();
    for _ in 0..RP_RECTS {
        let w = rect_side(rng, RP_SIDE_MEAN, RP_SIDE_SD);
        let h = rect_side(rng, RP_SIDE_MEAN, RP_SIDE_SD);
        let cx = rng.random_range(x0 - RP_MARGIN..=x1 + RP_MARGIN);
        let cy = rng.random_range(y0 - RP_MARGIN..=y1 + RP_MARGIN);
        let x = (cx - (w - 1) as f64 / 2.0).round() as i32;
        let y = (cy - (h - 1) as f64 / 2.0).round() as i32;
        grid.fill_rect(Rect { x, y, w, h });
    }
    let side = 2 * clear_half + 1;
    for &p in positions {
        let (cx, cy) = nearest_cell(p);
        grid.clear_rect(Rect::new(cx - clear_half, cy - clear_half, side, side));
    }
    let (gx, gy) = nearest_cell(goal);
    let gs = 2 * GOAL_BLOCK_HALF + 1;
    grid.clear_rect(Rect::new(
        gx - GOAL_BLOCK_HALF,
        gy - GOAL_BLOCK_HALF,
        gs,
        gs,
    ));
    grid
}

/// Replays `actions` in the new workspace through the world itself and records the episode.
fn build(
    ep: &Episode,
    grid: Grid,
    start: [f64; 2],
    goal: [f64; 2],
    actions: &[[f64; 2]],
    strategy: &Strategy,
) -> Result<Episode, Skip> {
    let mut env = Env::new(grid, ep.level, ep.seed, start, goal)
        .map_err(|_| Skip::Collides)?
        .with_raw_steps(ep.raw_steps);
    let mut rec = Recorder::new(&env);
    let n = actions.len();
    for (i, a) in actions.iter().enumerate() {
        let s = env.step(*a).map_err(|_| Skip::Collides)?;
        rec.record(&s);
        match s.outcome {
            None if i + 1 < n => {}
            Some(Outcome::Goal) if i + 1 == n => {}
            Some(Outcome::Goal) | None => return Err(Skip::NoGoalFitted),
            Some(_) => return Err(Skip::Collides),
        }
    }
    let out = rec.finish().ok_or(Skip::NoGoalFitted)?;
    Ok(Episode {
        strategy: Some(*strategy),
        relabeled_from: None,
        ..out
    })
}

/// Mean and minimum clearance (distance to the nearest blocked cell centre, walls included) over
/// an episode's positions.
pub fn path_clearance(ep: &Episode) -> (f64, f64) {
    let c: Vec<f64> = ep.positions.iter().map(|&p| ep.grid.clearance(p)).collect();
    let min = c.iter().copied().fold(f64::INFINITY, f64::min);
    (c.iter().sum::<f64>() / c.len() as f64, min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::level::Level;
    use crate::world::{REWARD_GOAL, REWARD_STEP};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::FRAC_PI_2;

    fn run(grid: Grid, start: [f64; 2], goal: [f64; 2], actions: &[[f64; 2]]) -> Episode {
        let mut env = Env::new(grid, Level::Train, 0, start, goal).unwrap();
        let mut rec = Recorder::new(&env);
        for a in actions {
            let s = env.step(*a).unwrap();
            rec.record(&s);
            if s.outcome.is_some() {
                break;
            }
        }
        rec.finish().expect("episode ended")
    }

    fn ct() -> Strategy {
        "ct".parse().unwrap()
    }

    #[test]
    fn names_parse_and_round_trip() {
        for name in Strategy::NAMES {
            let s: Strategy = name.parse().unwrap();
            assert_eq!(s.to_string(), name);
            assert_eq!(serde_json::to_string(&s).unwrap(), format!("\"{name}\""));
        }
        let err = "sl+zigzag-filter"
            .parse::<Strategy>()
            .unwrap_err()
            .to_string();
        assert!(err.contains("valid strategies"), "{err}");
        assert!("CT".parse::<Strategy>().is_err());
    }

    #[test]
    fn collision_cuts_the_last_three_steps() {
        let mut g = Grid::empty();
        g.fill_rect(Rect::new(20, 0, 3, 32));
        let ep = run(g, [8.0, 16.0], [28.0, 16.0], &[[1.0, 0.0]; 50]);
        assert_eq!(ep.outcome, Outcome::Collision);
        let n = ep.len(); // x = 8 + n, first x > 18.5 is 19: n = 11
        assert_eq!(n, 11);
        let r = relabel(&ep, &ct(), &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        assert_eq!(r.len(), n - 3);
        assert_eq!(&r.positions[..], &ep.positions[..n - 2]);
        assert_eq!(r.grid, ep.grid);
        assert_eq!(r.goal, [16.0 + 0.99, 16.0]);
        assert_eq!(r.rewards[..r.len() - 1], vec![REWARD_STEP; r.len() - 1][..]);
        assert_eq!(*r.rewards.last().unwrap(), REWARD_GOAL);
        assert_eq!((r.outcome, r.strategy), (Outcome::Goal, Some(ct())));
        r.validate().unwrap();
        // Too short to cut: a collision on the third step or earlier.
        let ep = run(g, [16.0, 16.0], [5.0, 5.0], &[[1.0, 0.0]; 50]);
        assert_eq!(ep.len(), 3);
        assert_eq!(
            relabel(&ep, &ct(), &mut ChaCha8Rng::seed_from_u64(0)),
            Err(Skip::TooShort { steps: 3 })
        );
    }

    #[test]
    fn wall_hits_shift_everything_away_from_the_wall() {
        let mut g = Grid::empty();
        g.fill_rect(Rect::new(10, 2, 2, 2));
        let ep = run(g, [20.0, 16.0], [5.0, 5.0], &[[1.0, 0.0]; 50]);
        assert_eq!((ep.outcome, ep.len()), (Outcome::Wall, 11));
        let mut shifts = std::collections::HashSet::new();
        for seed in 0..50 {
            let r = relabel(&ep, &ct(), &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            let dx = r.start[0] - ep.start[0];
            assert!([-1.0, -2.0, -3.0].contains(&dx), "{dx}");
            assert_eq!(r.start[1], ep.start[1]);
            assert_eq!(r.grid, g.shifted(dx as i32, 0));
            assert_eq!(r.len(), ep.len(), "a wall hit keeps every step");
            for (a, b) in r.positions.iter().zip(&ep.positions) {
                assert!((a[0] - (b[0] + dx)).abs() < 1e-9 && a[1] == b[1]);
            }
            r.validate().unwrap();
            shifts.insert(dx as i32);
        }
        assert_eq!(shifts.len(), 3);
    }

    #[test]
    fn time_outs_keep_the_trajectory_and_get_a_goal_at_its_end() {
        // A staircase from (3, 3): ends at (28, 28).
        let acts: Vec<[f64; 2]> = (0..50)
            .map(|i| if i % 10 < 5 { [1.0, 0.0] } else { [0.0, 1.0] })
            .collect();
        let ep = run(Grid::empty(), [3.0, 3.0], [3.0, 28.0], &acts);
        assert_eq!(ep.outcome, Outcome::Timeout);
        let r = relabel(&ep, &ct(), &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert_eq!(r.positions, ep.positions);
        assert_eq!(r.len(), 50);
        assert!(reached(*r.positions.last().unwrap(), r.goal));
        r.validate().unwrap();
    }

    #[test]
    fn the_goal_avoids_earlier_positions() {
        // The first candidate (9.01, 11) is within 0.5 of the earlier (9, 11.5): it must move.
        let positions = [[9.0, 11.5], [11.0, 11.0], [10.0, 11.0]];
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..100 {
            let g = fit_goal(
                &Grid::empty(),
                &positions,
                [-1.0, 0.0],
                GOAL_RETRIES,
                &mut rng,
            )
            .unwrap();
            assert_ne!(g, [10.0 - GOAL_DISTANCE, 11.0]);
            assert!(
                reached(positions[2], g) && !reached(positions[0], g) && !reached(positions[1], g)
            );
        }
        // A path that ends where it has been before leaves no goal to fit.
        let mut acts = vec![];
        for _ in 0..4 {
            acts.extend([[1.0, 0.0]; 5]);
            acts.extend([[0.0, 1.0]; 2]);
            acts.extend([[-1.0, 0.0]; 5]);
            acts.extend([[0.0, -1.0]; 2]);
        }
        acts.truncate(50); // ends at (14, 12), visited in the first loop
        let ep = run(Grid::empty(), [10.0, 10.0], [25.0, 25.0], &acts);
        assert_eq!(ep.outcome, Outcome::Timeout);
        assert_eq!(relabel(&ep, &ct(), &mut rng), Err(Skip::NoGoalFitted));
        // Next to an obstacle the 5×5 block is not free either.
        let mut g = Grid::empty();
        g.set(11, 10, true);
        assert_eq!(
            fit_goal(
                &g,
                &[[8.0, 10.0], [9.0, 10.0]],
                [1.0, 0.0],
                GOAL_RETRIES,
                &mut rng
            ),
            None
        );
    }

    #[test]
    fn zig_zag_filter_and_threshold() {
        let zig: Vec<[f64; 2]> = (0..50)
            .map(|i| {
                if i % 2 == 0 {
                    [1.0, 0.05]
                } else {
                    [-1.0, 0.05]
                }
            })
            .collect();
        assert!(mean_turn_angle(&zig) > 3.0);
        assert_eq!(mean_turn_angle(&[[1.0, 0.0]; 10]), 0.0);
        assert!((mean_turn_angle(&[[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]) - FRAC_PI_2).abs() < 1e-12);
        let ep = run(Grid::empty(), [10.0, 10.0], [25.0, 25.0], &zig);
        assert_eq!(ep.outcome, Outcome::Timeout);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let zz: Strategy = "ct+zigzag-filter".parse().unwrap();
        assert!(matches!(
            relabel(&ep, &zz, &mut rng),
            Err(Skip::ZigZag { .. })
        ));
        assert!(matches!(
            relabel(&ep, &"rp+zigzag-filter".parse().unwrap(), &mut rng),
            Err(Skip::ZigZag { .. })
        ));
        // Above π nothing is a zig-zag.
        assert!(!matches!(
            relabel(&ep, &zz.with_zigzag_threshold(3.2), &mut rng),
            Err(Skip::ZigZag { .. })
        ));
        // Without the filter the zig-zag path is relabeled (or fails for another reason).
        assert!(!matches!(
            relabel(&ep, &ct(), &mut rng),
            Err(Skip::ZigZag { .. })
        ));
        let smooth = run(Grid::empty(), [5.0, 5.0], [3.0, 28.0], &[[1.0, 0.1]; 50]);
        assert!(!matches!(
            relabel(&smooth, &zz, &mut rng),
            Err(Skip::ZigZag { .. })
        ));
    }

    #[test]
    fn sl_stores_the_straight_line_only_when_feasible() {
        let ep = run(Grid::empty(), [5.0, 5.0], [25.0, 25.0], &[[-1.0, 1.0]; 50]);
        assert_eq!(ep.outcome, Outcome::Wall);
        let sl: Strategy = "sl".parse().unwrap();
        let r = relabel(&ep, &sl, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        assert_eq!(
            (r.start, r.goal, r.grid, r.outcome),
            (ep.start, ep.goal, ep.grid, Outcome::Goal)
        );
        r.validate().unwrap();
        let mut wall = Grid::empty();
        wall.fill_rect(Rect::new(15, 0, 1, 32));
        let ep = run(wall, [5.0, 5.0], [25.0, 25.0], &[[0.0, 1.0]; 50]);
        assert_eq!(
            relabel(&ep, &sl, &mut ChaCha8Rng::seed_from_u64(0)),
            Err(Skip::SlInfeasible)
        );
    }

    #[test]
    fn successes_and_none_are_not_relabeled() {
        let ep = run(Grid::empty(), [5.0, 5.0], [9.0, 5.0], &[[1.0, 0.0]; 50]);
        assert_eq!(ep.outcome, Outcome::Goal);
        for name in ["ct", "rp", "sl"] {
            assert_eq!(
                relabel(
                    &ep,
                    &name.parse().unwrap(),
                    &mut ChaCha8Rng::seed_from_u64(0)
                ),
                Err(Skip::NotFailed)
            );
        }
        let failed = run(Grid::empty(), [5.0, 5.0], [25.0, 25.0], &[[-1.0, 0.0]; 50]);
        assert_eq!(
            relabel(
                &failed,
                &"none".parse().unwrap(),
                &mut ChaCha8Rng::seed_from_u64(0)
            ),
            Err(Skip::NoRelabeling)
        );
    }

    #[test]
    fn random_passage_puts_obstacles_beside_a_straight_path() {
        let ep = run(Grid::empty(), [4.0, 16.0], [28.0, 28.0], &[[1.0, 0.0]; 50]);
        assert_eq!(ep.outcome, Outcome::Wall);
        let rp: Strategy = "rp".parse().unwrap();
        let mut with_obstacles = 0;
        for seed in 0..200 {
            let r = relabel(&ep, &rp, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            r.validate().unwrap();
            let (mean, min) = path_clearance(&r);
            assert!(min >= 1.5);
            if r.grid.obstacle_cells() > 0 && mean < 6.0 {
                with_obstacles += 1;
            }
            // The 7×7 block around every path position is clear.
            for &p in &r.positions {
                let (cx, cy) = nearest_cell(p);
                assert!(!r.grid.rect_has_obstacle(Rect {
                    x: cx - 3,
                    y: cy - 3,
                    w: 7,
                    h: 7
                }));
            }
        }
        assert!(with_obstacles > 150, "{with_obstacles}");
    }

    #[test]
    fn a_narrower_passage_clears_5x5_and_leaves_obstacles_closer() {
        let ep = run(Grid::empty(), [4.0, 16.0], [28.0, 28.0], &[[1.0, 0.0]; 50]);
        let rp: Strategy = "rp".parse().unwrap();
        assert_eq!(rp.rp_clear_half, RP_CLEAR_HALF);
        let narrow = rp.with_rp_clear_half(2);
        let block = |p: [f64; 2], half: i32| {
            let (cx, cy) = nearest_cell(p);
            Rect::new(cx - half, cy - half, 2 * half + 1, 2 * half + 1)
        };
        let (mut closer, mut narrower_mean) = (0, 0.0);
        for seed in 0..200 {
            let wide = relabel(&ep, &rp, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            // The default is the explicit 7×7.
            let same = relabel(
                &ep,
                &rp.with_rp_clear_half(3),
                &mut ChaCha8Rng::seed_from_u64(seed),
            )
            .unwrap();
            assert_eq!(wide, same);
            let r = relabel(&ep, &narrow, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            r.validate().unwrap();
            // Same path and goal, same rectangles; only the cleared block differs.
            assert_eq!(
                (r.positions.clone(), r.goal),
                (wide.positions.clone(), wide.goal)
            );
            assert!(r.grid.obstacle_cells() >= wide.grid.obstacle_cells());
            for &p in &r.positions {
                assert!(!r.grid.rect_has_obstacle(block(p, 2)));
            }
            if r.positions
                .iter()
                .any(|&p| r.grid.rect_has_obstacle(block(p, 3)))
            {
                closer += 1;
            }
            narrower_mean += path_clearance(&r).0 - path_clearance(&wide).0;
        }
        assert!(closer > 100, "{closer}");
        assert!(narrower_mean < 0.0);
        // Below 5×5 the knob is clamped: the path must stay collision-free.
        let tight = relabel(
            &ep,
            &rp.with_rp_clear_half(0),
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        let five = relabel(&ep, &narrow, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        assert_eq!(tight.grid, five.grid);
    }
}
