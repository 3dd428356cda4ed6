//! The DDPG learner core: actor, critic, their targets, Adam, and one update from a batch.
//!
//! Layout:
//! - [`DdpgConfig`] (`ddpg/config.rs`): every value, serde, `Default` = the report's values minus the authors'
//!   defects (NOTES.md): each action row is normalised on its own; gradient clipping, weight
//!   decay and time-out bootstrapping really act. ([`ActionNorm::Batch`] puts defect 1 back in
//!   the update, for experiments only.)
//! - [`Batch`]: validated tensors, built from the plain f32 columns the replay server sends.
//! - [`Ddpg`]: `update`, `act`, actor weight bytes, `save` / `load` of the whole state.
//! - [`crate::Policy`]: the actor alone, loaded from those bytes, for batched inference in actors.
//!
//! One update (`Ddpg::update`), differentiated by hand (`mlp::Weights`; no autograd graph, every
//! gradient tested against autograd):
//! 1. `y = r + γ·(1 − terminal)·Q'(s', μ'(s'))`. `terminal` is set for goal and collision only; a
//!    time-out is not terminal, so it bootstraps.
//! 2. Critic: Huber (or MSE) between `Q(s, a)` and `y`; gradients for the critic's parameters.
//! 3. Actor: `−mean Q(s, μ(s))` through the updated critic: only `dQ/da` is propagated through
//!    the critic (no critic parameter gradient, and only the action columns of its first layer),
//!    then through the unit-length normalisation and the actor.
//! 4. Per network: weight decay, clipping by global norm, Adam, soft target update
//!    `θ' ← θ' + τ(θ − θ')` (see `mlp::optimizer_step`).
//!
//! **Weight decay** is, by default, decoupled (AdamW's `W ← W·(1 − lr·λ)`, weights only), because
//! the L2 penalty the authors meant (Keras `l2(λ)`: `2λW` in the gradient, before clipping) swamps
//! the actor's small policy gradient under Adam; `weight_decay_mode = "l2"` gives it.
//!
//! **Precision**: `f32`, or `bf16` (the wide hidden layers' products in bf16 on f32 master
//! weights; see [`Precision`]).

use crate::act::{UnitActions, check_obs_tensor};
use crate::error::{ModelError, Result, check_column};
use crate::mlp::{Init, Mlp, Precision, StepParams, optimizer_step};
use crate::st;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use tch::{Device, Kind, Tensor};

pub(crate) mod config;
use config::NormOver;
pub use config::{ActionNorm, CriticLoss, DdpgConfig, LrChange, WeightDecayMode};

/// The plain f32 columns of a batch of `n` transitions, row-major.
#[derive(Clone, Copy, Debug)]
pub struct Columns<'a> {
    /// `n × obs_dim`.
    pub obs: &'a [f32],
    /// `n × act_dim`.
    pub action: &'a [f32],
    /// `n`.
    pub reward: &'a [f32],
    /// `n × obs_dim`.
    pub next_obs: &'a [f32],
    /// `n`, 1.0 for goal or collision, 0.0 otherwise (time-outs included).
    pub terminal: &'a [f32],
}

/// A validated batch on a device.
pub struct Batch {
    obs: Tensor,
    action: Tensor,
    /// `[n, 1]`.
    reward: Tensor,
    next_obs: Tensor,
    /// `[n, 1]`: 1 − terminal.
    not_done: Tensor,
    len: usize,
    obs_dim: usize,
    act_dim: usize,
}

