//! `hwr bench learner`: `model::bench::bench_learner` beside the stable-baselines3 peer
//! (`lab::peer`), printed.

use anyhow::Context;
use clap::Args;
use model::bench::{LearnerBenchConfig, bench_learner};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args)]
#[command(after_long_help = "\
By default the learner's own settings: the report's networks (400-300) and batch (256) from the
defaults, or the networks, precision and batch of --config FILE; the threads the learner would
use (learner.threads, auto = 1 on the CPU).

Beside it, in the same run, the stable-baselines3 peer (DDPG.train with the same networks and
batch on a filled buffer), if the Python named by --peer-python, $HWR_SB3_PYTHON or python3 has
stable-baselines3; otherwise it says so. The peer runs with the same number of torch threads.")]
pub struct LearnerBenchArgs {
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    /// Take the networks, precision, batch and threads from this experiment's TOML file.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// libtorch intra-op threads [default: what the learner uses, see above].
    #[arg(long)]
    pub threads: Option<i32>,
    /// Matrix-product precision: auto (bf16 on a CPU with AMX-BF16, else f32), f32, or bf16
    /// (mixed: the wide layers' products in bf16, f32 master weights) [default: the config's,
    /// else auto].
    #[arg(long)]
    pub precision: Option<model::Precision>,
    /// Batch size [default: the config's learner.batch_size, else 256].
    #[arg(long)]
    pub batch: Option<usize>,
    /// Timed rounds; the figure is their median.
    #[arg(long, default_value_t = 7)]
    pub rounds: usize,
    #[arg(long, default_value_t = 200)]
    pub updates_per_round: usize,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Skip the in-process baseline (same model, unfused tensor-op optimiser).
    #[arg(long)]
    pub no_baseline: bool,
    /// Skip the stable-baselines3 peer.
    #[arg(long)]
    pub no_peer: bool,
    /// The Python to run the peer with [default: $HWR_SB3_PYTHON, else python3].
    #[arg(long, value_name = "PATH")]
    pub peer_python: Option<PathBuf>,
    /// How long the peer measures.
    #[arg(long, value_name = "DURATION", default_value = "20s", value_parser = replay_server::config::parse_duration)]
    pub peer_duration: std::time::Duration,
}

#[derive(Serialize)]
struct LearnerBenchOut {
    #[serde(flatten)]
    ours: model::bench::LearnerBenchReport,
    hidden: Vec<usize>,
    /// The stable-baselines3 peer measured in this run (absent with --no-peer).
    peer: Option<lab::peer::PeerReport>,
    peer_updates_per_s: Option<f64>,
    speedup_vs_peer: Option<f64>,
    load_average_1m: Option<f64>,
}

pub fn run(args: LearnerBenchArgs) -> anyhow::Result<()> {
    let exp = match &args.config {
        Some(path) => hwr::ExperimentConfig::from_file(path)?,
        None => hwr::ExperimentConfig::default(),
    };
    let device = model::parse_device(&args.device)?;
    let threads = args
        .threads
        .or_else(|| exp.learner.threads.resolve(device))
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get() as i32)
                .unwrap_or(1)
        });
    if threads < 1 {
        anyhow::bail!("--threads must be at least 1, got {threads}");
    }
    tch::set_num_threads(threads);
    let mut cfg = LearnerBenchConfig {
        ddpg: exp.ddpg.clone(),
        batch: args.batch.unwrap_or(exp.learner.batch_size),
        rounds: args.rounds.max(1),
        updates_per_round: args.updates_per_round.max(1),
        device,
        compare_unfused: !args.no_baseline,
        ..Default::default()
    };
    if cfg.batch == 0 {
        anyhow::bail!("--batch must be at least 1");
    }
    if let Some(p) = args.precision {
        cfg.ddpg.precision = p;
    }
    tracing::info!(
        threads,
        precision = cfg.ddpg.precision.resolve(device).name(),
        batch = cfg.batch,
        hidden = ?cfg.ddpg.hidden,
        "benchmarking the learner"
    );
    let ours = bench_learner(&cfg).context("learner benchmark")?;
    let peer = (!args.no_peer).then(|| {
        lab::peer::run(
            &lab::peer::python(args.peer_python.as_deref()),
            &lab::peer::PeerSpec {
                mode: lab::peer::PeerMode::Learner,
                seconds: args.peer_duration.as_secs_f64(),
                threads: Some(threads),
                batch: cfg.batch,
                hidden: cfg.ddpg.hidden.clone(),
                obs_dim: cfg.ddpg.obs_dim,
                act_dim: cfg.ddpg.act_dim,
                learning_starts: 0,
            },
        )
    });
    let peer_updates_per_s = peer.as_ref().and_then(|p| p.updates_per_s);
    let out = LearnerBenchOut {
        speedup_vs_peer: peer_updates_per_s.map(|p| ours.updates_per_s / p),
        ours,
        hidden: cfg.ddpg.hidden.clone(),
        peer,
        peer_updates_per_s,
        load_average_1m: lab::bench_system::load_average().map(|l| l[0]),
    };
    if args.json {
        return crate::cmd::print_json(&out);
    }
    let o = &out.ours;
    println!(
        "learner: {:.0} updates/s (median of {} rounds, {:.0}–{:.0}), {:.2} ms/update, {:.0} GFLOP/s, {} on {} with {} threads, batch {}, nets {:?}",
        o.updates_per_s,
        o.rounds,
        o.updates_per_s_min,
        o.updates_per_s_max,
        o.ms_per_update,
        o.gflops,
        o.precision,
        o.device,
        o.threads,
        o.batch,
        out.hidden
    );
    if let Some(p) = &out.peer {
        match out.speedup_vs_peer {
            Some(x) => println!("peer:    {}; ours is {x:.2}x", p.describe()),
            None => println!("peer:    {}", p.describe()),
        }
    }
    println!(
        "roofline: {:.0} GFLOP/s on the largest product {:?} (forward / weight grad / input grad {:.0} / {:.0} / {:.0}) = at most {:.0} updates/s at {:.3} GFLOP per update; ours is {:.0}% of it",
        o.gemm.gflops,
        o.gemm.shape,
        o.gemm.products_gflops[0],
        o.gemm.products_gflops[1],
        o.gemm.products_gflops[2],
        o.roofline_updates_per_s,
        o.gflop_per_update,
        100.0 * o.fraction_of_roofline
    );
    if let Some(u) = o.unfused_updates_per_s {
        println!("baseline in this run (same model, tensor-op optimiser): {u:.0} updates/s");
    }
    let p = &o.phases_ms;
    println!(
        "per update (ms): target {:.3} | critic fwd {:.3} bwd {:.3} opt {:.3} | actor fwd {:.3} bwd {:.3} opt {:.3} | metrics {:.3} | total {:.3}",
        p.target_ms,
        p.critic_forward_ms,
        p.critic_backward_ms,
        p.critic_optimizer_ms,
        p.actor_forward_ms,
        p.actor_backward_ms,
        p.actor_optimizer_ms,
        p.metrics_ms,
        p.total_ms()
    );
    if let Some(l) = out.load_average_1m {
        println!(
            "load average (1 min): {l:.2} on {} cores",
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(0)
        );
    }
    Ok(())
}
