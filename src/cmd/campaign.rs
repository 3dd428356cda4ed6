//! `hwr campaign run|status|report FILE…`: the runs of campaign files, one after another as
//! local clusters (the same code path as `hwr cluster up`), resumed where they stopped; their
//! status with ETAs; and `docs/results.md` from the committed results. The logic lives in
//! [`lab::campaign`]; this module parses flags, prints and draws the figures.
//!
//! Layout: [`CampaignArgs`] → [`run`] (`lab::campaign::runner`: each run skipped if done,
//! resumed if stopped, else started; attempts and wall time kept with a heartbeat; exported to
//! `results/` when done), [`status`], [`report`] (markdown from `lab::campaign::report`,
//! figures drawn by `lab::plot`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Subcommand};
use lab::campaign::runner::{Ended, RunOptions};
use lab::campaign::{self, Campaign, status::RunState};
use replay_server::config::parse_duration;

/// `hwr campaign …`
#[derive(Args, Debug)]
pub struct CampaignArgs {
    #[command(subcommand)]
    pub which: CampaignCommand,
}

#[derive(Subcommand, Debug)]
pub enum CampaignCommand {
    /// Run every run of one or more campaign files one after another; skip finished runs, resume
    /// stopped ones (start it once per core: the processes share out the runs).
    Run(RunArgs),
    /// Which runs are done, running, stopped or not started, with ETAs.
    Status(StatusArgs),
    /// Generate docs/results.md (tables and figures) from the campaigns' committed results.
    Report(ReportArgs),
    /// Evaluate a campaign's committed policies again after the world changed, and update
    /// their summaries' rows (the old ones kept).
    Reevaluate(crate::cmd::reevaluate::ReevaluateArgs),
}

