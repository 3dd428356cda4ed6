//! Subcommand implementations, one module per area. Each is thin: parse, call a library, print.

pub mod actor;
pub mod bench;
pub mod cae;
pub mod campaign;
pub mod cluster;
pub mod doctor;
pub mod evaluate;
pub mod imitate;
pub mod import;
pub mod learner;
pub mod learner_bench;
pub mod movie;
pub mod plot;
pub mod reevaluate;
pub mod replay;
pub mod replay_bench;
pub mod roles;
pub mod status;
pub mod sysbench;
pub mod train;
pub mod world;

/// Logs go to stderr, filtered by `RUST_LOG` (default `info`), so that `--json` output on stdout
/// stays machine-readable. Colours only on a terminal: a cluster role's stderr is its log file.
pub fn init_tracing() {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .init();
}

/// Prints `value` as one JSON object on stdout.
pub fn print_json<T: serde::Serialize>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(value)?);
    Ok(())
}
