//! Plain multi-layer perceptrons on raw tensors, their hand-written backward, and the fused CPU
//! optimiser step shared by the DDPG networks.
//!
//! Layout:
//! - [`Mlp`]: the parameters; [`Mlp::weights`] gives a [`Weights`] view for one use.
//! - [`Weights`] + [`Trace`]: forward, `param_grads`, `input_grad` — what `Ddpg::update` runs
//!   instead of autograd (thin products, folded first-layer bias, bf16 wide layers).
//! - [`optimizer_step`]: clipping, Adam, decay and the soft target update, fused on the CPU.
//!
//! Weights are stored `[in, out]` so that a layer is one product `x · W`; their gradients then
//! come back contiguous, which the fused optimiser needs. Initialisation draws from a seeded
//! ChaCha stream in Rust, so it does not depend on libtorch's global generator.

use crate::error::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// Arithmetic used for the matrix products.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// `bf16` where the hardware makes it pay (a CPU with AMX-BF16 units), `f32` elsewhere
    /// (CUDA included, where it was not measured). Resolved once, when the learner is built
    /// ([`Precision::resolve`]). The default: on this project's machine bf16 is 1.5× faster and
    /// learned as well as f32 (`configs/evidence/`, ARCHITECTURE.md).
    #[default]
    Auto,
    /// Everything in f32.
    F32,
    /// Mixed precision: the products of the wide layers (both sides ≥ 128, e.g. 400 × 300) in
    /// bf16, forward and backward; everything else (thin input/output layers, activations,
    /// losses, master weights, optimiser state) in f32.
    Bf16,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::Auto => "auto",
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16-mixed",
        }
    }

    /// The concrete precision on `device`: `Auto` becomes `Bf16` on a CPU with AMX-BF16 and
    /// `F32` elsewhere; `F32` and `Bf16` stay as they are.
    pub fn resolve(self, device: Device) -> Precision {
        match self {
            Precision::Auto if device == Device::Cpu && cpu_has_amx_bf16() => Precision::Bf16,
            Precision::Auto => Precision::F32,
            p => p,
        }
    }
}

/// Whether this CPU has AMX-BF16 tiles (the `amx_bf16` flag of `/proc/cpuinfo`; false where that
/// file does not exist).
pub fn cpu_has_amx_bf16() -> bool {
    static HAS: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *HAS.get_or_init(|| {
        std::fs::read_to_string("/proc/cpuinfo")
            .map(|s| {
                s.lines()
                    .filter(|l| l.starts_with("flags"))
                    .any(|l| l.split_whitespace().any(|f| f == "amx_bf16"))
            })
            .unwrap_or(false)
    })
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(Precision::Auto),
            "f32" | "fp32" => Ok(Precision::F32),
            "bf16" | "bf16-mixed" => Ok(Precision::Bf16),
            other => Err(format!(
                "unknown precision {other:?}: expected auto, f32 or bf16"
            )),
        }
    }
}

/// How a fresh network's weights are drawn ([`Mlp::new`]; `[ddpg] init`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Init {
    /// U(±1/√fan_in) hidden layers, U(±`out_init`) output layers (ours).
    #[default]
    Uniform,
    /// Glorot-uniform weights and zero biases everywhere (Keras' defaults, the authors').
    Keras,
}

/// A ReLU MLP: `sizes[0] → … → sizes[last]`, no activation after the last layer.
pub(crate) struct Mlp {
    /// (weight `[in, out]`, bias `[out]`) per layer.
    pub layers: Vec<(Tensor, Tensor)>,
}