impl Batch {
    /// Checks lengths (`n` is taken from `reward`), finiteness and that `terminal` holds only 0
    /// and 1, then copies the columns to `device`.
    pub fn from_columns(
        cols: Columns<'_>,
        obs_dim: usize,
        act_dim: usize,
        device: Device,
    ) -> Result<Batch> {
        let n = cols.reward.len();
        if n == 0 {
            return Err(ModelError::EmptyBatch);
        }
        check_column("obs", cols.obs, n * obs_dim)?;
        check_column("action", cols.action, n * act_dim)?;
        check_column("reward", cols.reward, n)?;
        check_column("next_obs", cols.next_obs, n * obs_dim)?;
        check_column("terminal", cols.terminal, n)?;
        if let Some((index, &value)) = cols
            .terminal
            .iter()
            .enumerate()
            .find(|(_, t)| **t != 0.0 && **t != 1.0)
        {
            return Err(ModelError::BadTerminal { index, value });
        }
        let (ni, od, ad) = (n as i64, obs_dim as i64, act_dim as i64);
        let t = |v: &[f32], cols: i64| -> Result<Tensor> {
            Ok(Tensor::f_from_slice(v)?
                .f_reshape([ni, cols])?
                .f_to_device(device)?)
        };
        let not_done: Vec<f32> = cols.terminal.iter().map(|t| 1.0 - t).collect();
        Ok(Batch {
            obs: t(cols.obs, od)?,
            action: t(cols.action, ad)?,
            reward: t(cols.reward, 1)?,
            next_obs: t(cols.next_obs, od)?,
            not_done: t(&not_done, 1)?,
            len: n,
            obs_dim,
            act_dim,
        })
    }

    /// A batch of `n` random transitions (uniform observations in [−1, 1], unit actions, rewards
    /// from the world's set, 10% terminal), for benchmarks and tests.
    pub fn synthetic(
        n: usize,
        obs_dim: usize,
        act_dim: usize,
        seed: u64,
        device: Device,
    ) -> Result<Batch> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut u =
            |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect() };
        let obs = u(n * obs_dim);
        let next_obs = u(n * obs_dim);
        let mut action = u(n * act_dim);
        for row in action.chunks_mut(act_dim) {
            let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
            row.iter_mut().for_each(|x| *x /= norm);
        }
        let coin = u(n);
        let reward: Vec<f32> = coin
            .iter()
            .map(|&c| {
                if c > 0.9 {
                    8.0
                } else if c < -0.9 {
                    -7.0
                } else {
                    -0.06
                }
            })
            .collect();
        let terminal: Vec<f32> = coin
            .iter()
            .map(|&c| if c.abs() > 0.9 { 1.0 } else { 0.0 })
            .collect();
        Batch::from_columns(
            Columns {
                obs: &obs,
                action: &action,
                reward: &reward,
                next_obs: &next_obs,
                terminal: &terminal,
            },
            obs_dim,
            act_dim,
            device,
        )
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// The update's number, starting at 1.
    pub step: u64,
    pub critic_loss: f64,
    /// `−mean Q(s, μ(s))`.
    pub actor_loss: f64,
    /// Mean `Q(s, a)` over the batch, before the update.
    pub mean_q: f64,
    /// Global gradient norms before clipping (L2 term included).
    pub critic_grad_norm: f64,
    pub actor_grad_norm: f64,
}

/// Milliseconds spent per phase of [`Ddpg::update`], summed over the updates profiled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PhaseTimes {
    /// The TD target y: target actor and critic forwards.
    pub target_ms: f64,
    /// Critic forward on the batch actions, and the loss.
    pub critic_forward_ms: f64,
    pub critic_backward_ms: f64,
    /// Clipping, Adam, decay, soft target update of the critic.
    pub critic_optimizer_ms: f64,
    /// Actor forward and critic forward on its actions.
    pub actor_forward_ms: f64,
    /// Backward through the critic into the actor's parameters.
    pub actor_backward_ms: f64,
    pub actor_optimizer_ms: f64,
    /// Reading the loss scalars.
    pub metrics_ms: f64,
}

impl PhaseTimes {
    pub fn total_ms(&self) -> f64 {
        self.target_ms
            + self.critic_forward_ms
            + self.critic_backward_ms
            + self.critic_optimizer_ms
            + self.actor_forward_ms
            + self.actor_backward_ms
            + self.actor_optimizer_ms
            + self.metrics_ms
    }

