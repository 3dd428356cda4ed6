//! `hwr cae train`, `hwr cae eval` and `hwr bench learner`: thin wrappers over the `model` crate.

use anyhow::Context;
use clap::{Args, Subcommand};
use model::bench::{LearnerBenchConfig, bench_learner};
use model::cae::{self, Cae, CaeConfig, Source};
use serde::Serialize;
use std::io::IsTerminal;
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
    peer: Option<hwr::peer::PeerReport>,
    peer_updates_per_s: Option<f64>,
    speedup_vs_peer: Option<f64>,
    load_average_1m: Option<f64>,
}

pub fn bench_learner_cmd(args: LearnerBenchArgs) -> anyhow::Result<()> {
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
        hwr::peer::run(
            &hwr::peer::python(args.peer_python.as_deref()),
            &hwr::peer::PeerSpec {
                mode: hwr::peer::PeerMode::Learner,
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
        load_average_1m: hwr::bench_system::load_average().map(|l| l[0]),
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

#[derive(Args)]
pub struct CaeArgs {
    #[command(subcommand)]
    pub which: CaeCommand,
}

#[derive(Subcommand)]
pub enum CaeCommand {
    /// Train the convolutional autoencoder on generated workspaces and write safetensors.
    Train(CaeTrainArgs),
    /// Pixel accuracy and obstacle IoU on held-out workspaces per level; with `--against`, how
    /// well the latent tells each level apart from another.
    Eval(CaeEvalArgs),
}

#[derive(Args)]
pub struct CaeTrainArgs {
    /// A TOML file with CaeConfig keys (workspaces, epochs, batch, lr, obstacle_weight, sources,
    /// seed); flags given on the command line override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Workspaces generated for training (5% of them are held out for validation).
    #[arg(long)]
    pub workspaces: Option<usize>,
    /// Passes over the training workspaces (default 200, the report's).
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Workspaces per Adam step (default 32).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Adam learning rate (default 1e-3).
    #[arg(long)]
    pub lr: Option<f64>,
    /// β, the weight of the obstacle term of the binary cross-entropy (default 1024/(3·64)).
    #[arg(long)]
    pub obstacle_weight: Option<f64>,
    /// Comma-separated sources: levels (train, easy, medium, hard, empty) and hindsight workspaces
    /// of a workspace-rewriting strategy (rp, rp+block, bend, bend+block). Repeat one to weight it.
    #[arg(long, value_delimiter = ',')]
    pub sources: Option<Vec<Source>>,
    /// Seed of the generated workspaces and of the initial weights (default 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Cosine learning-rate decay to lr × this by the last epoch (1 = constant).
    #[arg(long)]
    pub lr_final_fraction: Option<f64>,
    /// Decoder channels at 4x4, 8x8, 16x16, 32x32, comma-separated (mirror: 16,8,4,4).
    #[arg(long, value_delimiter = ',', value_name = "C4,C8,C16,C32")]
    pub decoder_channels: Option<Vec<i64>>,
    /// Start from these weights (fine-tuning) instead of fresh ones.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Where to write the weights.
    #[arg(long, default_value = "cae.safetensors")]
    pub out: PathBuf,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// libtorch intra-op threads (default: the number of CPU cores).
    #[arg(long)]
    pub threads: Option<i32>,
}

fn set_threads(threads: Option<i32>) {
    let n = threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get() as i32)
            .unwrap_or(1)
    });
    tch::set_num_threads(n);
}

pub fn cae_run(args: CaeArgs) -> anyhow::Result<()> {
    match args.which {
        CaeCommand::Train(a) => cae_train(a),
        CaeCommand::Eval(a) => cae_eval(a),
    }
}

