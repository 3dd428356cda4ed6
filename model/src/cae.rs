//! The convolutional autoencoder (CAE): a 32×32 workspace in, 16 numbers out (the observation's
//! workspace part), and a decoder that draws the workspace back from them.
//!
//! Layout:
//! - [`Cae`]: the networks; [`Cae::encode`] (batched, CPU-cheap, no autograd) is what actors call.
//! - [`CaeConfig`] + [`train`]: weighted binary cross-entropy training on generated workspaces.
//! - [`Source`] + [`workspaces`]: where training and evaluation grids come from.
//! - [`evaluate`]: pixel accuracy and obstacle IoU.
//!
//! Architecture (NOTES.md): encoder 3 × [conv 3×3 (4, 8, 16 filters, padding 1), ReLU, max-pool
//! 2×2] → 16·4·4 → linear → 16, tanh. Decoder, mirrored: linear 16 → 256, ReLU, reshape 16×4×4,
//! 3 × [transposed conv 4×4 stride 2 (16 → 8 → 4 → 4 channels), ReLU] → 32×32, conv 3×3 → 1,
//! sigmoid. Loss: binary cross-entropy with the obstacle (positive) term weighted by β (default
//! 1024 / (3·64) ≈ 5.33), computed on logits for stability.
//!
//! The shipped weights `assets/cae.safetensors` are regenerated with `scripts/regenerate-cae`
//! (~45 min of one core on a quiet machine, stage 1 took 42 min and stage 2 16 min here under
//! load), which runs:
//!
//! ```text
//! ./target/release/hwr cae train --workspaces 50000 --epochs 40 --threads 1 --out /tmp/cae-stage1.safetensors && ./target/release/hwr cae train --init /tmp/cae-stage1.safetensors --workspaces 50000 --seed 1 --epochs 10 --lr-final-fraction 0.02 --threads 1 --out assets/cae.safetensors
//! ```
//!
//! Stage 1: 50 000 fresh workspaces (equal shares of train, easy, medium, hard and
//! random-passage grids, seed 0), 40 epochs, batch 32, Adam 1e-3. Stage 2: fine-tuning on another
//! 50 000 (seed 1) with the learning rate decaying along a cosine to 2e-5. More workspaces rather
//! than the report's 200 epochs over 10 000: that schedule overfits here (validation loss flat
//! from epoch ~60 at 0.259 while training loss fell to 0.197). Check with
//! `./target/release/hwr cae eval --weights assets/cae.safetensors [--json] [--render FILE.png]`.
//!
//! What the shipped file reaches (1000 held-out workspaces per level, `EVAL_SEED`): medium pixel
//! accuracy 0.954, obstacle IoU 0.790 — short of the issue's goal (0.97 / 0.80); easy 0.988 /
//! 0.897, hard 0.924 / 0.726, train 0.962 / 0.814, rp 0.965 / 0.655 (`results/cae/shipped.json`,
//! with the hindsight kinds beside them; hard read 0.947 / 0.785 when this was first written,
//! for a reason not traced, and rp's moved when its paths were seeded). The report's 96% is on its
//! own (unstated) test mix. The limit is reconstruction sharpness: edges blur by about a cell and
//! nearby rectangles merge (see `--render`). More training does not fix it: a third stage from the
//! shipped weights on 100 000 further workspaces (seed 2, lr 3e-4 decaying) stayed at validation
//! pixel accuracy 0.963 / IoU 0.79 on the mix over 3 epochs, with training loss 0.172 against
//! validation 0.177 — no overfitting, a capacity plateau of the report's encoder (4-8-16 filters,
//! 16 numbers), which the issue fixes; a wider decoder did not move IoU either (above).

use crate::error::{ModelError, Result};
use crate::st;
use env::grid::{CELLS, SIZE};
use env::{Grid, Level};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Size of the latent code.
pub const LATENT: usize = 16;
const FILTERS: [i64; 3] = [4, 8, 16];
const FORMAT: &str = "hwr-cae-v1";

/// Where workspaces come from: a level's generator, or hindsight workspaces (what an agent
/// trained with a workspace-rewriting strategy sees after relabeling). Written as the level's
/// name or the strategy's (`medium`, `rp`, `rp+block`, `bend`, `bend+block`), in TOML too.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Source {
    Level(Level),
    /// Workspaces rewritten by a hindsight strategy, made from failed noisy straight-line
    /// episodes in train workspaces.
    Relabeled(Rewrite),
}

