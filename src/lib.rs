//! The `hwr` library is the system's (`system`: config, the in-process system, the local
//! cluster, offline evaluation, run folders, summaries), re-exported under the paths the CLI and
//! the whole-system tests use (`hwr::cluster::up`, `hwr::system::train`, …). The CLI
//! (`src/main.rs`, `src/cmd/`) also calls into the lab (`lab`: campaigns, the report, the
//! benches, plotting) directly.

pub use ::system::{
    ExperimentConfig, cluster, config, error_chain, files, offline, rundir, runtime, summary,
    system, tuning,
};