    /// Each phase divided by `n`.
    pub fn per_update(&self, n: usize) -> PhaseTimes {
        let k = 1.0 / n.max(1) as f64;
        PhaseTimes {
            target_ms: self.target_ms * k,
            critic_forward_ms: self.critic_forward_ms * k,
            critic_backward_ms: self.critic_backward_ms * k,
            critic_optimizer_ms: self.critic_optimizer_ms * k,
            actor_forward_ms: self.actor_forward_ms * k,
            actor_backward_ms: self.actor_backward_ms * k,
            actor_optimizer_ms: self.actor_optimizer_ms * k,
            metrics_ms: self.metrics_ms * k,
        }
    }
}

/// Multiply-adds of the matrix products one update needs, per sample: target actor and critic
/// forwards; critic forward, weight gradients and input gradients of all but its first layer;
/// actor forward, critic forward, critic input gradients of every layer (down to the action),
/// actor weight gradients and input gradients of all but its first layer. `2 ×` this `× batch`
/// is the FLOP count the benchmark reports.
pub fn update_macs_per_sample(cfg: &DdpgConfig) -> u64 {
    let fwd = |s: &[usize]| s.windows(2).map(|w| (w[0] * w[1]) as u64).sum::<u64>();
    let (a, c) = (cfg.actor_sizes(), cfg.critic_sizes());
    let (fa, fc) = (fwd(&a), fwd(&c));
    let (fa1, fc1) = (fwd(&a[1..]), fwd(&c[1..]));
    (fa + fc) + (fc + fc + fc1) + (fa + fc + fc + fa + fa1)
}

struct Net {
    online: Mlp,
    target: Mlp,
    adam_m: Vec<Tensor>,
    adam_v: Vec<Tensor>,
}

impl Net {
    /// One optimiser step of the online network with `grads`, then the soft update of its
    /// target; the global gradient norm before clipping.
    fn step(&self, grads: &[Tensor], hp: StepParams, fused: bool) -> Result<f64> {
        optimizer_step(
            &self.online,
            &self.target,
            &self.adam_m,
            &self.adam_v,
            grads,
            hp,
            fused,
        )
    }

    fn new(sizes: &[usize], init: Init, out_init: f64, seed: u64, device: Device) -> Net {
        let online = Mlp::new(sizes, init, out_init, seed, device);
        let target = online.deep_copy(false);
        let zeros = || {
            online
                .params()
                .iter()
                .map(|p| p.zeros_like().detach())
                .collect::<Vec<_>>()
        };
        Net {
            adam_m: zeros(),
            adam_v: zeros(),
            target,
            online,
        }
    }

    fn named<'a>(&'a self, prefix: &str) -> Vec<(String, &'a Tensor)> {
        let mut out = self.online.named(prefix);
        out.extend(self.target.named(&format!("{prefix}_target")));
        let names: Vec<String> = self
            .online
            .named(prefix)
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        for (n, (m, v)) in names.iter().zip(self.adam_m.iter().zip(&self.adam_v)) {
            out.push((format!("adam_m.{n}"), m));
            out.push((format!("adam_v.{n}"), v));
        }
        out
    }
}

/// The DDPG learner state. Not `Sync`: one thread updates it.
pub struct Ddpg {
    cfg: DdpgConfig,
    device: Device,
    actor: Net,
    critic: Net,
    step: u64,
    /// The fused CPU optimiser (on by default; off in the tests and the benchmark that compare
    /// both paths).
    pub(crate) fused: bool,
}

const STATE_FORMAT: &str = "hwr-ddpg-state-v1";

impl Ddpg {
    /// A fresh learner. `cfg.precision = auto` is resolved here for `device`; [`Ddpg::config`]
    /// gives the concrete value.
    pub fn new(mut cfg: DdpgConfig, device: Device) -> Result<Ddpg> {
        cfg.validate()?;
        cfg.precision = cfg.precision.resolve(device);
        let actor = Net::new(&cfg.actor_sizes(), cfg.init, cfg.out_init, cfg.seed, device);
        let critic = Net::new(
            &cfg.critic_sizes(),
            cfg.init,
            cfg.out_init,
            cfg.seed.wrapping_add(0x9e37_79b9_7f4a_7c15),
            device,
        );
        Ok(Ddpg {
            cfg,
            device,
            actor,
            critic,
            step: 0,
            fused: true,
        })
    }

