//! The `hwr` library behind the CLI: the experiment configuration that every role reads, and
//! the whole system in one process.
//!
//! # Layout
//! - [`config`]: [`ExperimentConfig`], one TOML file per experiment; each section is the
//!   settings struct of the crate that uses it.
//! - [`campaign`]: campaign files (`campaigns/*.toml`), run status with ETAs, committed results
//!   (`results/`) and the generated report (`docs/results.md`).
//! - [`cluster`]: the local cluster: its plan (the role specs `hwr cluster up` supervises), one
//!   run of it under the supervisor ([`cluster::up`]) and its accounts for `summary.json`.
//! - [`rundir`]: a run folder's checkpoints and what resuming a stopped run in it means.
//! - [`offline`]: one offline evaluation of a checkpoint or a shipped policy (`hwr evaluate
//!   --checkpoint|--policy`), on the test or the training workspaces, with or without noise.
//! - [`system`]: [`system::train`], replay-server, learner, actors and evaluator as tasks of one
//!   process, speaking gRPC over in-memory connections; the run folder and `summary.json`.
//! - [`summary`]: `summary.json`, one schema for `hwr train`, `hwr cluster up` and the
//!   evaluator.
//! - [`tuning`]: what each role uses (threads, OpenMP environment, precision), for the cluster,
//!   `hwr doctor` and the benches.
//! - [`bench_system`]: `hwr bench system`'s window after the warm-up and CPU shares from `/proc`.
//! - [`peer`]: the stable-baselines3 peer of the learner and system benches, run in a Python
//!   that has it.

pub mod bench_system;
pub mod campaign;
pub mod cluster;
pub mod config;
pub mod files;
pub mod offline;
pub mod peer;
pub mod rundir;
pub mod summary;
pub mod system;
pub mod tuning;

pub use config::ExperimentConfig;

/// The multi-threaded tokio runtime every `hwr` command and role runs on.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    use anyhow::Context;
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}
