//! `hwr workspaces stats`: a level's straight-line feasibility and obstacles (`env::measure::level_stats`).

use clap::{Args, Subcommand};
use env::Level;

use super::positive;

#[derive(Args)]
pub struct WorkspacesArgs {
    #[command(subcommand)]
    pub which: WorkspacesCommand,
}

#[derive(Subcommand)]
pub enum WorkspacesCommand {
    /// Straight-line (SL) feasibility, obstacle count and free-cell fraction of a level's test
    /// episodes.
    ///
    /// Generates COUNT base workspaces from SEED, then draws EPISODES test episodes on them as
    /// the evaluator does (easy: the goal within ±15 of the start on each axis; hard: a new
    /// passage for every episode's start and goal; docs/levels.md) and runs both straight-line
    /// tests on each: the report's clearance-box walk (sl_box, its "SL feasible" column) and
    /// the straight policy a = g − p under the collision rule within 50 steps (sl_physical).
    Stats(StatsArgs),
}

#[derive(Args)]
pub struct StatsArgs {
    /// Workspace level: empty, train, medium, easy or hard.
    #[arg(long)]
    pub level: Level,
    /// Base workspaces in the buffer.
    #[arg(long, default_value = "100", value_parser = positive)]
    pub count: usize,
    /// Test episodes (start/goal draws) to test for SL feasibility.
    #[arg(long, default_value = "1000", value_parser = positive)]
    pub episodes: usize,
    /// Seed of the buffer and the draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The goal within ± CELLS of the start on each axis; 0 for no cap [default: 15 for easy
    /// (the report's evaluation, world.easy_test_goal_cap), none for the other levels].
    #[arg(long, value_name = "CELLS", value_parser = goal_cap)]
    pub goal_cap: Option<f64>,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A goal cap: 0 (none) or a finite number of cells, at least 1.
fn goal_cap(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (v == 0.0 || v >= 1.0) => Ok(v),
        Ok(v) => Err(format!("must be 0 (no cap) or at least 1 cell, got {v}")),
        Err(e) => Err(e.to_string()),
    }
}

pub fn workspaces(args: WorkspacesArgs) -> anyhow::Result<()> {
    match args.which {
        WorkspacesCommand::Stats(a) => stats(a),
    }
}

fn stats(args: StatsArgs) -> anyhow::Result<()> {
    let cap = match args.goal_cap {
        Some(c) => (c > 0.0).then_some(c),
        None => args.level.default_goal_cap(),
    };
    let s = env::measure::level_stats(args.level, args.count, args.episodes, args.seed, cap)?;
    if args.json {
        return crate::cmd::print_json(&s);
    }
    let report = match args.level {
        Level::Easy => " (report: 87–90%)",
        Level::Medium => " (report: 55–59%)",
        Level::Hard => " (report: 1%)",
        _ => "",
    };
    let cap = s.goal_cap.map_or("no goal cap".to_string(), |c| {
        format!("goal within ±{c} of the start")
    });
    println!(
        "level {}: {} base workspaces, {} test episodes ({cap}), seed {}",
        s.level, s.count, s.episodes, s.seed
    );
    println!(
        "SL-feasible, the report's box test: {:.1}%{report}",
        100.0 * s.sl_box_feasible
    );
    println!(
        "SL-feasible, physical (straight policy, collision rule): {:.1}%",
        100.0 * s.sl_physical_feasible
    );
    println!(
        "obstacles per episode: {:.2} rectangles, {:.2} connected regions",
        s.mean_obstacles, s.mean_obstacle_components
    );
    println!("free cells: {:.1}%", 100.0 * s.mean_free_fraction);
    println!(
        "mean start-goal distance: {:.2}",
        s.mean_start_goal_distance
    );
    Ok(())
}
