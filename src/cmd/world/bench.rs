//! `hwr bench env` and `hwr bench relabel`: `env::measure`'s one-thread benches, printed.

use clap::Args;
use env::{Level, Policy};

use super::positive;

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