fn cae_train(args: CaeTrainArgs) -> anyhow::Result<()> {
    let mut cfg: CaeConfig = match &args.config {
        Some(p) => toml::from_str(
            &std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
        )
        .with_context(|| format!("parsing {}", p.display()))?,
        None => CaeConfig::default(),
    };
    if let Some(v) = args.workspaces {
        cfg.workspaces = v;
    }
    if let Some(v) = args.epochs {
        cfg.epochs = v;
    }
    if let Some(v) = args.batch {
        cfg.batch = v;
    }
    if let Some(v) = args.lr {
        cfg.lr = v;
    }
    if let Some(v) = args.obstacle_weight {
        cfg.obstacle_weight = v;
    }
    if let Some(v) = args.sources {
        cfg.sources = v;
    }
    if let Some(v) = args.seed {
        cfg.seed = v;
    }
    if let Some(v) = args.lr_final_fraction {
        cfg.lr_final_fraction = v;
    }
    if let Some(v) = args.decoder_channels {
        cfg.decoder_channels = v
            .try_into()
            .map_err(|_| anyhow::anyhow!("--decoder-channels takes 4 numbers"))?;
    }
    set_threads(args.threads);
    let device = model::parse_device(&args.device)?;
    tracing::info!(config = ?cfg, device = %args.device, out = %args.out.display(), "training the CAE");
    let bar = if std::io::stdout().is_terminal() {
        let b = indicatif::ProgressBar::new(1);
        b.set_style(indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} batches, {elapsed} elapsed, eta {eta} {msg}",
        )?);
        Some(b)
    } else {
        None
    };
    let started = std::time::Instant::now();
    let init = match &args.init {
        Some(p) => {
            Some(Cae::load(p, device).with_context(|| format!("loading --init {}", p.display()))?)
        }
        None => None,
    };
    let cae = cae::train_from(
        &cfg,
        init.as_ref(),
        device,
        |done, total| {
            if let Some(b) = &bar {
                b.set_length(total as u64);
                b.set_position(done as u64);
            }
        },
        |log, cae| {
            if let Some(b) = &bar {
                b.set_message(format!(
                    "epoch {} loss {:.4} val acc {:.4} iou {:.3}",
                    log.epoch,
                    log.train_loss,
                    log.validation_pixel_accuracy,
                    log.validation_obstacle_iou
                ));
            }
            // The file always holds the latest finished epoch, so an interrupted run leaves
            // usable weights.
            cae.save(&args.out)
        },
    )?;
    if let Some(b) = bar {
        b.finish();
    }
    cae.save(&args.out)?;
    tracing::info!(out = %args.out.display(), seconds = started.elapsed().as_secs_f64(), "wrote CAE weights");
    Ok(())
}

#[derive(Args)]
pub struct CaeEvalArgs {
    #[arg(long, default_value = "assets/cae.safetensors")]
    pub weights: PathBuf,
    /// Held-out workspaces per level.
    #[arg(long, default_value_t = 1000)]
    pub workspaces: usize,
    /// Comma-separated levels (train, easy, medium, hard, empty) and hindsight workspaces (rp,
    /// rp+block, bend, bend+block).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "easy,medium,hard,train,rp"
    )]
    pub levels: Vec<Source>,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    /// Also draw originals beside reconstructions (like the report's Fig. 2) into this PNG.
    #[arg(long)]
    pub render: Option<PathBuf>,
    /// Rows in the rendering, one held-out workspace each, taken in turn from the levels.
    #[arg(long, default_value_t = 6)]
    pub render_rows: usize,
    /// Also say how well the latent tells each level's workspaces apart from this source's
    /// (another draw of them): a linear probe's held-out accuracy (0.5 = indistinguishable)
    /// and the distance between the mean latents in units of their spread.
    #[arg(long, value_name = "SOURCE")]
    pub against: Option<Source>,
    #[arg(long)]
    pub threads: Option<i32>,
}

#[derive(Serialize)]
struct CaeEvalOut {
    weights: String,
    /// Level name → metrics.
    levels: std::collections::BTreeMap<String, cae::Metrics>,
    /// With `--against S`: level name → its latents compared with another draw of S's.
    #[serde(skip_serializing_if = "Option::is_none")]
    against: Option<Against>,
    goal: &'static str,
    goal_met_on_medium: Option<bool>,
}

#[derive(Serialize)]
struct Against {
    source: String,
    levels: std::collections::BTreeMap<String, model::separability::Separability>,
}

/// The goal for the medium level.
pub const GOAL_PIXEL_ACCURACY: f64 = 0.97;
pub const GOAL_OBSTACLE_IOU: f64 = 0.80;

