//! The learner benchmark behind `hwr bench learner`: DDPG updates per second on synthetic
//! batches, with a per-phase profile.

use crate::ddpg::{Batch, Ddpg, DdpgConfig, PhaseTimes, update_macs_per_sample};
use crate::error::Result;
use serde::Serialize;
use std::time::Instant;
use tch::{Device, Tensor};

/// What to measure.
#[derive(Clone, Debug)]
pub struct LearnerBenchConfig {
    pub ddpg: DdpgConfig,
    pub batch: usize,
    pub warmup: usize,
    /// Timed rounds; the report gives their median.
    pub rounds: usize,
    pub updates_per_round: usize,
    pub device: Device,
    /// Also time the unfused (tensor-op) optimiser path, as an in-process baseline.
    pub compare_unfused: bool,
}

impl Default for LearnerBenchConfig {
    fn default() -> Self {
        LearnerBenchConfig {
            ddpg: DdpgConfig::default(),
            batch: 256,
            warmup: 50,
            rounds: 7,
            updates_per_round: 200,
            device: Device::Cpu,
            compare_unfused: false,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct LearnerBenchReport {
    /// Median over rounds.
    pub updates_per_s: f64,
    pub updates_per_s_min: f64,
    pub updates_per_s_max: f64,
    pub ms_per_update: f64,
    /// Matrix-product GFLOP/s at the median rate (see `update_macs_per_sample`).
    pub gflops: f64,
    pub gflop_per_update: f64,
    pub precision: &'static str,
    pub threads: i32,
    pub batch: usize,
    pub rounds: usize,
    pub updates_per_round: usize,
    pub device: String,
    /// Mean milliseconds per phase, from a separate profiled round.
    pub phases_ms: PhaseTimes,
    /// Median updates/s of the same model with the tensor-op optimiser, if asked for.
    pub unfused_updates_per_s: Option<f64>,
    /// The roofline: the best GFLOP/s libtorch reaches on this update's largest matrix
    /// products alone, at this thread count and device ([`gemm_peak`]).
    pub gemm: GemmPeak,
    /// `gemm.gflops / gflop_per_update`: updates/s if every multiply-add of an update ran at
    /// that rate and nothing else took time. No implementation of this update beats it here.
    pub roofline_updates_per_s: f64,
    /// `updates_per_s / roofline_updates_per_s`.
    pub fraction_of_roofline: f64,
}

/// The best rate of the three products a hidden layer's update needs: forward
/// `[batch, k] × [k, n]`, weight gradient `[k, batch] × [batch, n]` and input gradient
/// `[batch, n] × [n, k]`, f32, each timed for at least 0.2 s after a warm-up.
#[derive(Clone, Debug, Serialize)]
pub struct GemmPeak {
    /// `[batch, k, n]` of the layer measured: the critic's largest hidden product.
    pub shape: [usize; 3],
    /// GFLOP/s of forward, weight gradient and input gradient.
    pub products_gflops: [f64; 3],
    /// The best of the three.
    pub gflops: f64,
}

/// Measures [`GemmPeak`] for a `[batch, k] × [k, n]` layer on `device`, with libtorch's
/// current thread count.
pub fn gemm_peak(batch: usize, k: usize, n: usize, device: Device) -> GemmPeak {
    let _g = tch::no_grad_guard();
    let (b, k_, n_) = (batch as i64, k as i64, n as i64);
    let opts = (tch::Kind::Float, device);
    let pairs = [
        (Tensor::randn([b, k_], opts), Tensor::randn([k_, n_], opts)),
        (Tensor::randn([k_, b], opts), Tensor::randn([b, n_], opts)),
        (Tensor::randn([b, n_], opts), Tensor::randn([n_, k_], opts)),
    ];
    let flop = 2.0 * (batch * k * n) as f64;
    let mut out = [0.0; 3];
    for (slot, (x, y)) in out.iter_mut().zip(&pairs) {
        for _ in 0..20 {
            let _ = x.matmul(y);
        }
        let t0 = Instant::now();
        let mut reps = 0u64;
        while t0.elapsed().as_secs_f64() < 0.2 {
            let z = x.matmul(y);
            // Synchronous on the CPU; on CUDA this forces the work to finish.
            let _ = z.double_value(&[0, 0]);
            reps += 1;
        }
        *slot = flop * reps as f64 / t0.elapsed().as_secs_f64() / 1e9;
    }
    GemmPeak {
        shape: [batch, k, n],
        products_gflops: out,
        gflops: out.iter().cloned().fold(0.0, f64::max),
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn rates(ddpg: &mut Ddpg, batches: &[Batch], cfg: &LearnerBenchConfig) -> Result<Vec<f64>> {
    for i in 0..cfg.warmup {
        ddpg.update(&batches[i % batches.len()])?;
    }
    let mut out = Vec::with_capacity(cfg.rounds);
    for _ in 0..cfg.rounds {
        let t0 = Instant::now();
        for i in 0..cfg.updates_per_round {
            ddpg.update(&batches[i % batches.len()])?;
        }
        out.push(cfg.updates_per_round as f64 / t0.elapsed().as_secs_f64());
    }
    Ok(out)
}

/// Runs the benchmark. Thread count is whatever libtorch is set to (`tch::set_num_threads`).
pub fn bench_learner(cfg: &LearnerBenchConfig) -> Result<LearnerBenchReport> {
    // As the learner does (`learner::train::run`).
    crate::tune_allocator_for_updates();
    let d = &cfg.ddpg;
    let batches: Vec<Batch> = (0..8)
        .map(|s| Batch::synthetic(cfg.batch, d.obs_dim, d.act_dim, s, cfg.device))
        .collect::<Result<_>>()?;
    let mut ddpg = Ddpg::new(d.clone(), cfg.device)?;
    let mut r = rates(&mut ddpg, &batches, cfg)?;
    let (lo, hi) = (
        r.iter().cloned().fold(f64::INFINITY, f64::min),
        r.iter().cloned().fold(0.0, f64::max),
    );
    let ups = median(&mut r);
    let mut phases = PhaseTimes::default();
    for i in 0..cfg.updates_per_round {
        ddpg.update_profiled(&batches[i % batches.len()], &mut phases)?;
    }
    let unfused_updates_per_s = if cfg.compare_unfused {
        let mut plain = Ddpg::new(d.clone(), cfg.device)?;
        plain.fused = false;
        Some(median(&mut rates(&mut plain, &batches, cfg)?))
    } else {
        None
    };
    let gflop = 2.0 * update_macs_per_sample(d) as f64 * cfg.batch as f64 / 1e9;
    let sizes = d.critic_sizes();
    let (k, n) = sizes
        .windows(2)
        .max_by_key(|w| w[0] * w[1])
        .map_or((1, 1), |w| (w[0], w[1]));
    let gemm = gemm_peak(cfg.batch, k, n, cfg.device);
    let roofline = gemm.gflops / gflop;
    Ok(LearnerBenchReport {
        updates_per_s: ups,
        updates_per_s_min: lo,
        updates_per_s_max: hi,
        ms_per_update: 1e3 / ups,
        gflops: gflop * ups,
        gflop_per_update: gflop,
        precision: ddpg.config().precision.name(),
        threads: tch::get_num_threads(),
        batch: cfg.batch,
        rounds: cfg.rounds,
        updates_per_round: cfg.updates_per_round,
        device: crate::device_name(cfg.device),
        phases_ms: phases.per_update(cfg.updates_per_round),
        unfused_updates_per_s,
        roofline_updates_per_s: roofline,
        fraction_of_roofline: ups / roofline,
        gemm,
    })
}