/// The relabeling strategies that build a new workspace (`ct`, `her-future` and `sl` keep the
/// flown one, so their workspaces are the training level's).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Rewrite {
    /// Random passage (the report's).
    Rp,
    /// Random passage with an obstacle across the straight line (ours, issue 15).
    RpBlock,
    /// Bent trajectory (ours, issue 15).
    Bend,
    /// Bent trajectory with an obstacle across the straight line.
    BendBlock,
}

impl Rewrite {
    pub const ALL: [Rewrite; 4] = [
        Rewrite::Rp,
        Rewrite::RpBlock,
        Rewrite::Bend,
        Rewrite::BendBlock,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Rewrite::Rp => "rp",
            Rewrite::RpBlock => "rp+block",
            Rewrite::Bend => "bend",
            Rewrite::BendBlock => "bend+block",
        }
    }

    /// The relabeling strategy that makes these workspaces.
    pub fn strategy(self) -> env::Strategy {
        self.name()
            .parse()
            .expect("every Rewrite name is a strategy name")
    }
}

impl Source {
    pub fn name(self) -> &'static str {
        match self {
            Source::Level(l) => l.name(),
            Source::Relabeled(r) => r.name(),
        }
    }

    /// The sources CAE training uses by default (the shipped file's mix): the training level,
    /// the three test levels, and random-passage grids.
    pub const TRAINING: [Source; 5] = [
        Source::Level(Level::Train),
        Source::Level(Level::Easy),
        Source::Level(Level::Medium),
        Source::Level(Level::Hard),
        Source::Relabeled(Rewrite::Rp),
    ];
}

impl std::str::FromStr for Source {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        if let Some(r) = Rewrite::ALL.into_iter().find(|r| r.name() == s) {
            return Ok(Source::Relabeled(r));
        }
        s.parse::<Level>().map(Source::Level).map_err(|e| {
            let names: Vec<_> = Rewrite::ALL.iter().map(|r| r.name()).collect();
            format!(
                "{e}, or a workspace-rewriting strategy: {}",
                names.join(", ")
            )
        })
    }
}

impl TryFrom<String> for Source {
    type Error = String;
    fn try_from(s: String) -> std::result::Result<Self, String> {
        s.parse()
    }
}

impl From<Source> for String {
    fn from(s: Source) -> String {
        s.name().to_string()
    }
}

impl std::fmt::Display for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `n` workspaces from `source`, deterministic in `seed`.
pub fn workspaces(source: Source, n: usize, seed: u64) -> Vec<Grid> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00ca_e5ee_d000_0000);
    match source {
        Source::Level(level) => (0..n).map(|_| level.generate(rng.random()).grid).collect(),
        Source::Relabeled(rewrite) => {
            let strategy = rewrite.strategy();
            let mut out = Vec::with_capacity(n);
            let mut attempts = 0usize;
            while out.len() < n {
                attempts += 1;
                assert!(
                    attempts < 1000 * (n + 10),
                    "{} relabeling keeps failing",
                    rewrite.name()
                );
                let ws = Level::Train.generate(rng.random());
                let Ok(mut e) = env::Env::in_workspace(&ws, &mut rng) else {
                    continue;
                };
                // Noisy straight-line steps: smooth-ish paths that often collide or time out.
                let noise: f64 = rng.random_range(0.2..1.2);
                let mut steps = ChaCha8Rng::seed_from_u64(rng.random());
                let Ok(ep) = env::episode::run_episode(&mut e, |env| {
                    let a = env::episode::straight_action(env);
                    let n = a[0].hypot(a[1]).max(1e-9);
                    let r = env::episode::random_action(&mut steps);
                    [a[0] / n + noise * r[0], a[1] / n + noise * r[1]]
                }) else {
                    continue;
                };
                if let Ok(relabeled) = env::relabel(&ep, &strategy, &mut rng) {
                    out.push(relabeled.grid);
                }
            }
            out
        }
    }
}

