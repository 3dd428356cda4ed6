//! `hwr episodes`: episodes of a policy (or synthetic detours) written as episode JSONL.

use std::collections::BTreeMap;

use anyhow::Context;
use clap::Args;
use env::measure::{run_episodes, run_test_episodes, stream};
use env::{Episode, Level, Policy, TestLevel, WorkspaceBuffer};
use serde::Serialize;

use super::{EpisodeOut, positive};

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
    /// Draw the level's test episodes, as `hwr workspaces stats` and the evaluator's rules draw
    /// them on --workspaces base workspaces of --seed: easy with its goal cap (the goal within
    /// ±15 of the start on each axis), hard with a new passage per episode. Without it, training
    /// episodes: a workspace of the level's generator, then the common start and goal rule (no
    /// cap, and for hard the one passage each workspace was generated with).
    #[arg(long, requires = "level")]
    pub test: bool,
    /// Episodes to run.
    #[arg(long, value_parser = positive)]
    pub count: usize,
    /// Seed of the workspace buffer and the episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub output: EpisodeOut,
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
    let mut out = args.output.create()?;
    let mut rng = stream(args.seed, 1);
    let mut s = EpisodesSummary {
        out: args.output.out.display().to_string(),
        ..Default::default()
    };
    let mut steps = 0usize;
    let mut write = |ep: Episode| -> anyhow::Result<()> {
        *s.outcomes.entry(ep.outcome.name()).or_default() += 1;
        steps += ep.len();
        out.write(&ep)?;
        Ok(())
    };
    match (args.level, args.policy) {
        (Some(level), Some(policy)) if args.test => {
            let test = TestLevel::generate(
                level,
                args.output.workspaces,
                args.seed,
                level.default_goal_cap(),
            );
            run_test_episodes(&test, policy, args.count, args.seed, |_, ep| write(ep))?
        }
        (Some(level), Some(policy)) => {
            let buffer = WorkspaceBuffer::generate(level, args.output.workspaces, args.seed);
            run_episodes(&buffer, policy, args.count, &mut rng, |_, ep| write(ep))?
        }
        _ => {
            for _ in 0..args.count {
                let ep = env::relabel::prefill::synthetic(env::relabel::RP_CLEAR_HALF, &mut rng)
                    .context("no synthetic episode within the tries (never seen; a bug)")?;
                write(ep)?;
            }
        }
    }
    s.lines = out.finish()?;
    s.episodes = args.count;
    s.mean_steps = steps as f64 / args.count as f64;
    tracing::info!(episodes = s.episodes, out = %s.out, "episodes written");
    if args.output.json {
        return crate::cmd::print_json(&s);
    }
    let source = match (args.level, args.policy) {
        (Some(l), Some(p)) if args.test => format!("{l} test episodes, {p}"),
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