impl Mlp {
    /// Initial weights by `init`:
    /// - [`Init::Uniform`] (ours): hidden layers U(±1/√fan_in) for weights and biases (PyTorch's
    ///   `nn.Linear` default); the output layer U(±`out_init`), as in Lillicrap et al.'s DDPG, so
    ///   that the first outputs are small and tanh does not start saturated.
    /// - [`Init::Keras`] (the authors'): every layer, output included, Glorot-uniform weights
    ///   U(±√(6 / (fan_in + fan_out))) and zero biases, Keras' `Dense` defaults; `out_init` is
    ///   not used.
    pub fn new(sizes: &[usize], init: Init, out_init: f64, seed: u64, device: Device) -> Mlp {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let (fan_in, fan_out) = (sizes[i], sizes[i + 1]);
                let (bound, bias_bound) = match init {
                    Init::Uniform if i + 1 == n => (out_init, out_init),
                    Init::Uniform => {
                        let b = 1.0 / (fan_in as f64).sqrt();
                        (b, b)
                    }
                    Init::Keras => ((6.0 / (fan_in + fan_out) as f64).sqrt(), 0.0),
                };
                let mut draw = |count: usize, bound: f64| -> Vec<f32> {
                    if bound == 0.0 {
                        return vec![0.0; count];
                    }
                    (0..count)
                        .map(|_| rng.random_range(-bound..bound) as f32)
                        .collect()
                };
                let w = Tensor::from_slice(&draw(fan_in * fan_out, bound))
                    .reshape([fan_in as i64, fan_out as i64])
                    .to_device(device)
                    .set_requires_grad(true);
                let b = Tensor::from_slice(&draw(fan_out, bias_bound))
                    .to_device(device)
                    .set_requires_grad(true);
                (w, b)
            })
            .collect();
        Mlp { layers }
    }

    /// A detached deep copy with the same requires-grad flag on every tensor.
    pub fn deep_copy(&self, requires_grad: bool) -> Mlp {
        let layers = self
            .layers
            .iter()
            .map(|(w, b)| {
                (
                    w.detach().copy().set_requires_grad(requires_grad),
                    b.detach().copy().set_requires_grad(requires_grad),
                )
            })
            .collect();
        Mlp { layers }
    }

    pub fn params(&self) -> Vec<&Tensor> {
        self.layers.iter().flat_map(|(w, b)| [w, b]).collect()
    }

    /// `(name, tensor)` pairs: `{prefix}.l{i}.weight` / `.bias`.
    pub fn named<'a>(&'a self, prefix: &str) -> Vec<(String, &'a Tensor)> {
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(i, (w, b))| {
                [
                    (format!("{prefix}.l{i}.weight"), w),
                    (format!("{prefix}.l{i}.bias"), b),
                ]
            })
            .collect()
    }

    /// Expected shapes of `params()`, in order.
    pub fn shapes(sizes: &[usize]) -> Vec<Vec<i64>> {
        sizes
            .windows(2)
            .flat_map(|p| [vec![p[0] as i64, p[1] as i64], vec![p[1] as i64]])
            .collect()
    }

    /// Copies values into this network's tensors (no autograd history).
    pub fn copy_from(&mut self, values: &[Tensor]) -> Result<()> {
        tch::no_grad(|| -> Result<()> {
            for (dst, src) in self.layers.iter_mut().flat_map(|(w, b)| [w, b]).zip(values) {
                dst.f_copy_(src)?;
            }
            Ok(())
        })
    }

    pub fn forward(&self, x: &Tensor, precision: Precision) -> Tensor {
        self.weights(precision).forward(x)
    }

    /// The weights for `precision`'s forwards and backwards, detached from autograd (f32 views
    /// of the parameters; in bf16 also a bf16 copy of each wide weight; the narrow first layer
    /// also as weight-and-bias rows).
    pub fn weights(&self, precision: Precision) -> Weights {
        Weights {
            layers: self
                .layers
                .iter()
                .map(|(w, b)| {
                    let w = w.detach();
                    let (fan_in, fan_out) = (w.size()[0], w.size()[1]);
                    let wide = fan_in >= MIN_BF16_SIDE && fan_out >= MIN_BF16_SIDE;
                    let w16 =
                        (precision == Precision::Bf16 && wide).then(|| w.to_kind(Kind::BFloat16));
                    let b = b.detach();
                    let folded = (w16.is_none() && fan_in <= MAX_FOLDED_IN && fan_out > THIN)
                        .then(|| Tensor::cat(&[&w, &b.view([1, fan_out])], 0));
                    Layer { w, b, w16, folded }
                })
                .collect(),
        }
    }
}

