//! The learner benchmark behind `hwr bench learner`: DDPG updates per second on synthetic
//! batches, with a per-phase profile.

use crate::ddpg::{Batch, Ddpg, DdpgConfig, PhaseTimes, update_macs_per_sample};
use crate::error::Result;
use serde::Serialize;
use std::time::Instant;
use tch::Device;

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
    })
}
