//! A supervisor in its own process, for the tests that signal or SIGKILL the supervisor itself.
//! Not part of the cluster.
//!
//! `hwr-test-supervisor --child PATH --log-dir DIR --ready-file PATH [--actors N] [--grace-ms MS]`
//! starts a critical `replay-server` (`PATH --health <free port>`) and then N restartable actors
//! (`PATH`), all as `hwr-test-child` processes; writes `<role> <pid>` lines to the ready file
//! (atomically) once all are up; supervises until SIGINT/SIGTERM; and exits with the outcome's
//! exit code.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use deploy::{BackoffConfig, RoleSpec, Supervisor, SupervisorConfig};

struct Opts {
    child: PathBuf,
    log_dir: PathBuf,
    ready_file: PathBuf,
    actors: usize,
    grace: Duration,
}

fn parse() -> Result<Opts, String> {
    let (mut child, mut log_dir, mut ready_file) = (None, None, None);
    let (mut actors, mut grace) = (2, Duration::from_secs(2));
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--child" => child = Some(PathBuf::from(value)),
            "--log-dir" => log_dir = Some(PathBuf::from(value)),
            "--ready-file" => ready_file = Some(PathBuf::from(value)),
            "--actors" => actors = value.parse().map_err(|e| format!("--actors: {e}"))?,
            "--grace-ms" => {
                grace =
                    Duration::from_millis(value.parse().map_err(|e| format!("--grace-ms: {e}"))?)
            }
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(Opts {
        child: child.ok_or("--child is required")?,
        log_dir: log_dir.ok_or("--log-dir is required")?,
        ready_file: ready_file.ok_or("--ready-file is required")?,
        actors,
        grace,
    })
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> ExitCode {
    match run().await {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("hwr-test-supervisor: {e}");
            ExitCode::from(70)
        }
    }
}

async fn run() -> Result<u8, Box<dyn std::error::Error>> {
    let opts = parse()?;
    let shutdown = deploy::termination_signal()?;
    let replay = deploy::free_loopback_addr()?;
    let mut supervisor = Supervisor::new(SupervisorConfig::new(&opts.log_dir).grace(opts.grace))?;
    supervisor
        .start_role(
            RoleSpec::critical("replay-server", &opts.child)
                .args(["--health".to_string(), replay.to_string()])
                .health_grpc(replay, ""),
        )
        .await?;
    let actors = (0..opts.actors)
        .map(|i| {
            RoleSpec::restartable(
                format!("actor-{i}"),
                &opts.child,
                BackoffConfig::new(Duration::from_millis(50), Duration::from_millis(200)),
                3,
            )
        })
        .collect();
    supervisor.start_stage(actors).await?;

    let ready: String = supervisor
        .snapshot()
        .roles
        .iter()
        .filter_map(|r| r.pid.map(|pid| format!("{} {pid}\n", r.name)))
        .collect();
    durable::write_atomic(&opts.ready_file, ready.as_bytes())?;

    let outcome = supervisor.run(shutdown).await;
    print!("{outcome}");
    Ok(u8::try_from(outcome.exit_code()).unwrap_or(1))
}
