//! Actor, evaluator and world settings. Every field has a default and a TOML twin.

use env::{Level, Strategy};
use serde::{Deserialize, Serialize};

/// Which workspaces the agent trains and is tested on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// Level of the training buffer (the report trains on `medium`).
    pub train_level: Level,
    /// Workspaces per buffer (training and test buffers alike).
    pub buffer_size: usize,
    /// Seed of the workspace buffers. The test buffer of every level comes from the same seed,
    /// from seeds distinct from the training buffer's.
    pub buffer_seed: u64,
    /// Easy test episodes draw the goal within ± this many cells of the start on each axis, as
    /// the report's evaluation did; 0 turns the cap off. Other levels and training episodes are
    /// never capped.
    pub easy_test_goal_cap: f64,
    /// Range readings appended to the observation (`env::sense`): how far the robot can move
    /// along this many evenly spaced headings before it would collide, up to 10 cells. 0 (the
    /// default) is the report's observation: position, goal and the CAE latent. The networks'
    /// `ddpg.obs_dim` and the replay table's `obs_dim` must be 20 + rays.
    pub rays: usize,
    /// true (the default, ours): the world makes every action a unit step, a/‖a‖. false: the
    /// authors' world, where an action moves the robot as given, each component clipped to
    /// [−1, 1] (`env::Env::with_raw_steps`); the stored action is the one applied. Training
    /// episodes only: the evaluator's policy outputs unit vectors either way.
    pub unit_steps: bool,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            train_level: Level::Medium,
            buffer_size: 100,
            buffer_seed: 0,
            easy_test_goal_cap: env::EASY_GOAL_CAP,
            rays: 0,
            unit_steps: true,
        }
    }
}

impl WorldConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.buffer_size == 0 {
            return Err("world.buffer_size must be at least 1".into());
        }
        let cap = self.easy_test_goal_cap;
        if !(cap.is_finite() && (cap == 0.0 || cap >= 1.0)) {
            return Err(format!(
                "world.easy_test_goal_cap must be 0 (no cap) or at least 1 cell, got {cap}"
            ));
        }
        if self.rays > env::sense::MAX_RAYS {
            return Err(format!(
                "world.rays must be at most {}, got {}",
                env::sense::MAX_RAYS,
                self.rays
            ));
        }
        Ok(())
    }

    /// What the agent observes in this world.
    pub fn observation(&self) -> crate::Observation {
        crate::Observation::with_rays(self.rays)
    }

    /// The training buffer.
    pub fn train_buffer(&self) -> env::WorkspaceBuffer {
        env::WorkspaceBuffer::train_test(self.train_level, self.buffer_size, self.buffer_seed).0
    }

    /// The test episodes of `level`: bases unseen by the training buffer, drawn as the report's
    /// evaluation drew them (easy: the goal cap; hard: a new passage per episode).
    pub fn test_level(&self, level: Level) -> env::TestLevel {
        env::TestLevel::held_out(
            level,
            self.buffer_size,
            self.buffer_seed,
            self.goal_cap(level),
        )
    }

    /// Test episodes drawn as [`WorldConfig::test_level`]'s on the training buffer's workspaces
    /// (the train level's), for telling overfitting to those workspaces from not learning.
    pub fn training_workspaces_level(&self) -> env::TestLevel {
        let level = self.train_level;
        env::TestLevel::on_training_workspaces(
            level,
            self.buffer_size,
            self.buffer_seed,
            self.goal_cap(level),
        )
    }

    fn goal_cap(&self, level: Level) -> Option<f64> {
        (level == Level::Easy && self.easy_test_goal_cap > 0.0).then_some(self.easy_test_goal_cap)
    }
}

/// The largest `actor.prefill`: about 20 million synthetic transitions, far beyond any replay.
pub const MAX_PREFILL: usize = 1_000_000;

