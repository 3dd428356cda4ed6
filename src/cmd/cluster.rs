//! `hwr cluster up`: the local multi-process cluster. Replay-server, learner, N actors and the
//! evaluator run as separate OS processes (this same `hwr` binary) on free loopback ports, under
//! `deploy::Supervisor`.
//!
//! Layout: [`ClusterUpArgs`] → `hwr::cluster::up` (`system/src/cluster/up.rs`): prepare the run folder,
//! build the role specs with `hwr::cluster::Plan` (three stages: replay-server; learner;
//! evaluator + actors, each waited on through gRPC health), run the supervisor beside
//! `hwr::cluster::watch` (it polls the learner's `GetStatus` and the replay server's `Info`),
//! then write `summary.json` (`hwr::summary::RunSummary`, with the cluster section from
//! `hwr::cluster::accounts`); this file parses the flags and prints the table.
//!
//! How the run ends: the evaluator exits 0 after the final evaluation (it has written
//! `summary.json`); the supervisor then stops every role (SIGTERM, grace, SIGKILL; actors and
//! evaluator first, then the learner, which writes a final checkpoint, then the replay server).
//! A crashed role is restarted with capped backoff (1 s doubling to 30 s), up to
//! `--max-restarts` (per kind: `--role-restarts`) times, after which the run stops with a message
//! naming it and its log:
//! - the replay server on the same port, from its newest checkpoint and the write-ahead log after
//!   it (`<run>/replay/` unless `[replay] checkpoint_dir` says otherwise), so nothing it
//!   acknowledged is lost; actors resend what it had not acknowledged, the learner's sampler
//!   reconnects;
//! - the learner with `--resume`: its newest checkpoint, weights versions numbered above the last
//!   ones it published (`learner/weights_version`); actors and the evaluator reconnect. With
//!   `[learner] checkpoint_every = 0` a learner crash ends the run;
//! - the evaluator, which continues the curve after its last line;
//! - an actor, with a fresh writer id; each appends its acknowledged counts to
//!   `actors/actor-<i>.acks`.
//!
//! Ctrl-C/SIGTERM stops every child the same way. Exit status: 0 completed, 1 a role failed,
//! 130 stopped on request.
//!
//! ```text
//! runs/<name>/config.toml        the effective experiment (every role reads this file)
//! runs/<name>/logs/<role>.log    each role's stdout and stderr, with supervisor lines
//! runs/<name>/learner/           metrics.jsonl, checkpoints/step-…/, learner.json
//! runs/<name>/actors/actor-<i>.json   each actor's summary when it stopped
//! runs/<name>/actors/actor-<i>.acks   each actor process's acknowledged counts, one line per advance
//! runs/<name>/actors/actor-<i>.metrics.jsonl   each actor's env steps/s, training success, relabeling counts
//! runs/<name>/tb/<role>/         TensorBoard event files (learner, evaluator, actor-<i>): every number above
//! runs/<name>/replay/            the replay server's checkpoints and write-ahead log
//! runs/<name>/evaluations.jsonl  the learning curve (the evaluator)
//! runs/<name>/evaluation.txt     the final table (the evaluator)
//! runs/<name>/summary.json       hwr::summary::RunSummary (the evaluator's FinalEvaluation, completed here)
//! runs/<name>/cluster.json       hwr::summary::UnfinishedRun, when the run ended without a final evaluation
//! ```
//! A previous run folder of the same name is moved to `<name>.previous` first, unless `--resume`:
//! then the folder is kept, the learner continues from its newest complete checkpoint
//! (`hwr learner --resume`), the replay server restores its newest complete checkpoint and its
//! log, the learning curve is cut back to the learner's step and the
//! evaluator continues it, and the actors get fresh seeds derived from that step (see
//! [`hwr::rundir`]). With no learner checkpoint yet, `--resume` starts the run afresh.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Subcommand};
use hwr::cluster::{Ended, RoleKind, UpOptions};
use replay_server::config::parse_duration;

/// `hwr cluster …`
#[derive(Args, Debug)]
pub struct ClusterArgs {
    #[command(subcommand)]
    pub which: ClusterCommand,
}

#[derive(Subcommand, Debug)]
pub enum ClusterCommand {
    /// Run an experiment as a local multi-process cluster until its final evaluation.
    Up(ClusterUpArgs),
}