/// In bf16, a layer's products run in bf16 when both its sides are at least this wide (the
/// 400 × 300 layers: AMX does them ~3× faster than f32 here). Thin layers (20–22 inputs, 1–2
/// outputs) and small ones (the quick configs' 64 × 64) stay f32: their products cost about the
/// same in both precisions, and the casts around them would only add time (measured with
/// `examples/op_probe.rs`).
const MIN_BF16_SIDE: i64 = 128;

/// A product with at most this many output columns is "thin" (see [`product`]).
const THIN: i64 = 4;

/// A narrow f32 layer (at most this many inputs: the 20–22 of the first layers) has its bias
/// folded into its product as an extra weight row against a column of ones: MKL's `addmm` at
/// `[256, 22] · [22, 400]` costs ~66 µs against ~29 µs for the plain product (`op_probe`), and
/// the weight gradient then carries the bias gradient in its last row.
const MAX_FOLDED_IN: i64 = 64;

/// `a · b`. A thin product (≤ 4 output columns) is computed as `(bᵀ · aᵀ)ᵀ`: MKL runs
/// `[256, 300] · [300, 2]` in ~21 µs and its transposed form in ~6 µs here (`op_probe`). The
/// result may be a transposed view.
fn product(a: &Tensor, b: &Tensor) -> Tensor {
    if b.size()[1] <= THIN {
        b.tr().mm(&a.tr()).tr()
    } else {
        a.mm(b)
    }
}

struct Layer {
    /// `[in, out]`, f32.
    w: Tensor,
    /// `[out]`, f32.
    b: Tensor,
    /// bf16 copy of `w` when this layer's products run in bf16.
    w16: Option<Tensor>,
    /// `[in + 1, out]`: `w` with `b` as its last row, for a narrow f32 layer (`MAX_FOLDED_IN`).
    folded: Option<Tensor>,
}

/// An MLP's weights with forwards and a hand-written backward.
///
/// The learner's update differentiates through these instead of autograd: no graph is recorded,
/// and only the products needed are computed (no critic weight gradients in the actor step, and
/// only the action columns of the critic's first-layer input gradient). Activations, biases,
/// ReLUs and everything at the boundary are f32; in bf16 the wide layers' products (forward,
/// weight gradient, input gradient) run in bf16 with f32 master weights. Thin products run
/// transposed and the narrow first layer carries its bias as an extra weight row (both measured
/// faster in MKL). Tests check every gradient against autograd.
pub(crate) struct Weights {
    layers: Vec<Layer>,
}

/// What the backward needs from a forward: each layer's input (f32; a hidden layer's input is
/// the previous ReLU's output, hence also its mask), and, where the product consumed something
/// else, that: the bf16 copy (bf16 layers) or the input with its column of ones (folded layers).
pub(crate) struct Trace {
    inputs: Vec<(Tensor, Option<Tensor>)>,
}

