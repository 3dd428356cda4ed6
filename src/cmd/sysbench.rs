//! `hwr bench system`: the whole system as a user runs it — the local cluster's processes, or
//! `hwr train`'s in-process system — for a fixed window after the warm-up. In the same run: the
//! learner bench with the learner's own settings (as a separate process with the learner role's
//! environment), and the stable-baselines3 peer where a Python has it. Starting, watching and
//! stopping the system and the window's arithmetic live in `lab::bench_system`; this file parses
//! the flags, runs the learner bench and the peer, and prints.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use hwr::ExperimentConfig;
use hwr::tuning::RolePlan;
use lab::bench_system::{
    LearnerBenchFigure, SystemReport, WindowSpec, cluster_window, in_process_window, load_average,
};
use lab::peer::{PeerMode, PeerSpec};
use replay_server::config::parse_duration;

/// Flags of `hwr bench system`.
#[derive(Args, Debug)]
#[command(after_long_help = "\
Runs the experiment as `hwr cluster up` does (separate processes, the default) or as `hwr train`
does (--in-process), waits for the warm-up to end (the replay table holds min_size_to_sample
transitions and the learner is updating, so the rate limiter is in force), lets it settle, then
counts learner updates and real env steps over --duration. The rate limiter, batch and networks
are the config's: nothing is changed to look faster. Then, in the same run and one after the
other (never beside the system):
  - `hwr bench learner` with the learner's precision, threads and environment, on the config's
    networks and batch, as its own process; the ratio system / learner bench;
  - the stable-baselines3 peer end to end (DDPG.learn with the same networks, batch and torch
    threads as our learner, one update per env step, on a cheap 20-dimensional environment), if
    the Python named by --peer-python, $HWR_SB3_PYTHON or python3 has stable-baselines3;
    otherwise it says so.
CPU shares are in cores (1.0 = one CPU all the time), from /proc: per process in the cluster, per
thread group in process (hwr-learner, hwr-actor, tokio workers, the rest). The run folder goes to
a temporary folder that is removed afterwards, unless --runs-dir is given.

Example:
  hwr bench system --config configs/paper/medium-rp.toml --duration 120s --json")]
pub struct BenchSystemArgs {
    /// The experiment's TOML file.
    #[arg(
        long,
        short,
        value_name = "FILE.toml",
        default_value = "configs/paper/medium-rp.toml"
    )]
    pub config: PathBuf,
    /// Measure `hwr train`'s in-process system instead of the local cluster.
    #[arg(long)]
    pub in_process: bool,
    /// Length of the measured window.
    #[arg(long, value_name = "DURATION", default_value = "120s", value_parser = parse_duration)]
    pub duration: Duration,
    /// Time between the end of the warm-up and the window.
    #[arg(long, value_name = "DURATION", default_value = "10s", value_parser = parse_duration)]
    pub settle: Duration,
    /// Give up if the warm-up has not ended after this long.
    #[arg(long, value_name = "DURATION", default_value = "900s", value_parser = parse_duration)]
    pub max_warmup: Duration,
    /// Actors [default: the config's].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=256))]
    pub actors: Option<u16>,
    /// Keep the run folder under this folder [default: a temporary folder, removed afterwards].
    #[arg(long, value_name = "DIR")]
    pub runs_dir: Option<PathBuf>,
    /// Rounds of 200 updates of the learner bench (its figure is their median).
    #[arg(long, default_value_t = 7)]
    pub learner_rounds: usize,
    /// Skip the learner bench.
    #[arg(long)]
    pub no_learner_bench: bool,
    /// Skip the stable-baselines3 peer.
    #[arg(long)]
    pub no_peer: bool,
    /// The Python to run the peer with [default: $HWR_SB3_PYTHON, else python3].
    #[arg(long, value_name = "PATH")]
    pub peer_python: Option<PathBuf>,
    /// How long the peer measures after its warm-up.
    #[arg(long, value_name = "DURATION", default_value = "60s", value_parser = parse_duration)]
    pub peer_duration: Duration,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The learner's target in the bench's run: out of reach of any window.
const BENCH_TOTAL_UPDATES: u64 = 1_000_000_000;

