//! The laboratory beside the system: the experiments we run on it and what we make of them.
//! Nothing here is needed to deploy or run the system (`system`, the services' crates), and no
//! crate of the system depends on this one (`tests/invariants.rs`); the `hwr` CLI calls into
//! both.
//!
//! # Layout
//! - [`campaign`]: campaign files (`campaigns/*.toml`), their runner (one local cluster per run,
//!   resumed where it stopped), run status with ETAs, the export of finished runs to `results/`,
//!   the generated report (`docs/results.md`), and `hwr campaign reevaluate`.
//! - [`bench_system`]: `hwr bench system`: the system started, measured over a window after the
//!   warm-up, with CPU shares from `/proc`, and its report.
//! - [`peer`]: the stable-baselines3 peer of the learner and system benches, run in a Python that
//!   has it.
//! - [`plot`]: learning curves (`hwr plot`, the report's figures).
//! - [`render`]: pictures with plotters: workspaces and episodes (PNG panels), `hwr movie`'s GIFs,
//!   CAE reconstructions, and the fonts and canvas every plot uses.

pub mod bench_system;
pub mod campaign;
pub mod peer;
pub mod plot;
pub mod render;

/// The checkout's root, made the working directory (once) for the tests that read the checkout's
/// own files (`campaigns/`, `configs/`, `results/`, `docs/`): campaign files name their configs
/// relative to the working directory, as `hwr` runs from the checkout's root, while cargo runs
/// this crate's tests in `lab/`. (Every other test uses absolute paths, so where it runs does not
/// matter.)
#[cfg(test)]
pub(crate) fn in_checkout() -> &'static std::path::Path {
    static ROOT: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    ROOT.get_or_init(|| {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("lab/ is inside the checkout")
            .to_path_buf();
        std::env::set_current_dir(&root).expect("entering the checkout's root");
        root
    })
}
