//! The DDPG learner's settings (`[ddpg]`): [`DdpgConfig`] with its choices ([`CriticLoss`],
//! [`WeightDecayMode`], [`ActionNorm`], [`LrChange`]), its defaults (the report's values minus
//! the authors' defects) and its validation. Read by the learner ([`super::Ddpg`]), by the
//! actors' policies (their network's shape) and by the experiment config.

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};
use crate::mlp::{Init, Precision};

/// Critic loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriticLoss {
    Huber,
    Mse,
}

/// How weight decay acts (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WeightDecayMode {
    /// `λ·Σ‖W‖²` added to the loss (gradient `2λW`), weights only.
    L2,
    /// AdamW: `W ← W·(1 − lr·λ)` each step, weights only.
    Decoupled,
}

/// What the unit-length normalisation of the actor's output divides by in the update's two
/// actor passes (the target actions of step 1 and the policy actions of step 3). Acting
/// ([`Ddpg::act`], [`crate::Policy`]) always divides each row by its own norm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionNorm {
    /// Each row by its own norm: every action is a unit step, in training as in acting.
    #[default]
    Row,
    /// The whole batch by one norm (the Frobenius norm of the `[n, act_dim]` block), so a batch
    /// of n actions has rows of norm about 1/√n. The authors' defect 1 (NOTES.md), kept only to
    /// test what it did to the report's numbers; never the default.
    Batch,
    /// Over the batch in the target pass only, per row in the policy pass: half of defect 1,
    /// to tell which half a run needs (`docs/fidelity.md`).
    BatchTarget,
    /// Over the batch in the policy pass only, per row in the target pass: the other half.
    BatchPolicy,
}

impl ActionNorm {
    /// What the target actions of step 1 (`μ'(s')`, for the critic's target) divide by.
    pub(crate) fn target_pass(self) -> NormOver {
        match self {
            ActionNorm::Batch | ActionNorm::BatchTarget => NormOver::Batch,
            ActionNorm::Row | ActionNorm::BatchPolicy => NormOver::Row,
        }
    }

    /// What the policy actions of step 3 (`μ(s)`, for the actor's loss) divide by.
    pub(crate) fn policy_pass(self) -> NormOver {
        match self {
            ActionNorm::Batch | ActionNorm::BatchPolicy => NormOver::Batch,
            ActionNorm::Row | ActionNorm::BatchTarget => NormOver::Row,
        }
    }
}

/// What one actor pass's unit-length normalisation divides by: each row's own norm, or one norm
/// for the whole batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum NormOver {
    Row,
    Batch,
}

/// `Option<f64>` in files: a number, or `"off"` for `None` (TOML has no null, and a left-out key
/// takes the default).
mod off_or_number {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Number(f64),
        Word(String),
    }

    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(x) => Repr::Number(*x),
            None => Repr::Word("off".into()),
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Number(x) => Ok(Some(x)),
            Repr::Word(w) if w == "off" => Ok(None),
            Repr::Word(w) => Err(serde::de::Error::custom(format!(
                "expected a number or \"off\", got {w:?}"
            ))),
        }
    }
}

/// A change of learning rates from update `at` on ([`DdpgConfig::lr_schedule`]). A rate left out
/// stays as it was.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LrChange {
    /// The number of updates done after which the new rates apply (the update numbered `at + 1`
    /// is the first at them).
    pub at: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_lr: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic_lr: Option<f64>,
}

