//! Relabeling that teaches detours (ours; the report's outlook proposed both ideas):
//!
//! - [`bend`]: a middle section of a path becomes a circular arc of unit steps between the same
//!   two positions, so the relabeled path leaves the straight line;
//! - [`block_straight_line`]: obstacles across the straight line from the relabeled start to the
//!   relabeled goal, at least the collision distance from every path position, so a straight
//!   line cannot solve the relabeled episode under either straight-line test while the path
//!   still does;
//!
//! Both are pure given the caller's rng, like the rest of [`crate::relabel`], which calls them
//! (`bend`, `+block`); [`super::prefill`] makes whole episodes with them.

use std::f64::consts::PI;

use rand::Rng;

use super::strategy::GOAL_BLOCK_HALF;
use crate::episode::{Episode, sl_box, sl_physical};
use crate::grid::{COLLISION_DISTANCE, Grid, SIZE, nearest_cell};
use crate::world::{MAX_STEPS, trace};

/// Paths shorter than this (after the cut) are not bent.
pub const BEND_MIN_STEPS: usize = 4;
/// The bent section spans at least this many steps of the path.
pub const BEND_MIN_SECTION: usize = 3;
/// The straight distance the arc spans is at least this many cells.
pub const BEND_MIN_CHORD: f64 = 3.0;
/// Half the arc's total turn, in radians, is drawn uniformly from this range (46°–80°): the
/// arc leaves its chord at this angle and meets it again at the same angle on the other side.
pub const BEND_ANGLE: std::ops::RangeInclusive<f64> = 0.8..=1.4;
/// Sections tried before giving up.
pub const BEND_TRIES: usize = 8;
/// The blocking obstacle: cells within this many cells (Chebyshev) of the chosen cell, where
/// allowed (3×3 at most).
pub const BLOCK_HALF: i32 = 1;
/// Candidate cells tried for the blocking obstacle, best first.
pub const BLOCK_TRIES: usize = 4;

/// Sum of the unit steps of an arc of `n` steps whose headings run evenly from `+theta` to
/// `-theta` about its chord: its length along the chord.
fn chord_length(n: usize, theta: f64) -> f64 {
    if n == 1 {
        return theta.cos();
    }
    (0..n)
        .map(|k| (theta * (1.0 - 2.0 * k as f64 / (n - 1) as f64)).cos())
        .sum()
}