impl Weights {
    /// The last layer's output (no activation), f32.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.run(x, None)
    }

    /// [`Weights::forward`], keeping what the backward needs.
    pub fn forward_traced(&self, x: &Tensor) -> (Tensor, Trace) {
        let mut inputs = Vec::with_capacity(self.layers.len());
        let out = self.run(x, Some(&mut inputs));
        (out, Trace { inputs })
    }

    fn run(&self, x: &Tensor, mut trace: Option<&mut Vec<(Tensor, Option<Tensor>)>>) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.to_kind(Kind::Float);
        for (i, layer) in self.layers.iter().enumerate() {
            let (z, h16) = match (&layer.w16, &layer.folded) {
                // bf16 · bf16 + f32 bias promotes to f32 in the same op.
                (Some(w16), _) => {
                    let h16 = h.to_kind(Kind::BFloat16);
                    (h16.mm(w16) + &layer.b, Some(h16))
                }
                (None, Some(folded)) => {
                    let ones = Tensor::ones([h.size()[0], 1], (Kind::Float, h.device()));
                    let h1 = Tensor::cat(&[&h, &ones], 1);
                    (h1.mm(folded), Some(h1))
                }
                (None, None) if layer.w.size()[1] <= THIN => {
                    (product(&h, &layer.w) + &layer.b, None)
                }
                (None, None) => (layer.b.addmm(&h, &layer.w), None),
            };
            if let Some(t) = trace.as_deref_mut() {
                t.push((h, h16));
            }
            h = if i == last { z } else { z.relu() };
        }
        h
    }

    /// Gradients of every weight and bias (`[dW0, db0, dW1, …]`, f32, the order of
    /// [`Mlp::params`]) for the output gradient `d_out` (f32).
    pub fn param_grads(&self, trace: &Trace, d_out: &Tensor) -> Vec<Tensor> {
        let mut dz = d_out.shallow_clone();
        let mut grads = Vec::with_capacity(2 * self.layers.len());
        for i in (0..self.layers.len()).rev() {
            let dzp = self.in_layer_precision(i, &dz);
            let dw = self.weight_grad(i, trace, &dzp);
            if self.layers[i].folded.is_some() {
                // The folded product's gradient: the weight rows, then the bias row.
                let fan_in = self.layers[i].w.size()[0];
                grads.push(dw.narrow(0, fan_in, 1).view([-1]));
                grads.push(dw.narrow(0, 0, fan_in));
            } else {
                grads.push(dz.sum_dim_intlist(&[0i64][..], false, Kind::Float));
                grads.push(dw);
            }
            if i > 0 {
                dz = self.back_through(i, trace, &dzp);
            }
        }
        grads.reverse();
        grads
    }

    /// Gradient of the input columns `start..start + len` (f32) for the output gradient `d_out`;
    /// no weight gradient is computed.
    pub fn input_grad(&self, trace: &Trace, d_out: &Tensor, start: i64, len: i64) -> Tensor {
        let mut dz = d_out.shallow_clone();
        for i in (1..self.layers.len()).rev() {
            dz = self.back_through(i, trace, &self.in_layer_precision(i, &dz));
        }
        let first = &self.layers[0];
        product(&dz, &first.w.narrow(0, start, len).tr())
    }

    /// `dz` in the precision layer `i`'s products run in (a bf16 copy for a bf16 layer).
    fn in_layer_precision(&self, i: usize, dz: &Tensor) -> Tensor {
        match self.layers[i].w16 {
            Some(_) => dz.to_kind(Kind::BFloat16),
            None => dz.shallow_clone(),
        }
    }

    /// Layer `i`'s weight gradient (f32) from its output gradient `dzp` in the layer's precision,
    /// against what its product consumed (for a folded layer the bias gradient is the last row).
    fn weight_grad(&self, i: usize, trace: &Trace, dzp: &Tensor) -> Tensor {
        let (input, consumed) = &trace.inputs[i];
        let x = consumed.as_ref().unwrap_or(input);
        match self.layers[i].w16 {
            Some(_) => x.tr().mm(dzp).to_kind(Kind::Float),
            None => product(&x.tr(), dzp),
        }
    }

    /// From layer `i`'s output gradient `dzp` (in the layer's precision) to the f32 gradient of
    /// layer `i − 1`'s output, through `W_i` and the ReLU between them.
    fn back_through(&self, i: usize, trace: &Trace, dzp: &Tensor) -> Tensor {
        let layer = &self.layers[i];
        let dx = match &layer.w16 {
            Some(w16) => dzp.mm(&w16.tr()).to_kind(Kind::Float),
            None => product(dzp, &layer.w.tr()),
        };
        trace.inputs[i].0.threshold_backward(&dx, 0.0)
    }
}

/// Adam hyper-parameters for one step of one network.
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepParams {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Coefficient λ of the L2 penalty λ·Σ‖W‖² added to the loss (weights only): gradient 2λW.
    pub l2: f64,
    /// Decoupled (AdamW) decay: W ← W·(1 − lr·λ) (weights only).
    pub decoupled: f64,
    pub max_grad_norm: Option<f64>,
    /// Soft target update rate.
    pub tau: f64,
    /// Adam step number, starting at 1.
    pub t: u64,
}