/// Every DDPG value. `Default` is the report (NOTES.md), minus the authors' defects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// Observation size: position 2 + goal 2 + CAE latent 16.
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Hidden layer sizes, shared by actor and critic.
    pub hidden: Vec<usize>,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub gamma: f64,
    pub tau: f64,
    pub critic_loss: CriticLoss,
    /// δ of the Huber loss.
    pub huber_delta: f64,
    /// λ; 0 turns weight decay off.
    pub weight_decay: f64,
    pub weight_decay_mode: WeightDecayMode,
    /// Clip each network's gradient to this global L2 norm; `None` (in TOML `"off"`) turns
    /// clipping off, as in the authors' runs. The report's search range was 0.1–1 and the
    /// chosen value is not stated, so the default is 1.
    #[serde(with = "off_or_number")]
    pub max_grad_norm: Option<f64>,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    /// Guard in `a / max(‖a‖, ε)`, the per-row unit-length normalisation of the actor's output.
    pub action_eps: f64,
    /// What the update's actor passes normalise by ([`ActionNorm`]: `row`, the default; `batch`,
    /// defect 1; `batch-target` or `batch-policy`, one half of it).
    pub action_norm: ActionNorm,
    /// How fresh weights are drawn: `uniform` (ours: U(±1/√fan_in) hidden layers, U(±`out_init`)
    /// output layers) or `keras` (the authors': Glorot-uniform weights, zero biases, every layer).
    pub init: Init,
    /// Bound of the uniform initialisation of both output layers (`init = "uniform"`).
    pub out_init: f64,
    /// Learning-rate changes during training, each from its `at` update on (sorted by `at`,
    /// later ones win); empty (the default) keeps `actor_lr` and `critic_lr` throughout. The
    /// authors' `none` run: `[{ at = 300000, actor_lr = 1e-5 }]`, their decay with defect 4
    /// (the critic's decayed value written into the actor's rate, the critic's rate unchanged).
    pub lr_schedule: Vec<LrChange>,
    /// Seed of the weight initialisation.
    pub seed: u64,
    pub precision: Precision,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        DdpgConfig {
            obs_dim: 20,
            act_dim: 2,
            hidden: vec![400, 300],
            actor_lr: 3e-5,
            critic_lr: 1e-5,
            gamma: 0.99,
            tau: 0.004,
            critic_loss: CriticLoss::Huber,
            huber_delta: 1.0,
            weight_decay: 0.001,
            // Decoupled, not L2-in-the-loss: with Adam, an L2 term swamps the actor's small
            // policy gradient (Adam rescales it to a full step) and collapsed the policy in
            // configs/empty-sl.toml (4% success at 2k updates vs 82% decoupled). See ARCHITECTURE.md.
            weight_decay_mode: WeightDecayMode::Decoupled,
            max_grad_norm: Some(1.0),
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            action_eps: 1e-6,
            action_norm: ActionNorm::Row,
            init: Init::Uniform,
            out_init: 3e-3,
            lr_schedule: Vec::new(),
            seed: 0,
            precision: Precision::Auto,
        }
    }
}

impl DdpgConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(ModelError::Config(m));
        if self.obs_dim == 0 || self.act_dim == 0 {
            return bad("obs_dim and act_dim must be positive".into());
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(format!(
                "hidden must be non-empty positive sizes, got {:?}",
                self.hidden
            ));
        }
        for (name, v) in [
            ("actor_lr", self.actor_lr),
            ("critic_lr", self.critic_lr),
            ("huber_delta", self.huber_delta),
            ("adam_eps", self.adam_eps),
            ("action_eps", self.action_eps),
            ("out_init", self.out_init),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be positive, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad(format!("tau must be in (0, 1], got {}", self.tau));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad(format!(
                "weight_decay must be >= 0, got {}",
                self.weight_decay
            ));
        }
        if let Some(m) = self.max_grad_norm
            && !(m.is_finite() && m > 0.0)
        {
            return bad(format!("max_grad_norm must be positive, got {m}"));
        }
        for (i, c) in self.lr_schedule.iter().enumerate() {
            if c.actor_lr.is_none() && c.critic_lr.is_none() {
                return bad(format!(
                    "lr_schedule[{i}] (at {}) changes neither actor_lr nor critic_lr",
                    c.at
                ));
            }
            for (name, v) in [("actor_lr", c.actor_lr), ("critic_lr", c.critic_lr)] {
                if let Some(v) = v
                    && !(v.is_finite() && v > 0.0)
                {
                    return bad(format!("lr_schedule[{i}].{name} must be positive, got {v}"));
                }
            }
            if i > 0 && self.lr_schedule[i - 1].at >= c.at {
                return bad(format!(
                    "lr_schedule must be sorted by `at` without repeats: {} then {}",
                    self.lr_schedule[i - 1].at,
                    c.at
                ));
            }
        }
        for (name, b) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            if !(0.0..1.0).contains(&b) {
                return bad(format!("{name} must be in [0, 1), got {b}"));
            }
        }
        Ok(())
    }

    /// The actor's and the critic's learning rates for the update that follows `step` updates
    /// (`lr_schedule` applied to `actor_lr` and `critic_lr`).
    pub fn learning_rates(&self, step: u64) -> (f64, f64) {
        let (mut actor, mut critic) = (self.actor_lr, self.critic_lr);
        for c in self.lr_schedule.iter().take_while(|c| c.at <= step) {
            actor = c.actor_lr.unwrap_or(actor);
            critic = c.critic_lr.unwrap_or(critic);
        }
        (actor, critic)
    }

    pub(crate) fn actor_sizes(&self) -> Vec<usize> {
        [vec![self.obs_dim], self.hidden.clone(), vec![self.act_dim]].concat()
    }

    pub(crate) fn critic_sizes(&self) -> Vec<usize> {
        [
            vec![self.obs_dim + self.act_dim],
            self.hidden.clone(),
            vec![1],
        ]
        .concat()
    }
}