/// Flags of `hwr cluster up`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Starts replay-server, learner, N actors and the evaluator as separate processes on free loopback
ports, waits for each to report healthy, and supervises them: a crashed role is restarted with
backoff (1 s doubling to 30 s) up to --max-restarts times (--role-restarts per kind), then the
run stops, naming the role and its log. The replay server comes back on its port from its
checkpoint and write-ahead log (runs/<name>/replay/ unless [replay] checkpoint_dir is set; with
[replay] wal = false what it acknowledged after its newest checkpoint is lost), the learner with
--resume from its newest checkpoint (needs [learner] checkpoint_every > 0, otherwise a learner
crash ends the run), the evaluator continuing its curve, actors resending what was not
acknowledged.
The run ends when the evaluator has evaluated the learner's final weights; then every process is
stopped (SIGTERM, a grace period, SIGKILL), the table is printed and runs/<name>/summary.json is
written. Ctrl-C stops every process the same way. No process outlives the cluster: if it is
killed, the kernel kills its children (PR_SET_PDEATHSIG).

Every role's numbers are TensorBoard scalars in runs/<name>/tb/<role>/ as they are written (the
command to watch them is printed at start): `tensorboard --logdir runs/` shows runs side by side.

Exit status: 0 completed, 1 a role failed (or bad input), 130 stopped by Ctrl-C/SIGTERM.

Every role gets a fresh random token ($HWR_TOKEN); the ports are loopback only.

Example:
  hwr cluster up --config configs/empty-sl.toml --actors 2")]
pub struct ClusterUpArgs {
    /// The experiment's TOML file (see configs/).
    #[arg(long, short, value_name = "FILE.toml")]
    pub config: PathBuf,
    /// Actor processes [default: `actors` from the config].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub actors: Option<u16>,
    /// Folder holding run folders [default: `runs_dir` from the config].
    #[arg(long, value_name = "DIR")]
    pub runs_dir: Option<PathBuf>,
    /// Override the run's name (its folder is <runs-dir>/<name>).
    #[arg(long)]
    pub name: Option<String>,
    /// How long a role has after SIGTERM before SIGKILL.
    #[arg(long, value_name = "DURATION", default_value = "10s", value_parser = parse_duration)]
    pub grace: Duration,
    /// How long a role may take to report healthy at start-up.
    #[arg(long, value_name = "DURATION", default_value = "120s", value_parser = parse_duration)]
    pub health_timeout: Duration,
    /// Restarts each role gets over the run before its next crash fails the run (each actor
    /// counts on its own). `--role-restarts` overrides it for one kind of role.
    #[arg(long, value_name = "N", default_value_t = 5)]
    pub max_restarts: u32,
    /// Restarts for one kind of role: `replay-server=N`, `learner=N`, `evaluator=N` or
    /// `actor=N` (each actor). Repeatable. 0 makes a crash of that role end the run.
    #[arg(long, value_name = "ROLE=N", value_parser = parse_role_restarts)]
    pub role_restarts: Vec<(RoleKind, u32)>,
    /// Continue a stopped run in its folder: the learner's and the replay server's newest
    /// checkpoints (the replay server's are in <run>/replay/ unless `[replay] checkpoint_dir`
    /// says otherwise), the same config (refused if it differs). Without a learner checkpoint
    /// yet, the run starts afresh.
    #[arg(long)]
    pub resume: bool,
    /// Print the summary as one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

fn parse_role_restarts(s: &str) -> Result<(RoleKind, u32), String> {
    let (role, n) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected ROLE=N, e.g. learner=3"))?;
    let n = n
        .trim()
        .parse()
        .map_err(|e| format!("{s:?}: the restart count: {e}"))?;
    Ok((role.parse()?, n))
}

impl ClusterUpArgs {
    /// What `hwr::cluster::up` is given.
    fn options(self) -> UpOptions {
        UpOptions {
            config: self.config,
            actors: self.actors.map(usize::from),
            runs_dir: self.runs_dir,
            name: self.name,
            grace: self.grace,
            health_timeout: self.health_timeout,
            max_restarts: self.max_restarts,
            role_restarts: self.role_restarts,
            resume: self.resume,
            progress_bar: !self.json,
        }
    }
}

pub fn run(args: ClusterArgs) -> anyhow::Result<()> {
    let ClusterCommand::Up(up) = args.which;
    let json = up.json;
    match hwr::cluster::up(up.options(), None)? {
        Ended::Completed { summary, path } => {
            if json {
                return crate::cmd::print_json(&summary);
            }
            let (fe, t) = (&summary.final_evaluation, &summary.totals);
            println!(
                "final evaluation at learner step {} ({:.0} s, {} env steps, {:.0} env steps/s):",
                fe.learner_step, t.wall_s, t.env_steps, t.env_steps_per_s
            );
            print!("{}", fe.table);
            println!("summary: {}", path.display());
            Ok(())
        }
        Ended::Stopped { code } => std::process::exit(code),
    }
}