/// One actor process (or task).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// Environments per actor, stepped together with one batched policy forward.
    pub envs: usize,
    /// Exploration: Gaussian noise N(0, σ) on each action component (see `noise`).
    pub sigma: f64,
    /// What follows the noise: `gaussian` (ours) leaves the noisy action to the world, which
    /// normalises it with unit steps; `clip` (the authors') clips each component to [−1, 1],
    /// not normalised again (with `world.unit_steps = false` that is the step taken).
    pub noise: NoiseMode,
    /// Actions before the first weights arrive (the replay server's warm-up): `unit` (ours),
    /// unit vectors in uniformly random directions; `box` (the authors'), uniform in the box
    /// [−1, 1]², lengths 0 to √2.
    pub warmup: WarmupActions,
    /// Relabeling. The report's: `none`, `ct`, `ct+zigzag-filter`, `rp`, `rp+zigzag-filter`,
    /// `sl`. Ours: `rp+block` (an obstacle across the straight line, clear of the path), `bend`
    /// and `bend+block` (a section of the path bent into an arc first), each also with
    /// `+zigzag-filter`; `her-future` (standard HER: 4 goals per transition from later
    /// positions, every episode, workspace as flown).
    pub strategy: Strategy,
    /// Radians; the zig-zag filter skips episodes whose mean turn angle exceeds it.
    pub zigzag_threshold: f64,
    /// Replay table to insert into.
    pub table: String,
    /// Send a batch once this many transitions are pending.
    pub flush_transitions: usize,
    /// Batches sent ahead of their acknowledgements.
    pub insert_window: usize,
    /// The longest one batch may wait on the replay server's rate limiter before the actor
    /// retries it.
    pub insert_timeout_ms: u64,
    /// Stop after this many real environment steps; 0 = run until stopped.
    pub max_env_steps: u64,
    /// Ablation: the latent that relabeled transitions carry. `relabeled` (the report's and the
    /// default): the CAE latent of the relabeled workspace (shifted by `ct`/`rp` after a wall
    /// hit, new for every `rp` episode). `original`: the latent of the workspace the episode was
    /// played in, as if only the goal (and start) had moved.
    pub relabeled_latent: RelabeledLatent,
    /// Ablation: `rp` clears a `rp_clear × rp_clear` square (odd, 5..=31) around every path
    /// position; 7 is the report's. 5 is the narrowest that keeps the path collision-free.
    pub rp_clear: u32,
    /// Ablation: each relabeled episode is stored with this probability (0 < p <= 1; 1 = every
    /// relabeled episode, the report's). With p < 1 one extra draw per relabeled episode comes
    /// from the actor's rng.
    pub relabel_probability: f64,
    /// Synthetic detour episodes this actor inserts as hindsight at its start (a few per batch
    /// until done): smooth bent paths in the empty workspace with a passage and an obstacle
    /// that blocks the straight line (`env::relabel::prefill::synthetic`). Counted as hindsight,
    /// never as real steps, so the rate limiter is unchanged. Each actor process inserts its
    /// own, again after a restart. 0 (the default) = none.
    pub prefill: usize,
    /// Experiment only: store a time-out's last transition as terminal (no bootstrap), as the
    /// authors' code did (defect 5 in `../shared/paper/NOTES.md`). `false`, the default: a
    /// time-out is a truncation, and the learner bootstraps through it.
    pub terminal_timeouts: bool,
}

/// What follows the exploration noise (see [`ActorConfig::noise`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseMode {
    /// The noisy action as it is (the world normalises it with unit steps).
    #[default]
    Gaussian,
    /// Each component clipped to [−1, 1], as the authors' trainer did.
    Clip,
}

/// The actions before the first weights (see [`ActorConfig::warmup`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarmupActions {
    /// Unit vectors in uniformly random directions.
    #[default]
    Unit,
    /// Uniform in the box [−1, 1]², as the authors' trainer drew them.
    Box,
}

/// Which latent a relabeled transition carries (see [`ActorConfig::relabeled_latent`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RelabeledLatent {
    /// The CAE latent of the relabeled workspace.
    #[default]
    Relabeled,
    /// The latent of the original episode's workspace.
    Original,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            envs: 16,
            sigma: 0.1,
            noise: NoiseMode::Gaussian,
            warmup: WarmupActions::Unit,
            strategy: "rp".parse().expect("a built-in strategy name"),
            zigzag_threshold: env::relabel::DEFAULT_ZIGZAG_THRESHOLD,
            table: "transitions".into(),
            flush_transitions: 512,
            insert_window: 4,
            insert_timeout_ms: 10_000,
            max_env_steps: 0,
            relabeled_latent: RelabeledLatent::Relabeled,
            rp_clear: 2 * env::relabel::RP_CLEAR_HALF as u32 + 1,
            relabel_probability: 1.0,
            prefill: 0,
            terminal_timeouts: false,
        }
    }
}

