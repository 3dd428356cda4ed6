//! The point-robot world: one episode in one workspace.
//!
//! A step adds the unit action a/‖a‖ to the position p (with raw steps, [`Env::with_raw_steps`],
//! the action itself, each component clipped to [−1, 1], as the authors' world did). Then, in
//! this order: goal if
//! ‖p − g‖ ≤ 1 (+8, terminal); else collision (−7, terminal; `wall` or `collision`); else −0.06,
//! and at step 50 the episode is truncated (time-out), which is not terminal.
//!
//! Layout: [`Env`] (one episode: `new`, `in_workspace`, `reset`, `step`), [`Step`], and a
//! [`TestEpisode`]'s env; `rules` (re-exported here): the sizes, rewards, [`Outcome`],
//! [`EnvError`], [`reached`], the step an action takes and the observation's scaling.

use rand::Rng;

use crate::grid::{Contact, Grid};
use crate::level::{Level, StartGoal, TestEpisode, Workspace, WorkspaceBuffer};

pub(crate) mod rules;
pub(crate) use rules::trace;
pub use rules::{
    EnvError, MAX_STEPS, MIN_ACTION_NORM, Outcome, RADIUS, REWARD_COLLISION, REWARD_GOAL,
    REWARD_STEP, raw_action, reached, scale_position, step_of, unit_action, unscale_position,
};

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The step taken: a/‖a‖, or with raw steps the clipped action.
    pub action: [f64; 2],
    /// The position after the step.
    pub position: [f64; 2],
    pub reward: f32,
    /// Goal or collision: the episode ended in a terminal state.
    pub terminal: bool,
    /// Step 50 was reached without goal or collision: the episode ended, not terminal.
    pub truncated: bool,
    /// How the episode ended, if this step ended it.
    pub outcome: Option<Outcome>,
    /// Steps taken so far, this one included (1-based).
    pub t: u32,
}

/// One episode of the world: a workspace grid, a start, a goal, and the robot.
#[derive(Clone, Debug)]
pub struct Env {
    grid: Grid,
    level: Level,
    seed: u64,
    start: [f64; 2],
    goal: [f64; 2],
    pos: [f64; 2],
    t: u32,
    done: bool,
    /// Actions move the robot as given (clipped to [−1, 1]), not as unit steps.
    raw_steps: bool,
}

impl Env {
    /// An episode in `grid` from `start` to `goal`. The start must be collision-free and the goal
    /// not already reached there. `level` and `seed` are carried into the recorded episode.
    pub fn new(
        grid: Grid,
        level: Level,
        seed: u64,
        start: [f64; 2],
        goal: [f64; 2],
    ) -> Result<Env, EnvError> {
        for p in [start, goal] {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(EnvError::NonFinitePosition(p));
            }
        }
        if grid.contact(start).is_some() {
            return Err(EnvError::StartInCollision(start));
        }
        if reached(start, goal) {
            return Err(EnvError::GoalAtStart { start, goal });
        }
        Ok(Env {
            grid,
            level,
            seed,
            start,
            goal,
            pos: start,
            t: 0,
            done: false,
            raw_steps: false,
        })
    }

    /// With `raw` true, every action moves the robot as given, each component clipped to
    /// [−1, 1] ([`raw_action`]), as the authors' world did (`[world] unit_steps = false`);
    /// false (the default) makes every action a unit step.
    pub fn with_raw_steps(mut self, raw: bool) -> Env {
        self.raw_steps = raw;
        self
    }

    /// Whether actions move the robot as given ([`Env::with_raw_steps`]).
    pub fn raw_steps(&self) -> bool {
        self.raw_steps
    }

    /// An episode in `ws`, with its fixed start and goal or freshly drawn ones.
    pub fn in_workspace<R: Rng + ?Sized>(ws: &Workspace, rng: &mut R) -> Result<Env, EnvError> {
        let StartGoal { start, goal } = ws.sample_start_goal(rng)?;
        Env::new(ws.grid, ws.level, ws.seed, start, goal)
    }

    /// A new episode: draws a workspace from `buffer`, then a start and goal. Returns the
    /// workspace's index in the buffer.
    pub fn reset<R: Rng + ?Sized>(
        &mut self,
        buffer: &WorkspaceBuffer,
        rng: &mut R,
    ) -> Result<usize, EnvError> {
        if buffer.is_empty() {
            return Err(EnvError::EmptyBuffer);
        }
        let (i, ws) = buffer.sample(rng);
        *self = Env::in_workspace(ws, rng)?;
        Ok(i)
    }

    /// Takes one step with action `a` (any non-zero finite vector; it is made unit length, or
    /// with raw steps clipped to [−1, 1] and taken as it is).
    #[inline]
    pub fn step(&mut self, a: [f64; 2]) -> Result<Step, EnvError> {
        if self.done {
            return Err(EnvError::EpisodeOver);
        }
        let u = step_of(a, self.raw_steps)?;
        let p = [self.pos[0] + u[0], self.pos[1] + u[1]];
        self.pos = p;
        self.t += 1;
        let (reward, outcome) = if reached(p, self.goal) {
            (REWARD_GOAL, Some(Outcome::Goal))
        } else {
            match self.grid.contact(p) {
                Some(Contact::Obstacle) => (REWARD_COLLISION, Some(Outcome::Collision)),
                Some(Contact::Wall) => (REWARD_COLLISION, Some(Outcome::Wall)),
                None if self.t >= MAX_STEPS => (REWARD_STEP, Some(Outcome::Timeout)),
                None => (REWARD_STEP, None),
            }
        };
        let terminal = outcome.is_some_and(Outcome::is_terminal);
        let truncated = outcome == Some(Outcome::Timeout);
        self.done = outcome.is_some();
        Ok(Step {
            action: u,
            position: p,
            reward,
            terminal,
            truncated,
            outcome,
            t: self.t,
        })
    }

    pub fn position(&self) -> [f64; 2] {
        self.pos
    }
    pub fn goal(&self) -> [f64; 2] {
        self.goal
    }
    pub fn start(&self) -> [f64; 2] {
        self.start
    }
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn level(&self) -> Level {
        self.level
    }
    /// The workspace seed this episode's grid came from.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.t
    }
    /// Whether the episode has ended (goal, collision, wall or time-out).
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The scaled position and goal, `[p·2/31 − 1, g·2/31 − 1]`: the observation's first four
    /// floats. The caller appends the workspace's 16-float CAE latent.
    #[inline]
    pub fn obs_prefix(&self) -> [f32; 4] {
        let p = scale_position(self.pos);
        let g = scale_position(self.goal);
        [p[0], p[1], g[0], g[1]]
    }
}

