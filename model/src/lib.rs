//! Networks on tch (libtorch): the convolutional autoencoder (CAE) that summarises a workspace in
//! 16 numbers, and the DDPG actor-critic learner core. Nothing here touches the network.
//!
//! Layout:
//! - [`authors`]: the report's authors' networks (Keras layouts) imported into our formats.
//! - [`cae`]: [`Cae`] (batched `encode`; encoder-only files too), [`CaeConfig`], training and evaluation.
//! - [`cae_eval`]: `hwr cae eval`'s report: metrics per source, the goal, the latent comparison.
//! - [`ddpg`]: [`DdpgConfig`], [`Batch`], [`Ddpg`], [`UpdateMetrics`].
//! - [`separability`]: how well the CAE's latent tells two workspace sets apart (a linear probe).
//! - [`policy`]: [`Policy`], the actor alone for batched inference in actors.
//! - `act`: what the learner and [`Policy`] share: the observation check, unit actions (with
//!   the learner's backward), the actor weights' format name.
//! - `mlp`: the MLPs and the fused CPU optimiser step.
//! - `st`: safetensors bytes, used for weight broadcasts and files alike.
//! - [`alloc`]: glibc allocator thresholds for processes that run updates (page-fault churn).
//! - [`os`]: thread names, so one process's roles can be told apart in `/proc` and profiles.
//! - [`device`]: `cpu` / `cuda` selection with a clear error when CUDA is absent.
//! - [`error`]: the error type, [`ModelError`].

mod act;
pub mod alloc;
pub mod authors;
pub mod bench;
pub mod cae;
pub mod cae_eval;
pub mod ddpg;
pub mod device;
pub mod error;
mod mlp;
pub mod os;
pub mod policy;
pub mod separability;
mod st;

pub use alloc::tune_allocator_for_updates;
pub use cae::{Cae, CaeConfig, LATENT};
pub use ddpg::{
    ActionNorm, Batch, Columns, CriticLoss, Ddpg, DdpgConfig, LrChange, PhaseTimes, UpdateMetrics,
    WeightDecayMode, update_macs_per_sample,
};
pub use device::{device_name, parse_device};
pub use error::{ModelError, Result};
pub use mlp::{Init, Precision, cpu_has_amx_bf16};
pub use policy::Policy;
pub use tch::Device;

#[cfg(test)]
mod ddpg_tests;
