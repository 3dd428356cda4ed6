//! How far the agent's observation can take it: behaviour cloning of the planner.
//!
//! The agent sees its position, the goal and the workspace's 16 CAE numbers (and, with
//! `[world] rays`, range readings: [`Observation`]). Whether that is
//! enough to fly detours (what issue "Beyond the report" asks of relabeling) is a question about
//! the observation, not about RL. This answers it directly: the actor network is trained by
//! supervised learning to imitate [`env::plan`] (the fewest-steps path under the world's rules),
//! with DAgger (Ross et al., 2011) so that it also learns from the states its own mistakes lead
//! to:
//!
//! - round 0 rolls out the planner; every later round rolls out the current network;
//! - every visited state is labelled with the planner's first step from there (states from which
//!   the planner finds no path within the steps left are not labelled);
//! - the network is trained on everything labelled so far, for a fixed number of steps.
//!
//! The result is an ordinary policy file: `hwr evaluate --policy` evaluates it like a trained
//! one. [`expert_level`] evaluates the planner itself on the same test episodes: the ceiling of
//! any policy, since some test episodes have no path within 50 steps.

use env::world::MAX_STEPS;
use env::{Env, Recorder, TestLevel, WorkspaceBuffer};
use model::{Ddpg, Policy};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Tensor};

use crate::evaluate::{EvaluatedEpisode, LevelResult, summarise};
use crate::latent::Latents;
use crate::{ACT_DIM, ActorError, Observation};

/// What one imitation run does.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImitateOptions {
    /// DAgger rounds after the planner's own (round 0).
    pub rounds: usize,
    /// Training episodes rolled out per round.
    pub episodes_per_round: usize,
    /// Gradient steps on the aggregated data after each round.
    pub steps_per_round: usize,
    /// Minibatch size.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    pub seed: u64,
}

impl ImitateOptions {
    pub fn validate(&self) -> Result<(), ActorError> {
        let bad = |m: &str| Err(ActorError::Config(m.to_string()));
        if self.episodes_per_round == 0 {
            return bad("episodes per round must be at least 1");
        }
        if self.steps_per_round == 0 || self.batch == 0 {
            return bad("steps per round and the batch size must be at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("the learning rate must be a positive number");
        }
        Ok(())
    }
}

/// One round of data and training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Round {
    pub round: usize,
    /// Who flew this round's episodes: "planner" or "network".
    pub rolled_out_by: String,
    /// Success of this round's roll-outs on the training workspaces.
    pub rollout_success: f64,
    /// States labelled this round / in total.
    pub labelled: usize,
    pub total_labelled: usize,
    /// States the planner found no path from (not labelled).
    pub unlabelled: usize,
    /// Mean squared action error over the last tenth of the round's training steps.
    pub loss: f64,
}

/// What `hwr imitate` writes to `imitate.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImitationReport {
    /// The experiment config it was run with.
    pub config: String,
    /// The observation's range readings (`[world] rays`); 0, the report's observation, in
    /// reports written before the field.
    #[serde(default)]
    pub rays: usize,
    pub options: ImitateOptions,
    pub rounds: Vec<Round>,
    /// Per test level: the planner and the cloned network on the same episodes.
    pub levels: Vec<PlannerAndNetwork>,
    pub seconds: f64,
}

/// One test level's results for the planner and for the network that imitates it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannerAndNetwork {
    pub planner: LevelResult,
    pub network: LevelResult,
}

/// The planner's first action from `env`'s state, within the steps left.
fn expert_action(env: &Env) -> Option<[f64; 2]> {
    let left = MAX_STEPS - env.steps();
    env::plan(env.grid(), env.position(), env.goal(), left).and_then(|p| p.first().copied())
}