/// `n` workspaces split as evenly as possible over `sources`, shuffled.
pub fn mixed_workspaces(sources: &[Source], n: usize, seed: u64) -> Vec<Grid> {
    let k = sources.len().max(1);
    let mut out: Vec<Grid> = sources
        .iter()
        .enumerate()
        .flat_map(|(i, &s)| {
            workspaces(
                s,
                n / k + usize::from(i < n % k),
                seed.wrapping_add(i as u64 * 7919),
            )
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in (1..out.len()).rev() {
        out.swap(i, rng.random_range(0..=i));
    }
    out
}

/// Training settings. `Default` = NOTES.md (Adam 1e-3, 200 epochs, batch 32, 10 000 workspaces,
/// β = 1024/(3·64)).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CaeConfig {
    pub workspaces: usize,
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    /// β, the weight of the obstacle (1) term of the binary cross-entropy.
    pub obstacle_weight: f64,
    pub sources: Vec<Source>,
    pub seed: u64,
    /// Decoder channels at 4×4, 8×8, 16×16 and 32×32. The strict mirror of the encoder is
    /// `[16, 8, 4, 4]` (≈ 6k decoder weights); the default `[32, 32, 16, 8]` (≈ 36k) gives the
    /// decoder room to draw sharp rectangle edges back. Measured here on 10 000 workspaces,
    /// batch 32, lr 1e-3: mirror 0.595 / wide 0.607 validation IoU after 12 epochs, both still
    /// far from the 0.80 goal; the wider one is kept because decoding quality, not the encoder,
    /// is what limits IoU. The encoder, whose latent the agent sees, is the report's either way.
    pub decoder_channels: [i64; 4],
    /// The learning rate decays along a cosine from `lr` to `lr · lr_final_fraction` over the
    /// epochs; 1 keeps it constant (the report's setting).
    pub lr_final_fraction: f64,
}

impl Default for CaeConfig {
    fn default() -> Self {
        CaeConfig {
            workspaces: 10_000,
            epochs: 200,
            batch: 32,
            lr: 1e-3,
            obstacle_weight: 1024.0 / (3.0 * 64.0),
            sources: Source::TRAINING.to_vec(),
            seed: 0,
            decoder_channels: [32, 32, 16, 8],
            lr_final_fraction: 1.0,
        }
    }
}

/// The autoencoder. Its weights live on one device; `encode` accepts grids and returns plain
/// arrays, so callers need no tch.
///
/// A CAE may hold only an encoder (metadata `parts = "encoder"`, e.g. the authors' encoder from
/// `hwr import authors`): it encodes as any other, and every decoding call is an error instead
/// of a drawing made from missing weights.
pub struct Cae {
    vs: nn::VarStore,
    encoder: nn::Sequential,
    decoder: Option<Decoder>,
    /// β of the training loss. A pixel is drawn as obstacle when its decoder logit is ≥ ln β: the
    /// weighted loss makes the sigmoid estimate βp / (βp + 1 − p), so this is p ≥ 0.5 for the
    /// unweighted obstacle probability p.
    obstacle_weight: f64,
    /// The `source` metadata of an encoder-only file (where its weights came from), for errors.
    source: Option<String>,
}

/// The decoder half of a [`Cae`].
struct Decoder {
    linear: nn::Linear,
    convs: nn::Sequential,
    channels: [i64; 4],
}

/// The value of the `parts` metadata key of an encoder-only file.
const ENCODER_ONLY: &str = "encoder";

fn build_encoder(vs: &nn::VarStore) -> nn::Sequential {
    let root = vs.root();
    let conv = nn::ConvConfig {
        padding: 1,
        ..Default::default()
    };
    let mut encoder = nn::seq();
    let mut c_in = 1;
    for (i, &c) in FILTERS.iter().enumerate() {
        encoder = encoder
            .add(nn::conv2d(&root / format!("enc_conv{i}"), c_in, c, 3, conv))
            .add_fn(|x| x.relu().max_pool2d_default(2));
        c_in = c;
    }
    let flat = FILTERS[2] * 4 * 4;
    encoder
        .add_fn(move |x| x.flatten(1, -1))
        .add(nn::linear(
            &root / "enc_linear",
            flat,
            LATENT as i64,
            Default::default(),
        ))
        .add_fn(|x| x.tanh())
}

fn build_decoder(vs: &nn::VarStore, chans: [i64; 4]) -> Decoder {
    let root = vs.root();
    let conv = nn::ConvConfig {
        padding: 1,
        ..Default::default()
    };
    let linear = nn::linear(
        &root / "dec_linear",
        LATENT as i64,
        chans[0] * 4 * 4,
        Default::default(),
    );
    let up = nn::ConvTransposeConfig {
        stride: 2,
        padding: 1,
        ..Default::default()
    };
    let mut convs = nn::seq();
    for i in 0..3 {
        convs = convs
            .add(nn::conv_transpose2d(
                &root / format!("dec_up{i}"),
                chans[i],
                chans[i + 1],
                4,
                up,
            ))
            .add_fn(|x| x.relu());
    }
    let convs = convs.add(nn::conv2d(&root / "dec_out", chans[3], 1, 3, conv));
    Decoder {
        linear,
        convs,
        channels: chans,
    }
}

/// Grids as a `[n, 1, 32, 32]` f32 tensor, 1 = obstacle.
pub fn grids_tensor(grids: &[Grid], device: Device) -> Result<Tensor> {
    let mut data = Vec::with_capacity(grids.len() * CELLS);
    for g in grids {
        data.extend_from_slice(&g.to_f32());
    }
    Ok(Tensor::f_from_slice(&data)?
        .f_reshape([grids.len() as i64, 1, SIZE as i64, SIZE as i64])?
        .f_to_device(device)?)
}

impl Cae {
    /// Fresh weights, initialised from `seed`, with the decoder's channel counts at 4×4, 8×8,
    /// 16×16 and 32×32 (see [`CaeConfig::decoder_channels`]).
    pub fn new(seed: u64, decoder_channels: [i64; 4], device: Device) -> Cae {
        let vs = nn::VarStore::new(device);
        // tch's initialisers draw from libtorch's global generator.
        tch::manual_seed(seed as i64);
        let encoder = build_encoder(&vs);
        let decoder = Some(build_decoder(&vs, decoder_channels));
        Cae {
            vs,
            encoder,
            decoder,
            obstacle_weight: CaeConfig::default().obstacle_weight,
            source: None,
        }
    }

    /// An encoder without a decoder, all weights zero (to be filled by the caller, e.g. the
    /// importer of the authors' encoder). `source` says where its weights come from.
    pub(crate) fn encoder_only(source: &str, device: Device) -> Cae {
        let vs = nn::VarStore::new(device);
        let encoder = build_encoder(&vs);
        tch::no_grad(|| {
            for mut v in vs.trainable_variables() {
                let _ = v.zero_();
            }
        });
        Cae {
            vs,
            encoder,
            decoder: None,
            obstacle_weight: CaeConfig::default().obstacle_weight,
            source: Some(source.to_string()),
        }
    }

    /// The encoder's tensors by name (`enc_conv{0,1,2}.{weight,bias}`, `enc_linear.{weight,bias}`).
    pub(crate) fn encoder_variables(&self) -> Vec<(String, Tensor)> {
        self.named()
            .into_iter()
            .filter(|(n, _)| n.starts_with("enc_"))
            .collect()
    }

    /// The decoder's channel counts; `None` for an encoder-only CAE.
    pub fn decoder_channels(&self) -> Option<[i64; 4]> {
        self.decoder.as_ref().map(|d| d.channels)
    }

    /// Whether this CAE can decode (it holds a decoder, not only an encoder).
    pub fn has_decoder(&self) -> bool {
        self.decoder.is_some()
    }

    /// Where an encoder-only CAE's weights came from (its file's `source` metadata).
    pub fn source(&self) -> Option<&str> {
        self.source.as_deref()
    }

    fn decoder(&self) -> Result<&Decoder> {
        self.decoder.as_ref().ok_or_else(|| {
            ModelError::Weights(format!(
                "this CAE holds only an encoder{}; it cannot decode or train \
                 (use a full CAE file, e.g. assets/cae.safetensors)",
                self.source
                    .as_deref()
                    .map(|s| format!(" (from {s})"))
                    .unwrap_or_default()
            ))
        })
    }

    /// β of the loss these weights were trained with (see the field's docs).
    pub fn obstacle_weight(&self) -> f64 {
        self.obstacle_weight
    }

    /// The decoder logit at and above which a pixel counts as obstacle: ln β.
    pub fn logit_threshold(&self) -> f64 {
        self.obstacle_weight.ln()
    }

    /// Reconstructed occupancy (obstacle where the logit is ≥ [`Cae::logit_threshold`]),
    /// `[n, 32, 32]` booleans on the CPU.
    pub fn reconstruct_binary(&self, grids: &[Grid]) -> Result<Tensor> {
        let x = grids_tensor(grids, self.device())?;
        let logits = tch::no_grad(|| self.decode_logits(&self.encode_tensor(&x)))?;
        Ok(logits
            .ge(self.logit_threshold())
            .f_view([-1, SIZE as i64, SIZE as i64])?
            .f_to_device(Device::Cpu)?)
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// The latent codes, `[n, 16]`, of `x` (`[n, 1, 32, 32]`).
    pub fn encode_tensor(&self, x: &Tensor) -> Tensor {
        self.encoder.forward(x)
    }

    /// Decoder logits, `[n, 1, 32, 32]`. An error for an encoder-only CAE.
    pub fn decode_logits(&self, z: &Tensor) -> Result<Tensor> {
        let d = self.decoder()?;
        let h = d.linear.forward(z).relu().view([-1, d.channels[0], 4, 4]);
        Ok(d.convs.forward(&h))
    }

    /// Batched encoding: one forward for all `grids`, no autograd.
    pub fn encode(&self, grids: &[Grid]) -> Result<Vec<[f32; LATENT]>> {
        if grids.is_empty() {
            return Ok(Vec::new());
        }
        let x = grids_tensor(grids, self.device())?;
        let z = tch::no_grad(|| self.encode_tensor(&x))
            .f_to_device(Device::Cpu)?
            .f_contiguous()?;
        let mut flat = vec![0f32; grids.len() * LATENT];
        let len = flat.len();
        z.f_copy_data(&mut flat, len)?;
        Ok(flat
            .chunks_exact(LATENT)
            .map(|c| c.try_into().expect("16 floats"))
            .collect())
    }

    /// Obstacle probabilities of the reconstructions, `[n, 32, 32]` on the CPU.
    pub fn reconstruct(&self, grids: &[Grid]) -> Result<Tensor> {
        let x = grids_tensor(grids, self.device())?;
        Ok(
            tch::no_grad(|| self.decode_logits(&self.encode_tensor(&x)))?
                .sigmoid()
                .f_view([-1, SIZE as i64, SIZE as i64])?
                .f_to_device(Device::Cpu)?,
        )
    }

    fn named(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Safetensors bytes with the format in the metadata. An encoder-only CAE writes
    /// `parts = "encoder"` and its `source` instead of the decoder's channels.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let named = self.named();
        let refs: Vec<(String, &Tensor)> = named.iter().map(|(n, t)| (n.clone(), t)).collect();
        let mut meta = BTreeMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("latent".to_string(), LATENT.to_string()),
            (
                "obstacle_weight".to_string(),
                self.obstacle_weight.to_string(),
            ),
        ]);
        match self.decoder_channels() {
            Some(chans) => {
                meta.insert(
                    "decoder_channels".to_string(),
                    serde_json::to_string(&chans).expect("[i64; 4]"),
                );
            }
            None => {
                meta.insert("parts".to_string(), ENCODER_ONLY.to_string());
                meta.insert(
                    "source".to_string(),
                    self.source.clone().unwrap_or_default(),
                );
            }
        }
        st::encode(&refs, &meta)
    }

    /// Reads [`Cae::to_bytes`] output. Missing, extra or mis-shaped tensors are errors.
    pub fn from_bytes(bytes: &[u8], device: Device) -> Result<Cae> {
        let mut d = st::decode(bytes, device)?;
        if d.meta("format")? != FORMAT {
            return Err(ModelError::Weights(format!("not {FORMAT} weights")));
        }
        let obstacle_weight: f64 = d
            .meta("obstacle_weight")?
            .parse()
            .map_err(|e| ModelError::Weights(format!("obstacle_weight: {e}")))?;
        if !(obstacle_weight.is_finite() && obstacle_weight > 0.0) {
            return Err(ModelError::Weights(format!(
                "bad obstacle_weight {obstacle_weight}"
            )));
        }
        let mut cae = match d.metadata.get("parts").map(String::as_str) {
            None => {
                let chans: [i64; 4] = serde_json::from_str(d.meta("decoder_channels")?)
                    .map_err(|e| ModelError::Weights(format!("decoder_channels: {e}")))?;
                if chans.iter().any(|&c| c < 1) {
                    return Err(ModelError::Weights(format!(
                        "bad decoder_channels {chans:?}"
                    )));
                }
                Cae::new(0, chans, device)
            }
            Some(ENCODER_ONLY) => Cae::encoder_only(d.meta("source").unwrap_or(""), device),
            Some(other) => {
                return Err(ModelError::Weights(format!(
                    "unknown CAE parts {other:?} (expected none or {ENCODER_ONLY:?})"
                )));
            }
        };
        cae.obstacle_weight = obstacle_weight;
        tch::no_grad(|| -> Result<()> {
            for (name, mut var) in cae.named() {
                let t = d.take(&name, &var.size())?;
                var.f_copy_(&t)?;
            }
            Ok(())
        })?;
        if let Some(extra) = d.tensors.keys().next() {
            return Err(ModelError::Weights(format!("unexpected tensor {extra:?}")));
        }
        Ok(cae)
    }

    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        durable::write_atomic(path, &self.to_bytes()?).map_err(durable::io("writing", path))?;
        Ok(())
    }

    pub fn load(path: impl AsRef<Path>, device: Device) -> Result<Cae> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(durable::io("reading", path))?;
        Cae::from_bytes(&bytes, device)
    }
}

