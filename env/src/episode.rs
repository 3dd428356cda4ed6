//! Recorded episodes (the public JSONL schema, see `docs/episode-jsonl.md`), running a policy,
//! and the two straight-line (SL) tests: [`sl_box`] (the report's clearance-box walk) and
//! [`sl_physical`] (the straight policy under the world's collision rule).

use std::str::FromStr;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::grid::{Grid, Rect, SIZE};
use crate::level::Level;
use crate::relabel::strategy::Strategy;
use crate::world::{Env, EnvError, Outcome, RADIUS, Step, reached, scale_position};

/// One episode: where it ran, what the robot did, and how it ended. Serialises to one line of
/// the episode JSONL schema.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub level: Level,
    /// The workspace seed: `level.generate(seed)` gives the original grid. A relabeled episode
    /// keeps its original's seed, though its grid may differ.
    pub seed: u64,
    pub grid: Grid,
    pub start: [f64; 2],
    pub goal: [f64; 2],
    /// Start first, then one per step: `actions.len() + 1` entries.
    pub positions: Vec<[f64; 2]>,
    /// The steps taken: unit steps, or with `raw_steps` the actions as applied.
    pub actions: Vec<[f64; 2]>,
    /// One per step.
    pub rewards: Vec<f32>,
    pub outcome: Outcome,
    /// Set on relabeled episodes: the strategy that made it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<Strategy>,
    /// Set on relabeled episodes written to a file: the line index (0-based) of the original.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relabeled_from: Option<u64>,
    /// The world moved the robot by the actions as given (`[world] unit_steps = false`, the
    /// authors' world), not by unit steps. Absent: unit steps.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub raw_steps: bool,
}

/// One transition, as a learner stores it: scaled position and goal before and after (the
/// caller appends the workspace latent), the unit action, the reward and the episode-end flags.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    pub obs: [f32; 4],
    pub action: [f32; 2],
    pub reward: f32,
    pub next_obs: [f32; 4],
    /// Goal or collision. A time-out is truncated, not terminal: bootstrap through it.
    pub terminal: bool,
    pub truncated: bool,
}

/// Why an episode is not a valid episode of the world.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EpisodeError {
    #[error("an episode needs at least one step")]
    NoSteps,
    #[error(
        "{positions} positions, {actions} actions and {rewards} rewards do not fit (want n+1, n, n)"
    )]
    Lengths {
        positions: usize,
        actions: usize,
        rewards: usize,
    },
    #[error("the first position {first:?} is not the start {start:?}")]
    FirstNotStart { first: [f64; 2], start: [f64; 2] },
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("step {step}: replay gives position {replayed:?}, the episode says {recorded:?}")]
    Position {
        step: usize,
        replayed: [f64; 2],
        recorded: [f64; 2],
    },
    #[error("step {step}: replay gives reward {replayed}, the episode says {recorded}")]
    Reward {
        step: usize,
        replayed: f32,
        recorded: f32,
    },
    #[error("the episode ends ({outcome}) at step {step}, before its last step {last}")]
    EndsEarly {
        step: usize,
        last: usize,
        outcome: Outcome,
    },
    #[error("replay ends with {replayed:?}, the episode says {recorded}")]
    Outcome {
        replayed: Option<Outcome>,
        recorded: Outcome,
    },
}

impl Episode {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    pub fn is_success(&self) -> bool {
        self.outcome == Outcome::Goal
    }

    /// Replays the actions from the start, in the grid, towards the goal, and checks that they
    /// give exactly the recorded positions, rewards and outcome, with nothing ending earlier.
    pub fn validate(&self) -> Result<(), EpisodeError> {
        let n = self.actions.len();
        if n == 0 {
            return Err(EpisodeError::NoSteps);
        }
        if self.positions.len() != n + 1 || self.rewards.len() != n {
            return Err(EpisodeError::Lengths {
                positions: self.positions.len(),
                actions: n,
                rewards: self.rewards.len(),
            });
        }
        if self.positions[0] != self.start {
            return Err(EpisodeError::FirstNotStart {
                first: self.positions[0],
                start: self.start,
            });
        }
        let mut env = Env::new(self.grid, self.level, self.seed, self.start, self.goal)?
            .with_raw_steps(self.raw_steps);
        for (i, a) in self.actions.iter().enumerate() {
            let s = env.step(*a)?;
            if s.position != self.positions[i + 1] {
                return Err(EpisodeError::Position {
                    step: i + 1,
                    replayed: s.position,
                    recorded: self.positions[i + 1],
                });
            }
            if s.reward != self.rewards[i] {
                return Err(EpisodeError::Reward {
                    step: i + 1,
                    replayed: s.reward,
                    recorded: self.rewards[i],
                });
            }
            match s.outcome {
                Some(o) if i + 1 < n => {
                    return Err(EpisodeError::EndsEarly {
                        step: i + 1,
                        last: n,
                        outcome: o,
                    });
                }
                o if i + 1 == n && o != Some(self.outcome) => {
                    return Err(EpisodeError::Outcome {
                        replayed: o,
                        recorded: self.outcome,
                    });
                }
                _ => {}
            }
        }
        Ok(())
    }

