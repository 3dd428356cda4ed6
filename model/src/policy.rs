//! [`Policy`]: the actor network alone, for actors and evaluators. Built from the bytes that
//! [`crate::Ddpg::actor_bytes`] broadcasts; batched forwards without autograd.

use crate::act::{ACTOR_FORMAT, check_obs_tensor, unit_actions};
use crate::error::{ModelError, Result, check_column};
use crate::mlp::{Mlp, Precision};
use crate::st;
use tch::{Device, Tensor};

/// A deterministic actor: observations in, unit-length actions out.
pub struct Policy {
    mlp: Mlp,
    obs_dim: usize,
    act_dim: usize,
    hidden: Vec<usize>,
    action_eps: f64,
    /// The learner's update count when these weights were taken.
    step: u64,
    device: Device,
}

impl Policy {
    /// Decodes actor weight bytes. Rejects other formats, missing or mis-shaped tensors and
    /// non-finite weights.
    pub fn from_bytes(bytes: &[u8], device: Device) -> Result<Policy> {
        let mut d = st::decode(bytes, device)?;
        if d.meta("format")? != ACTOR_FORMAT {
            return Err(ModelError::Weights(format!("not {ACTOR_FORMAT} bytes")));
        }
        let parse =
            |k: &str, v: &str| ModelError::Weights(format!("metadata {k}={v:?} does not parse"));
        let num = |d: &st::Decoded, k: &str| -> Result<usize> {
            let v = d.meta(k)?;
            v.parse().map_err(|_| parse(k, v))
        };
        let obs_dim = num(&d, "obs_dim")?;
        let act_dim = num(&d, "act_dim")?;
        let step = num(&d, "step")? as u64;
        let hidden: Vec<usize> =
            serde_json::from_str(d.meta("hidden")?).map_err(|_| parse("hidden", "?"))?;
        let action_eps: f64 = d
            .meta("action_eps")?
            .parse()
            .map_err(|_| parse("action_eps", "?"))?;
        if obs_dim == 0
            || act_dim == 0
            || hidden.is_empty()
            || action_eps.is_nan()
            || action_eps <= 0.0
        {
            return Err(ModelError::Weights(
                "degenerate actor shape in metadata".into(),
            ));
        }
        let sizes = [vec![obs_dim], hidden.clone(), vec![act_dim]].concat();
        let shapes = Mlp::shapes(&sizes);
        let names: Vec<String> = (0..sizes.len() - 1)
            .flat_map(|i| [format!("actor.l{i}.weight"), format!("actor.l{i}.bias")])
            .collect();
        let mut layers = Vec::new();
        let mut pending = None;
        for (name, shape) in names.iter().zip(&shapes) {
            let t = d.take(name, shape)?;
            if !bool::try_from(t.isfinite().all())? {
                return Err(ModelError::Weights(format!(
                    "tensor {name:?} holds NaN or infinity"
                )));
            }
            match pending.take() {
                None => pending = Some(t),
                Some(w) => layers.push((w, t)),
            }
        }
        if let Some(extra) = d.tensors.keys().next() {
            return Err(ModelError::Weights(format!("unexpected tensor {extra:?}")));
        }
        Ok(Policy {
            mlp: Mlp { layers },
            obs_dim,
            act_dim,
            hidden,
            action_eps,
            step,
            device,
        })
    }

    /// A policy holding a detached copy of `mlp` on `device` (the learner's online actor).
    pub(crate) fn copy_of(mlp: &Mlp, cfg: &crate::DdpgConfig, step: u64, device: Device) -> Policy {
        let layers = mlp
            .deep_copy(false)
            .layers
            .into_iter()
            .map(|(w, b)| (w.to_device(device), b.to_device(device)))
            .collect();
        Policy {
            mlp: Mlp { layers },
            obs_dim: cfg.obs_dim,
            act_dim: cfg.act_dim,
            hidden: cfg.hidden.clone(),
            action_eps: cfg.action_eps,
            step,
            device,
        }
    }

    /// The metadata of the actor bytes format, for [`Policy::to_bytes`] and the learner's
    /// `Ddpg::actor_bytes`.
    pub(crate) fn meta(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        action_eps: f64,
        step: u64,
    ) -> std::collections::BTreeMap<String, String> {
        std::collections::BTreeMap::from([
            ("format".to_string(), ACTOR_FORMAT.to_string()),
            ("obs_dim".to_string(), obs_dim.to_string()),
            ("act_dim".to_string(), act_dim.to_string()),
            (
                "hidden".to_string(),
                serde_json::to_string(hidden).expect("Vec<usize>"),
            ),
            ("action_eps".to_string(), action_eps.to_string()),
            ("step".to_string(), step.to_string()),
        ])
    }

    /// The same bytes format (a round trip is exact).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let meta = Policy::meta(
            self.obs_dim,
            self.act_dim,
            &self.hidden,
            self.action_eps,
            self.step,
        );
        st::encode(&self.mlp.named("actor"), &meta)
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    pub fn hidden(&self) -> &[usize] {
        &self.hidden
    }

    /// The learner's update count when these weights were published.
    pub fn step(&self) -> u64 {
        self.step
    }

    pub(crate) fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    /// Actions for `[n, obs_dim]` observations, `[n, act_dim]`, each row of unit length.
    pub fn act_tensor(&self, obs: &Tensor) -> Result<Tensor> {
        let obs = check_obs_tensor(obs, self.obs_dim)?.f_to_device(self.device)?;
        Ok(tch::no_grad(|| {
            unit_actions(&self.mlp.forward(&obs, Precision::F32), self.action_eps)
        }))
    }

    /// Actions for `n` row-major observations (`obs.len() = n·obs_dim`): `n·act_dim` values.
    pub fn act(&self, obs: &[f32]) -> Result<Vec<f32>> {
        self.rows(obs, true)
    }

    /// The network's tanh outputs before the unit-length normalisation, for `n` row-major
    /// observations: `n·act_dim` values. A diagnostic (the authors' networks, trained with the
    /// batch-wide normalisation, output short vectors), and what importers are checked on.
    pub fn act_unnormalised(&self, obs: &[f32]) -> Result<Vec<f32>> {
        self.rows(obs, false)
    }

    fn rows(&self, obs: &[f32], unit: bool) -> Result<Vec<f32>> {
        if !obs.len().is_multiple_of(self.obs_dim) {
            return Err(ModelError::Dimension {
                what: "observations (multiple of obs_dim)",
                expected: self.obs_dim,
                got: obs.len(),
            });
        }
        let n = obs.len() / self.obs_dim;
        check_column("observation", obs, n * self.obs_dim)?;
        if n == 0 {
            return Ok(Vec::new());
        }
        let x = Tensor::f_from_slice(obs)?.f_reshape([n as i64, self.obs_dim as i64])?;
        let a = if unit {
            self.act_tensor(&x)?
        } else {
            tch::no_grad(|| {
                self.mlp
                    .forward(&x.to_device(self.device), Precision::F32)
                    .tanh()
            })
        }
        .f_to_device(Device::Cpu)?;
        let mut out = vec![0f32; n * self.act_dim];
        a.f_copy_data(&mut out, n * self.act_dim)?;
        Ok(out)
    }
}