    pub fn config(&self) -> &DdpgConfig {
        &self.cfg
    }

    pub fn device(&self) -> Device {
        self.device
    }

    /// Number of updates done so far.
    pub fn step(&self) -> u64 {
        self.step
    }

    #[cfg(test)]
    pub(crate) fn set_fused(&mut self, fused: bool) {
        self.fused = fused;
    }

    fn check_batch(&self, b: &Batch) -> Result<()> {
        if b.obs_dim != self.cfg.obs_dim {
            return Err(ModelError::Dimension {
                what: "batch obs_dim",
                expected: self.cfg.obs_dim,
                got: b.obs_dim,
            });
        }
        if b.act_dim != self.cfg.act_dim {
            return Err(ModelError::Dimension {
                what: "batch act_dim",
                expected: self.cfg.act_dim,
                got: b.act_dim,
            });
        }
        Ok(())
    }

    fn batch_to_device(&self, b: &Batch) -> Result<Batch> {
        let d = self.device;
        Ok(Batch {
            obs: b.obs.f_to_device(d)?,
            action: b.action.f_to_device(d)?,
            reward: b.reward.f_to_device(d)?,
            next_obs: b.next_obs.f_to_device(d)?,
            not_done: b.not_done.f_to_device(d)?,
            len: b.len,
            obs_dim: b.obs_dim,
            act_dim: b.act_dim,
        })
    }

    // Inference (`act`, `q_value`) passes f32: it runs on the master weights whatever
    // `precision` the updates use, so the learner acts exactly as a `Policy` made from its actor
    // bytes does.
    fn actor_forward(
        &self,
        net: &Mlp,
        obs: &Tensor,
        precision: Precision,
        norm: NormOver,
    ) -> Tensor {
        UnitActions::new(&net.forward(obs, precision), self.cfg.action_eps, norm).a
    }

    fn critic_forward(
        &self,
        net: &Mlp,
        obs: &Tensor,
        action: &Tensor,
        precision: Precision,
    ) -> Tensor {
        net.forward(&Tensor::cat(&[obs, action], 1), precision)
    }

    /// The critic loss and its gradient with respect to q (mean over the batch).
    pub(crate) fn critic_loss(&self, q: &Tensor, y: &Tensor) -> (Tensor, Tensor) {
        let d = q - y;
        let n = d.size()[0] as f64;
        match self.cfg.critic_loss {
            CriticLoss::Huber => {
                let delta = self.cfg.huber_delta;
                let abs = d.abs();
                let quad = abs.clamp_max(delta);
                let loss = (quad.square() * 0.5 + (abs - &quad) * delta).mean(Kind::Float);
                (loss, d.clamp(-delta, delta) / n)
            }
            CriticLoss::Mse => (d.square().mean(Kind::Float), d * (2.0 / n)),
        }
    }

    fn step_params(&self, lr: f64) -> StepParams {
        let (l2, decoupled) = match self.cfg.weight_decay_mode {
            WeightDecayMode::L2 => (self.cfg.weight_decay, 0.0),
            WeightDecayMode::Decoupled => (0.0, self.cfg.weight_decay),
        };
        StepParams {
            lr,
            beta1: self.cfg.adam_beta1,
            beta2: self.cfg.adam_beta2,
            eps: self.cfg.adam_eps,
            l2,
            decoupled,
            max_grad_norm: self.cfg.max_grad_norm,
            tau: self.cfg.tau,
            t: self.step + 1,
        }
    }