    /// The episode's transitions in order.
    pub fn transitions(&self) -> impl Iterator<Item = Transition> + '_ {
        let g = scale_position(self.goal);
        let n = self.actions.len();
        (0..n).map(move |i| {
            let p = scale_position(self.positions[i]);
            let q = scale_position(self.positions[i + 1]);
            let last = i + 1 == n;
            Transition {
                obs: [p[0], p[1], g[0], g[1]],
                action: [self.actions[i][0] as f32, self.actions[i][1] as f32],
                reward: self.rewards[i],
                next_obs: [q[0], q[1], g[0], g[1]],
                terminal: last && self.outcome.is_terminal(),
                truncated: last && self.outcome == Outcome::Timeout,
            }
        })
    }
}

/// Builds an [`Episode`] step by step, for callers that step the [`Env`] themselves (batched
/// inference).
#[derive(Clone, Debug)]
pub struct Recorder {
    ep: Episode,
    outcome: Option<Outcome>,
}

impl Recorder {
    /// Starts recording at `env`'s current position, which should be its start.
    pub fn new(env: &Env) -> Recorder {
        Recorder {
            ep: Episode {
                level: env.level(),
                seed: env.seed(),
                grid: *env.grid(),
                start: env.start(),
                goal: env.goal(),
                positions: vec![env.position()],
                actions: Vec::new(),
                rewards: Vec::new(),
                outcome: Outcome::Timeout,
                strategy: None,
                relabeled_from: None,
                raw_steps: env.raw_steps(),
            },
            outcome: None,
        }
    }

    pub fn record(&mut self, step: &Step) {
        self.ep.positions.push(step.position);
        self.ep.actions.push(step.action);
        self.ep.rewards.push(step.reward);
        self.outcome = step.outcome;
    }

    /// The finished episode, or `None` when the last recorded step did not end it.
    pub fn finish(self) -> Option<Episode> {
        let outcome = self.outcome?;
        Some(Episode { outcome, ..self.ep })
    }
}

/// Runs `env` to its end with `policy` and records the episode. The policy sees the env and
/// returns an action (any non-zero vector).
pub fn run_episode<F: FnMut(&Env) -> [f64; 2]>(
    env: &mut Env,
    mut policy: F,
) -> Result<Episode, EnvError> {
    let mut rec = Recorder::new(env);
    loop {
        let s = env.step(policy(env))?;
        rec.record(&s);
        if s.outcome.is_some() {
            // An ended episode always finishes.
            return rec.finish().ok_or(EnvError::EpisodeOver);
        }
    }
}

/// The straight-line action: a = g − p.
pub fn straight_action(env: &Env) -> [f64; 2] {
    let (p, g) = (env.position(), env.goal());
    [g[0] - p[0], g[1] - p[1]]
}

/// A uniformly random unit action.
pub fn random_action<R: Rng + ?Sized>(rng: &mut R) -> [f64; 2] {
    let (s, c) = rng.random_range(0.0..std::f64::consts::TAU).sin_cos();
    [c, s]
}

/// The built-in policies of the commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// a = g − p.
    Straight,
    /// A uniformly random direction every step.
    Random,
}

impl Policy {
    pub fn name(self) -> &'static str {
        match self {
            Policy::Straight => "straight",
            Policy::Random => "random",
        }
    }

    pub fn act<R: Rng + ?Sized>(self, env: &Env, rng: &mut R) -> [f64; 2] {
        match self {
            Policy::Straight => straight_action(env),
            Policy::Random => random_action(rng),
        }
    }
}

impl std::fmt::Display for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown policy {0:?}; valid policies: straight, random")]
pub struct UnknownPolicy(pub String);

