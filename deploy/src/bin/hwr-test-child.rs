//! A small program for the supervisor's tests to run as a real child process. Not part of the
//! cluster. Flags (all optional):
//!
//! - `--health ADDR`: serve the gRPC health service on ADDR; `--service NAME` (default `""`)
//!   turns `SERVING` after `--serving-after-ms MS` (default 0), or never with `--never-serving`.
//! - `--exit-after-ms MS --exit-code C`: exit with C (default 0) after MS.
//! - `--count-file PATH --fail-first K`: append one line per start to PATH; exit as above only
//!   on the first K starts, run on otherwise.
//! - `--ignore-sigterm`: survive SIGTERM (only SIGKILL ends it).
//! - `--term-delay-ms MS`: on SIGTERM, wait MS before exiting 0.
//! - `--pid-file PATH`: append this process's pid to PATH.
//!
//! Prints what it does to stdout and stderr, and "got SIGTERM" / "got SIGINT" when signalled.

use std::io::Write;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::signal::unix::{SignalKind, signal};
use tonic_health::ServingStatus;

#[derive(Debug, Default)]
struct Opts {
    health: Option<SocketAddr>,
    service: String,
    serving_after_ms: u64,
    never_serving: bool,
    exit_after_ms: Option<u64>,
    exit_code: u8,
    count_file: Option<String>,
    fail_first: Option<u64>,
    ignore_sigterm: bool,
    term_delay_ms: u64,
    pid_file: Option<String>,
}

fn parse() -> Result<Opts, String> {
    let mut opts = Opts::default();
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |v: String| v.parse::<u64>().map_err(|e| format!("{v}: {e}"));
        match flag.as_str() {
            "--health" => {
                let v = value()?;
                opts.health = Some(v.parse().map_err(|e| format!("{v}: {e}"))?);
            }
            "--service" => opts.service = value()?,
            "--serving-after-ms" => opts.serving_after_ms = num(value()?)?,
            "--never-serving" => opts.never_serving = true,
            "--exit-after-ms" => opts.exit_after_ms = Some(num(value()?)?),
            "--exit-code" => {
                let v = value()?;
                opts.exit_code = v.parse().map_err(|e| format!("{v}: {e}"))?;
            }
            "--count-file" => opts.count_file = Some(value()?),
            "--fail-first" => opts.fail_first = Some(num(value()?)?),
            "--ignore-sigterm" => opts.ignore_sigterm = true,
            "--term-delay-ms" => opts.term_delay_ms = num(value()?)?,
            "--pid-file" => opts.pid_file = Some(value()?),
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(opts)
}

/// Appends `line` and a newline in one `write` call: with O_APPEND a single write is atomic, while
/// `writeln!` may split into several, letting two children interleave ("123456\n\n").
fn append(path: &str, line: &str) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)?;
    f.write_all(format!("{line}\n").as_bytes())
}

fn main() -> ExitCode {
    let opts = match parse() {
        Ok(opts) => opts,
        Err(e) => {
            eprintln!("hwr-test-child: {e}");
            return ExitCode::from(64);
        }
    };
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("hwr-test-child: runtime: {e}");
            return ExitCode::from(70);
        }
    };
    match runtime.block_on(run(opts)) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("hwr-test-child: {e}");
            ExitCode::from(70)
        }
    }
}

async fn run(opts: Opts) -> Result<u8, Box<dyn std::error::Error>> {
    let pid = std::process::id();
    println!("hwr-test-child pid={pid} starting");
    eprintln!("hwr-test-child pid={pid} stderr works");
    if let Some(path) = &opts.pid_file {
        append(path, &pid.to_string())?;
    }
    let mut attempt = 0;
    if let Some(path) = &opts.count_file {
        attempt = std::fs::read_to_string(path)
            .map(|s| s.lines().count() as u64)
            .unwrap_or(0);
        let now_ms = SystemTime::now().duration_since(UNIX_EPOCH)?.as_millis();
        append(path, &format!("{now_ms}"))?;
    }
    let will_exit = match opts.fail_first {
        Some(k) => attempt < k,
        None => true,
    };
    let exit_after = opts
        .exit_after_ms
        .filter(|_| will_exit)
        .map(Duration::from_millis);

    // Its own handlers, not transport's: the supervisor's tests need a child that can ignore
    // SIGTERM or take its time over it.
    #[allow(clippy::disallowed_methods)]
    let (mut terminate, mut interrupt) = (
        signal(SignalKind::terminate())?,
        signal(SignalKind::interrupt())?,
    );

    if let Some(addr) = opts.health {
        let (reporter, service) = tonic_health::server::health_reporter();
        reporter
            .set_service_status(&opts.service, ServingStatus::NotServing)
            .await;
        let listener = transport::Listen::bind(addr).await?;
        tokio::spawn(async move {
            if let Err(e) = transport::serve_health(service, listener, std::future::pending()).await
            {
                eprintln!("hwr-test-child: health server: {e}");
                std::process::exit(71);
            }
        });
        if !opts.never_serving {
            let name = opts.service.clone();
            let delay = Duration::from_millis(opts.serving_after_ms);
            tokio::spawn(async move {
                tokio::time::sleep(delay).await;
                reporter
                    .set_service_status(&name, ServingStatus::Serving)
                    .await;
                println!("hwr-test-child: SERVING");
            });
        }
    }

    let exit_timer = async {
        match exit_after {
            Some(after) => tokio::time::sleep(after).await,
            None => std::future::pending().await,
        }
    };
    tokio::pin!(exit_timer);
    loop {
        tokio::select! {
            _ = &mut exit_timer => {
                println!("hwr-test-child: exiting with {}", opts.exit_code);
                return Ok(opts.exit_code);
            }
            _ = terminate.recv() => {
                println!("hwr-test-child: got SIGTERM");
                if opts.ignore_sigterm {
                    println!("hwr-test-child: ignoring SIGTERM");
                    continue;
                }
                tokio::time::sleep(Duration::from_millis(opts.term_delay_ms)).await;
                return Ok(0);
            }
            _ = interrupt.recv() => {
                println!("hwr-test-child: got SIGINT");
                return Ok(130);
            }
        }
    }
}
