//! The system a user deploys, as a library: the experiment configuration that every role reads,
//! the whole system in one process, the local cluster, offline evaluation, run folders and
//! summaries. The `hwr` CLI (the root crate) runs it, and re-exports it as `hwr::…`; the lab
//! (`lab`: campaigns, the report, the benches) drives it. It depends on no lab code.
//!
//! # Layout
//! - [`config`]: [`ExperimentConfig`], one TOML file per experiment; each section is the
//!   settings struct of the crate that uses it.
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
//! - [`files`]: the one JSON / whole-file writer, over `durable::write_atomic`.

pub mod cluster;
pub mod config;
pub mod files;
pub mod offline;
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

/// An error and its causes on one line, `outer: cause: …`, as `{:#}` prints an `anyhow::Error`,
/// but a cause is left out where the message before it already ends with it (an error type
/// whose message quotes its own source would otherwise print it twice).
pub fn error_chain(err: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in err.chain() {
        let message = cause.to_string();
        if out.ends_with(&message) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&message);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn an_error_chain_names_each_cause_once() {
        #[derive(Debug, thiserror::Error)]
        #[error("reading x.toml: {source}")]
        struct Quotes {
            source: std::io::Error,
        }
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let quoted = anyhow::Error::new(Quotes { source: io() }).context("loading the campaign");
        assert_eq!(
            error_chain(&quoted),
            "loading the campaign: reading x.toml: no such file"
        );
        // Causes that are not quoted are all kept, in order, as `{:#}` keeps them.
        let plain = anyhow::Error::new(io())
            .context("reading y")
            .context("starting");
        assert_eq!(error_chain(&plain), format!("{plain:#}"));
        assert_eq!(error_chain(&plain), "starting: reading y: no such file");
    }
}