impl FromStr for Policy {
    type Err = UnknownPolicy;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "straight" => Ok(Policy::Straight),
            "random" => Ok(Policy::Random),
            _ => Err(UnknownPolicy(s.to_string())),
        }
    }
}

/// Physical straight-line feasibility (ours): the straight policy a = g − p reaches the goal
/// without collision within 50 steps, under the world's collision rule. `false` too when the
/// start is in collision or the goal is already reached there.
pub fn sl_physical(grid: &Grid, start: [f64; 2], goal: [f64; 2]) -> bool {
    let Ok(mut env) = Env::new(*grid, Level::Empty, 0, start, goal) else {
        return false;
    };
    loop {
        match env.step(straight_action(&env)) {
            Ok(s) => match s.outcome {
                None => {}
                Some(o) => return o == Outcome::Goal,
            },
            Err(_) => return false,
        }
    }
}

/// Half-width of the report's clearance box, in cells: the window is 7×7.
pub const SL_BOX_HALF: i32 = 3;

/// The report's straight-line test (the clearance-box walk of the authors' evaluation code).
///
/// With u the unit vector from `start` toward `goal`, it tests the points p_k = start + k·u,
/// k = 0, 1, 2, …, while ‖goal − p_k‖ > 1 (so nothing is tested when the start is within 1 of
/// the goal). A point's cell is (⌊x⌋, ⌊y⌋). The line fails when an obstacle cell lies within
/// [`SL_BOX_HALF`] cells of that cell in x and in y, the window clipped to the grid. This asks
/// for about 3.5 cells of clearance where a collision needs only 1.5, and it ignores the walls.
///
/// The authors' code never looked at the grid's last row and column; this test does (see
/// `docs/levels.md` for what that changes: nothing measurable). Non-finite points fail.
pub fn sl_box(grid: &Grid, start: [f64; 2], goal: [f64; 2]) -> bool {
    box_walk(grid, start, goal, SIZE as i32 - 1)
}

