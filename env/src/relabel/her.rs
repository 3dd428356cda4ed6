//! Standard hindsight experience replay with the `future` strategy (Andrychowicz et al. 2017;
//! SB3's `HerReplayBuffer`): goal-only relabeling, in the workspace as flown.

use rand::Rng;

use crate::episode::{Episode, Transition};
use crate::world::{Outcome, REWARD_COLLISION, REWARD_GOAL, REWARD_STEP, reached, scale_position};

/// `k` relabeled copies of every transition of `ep` (successful or not), each with a goal
/// drawn uniformly from the positions the episode reached after it (the transition's own next
/// position included). Rewards and flags follow the world's rules for the new goal, in their
/// order: the goal reached at the next position is +8 and terminal (even on the step that
/// collided); otherwise the step that ended the episode in a collision is −7 and terminal;
/// otherwise −0.06, and the episode's last step after a time-out is truncated. A draw whose
/// goal the transition's own position already reaches is dropped: under the world's rules that
/// state has already ended, so it is no state to learn from. Pure: `ep` is unchanged and the
/// result depends only on `ep`, `k` and the rng's state.
pub fn her_future<R: Rng + ?Sized>(ep: &Episode, k: usize, rng: &mut R) -> Vec<Transition> {
    let n = ep.len();
    let mut out = Vec::with_capacity(n * k);
    for t in 0..n {
        let (p, q) = (ep.positions[t], ep.positions[t + 1]);
        let last = t + 1 == n;
        for _ in 0..k {
            let g = ep.positions[rng.random_range(t + 1..=n)];
            if reached(p, g) {
                continue;
            }
            let (reward, terminal) = if reached(q, g) {
                (REWARD_GOAL, true)
            } else if last && matches!(ep.outcome, Outcome::Collision | Outcome::Wall) {
                (REWARD_COLLISION, true)
            } else {
                (REWARD_STEP, false)
            };
            let (sp, sq, sg) = (scale_position(p), scale_position(q), scale_position(g));
            out.push(Transition {
                obs: [sp[0], sp[1], sg[0], sg[1]],
                action: [ep.actions[t][0] as f32, ep.actions[t][1] as f32],
                reward,
                next_obs: [sq[0], sq[1], sg[0], sg[1]],
                terminal,
                truncated: !terminal && last && ep.outcome == Outcome::Timeout,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{Grid, Rect};
    use crate::level::Level;
    use crate::world::Env;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn straight(grid: Grid, start: [f64; 2], goal: [f64; 2]) -> Episode {
        let mut env = Env::new(grid, Level::Empty, 0, start, goal).unwrap();
        crate::episode::run_episode(&mut env, |_| [1.0, 0.0]).unwrap()
    }

    #[test]
    fn goals_come_from_later_positions_and_rewards_follow_the_rules() {
        let mut g = Grid::empty();
        g.fill_rect(Rect::new(20, 0, 2, 32));
        let ep = straight(g, [8.0, 16.0], [8.0, 2.0]);
        assert_eq!(ep.outcome, Outcome::Collision);
        let n = ep.len();
        let before = ep.clone();
        let tr = her_future(&ep, 4, &mut ChaCha8Rng::seed_from_u64(0));
        assert_eq!(ep, before);
        assert_eq!(tr, her_future(&ep, 4, &mut ChaCha8Rng::seed_from_u64(0)));
        // Unit steps: a goal at the next position lies 1 away, which the rule counts as reached
        // already (up to rounding), so those draws are mostly dropped; the rest stay.
        assert!(
            tr.len() <= 4 * n && tr.len() > 2 * n,
            "{} of {}",
            tr.len(),
            4 * n
        );
        let pos = |x: &Transition| {
            ep.positions
                .iter()
                .position(|&p| scale_position(p) == [x.obs[0], x.obs[1]])
                .unwrap()
        };
        let mut goals = 0;
        for x in &tr {
            let t = pos(x);
            let orig = ep.transitions().nth(t).unwrap();
            assert_eq!((&x.obs[..2], x.action), (&orig.obs[..2], orig.action));
            assert_eq!(x.next_obs[..2], orig.next_obs[..2]);
            assert_eq!(x.obs[2..], x.next_obs[2..]);
            let later = ep.positions[t + 1..]
                .iter()
                .any(|&p| scale_position(p) == [x.obs[2], x.obs[3]]);
            assert!(later, "transition {t}: goal is no later position");
            match (x.reward, x.terminal) {
                (REWARD_GOAL, true) => goals += 1,
                (REWARD_COLLISION, true) => assert_eq!(t + 1, n),
                (REWARD_STEP, false) => assert!(t + 1 < n),
                other => panic!("{other:?}"),
            }
            assert!(!x.truncated);
        }
        // The goal two positions ahead is reached at the next one: about a quarter or more.
        assert!(goals > n / 2, "{goals} of {}", tr.len());
    }

    #[test]
    fn a_state_already_at_its_goal_is_dropped() {
        // Steps of 1 along x: position t + 1 is exactly 1 away from position t, so a goal at
        // the next position is reached from the current one too (‖p − g‖ ≤ 1).
        let ep = straight(Grid::empty(), [4.0, 16.0], [2.0, 2.0]);
        assert_eq!(ep.outcome, Outcome::Wall);
        let tr = her_future(&ep, 4, &mut ChaCha8Rng::seed_from_u64(5));
        assert!(tr.len() < 4 * ep.len());
        for x in &tr {
            let d = ((x.obs[0] - x.obs[2]) as f64).hypot((x.obs[1] - x.obs[3]) as f64);
            assert!(d * 31.0 / 2.0 > 1.0 - 1e-5);
        }
    }
}