/// One optimiser step for `net`: L2 gradient term, global-norm clipping, Adam, decoupled decay,
/// then the soft update of `target`. Returns the global gradient norm before clipping.
///
/// On the CPU with f32 contiguous tensors this is two fused passes in Rust over the memory
/// (`fused_step`); elsewhere (CUDA) it is the same arithmetic in libtorch tensor ops
/// (`tensor_step`). A test checks that the two agree.
pub(crate) fn optimizer_step(
    net: &Mlp,
    target: &Mlp,
    m: &[Tensor],
    v: &[Tensor],
    grads: &[Tensor],
    hp: StepParams,
    allow_fused: bool,
) -> Result<f64> {
    let params = net.params();
    let targets = target.params();
    let grads: Vec<Tensor> = grads
        .iter()
        .zip(&params)
        .map(|(g, p)| {
            if g.defined() {
                g.shallow_clone()
            } else {
                p.zeros_like()
            }
        })
        .collect();
    let tensors = StepTensors {
        params: &params,
        targets: &targets,
        m,
        v,
        grads: &grads,
    };
    let fusable =
        |t: &Tensor| t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous();
    let all: Vec<&Tensor> = params
        .iter()
        .copied()
        .chain(targets.iter().copied())
        .chain(m)
        .chain(v)
        .collect();
    if allow_fused && all.iter().all(|t| fusable(t)) {
        let grads: Vec<Tensor> = grads
            .iter()
            .map(|g| g.to_kind(Kind::Float).contiguous())
            .collect();
        Ok(fused_step(
            StepTensors {
                grads: &grads,
                ..tensors
            },
            hp,
        ))
    } else {
        tensor_step(tensors, hp)
    }
}

fn clip_scale(norm: f64, max: Option<f64>) -> f64 {
    match max {
        // Same rule as torch.nn.utils.clip_grad_norm_.
        Some(max) if norm > max => max / (norm + 1e-6),
        _ => 1.0,
    }
}

/// The tensors of one optimiser step, index-aligned: each parameter with its target copy, its
/// Adam moments and its gradient.
#[derive(Clone, Copy)]
struct StepTensors<'a> {
    params: &'a [&'a Tensor],
    targets: &'a [&'a Tensor],
    m: &'a [Tensor],
    v: &'a [Tensor],
    grads: &'a [Tensor],
}

/// Views a CPU f32 contiguous tensor as a mutable slice.
///
/// # Safety
/// `t` must be a CPU, f32, contiguous tensor, and no other live slice may alias its storage.
// A tch `Tensor` handle owns shared, interior-mutable libtorch storage, so a `&Tensor` is all
// libtorch itself needs to write; the caller guarantees exclusivity (see Safety).
#[allow(clippy::mut_from_ref)]
unsafe fn as_mut_slice(t: &Tensor) -> &mut [f32] {
    // SAFETY: the caller's contract: `data_ptr` points at `numel` contiguous f32 values on the
    // CPU that nothing else borrows while the slice lives.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel()) }
}

/// The fused step, compiled twice: with AVX2 + FMA for CPUs that have them (picked at run time,
/// so the binary stays portable), and for the baseline x86-64 target. Rust does not contract
/// `a * b + c` into FMAs, so both compute the same IEEE operations and give identical results.
fn fused_step(t: StepTensors<'_>, hp: StepParams) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { fused_step_avx2(t, hp) };
    }
    fused_step_body(t, hp)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fused_step_avx2(t: StepTensors<'_>, hp: StepParams) -> f64 {
    fused_step_body(t, hp)
}

