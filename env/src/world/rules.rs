//! The world's rules, without an episode: the sizes and rewards, how an episode ends
//! ([`Outcome`]) and the world's errors ([`EnvError`]), the goal rule ([`reached`]), the step an
//! action takes ([`unit_action`], [`raw_action`], [`step_of`]) and a path of actions replayed in
//! a grid ([`trace`]), and the observation's scaling. [`super::Env`] steps by them; the level
//! generators draw starts and goals by them (so this file is below both).

use serde::{Deserialize, Serialize};

use crate::grid::Grid;

/// Robot radius; the goal is reached when ‖p − g‖ ≤ this.
pub const RADIUS: f64 = 1.0;
/// Steps after which an episode is truncated.
pub const MAX_STEPS: u32 = 50;
pub const REWARD_GOAL: f32 = 8.0;
pub const REWARD_COLLISION: f32 = -7.0;
pub const REWARD_STEP: f32 = -0.06;
/// An action shorter than this is an error, not a step.
pub const MIN_ACTION_NORM: f64 = 1e-6;

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    /// Reached the goal (terminal).
    Goal,
    /// Closer than 1.5 to an obstacle cell inside the grid (terminal).
    Collision,
    /// Closer than 1.5 to a cell outside the grid (terminal).
    Wall,
    /// 50 steps without goal or collision (truncated, not terminal).
    Timeout,
}

impl Outcome {
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Goal => "goal",
            Outcome::Collision => "collision",
            Outcome::Wall => "wall",
            Outcome::Timeout => "timeout",
        }
    }

    /// Goal, collision and wall end the episode as terminal states; a time-out does not.
    pub fn is_terminal(self) -> bool {
        !matches!(self, Outcome::Timeout)
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Errors of the world.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("action [{0}, {1}] has norm below 1e-6; an action must have a direction")]
    ZeroAction(f64, f64),
    #[error("action [{0}, {1}] is not finite")]
    NonFiniteAction(f64, f64),
    #[error("the episode is over; reset before stepping again")]
    EpisodeOver,
    #[error("start {0:?} is in collision")]
    StartInCollision([f64; 2]),
    #[error("goal {goal:?} is already reached at start {start:?}")]
    GoalAtStart { start: [f64; 2], goal: [f64; 2] },
    #[error("position {0:?} is not finite")]
    NonFinitePosition([f64; 2]),
    #[error("the workspace has no room for a start and a goal")]
    NoStartGoal,
    #[error("the workspace buffer is empty")]
    EmptyBuffer,
}

/// Whether the goal counts as reached from `p`: ‖p − g‖ ≤ 1.
#[inline]
pub fn reached(p: [f64; 2], g: [f64; 2]) -> bool {
    let dx = p[0] - g[0];
    let dy = p[1] - g[1];
    dx * dx + dy * dy <= RADIUS * RADIUS
}

/// The unit step for action `a`: a/‖a‖. An action already of unit length (within 1e-12 in
/// ‖a‖²) is taken as it is, so replaying stored unit actions reproduces positions bit for bit.
#[inline]
pub fn unit_action(a: [f64; 2]) -> Result<[f64; 2], EnvError> {
    let [ax, ay] = a;
    if !(ax.is_finite() && ay.is_finite()) {
        return Err(EnvError::NonFiniteAction(ax, ay));
    }
    let n2 = ax * ax + ay * ay;
    if (n2 - 1.0).abs() <= 1e-12 {
        return Ok(a);
    }
    let n = n2.sqrt();
    if n < MIN_ACTION_NORM {
        return Err(EnvError::ZeroAction(ax, ay));
    }
    Ok([ax / n, ay / n])
}

/// The raw step for action `a` (the authors' world): `a` itself, each component clipped to
/// [−1, 1] (their action space). Any finite action moves, a zero one by nothing.
#[inline]
pub fn raw_action(a: [f64; 2]) -> Result<[f64; 2], EnvError> {
    let [ax, ay] = a;
    if !(ax.is_finite() && ay.is_finite()) {
        return Err(EnvError::NonFiniteAction(ax, ay));
    }
    Ok([ax.clamp(-1.0, 1.0), ay.clamp(-1.0, 1.0)])
}

/// The step action `a` takes: [`raw_action`] with raw steps, else [`unit_action`]. The one rule
/// behind [`Env::step`] and every replay of recorded actions.
#[inline]
pub fn step_of(a: [f64; 2], raw_steps: bool) -> Result<[f64; 2], EnvError> {
    if raw_steps {
        raw_action(a)
    } else {
        unit_action(a)
    }
}

/// Positions scaled to [−1, 1]: p·2/31 − 1.
#[inline]
pub fn scale_position(p: [f64; 2]) -> [f32; 2] {
    [
        (p[0] * 2.0 / 31.0 - 1.0) as f32,
        (p[1] * 2.0 / 31.0 - 1.0) as f32,
    ]
}

/// The position a scaled one stands for: the inverse of [`scale_position`] (up to its rounding
/// to f32).
#[inline]
pub fn unscale_position(s: [f32; 2]) -> [f64; 2] {
    [
        (s[0] as f64 + 1.0) * 31.0 / 2.0,
        (s[1] as f64 + 1.0) * 31.0 / 2.0,
    ]
}

/// Positions from `start` under `actions` in `grid` (start first), or `None` if any collides;
/// actions are taken as the world takes them (unit steps, or raw ones: [`step_of`]).
pub(crate) fn trace(
    grid: &Grid,
    start: [f64; 2],
    actions: &[[f64; 2]],
    raw_steps: bool,
) -> Option<Vec<[f64; 2]>> {
    if grid.contact(start).is_some() {
        return None;
    }
    let mut out = Vec::with_capacity(actions.len() + 1);
    out.push(start);
    let mut p = start;
    for a in actions {
        let u = step_of(*a, raw_steps).ok()?;
        p = [p[0] + u[0], p[1] + u[1]];
        if grid.contact(p).is_some() {
            return None;
        }
        out.push(p);
    }
    Some(out)
}