/// The box walk with the window clipped to cells `0..=last` on each axis. `last` = 30 is the
/// authors' window, which never reached the last row and column (measured in `level`'s tests).
pub(crate) fn box_walk(grid: &Grid, start: [f64; 2], goal: [f64; 2], last: i32) -> bool {
    if !(start.iter().chain(&goal).all(|v| v.is_finite())) {
        return false;
    }
    let (dx, dy) = (goal[0] - start[0], goal[1] - start[1]);
    let len = dx.hypot(dy);
    if len <= RADIUS {
        return true;
    }
    let u = [dx / len, dy / len];
    let mut k = 0.0;
    loop {
        let p = [start[0] + k * u[0], start[1] + k * u[1]];
        if reached(p, goal) {
            return true;
        }
        let (cx, cy) = (p[0].floor() as i32, p[1].floor() as i32);
        let (x0, x1) = ((cx - SL_BOX_HALF).max(0), (cx + SL_BOX_HALF).min(last));
        let (y0, y1) = ((cy - SL_BOX_HALF).max(0), (cy + SL_BOX_HALF).min(last));
        if x0 <= x1
            && y0 <= y1
            && grid.rect_has_obstacle(Rect::new(x0, y0, x1 - x0 + 1, y1 - y0 + 1))
        {
            return false;
        }
        k += 1.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Rect;
    use crate::level::WorkspaceBuffer;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Column 15 blocked from top to bottom.
    fn column_15() -> Grid {
        let mut wall = Grid::empty();
        wall.fill_rect(Rect::new(15, 0, 1, 32));
        wall
    }

    #[test]
    fn sl_physical_follows_the_straight_line() {
        let g = Grid::empty();
        assert!(sl_physical(&g, [5.0, 5.0], [26.0, 26.0]));
        let wall = column_15();
        assert!(!sl_physical(&wall, [5.0, 5.0], [26.0, 26.0]));
        // A gap the straight line passes through: cells 12..=18 free in column 15, line at y = 15.
        let mut gap = wall;
        gap.clear_rect(Rect::new(15, 12, 1, 7));
        assert!(sl_physical(&gap, [5.0, 15.0], [26.0, 15.0]));
        assert!(!sl_physical(&gap, [5.0, 5.0], [26.0, 10.0]));
        // Over 50 steps is a time-out: impossible in a 32×32 grid, longest diagonal ≈ 35.
        assert!(sl_physical(&g, [3.0, 3.0], [28.0, 28.0]));
    }

    /// A horizontal walk from (5.5, 10.5) to (25.5, 10.5) tests the points x = 5.5 + k while
    /// 20 − k > 1: cells x = 5..=23 in row 10 (the point at 24.5 is within 1 of the goal).
    const WALK: ([f64; 2], [f64; 2]) = ([5.5, 10.5], [25.5, 10.5]);

    fn with_cells(cells: &[(usize, usize)]) -> Grid {
        let mut g = Grid::empty();
        for &(x, y) in cells {
            g.set(x, y, true);
        }
        g
    }

    #[test]
    fn sl_box_passes_and_fails_where_it_should() {
        let (s, g) = WALK;
        assert!(sl_box(&Grid::empty(), s, g));
        assert!(sl_box(&Grid::empty(), [3.0, 28.0], [28.0, 3.0]));
        // On the line.
        assert!(!sl_box(&with_cells(&[(15, 10)]), s, g));
        // A wall across the line with a 7-cell gap (rows 12..=18) at column 15: the walk along
        // row 15 sees rows 12..=18 there, all free. A 6-cell gap (12..=17) leaves row 18 in the
        // window: the box test fails where the collision rule lets the line through.
        let wall = column_15();
        let mut gap7 = wall;
        gap7.clear_rect(Rect::new(15, 12, 1, 7));
        let mut gap6 = wall;
        gap6.clear_rect(Rect::new(15, 12, 1, 6));
        let (s15, g15) = ([5.5, 15.5], [25.5, 15.5]);
        assert!(sl_box(&gap7, s15, g15));
        assert!(!sl_box(&gap6, s15, g15));
        assert!(sl_physical(&gap6, s15, g15));
        assert!(!sl_box(&wall, s15, g15));
        // The point's cell is (⌊x⌋, ⌊y⌋): from x = 5.9 the first cell is 5, whose window
        // reaches column 2 (the nearest cell, 6, would stop at 3).
        assert!(!sl_box(&with_cells(&[(2, 10)]), [5.9, 10.5], [25.5, 10.5]));
        assert!(sl_box(&with_cells(&[(1, 10)]), [5.9, 10.5], [25.5, 10.5]));
        // The direction does not matter for a symmetric scene.
        assert!(!sl_box(&with_cells(&[(15, 10)]), g, s));
    }

    #[test]
    fn sl_box_window_is_three_cells_each_way() {
        let (s, g) = WALK;
        // Across the walk: row 10 ± 3 fails, ± 4 passes.
        for (y, blocks) in [(13, true), (14, false), (7, true), (6, false)] {
            assert_eq!(!sl_box(&with_cells(&[(15, y)]), s, g), blocks, "row {y}");
        }
        // Behind the start (first cell 5): column 2 is 3 away, column 1 is 4 away.
        assert!(!sl_box(&with_cells(&[(2, 10)]), s, g));
        assert!(sl_box(&with_cells(&[(1, 10)]), s, g));
        // Beyond the last tested cell (23): column 26 is 3 away, 27 is 4 away. Testing the
        // point within 1 of the goal (cell 24) would have caught column 27.
        assert!(!sl_box(&with_cells(&[(26, 10)]), s, g));
        assert!(sl_box(&with_cells(&[(27, 10)]), s, g));
        // Diagonally 3 in both axes is inside the window.
        assert!(!sl_box(&with_cells(&[(26, 13)]), s, g));
        assert!(sl_box(&with_cells(&[(26, 14)]), s, g));
    }

    #[test]
    fn sl_box_window_is_clipped_at_the_border() {
        // Along row 0 (y = 0.4): the window's rows −3..−1 are outside the grid and ignored, so
        // the walls do not count. Under the collision rule the start is already in the wall (1.4
        // from row −1).
        let (s, g) = ([5.5, 0.4], [25.5, 0.4]);
        assert!(sl_box(&Grid::empty(), s, g));
        assert!(!sl_physical(&Grid::empty(), s, g));
        assert!(!sl_box(&with_cells(&[(15, 3)]), s, g));
        assert!(sl_box(&with_cells(&[(15, 4)]), s, g));
        // Along row 30: the window reaches row 31, the grid's last. The authors' window stopped
        // at 30 and missed it; so does the column case.
        let (s, g) = ([5.5, 30.5], [25.5, 30.5]);
        let last_row = with_cells(&[(15, 31)]);
        assert!(!sl_box(&last_row, s, g));
        assert!(box_walk(&last_row, s, g, 30));
        let last_col = with_cells(&[(31, 15)]);
        let (s, g) = ([30.5, 5.5], [30.5, 25.5]);
        assert!(!sl_box(&last_col, s, g));
        assert!(box_walk(&last_col, s, g, 30));
        // Near the corner both axes clip.
        assert!(sl_box(&Grid::empty(), [0.5, 0.5], [0.5, 10.5]));
        assert!(!sl_box(&with_cells(&[(0, 0)]), [0.5, 0.5], [0.5, 10.5]));
    }

    #[test]
    fn sl_box_tests_nothing_when_the_start_is_within_one_of_the_goal() {
        // Every cell an obstacle: no point is tested, so the line passes.
        let mut full = Grid::empty();
        full.fill_rect(Rect::new(0, 0, 32, 32));
        assert!(sl_box(&full, [10.0, 10.0], [10.5, 10.5]));
        assert!(sl_box(&full, [10.0, 10.0], [11.0, 10.0]));
        // Just over 1: the start itself is tested.
        assert!(!sl_box(&full, [10.0, 10.0], [11.01, 10.0]));
        // Non-finite positions fail.
        assert!(!sl_box(&Grid::empty(), [f64::NAN, 1.0], [10.0, 10.0]));
    }

    #[test]
    fn episodes_round_trip_through_json_and_validate() {
        let buf = WorkspaceBuffer::generate(Level::Train, 20, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut outcomes = std::collections::HashSet::new();
        for i in 0..2000 {
            let mut env = Env::in_workspace(buf.sample(&mut rng).1, &mut rng).unwrap();
            let policy = if i % 2 == 0 {
                Policy::Random
            } else {
                Policy::Straight
            };
            let mut r2 = rng.clone();
            let ep = run_episode(&mut env, |e| policy.act(e, &mut r2)).unwrap();
            rng = r2;
            ep.validate().unwrap();
            outcomes.insert(ep.outcome);
            assert_eq!(ep.positions.len(), ep.actions.len() + 1);
            assert!(ep.len() <= 50);
            let line = serde_json::to_string(&ep).unwrap();
            let back: Episode = serde_json::from_str(&line).unwrap();
            assert_eq!(back, ep);
            back.validate().unwrap();
            let tr: Vec<_> = ep.transitions().collect();
            assert_eq!(tr.len(), ep.len());
            assert!(
                tr[..tr.len() - 1]
                    .iter()
                    .all(|t| !t.terminal && !t.truncated)
            );
            let last = tr.last().unwrap();
            assert_eq!(last.terminal, ep.outcome != Outcome::Timeout);
            assert_eq!(last.truncated, ep.outcome == Outcome::Timeout);
        }
        assert_eq!(outcomes.len(), 4, "all four outcomes occur: {outcomes:?}");
    }

    #[test]
    fn validate_catches_tampering() {
        let ws = Level::Easy.generate(3);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut env = Env::in_workspace(&ws, &mut rng).unwrap();
        let ep = run_episode(&mut env, |_| [1.0, 0.3]).unwrap();
        ep.validate().unwrap();
        let mut bad = ep.clone();
        bad.positions[1][0] += 1e-9;
        assert!(matches!(
            bad.validate(),
            Err(EpisodeError::Position { step: 1, .. })
        ));
        let mut bad = ep.clone();
        bad.rewards[0] = 1.0;
        assert!(bad.validate().is_err());
        let mut bad = ep.clone();
        bad.outcome = if ep.outcome == Outcome::Goal {
            Outcome::Timeout
        } else {
            Outcome::Goal
        };
        assert!(bad.validate().is_err());
        let mut bad = ep.clone();
        bad.goal = bad.positions[1];
        assert!(bad.validate().is_err());
    }

    #[test]
    fn json_has_the_documented_field_names() {
        let ws = Level::Medium.generate(8);
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut env = Env::in_workspace(&ws, &mut rng).unwrap();
        let ep = run_episode(&mut env, straight_action).unwrap();
        let v: serde_json::Value = serde_json::to_value(&ep).unwrap();
        let obj = v.as_object().unwrap();
        let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "actions",
                "goal",
                "grid",
                "level",
                "outcome",
                "positions",
                "rewards",
                "seed",
                "start"
            ]
        );
        assert_eq!(obj["level"], "medium");
        assert_eq!(obj["grid"].as_array().unwrap().len(), 32);
        assert_eq!(obj["grid"][0].as_str().unwrap().len(), 32);
    }
}
