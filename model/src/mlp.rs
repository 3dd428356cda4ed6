//! Plain multi-layer perceptrons on raw tensors, plus the fused CPU optimiser step shared by the
//! DDPG networks.
//!
//! Weights are stored `[in, out]` so that a layer is one `addmm(b, x, W)`; their gradients then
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
    /// Everything in f32.
    #[default]
    F32,
    /// Mixed precision: bf16 matrix products and activations, f32 master weights, f32 losses,
    /// f32 optimiser state.
    Bf16,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16-mixed",
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "f32" | "fp32" => Ok(Precision::F32),
            "bf16" | "bf16-mixed" => Ok(Precision::Bf16),
            other => Err(format!("unknown precision {other:?}: expected f32 or bf16")),
        }
    }
}

/// A ReLU MLP: `sizes[0] → … → sizes[last]`, no activation after the last layer.
pub(crate) struct Mlp {
    /// (weight `[in, out]`, bias `[out]`) per layer.
    pub layers: Vec<(Tensor, Tensor)>,
}

impl Mlp {
    /// Hidden layers: U(±1/√fan_in) for weights and biases (PyTorch's `nn.Linear` default).
    /// Output layer: U(±`out_init`), as in Lillicrap et al.'s DDPG, so that the first outputs are
    /// small and tanh does not start saturated.
    pub fn new(sizes: &[usize], out_init: f64, seed: u64, device: Device) -> Mlp {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = sizes.len() - 1;
        let layers = (0..n)
            .map(|i| {
                let (fan_in, fan_out) = (sizes[i], sizes[i + 1]);
                let bound = if i + 1 == n {
                    out_init
                } else {
                    1.0 / (fan_in as f64).sqrt()
                };
                let mut draw = |count: usize| -> Vec<f32> {
                    (0..count)
                        .map(|_| rng.random_range(-bound..bound) as f32)
                        .collect()
                };
                let w = Tensor::from_slice(&draw(fan_in * fan_out))
                    .reshape([fan_in as i64, fan_out as i64])
                    .to_device(device)
                    .set_requires_grad(true);
                let b = Tensor::from_slice(&draw(fan_out))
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
        let last = self.layers.len() - 1;
        let mut h = match precision {
            Precision::F32 => x.shallow_clone(),
            Precision::Bf16 => x.to_kind(Kind::BFloat16),
        };
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = match precision {
                Precision::F32 => b.addmm(&h, w),
                Precision::Bf16 => b
                    .to_kind(Kind::BFloat16)
                    .addmm(&h, &w.to_kind(Kind::BFloat16)),
            };
            if i != last {
                h = h.relu();
            }
        }
        h.to_kind(Kind::Float)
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
        Ok(fused_step(&params, &targets, m, v, &grads, hp))
    } else {
        tensor_step(&params, &targets, m, v, &grads, hp)
    }
}

fn clip_scale(norm: f64, max: Option<f64>) -> f64 {
    match max {
        // Same rule as torch.nn.utils.clip_grad_norm_.
        Some(max) if norm > max => max / (norm + 1e-6),
        _ => 1.0,
    }
}

/// Views a CPU f32 contiguous tensor as a mutable slice.
///
/// # Safety
/// `t` must be a CPU, f32, contiguous tensor, and no other live slice may alias its storage.
// A tch `Tensor` handle owns shared, interior-mutable libtorch storage, so a `&Tensor` is all
// libtorch itself needs to write; the caller guarantees exclusivity (see Safety).
#[allow(clippy::mut_from_ref)]
unsafe fn as_mut_slice(t: &Tensor) -> &mut [f32] {
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel()) }
}

fn fused_step(
    params: &[&Tensor],
    targets: &[&Tensor],
    m: &[Tensor],
    v: &[Tensor],
    grads: &[Tensor],
    hp: StepParams,
) -> f64 {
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

fn tensor_step(
    params: &[&Tensor],
    targets: &[&Tensor],
    m: &[Tensor],
    v: &[Tensor],
    grads: &[Tensor],
    hp: StepParams,
) -> Result<f64> {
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
            let a = Mlp::new(&sizes, 3e-3, 1, Device::Cpu);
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
