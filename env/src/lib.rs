//! The point-robot world: a 32×32 occupancy grid, a disk robot of radius 1, sparse rewards,
//! workspace generators per level, and hindsight relabeling.
//!
//! Pure and deterministic given a seed: no tokio, no tonic, no I/O (only [`measure`]'s speed
//! benches read the clock).
//!
//! # Layout
//! - [`grid`]: [`Grid`] (32×32 bit rows, `grid[y][x]`, `Copy`/`Hash`; `to_bytes`/`to_f32` give it
//!   row-major for the CAE encoder), [`Rect`], and the collision rule [`Grid::contact`] (closer
//!   than 1.5 to a blocked cell centre; cells outside the grid are walls) and [`Grid::clearance`].
//! - [`level`]: [`Level`] (`empty`, `train`, `medium`, `easy`, `hard`; `FromStr`/`Display`/serde),
//!   [`Level::generate`]`(seed) -> `[`Workspace`] (grid, rectangles, the fixed start/goal of
//!   `hard`), [`Level::generate_base`] (hard without its passage), [`WorkspaceBuffer`]
//!   (`generate`, `train_test` from distinct seeds, `sample`), and the test episodes as the
//!   report's evaluation drew them: [`TestLevel`] (`generate`, `held_out`, `draw`,
//!   `episodes(n, seed)`) giving [`TestEpisode`]s (easy: goal within ±15; hard: a new passage
//!   per episode, [`level::hard_episode`]).
//! - [`world`]: [`Env`] (`new`, `in_workspace`, `reset(buffer, rng)`, `step(a) ->
//!   Result<`[`Step`]`, `[`EnvError`]`>`, `position`, `goal`, `obs_prefix() -> [f32; 4]`),
//!   [`Outcome`] (`goal`, `collision`, `wall`, `timeout`), the reward and size constants.
//! - [`episode`]: [`Episode`] (the public JSONL schema, `validate`, `transitions`), [`Recorder`]
//!   (for callers that step the env themselves), [`run_episode`]`(env, policy)`, [`Policy`], and
//!   the two straight-line tests `(grid, start, goal) -> bool`: [`sl_box`] (the report's
//!   clearance-box walk) and [`sl_physical`] (the straight policy under the collision rule).
//! - [`relabel`]: [`Strategy`] (`none`, `ct`, `ct+zigzag-filter`, `rp`, `rp+zigzag-filter`, `sl`),
//!   [`relabel()`]`(episode, strategy, rng) -> Result<Episode, `[`Skip`]`>`.
//!
//! - [`sense`]: range readings, [`sense::ray_readings`]`(grid, position, out)`: how far the robot
//!   can move along evenly spaced headings before it would collide (capped at
//!   [`sense::RAY_RANGE`]), the optional part of the observation (`[world] rays`).
//! - [`plan`]: [`plan()`]`(grid, from, goal, max_steps)`, the fewest unit steps to the goal
//!   under the world's rules (A* over real positions): the expert `hwr imitate` clones.
//! - [`measure`]: measurements over many episodes: [`measure::level_stats`],
//!   [`measure::RelabelCounts`], and the speed benches [`measure::bench_env`] and
//!   [`measure::bench_relabel`] (one thread each).
//!
//! Seeding: a workspace is a function of its `u64` seed ([`Level::generate`]); buffers derive
//! their workspace seeds from one `u64`; episodes and relabeling take any `rand::Rng` (the
//! commands use `rand_chacha::ChaCha8Rng`).

pub mod episode;
pub mod grid;
pub mod level;
pub mod measure;
pub mod plan;
pub mod relabel;
pub mod sense;
pub mod world;

pub use episode::{
    Episode, EpisodeError, Policy, Recorder, Transition, random_action, run_episode, sl_box,
    sl_physical, straight_action,
};
pub use grid::{Contact, Grid, GridError, Rect};
pub use level::{
    EASY_GOAL_CAP, Level, StartGoal, TestEpisode, TestLevel, UnknownLevel, Workspace,
    WorkspaceBuffer,
};
pub use plan::plan;
pub use relabel::{Method, Skip, Strategy, UnknownStrategy, relabel};
pub use world::{Env, EnvError, Outcome, Step};
