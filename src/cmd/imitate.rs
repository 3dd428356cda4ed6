//! `hwr imitate`: behaviour cloning of the planner on the agent's observation (`actor::imitate`),
//! then the planner and the cloned network evaluated on the same test episodes.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args;
use env::Level;
use hwr::ExperimentConfig;
use hwr::files::{write_bytes, write_json};

/// Flags of `hwr imitate`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
How much of the task the agent's observation (position, goal, the workspace's 16 CAE numbers)
supports, RL aside. The actor network of the config ([ddpg] sizes) is trained by supervised
learning to imitate a planner that knows the world's rules (A* over unit steps: the fewest steps
to the goal with no contact), with DAgger: round 0 flies the planner, each later round flies the
network and labels every state it visits with the planner's step from there. Then the planner
and the network are evaluated on the same test episodes as `hwr evaluate`, with both
straight-line splits: the planner's figures are the ceiling of any policy (some test episodes
have no path within 50 steps), the network's say what this observation can be taught.

Writes <out>/policy.safetensors (evaluate it again with `hwr evaluate --policy`) and
<out>/imitate.json (the options, each round, each level's results for planner and network).

Example:
  hwr imitate --config configs/medium-ct-short.toml --out /tmp/imitate")]
pub struct ImitateArgs {
    /// The experiment's TOML file: network sizes, CAE, training workspaces, test episodes.
    #[arg(long, value_name = "FILE.toml")]
    pub config: PathBuf,
    /// Folder for policy.safetensors and imitate.json (created if missing).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// DAgger rounds after the planner's own round.
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub rounds: usize,
    /// Training episodes flown per round.
    #[arg(long, value_name = "N", default_value_t = 1000)]
    pub episodes_per_round: usize,
    /// Gradient steps after each round, on everything labelled so far.
    #[arg(long, value_name = "N", default_value_t = 4000)]
    pub steps_per_round: usize,
    /// Minibatch size.
    #[arg(long, value_name = "N", default_value_t = 256)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, value_name = "LR", default_value_t = 1e-3)]
    pub lr: f64,
    /// Seed of the training episodes (the network's initialisation uses the config's seed).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub seed: u64,
    /// Test episodes per level [default: eval.episodes from the config].
    #[arg(long, value_name = "N")]
    pub episodes: Option<usize>,
    /// Test levels, comma-separated [default: eval.levels from the config].
    #[arg(long, value_name = "LEVELS", value_delimiter = ',')]
    pub levels: Vec<Level>,
}

pub fn run(args: ImitateArgs) -> anyhow::Result<()> {
    let cfg = ExperimentConfig::from_file(&args.config)?;
    let episodes = args.episodes.unwrap_or(cfg.eval.episodes);
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let levels = if args.levels.is_empty() {
        cfg.eval.levels.clone()
    } else {
        args.levels.clone()
    };
    let opts = actor::imitate::ImitateOptions {
        rounds: args.rounds,
        episodes_per_round: args.episodes_per_round,
        steps_per_round: args.steps_per_round,
        batch: args.batch,
        lr: args.lr,
        seed: args.seed,
    };
    opts.validate()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let started = Instant::now();
    let encoder = cfg.load_encoder()?;
    let train = cfg.world.train_buffer();
    let latents = actor::Latents::for_buffer(encoder.clone(), &train)?;
    let mut ddpg = model::Ddpg::new(cfg.ddpg.clone(), model::Device::Cpu)?;
    let observation = cfg.world.observation();
    let rounds = actor::imitate::imitate(&mut ddpg, observation, &train, &latents, &opts, |r| {
        tracing::info!(
            round = r.round,
            by = %r.rolled_out_by,
            success = format!("{:.3}", r.rollout_success),
            labelled = r.total_labelled,
            unlabelled = r.unlabelled,
            loss = format!("{:.4}", r.loss),
            "round done"
        );
    })?;
    let policy = ddpg.policy(model::Device::Cpu)?;
    let policy_path = args.out.join("policy.safetensors");
    write_bytes(&policy_path, &policy.to_bytes()?)?;
    let mut pairs = Vec::new();
    for level in levels {
        let test = cfg.world.test_level(level);
        let lat = actor::Latents::for_buffer(encoder.clone(), test.bases())?;
        let (planner, _) = actor::imitate::expert_level(&test, episodes, cfg.eval.seed)?;
        let (network, _) = actor::evaluate_level(
            &policy,
            observation,
            &test,
            &lat,
            actor::Rollouts::deterministic(episodes, cfg.eval.parallel_envs, cfg.eval.seed),
        )?;
        pairs.push(actor::imitate::PlannerAndNetwork { planner, network });
    }
    let report = actor::imitate::ImitationReport {
        config: args.config.display().to_string(),
        rays: cfg.world.rays,
        options: opts,
        rounds,
        levels: pairs,
        seconds: started.elapsed().as_secs_f64(),
    };
    write_json(&args.out.join("imitate.json"), &report)?;
    let pct = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.1}", 100.0 * v));
    println!(
        "{} test episodes per level; success % (planner / network):",
        episodes
    );
    println!("level   | total         | SL (physical) | No SL (physical) | No SL (box)");
    for p in &report.levels {
        println!(
            "{:<7} | {:>5} / {:<5} | {:>5} / {:<5} | {:>6} / {:<7} | {:>5} / {:<5}",
            p.planner.level.name(),
            pct(Some(p.planner.success)),
            pct(Some(p.network.success)),
            pct(p.planner.sl_physical.success_sl),
            pct(p.network.sl_physical.success_sl),
            pct(p.planner.sl_physical.success_no_sl),
            pct(p.network.sl_physical.success_no_sl),
            pct(p.planner.sl_box.success_no_sl),
            pct(p.network.sl_box.success_no_sl),
        );
    }
    println!(
        "policy: {} (re-evaluate: hwr evaluate --policy {} --config {} --level L)",
        policy_path.display(),
        policy_path.display(),
        args.config.display()
    );
    Ok(())
}
