//! The synchronous heart of an actor: K environments stepped together with one batched policy
//! forward, exploration noise, relabeling of finished episodes, and their transitions gathered
//! into columnar batches for the replay server.

use std::collections::{BTreeMap, HashMap};

use env::{Env, Episode, Recorder, Strategy, WorkspaceBuffer};
use model::Policy;
use proto::replay::TransitionBatch;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::config::{ActorConfig, NoiseMode, RelabeledLatent, WarmupActions};
use crate::latent::Latents;
use crate::{ACT_DIM, ActorError, LATENT_DIM, Observation};

/// The counter in [`ActorStats::skipped`] of relabeled episodes dropped by
/// `actor.relabel_probability`.
pub const SKIP_PROBABILITY: &str = "probability";

/// What the actor did with one finished episode, sent to [`ActorCore::log_episodes`]'s channel
/// after its transitions were appended: for tests that check what reaches the replay server.
#[derive(Clone, Debug)]
pub struct EpisodeRecord {
    pub original: Episode,
    /// Buffer index of the workspace it was played in.
    pub workspace: usize,
    /// The relabeled copy whose transitions were appended, if any.
    pub relabeled: Option<Episode>,
}

/// Counters of one actor.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ActorStats {
    /// Real environment steps.
    pub env_steps: u64,
    pub episodes: u64,
    pub successes: u64,
    /// Episodes by outcome name.
    pub outcomes: BTreeMap<String, u64>,
    pub relabeled: u64,
    /// Failed episodes not relabeled, by reason.
    pub skipped: BTreeMap<String, u64>,
    pub real_transitions: u64,
    pub hindsight_transitions: u64,
    /// Steps taken with random actions because no weights had arrived yet.
    pub random_steps: u64,
    /// Synthetic detour episodes inserted as hindsight (`actor.prefill`); their transitions
    /// are counted in `hindsight_transitions`.
    pub prefilled: u64,
}

/// Synthetic episodes made per [`ActorCore::drain`] while `actor.prefill` lasts, so the
/// pre-fill is spread over the first batches instead of delaying the first one.
pub const PREFILL_PER_DRAIN: usize = 32;

/// K environments of the training buffer, with their recorders.
pub struct ActorCore {
    buffer: WorkspaceBuffer,
    latents: Latents,
    strategy: Strategy,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
    envs: Vec<Env>,
    ws: Vec<usize>,
    recs: Vec<Recorder>,
    observation: Observation,
    obs: Vec<f32>,
    /// Finished episodes not yet turned into transitions, with their buffer index.
    finished: Vec<(Episode, usize)>,
    relabeled_latent: RelabeledLatent,
    relabel_probability: f64,
    /// Synthetic detour episodes still to insert (`actor.prefill`), and their own rng stream,
    /// so the pre-fill changes nothing of the real experience.
    prefill_left: usize,
    prefill_rng: ChaCha8Rng,
    /// `actor.terminal_timeouts`: a time-out's last stored transition is terminal.
    terminal_timeouts: bool,
    /// `actor.noise`, `actor.warmup` and `world.unit_steps = false` (raw steps).
    noise_mode: NoiseMode,
    warmup: WarmupActions,
    raw_steps: bool,
    log: Option<std::sync::mpsc::Sender<EpisodeRecord>>,
    pub stats: ActorStats,
}