/// Mean weighted BCE of `cae` on `x` (`[n, 1, 32, 32]`), as a graph node.
pub fn loss(cae: &Cae, x: &Tensor, obstacle_weight: f64) -> Result<Tensor> {
    let logits = cae.decode_logits(&cae.encode_tensor(x))?;
    let pos = Tensor::from(obstacle_weight as f32).to_device(x.device());
    Ok(logits.binary_cross_entropy_with_logits::<Tensor>(x, None, Some(pos), tch::Reduction::Mean))
}

/// One epoch's summary, passed to the progress callback.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub epochs: usize,
    pub train_loss: f64,
    /// On a held-out 5% of the generated workspaces.
    pub validation_loss: f64,
    pub validation_pixel_accuracy: f64,
    pub validation_obstacle_iou: f64,
}

/// Trains a CAE from scratch. `on_batch(done, total)` and `on_epoch(log, model so far)` report
/// progress; `on_epoch` may save the model so far.
pub fn train(
    cfg: &CaeConfig,
    device: Device,
    on_batch: impl FnMut(usize, usize),
    on_epoch: impl FnMut(&EpochLog, &Cae) -> Result<()>,
) -> Result<Cae> {
    train_from(cfg, None, device, on_batch, on_epoch)
}

/// [`train`], starting from the weights of `init` (fine-tuning) instead of fresh ones. `init`'s
/// decoder channels replace `cfg.decoder_channels`.
pub fn train_from(
    cfg: &CaeConfig,
    init: Option<&Cae>,
    device: Device,
    mut on_batch: impl FnMut(usize, usize),
    mut on_epoch: impl FnMut(&EpochLog, &Cae) -> Result<()>,
) -> Result<Cae> {
    if cfg.workspaces < 20 || cfg.batch == 0 || cfg.epochs == 0 || cfg.sources.is_empty() {
        return Err(ModelError::Config(format!(
            "need >= 20 workspaces, batch >= 1, epochs >= 1 and a source: {cfg:?}"
        )));
    }
    if !(cfg.obstacle_weight > 0.0 && cfg.lr > 0.0) {
        return Err(ModelError::Config(
            "obstacle_weight and lr must be positive".into(),
        ));
    }
    if !(cfg.lr_final_fraction > 0.0 && cfg.lr_final_fraction <= 1.0) {
        return Err(ModelError::Config(
            "lr_final_fraction must be in (0, 1]".into(),
        ));
    }
    let grids = mixed_workspaces(&cfg.sources, cfg.workspaces, cfg.seed);
    let n_val = (grids.len() / 20).max(1);
    let val = grids_tensor(&grids[..n_val], device)?;
    let data = grids_tensor(&grids[n_val..], device)?;
    let n = data.size()[0];
    if cfg.decoder_channels.iter().any(|&c| c < 1) {
        return Err(ModelError::Config(format!(
            "bad decoder_channels {:?}",
            cfg.decoder_channels
        )));
    }
    let mut cae = match init {
        Some(init) => {
            init.decoder()?;
            Cae::from_bytes(&init.to_bytes()?, device)?
        }
        None => Cae::new(cfg.seed, cfg.decoder_channels, device),
    };
    cae.obstacle_weight = cfg.obstacle_weight;
    let mut opt = nn::Adam::default().build(&cae.vs, cfg.lr)?;
    let batches = (n as usize).div_ceil(cfg.batch);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(1));
    for epoch in 1..=cfg.epochs {
        // Cosine decay from lr to lr·lr_final_fraction over the epochs (constant when 1).
        let progress = (epoch - 1) as f64 / (cfg.epochs.max(2) - 1) as f64;
        let f = cfg.lr_final_fraction;
        opt.set_lr(
            cfg.lr * (f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())),
        );
        let mut perm: Vec<i64> = (0..n).collect();
        for i in (1..perm.len()).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let perm = Tensor::from_slice(&perm).to_device(device);
        let mut total = 0.0;
        for b in 0..batches {
            let lo = (b * cfg.batch) as i64;
            let hi = ((b + 1) * cfg.batch).min(n as usize) as i64;
            let x = data.index_select(0, &perm.narrow(0, lo, hi - lo));
            let l = loss(&cae, &x, cfg.obstacle_weight)?;
            opt.backward_step(&l);
            total += l.double_value(&[]) * (hi - lo) as f64;
            on_batch((epoch - 1) * batches + b + 1, cfg.epochs * batches);
        }
        let (validation_loss, m) = tch::no_grad(|| -> Result<(f64, Metrics)> {
            let vl = loss(&cae, &val, cfg.obstacle_weight)?.double_value(&[]);
            Ok((vl, metrics_of(&cae, &val)?))
        })?;
        let log = EpochLog {
            epoch,
            epochs: cfg.epochs,
            train_loss: total / n as f64,
            validation_loss,
            validation_pixel_accuracy: m.pixel_accuracy,
            validation_obstacle_iou: m.obstacle_iou,
        };
        tracing::info!(
            epoch,
            train_loss = log.train_loss,
            validation_loss,
            pixel_accuracy = m.pixel_accuracy,
            obstacle_iou = m.obstacle_iou,
            "cae epoch"
        );
        on_epoch(&log, &cae)?;
    }
    Ok(cae)
}

