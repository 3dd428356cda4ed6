//! `hwr relabel`: episodes and their relabeled copies as episode JSONL, with relabeling's counts
//! (`env::measure::RelabelCounts`).

use anyhow::bail;
use clap::Args;
use env::measure::{RelabelCounts, run_episodes, stream};
use env::{Level, Method, Policy, Strategy, WorkspaceBuffer, relabel};
use serde::Serialize;

use super::{EpisodeOut, positive};

#[derive(Args)]
pub struct RelabelArgs {
    /// Relabeling strategy: the report's none, ct, ct+zigzag-filter, rp, rp+zigzag-filter, sl;
    /// ours rp+block, bend, bend+block (and their +zigzag-filter twins). her-future relabels
    /// transitions, not episodes, so it has no episodes to write here.
    #[arg(long)]
    pub strategy: Strategy,
    /// Workspace level: empty, train, medium, easy or hard.
    #[arg(long)]
    pub level: Level,
    /// Policy that makes the episodes: straight or random.
    #[arg(long)]
    pub policy: Policy,
    /// Episodes to run (each failed one is followed by its relabeled copy, when there is one).
    #[arg(long, value_parser = positive)]
    pub count: usize,
    /// Seed of the workspace buffer, the episodes and the relabeling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Zig-zag filter threshold: mean angle between successive actions, in radians.
    #[arg(long, default_value_t = std::f64::consts::FRAC_PI_2)]
    pub zigzag_threshold: f64,
    /// Random retries for the new goal after its first candidate (ct, rp).
    #[arg(long, default_value_t = env::relabel::GOAL_RETRIES)]
    pub goal_retries: usize,
    #[command(flatten)]
    pub output: EpisodeOut,
}

#[derive(Serialize, Default)]
struct RelabelSummary {
    strategy: String,
    zigzag_threshold: f64,
    goal_retries: usize,
    level: String,
    policy: String,
    seed: u64,
    #[serde(flatten)]
    counts: RelabelCounts,
    lines: usize,
    out: String,
}

pub fn relabel_cmd(args: RelabelArgs) -> anyhow::Result<()> {
    if !(args.zigzag_threshold.is_finite() && args.zigzag_threshold >= 0.0) {
        bail!(
            "--zigzag-threshold must be a finite angle ≥ 0 (radians), got {}",
            args.zigzag_threshold
        );
    }
    if args.strategy.method == Method::HerFuture {
        bail!(
            "her-future relabels each transition's goal, not whole episodes, so `hwr relabel` has no episodes to write; use it as [actor] strategy"
        );
    }
    let mut out = args.output.create()?;
    let strategy = args
        .strategy
        .with_zigzag_threshold(args.zigzag_threshold)
        .with_goal_retries(args.goal_retries);
    let buffer = WorkspaceBuffer::generate(args.level, args.output.workspaces, args.seed);
    let mut rng = stream(args.seed, 1);
    let mut relabel_rng = stream(args.seed, 2);
    let mut s = RelabelSummary {
        strategy: strategy.to_string(),
        zigzag_threshold: strategy.zigzag_threshold,
        goal_retries: strategy.goal_retries,
        level: args.level.to_string(),
        policy: args.policy.to_string(),
        seed: args.seed,
        out: args.output.out.display().to_string(),
        ..Default::default()
    };
    run_episodes(&buffer, args.policy, args.count, &mut rng, |i, ep| {
        let line = out.write(&ep)?;
        if ep.is_success() {
            s.counts.add(&ep, None);
            return Ok(());
        }
        let mut result = relabel(&ep, &strategy, &mut relabel_rng);
        s.counts.add(&ep, Some(&result));
        match &mut result {
            Ok(r) => {
                r.relabeled_from = Some(line);
                out.write(r)?;
            }
            Err(skip) if strategy.method != Method::None => {
                tracing::info!(episode = i, line, outcome = %ep.outcome, reason = skip.name(), "not relabeled: {skip}");
            }
            Err(_) => {}
        }
        anyhow::Ok(())
    })?;
    s.lines = out.finish()?;
    if args.output.json {
        return crate::cmd::print_json(&s);
    }
    println!(
        "{} episodes ({} {}, seed {}), {} failed; strategy {}",
        s.counts.episodes, s.level, s.policy, s.seed, s.counts.failed, s.strategy
    );
    println!("  relabeled: {}", s.counts.relabeled);
    println!("  skipped by zig-zag: {}", s.counts.skipped_zigzag);
    println!("  no goal fitted: {}", s.counts.skipped_no_goal_fitted);
    println!("  too short to cut: {}", s.counts.skipped_too_short);
    println!("  collides after the shift: {}", s.counts.skipped_collides);
    println!(
        "  straight line infeasible: {}",
        s.counts.skipped_sl_infeasible
    );
    if strategy.method == Method::Bend {
        println!("  relabeled with a bent path: {}", s.counts.bent);
    }
    println!(
        "  relabeled with the straight line blocked (box and physical tests): {}",
        s.counts.straight_line_blocked
    );
    if let (Some(c), Some(m), Some(o), Some(k)) = (
        s.counts.mean_path_clearance,
        s.counts.mean_min_path_clearance,
        s.counts.mean_obstacle_cells,
        s.counts.mean_obstacle_components,
    ) {
        println!(
            "  relabeled workspaces: mean path clearance {c:.2} (mean minimum {m:.2}), {o:.1} obstacle cells in {k:.2} regions, {} empty",
            s.counts.empty_workspaces
        );
    }
    println!("{} lines written to {}", s.lines, s.out);
    Ok(())
}
