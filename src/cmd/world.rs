//! The world's and relabeling's commands: `hwr workspaces stats`, `hwr episodes`, `hwr relabel`,
//! `hwr render`, and the `hwr bench env` / `hwr bench relabel` measurements.
//!
//! Seeding: one `--seed S` gives everything. The workspace buffer's seeds derive from S
//! ([`WorkspaceBuffer::generate`]); the episodes draw from ChaCha8(S) on stream 1, relabeling
//! from ChaCha8(S) on stream 2. `hwr workspaces stats` draws test episodes as the evaluator
//! does ([`env::TestLevel::episodes`] with evaluation seed S) on the bases of the same seeds.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use env::relabel::{mean_turn_angle, path_clearance};
use env::{
    Env, Episode, Level, Method, Policy, Skip, Strategy, WorkspaceBuffer, relabel, run_episode,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::render::{Panel, render_panels};

/// A count that must be at least 1.
fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// Runs `count` episodes with `policy` in workspaces drawn from `buffer`, calling `each` on every
/// one as it finishes.
fn run_episodes(
    buffer: &WorkspaceBuffer,
    policy: Policy,
    count: usize,
    rng: &mut ChaCha8Rng,
    mut each: impl FnMut(usize, Episode) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    for i in 0..count {
        let (_, ws) = buffer.sample(rng);
        let mut env = Env::in_workspace(ws, rng)?;
        let mut act_rng = ChaCha8Rng::seed_from_u64(rng.random());
        let ep = run_episode(&mut env, |e| policy.act(e, &mut act_rng))?;
        each(i, ep)?;
    }
    Ok(())
}

/// Refuses to write into a directory that does not exist, before any work is done.
fn check_out_path(path: &Path) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        bail!("output directory {} does not exist", dir.display());
    }
    if path.is_dir() {
        bail!("{} is a directory", path.display());
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// hwr workspaces stats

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

#[derive(Serialize)]
struct Stats {
    level: Level,
    count: usize,
    episodes: usize,
    seed: u64,
    /// The goal cap the episodes were drawn with (cells per axis); null for none.
    goal_cap: Option<f64>,
    /// Fraction of episodes the report's clearance-box walk calls feasible.
    sl_box_feasible: f64,
    /// Fraction of episodes the straight policy solves under the collision rule.
    sl_physical_feasible: f64,
    /// Rectangles drawn per episode's workspace (hard: the base's and the passage pair).
    mean_obstacles: f64,
    /// 4-connected obstacle regions per episode's workspace (overlapping rectangles merge).
    mean_obstacle_components: f64,
    mean_free_fraction: f64,
    mean_start_goal_distance: f64,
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
    let test = env::TestLevel::generate(args.level, args.count, args.seed, cap);
    let eps = test.episodes(args.episodes, args.seed)?;
    let n = eps.len() as f64;
    let mean = |f: &dyn Fn(&env::TestEpisode) -> f64| eps.iter().map(f).sum::<f64>() / n;
    let s = Stats {
        level: args.level,
        count: args.count,
        episodes: args.episodes,
        seed: args.seed,
        goal_cap: cap,
        sl_box_feasible: mean(&|e| env::sl_box(&e.grid, e.start, e.goal) as u8 as f64),
        sl_physical_feasible: mean(&|e| env::sl_physical(&e.grid, e.start, e.goal) as u8 as f64),
        mean_obstacles: mean(&|e| e.rects.len() as f64),
        mean_obstacle_components: mean(&|e| e.grid.obstacle_components() as f64),
        mean_free_fraction: mean(&|e| e.grid.free_fraction()),
        mean_start_goal_distance: mean(&|e| (e.goal[0] - e.start[0]).hypot(e.goal[1] - e.start[1])),
    };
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

// ---------------------------------------------------------------------------------------------
// hwr episodes

#[derive(Args)]
pub struct EpisodesArgs {
    /// Workspace level: empty, train, medium, easy or hard.
    #[arg(long, required_unless_present = "synthetic")]
    pub level: Option<Level>,
    /// Policy: straight (a = g − p) or random (a uniformly random direction every step).
    #[arg(long, required_unless_present = "synthetic")]
    pub policy: Option<Policy>,
    /// Instead of running a policy: synthetic detour episodes, the ones `[actor] prefill`
    /// inserts (a bent path in the empty workspace, a passage around it, the straight line
    /// blocked), with the report's 7×7 passage.
    #[arg(long, conflicts_with_all = ["level", "policy"])]
    pub synthetic: bool,
    /// Episodes to run.
    #[arg(long, value_parser = positive)]
    pub count: usize,
    /// Seed of the workspace buffer and the episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Workspaces in the buffer the episodes draw from.
    #[arg(long, default_value = "100", value_parser = positive)]
    pub workspaces: usize,
    /// Output file: one JSON object per line (docs/episode-jsonl.md).
    #[arg(long)]
    pub out: PathBuf,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize, Default)]
struct EpisodesSummary {
    episodes: usize,
    lines: usize,
    outcomes: BTreeMap<&'static str, usize>,
    mean_steps: f64,
    out: String,
}

pub fn episodes(args: EpisodesArgs) -> anyhow::Result<()> {
    check_out_path(&args.out)?;
    let mut rng = stream(args.seed, 1);
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut out = BufWriter::new(file);
    let mut s = EpisodesSummary {
        out: args.out.display().to_string(),
        ..Default::default()
    };
    let mut steps = 0usize;
    let mut write = |ep: Episode| -> anyhow::Result<()> {
        *s.outcomes.entry(ep.outcome.name()).or_default() += 1;
        steps += ep.len();
        serde_json::to_writer(&mut out, &ep)?;
        out.write_all(b"\n")?;
        s.lines += 1;
        Ok(())
    };
    match (args.level, args.policy) {
        (Some(level), Some(policy)) => {
            let buffer = WorkspaceBuffer::generate(level, args.workspaces, args.seed);
            run_episodes(&buffer, policy, args.count, &mut rng, |_, ep| write(ep))?
        }
        _ => {
            for _ in 0..args.count {
                let ep = env::relabel::detour::synthetic(env::relabel::RP_CLEAR_HALF, &mut rng)
                    .context("no synthetic episode within the tries (never seen; a bug)")?;
                write(ep)?;
            }
        }
    }
    out.flush()?;
    s.episodes = args.count;
    s.mean_steps = steps as f64 / args.count as f64;
    tracing::info!(episodes = s.episodes, out = %s.out, "episodes written");
    if args.json {
        return crate::cmd::print_json(&s);
    }
    let source = match (args.level, args.policy) {
        (Some(l), Some(p)) => format!("{l} {p}"),
        _ => "synthetic detours".to_string(),
    };
    println!(
        "{} episodes ({source}, seed {}) written to {}",
        s.episodes, args.seed, s.out
    );
    for (k, v) in &s.outcomes {
        println!("  {k}: {v}");
    }
    println!("mean steps: {:.2}", s.mean_steps);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// hwr relabel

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
    /// Workspaces in the buffer the episodes draw from.
    #[arg(long, default_value = "100", value_parser = positive)]
    pub workspaces: usize,
    /// Output file: episode JSONL; relabeled lines carry "strategy" and "relabeled_from".
    #[arg(long)]
    pub out: PathBuf,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize, Default)]