impl ActorConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.envs == 0 || self.envs > 4096 {
            return Err(format!("actor.envs must be in 1..=4096, got {}", self.envs));
        }
        if !valid_sigma(self.sigma) {
            return Err(format!(
                "actor.sigma must be finite and >= 0, got {}",
                self.sigma
            ));
        }
        if !(self.zigzag_threshold.is_finite() && self.zigzag_threshold > 0.0) {
            return Err(format!(
                "actor.zigzag_threshold must be a positive angle in radians, got {}",
                self.zigzag_threshold
            ));
        }
        if self.table.is_empty() {
            return Err("actor.table must not be empty".into());
        }
        if self.flush_transitions == 0 {
            return Err("actor.flush_transitions must be at least 1".into());
        }
        if self.insert_window == 0 {
            return Err("actor.insert_window must be at least 1".into());
        }
        if self.insert_timeout_ms == 0 {
            return Err("actor.insert_timeout_ms must be at least 1".into());
        }
        let min_clear = 2 * env::relabel::RP_CLEAR_HALF_MIN as u32 + 1;
        if self.rp_clear.is_multiple_of(2)
            || !(min_clear..=env::grid::SIZE as u32).contains(&self.rp_clear)
        {
            return Err(format!(
                "actor.rp_clear must be odd and in {min_clear}..={} (a square centred on a cell; \
                 below {min_clear} the path itself collides), got {}",
                env::grid::SIZE,
                self.rp_clear
            ));
        }
        if !(self.relabel_probability > 0.0 && self.relabel_probability <= 1.0) {
            return Err(format!(
                "actor.relabel_probability must be in (0, 1], got {}",
                self.relabel_probability
            ));
        }
        if self.prefill > MAX_PREFILL {
            return Err(format!(
                "actor.prefill must be at most {MAX_PREFILL} episodes, got {}",
                self.prefill
            ));
        }
        Ok(())
    }

    /// What tables and figures call this actor's relabeling: the strategy's name, plus
    /// `+prefill` when synthetic detour episodes are pre-filled.
    pub fn relabeling_label(&self) -> String {
        if self.prefill > 0 {
            format!("{}+prefill", self.strategy.name())
        } else {
            self.strategy.name().to_string()
        }
    }

    /// The strategy with the configured zig-zag threshold and `rp` corridor.
    pub fn strategy(&self) -> Strategy {
        self.strategy
            .with_zigzag_threshold(self.zigzag_threshold)
            .with_rp_clear_half((self.rp_clear / 2) as i32)
    }
}

/// The evaluator.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Episodes per level in the final evaluation (the report: 1000).
    pub episodes: usize,
    /// Episodes per level in the evaluations during training (the learning curve).
    pub curve_episodes: usize,
    /// Levels evaluated; `empty` only when asked.
    pub levels: Vec<env::Level>,
    /// Re-evaluate whenever the weights advance by this many learner updates; 0 = final only.
    pub every_updates: u64,
    /// Environments stepped together (one batched forward per step).
    pub parallel_envs: usize,
    /// Seed of the evaluation episodes' starts and goals (the same episodes every time).
    pub seed: u64,
    /// The authors' test loop (their sixth defect, `docs/levels.md`): from the second step on,
    /// the policy acts on the position of one step earlier. The report's tables were measured
    /// this way. Off by default: the policy sees its true position, as in training.
    pub stale_position: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            episodes: 1000,
            curve_episodes: 200,
            levels: vec![Level::Easy, Level::Medium, Level::Hard],
            every_updates: 20_000,
            parallel_envs: 250,
            seed: 12_345,
            stale_position: false,
        }
    }
}

impl EvalConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.episodes == 0 || self.curve_episodes == 0 {
            return Err("eval.episodes and eval.curve_episodes must be at least 1".into());
        }
        if self.levels.is_empty() {
            return Err("eval.levels must name at least one level".into());
        }
        if self.parallel_envs == 0 {
            return Err("eval.parallel_envs must be at least 1".into());
        }
        Ok(())
    }
}

/// A Gaussian action-noise σ is usable: finite and >= 0 (0: none). The one check behind
/// `actor.sigma`, the evaluation's noise and `hwr evaluate --sigma`.
pub fn valid_sigma(sigma: f64) -> bool {
    sigma.is_finite() && sigma >= 0.0
}
