//! `hwr train`: the whole system in one process (see `hwr::system`).

use std::path::PathBuf;

use clap::Args;
use hwr::ExperimentConfig;
use hwr::system::{TrainOptions, train};

#[derive(Args)]
#[command(
    long_about = "Runs replay-server, learner, actors and evaluator as tasks of one process. \
They speak gRPC over in-memory connections. The run ends when the evaluator has evaluated the \
learner's final weights on the test buffers; then the evaluation table is printed and \
runs/<name>/summary.json is written (with config.toml, learner/metrics.jsonl, \
learner/checkpoints/, actors/actor-<i>.metrics.jsonl and evaluations.jsonl beside it). Every \
number of those files is also a TensorBoard scalar under runs/<name>/tb/ (one folder per role: \
learner, evaluator, actor-<i>); the command to watch them is printed at start."
)]
pub struct TrainArgs {
    /// The experiment's TOML file (see configs/).
    #[arg(long, short)]
    pub config: PathBuf,
    /// Override the run's name (its folder is <runs-dir>/<name>).
    #[arg(long)]
    pub name: Option<String>,
    /// Override the folder holding run folders.
    #[arg(long)]
    pub runs_dir: Option<PathBuf>,
    /// Continue the learner from the newest complete checkpoint in the run folder.
    #[arg(long)]
    pub resume: bool,
    /// Print the summary as one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let mut cfg = ExperimentConfig::from_file(&args.config)?;
    if let Some(name) = args.name {
        cfg.name = name;
    }
    if let Some(dir) = args.runs_dir {
        cfg.runs_dir = dir;
    }
    cfg.validate()
        .map_err(|m| anyhow::anyhow!("{}: {m}", args.config.display()))?;
    let encoder = cfg.load_encoder()?;
    let rt = hwr::runtime()?;
    let summary = rt.block_on(train(
        &cfg,
        encoder,
        TrainOptions {
            resume: args.resume,
            progress: !args.json,
            ..Default::default()
        },
    ))?;
    if args.json {
        crate::cmd::print_json(&summary)
    } else {
        let (fe, t) = (&summary.final_evaluation, &summary.totals);
        println!(
            "{} finished: {} updates, {} env steps in {:.0} s ({:.0} updates/s, {:.0} env steps/s)",
            fe.name,
            fe.learner_step,
            t.env_steps,
            t.wall_s,
            t.updates_per_s.unwrap_or(f64::NAN),
            t.env_steps_per_s
        );
        print!("{}", fe.table);
        println!(
            "summary: {}",
            t.run_dir.join(hwr::summary::SUMMARY_FILE).display()
        );
        Ok(())
    }
}