fn cae_eval(args: CaeEvalArgs) -> anyhow::Result<()> {
    set_threads(args.threads);
    let cae = Cae::load(&args.weights, model::Device::Cpu)?;
    let mut levels = std::collections::BTreeMap::new();
    let mut samples = Vec::new();
    for &source in &args.levels {
        let grids = cae::workspaces(source, args.workspaces, cae::EVAL_SEED);
        let m = cae::evaluate(&cae, &grids)?;
        tracing::info!(level = %source, pixel_accuracy = m.pixel_accuracy, obstacle_iou = m.obstacle_iou, "cae eval");
        samples.push((source, grids));
        levels.insert(source.name().to_string(), m);
    }
    let against = match args.against {
        None => None,
        Some(source) => {
            // Another draw than the evaluated sets, so `--against medium` compares medium with
            // medium as a control.
            let reference = cae::workspaces(source, args.workspaces, cae::EVAL_SEED ^ 0x0a9a_1257);
            let mut by_level = std::collections::BTreeMap::new();
            for (level, grids) in &samples {
                let s = model::separability::separability(&cae, grids, &reference, cae::EVAL_SEED)?;
                by_level.insert(level.name().to_string(), s);
            }
            Some(Against {
                source: source.name().to_string(),
                levels: by_level,
            })
        }
    };
    let medium = levels
        .get("medium")
        .map(|m| m.pixel_accuracy >= GOAL_PIXEL_ACCURACY && m.obstacle_iou >= GOAL_OBSTACLE_IOU);
    if let Some(path) = &args.render {
        let mut rows = Vec::new();
        for i in 0..args.render_rows {
            if samples.is_empty() {
                break;
            }
            let (source, grids) = &samples[i % samples.len()];
            // Row i shows workspace i of its level, so rows never repeat a seed.
            if let Some(g) = grids.get(i) {
                rows.push((source.name(), *g));
            }
        }
        render_reconstructions(&cae, &rows, path)?;
        tracing::info!(path = %path.display(), "wrote reconstructions");
    }
    let out = CaeEvalOut {
        weights: args.weights.display().to_string(),
        levels,
        against,
        goal: "medium: pixel accuracy >= 0.97 and obstacle IoU >= 0.80",
        goal_met_on_medium: medium,
    };
    if args.json {
        return crate::cmd::print_json(&out);
    }
    println!(
        "{} on {} held-out workspaces per level:",
        out.weights, args.workspaces
    );
    for (name, m) in &out.levels {
        println!(
            "  {name:<7} pixel accuracy {:.4}  obstacle IoU {:.4}  (mean per workspace {:.4})",
            m.pixel_accuracy, m.obstacle_iou, m.mean_workspace_iou
        );
    }
    if let Some(a) = &out.against {
        println!(
            "latent against another draw of {} (linear probe, held-out halves):",
            a.source
        );
        for (name, s) in &a.levels {
            println!(
                "  {name:<7} probe accuracy {:.3}  centroid distance {:.2} spreads",
                s.probe_accuracy, s.centroid_distance
            );
        }
    }
    if let Some(met) = out.goal_met_on_medium {
        println!(
            "goal ({}): {}",
            out.goal,
            if met { "met" } else { "NOT met" }
        );
    }
    Ok(())
}

/// Rows of (original | reconstruction probability), drawn with plotters.
fn render_reconstructions(
    cae: &Cae,
    rows: &[(&str, env::Grid)],
    path: &std::path::Path,
) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let grids: Vec<env::Grid> = rows.iter().map(|r| r.1).collect();
    let probs = cae.reconstruct(&grids)?;
    let probs: Vec<f32> = Vec::<f32>::try_from(&probs.reshape([-1]))?;
    let (cell, pad, label) = (6i32, 12i32, 120i32);
    let side = 32 * cell;
    let width = (label + 2 * side + 3 * pad) as u32;
    let height = (rows.len() as i32 * (side + pad) + pad + 20) as u32;
    let root = crate::render::png_root(path, (width, height))?;
    let font = (crate::render::FONT, 16).into_font();
    let err = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("drawing: {e:?}");
    root.draw(&Text::new("original", (label + pad, 4), font.clone()))
        .map_err(err)?;
    root.draw(&Text::new(
        "reconstruction",
        (label + 2 * pad + side, 4),
        font.clone(),
    ))
    .map_err(err)?;
    for (r, (name, grid)) in rows.iter().enumerate() {
        let y0 = 20 + pad + r as i32 * (side + pad);
        root.draw(&Text::new(
            name.to_string(),
            (8, y0 + side / 2),
            font.clone(),
        ))
        .map_err(err)?;
        for y in 0..32 {
            for x in 0..32 {
                let v = if grid.get(x, y) { 0u8 } else { 255 };
                let p = probs[r * 1024 + y * 32 + x];
                let q = (255.0 * (1.0 - p.clamp(0.0, 1.0))) as u8;
                for (k, shade) in [(0, v), (1, q)] {
                    let x0 = label + pad + k * (side + pad) + x as i32 * cell;
                    let yy = y0 + y as i32 * cell;
                    root.draw(&Rectangle::new(
                        [(x0, yy), (x0 + cell, yy + cell)],
                        RGBColor(shade, shade, shade).filled(),
                    ))
                    .map_err(err)?;
                }
            }
        }
        for k in 0..2 {
            let x0 = label + pad + k * (side + pad);
            root.draw(&Rectangle::new(
                [(x0 - 1, y0 - 1), (x0 + side + 1, y0 + side + 1)],
                RGBColor(120, 120, 120).stroke_width(1),
            ))
            .map_err(err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(())
}
