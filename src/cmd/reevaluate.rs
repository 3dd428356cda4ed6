//! `hwr campaign reevaluate`: committed runs evaluated again after the world changed.

use clap::Args;

/// Flags of `hwr campaign reevaluate`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Evaluates every run of results/<campaign>/ that ships a policy (summary.json, config.toml,
policy.safetensors) again, on the levels, episode counts and test loop of its committed final
evaluation, with its own config.toml (so the same test seed), and rewrites its summary.json:
the new rows replace the old, which are kept under `reevaluated.previous` with --note.
`hwr campaign report` then says which rows were re-evaluated, and why. The learning curves
(evaluations.jsonl) are left as measured. Nothing is written for a run whose evaluation fails.
A run already re-evaluated with the same --note is left as it is, so the command can be run
again as a campaign's runs finish one by one.

Run it from the checkout's root (the configs' paths are relative to it). Example:
  hwr campaign reevaluate results/report --note \"the world became the authors' (issue 30), commit $(git rev-parse --short HEAD)\"")]
pub struct ReevaluateArgs {
    /// The campaign's results folder, e.g. results/report.
    #[arg(value_name = "DIR")]
    pub dir: std::path::PathBuf,
    /// Why the runs are re-evaluated (the commit that changed the world), kept in each summary.
    #[arg(long)]
    pub note: String,
}

pub fn run(args: ReevaluateArgs) -> anyhow::Result<()> {
    if args.note.trim().is_empty() {
        anyhow::bail!("--note must say why the runs are re-evaluated");
    }
    let runs = lab::campaign::reevaluate::shipped_runs(&args.dir)?;
    if runs.is_empty() {
        anyhow::bail!(
            "{} holds no run that ships a policy (<run>/summary.json, config.toml and policy.safetensors)",
            args.dir.display()
        );
    }
    for dir in runs {
        let Some(changes) = lab::campaign::reevaluate::reevaluate_run(&dir, &args.note)? else {
            println!(
                "{:<32} already re-evaluated with this note; left as it is",
                dir.display()
            );
            continue;
        };
        for c in changes {
            println!(
                "{:<32} {:<7} {:5.1} -> {:5.1}  ({:+.1})",
                c.run,
                c.level.name(),
                100.0 * c.before,
                100.0 * c.after,
                100.0 * (c.after - c.before)
            );
        }
    }
    Ok(())
}