/// Reconstruction quality: a pixel is predicted obstacle when its decoder logit is ≥ ln β
/// ([`Cae::logit_threshold`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub workspaces: usize,
    /// Fraction of all pixels predicted right.
    pub pixel_accuracy: f64,
    /// |predicted ∩ true obstacle| / |predicted ∪ true obstacle|, over all pixels of the set.
    pub obstacle_iou: f64,
    /// The mean of the same ratio per workspace.
    pub mean_workspace_iou: f64,
}

fn metrics_of(cae: &Cae, x: &Tensor) -> Result<Metrics> {
    let mut sums = [0f64; 4]; // correct, intersection, union, per-ws iou sum
    let n = x.size()[0];
    let chunk = 512;
    let mut start = 0;
    while start < n {
        let len = chunk.min(n - start);
        let xs = x.narrow(0, start, len);
        let pred =
            tch::no_grad(|| cae.decode_logits(&cae.encode_tensor(&xs)))?.ge(cae.logit_threshold());
        let truth = xs.ge(0.5);
        let inter = pred
            .logical_and(&truth)
            .to_kind(Kind::Float)
            .sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Float);
        let union = pred
            .logical_or(&truth)
            .to_kind(Kind::Float)
            .sum_dim_intlist(&[1i64, 2, 3][..], false, Kind::Float);
        sums[0] += pred
            .eq_tensor(&truth)
            .to_kind(Kind::Double)
            .sum(Kind::Double)
            .f_double_value(&[])?;
        sums[1] += inter.sum(Kind::Double).f_double_value(&[])?;
        sums[2] += union.sum(Kind::Double).f_double_value(&[])?;
        // A workspace with no obstacle and none predicted counts as a perfect 1.
        let per =
            (&inter / union.clamp_min(1.0)).where_self(&union.gt(0.0), &Tensor::ones_like(&inter));
        sums[3] += per.sum(Kind::Double).f_double_value(&[])?;
        start += len;
    }
    Ok(Metrics {
        workspaces: n as usize,
        pixel_accuracy: sums[0] / (n as f64 * CELLS as f64),
        obstacle_iou: if sums[2] > 0.0 {
            sums[1] / sums[2]
        } else {
            1.0
        },
        mean_workspace_iou: sums[3] / n as f64,
    })
}

