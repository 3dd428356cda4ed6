//! CAE latents of workspaces: computed once per buffer, and in batches for relabeled workspaces.

use std::sync::{Arc, Mutex};

use env::{Grid, WorkspaceBuffer};

use crate::LATENT_DIM;

/// Something that summarises workspaces in `LATENT_DIM` numbers, many per call: the frozen CAE
/// encoder in the system (`model::Cae`).
/// Used behind a mutex (libtorch tensors are `Send`, not `Sync`); encoding is short.
pub trait Encoder: Send {
    fn encode(&self, grids: &[Grid]) -> model::Result<Vec<[f32; LATENT_DIM]>>;
}

/// An encoder shared by the tasks of a process.
pub type SharedEncoder = Arc<Mutex<dyn Encoder>>;

fn lock(e: &SharedEncoder) -> std::sync::MutexGuard<'_, dyn Encoder + 'static> {
    e.lock().unwrap_or_else(|p| p.into_inner())
}

/// The frozen encoder plus the latents of one buffer's workspaces, by buffer index.
#[derive(Clone)]
pub struct Latents {
    cae: SharedEncoder,
    buffer: Arc<Vec<[f32; LATENT_DIM]>>,
}

impl Latents {
    /// Encodes every workspace of `buffer` in one batched forward.
    pub fn for_buffer(cae: SharedEncoder, buffer: &WorkspaceBuffer) -> model::Result<Latents> {
        let grids: Vec<Grid> = buffer.workspaces.iter().map(|w| w.grid).collect();
        let latents = lock(&cae).encode(&grids)?;
        Ok(Latents {
            cae,
            buffer: Arc::new(latents),
        })
    }

    /// The latent of buffer workspace `index`.
    pub fn of(&self, index: usize) -> &[f32; LATENT_DIM] {
        &self.buffer[index]
    }

    /// Encodes `grids` in one batched forward.
    pub fn encode(&self, grids: &[Grid]) -> model::Result<Vec<[f32; LATENT_DIM]>> {
        if grids.is_empty() {
            return Ok(Vec::new());
        }
        lock(&self.cae).encode(grids)
    }

    pub fn encoder(&self) -> &SharedEncoder {
        &self.cae
    }
}

const _: () = assert!(
    model::LATENT == LATENT_DIM,
    "the CAE's latent size must match the observation"
);

impl Encoder for model::Cae {
    fn encode(&self, grids: &[Grid]) -> model::Result<Vec<[f32; LATENT_DIM]>> {
        model::Cae::encode(self, grids)
    }
}

/// Loads the frozen CAE from `path` on the CPU, as the encoder every task of a process shares.
pub fn load_encoder(path: &std::path::Path) -> model::Result<SharedEncoder> {
    let cae = model::Cae::load(path, model::Device::Cpu)?;
    Ok(Arc::new(Mutex::new(cae)))
}