impl ActorCore {
    /// `seed` decides every start, goal, exploration draw and relabeling of this actor.
    pub fn new(
        envs: usize,
        sigma: f64,
        strategy: Strategy,
        buffer: WorkspaceBuffer,
        latents: Latents,
        seed: u64,
    ) -> Result<ActorCore, ActorError> {
        if envs == 0 {
            return Err(ActorError::Config(
                "an actor needs at least one environment".into(),
            ));
        }
        let noise = if sigma > 0.0 {
            Some(Normal::new(0.0, sigma).map_err(|e| ActorError::Config(e.to_string()))?)
        } else {
            None
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut all = Vec::with_capacity(envs);
        let mut ws = Vec::with_capacity(envs);
        for _ in 0..envs {
            let (i, w) = buffer.sample(&mut rng);
            all.push(Env::in_workspace(w, &mut rng)?);
            ws.push(i);
        }
        let recs = all.iter().map(Recorder::new).collect();
        Ok(ActorCore {
            buffer,
            latents,
            strategy,
            noise,
            rng,
            envs: all,
            ws,
            recs,
            observation: Observation::REPORT,
            obs: vec![0.0; envs * Observation::REPORT.dim()],
            finished: Vec::new(),
            relabeled_latent: RelabeledLatent::Relabeled,
            relabel_probability: 1.0,
            prefill_left: 0,
            prefill_rng: {
                let mut r = ChaCha8Rng::seed_from_u64(seed);
                r.set_stream(1);
                r
            },
            terminal_timeouts: false,
            noise_mode: NoiseMode::Gaussian,
            warmup: WarmupActions::Unit,
            raw_steps: false,
            log: None,
            stats: ActorStats::default(),
        })
    }

    /// The core `cfg` describes (environments, noise, strategy and the relabeling ablations),
    /// after `cfg.validate()`.
    pub fn from_config(
        cfg: &ActorConfig,
        buffer: WorkspaceBuffer,
        latents: Latents,
        seed: u64,
    ) -> Result<ActorCore, ActorError> {
        cfg.validate().map_err(ActorError::Config)?;
        let mut core = ActorCore::new(cfg.envs, cfg.sigma, cfg.strategy(), buffer, latents, seed)?;
        core.relabeled_latent = cfg.relabeled_latent;
        core.relabel_probability = cfg.relabel_probability;
        core.prefill_left = cfg.prefill;
        core.terminal_timeouts = cfg.terminal_timeouts;
        core.noise_mode = cfg.noise;
        core.warmup = cfg.warmup;
        Ok(core)
    }

    /// With `raw` true, the environments move by the actions as given (`world.unit_steps =
    /// false`, [`env::Env::with_raw_steps`]). Call it before the first step: the current
    /// episodes are recorded again from where they stand, which is their start only then.
    pub fn with_raw_steps(mut self, raw: bool) -> Self {
        self.raw_steps = raw;
        for (e, rec) in self.envs.iter_mut().zip(self.recs.iter_mut()) {
            *e = e.clone().with_raw_steps(raw);
            *rec = Recorder::new(e);
        }
        self
    }

    /// Observes with `observation` from now on (the report's by default).
    pub fn with_observation(mut self, observation: Observation) -> Self {
        self.observation = observation;
        self.obs = vec![0.0; self.envs.len() * observation.dim()];
        self
    }

    /// What the policy observes and the transitions hold.
    pub fn observation(&self) -> Observation {
        self.observation
    }

    /// Sends an [`EpisodeRecord`] of every finished episode to `tx` from now on. A closed
    /// receiver just stops the records.
    pub fn log_episodes(&mut self, tx: std::sync::mpsc::Sender<EpisodeRecord>) {
        self.log = Some(tx);
    }

    pub fn envs(&self) -> usize {
        self.envs.len()
    }

    /// Episodes finished and waiting for [`ActorCore::drain`].
    pub fn pending_episodes(&self) -> usize {
        self.finished.len()
    }

    /// One step of every environment. With `policy`, one batched forward plus N(0, σ) noise;
    /// without (no weights yet), uniformly random unit actions.
    pub fn step(&mut self, policy: Option<&Policy>) -> Result<(), ActorError> {
        let k = self.envs.len();
        let actions: Vec<[f64; 2]> = match policy {
            Some(p) => {
                let (o, d) = (self.observation, self.observation.dim());
                o.check_policy(p.obs_dim()).map_err(ActorError::Config)?;
                for (i, e) in self.envs.iter().enumerate() {
                    let row = &mut self.obs[i * d..(i + 1) * d];
                    o.fill(row, &e.obs_prefix(), e.grid(), self.latents.of(self.ws[i]));
                }
                let out = p.act(&self.obs)?;
                (0..k)
                    .map(|i| {
                        let mut a = [out[i * ACT_DIM] as f64, out[i * ACT_DIM + 1] as f64];
                        if let Some(n) = &self.noise {
                            a[0] += n.sample(&mut self.rng);
                            a[1] += n.sample(&mut self.rng);
                        }
                        if self.noise_mode == NoiseMode::Clip {
                            a = [a[0].clamp(-1.0, 1.0), a[1].clamp(-1.0, 1.0)];
                        }
                        if !self.raw_steps && a[0] * a[0] + a[1] * a[1] < 1e-12 {
                            // Noise cancelled the action exactly: take a random direction.
                            a = env::random_action(&mut self.rng);
                        }
                        a
                    })
                    .collect()
            }
            None => {
                self.stats.random_steps += k as u64;
                (0..k)
                    .map(|_| match self.warmup {
                        WarmupActions::Unit => env::random_action(&mut self.rng),
                        WarmupActions::Box => [
                            self.rng.random_range(-1.0..=1.0),
                            self.rng.random_range(-1.0..=1.0),
                        ],
                    })
                    .collect()
            }
        };
        for (i, a) in actions.into_iter().enumerate() {
            let s = self.envs[i].step(a)?;
            self.recs[i].record(&s);
            self.stats.env_steps += 1;
            if s.outcome.is_some() {
                let (wi, w) = self.buffer.sample(&mut self.rng);
                let fresh = Env::in_workspace(w, &mut self.rng)?.with_raw_steps(self.raw_steps);
                let rec = std::mem::replace(&mut self.recs[i], Recorder::new(&fresh));
                self.envs[i] = fresh;
                let old_ws = std::mem::replace(&mut self.ws[i], wi);
                if let Some(ep) = rec.finish() {
                    self.finished.push((ep, old_ws));
                }
            }
        }
        Ok(())
    }

    /// `actor.relabel_probability`: whether this relabeled episode is kept (one draw from the
    /// actor's rng when p < 1). A dropped one is counted under [`SKIP_PROBABILITY`].
    fn kept_by_probability(&mut self) -> bool {
        if self.relabel_probability >= 1.0 || self.rng.random::<f64>() < self.relabel_probability {
            return true;
        }
        *self
            .stats
            .skipped
            .entry(SKIP_PROBABILITY.to_string())
            .or_default() += 1;
        false
    }

    /// Up to [`PREFILL_PER_DRAIN`] of the synthetic detour episodes `actor.prefill` still owes
    /// ([`env::relabel::prefill::synthetic`], with this strategy's passage width), appended to
    /// `out` as hindsight with their workspaces' latents (one batched encode).
    fn prefill(&mut self, out: &mut TransitionBatch) -> Result<(), ActorError> {
        let n = self.prefill_left.min(PREFILL_PER_DRAIN);
        if n == 0 {
            return Ok(());
        }
        self.prefill_left -= n;
        let half = self.strategy.rp_clear_half;
        let made: Vec<Episode> = (0..n)
            .filter_map(|_| env::relabel::prefill::synthetic(half, &mut self.prefill_rng))
            .collect();
        let grids: Vec<env::Grid> = made.iter().map(|e| e.grid).collect();
        let latents = self.latents.encode(&grids)?;
        for (ep, latent) in made.iter().zip(&latents) {
            push_episode(out, self.observation, ep, latent, true);
            self.stats.hindsight_transitions += ep.len() as u64;
        }
        self.stats.prefilled += made.len() as u64;
        Ok(())
    }

    /// Turns the finished episodes into transitions appended to `out`: each original (real),
    /// then, for a failed one, its relabeled copy (hindsight). New workspaces are encoded in one
    /// batched forward.
    pub fn drain(&mut self, out: &mut TransitionBatch) -> Result<(), ActorError> {
        self.prefill(out)?;
        let finished = std::mem::take(&mut self.finished);
        // Relabeled copies with the index (into `finished`) of their original.
        let mut relabeled: Vec<(Episode, usize)> = Vec::new();
        for (k, (ep, wi)) in finished.iter().enumerate() {
            self.stats.episodes += 1;
            *self
                .stats
                .outcomes
                .entry(ep.outcome.name().to_string())
                .or_default() += 1;
            if ep.is_success() {
                self.stats.successes += 1;
            }
            push_episode(out, self.observation, ep, self.latents.of(*wi), false);
            if self.terminal_timeouts && ep.outcome == env::Outcome::Timeout {
                // The authors' defect 5, for experiments: the last row was this time-out's.
                if let Some(last) = out.terminal.last_mut() {
                    *last = 1.0;
                }
            }
            self.stats.real_transitions += ep.len() as u64;
            if self.strategy.method == env::Method::HerFuture {
                // Goal-only, every episode, in the workspace as flown: its own latent.
                if self.kept_by_probability() {
                    let copies = env::relabel::her_future(ep, self.strategy.her_k, &mut self.rng);
                    for t in &copies {
                        let latent = self.latents.of(*wi);
                        push_transition(out, self.observation, t, &ep.grid, latent, true);
                    }
                    self.stats.relabeled += 1;
                    self.stats.hindsight_transitions += copies.len() as u64;
                }
                continue;
            }
            if ep.is_success() || !self.strategy.relabels_episodes() {
                continue;
            }
            match env::relabel(ep, &self.strategy, &mut self.rng) {
                Ok(_) if !self.kept_by_probability() => {}
                Ok(r) => {
                    self.stats.relabeled += 1;
                    relabeled.push((r, k));
                }
                Err(skip) => {
                    *self
                        .stats
                        .skipped
                        .entry(skip.name().to_string())
                        .or_default() += 1
                }
            }
        }
        // A relabeled episode keeps its original's latent when its grid is unchanged (time-outs
        // and obstacle cuts of `ct`); shifted and random-passage workspaces need a new one
        // (unless the `original` ablation keeps the original's latent for all).
        let originals: HashMap<env::Grid, [f32; LATENT_DIM]> = finished
            .iter()
            .map(|(ep, wi)| (ep.grid, *self.latents.of(*wi)))
            .collect();
        let keep_original = self.relabeled_latent == RelabeledLatent::Original;
        let new_grids: Vec<env::Grid> = relabeled
            .iter()
            .filter(|(r, _)| !keep_original && !originals.contains_key(&r.grid))
            .map(|(r, _)| r.grid)
            .collect();
        let encoded = self.latents.encode(&new_grids)?;
        let mut fresh = encoded.iter();
        for (r, k) in &relabeled {
            let latent = if keep_original {
                *self.latents.of(finished[*k].1)
            } else {
                match originals.get(&r.grid) {
                    Some(l) => *l,
                    None => *fresh.next().ok_or_else(|| {
                        ActorError::Config("encoder returned too few latents".into())
                    })?,
                }
            };
            push_episode(out, self.observation, r, &latent, true);
            self.stats.hindsight_transitions += r.len() as u64;
        }
        if let Some(tx) = &self.log {
            let mut relabeled = relabeled.into_iter().peekable();
            for (k, (ep, wi)) in finished.into_iter().enumerate() {
                let copy = relabeled.next_if(|(_, j)| *j == k).map(|(r, _)| r);
                let record = EpisodeRecord {
                    original: ep,
                    workspace: wi,
                    relabeled: copy,
                };
                if tx.send(record).is_err() {
                    self.log = None;
                    break;
                }
            }
        }
        Ok(())
    }
}

/// Appends an episode's transitions, observed in its own grid with `latent`, to `out`.
pub fn push_episode(
    out: &mut TransitionBatch,
    observation: Observation,
    ep: &Episode,
    latent: &[f32; LATENT_DIM],
    hindsight: bool,
) {
    for t in ep.transitions() {
        push_transition(out, observation, &t, &ep.grid, latent, hindsight);
    }
}

/// Appends one transition, observed in `grid` with `latent`, to `out` (whose `obs_dim` is
/// `observation.dim()`).
pub fn push_transition(
    out: &mut TransitionBatch,
    observation: Observation,
    t: &env::Transition,
    grid: &env::Grid,
    latent: &[f32; LATENT_DIM],
    hindsight: bool,
) {
    debug_assert_eq!(out.obs_dim, observation.dim());
    observation.push(&mut out.obs, &t.obs, grid, latent);
    out.action.extend_from_slice(&t.action);
    out.reward.push(t.reward);
    observation.push(&mut out.next_obs, &t.next_obs, grid, latent);
    out.terminal.push(if t.terminal { 1.0 } else { 0.0 });
    out.hindsight.push(hindsight);
}

/// An empty batch of `observation`'s rows and this system's actions.
pub fn empty_batch(observation: Observation, rows: usize) -> TransitionBatch {
    TransitionBatch::with_capacity(observation.dim(), ACT_DIM, rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::OBS_DIM;

    fn latents(buffer: &WorkspaceBuffer) -> Latents {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/cae.safetensors");
        Latents::for_buffer(crate::latent::load_encoder(&path).unwrap(), buffer).unwrap()
    }

    fn run(strategy: &str, seed: u64, steps: usize) -> (TransitionBatch, ActorStats) {
        run_with(strategy, seed, steps, 0)
    }

    fn run_with(
        strategy: &str,
        seed: u64,
        steps: usize,
        prefill: usize,
    ) -> (TransitionBatch, ActorStats) {
        let buffer = WorkspaceBuffer::generate(env::Level::Medium, 10, 3);
        let lat = latents(&buffer);
        let cfg = ActorConfig {
            envs: 4,
            sigma: 0.1,
            strategy: strategy.parse().unwrap(),
            prefill,
            ..ActorConfig::default()
        };
        let mut core = ActorCore::from_config(&cfg, buffer, lat, seed).unwrap();
        let mut out = empty_batch(core.observation(), 0);
        for _ in 0..steps {
            core.step(None).unwrap();
            core.drain(&mut out).unwrap();
        }
        (out, core.stats.clone())
    }

    #[test]
    fn transitions_are_valid_and_flagged_real_or_hindsight() {
        let (out, stats) = run("ct", 1, 300);
        out.validate().expect("a valid batch");
        assert_eq!(out.obs_dim, OBS_DIM);
        assert_eq!(
            out.len() as u64,
            stats.real_transitions + stats.hindsight_transitions
        );
        assert_eq!(out.real_count() as u64, stats.real_transitions);
        assert!(
            stats.relabeled > 0 && stats.hindsight_transitions > 0,
            "{stats:?}"
        );
        assert_eq!(stats.random_steps, 4 * 300);
        // Only episode ends are terminal; every relabeled episode ends in a goal (+8, terminal).
        let terminal_rewards: Vec<f32> = (0..out.len())
            .filter(|&i| out.terminal[i] == 1.0 && out.hindsight[i])
            .map(|i| out.reward[i])
            .collect();
        assert_eq!(terminal_rewards.len() as u64, stats.relabeled);
        assert!(
            terminal_rewards
                .iter()
                .all(|&r| r == env::world::REWARD_GOAL)
        );
        // Latents are appended to obs and next_obs alike.
        for i in 0..out.len() {
            let (o, n) = (
                &out.obs[i * OBS_DIM..(i + 1) * OBS_DIM],
                &out.next_obs[i * OBS_DIM..(i + 1) * OBS_DIM],
            );
            assert_eq!(o[4..], n[4..]);
        }
    }

    /// With range readings, every stored row (real or relabeled, obs and next_obs) reads the
    /// workspace of its own episode: a relabeled episode's rows read its relabeled grid.
    #[test]
    fn with_rays_every_row_reads_its_own_episodes_workspace() {
        let buffer = WorkspaceBuffer::generate(env::Level::Medium, 10, 3);
        let lat = latents(&buffer);
        let cfg = ActorConfig {
            envs: 4,
            sigma: 0.1,
            strategy: "rp".parse().unwrap(),
            ..ActorConfig::default()
        };
        let o = Observation::with_rays(8);
        let d = o.dim();
        let mut core = ActorCore::from_config(&cfg, buffer, lat, 5)
            .unwrap()
            .with_observation(o);
        let (tx, rx) = std::sync::mpsc::channel();
        core.log_episodes(tx);
        let mut new_grids = 0;
        for _ in 0..200 {
            core.step(None).unwrap();
            let mut out = empty_batch(o, 0);
            core.drain(&mut out).unwrap();
            assert_eq!(out.obs_dim, d);
            if !out.is_empty() {
                out.validate().expect("a valid batch");
            }
            // Rows come in drain order: every original, then the relabeled copies.
            let records: Vec<EpisodeRecord> = rx.try_iter().collect();
            let originals = records.iter().map(|r| &r.original);
            let copies = records.iter().filter_map(|r| r.relabeled.as_ref());
            let grids: Vec<env::Grid> = originals
                .chain(copies)
                .flat_map(|e| std::iter::repeat_n(e.grid, e.len()))
                .collect();
            assert_eq!(grids.len(), out.len());
            for (i, g) in grids.iter().enumerate() {
                for rows in [&out.obs, &out.next_obs] {
                    let row = &rows[i * d..(i + 1) * d];
                    let mut want = [0f32; 8];
                    let p = env::world::unscale_position([row[0], row[1]]);
                    env::sense::ray_readings(g, p, &mut want);
                    assert_eq!(&row[OBS_DIM..], &want[..], "row {i}");
                }
            }
            new_grids += records
                .iter()
                .filter(|r| {
                    r.relabeled
                        .as_ref()
                        .is_some_and(|e| e.grid != r.original.grid)
                })
                .count();
        }
        assert!(new_grids > 0, "rp built new workspaces");
        // A policy for another observation is refused with a clear error.
        let ddpg = model::Ddpg::new(
            model::DdpgConfig {
                obs_dim: OBS_DIM,
                act_dim: ACT_DIM,
                hidden: vec![8],
                ..model::DdpgConfig::default()
            },
            model::Device::Cpu,
        )
        .unwrap();
        let policy = ddpg.policy(model::Device::Cpu).unwrap();
        let e = core.step(Some(&policy)).unwrap_err().to_string();
        assert!(e.contains("takes 20") && e.contains("has 28"), "{e}");
    }

    /// `actor.terminal_timeouts` (defect 5, for experiments) makes every time-out's last real
    /// transition terminal; by default a time-out is not terminal.
    #[test]
    fn terminal_timeouts_end_every_real_episode_in_a_terminal_row() {
        let run = |terminal_timeouts| {
            let buffer = WorkspaceBuffer::generate(env::Level::Empty, 4, 3);
            let lat = latents(&buffer);
            let cfg = ActorConfig {
                envs: 4,
                strategy: "none".parse().unwrap(),
                terminal_timeouts,
                ..ActorConfig::default()
            };
            let mut core = ActorCore::from_config(&cfg, buffer, lat, 5).unwrap();
            let mut out = empty_batch(core.observation(), 0);
            for _ in 0..400 {
                core.step(None).unwrap();
                core.drain(&mut out).unwrap();
            }
            let terminal = out.terminal.iter().filter(|&&t| t == 1.0).count() as u64;
            (terminal, core.stats.clone())
        };
        let (truncated, stats) = run(false);
        let timeouts = stats.outcomes.get("timeout").copied().unwrap_or(0);
        assert!(
            timeouts > 0,
            "random steps in the empty workspace time out: {stats:?}"
        );
        assert_eq!(truncated, stats.episodes - timeouts, "{stats:?}");
        let (terminal, stats) = run(true);
        assert_eq!(terminal, stats.episodes, "{stats:?}");
    }

    /// The authors' exploration (`actor.warmup = "box"`, `actor.noise = "clip"`) in their world
    /// (raw steps): the actions vary in length, stay in [−1, 1]², are the steps taken, and are
    /// what the transitions store; relabeled copies replay under the same rule.
    #[test]
    fn box_warmup_clipped_noise_and_raw_steps_store_the_applied_actions() {
        let buffer = WorkspaceBuffer::generate(env::Level::Medium, 10, 3);
        let lat = latents(&buffer);
        let cfg = ActorConfig {
            envs: 4,
            sigma: 0.6,
            strategy: "ct".parse().unwrap(),
            noise: NoiseMode::Clip,
            warmup: WarmupActions::Box,
            ..ActorConfig::default()
        };
        let ddpg = model::Ddpg::new(
            model::DdpgConfig {
                hidden: vec![8],
                ..model::DdpgConfig::default()
            },
            model::Device::Cpu,
        )
        .unwrap();
        let policy = ddpg.policy(model::Device::Cpu).unwrap();
        for with_policy in [false, true] {
            let mut core = ActorCore::from_config(&cfg, buffer.clone(), lat.clone(), 3)
                .unwrap()
                .with_raw_steps(true);
            let (tx, rx) = std::sync::mpsc::channel();
            core.log_episodes(tx);
            let mut out = empty_batch(core.observation(), 0);
            for _ in 0..300 {
                core.step(with_policy.then_some(&policy)).unwrap();
                core.drain(&mut out).unwrap();
            }
            let records: Vec<EpisodeRecord> = rx.try_iter().collect();
            assert!(records.iter().any(|r| r.relabeled.is_some()));
            let mut lengths = Vec::new();
            for r in &records {
                for e in std::iter::once(&r.original).chain(&r.relabeled) {
                    assert!(e.raw_steps);
                    e.validate().expect("replays under raw steps");
                    for (k, a) in e.actions.iter().enumerate() {
                        assert!(a[0].abs() <= 1.0 && a[1].abs() <= 1.0, "{a:?}");
                        let (p, q) = (e.positions[k], e.positions[k + 1]);
                        // The step moved by the action (positions are sums of f64s).
                        let d = [q[0] - p[0], q[1] - p[1]];
                        assert!(
                            (d[0] - a[0]).abs() < 1e-9 && (d[1] - a[1]).abs() < 1e-9,
                            "step {k}"
                        );
                    }
                    if e.strategy.is_none() {
                        lengths.extend(e.actions.iter().map(|a| a[0].hypot(a[1])));
                    }
                }
            }
            // Not unit steps: box draws are 0 to √2 long; noisy clipped ones about 1 ± σ.
            assert!(lengths.iter().any(|&l| l < 0.7), "{with_policy}");
            assert!(lengths.iter().any(|&l| l > 1.2), "{with_policy}");
            // The stored actions are the applied ones, in the originals' order.
            let real: Vec<f32> = (0..out.len())
                .filter(|&i| !out.hindsight[i])
                .flat_map(|i| [out.action[2 * i], out.action[2 * i + 1]])
                .collect();
            let applied: Vec<f32> = records
                .iter()
                .flat_map(|r| {
                    r.original
                        .actions
                        .iter()
                        .flat_map(|a| [a[0] as f32, a[1] as f32])
                })
                .collect();
            assert_eq!(real, applied);
        }
        // Ours (the defaults): warm-up actions and steps have unit length.
        let mut core = ActorCore::from_config(
            &ActorConfig {
                envs: 4,
                ..ActorConfig::default()
            },
            buffer,
            lat,
            3,
        )
        .unwrap();
        let mut out = empty_batch(core.observation(), 0);
        for _ in 0..100 {
            core.step(None).unwrap();
            core.drain(&mut out).unwrap();
        }
        for a in out.action.chunks(2) {
            assert!((a[0].hypot(a[1]) - 1.0).abs() < 1e-5, "{a:?}");
        }
    }

    /// The default path, pinned: a default core (4 environments, `rp`), 150 warm-up steps, then
    /// 100 with a fixed small policy. The authors' settings (`noise`, `warmup`, raw steps) must
    /// not move it unless set. Pinned when the world became the authors' (issue 30); a change
    /// to the world's rules or the actor's draws moves it, and must restate it.
    #[test]
    fn the_default_transitions_are_pinned() {
        let buffer = WorkspaceBuffer::generate(env::Level::Medium, 10, 3);
        let lat = latents(&buffer);
        let cfg = ActorConfig {
            envs: 4,
            ..ActorConfig::default()
        };
        let ddpg = model::Ddpg::new(
            model::DdpgConfig {
                hidden: vec![8],
                seed: 5,
                ..model::DdpgConfig::default()
            },
            model::Device::Cpu,
        )
        .unwrap();
        let policy = ddpg.policy(model::Device::Cpu).unwrap();
        let mut core = ActorCore::from_config(&cfg, buffer, lat, 7).unwrap();
        let mut out = empty_batch(core.observation(), 0);
        for i in 0..250 {
            core.step((i >= 150).then_some(&policy)).unwrap();
            core.drain(&mut out).unwrap();
        }
        let sum = |v: &[f32]| v.iter().map(|x| *x as f64).sum::<f64>();
        let digest = [
            out.len() as f64,
            sum(&out.obs),
            sum(&out.action),
            sum(&out.reward),
            sum(&out.next_obs),
        ];
        println!("pinned: {digest:?}");
        let want: [f64; 5] = [
            1651.0,
            234.5121533879137,
            857.9530584662716,
            12.460002090781927,
            289.8639635750151,
        ];
        for (g, w) in digest.iter().zip(want) {
            assert!(
                (g - w).abs() < 1e-6 * w.abs().max(1.0),
                "digest {digest:?}, pinned {want:?}"
            );
        }
    }

    #[test]
    fn same_seed_same_transitions_and_none_relabels_nothing() {
        let (a, _) = run("rp", 7, 120);
        let (b, _) = run("rp", 7, 120);
        assert_eq!(a, b);
        let (c, stats) = run("none", 7, 120);
        assert_eq!(stats.hindsight_transitions, 0);
        assert!(c.hindsight.iter().all(|h| !h));
    }

    #[test]
    fn her_future_relabels_every_episode_goal_only_with_its_own_latent() {
        let (out, stats) = run("her-future", 2, 300);
        out.validate().expect("a valid batch");
        assert_eq!(
            stats.relabeled, stats.episodes,
            "every episode, successes too"
        );
        assert!(stats.skipped.is_empty(), "{:?}", stats.skipped);
        let h = stats.hindsight_transitions;
        // Up to 4 copies per real transition, fewer where a draw was already at its goal.
        assert!(h <= 4 * stats.real_transitions && h > 2 * stats.real_transitions);
        assert_eq!(out.len() as u64, stats.real_transitions + h);
        // Each copy is a real transition with another goal: same position, action and latent
        // as some real row.
        let key = |i: usize| {
            let o = &out.obs[i * OBS_DIM..(i + 1) * OBS_DIM];
            let mut k: Vec<u32> = o[..2].iter().chain(&o[4..]).map(|v| v.to_bits()).collect();
            k.extend(
                out.action[i * ACT_DIM..(i + 1) * ACT_DIM]
                    .iter()
                    .map(|v| v.to_bits()),
            );
            k
        };
        let real: std::collections::HashSet<Vec<u32>> = (0..out.len())
            .filter(|&i| !out.hindsight[i])
            .map(key)
            .collect();
        assert!(
            (0..out.len())
                .filter(|&i| out.hindsight[i])
                .all(|i| real.contains(&key(i)))
        );
        let goals = (0..out.len())
            .filter(|&i| out.hindsight[i] && out.reward[i] == env::world::REWARD_GOAL)
            .count();
        assert!(goals as u64 > stats.real_transitions / 4, "{goals}");
    }

    #[test]
    fn prefill_inserts_synthetic_detours_as_hindsight_only() {
        let (plain, base) = run_with("ct", 4, 100, 0);
        let (out, stats) = run_with("ct", 4, 100, 50);
        out.validate().expect("a valid batch");
        assert_eq!(stats.prefilled, 50);
        // The real experience is unchanged (the pre-fill has its own rng stream); it only adds
        // hindsight rows.
        assert_eq!(stats.env_steps, base.env_steps);
        assert_eq!(stats.real_transitions, base.real_transitions);
        assert_eq!(stats.relabeled, base.relabeled);
        let real = |b: &TransitionBatch| -> Vec<f32> {
            (0..b.len())
                .filter(|&i| !b.hindsight[i])
                .map(|i| b.reward[i])
                .collect()
        };
        assert_eq!(real(&out), real(&plain));
        assert!(stats.hindsight_transitions > base.hindsight_transitions + 50 * 5);
        let extra_goals = (0..out.len())
            .filter(|&i| out.hindsight[i] && out.terminal[i] == 1.0)
            .count() as u64;
        assert_eq!(extra_goals, stats.relabeled + 50);
        // Bad input: a pre-fill beyond the bound is refused.
        let cfg = ActorConfig {
            prefill: crate::config::MAX_PREFILL + 1,
            ..ActorConfig::default()
        };
        assert!(cfg.validate().unwrap_err().contains("actor.prefill"));
    }
}