/// The unit steps of an arc spanning `chord` (a vector of length ≥ 1) that starts `theta`
/// (radians, on side `side` = ±1) off the chord's direction. The number of steps is the
/// smallest whose arc reaches at least the chord at `theta`; the angle is then widened (by
/// bisection) until the arc ends on the chord's far end, to within 1e-9.
fn arc(chord: [f64; 2], theta: f64, side: f64) -> Vec<[f64; 2]> {
    let d = chord[0].hypot(chord[1]);
    let phi = chord[1].atan2(chord[0]);
    let mut n = d.floor().max(1.0) as usize;
    while chord_length(n, theta) < d {
        n += 1;
    }
    // chord_length decreases in the angle on [0, π]; at `theta` it is ≥ d, at π it is < d.
    let (mut lo, mut hi) = (theta, PI);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if chord_length(n, mid) >= d {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let t = lo;
    (0..n)
        .map(|k| {
            let frac = if n == 1 {
                0.0
            } else {
                1.0 - 2.0 * k as f64 / (n - 1) as f64
            };
            let h = phi + side * t * frac;
            [h.cos(), h.sin()]
        })
        .collect()
}

/// A bent path: its unit steps and its positions (start first).
#[derive(Clone, Debug, PartialEq)]
pub struct Bent {
    pub actions: Vec<[f64; 2]>,
    pub positions: Vec<[f64; 2]>,
}

/// Replaces a middle section of the path (`positions`, start first, and the `actions` between
/// them) by a circular arc of unit steps between the same two positions, keeping the steps
/// before it and after it. Tries [`BEND_TRIES`] random sections (the first third of the path to
/// the last third), angles ([`BEND_ANGLE`]) and sides; the first whose path stays clear of
/// `base` (the walls, for the empty base of `bend`) wins. A bend that makes the path longer
/// than [`MAX_STEPS`] drops steps from its end. `None` for paths shorter than
/// [`BEND_MIN_STEPS`] or when no section fits.
pub fn bend<R: Rng + ?Sized>(
    base: &Grid,
    positions: &[[f64; 2]],
    actions: &[[f64; 2]],
    raw_steps: bool,
    rng: &mut R,
) -> Option<Bent> {
    let m = actions.len();
    if m < BEND_MIN_STEPS || positions.len() != m + 1 {
        return None;
    }
    for _ in 0..BEND_TRIES {
        let i = rng.random_range(0..=m / 3);
        // Non-empty: i ≤ m/3 and m ≥ 4 give i + 3 ≤ m.
        let j = rng.random_range((i + BEND_MIN_SECTION).max(2 * m / 3)..=m);
        let theta = rng.random_range(BEND_ANGLE);
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let (p, q) = (positions[i], positions[j]);
        let chord = [q[0] - p[0], q[1] - p[1]];
        if chord[0].hypot(chord[1]) < BEND_MIN_CHORD {
            continue;
        }
        let steps = arc(chord, theta, side);
        if i + steps.len() > MAX_STEPS as usize {
            continue;
        }
        let tail = (m - j).min(MAX_STEPS as usize - i - steps.len());
        let mut out = Vec::with_capacity(i + steps.len() + tail);
        out.extend_from_slice(&actions[..i]);
        out.extend_from_slice(&steps);
        out.extend_from_slice(&actions[j..j + tail]);
        if let Some(path) = trace(base, positions[0], &out, raw_steps) {
            return Some(Bent {
                actions: out,
                positions: path,
            });
        }
    }
    None
}

/// Whether `relabeled` (made from `original` by `bend` or `bend+block`) had a section of its
/// path bent: its steps are not the original's (a cut or a wall shift keeps them).
pub fn is_bent(original: &Episode, relabeled: &Episode) -> bool {
    let n = relabeled.len().min(original.len());
    relabeled.len() > original.len() || relabeled.actions[..n] != original.actions[..n]
}

/// Whether a straight line cannot take a robot from `start` to `goal` in `grid` under either
/// straight-line test: the report's box test ([`sl_box`]) and the physical one
/// ([`sl_physical`]).
pub fn straight_line_blocked(grid: &Grid, start: [f64; 2], goal: [f64; 2]) -> bool {
    !sl_box(grid, start, goal) && !sl_physical(grid, start, goal)
}

/// Whether the blocking obstacle may use cell (`x`, `y`): inside the grid, outside the goal's
/// 5×5 block, and at least the collision distance (1.5) from every path position, so the path
/// stays collision-free.
fn allowed(positions: &[[f64; 2]], goal: [f64; 2], x: i32, y: i32) -> bool {
    let (gx, gy) = nearest_cell(goal);
    let far = COLLISION_DISTANCE * COLLISION_DISTANCE + 1e-9;
    (0..SIZE as i32).contains(&x)
        && (0..SIZE as i32).contains(&y)
        && ((x - gx).abs() > GOAL_BLOCK_HALF || (y - gy).abs() > GOAL_BLOCK_HALF)
        && positions
            .iter()
            .all(|p| (p[0] - x as f64).powi(2) + (p[1] - y as f64).powi(2) >= far)
}

/// Cells whose centres lie within this distance of the straight line are candidates for the
/// blocking obstacle: the straight walker, whose positions lie one step apart on the line,
/// comes within 1.5 of them.
pub const BLOCK_LINE_DISTANCE: f64 = 1.0;

/// Puts an obstacle across the straight line from the path's start (`positions[0]`) to `goal`:
/// the allowed cell ([`allowed`]) within [`BLOCK_LINE_DISTANCE`] of that line and farthest
/// from the path, with its allowed neighbours within [`BLOCK_HALF`]. Returns whether the line
/// is then blocked under both tests ([`straight_line_blocked`]); if it was already, or no
/// allowed cell blocks it (the path runs too close to the line, as a straight path does),
/// `grid` is left as it was.
pub fn block_straight_line(grid: &mut Grid, positions: &[[f64; 2]], goal: [f64; 2]) -> bool {
    let start = positions[0];
    if straight_line_blocked(grid, start, goal) {
        return true;
    }
    let (dx, dy) = (goal[0] - start[0], goal[1] - start[1]);
    let len2 = dx * dx + dy * dy;
    let to_line = |x: f64, y: f64| {
        let t = (((x - start[0]) * dx + (y - start[1]) * dy) / len2).clamp(0.0, 1.0);
        (x - start[0] - t * dx).hypot(y - start[1] - t * dy)
    };
    // Candidate cells near the line, scored by their squared distance to the nearest position.
    let lo = |a: f64, b: f64| (a.min(b) - 2.0).floor() as i32;
    let hi = |a: f64, b: f64| (a.max(b) + 2.0).ceil() as i32;
    let mut cells: Vec<((i32, i32), f64)> = Vec::new();
    for y in lo(start[1], goal[1])..=hi(start[1], goal[1]) {
        for x in lo(start[0], goal[0])..=hi(start[0], goal[0]) {
            if to_line(x as f64, y as f64) <= BLOCK_LINE_DISTANCE && allowed(positions, goal, x, y)
            {
                let d2 = positions
                    .iter()
                    .map(|p| (p[0] - x as f64).powi(2) + (p[1] - y as f64).powi(2))
                    .fold(f64::INFINITY, f64::min);
                cells.push(((x, y), d2));
            }
        }
    }
    cells.sort_by(|a, b| b.1.total_cmp(&a.1));
    for &((x, y), _) in cells.iter().take(BLOCK_TRIES) {
        let mut g = *grid;
        for yy in y - BLOCK_HALF..=y + BLOCK_HALF {
            for xx in x - BLOCK_HALF..=x + BLOCK_HALF {
                if allowed(positions, goal, xx, yy) {
                    g.set(xx as usize, yy as usize, true);
                }
            }
        }
        if straight_line_blocked(&g, start, goal) {
            *grid = g;
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::TAU;

    #[test]
    fn arcs_are_unit_steps_that_end_on_the_chord() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..2000 {
            let d = rng.random_range(BEND_MIN_CHORD..30.0);
            let h: f64 = rng.random_range(0.0..TAU);
            let chord = [d * h.cos(), d * h.sin()];
            let theta = rng.random_range(BEND_ANGLE);
            let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let steps = arc(chord, theta, side);
            let mut p = [0.0, 0.0];
            let mut off: f64 = 0.0;
            for s in &steps {
                assert!((s[0].hypot(s[1]) - 1.0).abs() < 1e-12);
                p = [p[0] + s[0], p[1] + s[1]];
                // Distance from the chord's line: the arc really leaves it.
                off = off.max(((p[0] * chord[1] - p[1] * chord[0]) / d).abs());
            }
            assert!((p[0] - chord[0]).abs() < 1e-9 && (p[1] - chord[1]).abs() < 1e-9);
            assert!(steps.len() as f64 >= d);
            // The sagitta of an arc spanning d at half-angle ≥ 0.6 rad is ≥ d·tan(0.3)/2 − 1.
            assert!(off >= d * 0.15 - 1.0, "d {d}, theta {theta}: off {off}");
        }
    }

    #[test]
    fn bend_keeps_both_ends_of_the_path_and_fits_the_step_limit() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let actions = vec![[1.0, 0.0]; 20];
        let positions: Vec<[f64; 2]> = (0..=20).map(|k| [5.0 + k as f64, 16.0]).collect();
        let mut bent = 0;
        for _ in 0..500 {
            let Some(Bent {
                actions: a,
                positions: p,
            }) = bend(&Grid::empty(), &positions, &actions, false, &mut rng)
            else {
                continue;
            };
            bent += 1;
            assert_eq!(p.len(), a.len() + 1);
            assert_eq!(p[0], positions[0]);
            assert!(a.len() <= MAX_STEPS as usize);
            let off = p.iter().map(|q| (q[1] - 16.0).abs()).fold(0.0, f64::max);
            assert!(off > 1.0, "the path left the line by only {off}");
            let end = p[p.len() - 1];
            assert!((end[0] - 25.0).abs() < 1e-6 && (end[1] - 16.0).abs() < 1e-6);
        }
        assert!(bent > 490, "{bent}");
        // Too short to bend.
        assert!(
            bend(
                &Grid::empty(),
                &positions[..4],
                &actions[..3],
                false,
                &mut rng
            )
            .is_none()
        );
    }

    #[test]
    fn a_straight_path_leaves_no_room_for_a_blocking_obstacle() {
        let positions: Vec<[f64; 2]> = (0..=12).map(|k| [5.0 + k as f64, 16.0]).collect();
        let goal = [17.99, 16.0];
        let mut g = Grid::empty();
        assert!(!block_straight_line(&mut g, &positions, goal));
        assert_eq!(g, Grid::empty());
    }
}
