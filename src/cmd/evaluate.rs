//! `hwr evaluate`: the evaluator role (online: follows a learner, evaluates every
//! `eval.every_updates` and the final weights, writes `summary.json`), or one offline evaluation
//! of a checkpoint or a shipped policy file on one level.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use env::Level;
use hwr::files::{write_bytes, write_json};
use hwr::offline::{self, Workspaces};
use hwr::summary::{FinalEvaluation, SUMMARY_FILE};
use learner_client::LearnerClient;

use crate::cmd::roles::{
    ExperimentFlags, HealthFlag, PeerFlags, ProbePort, stop_on_signal, unless_stopped,
};

/// Flags of `hwr evaluate`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Two forms.

Online, the evaluator role of a run (--learner URL): follows the learner's weights, evaluates on
the test workspaces every eval.every_updates updates (appending to <run-dir>/evaluations.jsonl and
reporting to the learner), and when the learner reports `finished` evaluates the final weights
with eval.episodes per level, writes <run-dir>/summary.json and <run-dir>/evaluation.txt, prints
the table and exits 0 — which ends a `hwr cluster up` run.

Offline (--checkpoint DIR --level L): loads a learner checkpoint (a step-* folder, a checkpoints/
folder or a run folder: the newest complete checkpoint in it), runs --episodes deterministic
test episodes of level L (the same ones the run's evaluator used: eval.seed, world settings) and
prints the table (or one JSON object with --json).
Without --config it uses the config.toml of the run folder the checkpoint is in, if any.
Three diagnostics, offline only: --latents-of LEVEL feeds the policy another level's workspace
latents; --workspaces train runs the episodes on the training buffer's own
workspaces (what the policy overfits to them is the gap to the test figure), and --sigma S adds
the actors' exploration noise N(0, S) to every action (what noise breaks, e.g. orbiting the goal).
--policy FILE instead of --checkpoint evaluates a shipped policy (results/<campaign>/<run>/
policy.safetensors), without a checkpoint folder; without --config it uses the config.toml
beside the file (or above it), if any. The same config and eval.seed give the same episodes as
the run's final evaluation.

The table and JSON split success by two straight-line tests: the report's clearance-box walk
(sl_box: the report's SL and No SL columns) and the straight policy under the collision rule
(sl_physical, ours). docs/levels.md describes the test episodes. Offline, the footer (JSON:
circled_the_goal, stalled_elsewhere) counts the time-outs whose last 10 positions all lie within
2.5 cells of the goal, and those that stayed that close to their own last position instead
(docs/generalization.md).

Examples:
  hwr evaluate --config configs/empty-sl.toml --learner https://learner:50052 --tls-ca ca.pem
  hwr evaluate --checkpoint runs/empty-sl --level medium --episodes 1000 --json \\
    --episodes-out medium.jsonl
  hwr evaluate --policy results/report/medium-rp/policy.safetensors --level hard \\
    --episodes 1000 --episodes-out hard.jsonl")]
pub struct EvaluateArgs {
    /// The experiment's TOML file [offline: default the checkpoint's run folder's config.toml].
    #[arg(long, value_name = "FILE.toml", env = "HWR_CONFIG_FILE")]
    pub config: Option<PathBuf>,
    /// The run folder [default: <runs_dir>/<name> from the config].
    #[arg(long, value_name = "DIR", env = "HWR_RUN_DIR")]
    pub run_dir: Option<PathBuf>,
    /// Online: the learner's URL (https:// for TLS).
    #[arg(
        long,
        value_name = "URL",
        env = "HWR_LEARNER",
        conflicts_with_all = ["checkpoint", "policy"],
        required_unless_present_any = ["checkpoint", "policy"]
    )]
    pub learner: Option<String>,
    #[command(flatten)]
    pub health: HealthFlag,
    #[command(flatten)]
    pub peers: PeerFlags,
    /// Offline: a learner checkpoint folder, a checkpoints/ folder or a run folder.
    #[arg(
        long,
        value_name = "DIR",
        requires = "level",
        conflicts_with = "policy"
    )]
    pub checkpoint: Option<PathBuf>,
    /// Offline: a policy file (`model::Policy` bytes, e.g. results/<campaign>/<run>/policy.safetensors).
    #[arg(long, value_name = "FILE", requires = "level")]
    pub policy: Option<PathBuf>,
    /// Offline: the level whose test episodes are evaluated (empty, easy, medium, hard).
    #[arg(long)]
    pub level: Option<Level>,
    /// Offline: episodes [default: eval.episodes from the config].
    #[arg(long, value_name = "N")]
    pub episodes: Option<usize>,
    /// Offline: write the evaluated episodes here (episode JSONL with the per-episode booleans
    /// sl_box and sl_physical, docs/episode-jsonl.md).
    #[arg(long, value_name = "FILE.jsonl")]
    pub episodes_out: Option<PathBuf>,
    /// Offline: print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Offline, a diagnostic: add N(0, SIGMA) to each action component before it is normalised,
    /// as the actors explore (actor.sigma, 0.1 in the report). 0 is the deterministic policy,
    /// which every table reports. Comparing the two shows what a policy loses to cycles the
    /// noise breaks (e.g. orbiting the goal).
    #[arg(
        long,
        value_name = "SIGMA",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub sigma: f64,
    /// Offline, a diagnostic: whose workspaces the episodes run in. `test`: the held-out test
    /// workspaces (every table). `train`: the training buffer's own workspaces (world.train_level,
    /// so --level must be it), with episodes drawn as on a test level; the gap between the two is
    /// what the policy has overfitted to the workspaces it trained on.
    #[arg(long, value_enum, value_name = "WHICH", default_value_t = Workspaces::Test)]
    pub workspaces: Workspaces,
    /// Offline, a diagnostic: the policy sees the CAE latent of the same-numbered test
    /// workspace of this level instead of its own workspace's (not with --level hard, whose
    /// workspaces are built per episode). Comparing the two shows what the workspace summary
    /// steers, e.g. `--level empty --latents-of medium`.
    #[arg(long, value_name = "LEVEL")]
    pub latents_of: Option<Level>,
    /// Offline: the authors' test loop (eval.stale_position = true): from the second step on the
    /// policy acts on its position of one step earlier, as the report's tables were measured
    /// (their sixth defect, docs/levels.md). Default: the config's eval.stale_position (false:
    /// the true position).
    #[arg(long)]
    pub stale_position: bool,
}

