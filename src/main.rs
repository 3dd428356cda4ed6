//! `hwr`: the one command-line interface. A subcommand per role (replay-server, learner, actor, …)
//! and per tool (workspaces, episodes, render, bench, …).
//!
//! Layout: `main.rs` parses and dispatches; each `cmd/<area>.rs` owns its subcommands' arguments
//! and their thin run functions, which call into the library crates.

mod cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "hwr",
    version,
    about = "Hindsight workspace relabeling: train a neural motion planner with distributed DDPG",
    long_about = "Hindsight workspace relabeling: train a neural motion planner with distributed DDPG.\n\n\
                  A 2D point robot learns to reach goals in 32x32 workspaces with random obstacles. \
                  Failed episodes are relabeled in hindsight: new goal and, for the paper's method, \
                  a new workspace. Logs go to stderr (set RUST_LOG, e.g. RUST_LOG=debug); \
                  --json output goes to stdout."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Show what this build links against: libtorch version, threads, CUDA.
    Doctor(cmd::doctor::DoctorArgs),
    /// Workspace tools: `hwr workspaces stats` (SL feasibility, obstacles, free cells per level).
    Workspaces(cmd::world::WorkspacesArgs),
    /// Run episodes with a built-in policy and write them as episode JSONL.
    Episodes(cmd::world::EpisodesArgs),
    /// Run episodes and write every failed one followed by its relabeled copy (episode JSONL).
    Relabel(cmd::world::RelabelArgs),
    /// Draw a workspace, or an episode from a JSONL file (original and relabeled side by side).
    Render(cmd::world::RenderArgs),
    /// Test episodes of a trained policy (a policy file or a checkpoint) as an animated GIF.
    Movie(cmd::movie::MovieArgs),
    /// Measurements: `hwr bench env|relabel|learner|replay|system`.
    Bench(cmd::bench::BenchArgs),
    /// The convolutional autoencoder: `hwr cae train`, `hwr cae eval`.
    Cae(cmd::cae::CaeArgs),
    /// The replay server: transition tables with a rate limiter and checkpoints, over gRPC.
    ReplayServer(cmd::replay::ReplayServerArgs),
    /// The learner role: samples from a replay server, trains, serves weights and status.
    Learner(cmd::learner::LearnerArgs),
    /// The actor role: runs environments with the newest policy, streams transitions to replay.
    Actor(cmd::actor::ActorArgs),
    /// Evaluate: the evaluator role of a run (--learner URL), or a checkpoint offline
    /// (--checkpoint DIR --level L).
    Evaluate(cmd::evaluate::EvaluateArgs),
    /// A running replay server's tables and learner's progress (Info, GetStatus).
    Status(cmd::status::StatusArgs),
    /// The local multi-process cluster: `hwr cluster up --config FILE.toml --actors N`.
    Cluster(cmd::cluster::ClusterArgs),
    /// Train: replay-server, learner, actors and evaluator in one process (in-memory gRPC).
    Train(cmd::train::TrainArgs),
    /// Campaigns of runs: `hwr campaign run|status FILE`, `hwr campaign report FILE…` (campaigns/*.toml).
    Campaign(cmd::campaign::CampaignArgs),
    /// How far the observation can take a policy: clone a planner (DAgger) and evaluate both.
    Imitate(cmd::imitate::ImitateArgs),
    /// Learning curves (success vs learner updates) of one or more runs, as a PNG.
    Plot(cmd::plot::PlotArgs),
    /// Import networks trained elsewhere: `hwr import authors` (the report's published networks).
    Import(cmd::import::ImportArgs),
}

fn main() -> std::process::ExitCode {
    cmd::init_tracing();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Doctor(args) => cmd::doctor::run(args),
        Command::Workspaces(args) => cmd::world::workspaces(args),
        Command::Episodes(args) => cmd::world::episodes(args),
        Command::Relabel(args) => cmd::world::relabel_cmd(args),
        Command::Render(args) => cmd::world::render(args),
        Command::Movie(args) => cmd::movie::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Cae(args) => cmd::cae::cae_run(args),
        Command::ReplayServer(args) => cmd::replay::run_server(args),
        Command::Learner(args) => cmd::learner::run_learner(args),
        Command::Actor(args) => cmd::actor::run_actor(args),
        Command::Evaluate(args) => cmd::evaluate::run_evaluate(args),
        Command::Status(args) => cmd::status::run_status(args),
        Command::Cluster(args) => cmd::cluster::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Plot(args) => cmd::plot::run(args),
        Command::Import(args) => cmd::import::run(args),
        Command::Imitate(args) => cmd::imitate::run(args),
        Command::Campaign(args) => cmd::campaign::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", hwr::error_chain(&err));
            std::process::ExitCode::FAILURE
        }
    }
}