#[inline(always)]
fn fused_step_body(t: StepTensors<'_>, hp: StepParams) -> f64 {
    let StepTensors {
        params,
        targets,
        m,
        v,
        grads,
    } = t;
    // Pass 1: global norm of the total gradient g + 2λW.
    let mut sumsq = 0f64;
    for (i, (p, g)) in params.iter().zip(grads).enumerate() {
        let l2 = if i % 2 == 0 {
            (2.0 * hp.l2) as f32
        } else {
            0.0
        };
        // SAFETY: all tensors were checked to be CPU f32 contiguous; these are read-only uses of
        // distinct allocations (params, grads) within this function.
        let (p, g) = unsafe { (as_mut_slice(p) as &[f32], as_mut_slice(g) as &[f32]) };
        let mut acc = [0f32; 16];
        let (pc, gc) = (p.chunks_exact(16), g.chunks_exact(16));
        let (pr, gr) = (pc.remainder(), gc.remainder());
        for (pc, gc) in pc.zip(gc) {
            for k in 0..16 {
                let x = gc[k] + l2 * pc[k];
                acc[k] += x * x;
            }
        }
        let mut s: f64 = acc.iter().map(|&a| a as f64).sum();
        for (p, g) in pr.iter().zip(gr) {
            let x = g + l2 * p;
            s += (x * x) as f64;
        }
        sumsq += s;
    }
    let norm = sumsq.sqrt();
    let scale = clip_scale(norm, hp.max_grad_norm) as f32;
    // Pass 2: Adam (+ decoupled decay) and the soft target update, element by element.
    let t = hp.t as i32;
    let bc1 = 1.0 - hp.beta1.powi(t);
    let bc2 = 1.0 - hp.beta2.powi(t);
    let step_size = (hp.lr / bc1) as f32;
    let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
    let (b1, b2, eps, tau) = (
        hp.beta1 as f32,
        hp.beta2 as f32,
        hp.eps as f32,
        hp.tau as f32,
    );
    for (i, (((p, tg), (m, v)), g)) in params
        .iter()
        .zip(targets)
        .zip(m.iter().zip(v))
        .zip(grads)
        .enumerate()
    {
        let weight = i % 2 == 0;
        let l2 = if weight { (2.0 * hp.l2) as f32 } else { 0.0 };
        let decay = if weight {
            (1.0 - hp.lr * hp.decoupled) as f32
        } else {
            1.0
        };
        // SAFETY: CPU f32 contiguous (checked by the caller); p, target, m, v and g are five
        // distinct allocations, so the mutable slices do not alias.
        let (p, tg, m, v, g) = unsafe {
            (
                as_mut_slice(p),
                as_mut_slice(tg),
                as_mut_slice(m),
                as_mut_slice(v),
                as_mut_slice(g) as &[f32],
            )
        };
        for ((((p, tg), m), v), g) in p
            .iter_mut()
            .zip(tg.iter_mut())
            .zip(m.iter_mut())
            .zip(v.iter_mut())
            .zip(g)
        {
            let gk = (g + l2 * *p) * scale;
            let mk = b1 * *m + (1.0 - b1) * gk;
            let vk = b2 * *v + (1.0 - b2) * gk * gk;
            let pk = *p * decay - step_size * mk / (vk.sqrt() * inv_sqrt_bc2 + eps);
            *m = mk;
            *v = vk;
            *p = pk;
            *tg += tau * (pk - *tg);
        }
    }
    norm
}

