//! `hwr cae train` and `hwr cae eval`: flags and output over `model::cae` (training) and
//! `model::cae_eval` (the evaluation report); the reconstruction picture is `render.rs`'s.

use anyhow::Context;
use clap::{Args, Subcommand};
use model::cae::{self, Cae, CaeConfig, Source};
use std::io::IsTerminal;
use std::path::PathBuf;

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

#[derive(serde::Serialize)]
struct CaeEvalOut {
    weights: String,
    #[serde(flatten)]
    report: model::cae_eval::CaeReport,
}

fn cae_eval(args: CaeEvalArgs) -> anyhow::Result<()> {
    if args.workspaces == 0 {
        anyhow::bail!("--workspaces must be at least 1");
    }
    set_threads(args.threads);
    let cae = Cae::load(&args.weights, model::Device::Cpu)?;
    let report = model::cae_eval::evaluate(&cae, &args.levels, args.workspaces, args.against)?;
    for (level, m) in &report.levels {
        tracing::info!(%level, pixel_accuracy = m.pixel_accuracy, obstacle_iou = m.obstacle_iou, "cae eval");
    }
    if let Some(path) = &args.render {
        lab::render::reconstructions(&cae, &report.render_rows(args.render_rows), path)?;
        tracing::info!(path = %path.display(), "wrote reconstructions");
    }
    let out = CaeEvalOut {
        weights: args.weights.display().to_string(),
        report,
    };
    if args.json {
        return crate::cmd::print_json(&out);
    }
    println!(
        "{} on {} held-out workspaces per level:",
        out.weights, args.workspaces
    );
    for (name, m) in &out.report.levels {
        println!(
            "  {name:<7} pixel accuracy {:.4}  obstacle IoU {:.4}  (mean per workspace {:.4})",
            m.pixel_accuracy, m.obstacle_iou, m.mean_workspace_iou
        );
    }
    if let Some(a) = &out.report.against {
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
    if let Some(met) = out.report.goal_met_on_medium {
        println!(
            "goal ({}): {}",
            out.report.goal,
            if met { "met" } else { "NOT met" }
        );
    }
    Ok(())
}