/// Metrics of `cae` on `grids`.
pub fn evaluate(cae: &Cae, grids: &[Grid]) -> Result<Metrics> {
    if grids.is_empty() {
        return Err(ModelError::EmptyBatch);
    }
    metrics_of(cae, &grids_tensor(grids, cae.device())?)
}

/// The seed of the held-out evaluation sets: far from any training seed stream.
pub const EVAL_SEED: u64 = 0x5eed_e7a1_0000_0001;

#[cfg(test)]
mod tests {
    use super::*;

    fn grids(n: usize) -> Vec<Grid> {
        workspaces(Source::Level(Level::Medium), n, 3)
    }

    #[test]
    fn bytes_round_trip_exactly_and_bad_bytes_are_errors() {
        let cae = Cae::new(1, [8, 8, 4, 4], Device::Cpu);
        let bytes = cae.to_bytes().unwrap();
        let back = Cae::from_bytes(&bytes, Device::Cpu).unwrap();
        assert_eq!(back.to_bytes().unwrap(), bytes);
        assert_eq!(back.decoder_channels(), Some([8, 8, 4, 4]));
        let g = grids(5);
        assert_eq!(cae.encode(&g).unwrap(), back.encode(&g).unwrap());
        assert!(Cae::from_bytes(&bytes[..bytes.len() / 2], Device::Cpu).is_err());
        // Weights for another architecture do not load into this one's shapes silently.
        let other = Cae::new(1, [16, 8, 4, 4], Device::Cpu).to_bytes().unwrap();
        assert_eq!(
            Cae::from_bytes(&other, Device::Cpu)
                .unwrap()
                .decoder_channels(),
            Some([16, 8, 4, 4])
        );
    }