pub fn run_evaluate(args: EvaluateArgs) -> anyhow::Result<()> {
    if args.checkpoint.is_some() || args.policy.is_some() {
        return offline(args);
    }
    if args.sigma != 0.0
        || args.workspaces != Workspaces::Test
        || args.latents_of.is_some()
        || args.stale_position
    {
        bail!(
            "--sigma, --workspaces, --latents-of and --stale-position are for offline evaluations (with --checkpoint or --policy); the evaluator role's figures are the deterministic policy's on the test workspaces (its test loop is the config's eval.stale_position)"
        );
    }
    let Some(config) = args.config.clone() else {
        bail!("the online evaluator needs --config FILE.toml (the experiment)");
    };
    let Some(url) = args.learner.clone() else {
        bail!("give --learner URL (online) or --checkpoint DIR --level L (offline)");
    };
    let flags = ExperimentFlags {
        config,
        run_dir: args.run_dir.clone(),
    };
    let (cfg, dir) = flags.load()?;
    let sec = args.peers.security()?;
    let encoder = cfg.load_encoder()?;
    let started = Instant::now();
    hwr::runtime()?.block_on(async move {
        let stop = stop_on_signal()?;
        let probe = ProbePort::start(args.health.addr.as_deref(), stop.clone()).await?;
        let Some(learner) = unless_stopped(args.peers.connect("--learner", &url, &sec), &stop).await
        else {
            return Ok(());
        };
        let learner = learner?;
        probe.serving().await;
        tracing::info!(dir = %dir.display(), levels = ?cfg.eval.levels, episodes = cfg.eval.episodes,
            every_updates = cfg.eval.every_updates, "evaluator running");
        let result = actor::run_evaluator(
            cfg.eval.clone(),
            cfg.world.clone(),
            encoder,
            LearnerClient::new(learner),
            dir.clone(),
            transport::triggered(stop.clone()),
        )
        .await
        .context("the evaluator failed")?;
        probe.close().await;
        let Some(e) = result else {
            tracing::info!("stopped before the final evaluation");
            return Ok(());
        };
        let summary = FinalEvaluation::new(&cfg.name, e, started.elapsed().as_secs_f64());
        let table = summary.table.clone();
        write_json(&dir.join(SUMMARY_FILE), &summary)?;
        write_bytes(&dir.join("evaluation.txt"), table.as_bytes())?;
        tracing::info!(path = %dir.join(SUMMARY_FILE).display(), step = summary.learner_step, "final evaluation written");
        println!("final evaluation at learner step {}:\n{table}", summary.learner_step);
        Ok(())
    })
}