pub fn run(args: BenchSystemArgs) -> anyhow::Result<()> {
    let mut cfg = ExperimentConfig::from_file(&args.config)?;
    if let Some(n) = args.actors {
        cfg.actors = n as usize;
    }
    let temp_runs = args.runs_dir.is_none();
    cfg.runs_dir = args.runs_dir.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("hwr-bench-system-{}", std::process::id()))
    });
    cfg.name = format!("{}-bench-system", cfg.name);
    // A quick config (e.g. 30k updates) could finish inside the window: the bench's run goes on
    // until the bench stops it. Nothing that sets the speed (ratio, batch, networks) changes.
    let config_updates = cfg.learner.total_updates;
    cfg.learner.total_updates = config_updates.max(BENCH_TOTAL_UPDATES);
    cfg.validate()
        .map_err(|m| anyhow::anyhow!("{}: {m}", args.config.display()))?;
    if args.duration.is_zero() {
        bail!("--duration must be positive");
    }
    let table = cfg
        .replay
        .tables
        .iter()
        .find(|t| t.name == cfg.learner.table)
        .context("the learner's table")?
        .clone();
    let spec = WindowSpec {
        min_size_to_sample: table.rate_limiter.min_size_to_sample,
        settle: args.settle,
        duration: args.duration,
        poll: Duration::from_millis(500),
        max_wait: args.max_warmup,
    };
    let plan = hwr::tuning::learner(&cfg);
    let out_plan = plan.clone();
    let load_before = load_average();
    eprintln!(
        "bench system: {} ({}), {} actors, learner {} threads {}; warm-up to {} transitions, then {:.0} s",
        args.config.display(),
        if args.in_process {
            "in process"
        } else {
            "cluster"
        },
        cfg.actors,
        plan.precision.unwrap_or("?"),
        plan.threads
            .map_or("default".to_string(), |t| t.to_string()),
        spec.min_size_to_sample,
        spec.duration.as_secs_f64()
    );
    let measured = if args.in_process {
        in_process_window(&cfg, &spec)
    } else {
        cluster_window(&cfg, &spec)
    };
    let load_after = load_average();
    if temp_runs {
        let _ = std::fs::remove_dir_all(&cfg.runs_dir);
    }
    let window = measured?;
    eprintln!(
        "system: {:.1} updates/s, {:.1} env steps/s over {:.0} s; now the learner bench and the peer",
        window.updates_per_s, window.env_steps_per_s, window.seconds
    );

    // A failed learner bench does not discard the system's window: it is reported instead.
    let (learner_bench, learner_bench_error) = if args.no_learner_bench {
        (None, None)
    } else {
        match learner_bench(&args, &plan) {
            Ok(l) => (Some(l), None),
            Err(e) => {
                tracing::warn!(error = %hwr::error_chain(&e), "the learner bench failed");
                (None, Some(hwr::error_chain(&e)))
            }
        }
    };
    let peer = (!args.no_peer).then(|| {
        let plan = &out_plan;
        lab::peer::run(
            &lab::peer::python(args.peer_python.as_deref()),
            &PeerSpec {
                mode: PeerMode::System,
                seconds: args.peer_duration.as_secs_f64(),
                // The same threads as our learner: side by side, not each at its own best guess
                // (torch's default of one per CPU collapses under load: 1.5 updates/s at load 10).
                threads: plan.threads,
                batch: cfg.learner.batch_size,
                hidden: cfg.ddpg.hidden.clone(),
                obs_dim: cfg.ddpg.obs_dim,
                act_dim: cfg.ddpg.act_dim,
                learning_starts: spec.min_size_to_sample,
            },
        )
    });
    let ups = window.updates_per_s.max(1e-9);
    let out = SystemReport {
        mode: if args.in_process {
            "in-process"
        } else {
            "cluster"
        },
        config: args.config.clone(),
        name: cfg.name.clone(),
        actors: cfg.actors,
        hidden: cfg.ddpg.hidden.clone(),
        batch: cfg.learner.batch_size,
        samples_per_insert: table.rate_limiter.samples_per_insert,
        min_size_to_sample: spec.min_size_to_sample,
        learner: plan,
        minutes_for_800k_updates: 800_000.0 / ups / 60.0,
        minutes_for_config_updates: config_updates as f64 / ups / 60.0,
        system_vs_learner_bench: learner_bench
            .as_ref()
            .map(|l| window.updates_per_s / l.updates_per_s.max(1e-9)),
        learner_bench,
        learner_bench_error,
        speedup_vs_peer: peer
            .as_ref()
            .and_then(|p| p.updates_per_s)
            .map(|p| window.updates_per_s / p.max(1e-9)),
        peer,
        window,
        load_average_before: load_before,
        load_average_after_window: load_after,
        cores: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0),
    };
    if args.json {
        return crate::cmd::print_json(&out);
    }
    print!("{out}");
    Ok(())
}

/// `hwr bench learner` as a child process with the learner role's environment, on the config's
/// networks, batch, precision and threads.
fn learner_bench(args: &BenchSystemArgs, plan: &RolePlan) -> anyhow::Result<LearnerBenchFigure> {
    let hwr = std::env::current_exe().context("finding the hwr executable")?;
    let mut cmd = std::process::Command::new(hwr);
    cmd.args(["bench", "learner", "--json", "--no-baseline", "--no-peer"])
        .arg("--config")
        .arg(&args.config)
        .args(["--rounds", &args.learner_rounds.max(1).to_string()])
        .envs(plan.env.iter().map(|(k, v)| (k.as_str(), v.as_str())));
    if let Some(t) = plan.threads {
        cmd.args(["--threads", &t.to_string()]);
    }
    let out = cmd.output().context("running hwr bench learner")?;
    if !out.status.success() {
        bail!(
            "hwr bench learner failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    LearnerBenchFigure::from_json(&out.stdout, plan.env.clone()).map_err(anyhow::Error::msg)
}