    #[test]
    fn encoding_is_batched_and_row_independent() {
        let cae = Cae::new(2, [8, 8, 4, 4], Device::Cpu);
        let g = grids(7);
        let all = cae.encode(&g).unwrap();
        assert_eq!(all.len(), 7);
        for (i, z) in all.iter().enumerate() {
            let one = cae.encode(&g[i..i + 1]).unwrap()[0];
            for k in 0..LATENT {
                assert!((z[k] - one[k]).abs() < 1e-5);
                assert!(z[k].abs() <= 1.0);
            }
        }
        assert!(all[0] != all[1], "different workspaces, different codes");
        assert!(cae.encode(&[]).unwrap().is_empty());
    }

    #[test]
    fn sources_are_written_by_name_on_the_command_line_and_in_toml() {
        for name in ["train", "medium", "rp", "rp+block", "bend", "bend+block"] {
            let s: Source = name.parse().unwrap();
            assert_eq!(s.to_string(), name);
        }
        let err = "ct".parse::<Source>().unwrap_err();
        assert!(err.contains("rp+block") && err.contains("bend"), "{err}");
        let cfg: CaeConfig = toml::from_str(r#"sources = ["medium", "rp+block", "bend"]"#).unwrap();
        assert_eq!(
            cfg.sources,
            [
                Source::Level(Level::Medium),
                Source::Relabeled(Rewrite::RpBlock),
                Source::Relabeled(Rewrite::Bend)
            ]
        );
        assert!(toml::from_str::<CaeConfig>(r#"sources = ["her-future"]"#).is_err());
        let back = toml::to_string(&cfg).unwrap();
        assert!(
            back.contains(r#"sources = ["medium", "rp+block", "bend"]"#),
            "{back}"
        );
    }

    #[test]
    fn training_lowers_the_loss_and_rp_grids_are_made() {
        for rewrite in Rewrite::ALL {
            let grids = workspaces(Source::Relabeled(rewrite), 4, 9);
            assert_eq!(grids.len(), 4, "{}", rewrite.name());
            assert!(
                grids.iter().all(|g| g.obstacle_cells() > 0),
                "{}",
                rewrite.name()
            );
            assert_eq!(rewrite.strategy().name(), rewrite.name());
            let again = workspaces(Source::Relabeled(rewrite), 4, 9);
            assert!(
                grids == again,
                "{} is not deterministic in its seed",
                rewrite.name()
            );
        }
        let cfg = CaeConfig {
            workspaces: 120,
            epochs: 3,
            batch: 16,
            lr: 3e-3,
            decoder_channels: [8, 8, 4, 4],
            sources: vec![Source::Level(Level::Train), Source::Level(Level::Hard)],
            ..Default::default()
        };
        let mut logs = Vec::new();
        train(
            &cfg,
            Device::Cpu,
            |_, _| {},
            |l, _| {
                logs.push(*l);
                Ok(())
            },
        )
        .unwrap();
        assert_eq!(logs.len(), 3);
        assert!(logs[2].train_loss < logs[0].train_loss, "{logs:?}");
        let bad = CaeConfig {
            lr_final_fraction: 0.0,
            ..cfg
        };
        assert!(matches!(
            train(&bad, Device::Cpu, |_, _| {}, |_, _| Ok(())),
            Err(ModelError::Config(_))
        ));
    }
}