fn offline(args: EvaluateArgs) -> anyhow::Result<()> {
    let Some(level) = args.level else {
        bail!("--level is required with --checkpoint or --policy");
    };
    if let Some(out) = &args.episodes_out
        && let Some(parent) = out.parent()
        && !parent.as_os_str().is_empty()
        && !parent.is_dir()
    {
        bail!(
            "--episodes-out {}: the folder {} does not exist",
            out.display(),
            parent.display()
        );
    }
    let req = offline::Request {
        source: offline::Source::from_flags(args.checkpoint.as_deref(), args.policy.as_deref())?,
        config: args.config.clone(),
        level,
        episodes: args.episodes,
        sigma: args.sigma,
        workspaces: args.workspaces,
        latents_of: args.latents_of,
        stale_position: args.stale_position,
    };
    let o = offline::evaluate(&req)?;
    if let Some(out) = &args.episodes_out {
        write_episodes(out, &o.episodes)?;
    }
    if args.json {
        return crate::cmd::print_json(&o);
    }
    println!(
        "{} {} (learner step {}), test episodes{}{}:",
        match req.source {
            offline::Source::Policy(_) => "policy",
            offline::Source::Checkpoint(_) => "checkpoint",
        },
        o.checkpoint,
        o.learner_step,
        match o.workspaces {
            Workspaces::Test => "",
            Workspaces::Train => " on the training workspaces",
        },
        if o.sigma > 0.0 {
            format!(" with action noise N(0, {})", o.sigma)
        } else {
            String::new()
        }
    );
    if o.result.stale_position {
        println!(
            "(the authors' test loop: from the second step on, the policy saw its position of one step earlier)"
        );
    }
    if let Some(other) = o.latents_of {
        println!("(the policy saw the latents of {other} test workspaces, not its own)");
    }
    let e = actor::Evaluation {
        learner_step: o.learner_step,
        weights_version: o.weights_version,
        levels: vec![o.result],
        is_final: false,
    };
    print!("{}", e.table());
    println!(
        "time-outs, of {} episodes: {} circled the goal (the last {steps} positions within {radius} cells \
         of it), {} stalled elsewhere (the last {steps} within {radius} cells of the last)",
        o.episodes.len(),
        o.circled_the_goal,
        o.stalled_elsewhere,
        steps = actor::evaluate::ORBIT_STEPS,
        radius = actor::evaluate::ORBIT_RADIUS,
    );
    Ok(())
}

/// Episode JSONL (`docs/episode-jsonl.md`), one evaluated episode a line.
fn write_episodes(out: &std::path::Path, eps: &[actor::EvaluatedEpisode]) -> anyhow::Result<()> {
    use std::io::Write;
    let f = std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?;
    let mut w = std::io::BufWriter::new(f);
    for ep in eps {
        serde_json::to_writer(&mut w, ep)?;
        w.write_all(b"\n")?;
    }
    w.flush()
        .with_context(|| format!("writing {}", out.display()))?;
    tracing::info!(out = %out.display(), episodes = eps.len(), "episodes written");
    Ok(())
}