/// Flags of `hwr campaign run`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Runs the campaign's runs one after another, each as a local cluster (`hwr cluster up`): a run
that is done (summary.json with its final evaluation, or its results already committed in
results/<campaign>/<run>/ with the same config) is skipped; a stopped one is resumed from
its newest learner checkpoint and the replay server's newest checkpoint (`hwr cluster up
--resume`); others start fresh. Each finished run is exported to results/<campaign>/<run>/.

Run folders live in $HWR_RUNS/<campaign>/<run> (default ~/.cache/hwr/runs), outside the
checkout. Run it from the checkout's root (config paths are relative to it).

Several campaign files are a queue: all are read and checked first (a bad one stops the command
before anything starts), then run in the order given, each as if run alone. A stop ends the
queue; the same command continues it, skipping what is done.

Several processes may run one campaign at once (one per core: a run's learner uses one): each
run is locked by the process running it (<campaign folder>/.locks/<run>.lock), and the others
skip it and take the next. A lock whose process died is taken over.

Ctrl-C/SIGTERM stops the current run's cluster gracefully (final checkpoints) and the campaign;
run the same command again to continue. Exit status: 0 every run done, 1 a run failed (or bad
input), 130 stopped on request.

Example:
  hwr campaign run campaigns/report.toml
  hwr campaign run campaigns/report.toml   # a second one, on the second core
  hwr campaign status campaigns/report.toml
  hwr campaign run campaigns/fidelity.toml campaigns/fidelity-ct.toml   # one after the other")]
pub struct RunArgs {
    /// The campaign files (campaigns/*.toml), run in this order.
    #[arg(required = true, value_name = "FILE")]
    pub files: Vec<PathBuf>,
    /// Where results/<campaign>/<run>/ is written.
    #[arg(long, value_name = "DIR", default_value = "results")]
    pub results: PathBuf,
    /// Only these runs (repeat), in the order given [default: every run, in the file's order];
    /// with one campaign file only.
    #[arg(long = "only", value_name = "RUN")]
    pub only: Vec<String>,
    /// Actor processes per run [default: each config's `actors`].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub actors: Option<u16>,
    /// How long a role has after SIGTERM before SIGKILL.
    #[arg(long, value_name = "DURATION", default_value = "30s", value_parser = parse_duration)]
    pub grace: Duration,
    /// How long a role may take to report healthy at start-up (a replay restore takes a while).
    #[arg(long, value_name = "DURATION", default_value = "300s", value_parser = parse_duration)]
    pub health_timeout: Duration,
}

/// Flags of `hwr campaign status`.
#[derive(Args, Debug)]
pub struct StatusArgs {
    /// The campaign file (campaigns/*.toml).
    pub file: PathBuf,
    /// Where finished runs are committed: a run whose results are there, with the config the
    /// campaign gives it, is done even without its run folder.
    #[arg(long, value_name = "DIR", default_value = "results")]
    pub results: PathBuf,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Flags of `hwr campaign report`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Reads results/<campaign>/<run>/ of every campaign file given (with none given: every *.toml in
--campaigns, report.toml first, then by name) and writes the report: the runs and their wall
times, Fig. 6 and Fig. 7 as PNGs (in <folder of --out>/figures/), Tables I-III with our figures
beside the report's, the table over seeds (mean and 95% t-interval) for campaigns with several
seeds per strategy (a row a run where one strategy's runs differ in settings), and a discussion
computed from the data. Runs without results are listed as missing. The file is generated:
never edit it by hand.

Example:
  hwr campaign report                      # every campaign, into docs/results.md
  hwr campaign report campaigns/quick.toml --out /tmp/quick.md")]
pub struct ReportArgs {
    /// The campaign files, in the order of their sections [default: every *.toml in
    /// --campaigns, report.toml first, then by name].
    pub files: Vec<PathBuf>,
    /// Where the campaign files are, when none is named.
    #[arg(
        long,
        value_name = "DIR",
        default_value = "campaigns",
        conflicts_with = "files"
    )]
    pub campaigns: PathBuf,
    /// Where the results are.
    #[arg(long, value_name = "DIR", default_value = "results")]
    pub results: PathBuf,
    /// The markdown file to write; the figures go into <its folder>/figures/.
    #[arg(long, value_name = "FILE.md", default_value = "docs/results.md")]
    pub out: PathBuf,
}

pub fn run(args: CampaignArgs) -> anyhow::Result<()> {
    match args.which {
        CampaignCommand::Reevaluate(a) => crate::cmd::reevaluate::run(a),
        CampaignCommand::Run(a) => run_campaign(a),
        CampaignCommand::Status(a) => status(a),
        CampaignCommand::Report(a) => report(a),
    }
}

fn load(file: &Path) -> anyhow::Result<Campaign> {
    let root = campaign::runs_root()?;
    Ok(Campaign::load(file, &root)?)
}

fn run_campaign(args: RunArgs) -> anyhow::Result<()> {
    if !args.only.is_empty() && args.files.len() > 1 {
        anyhow::bail!("--only names runs of one campaign: give one campaign file with it");
    }
    let queue = args
        .files
        .iter()
        .map(|f| load(f))
        .collect::<anyhow::Result<Vec<Campaign>>>()?;
    let opts = RunOptions {
        results: args.results.clone(),
        only: args.only.clone(),
        actors: args.actors.map(usize::from),
        grace: args.grace,
        health_timeout: args.health_timeout,
    };
    for c in &queue {
        match campaign::runner::run(c, &opts)? {
            Ended::Completed => {
                let elsewhere = campaign::runner::running_elsewhere(c, &args.only);
                if elsewhere.is_empty() {
                    let which = if args.only.is_empty() {
                        "every run"
                    } else {
                        "every run asked for with --only"
                    };
                    eprintln!("campaign {}: {which} is done", c.name);
                } else {
                    eprintln!(
                        "campaign {}: nothing left for this process; still running elsewhere: {}",
                        c.name,
                        elsewhere.join(", ")
                    );
                }
            }
            Ended::Stopped { code } => {
                let files: Vec<String> =
                    args.files.iter().map(|f| f.display().to_string()).collect();
                eprintln!(
                    "campaign {} stopped; run `hwr campaign run {}` again to continue",
                    c.name,
                    files.join(" ")
                );
                std::process::exit(code)
            }
        }
    }
    Ok(())
}

fn status(args: StatusArgs) -> anyhow::Result<()> {
    let c = load(&args.file)?;
    let s = campaign::status::status(&c, &args.results);
    if args.json {
        return crate::cmd::print_json(&s);
    }
    print!("{}", s.table());
    if s.runs.iter().any(|r| r.state == RunState::Stopped) && s.runner_pids.is_empty() {
        println!("continue with: hwr campaign run {}", args.file.display());
    }
    Ok(())
}

fn report(args: ReportArgs) -> anyhow::Result<()> {
    let campaigns = if args.files.is_empty() {
        Campaign::discover(&args.campaigns, &campaign::runs_root()?)?
    } else {
        args.files
            .iter()
            .map(|f| load(f))
            .collect::<anyhow::Result<Vec<_>>>()?
    };
    let mut command = String::from("hwr campaign report");
    for f in &args.files {
        command += &format!(" {}", f.display());
    }
    if args.campaigns != Path::new("campaigns") {
        command += &format!(" --campaigns {}", args.campaigns.display());
    }
    if args.results != Path::new("results") {
        command += &format!(" --results {}", args.results.display());
    }
    if args.out != Path::new("docs/results.md") {
        command += &format!(" --out {}", args.out.display());
    }
    let report = campaign::report::generate(&campaigns, &args.results, &command)?;
    let out_dir = args
        .out
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    for fig in &report.figures {
        let path = out_dir.join(&fig.file);
        lab::plot::draw_figure(&path, fig)?;
        eprintln!("wrote {}", path.display());
    }
    durable::write_atomic(&args.out, report.markdown.as_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