struct RelabelSummary {
    strategy: String,
    zigzag_threshold: f64,
    goal_retries: usize,
    level: String,
    policy: String,
    seed: u64,
    episodes: usize,
    failed: usize,
    relabeled: usize,
    skipped_zigzag: usize,
    skipped_no_goal_fitted: usize,
    skipped_too_short: usize,
    skipped_collides: usize,
    skipped_sl_infeasible: usize,
    /// `bend` strategies: relabeled episodes whose path was bent (the rest were too short for
    /// an arc and kept the flown path, as `rp` does).
    bent: usize,
    /// Relabeled episodes whose straight line from start to goal fails both straight-line
    /// tests (the report's box test and our physical one): successes a straight line could not
    /// have had. `+block` strategies aim for this; where it is not so, they fell back to the
    /// plain strategy (the path left no room for a blocking obstacle).
    straight_line_blocked: usize,
    lines: usize,
    /// Relabeled episodes: mean over episodes of the mean distance from path positions to the
    /// nearest blocked cell centre (walls included; collision is < 1.5).
    mean_path_clearance: Option<f64>,
    /// Relabeled episodes: mean of each episode's smallest clearance.
    mean_min_path_clearance: Option<f64>,
    mean_obstacle_cells: Option<f64>,
    mean_obstacle_components: Option<f64>,
    /// Relabeled episodes whose workspace has no obstacle cell at all.
    empty_workspaces: usize,
    mean_relabeled_steps: Option<f64>,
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
    check_out_path(&args.out)?;
    let strategy = args
        .strategy
        .with_zigzag_threshold(args.zigzag_threshold)
        .with_goal_retries(args.goal_retries);
    let buffer = WorkspaceBuffer::generate(args.level, args.workspaces, args.seed);
    let mut rng = stream(args.seed, 1);
    let mut relabel_rng = stream(args.seed, 2);
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut out = BufWriter::new(file);
    let mut s = RelabelSummary {
        strategy: strategy.to_string(),
        zigzag_threshold: strategy.zigzag_threshold,
        goal_retries: strategy.goal_retries,
        level: args.level.to_string(),
        policy: args.policy.to_string(),
        seed: args.seed,
        out: args.out.display().to_string(),
        ..Default::default()
    };
    let (mut clear, mut min_clear, mut cells, mut comps, mut steps) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut write = |ep: &Episode, s: &mut RelabelSummary| -> anyhow::Result<u64> {
        serde_json::to_writer(&mut out, ep)?;
        out.write_all(b"\n")?;
        s.lines += 1;
        Ok(s.lines as u64 - 1)
    };
    run_episodes(&buffer, args.policy, args.count, &mut rng, |i, ep| {
        let line = write(&ep, &mut s)?;
        if ep.is_success() {
            return Ok(());
        }
        s.failed += 1;
        match relabel(&ep, &strategy, &mut relabel_rng) {
            Ok(mut r) => {
                r.relabeled_from = Some(line);
                s.relabeled += 1;
                let (mean, min) = path_clearance(&r);
                clear += mean;
                min_clear += min;
                cells += r.grid.obstacle_cells() as f64;
                comps += r.grid.obstacle_components() as f64;
                steps += r.len() as f64;
                s.empty_workspaces += (r.grid.obstacle_cells() == 0) as usize;
                if strategy.method == Method::Bend {
                    s.bent += env::relabel::detour::is_bent(&ep, &r) as usize;
                }
                s.straight_line_blocked +=
                    env::relabel::detour::straight_line_blocked(&r.grid, r.start, r.goal) as usize;
                write(&r, &mut s)?;
            }
            Err(skip) => {
                match skip {
                    Skip::ZigZag { .. } => s.skipped_zigzag += 1,
                    Skip::NoGoalFitted => s.skipped_no_goal_fitted += 1,
                    Skip::TooShort { .. } => s.skipped_too_short += 1,
                    Skip::Collides => s.skipped_collides += 1,
                    Skip::SlInfeasible => s.skipped_sl_infeasible += 1,
                    Skip::NotFailed | Skip::NoRelabeling | Skip::PerTransition => {}
                }
                if strategy.method != Method::None {
                    tracing::info!(episode = i, line, outcome = %ep.outcome, reason = skip.name(), "not relabeled: {skip}");
                }
            }
        }
        Ok(())
    })?;
    out.flush()?;
    s.episodes = args.count;
    if s.relabeled > 0 {
        let n = s.relabeled as f64;
        s.mean_path_clearance = Some(clear / n);
        s.mean_min_path_clearance = Some(min_clear / n);
        s.mean_obstacle_cells = Some(cells / n);
        s.mean_obstacle_components = Some(comps / n);
        s.mean_relabeled_steps = Some(steps / n);
    }
    if args.json {
        return crate::cmd::print_json(&s);
    }
    println!(
        "{} episodes ({} {}, seed {}), {} failed; strategy {}",
        s.episodes, s.level, s.policy, s.seed, s.failed, s.strategy
    );
    println!("  relabeled: {}", s.relabeled);
    println!("  skipped by zig-zag: {}", s.skipped_zigzag);
    println!("  no goal fitted: {}", s.skipped_no_goal_fitted);
    println!("  too short to cut: {}", s.skipped_too_short);
    println!("  collides after the shift: {}", s.skipped_collides);
    println!("  straight line infeasible: {}", s.skipped_sl_infeasible);
    if strategy.method == Method::Bend {
        println!("  relabeled with a bent path: {}", s.bent);
    }
    println!(
        "  relabeled with the straight line blocked (box and physical tests): {}",
        s.straight_line_blocked
    );
    if let (Some(c), Some(m), Some(o), Some(k)) = (
        s.mean_path_clearance,
        s.mean_min_path_clearance,
        s.mean_obstacle_cells,
        s.mean_obstacle_components,
    ) {
        println!(
            "  relabeled workspaces: mean path clearance {c:.2} (mean minimum {m:.2}), {o:.1} obstacle cells in {k:.2} regions, {} empty",
            s.empty_workspaces
        );
    }
    println!("{} lines written to {}", s.lines, s.out);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// hwr render

#[derive(Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["level", "episodes"])))]
pub struct RenderArgs {
    /// Draw a generated workspace of this level (with --seed), with a start, goal and the
    /// straight-line path.
    #[arg(long, conflicts_with = "episodes")]
    pub level: Option<Level>,
    /// Workspace seed (with --level); the start and goal are drawn from it too.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Policy for the path drawn with --level: straight or random.
    #[arg(long, default_value = "straight")]
    pub policy: Policy,
    /// Draw an episode from this JSONL file (with --index). An original and its relabeled copy
    /// are drawn side by side.
    #[arg(long, requires = "index")]
    pub episodes: Option<PathBuf>,
    /// Line of --episodes to draw (0-based): an original (with its relabeled copy on the next
    /// line, if any) or a relabeled line (with its original).
    #[arg(long, requires = "episodes")]
    pub index: Option<usize>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Print one JSON object describing what was drawn on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Rendered {
    out: String,
    panels: Vec<String>,
}

fn title(ep: &Episode, what: &str) -> String {
    let mut t = format!("{what}: {}, {} steps, {}", ep.level, ep.len(), ep.outcome);
    if ep.strategy.is_none() {
        t.push_str(&format!(
            ", mean turn {:.2} rad",
            mean_turn_angle(&ep.actions)
        ));
    }
    t
}

fn read_lines(path: &Path) -> anyhow::Result<Vec<String>> {
    let f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    BufReader::new(f)
        .lines()
        .collect::<Result<_, _>>()
        .with_context(|| format!("reading {}", path.display()))
}

fn parse_line(lines: &[String], i: usize, path: &Path) -> anyhow::Result<Episode> {
    serde_json::from_str(&lines[i])
        .with_context(|| format!("{} line {i} is not an episode", path.display()))
}

pub fn render(args: RenderArgs) -> anyhow::Result<()> {
    check_out_path(&args.out)?;
    let episodes: Vec<(Episode, String)> = match (&args.level, &args.episodes, args.index) {
        (Some(level), _, _) => {
            let ws = level.generate(args.seed);
            let mut rng = stream(args.seed, 1);
            let mut env = Env::in_workspace(&ws, &mut rng)?;
            let ep = run_episode(&mut env, |e| args.policy.act(e, &mut rng))?;
            let t = format!(
                "{level} seed {}: {} {} steps, {}",
                args.seed,
                args.policy,
                ep.len(),
                ep.outcome
            );
            vec![(ep, t)]
        }
        (None, Some(path), Some(i)) => {
            let lines = read_lines(path)?;
            if i >= lines.len() {
                bail!(
                    "--index {i} is past the end of {} ({} lines)",
                    path.display(),
                    lines.len()
                );
            }
            let ep = parse_line(&lines, i, path)?;
            if let Some(j) = ep.relabeled_from {
                let j = j as usize;
                if j >= lines.len() {
                    bail!("line {i} says it was relabeled from line {j}, which does not exist");
                }
                let orig = parse_line(&lines, j, path)?;
                let t = title(&orig, &format!("original (line {j})"));
                let rt = format!(
                    "{} (line {i}): {} steps, {}",
                    ep.strategy.map_or("relabeled".into(), |s| s.to_string()),
                    ep.len(),
                    ep.outcome
                );
                vec![(orig, t), (ep, rt)]
            } else {
                let next = (i + 1 < lines.len())
                    .then(|| parse_line(&lines, i + 1, path))
                    .transpose()?;
                let t = title(&ep, &format!("line {i}"));
                match next {
                    Some(r) if r.relabeled_from == Some(i as u64) => {
                        let rt = format!(
                            "{} (line {}): {} steps, {}",
                            r.strategy.map_or("relabeled".into(), |s| s.to_string()),
                            i + 1,
                            r.len(),
                            r.outcome
                        );
                        vec![(ep, t), (r, rt)]
                    }
                    _ => vec![(ep, t)],
                }
            }
        }
        _ => bail!("give either --level (with --seed) or --episodes with --index"),
    };
    let panels: Vec<Panel> = episodes
        .iter()
        .map(|(ep, t)| Panel {
            title: t.clone(),
            grid: &ep.grid,
            start: ep.start,
            goal: ep.goal,
            path: &ep.positions,
            outcome: Some(ep.outcome),
        })
        .collect();
    render_panels(&args.out, &panels, (520, 560))?;
    let r = Rendered {
        out: args.out.display().to_string(),
        panels: episodes.into_iter().map(|(_, t)| t).collect(),
    };
    if args.json {
        return crate::cmd::print_json(&r);
    }
    for p in &r.panels {
        println!("{p}");
    }
    println!("written to {}", r.out);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// hwr bench env / relabel

#[derive(Args)]
pub struct BenchEnvArgs {
    /// Environment steps to time.
    #[arg(long, default_value = "20000000", value_parser = positive)]
    pub steps: usize,
    /// Workspace level of the buffer (100 workspaces).
    #[arg(long, default_value = "medium")]
    pub level: Level,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct EnvBench {
    /// Steps per second, one thread, random unit actions, resets (workspace, start, goal) included.
    env_steps_per_s: f64,
    /// Peer figure: episodes per second in the same run.
    episodes_per_s: f64,
    /// Peer figure: collision checks alone per second, on the same positions' kind of points.
    contact_checks_per_s: f64,
    steps: usize,
    episodes: usize,
    level: Level,
    seconds: f64,
}

pub fn bench_env(args: BenchEnvArgs) -> anyhow::Result<()> {
    let buffer = WorkspaceBuffer::generate(args.level, 100, args.seed);
    let mut rng = stream(args.seed, 1);
    let mut env = Env::in_workspace(&buffer.workspaces[0], &mut rng)?;
    let (mut steps, mut episodes) = (0usize, 0usize);
    let t0 = Instant::now();
    while steps < args.steps {
        env.reset(&buffer, &mut rng)?;
        episodes += 1;
        loop {
            let s = env.step(env::random_action(&mut rng))?;
            steps += 1;
            if s.outcome.is_some() {
                break;
            }
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    std::hint::black_box(env.position());
    // Peer: Grid::contact alone, on random points of the grid's box.
    let checks = args.steps;
    let grids: Vec<_> = buffer.workspaces.iter().map(|w| w.grid).collect();
    let t1 = Instant::now();
    let mut hits = 0usize;
    for i in 0..checks {
        let p = [rng.random_range(0.0..31.0), rng.random_range(0.0..31.0)];
        hits += grids[i % grids.len()]
            .contact(std::hint::black_box(p))
            .is_some() as usize;
    }
    let check_s = t1.elapsed().as_secs_f64();
    std::hint::black_box(hits);
    let b = EnvBench {
        env_steps_per_s: steps as f64 / seconds,
        episodes_per_s: episodes as f64 / seconds,
        contact_checks_per_s: checks as f64 / check_s,
        steps,
        episodes,
        level: args.level,
        seconds,
    };
    if args.json {
        return crate::cmd::print_json(&b);
    }
    println!(
        "env steps/s (one thread, random actions, resets included): {:.0}",
        b.env_steps_per_s
    );
    println!(
        "episodes/s: {:.0}; collision checks alone/s: {:.0}",
        b.episodes_per_s, b.contact_checks_per_s
    );
    Ok(())
}

#[derive(Args)]
pub struct BenchRelabelArgs {
    /// Failed episodes in the pool each strategy relabels.
    #[arg(long, default_value = "5000", value_parser = positive)]
    pub episodes: usize,
    /// Passes over the pool per strategy.
    #[arg(long, default_value = "20", value_parser = positive)]
    pub passes: usize,
    /// Workspace level of the episodes.
    #[arg(long, default_value = "medium")]
    pub level: Level,
    /// Policy that makes the episodes: straight or random.
    #[arg(long, default_value = "random")]
    pub policy: Policy,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct StrategyBench {
    goal_retries: usize,
    /// Relabeled episodes produced per second (skips not counted), one thread.
    relabeled_per_s: f64,
    /// relabel() calls per second, skips included.
    calls_per_s: f64,
    relabeled_fraction: f64,
}

#[derive(Serialize)]
struct RelabelBench {
    level: Level,
    policy: Policy,
    failed_episodes: usize,
    passes: usize,
    strategies: BTreeMap<String, StrategyBench>,
    /// Peer figure: failed episodes generated per second (running the env), one thread.
    episodes_generated_per_s: f64,
}

pub fn bench_relabel(args: BenchRelabelArgs) -> anyhow::Result<()> {
    let buffer = WorkspaceBuffer::generate(args.level, 100, args.seed);
    let mut rng = stream(args.seed, 1);
    let mut pool = Vec::with_capacity(args.episodes);
    let t0 = Instant::now();
    let mut generated = 0usize;
    while pool.len() < args.episodes {
        let (_, ws) = buffer.sample(&mut rng);
        let mut env = Env::in_workspace(ws, &mut rng)?;
        let mut act_rng = ChaCha8Rng::seed_from_u64(rng.random());
        let ep = run_episode(&mut env, |e| args.policy.act(e, &mut act_rng))?;
        generated += 1;
        if !ep.is_success() {
            pool.push(ep);
        }
        if generated > 100 * args.episodes {
            bail!(
                "the {} policy almost never fails on {}: no pool to relabel",
                args.policy,
                args.level
            );
        }
    }
    let gen_s = t0.elapsed().as_secs_f64();
    let mut strategies = BTreeMap::new();
    let default = env::relabel::GOAL_RETRIES;
    // Peer rows: ct and rp with the authors' 1000 goal retries.
    let runs = [
        ("ct", default),
        ("ct+zigzag-filter", default),
        ("rp", default),
        ("rp+zigzag-filter", default),
        ("sl", default),
        ("ct", 1000),
        ("rp", 1000),
    ];
    for (name, retries) in runs {
        let strategy = name.parse::<Strategy>()?.with_goal_retries(retries);
        let key = if retries == default || strategy.method == Method::Sl {
            name.to_string()
        } else {
            format!("{name}@{retries}-retries")
        };
        let mut relabel_rng = stream(args.seed, 2);
        let mut ok = 0usize;
        let t = Instant::now();
        for _ in 0..args.passes {
            for ep in &pool {
                ok +=
                    relabel(std::hint::black_box(ep), &strategy, &mut relabel_rng).is_ok() as usize;
            }
        }
        let secs = t.elapsed().as_secs_f64();
        let calls = args.passes * pool.len();
        strategies.insert(
            key,
            StrategyBench {
                goal_retries: retries,
                relabeled_per_s: ok as f64 / secs,
                calls_per_s: calls as f64 / secs,
                relabeled_fraction: ok as f64 / calls as f64,
            },
        );
    }
    let b = RelabelBench {
        level: args.level,
        policy: args.policy,
        failed_episodes: pool.len(),
        passes: args.passes,
        strategies,
        episodes_generated_per_s: generated as f64 / gen_s,
    };
    if args.json {
        return crate::cmd::print_json(&b);
    }
    println!(
        "{} failed {} episodes on {}, {} passes, one thread:",
        b.failed_episodes, b.policy, b.level, b.passes
    );
    for (k, v) in &b.strategies {
        println!(
            "  {k:18} {:>10.0} relabeled/s  {:>10.0} calls/s  ({:.0}% relabeled)",
            v.relabeled_per_s,
            v.calls_per_s,
            100.0 * v.relabeled_fraction
        );
    }
    println!(
        "peer: {:.0} episodes generated/s",
        b.episodes_generated_per_s
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn relabel_args(strategy: &str, out: PathBuf) -> RelabelArgs {
        RelabelArgs {
            strategy: strategy.parse().unwrap(),
            level: Level::Medium,
            policy: Policy::Random,
            count: 300,
            seed: 3,
            zigzag_threshold: std::f64::consts::FRAC_PI_2,
            goal_retries: env::relabel::GOAL_RETRIES,
            workspaces: 20,
            out,
            json: true,
        }
    }

    fn read(path: &Path) -> Vec<Episode> {
        read_lines(path)
            .unwrap()
            .iter()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    #[test]
    fn relabel_writes_each_original_then_its_relabeled_copy() {
        let dir = tempfile::tempdir().unwrap();
        for strategy in [
            "ct",
            "rp+zigzag-filter",
            "sl",
            "none",
            "rp+block",
            "bend+block",
        ] {
            let out = dir.path().join(format!("{strategy}.jsonl"));
            relabel_cmd(relabel_args(strategy, out.clone())).unwrap();
            let eps = read(&out);
            let originals = eps.iter().filter(|e| e.strategy.is_none()).count();
            assert_eq!(originals, 300, "{strategy}");
            let mut relabeled = 0;
            for (i, e) in eps.iter().enumerate() {
                e.validate().unwrap();
                match e.relabeled_from {
                    Some(j) => {
                        relabeled += 1;
                        assert_eq!(j as usize, i - 1, "a relabeled line follows its original");
                        assert!(!eps[i - 1].is_success() && eps[i - 1].strategy.is_none());
                        assert_eq!(e.strategy.unwrap().to_string(), strategy);
                        assert!(e.is_success());
                    }
                    None => assert!(e.strategy.is_none()),
                }
            }
            if strategy == "none" {
                assert_eq!(relabeled, 0);
            } else {
                assert!(relabeled > 50, "{strategy}: {relabeled}");
            }
        }
        // her-future has no episodes to write: a clear error, and no file.
        let her = dir.path().join("her.jsonl");
        let err = relabel_cmd(relabel_args("her-future", her.clone()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("not whole episodes"), "{err}");
        assert!(!her.exists());
        // Same seed, same file.
        let a = dir.path().join("a.jsonl");
        let b = dir.path().join("b.jsonl");
        relabel_cmd(relabel_args("rp", a.clone())).unwrap();
        relabel_cmd(relabel_args("rp", b.clone())).unwrap();
        assert_eq!(std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    }

    #[test]
    fn episodes_and_render_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("e.jsonl");
        episodes(EpisodesArgs {
            level: Some(Level::Easy),
            policy: Some(Policy::Straight),
            synthetic: false,
            count: 50,
            seed: 1,
            workspaces: 10,
            out: out.clone(),
            json: true,
        })
        .unwrap();
        let eps = read(&out);
        assert_eq!(eps.len(), 50);
        assert!(
            eps.iter()
                .all(|e| e.level == Level::Easy && e.validate().is_ok())
        );
        let rl = dir.path().join("r.jsonl");
        relabel_cmd(relabel_args("ct", rl.clone())).unwrap();
        let lines = read(&rl);
        let i = lines
            .iter()
            .position(|e| e.relabeled_from.is_some())
            .unwrap();
        for (index, file) in [(i, &rl), (i - 1, &rl), (0, &out)] {
            let png = dir.path().join(format!("{index}.png"));
            render(RenderArgs {
                level: None,
                seed: 0,
                policy: Policy::Straight,
                episodes: Some(file.clone()),
                index: Some(index),
                out: png.clone(),
                json: true,
            })
            .unwrap();
            let bytes = std::fs::read(&png).unwrap();
            assert_eq!(&bytes[1..4], b"PNG");
        }
        let png = dir.path().join("ws.png");
        render(RenderArgs {
            level: Some(Level::Hard),
            seed: 4,
            policy: Policy::Random,
            episodes: None,
            index: None,
            out: png.clone(),
            json: true,
        })
        .unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        // Past the end is an error, and writes nothing.
        let bad = dir.path().join("bad.png");
        let err = render(RenderArgs {
            level: None,
            seed: 0,
            policy: Policy::Straight,
            episodes: Some(out.clone()),
            index: Some(50),
            out: bad.clone(),
            json: false,
        })
        .unwrap_err();
        assert!(err.to_string().contains("past the end"), "{err}");
        assert!(!bad.exists());
    }

    #[test]
    fn bad_output_paths_are_refused_before_any_work() {
        let err = episodes(EpisodesArgs {
            level: Some(Level::Easy),
            policy: Some(Policy::Straight),
            synthetic: false,
            count: 5,
            seed: 1,
            workspaces: 10,
            out: PathBuf::from("/nonexistent-dir/e.jsonl"),
            json: false,
        })
        .unwrap_err();
        assert!(err.to_string().contains("does not exist"), "{err}");
        assert!(positive("0").is_err() && positive("-1").is_err() && positive("3") == Ok(3));
    }
}