    /// One DDPG update (critic, then actor, then both targets). Errors leave the state unchanged
    /// when they come from the batch.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateMetrics> {
        self.update_inner(batch, None)
    }

    /// [`Ddpg::update`], adding the wall time of each phase to `phases` (a profile for the
    /// benchmark; on the CPU libtorch runs synchronously, so the split is exact).
    pub fn update_profiled(
        &mut self,
        batch: &Batch,
        phases: &mut PhaseTimes,
    ) -> Result<UpdateMetrics> {
        self.update_inner(batch, Some(phases))
    }

    fn update_inner(
        &mut self,
        batch: &Batch,
        mut phases: Option<&mut PhaseTimes>,
    ) -> Result<UpdateMetrics> {
        let mut clock = std::time::Instant::now();
        let mut lap = |slot: fn(&mut PhaseTimes) -> &mut f64| {
            if let Some(p) = phases.as_deref_mut() {
                let now = std::time::Instant::now();
                *slot(p) += (now - clock).as_secs_f64() * 1e3;
                clock = now;
            }
        };
        self.check_batch(batch)?;
        let moved;
        let b = if batch.obs.device() == self.device {
            batch
        } else {
            moved = self.batch_to_device(batch)?;
            &moved
        };
        let precision = self.cfg.precision;
        // Differentiated by hand (`Weights`), so no autograd graph is recorded anywhere.
        let _no_grad = tch::no_grad_guard();
        // 1. Targets.
        let y = {
            let a2 = self.actor_forward(
                &self.actor.target,
                &b.next_obs,
                precision,
                self.cfg.action_norm.target_pass(),
            );
            let q2 = self.critic_forward(&self.critic.target, &b.next_obs, &a2, precision);
            &b.reward + (&b.not_done * q2) * self.cfg.gamma
        };
        lap(|p| &mut p.target_ms);
        // 2. Critic.
        let critic = self.critic.online.weights(precision);
        let (q, trace) = critic.forward_traced(&Tensor::cat(&[&b.obs, &b.action], 1));
        let (critic_loss, dq) = self.critic_loss(&q, &y);
        lap(|p| &mut p.critic_forward_ms);
        let grads = critic.param_grads(&trace, &dq);
        drop((critic, trace));
        lap(|p| &mut p.critic_backward_ms);
        let (actor_lr, critic_lr) = self.cfg.learning_rates(self.step);
        let hp = self.step_params(critic_lr);
        let critic_grad_norm = self.critic.step(&grads, hp, self.fused)?;
        drop(grads);
        lap(|p| &mut p.critic_optimizer_ms);
        // 3. Actor, through the updated critic: dQ/da only, no critic weight gradients.
        let actor = self.actor.online.weights(precision);
        let (z, actor_trace) = actor.forward_traced(&b.obs);
        let unit = UnitActions::new(&z, self.cfg.action_eps, self.cfg.action_norm.policy_pass());
        let critic = self.critic.online.weights(precision);
        let (q_pi, critic_trace) = critic.forward_traced(&Tensor::cat(&[&b.obs, &unit.a], 1));
        let actor_loss = -q_pi.mean(Kind::Float);
        lap(|p| &mut p.actor_forward_ms);
        let dq = q_pi.full_like(-1.0 / b.len as f64);
        let da = critic.input_grad(
            &critic_trace,
            &dq,
            self.cfg.obs_dim as i64,
            self.cfg.act_dim as i64,
        );
        let grads = actor.param_grads(&actor_trace, &unit.backward(&da));
        lap(|p| &mut p.actor_backward_ms);
        let hp = self.step_params(actor_lr);
        let actor_grad_norm = self.actor.step(&grads, hp, self.fused)?;
        lap(|p| &mut p.actor_optimizer_ms);
        self.step += 1;
        let scalars = Tensor::stack(&[critic_loss, actor_loss, q.mean(Kind::Float)], 0)
            .to_device(Device::Cpu);
        let mut s = [0f32; 3];
        scalars.f_copy_data(&mut s, 3)?;
        lap(|p| &mut p.metrics_ms);
        Ok(UpdateMetrics {
            step: self.step,
            critic_loss: s[0] as f64,
            actor_loss: s[1] as f64,
            mean_q: s[2] as f64,
            critic_grad_norm,
            actor_grad_norm,
        })
    }

    /// Deterministic unit actions for `obs` (`[n, obs_dim]`), without autograd.
    pub fn act(&self, obs: &Tensor) -> Result<Tensor> {
        let obs = check_obs_tensor(obs, self.cfg.obs_dim)?.f_to_device(self.device)?;
        Ok(tch::no_grad(|| {
            self.actor_forward(&self.actor.online, &obs, Precision::F32, NormOver::Row)
        }))
    }

    /// One supervised step of the online actor towards the unit actions `target` (`[n, act_dim]`
    /// for `obs`, `[n, obs_dim]`): Adam at learning rate `lr` on the mean over rows of
    /// ‖π(s) − a*‖², through the same hand-written backward as the DDPG update. The critic is
    /// not involved; the target actor follows by the soft update, and the step counts as an
    /// update ([`step`](Self::step) increases). Behaviour cloning (`actor::imitate`). Returns the
    /// loss before the step.
    pub fn imitate(&mut self, obs: &Tensor, target: &Tensor, lr: f64) -> Result<f64> {
        let obs = check_obs_tensor(obs, self.cfg.obs_dim)?.f_to_device(self.device)?;
        let target = target.f_to_kind(Kind::Float)?.f_to_device(self.device)?;
        let n = obs.size()[0];
        if target.size() != [n, self.cfg.act_dim as i64] {
            return Err(ModelError::Dimension {
                what: "target action columns",
                expected: self.cfg.act_dim,
                got: *target.size().last().unwrap_or(&0) as usize,
            });
        }
        if n == 0 {
            return Err(ModelError::Config("imitate needs at least one row".into()));
        }
        let _no_grad = tch::no_grad_guard();
        let actor = self.actor.online.weights(Precision::F32);
        let (z, trace) = actor.forward_traced(&obs);
        let unit = UnitActions::new(&z, self.cfg.action_eps, NormOver::Row);
        let diff = &unit.a - &target;
        let loss = (diff.square().sum(Kind::Float) / n as f64).f_double_value(&[])?;
        let grads = actor.param_grads(&trace, &unit.backward(&(diff * (2.0 / n as f64))));
        let hp = self.step_params(lr);
        self.actor.step(&grads, hp, self.fused)?;
        self.step += 1;
        Ok(loss)
    }

    /// `Q(s, a)` from the online critic, `[n, 1]`, without autograd.
    pub fn q_value(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let obs = check_obs_tensor(obs, self.cfg.obs_dim)?.f_to_device(self.device)?;
        let action = action.f_to_kind(Kind::Float)?.f_to_device(self.device)?;
        if action.dim() != 2
            || action.size()[1] != self.cfg.act_dim as i64
            || action.size()[0] != obs.size()[0]
        {
            return Err(ModelError::Dimension {
                what: "action columns",
                expected: self.cfg.act_dim,
                got: *action.size().last().unwrap_or(&0) as usize,
            });
        }
        Ok(tch::no_grad(|| {
            self.critic_forward(&self.critic.online, &obs, &action, Precision::F32)
        }))
    }

    /// The online actor's weights as self-describing safetensors bytes, for broadcasting.
    pub fn actor_bytes(&self) -> Result<Vec<u8>> {
        let c = &self.cfg;
        let meta = crate::Policy::meta(c.obs_dim, c.act_dim, &c.hidden, c.action_eps, self.step);
        st::encode(&self.actor.online.named("actor"), &meta)
    }

    /// Replaces the online actor's weights with `bytes` from [`Ddpg::actor_bytes`] of a model of
    /// the same shape. On error nothing changes.
    pub fn set_actor_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        let policy = crate::Policy::from_bytes(bytes, self.device)?;
        if policy.obs_dim() != self.cfg.obs_dim
            || policy.act_dim() != self.cfg.act_dim
            || policy.hidden() != self.cfg.hidden
        {
            return Err(ModelError::Weights(
                "actor bytes are for a different network shape".into(),
            ));
        }
        let values: Vec<Tensor> = policy
            .mlp()
            .params()
            .into_iter()
            .map(|t| t.shallow_clone())
            .collect();
        self.actor.online.copy_from(&values)
    }

    /// A [`crate::Policy`] holding a copy of the current online actor, on `device` (a tensor
    /// copy; the same weights [`Ddpg::actor_bytes`] would carry).
    pub fn policy(&self, device: Device) -> Result<crate::Policy> {
        Ok(crate::Policy::copy_of(
            &self.actor.online,
            &self.cfg,
            self.step,
            device,
        ))
    }

    /// Writes the whole state (config, step, nets, targets, Adam moments) to `path` as one
    /// safetensors file, atomically (temporary file, then rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let meta = BTreeMap::from([
            ("format".to_string(), STATE_FORMAT.to_string()),
            ("step".to_string(), self.step.to_string()),
            (
                "config".to_string(),
                serde_json::to_string(&self.cfg).map_err(|e| ModelError::Config(e.to_string()))?,
            ),
        ]);
        let mut named = self.actor.named("actor");
        named.extend(self.critic.named("critic"));
        let bytes = st::encode(&named, &meta)?;
        durable::write_atomic(path, &bytes).map_err(durable::io("writing", path))?;
        Ok(())
    }

    /// Reads a state written by [`Ddpg::save`] onto `device`.
    pub fn load(path: impl AsRef<Path>, device: Device) -> Result<Ddpg> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(durable::io("reading", path))?;
        let mut d = st::decode(&bytes, device)?;
        if d.meta("format")? != STATE_FORMAT {
            return Err(ModelError::Weights(format!(
                "{}: not a {STATE_FORMAT} file",
                path.display()
            )));
        }
        let cfg: DdpgConfig = serde_json::from_str(d.meta("config")?)
            .map_err(|e| ModelError::Weights(format!("config: {e}")))?;
        let step: u64 = d
            .meta("step")?
            .parse()
            .map_err(|e| ModelError::Weights(format!("step: {e}")))?;
        let mut ddpg = Ddpg::new(cfg, device)?;
        ddpg.step = step;
        for (prefix, sizes) in [
            ("actor", ddpg.cfg.actor_sizes()),
            ("critic", ddpg.cfg.critic_sizes()),
        ] {
            let shapes = Mlp::shapes(&sizes);
            let net = if prefix == "actor" {
                &mut ddpg.actor
            } else {
                &mut ddpg.critic
            };
            let names: Vec<String> = net
                .online
                .named(prefix)
                .into_iter()
                .map(|(n, _)| n)
                .collect();
            let tnames: Vec<String> = net
                .target
                .named(&format!("{prefix}_target"))
                .into_iter()
                .map(|(n, _)| n)
                .collect();
            let take = |d: &mut st::Decoded, names: &[String]| -> Result<Vec<Tensor>> {
                names
                    .iter()
                    .zip(&shapes)
                    .map(|(n, s)| d.take(n, s))
                    .collect()
            };
            net.online.copy_from(&take(&mut d, &names)?)?;
            net.target.copy_from(&take(&mut d, &tnames)?)?;
            let mnames: Vec<String> = names.iter().map(|n| format!("adam_m.{n}")).collect();
            let vnames: Vec<String> = names.iter().map(|n| format!("adam_v.{n}")).collect();
            for (dst, src) in net.adam_m.iter_mut().zip(take(&mut d, &mnames)?) {
                dst.f_copy_(&src)?;
            }
            for (dst, src) in net.adam_v.iter_mut().zip(take(&mut d, &vnames)?) {
                dst.f_copy_(&src)?;
            }
        }
        if let Some(extra) = d.tensors.keys().next() {
            return Err(ModelError::Weights(format!(
                "{}: unexpected tensor {extra:?}",
                path.display()
            )));
        }
        Ok(ddpg)
    }

    #[cfg(test)]
    pub(crate) fn actor_m(&self) -> Vec<Tensor> {
        self.actor
            .adam_m
            .iter()
            .map(|t| t.shallow_clone())
            .collect()
    }

    #[cfg(test)]
    pub(crate) fn critic_m(&self) -> Vec<Tensor> {
        self.critic
            .adam_m
            .iter()
            .map(|t| t.shallow_clone())
            .collect()
    }

    #[cfg(test)]
    pub(crate) fn nets(&self) -> [(&Mlp, &Mlp); 2] {
        [
            (&self.actor.online, &self.actor.target),
            (&self.critic.online, &self.critic.target),
        ]
    }
}
