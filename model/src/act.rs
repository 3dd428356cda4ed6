//! What acting shares between the learner ([`crate::Ddpg`]) and the actors' [`crate::Policy`]:
//! the observation check, the actor network's output made unit actions ([`unit_actions`]: tanh,
//! then each row to unit length; [`UnitActions`] keeps what the learner's hand-written backward
//! needs), and the name of the actor weights' format.

use tch::{Kind, Tensor};

use crate::ddpg::config::NormOver;
use crate::error::{ModelError, Result};

/// The `format` of actor weight bytes (a policy file).
pub(crate) const ACTOR_FORMAT: &str = "hwr-actor-v1";

/// `tanh`, then each row divided by `max(‖row‖, eps)`.
pub(crate) fn unit_actions(z: &Tensor, eps: f64) -> Tensor {
    UnitActions::new(z, eps, NormOver::Row).a
}

/// [`unit_actions`] with what its hand-written backward needs.
pub(crate) struct UnitActions {
    /// tanh(z).
    t: Tensor,
    /// ‖t‖ per row (per batch with [`NormOver::Batch`]) ≥ eps (1.0) or clamped (0.0),
    /// `[n, 1]` (`[1, 1]`).
    unclamped: Tensor,
    /// max(‖t‖, eps), `[n, 1]` (`[1, 1]`).
    norm: Tensor,
    /// The unit actions t / norm.
    pub a: Tensor,
    /// The dimensions each norm sums over: the action's (rows) or every one (the batch).
    dims: &'static [i64],
}

impl UnitActions {
    pub fn new(z: &Tensor, eps: f64, over: NormOver) -> UnitActions {
        let dims: &'static [i64] = match over {
            NormOver::Row => &[1],
            NormOver::Batch => &[0, 1],
        };
        let t = z.tanh();
        let raw = t.square().sum_dim_intlist(dims, true, Kind::Float).sqrt();
        let norm = raw.clamp_min(eps);
        let unclamped = raw.ge(eps).to_kind(Kind::Float);
        let a = &t / &norm;
        UnitActions {
            t,
            unclamped,
            norm,
            a,
            dims,
        }
    }

    /// The gradient with respect to z, given the gradient `da` with respect to the actions:
    /// dt = (da − a·(a·da)) / ‖t‖ (the projection term vanishes where the norm is clamped, as in
    /// autograd's clamp; the dot product is over what the norm is over), then dz = dt·(1 − t²).
    pub fn backward(&self, da: &Tensor) -> Tensor {
        let along = (&self.a * da).sum_dim_intlist(self.dims, true, Kind::Float) * &self.unclamped;
        let dt = (da - &self.a * along) / &self.norm;
        dt * (1.0 - self.t.square())
    }
}

pub(crate) fn check_obs_tensor(obs: &Tensor, obs_dim: usize) -> Result<Tensor> {
    let size = obs.size();
    if size.len() != 2 || size[1] != obs_dim as i64 {
        return Err(ModelError::Dimension {
            what: "observation columns",
            expected: obs_dim,
            got: size.last().copied().unwrap_or(0) as usize,
        });
    }
    let obs = obs.f_to_kind(Kind::Float)?;
    if !bool::try_from(obs.isfinite().all())? {
        let flat = obs.reshape([-1]);
        let index = i64::try_from(
            flat.isfinite()
                .logical_not()
                .to_kind(Kind::Int)
                .argmax(0, false),
        )?;
        let value = flat.double_value(&[index]) as f32;
        return Err(ModelError::NonFinite {
            what: "observation",
            index: index as usize,
            value,
        });
    }
    Ok(obs)
}