/// Trains `ddpg`'s actor, observing with `observation`, to imitate the planner on episodes of
/// `train` (whose latents are `latents`); calls `progress` after each round. Returns the rounds.
pub fn imitate(
    ddpg: &mut Ddpg,
    observation: Observation,
    train: &WorkspaceBuffer,
    latents: &Latents,
    opts: &ImitateOptions,
    mut progress: impl FnMut(&Round),
) -> Result<Vec<Round>, ActorError> {
    opts.validate()?;
    observation
        .check_policy(ddpg.config().obs_dim)
        .map_err(ActorError::Config)?;
    let mut o = vec![0f32; observation.dim()];
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let (mut obs, mut act): (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    let mut rounds = Vec::new();
    for round in 0..=opts.rounds {
        let policy = (round > 0).then(|| ddpg.policy(Device::Cpu)).transpose()?;
        let (mut labelled, mut unlabelled, mut ok) = (0, 0, 0);
        for _ in 0..opts.episodes_per_round {
            let (i, ws) = train.sample(&mut rng);
            let mut env = Env::in_workspace(ws, &mut rng)?;
            let latent = latents.of(i);
            // Round 0 flies one plan and labels each state with the plan's next step (the rest
            // of a shortest path is a shortest path from there); later rounds plan from every
            // state the network reaches.
            let flown = if policy.is_none() {
                env::plan(env.grid(), env.position(), env.goal(), MAX_STEPS)
            } else {
                None
            };
            loop {
                observation.fill(&mut o, &env.obs_prefix(), env.grid(), latent);
                let expert = match &flown {
                    Some(p) => p.get(env.steps() as usize).copied(),
                    None if policy.is_none() => None,
                    None => expert_action(&env),
                };
                match expert {
                    Some(a) => {
                        obs.extend_from_slice(&o);
                        act.extend(a.iter().map(|&v| v as f32));
                        labelled += 1;
                    }
                    None => unlabelled += 1,
                }
                let a = match &policy {
                    None => expert.unwrap_or_else(|| env::straight_action(&env)),
                    Some(p) => act_of(p, &o)?,
                };
                let s = env.step(a)?;
                if let Some(outcome) = s.outcome {
                    ok += (outcome == env::Outcome::Goal) as usize;
                    break;
                }
            }
        }
        let loss = train_steps(ddpg, &obs, &act, opts, &mut rng)?;
        let r = Round {
            round,
            rolled_out_by: if round == 0 { "planner" } else { "network" }.to_string(),
            rollout_success: ok as f64 / opts.episodes_per_round as f64,
            labelled,
            total_labelled: act.len() / ACT_DIM,
            unlabelled,
            loss,
        };
        progress(&r);
        rounds.push(r);
    }
    Ok(rounds)
}

/// The policy's action for one observation, made safe for the world (a zero action becomes a
/// step along x, as the evaluator does).
fn act_of(policy: &Policy, o: &[f32]) -> Result<[f64; 2], ActorError> {
    let a = policy.act(o)?;
    let a = [a[0] as f64, a[1] as f64];
    Ok(if a[0] * a[0] + a[1] * a[1] < 1e-12 {
        [1.0, 0.0]
    } else {
        a
    })
}

/// `opts.steps_per_round` minibatch steps on all the data; the mean loss of the last tenth.
fn train_steps(
    ddpg: &mut Ddpg,
    obs: &[f32],
    act: &[f32],
    opts: &ImitateOptions,
    rng: &mut ChaCha8Rng,
) -> Result<f64, ActorError> {
    let n = act.len() / ACT_DIM;
    let d = obs.len() / n.max(1);
    if n == 0 {
        return Err(ActorError::Config(
            "the planner labelled no state: no training data".into(),
        ));
    }
    let torch = |e: tch::TchError| ActorError::Model(e.into());
    let all_obs = Tensor::f_from_slice(obs)
        .and_then(|t| t.f_reshape([n as i64, d as i64]))
        .map_err(torch)?;
    let all_act = Tensor::f_from_slice(act)
        .and_then(|t| t.f_reshape([n as i64, ACT_DIM as i64]))
        .map_err(torch)?;
    let mut order: Vec<i64> = (0..n as i64).collect();
    let mut at = n;
    let tail = (opts.steps_per_round / 10).max(1);
    let mut tail_loss = 0.0;
    for step in 0..opts.steps_per_round {
        if at + opts.batch > n {
            order.shuffle(rng);
            at = 0;
        }
        let end = (at + opts.batch).min(n);
        let idx = Tensor::from_slice(&order[at..end]);
        at = end;
        let loss = ddpg.imitate(
            &all_obs.index_select(0, &idx),
            &all_act.index_select(0, &idx),
            opts.lr,
        )?;
        if step + tail >= opts.steps_per_round {
            tail_loss += loss;
        }
    }
    Ok(tail_loss / tail as f64)
}

/// The planner itself on `episodes` test episodes of `test` (the same ones
/// [`evaluate_level`](crate::evaluate_level) draws with `seed`): the ceiling of any policy.
pub fn expert_level(
    test: &TestLevel,
    episodes: usize,
    seed: u64,
) -> Result<(LevelResult, Vec<EvaluatedEpisode>), ActorError> {
    let mut done = Vec::with_capacity(episodes);
    for e in test.episodes(episodes, seed)? {
        let mut env = e.env()?;
        let path = env::plan(&e.grid, e.start, e.goal, MAX_STEPS);
        let mut rec = Recorder::new(&env);
        let mut k = 0;
        loop {
            let a = match &path {
                Some(p) if k < p.len() => p[k],
                _ => env::straight_action(&env),
            };
            k += 1;
            let s = env.step(a)?;
            rec.record(&s);
            if s.outcome.is_some() {
                break;
            }
        }
        if let Some(ep) = rec.finish() {
            done.push(EvaluatedEpisode::new(ep));
        }
    }
    Ok((summarise(test.level(), &done), done))
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use env::Level;

    use super::*;
    use crate::OBS_DIM;
    use crate::latent::SharedEncoder;

    fn encoder() -> SharedEncoder {
        Arc::new(Mutex::new(model::Cae::new(0, [32, 32, 16, 8], Device::Cpu)))
    }

    fn small_ddpg() -> Ddpg {
        let cfg = model::DdpgConfig {
            obs_dim: OBS_DIM,
            act_dim: ACT_DIM,
            hidden: vec![64, 64],
            ..model::DdpgConfig::default()
        };
        Ddpg::new(cfg, Device::Cpu).expect("a network")
    }

    fn opts() -> ImitateOptions {
        ImitateOptions {
            rounds: 1,
            episodes_per_round: 40,
            steps_per_round: 400,
            batch: 64,
            lr: 3e-3,
            seed: 1,
        }
    }

    #[test]
    fn the_cloned_network_flies_to_the_goal_in_the_empty_workspace() {
        let train = WorkspaceBuffer::generate(Level::Empty, 4, 1);
        let latents = Latents::for_buffer(encoder(), &train).expect("latents");
        let mut ddpg = small_ddpg();
        let mut seen = Vec::new();
        let rounds = imitate(
            &mut ddpg,
            Observation::REPORT,
            &train,
            &latents,
            &opts(),
            |r| seen.push(r.clone()),
        )
        .expect("imitation runs");
        assert_eq!(rounds, seen, "progress sees every round");
        assert_eq!(rounds.len(), 2);
        assert_eq!(rounds[0].rolled_out_by, "planner");
        assert_eq!(
            rounds[0].rollout_success, 1.0,
            "the planner solves the empty workspace"
        );
        assert_eq!(rounds[1].rolled_out_by, "network");
        assert!(rounds[1].total_labelled > rounds[0].total_labelled);
        assert!(rounds[1].loss < 0.05, "loss {}", rounds[1].loss);
        assert_eq!(ddpg.step(), 800, "every training step counts as an update");
        // The same test episodes as the evaluator: the clone succeeds almost always.
        let test = TestLevel::generate(Level::Empty, 10, 5, None);
        let lat = Latents::for_buffer(encoder(), test.bases()).expect("latents");
        let policy = ddpg.policy(Device::Cpu).expect("policy");
        let (net, _) = crate::evaluate_level(
            &policy,
            Observation::REPORT,
            &test,
            &lat,
            crate::Rollouts::deterministic(50, 10, 2),
        )
        .expect("evaluates");
        assert!(net.success >= 0.9, "network success {}", net.success);
        let (planner, eps) = expert_level(&test, 50, 2).expect("planner evaluates");
        assert_eq!(planner.success, 1.0);
        assert_eq!(eps.len(), 50);
    }

    #[test]
    fn bad_options_are_refused_before_any_work() {
        let train = WorkspaceBuffer::generate(Level::Empty, 2, 1);
        let latents = Latents::for_buffer(encoder(), &train).expect("latents");
        let mut ddpg = small_ddpg();
        for (o, msg) in [
            (
                ImitateOptions {
                    episodes_per_round: 0,
                    ..opts()
                },
                "episodes per round",
            ),
            (
                ImitateOptions {
                    steps_per_round: 0,
                    ..opts()
                },
                "steps per round",
            ),
            (ImitateOptions { batch: 0, ..opts() }, "batch size"),
            (
                ImitateOptions {
                    lr: f64::NAN,
                    ..opts()
                },
                "learning rate",
            ),
            (ImitateOptions { lr: -1.0, ..opts() }, "learning rate"),
        ] {
            let err = imitate(&mut ddpg, Observation::REPORT, &train, &latents, &o, |_| {})
                .expect_err("refused");
            assert!(err.to_string().contains(msg), "{err}");
        }
        let rays = Observation::with_rays(8);
        let err = imitate(&mut ddpg, rays, &train, &latents, &opts(), |_| {}).expect_err("refused");
        assert!(err.to_string().contains("takes 20"), "{err}");
        assert_eq!(ddpg.step(), 0, "nothing was trained");
    }

    #[test]
    fn imitate_checks_its_tensors() {
        let mut ddpg = small_ddpg();
        let obs = Tensor::zeros([4, OBS_DIM as i64], (tch::Kind::Float, Device::Cpu));
        let wrong = Tensor::zeros([4, 3], (tch::Kind::Float, Device::Cpu));
        assert!(ddpg.imitate(&obs, &wrong, 1e-3).is_err());
        let empty = Tensor::zeros([0, OBS_DIM as i64], (tch::Kind::Float, Device::Cpu));
        let none = Tensor::zeros([0, ACT_DIM as i64], (tch::Kind::Float, Device::Cpu));
        assert!(ddpg.imitate(&empty, &none, 1e-3).is_err());
        assert_eq!(ddpg.step(), 0);
        let a = Tensor::from_slice(&[1f32, 0.0]).repeat([4, 1]);
        let first = ddpg.imitate(&obs, &a, 1e-2).expect("a step");
        let mut last = first;
        for _ in 0..50 {
            last = ddpg.imitate(&obs, &a, 1e-2).expect("a step");
        }
        assert!(last < first * 0.1, "loss {first} -> {last}");
    }
}