impl TestEpisode {
    /// The episode's environment, at its start.
    pub fn env(&self) -> Result<Env, EnvError> {
        Env::new(self.grid, self.level, self.seed, self.start, self.goal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(grid: Grid, start: [f64; 2], goal: [f64; 2]) -> Env {
        Env::new(grid, Level::Empty, 0, start, goal).unwrap()
    }

    #[test]
    fn a_raw_step_moves_by_the_clipped_action_and_replays_exactly() {
        let mut e = env(Grid::empty(), [10.0, 10.0], [20.0, 20.0]).with_raw_steps(true);
        let s = e.step([0.3, -0.2]).unwrap();
        assert_eq!(s.action, [0.3, -0.2]);
        assert_eq!(s.position, [10.3, 9.8]);
        let s = e.step([3.0, -0.5]).unwrap();
        assert_eq!(
            s.action,
            [1.0, -0.5],
            "clipped to the action space, not normalised"
        );
        assert_eq!(s.position, [11.3, 9.3]);
        assert_eq!(e.step([0.0, 0.0]).unwrap().position, [11.3, 9.3]);
        assert!(e.step([f64::NAN, 0.0]).is_err());
        // The default world normalises the same actions.
        let mut u = env(Grid::empty(), [10.0, 10.0], [20.0, 20.0]);
        assert!((u.step([0.3, -0.2]).unwrap().action[0] - 0.3 / 0.13f64.sqrt()).abs() < 1e-12);
        assert!(u.step([0.0, 0.0]).is_err());
    }

    #[test]
    fn a_step_is_a_unit_step() {
        let mut e = env(Grid::empty(), [10.0, 10.0], [20.0, 20.0]);
        let s = e.step([3.0, 4.0]).unwrap();
        assert_eq!(s.action, [0.6, 0.8]);
        assert!((s.position[0] - 10.6).abs() < 1e-12 && (s.position[1] - 10.8).abs() < 1e-12);
        let s = e.step([0.0, -1e-3]).unwrap();
        assert!((s.position[1] - 9.8).abs() < 1e-12);
        assert_eq!(s.reward, REWARD_STEP);
        assert!(!s.terminal && !s.truncated && s.outcome.is_none());
    }

    #[test]
    fn tiny_and_non_finite_actions_are_errors_not_steps() {
        let mut e = env(Grid::empty(), [10.0, 10.0], [20.0, 20.0]);
        assert!(matches!(e.step([0.0, 0.0]), Err(EnvError::ZeroAction(..))));
        assert!(matches!(
            e.step([5e-7, 5e-7]),
            Err(EnvError::ZeroAction(..))
        ));
        assert!(matches!(
            e.step([f64::NAN, 1.0]),
            Err(EnvError::NonFiniteAction(..))
        ));
        assert!(matches!(
            e.step([f64::INFINITY, 1.0]),
            Err(EnvError::NonFiniteAction(..))
        ));
        assert_eq!((e.position(), e.steps()), ([10.0, 10.0], 0));
        assert!(e.step([1e-6, 0.0]).is_ok());
    }

    #[test]
    fn goal_is_reached_within_radius_and_is_terminal() {
        let mut e = env(Grid::empty(), [10.0, 10.0], [12.0, 10.0]);
        let s = e.step([1.0, 0.0]).unwrap();
        assert_eq!(
            (s.reward, s.outcome, s.terminal, s.truncated),
            (REWARD_GOAL, Some(Outcome::Goal), true, false)
        );
        assert_eq!(e.step([1.0, 0.0]), Err(EnvError::EpisodeOver));
        // Just beyond the radius is not reached.
        let mut e = env(Grid::empty(), [10.0, 10.0], [12.0001, 10.0]);
        assert_eq!(e.step([1.0, 0.0]).unwrap().outcome, None);
    }

    #[test]
    fn goal_comes_before_collision() {
        let mut g = Grid::empty();
        g.set(13, 10, true);
        // After one step p = (11, 10), 2 from the obstacle: fine. After two, (12, 10): 1 from it,
        // a collision, but the goal at (12.5, 10) is reached first.
        let mut e = env(g, [10.0, 10.0], [12.5, 10.0]);
        assert_eq!(e.step([1.0, 0.0]).unwrap().outcome, None);
        assert_eq!(e.step([1.0, 0.0]).unwrap().outcome, Some(Outcome::Goal));
        let mut e = env(g, [10.0, 10.0], [20.0, 20.0]);
        e.step([1.0, 0.0]).unwrap();
        let s = e.step([1.0, 0.0]).unwrap();
        assert_eq!(
            (s.reward, s.outcome, s.terminal),
            (REWARD_COLLISION, Some(Outcome::Collision), true)
        );
    }

    #[test]
    fn walls_end_the_episode_as_wall() {
        let mut e = env(Grid::empty(), [2.0, 10.0], [20.0, 10.0]);
        e.step([-1.0, 0.0]).unwrap(); // x = 1
        let s = e.step([-1.0, 0.0]).unwrap(); // x = 0: 1 from column -1
        assert_eq!(
            (s.reward, s.outcome, s.terminal),
            (REWARD_COLLISION, Some(Outcome::Wall), true)
        );
    }

    #[test]
    fn step_fifty_truncates_without_terminal() {
        let mut e = env(Grid::empty(), [10.0, 10.0], [25.0, 25.0]);
        for t in 1..=50 {
            let a = if t % 2 == 0 { [1.0, 0.0] } else { [-1.0, 0.0] };
            let s = e.step(a).unwrap();
            assert_eq!(s.t, t);
            if t < 50 {
                assert!(s.outcome.is_none());
            } else {
                assert_eq!(
                    (s.reward, s.outcome, s.terminal, s.truncated),
                    (REWARD_STEP, Some(Outcome::Timeout), false, true)
                );
            }
        }
        assert!(e.is_done());
        assert_eq!(e.step([1.0, 0.0]), Err(EnvError::EpisodeOver));
    }

    #[test]
    fn goal_on_the_fiftieth_step_is_a_goal() {
        let mut e = env(Grid::empty(), [5.0, 5.0], [5.0, 10.9]);
        for _ in 0..49 {
            // Teleport (test-only) so the goal stays out of reach until the last step.
            e.pos = [5.0, 5.0];
            e.step([1.0, 0.0]).unwrap();
        }
        e.pos = [5.0, 9.0];
        let s = e.step([0.0, 1.0]).unwrap();
        assert_eq!((s.t, s.outcome), (50, Some(Outcome::Goal)));
    }

    #[test]
    fn observation_prefix_is_scaled_to_minus_one_one() {
        let mut e = env(Grid::empty(), [10.0, 10.0], [15.5, 31.0]);
        e.pos = [0.0, 31.0]; // test-only: the corners themselves are in the wall
        assert_eq!(e.obs_prefix(), [-1.0, 1.0, 0.0, 1.0]);
    }

    #[test]
    fn bad_starts_are_rejected() {
        let mut g = Grid::empty();
        g.set(10, 10, true);
        assert!(matches!(
            Env::new(g, Level::Empty, 0, [10.5, 10.0], [20.0, 20.0]),
            Err(EnvError::StartInCollision(_))
        ));
        assert!(matches!(
            Env::new(g, Level::Empty, 0, [20.0, 20.0], [20.5, 20.5]),
            Err(EnvError::GoalAtStart { .. })
        ));
        assert!(Env::new(g, Level::Empty, 0, [f64::NAN, 20.0], [25.0, 25.0]).is_err());
    }

    #[test]
    fn unit_actions_are_idempotent() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100_000 {
            let a = [rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0)];
            let u = unit_action(a).unwrap();
            assert_eq!(unit_action(u).unwrap(), u);
            assert!(((u[0] * u[0] + u[1] * u[1]).sqrt() - 1.0).abs() < 1e-12);
        }
    }
}
