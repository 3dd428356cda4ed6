//! The world's and relabeling's commands: `hwr workspaces stats`, `hwr episodes`, `hwr relabel`,
//! `hwr render`, and the `hwr bench env` / `hwr bench relabel` measurements.
//!
//! Seeding: one `--seed S` gives everything. The workspace buffer's seeds derive from S
//! ([`WorkspaceBuffer::generate`]); the episodes draw from ChaCha8(S) on stream 1, relabeling
//! from ChaCha8(S) on stream 2 (`env::measure::stream`). The counting and timing live in
//! `env::measure`; this file parses flags, writes files and prints. `hwr workspaces stats` draws test episodes as the evaluator
//! does ([`env::TestLevel::episodes`] with evaluation seed S) on the bases of the same seeds.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use env::measure::{RelabelCounts, run_episodes, stream};
use env::relabel::mean_turn_angle;
use env::{Env, Episode, Level, Method, Policy, Strategy, WorkspaceBuffer, relabel, run_episode};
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
    let mut write = |ep: &Episode, lines: &mut usize| -> anyhow::Result<u64> {
        serde_json::to_writer(&mut out, ep)?;
        out.write_all(b"\n")?;
        *lines += 1;
        Ok(*lines as u64 - 1)
    };
    run_episodes(&buffer, args.policy, args.count, &mut rng, |i, ep| {
        let line = write(&ep, &mut s.lines)?;
        if ep.is_success() {
            s.counts.add(&ep, None);
            return Ok(());
        }
        let mut result = relabel(&ep, &strategy, &mut relabel_rng);
        s.counts.add(&ep, Some(&result));
        match &mut result {
            Ok(r) => {
                r.relabeled_from = Some(line);
                write(r, &mut s.lines)?;
            }
            Err(skip) if strategy.method != Method::None => {
                tracing::info!(episode = i, line, outcome = %ep.outcome, reason = skip.name(), "not relabeled: {skip}");
            }
            Err(_) => {}
        }
        anyhow::Ok(())
    })?;
    out.flush()?;
    if args.json {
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

pub fn bench_env(args: BenchEnvArgs) -> anyhow::Result<()> {
    let b = env::measure::bench_env(args.level, args.steps, args.seed)?;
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

pub fn bench_relabel(args: BenchRelabelArgs) -> anyhow::Result<()> {
    let b = env::measure::bench_relabel(
        args.level,
        args.policy,
        args.episodes,
        args.passes,
        args.seed,
    )?;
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
