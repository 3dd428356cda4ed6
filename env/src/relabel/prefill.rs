//! Synthetic detour episodes for pre-filling the replay (`[actor] prefill`, `hwr episodes
//! --synthetic`): [`synthetic`] makes a whole episode from nothing, a straight stroke in the
//! empty workspace relabeled by `bend+block` ([`super::relabel()`]), so its path bends through
//! a passage around an obstacle that blocks the straight line. Pure given the caller's rng.

use std::f64::consts::TAU;

use rand::Rng;

use super::detour::straight_line_blocked;
use super::relabel;
use super::strategy::{Method, Strategy};
use crate::episode::Episode;
use crate::grid::{Grid, SIZE};
use crate::level::Level;
use crate::world::{Outcome, REWARD_STEP};

/// Attempts [`synthetic`] makes before giving up.
pub const SYNTHETIC_TRIES: usize = 20;

/// A synthetic detour episode, from nothing but the rng: a straight stroke of 10–30 unit steps
/// in the empty workspace (a made-up time-out), relabeled by `bend+block` with the
/// `2·clear_half + 1` passage. Kept only when the straight line from its start to its goal is
/// blocked under both tests, so every synthetic episode is one a straight line cannot solve.
/// Its level is `empty` and its seed 0. `None` when [`SYNTHETIC_TRIES`] strokes gave none.
pub fn synthetic<R: Rng + ?Sized>(clear_half: i32, rng: &mut R) -> Option<Episode> {
    let strategy = Strategy {
        block: true,
        ..Strategy::new(Method::Bend, false).with_rp_clear_half(clear_half)
    };
    for _ in 0..SYNTHETIC_TRIES {
        let start = [rng.random_range(4.0..27.0), rng.random_range(4.0..27.0)];
        let h: f64 = rng.random_range(0.0..TAU);
        let u = [h.cos(), h.sin()];
        let mut positions = vec![start];
        let wanted = rng.random_range(10..=30);
        while positions.len() <= wanted {
            let p = positions[positions.len() - 1];
            let q = [p[0] + u[0], p[1] + u[1]];
            if !(2.0..=(SIZE as f64 - 3.0)).contains(&q[0])
                || !(2.0..=(SIZE as f64 - 3.0)).contains(&q[1])
            {
                break;
            }
            positions.push(q);
        }
        let n = positions.len() - 1;
        if n < 10 {
            continue;
        }
        let stroke = Episode {
            level: Level::Empty,
            seed: 0,
            grid: Grid::empty(),
            start,
            goal: positions[n],
            positions,
            actions: vec![u; n],
            rewards: vec![REWARD_STEP; n],
            outcome: Outcome::Timeout,
            strategy: None,
            relabeled_from: None,
            raw_steps: false,
        };
        if let Ok(r) = relabel(&stroke, &strategy, rng)
            && straight_line_blocked(&r.grid, r.start, r.goal)
        {
            return Some(r);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn synthetic_episodes_are_valid_detours_a_straight_line_cannot_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut made = 0;
        for _ in 0..300 {
            let Some(ep) = synthetic(3, &mut rng) else {
                continue;
            };
            made += 1;
            ep.validate().unwrap();
            assert_eq!((ep.outcome, ep.level), (Outcome::Goal, Level::Empty));
            assert!(straight_line_blocked(&ep.grid, ep.start, ep.goal));
            assert!(ep.grid.obstacle_cells() > 0);
        }
        assert!(made > 270, "{made}");
    }
}
