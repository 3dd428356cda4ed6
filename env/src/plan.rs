//! An expert for the world's rules: the fewest unit steps from a position to the goal that the
//! world accepts, found by A* over real positions.
//!
//! Each node is a position the robot can really stand on; its children are one unit step in each
//! of [`HEADINGS`] directions, plus the step straight at the goal. A child that reaches the goal
//! ends the search; one in contact with an obstacle or a wall is dropped, exactly as
//! [`Env::step`](crate::Env::step) would end the episode there. Positions that fall in the same
//! [`BIN`]-sized square are merged (the first one found is kept), which keeps the search small
//! and makes it incomplete: it can miss a path that threads between two merged positions. A path
//! it returns is always exact: replaying its actions in the world from `from` reaches the goal
//! with no contact (a test checks it).
//!
//! The heuristic, ⌈(‖g − p‖ − 1)⁺⌉ steps, never overestimates (a step moves 1 and the goal counts
//! as reached within 1), so the path has the fewest steps among those the merged search can see.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::grid::Grid;
use crate::world::{MAX_STEPS, reached};

/// Step directions tried from every position (evenly spaced), besides the one at the goal.
pub const HEADINGS: usize = 48;
/// Side of the squares in which positions are merged, in cells.
pub const BIN: f64 = 0.25;

const SPAN: f64 = 34.0;
const SIDE: usize = (SPAN / BIN) as usize;

/// The unit actions of a shortest path from `from` to `goal` in `grid` within `max_steps` steps
/// (at most [`MAX_STEPS`]), or `None` when the search finds none. `from` itself is not checked
/// for contact (the caller stands there); an empty path means `from` already reaches the goal.
pub fn plan(grid: &Grid, from: [f64; 2], goal: [f64; 2], max_steps: u32) -> Option<Vec<[f64; 2]>> {
    if reached(from, goal) {
        return Some(Vec::new());
    }
    let max_steps = max_steps.min(MAX_STEPS);
    let dirs: Vec<[f64; 2]> = (0..HEADINGS)
        .map(|k| {
            let th = k as f64 * std::f64::consts::TAU / HEADINGS as f64;
            [th.cos(), th.sin()]
        })
        .collect();
    let h = |p: [f64; 2]| -> u32 {
        let d = ((goal[0] - p[0]).powi(2) + (goal[1] - p[1]).powi(2)).sqrt();
        (d - 1.0).max(0.0).ceil() as u32
    };
    // Nodes: position, parent index, the action that led here, steps taken.
    let mut nodes: Vec<([f64; 2], usize, [f64; 2], u32)> = vec![(from, usize::MAX, [0.0; 2], 0)];
    let mut seen = vec![false; SIDE * SIDE];
    if let Some(b) = bin(from) {
        seen[b] = true;
    }
    let mut open = BinaryHeap::new();
    open.push(Reverse((h(from), 0u32, 0usize)));
    while let Some(Reverse((_, _, i))) = open.pop() {
        let (p, _, _, t) = nodes[i];
        if t >= max_steps {
            continue;
        }
        let dg = [goal[0] - p[0], goal[1] - p[1]];
        let ng = (dg[0] * dg[0] + dg[1] * dg[1]).sqrt();
        let at_goal = [dg[0] / ng, dg[1] / ng];
        for a in std::iter::once(at_goal).chain(dirs.iter().copied()) {
            let q = [p[0] + a[0], p[1] + a[1]];
            if reached(q, goal) {
                let mut actions = vec![a];
                let mut j = i;
                while j != 0 {
                    actions.push(nodes[j].2);
                    j = nodes[j].1;
                }
                actions.reverse();
                return Some(actions);
            }
            if grid.contact(q).is_some() {
                continue;
            }
            let Some(b) = bin(q) else { continue };
            if seen[b] {
                continue;
            }
            seen[b] = true;
            nodes.push((q, i, a, t + 1));
            // Ties go to the deeper node (larger t first via Reverse of the negated depth).
            open.push(Reverse((t + 1 + h(q), u32::MAX - (t + 1), nodes.len() - 1)));
        }
    }
    None
}

fn bin(p: [f64; 2]) -> Option<usize> {
    let x = ((p[0] + 1.0) / BIN).floor();
    let y = ((p[1] + 1.0) / BIN).floor();
    if x < 0.0 || y < 0.0 || x >= SIDE as f64 || y >= SIDE as f64 {
        return None;
    }
    Some(y as usize * SIDE + x as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Rect;
    use crate::world::{Env, Outcome};
    use crate::{Level, sl_physical};

    /// Replays `actions` in the world from `start` and returns how the episode ended.
    fn replay(grid: Grid, start: [f64; 2], goal: [f64; 2], actions: &[[f64; 2]]) -> Outcome {
        let mut env = Env::new(grid, Level::Medium, 0, start, goal).expect("valid start");
        for a in actions {
            let s = env.step(*a).expect("a step");
            if let Some(o) = s.outcome {
                return o;
            }
        }
        Outcome::Timeout
    }

    #[test]
    fn an_open_line_is_planned_straight() {
        let g = Grid::empty();
        let (s, t) = ([5.0, 5.0], [20.0, 5.0]);
        let p = plan(&g, s, t, MAX_STEPS).expect("a path");
        assert_eq!(p.len(), 14, "15 cells apart, reached within 1");
        assert!(
            p.iter()
                .all(|a| (a[0] - 1.0).abs() < 1e-9 && a[1].abs() < 1e-9)
        );
        assert_eq!(replay(g, s, t, &p), Outcome::Goal);
    }

    #[test]
    fn a_wall_across_the_line_is_walked_around_and_the_path_is_real() {
        // A wall across the straight line, with room to pass at its top end.
        let mut g = Grid::empty();
        g.fill_rect(Rect::new(15, 0, 2, 22));
        let (s, t) = ([8.0, 10.0], [24.0, 10.0]);
        assert!(!sl_physical(&g, s, t), "the straight line must collide");
        let p = plan(&g, s, t, MAX_STEPS).expect("a detour exists");
        assert!(p.len() > 16, "longer than the straight line: {}", p.len());
        assert_eq!(replay(g, s, t, &p), Outcome::Goal);
    }

    #[test]
    fn no_path_within_the_step_budget_is_none() {
        // A full wall between start and goal.
        let mut g = Grid::empty();
        g.fill_rect(Rect::new(15, 0, 2, 32));
        assert_eq!(plan(&g, [8.0, 10.0], [24.0, 10.0], MAX_STEPS), None);
        // A long open line with too few steps left.
        assert_eq!(plan(&Grid::empty(), [3.0, 3.0], [28.0, 3.0], 10), None);
    }

    #[test]
    fn plans_on_medium_test_episodes_replay_to_the_goal() {
        let level = crate::TestLevel::generate(Level::Medium, 20, 3, None);
        let episodes = level.episodes(60, 4).expect("test episodes");
        let mut found = 0;
        for (k, e) in episodes.iter().enumerate() {
            if let Some(p) = plan(&e.grid, e.start, e.goal, MAX_STEPS) {
                found += 1;
                assert_eq!(
                    replay(e.grid, e.start, e.goal, &p),
                    Outcome::Goal,
                    "episode {k}"
                );
            }
        }
        assert!(found >= 40, "found paths for {found} of 60 episodes");
    }
}