fn tensor_step(t: StepTensors<'_>, hp: StepParams) -> Result<f64> {
    let StepTensors {
        params,
        targets,
        m,
        v,
        grads,
    } = t;
    tch::no_grad(|| {
        let total: Vec<Tensor> = params
            .iter()
            .zip(grads)
            .enumerate()
            .map(|(i, (p, g))| {
                let g = g.to_kind(Kind::Float);
                if i % 2 == 0 && hp.l2 != 0.0 {
                    g + *p * (2.0 * hp.l2)
                } else {
                    g
                }
            })
            .collect();
        let norms: Vec<Tensor> = total.iter().map(|g| g.square().sum(Kind::Double)).collect();
        let norm = Tensor::stack(&norms, 0)
            .sum(Kind::Double)
            .sqrt()
            .f_double_value(&[])?;
        let scale = clip_scale(norm, hp.max_grad_norm);
        let t = hp.t as i32;
        let bc1 = 1.0 - hp.beta1.powi(t);
        let bc2 = 1.0 - hp.beta2.powi(t);
        for (i, (((p, tg), (m, v)), g)) in params
            .iter()
            .zip(targets)
            .zip(m.iter().zip(v))
            .zip(&total)
            .enumerate()
        {
            let (mut p, mut tg, mut m, mut v) = (
                p.shallow_clone(),
                tg.shallow_clone(),
                m.shallow_clone(),
                v.shallow_clone(),
            );
            let g = g * scale;
            if i % 2 == 0 && hp.decoupled != 0.0 {
                let _ = p.f_mul_scalar_(1.0 - hp.lr * hp.decoupled)?;
            }
            let _ = m.f_mul_scalar_(hp.beta1)?;
            let _ = m.f_add_(&(&g * (1.0 - hp.beta1)))?;
            let _ = v.f_mul_scalar_(hp.beta2)?;
            let _ = v.f_add_(&(g.square() * (1.0 - hp.beta2)))?;
            let denom = v.sqrt() / bc2.sqrt() + hp.eps;
            let _ = p.f_sub_(&(&m / denom * (hp.lr / bc1)))?;
            let _ = tg.f_add_(&((&p - &tg) * hp.tau))?;
        }
        Ok(norm)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative L2 error of `got` against `want`.
    fn rel_err(got: &Tensor, want: &Tensor) -> f64 {
        let d = (got.to_kind(Kind::Double) - want.to_kind(Kind::Double)).norm();
        d.double_value(&[])
            / want
                .to_kind(Kind::Double)
                .norm()
                .double_value(&[])
                .max(1e-30)
    }

    /// The autograd reference: the same network as tensor ops on the parameters, with the wide
    /// layers' products on bf16 casts of their input and weight in bf16 (the casts' own backward
    /// rounds the gradients the same way the hand-written one does).
    fn autograd_forward(net: &Mlp, x: &Tensor, precision: Precision) -> Tensor {
        let last = net.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (i, (w, b)) in net.layers.iter().enumerate() {
            let wide = w.size()[0] >= MIN_BF16_SIDE && w.size()[1] >= MIN_BF16_SIDE;
            h = if precision == Precision::Bf16 && wide {
                h.to_kind(Kind::BFloat16).mm(&w.to_kind(Kind::BFloat16)) + b
            } else {
                b.addmm(&h, w)
            };
            if i != last {
                h = h.relu();
            }
        }
        h
    }

    /// Hand-written weight and input gradients equal autograd's on the same arithmetic, in f32
    /// and in bf16 (whose wide layer really runs in bf16); and bf16 stays within bf16 rounding
    /// of f32. Two outputs exercise the thin-product path, 130 × 140 the bf16 one, 6 inputs the
    /// folded-bias one.
    #[test]
    fn hand_written_gradients_match_autograd() {
        let net = Mlp::new(&[6, 130, 140, 2], Init::Uniform, 0.3, 5, Device::Cpu);
        let x = rand_tensor(&[9, 6], 1.0, 1).set_requires_grad(true);
        let d_out = rand_tensor(&[9, 2], 1.0, 2);
        let reference = |precision| {
            let out = autograd_forward(&net, &x, precision);
            let mut inputs: Vec<&Tensor> = net.params();
            inputs.push(&x);
            let loss = (&out * &d_out).sum(Kind::Float);
            let grads = Tensor::run_backward(&[loss], &inputs, false, false);
            (out.detach(), grads)
        };
        let (_, f32_grads) = reference(Precision::F32);
        for precision in [Precision::F32, Precision::Bf16] {
            let (out, want) = reference(precision);
            let w = net.weights(precision);
            let bf16_layers: Vec<bool> = w.layers.iter().map(|l| l.w16.is_some()).collect();
            let expected = [false, precision == Precision::Bf16, false];
            assert_eq!(bf16_layers, expected, "{precision:?}");
            let folded: Vec<bool> = w.layers.iter().map(|l| l.folded.is_some()).collect();
            assert_eq!(
                folded,
                [true, false, false],
                "{precision:?}: the narrow first layer"
            );
            let _g = tch::no_grad_guard();
            let (y, trace) = w.forward_traced(&x);
            assert!(rel_err(&y, &out) < 1e-5, "{precision:?} forward");
            let mut got = w.param_grads(&trace, &d_out);
            assert_eq!(got.len(), 6);
            got.push(w.input_grad(&trace, &d_out, 2, 3));
            let want_x = want[6].narrow(1, 2, 3);
            let wants: Vec<&Tensor> = want[..6].iter().chain([&want_x]).collect();
            for (i, (g, r)) in got.iter().zip(wants).enumerate() {
                assert_eq!(g.size(), r.size(), "gradient {i} shape");
                assert_eq!(g.kind(), Kind::Float);
                let e = rel_err(g, r);
                assert!(e < 1e-4, "{precision:?} gradient {i}: relative error {e}");
            }
            // bf16 against f32: within bf16 rounding (8 mantissa bits), not a different function.
            for (i, (g, r)) in got.iter().zip(&f32_grads).take(6).enumerate() {
                let e = rel_err(g, r);
                assert!(
                    e < 0.1,
                    "{precision:?} gradient {i} vs f32: relative error {e}"
                );
            }
        }
    }

    fn rand_tensor(shape: &[i64], scale: f64, seed: i64) -> Tensor {
        tch::manual_seed(seed);
        Tensor::randn(shape, (Kind::Float, Device::Cpu)) * scale
    }

    /// The fused CPU step and the tensor-op step agree on identical inputs, over several steps,
    /// with clipping active, L2 or decoupled decay, and gradients spanning many magnitudes.
    #[test]
    fn fused_step_matches_tensor_ops() {
        for (l2, decoupled, clip) in [
            (0.001, 0.0, Some(0.5)),
            (0.0, 0.01, None),
            (0.0, 0.0, Some(100.0)),
        ] {
            let sizes = [5, 7, 3];
            let a = Mlp::new(&sizes, Init::Uniform, 3e-3, 1, Device::Cpu);
            let b = a.deep_copy(true);
            let (ta, tb) = (a.deep_copy(false), a.deep_copy(false));
            let zeros = |n: &Mlp| {
                n.params()
                    .iter()
                    .map(|p| p.zeros_like().detach())
                    .collect::<Vec<_>>()
            };
            let (ma, va, mb, vb) = (zeros(&a), zeros(&a), zeros(&b), zeros(&b));
            for t in 1..=5u64 {
                let grads: Vec<Tensor> = a
                    .params()
                    .iter()
                    .enumerate()
                    .map(|(i, p)| {
                        rand_tensor(
                            &p.size(),
                            10f64.powi(-(i as i32) * 2),
                            t as i64 * 10 + i as i64,
                        )
                    })
                    .collect();
                let hp = StepParams {
                    lr: 1e-2,
                    beta1: 0.9,
                    beta2: 0.999,
                    eps: 1e-8,
                    l2,
                    decoupled,
                    max_grad_norm: clip,
                    tau: 0.1,
                    t,
                };
                let na = optimizer_step(&a, &ta, &ma, &va, &grads, hp, true).unwrap();
                let nb = optimizer_step(&b, &tb, &mb, &vb, &grads, hp, false).unwrap();
                assert!((na - nb).abs() <= 1e-5 * na, "norms {na} vs {nb}");
                let xs: Vec<&Tensor> = a
                    .params()
                    .into_iter()
                    .chain(ta.params())
                    .chain(&ma)
                    .chain(&va)
                    .collect();
                let ys: Vec<&Tensor> = b
                    .params()
                    .into_iter()
                    .chain(tb.params())
                    .chain(&mb)
                    .chain(&vb)
                    .collect();
                for (x, y) in xs.into_iter().zip(ys) {
                    let d = (x - y).abs().max().double_value(&[]);
                    let s = x.abs().max().double_value(&[]);
                    assert!(
                        d <= 1e-4 * s.max(1e-12),
                        "step {t}: differ by {d} (scale {s})"
                    );
                }
            }
        }
    }
}
