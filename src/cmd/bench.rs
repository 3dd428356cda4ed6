//! `hwr bench …`: measurements, each printing its figure beside a peer figure. A plain
//! dispatcher: each variant's arguments and run function live with the area they measure.

use clap::{Args, Subcommand};

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchCommand,
}

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Environment steps per second on one thread: random unit actions, no policy, resets
    /// included. `--json` prints {"env_steps_per_s": …, …}.
    Env(crate::cmd::world::BenchEnvArgs),
    /// Relabeled episodes per second per strategy on one thread, over a pool of failed episodes.
    Relabel(crate::cmd::world::BenchRelabelArgs),
    /// DDPG updates per second (default: batch 256, obs 20, action 2, 400-300 nets; or a
    /// config's with --config) on synthetic batches, with a per-phase profile, beside the
    /// stable-baselines3 peer where a Python has it. `--json` prints {"updates_per_s": …, "gflops": …, "precision": …,
    /// "peer_updates_per_s": …, …}.
    Learner(crate::cmd::learner_bench::LearnerBenchArgs),
    /// Replay server throughput over loopback TCP: concurrent insert streams of actor-shaped
    /// batches (an episode and its hindsight copy), with the write-ahead log on and off, then
    /// streamed sampling of batches of 256, and RSS at 1M stored transitions. `--json` prints
    /// {"insert_per_s": …, "insert_per_s_no_wal": …, "wal_bytes_per_transition": …,
    /// "sample_per_s": …, "rss_mb_at_1m": …} beside Reverb's figures.
    Replay(crate::cmd::replay_bench::BenchReplayArgs),
    /// The whole system as a user runs it (local cluster, or in process with --in-process) for
    /// a fixed window after the warm-up: updates/s, env steps/s, the time 800k updates take,
    /// each role's CPU share, the learner bench and the stable-baselines3 peer in the same run.
    /// `--json` prints {"updates_per_s": …, "system_vs_learner_bench": …, "cpu": […], …}.
    System(crate::cmd::sysbench::BenchSystemArgs),
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.which {
        BenchCommand::Env(a) => crate::cmd::world::bench_env(a),
        BenchCommand::Relabel(a) => crate::cmd::world::bench_relabel(a),
        BenchCommand::Replay(a) => crate::cmd::replay_bench::run(a),
        BenchCommand::Learner(a) => crate::cmd::learner_bench::run(a),
        BenchCommand::System(a) => crate::cmd::sysbench::run(a),
    }
}
