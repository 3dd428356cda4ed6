//! The supervisor against real child processes (`hwr-test-child`) and, for the tests that signal
//! or SIGKILL the supervisor itself, a supervisor in its own process (`hwr-test-supervisor`).
//! Every test ends by checking that every pid it saw is gone.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use deploy::{
    BackoffConfig, CleanExit, Ending, FailureReason, ParentDeathSignal, RESTART_BACKOFF,
    RoleFailure, RoleSpec, RoleState, RunOutcome, StopKind, Supervisor, SupervisorConfig,
    SupervisorError, free_loopback_addr,
};
use std::os::unix::process::{CommandExt, ExitStatusExt};

const CHILD: &str = env!("CARGO_BIN_EXE_hwr-test-child");
const SUPERVISOR: &str = env!("CARGO_BIN_EXE_hwr-test-supervisor");

type TestResult = Result<(), Box<dyn std::error::Error>>;

fn config(dir: &Path) -> SupervisorConfig {
    SupervisorConfig {
        log_dir: dir.join("logs"),
        health_timeout: Duration::from_secs(5),
        health_poll: Duration::from_millis(25),
        grace: Duration::from_secs(2),
        poll_interval: Duration::from_millis(10),
        parent_death_signal: ParentDeathSignal::Kill,
    }
}

/// A test's scratch folder, and the file in it where the children record their pids.
fn scratch() -> std::io::Result<(tempfile::TempDir, PathBuf)> {
    let dir = tempfile::tempdir()?;
    let pids = dir.path().join("pids");
    Ok((dir, pids))
}

fn child(name: &str, pid_file: &Path) -> RoleSpec {
    RoleSpec::critical(name, CHILD).pid_file(pid_file)
}

/// What a role's spec tells the test child, beyond its program.
trait ChildSpec {
    /// The child records its pid in `file`.
    fn pid_file(self, file: &Path) -> Self;
    /// The child serves gRPC health on `addr`, and the supervisor waits there until the whole
    /// server is SERVING.
    fn health_on(self, addr: SocketAddr) -> Self;
}

impl ChildSpec for RoleSpec {
    fn pid_file(self, file: &Path) -> Self {
        self.args(["--pid-file".to_string(), path_arg(file)])
    }

    fn health_on(self, addr: SocketAddr) -> Self {
        self.args(["--health".to_string(), addr.to_string()])
            .health_grpc(addr, "")
    }
}

fn path_arg(path: &Path) -> String {
    path.to_string_lossy().into_owned()
}

/// Alive means: /proc has it and it is not a zombie (an orphaned zombie waits for init only).
fn is_alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return false;
    };
    let state = stat
        .rsplit_once(')')
        .and_then(|(_, rest)| rest.trim_start().chars().next());
    !matches!(state, Some('Z' | 'X') | None)
}

fn pids_in(file: &Path) -> Vec<u32> {
    std::fs::read_to_string(file)
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect()
}

/// Waits until `n` pids are recorded in `file` (a child writes its pid once it runs, which can be
/// after the supervisor counts a role without health check as started).
fn wait_pids(file: &Path, n: usize) -> Vec<u32> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let pids = pids_in(file);
        if pids.len() >= n || Instant::now() > deadline {
            assert_eq!(pids.len(), n, "children did not record their pids");
            return pids;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Every pid is gone right now (the in-process supervisor reaps before it returns).
fn assert_all_dead(pids: &[u32]) {
    assert!(
        !pids.is_empty(),
        "no pids recorded; the test checks nothing"
    );
    let alive: Vec<u32> = pids.iter().copied().filter(|&p| is_alive(p)).collect();
    assert!(alive.is_empty(), "orphans left running: {alive:?}");
}

/// Every pid is gone within `within` (for children whose parent died).
fn wait_all_dead(pids: &[u32], within: Duration) {
    let deadline = Instant::now() + within;
    while pids.iter().any(|&p| is_alive(p)) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_all_dead(pids);
}

/// The last pid of every role, as the supervisor reports it.
fn outcome_pids(outcome: &RunOutcome) -> Vec<u32> {
    outcome.roles.iter().filter_map(|r| r.last_pid).collect()
}

/// Every pid the children recorded in `pid_file`, and every one the outcome reports, is gone.
fn assert_all_dead_after(pid_file: &Path, outcome: &RunOutcome) {
    assert_all_dead(&[pids_in(pid_file), outcome_pids(outcome)].concat());
}

/// Exactly `n` processes recorded their pids in `pid_file` (`which`), and every one is gone.
fn assert_recorded_all_dead(pid_file: &Path, n: usize, which: &str) {
    let all = pids_in(pid_file);
    assert_eq!(all.len(), n, "{which}");
    assert_all_dead(&all);
}

/// Supervises until the run ends on its own, for at most 5 s.
async fn run_to_end(sup: Supervisor) -> Result<RunOutcome, tokio::time::error::Elapsed> {
    tokio::time::timeout(
        Duration::from_secs(5),
        sup.run(std::future::pending::<()>()),
    )
    .await
}

/// Why the run failed; an error if it ended some other way.
fn failure(outcome: &RunOutcome) -> Result<&RoleFailure, Box<dyn std::error::Error>> {
    match &outcome.ending {
        Ending::Failed(failure) => Ok(failure),
        other => Err(format!("expected a failure, got {other}").into()),
    }
}

/// How the role's last process was stopped.
fn stop_of(outcome: &RunOutcome, role: &str) -> Option<StopKind> {
    outcome.role(role).map(|r| r.stop)
}

/// Where the supervisor with `config(dir)` keeps `role`'s log.
fn log_file(dir: &Path, role: &str) -> PathBuf {
    dir.join("logs").join(format!("{role}.log"))
}

fn log_text(dir: &Path, role: &str) -> String {
    std::fs::read_to_string(log_file(dir, role)).unwrap_or_default()
}

#[tokio::test]
async fn health_wait_succeeds_and_output_goes_to_the_role_log() -> TestResult {
    let (dir, pids) = scratch()?;
    let addr = free_loopback_addr()?;
    let mut sup = Supervisor::new(config(dir.path()))?;
    let started = Instant::now();
    sup.start_role(
        child("replay-server", &pids)
            .args(["--health", &addr.to_string(), "--service", "hwr.Replay"])
            .args(["--serving-after-ms", "300"])
            .health_grpc(addr, "hwr.Replay"),
    )
    .await?;
    assert!(
        started.elapsed() >= Duration::from_millis(300),
        "returned before the role was SERVING: {:?}",
        started.elapsed()
    );
    let snapshot = sup.snapshot();
    let role = snapshot.role("replay-server").ok_or("role missing")?;
    assert_eq!(role.state, RoleState::Running);
    assert_eq!(role.pid, pids_in(&pids).first().copied());

    let outcome = sup.shutdown().await;
    assert!(matches!(outcome.ending, Ending::ShutdownRequested));
    assert_eq!(outcome.exit_code(), 130);
    let report = outcome.role("replay-server").ok_or("report missing")?;
    assert_eq!(report.stop, StopKind::Terminated);
    assert_eq!(report.exit.and_then(|s| s.code()), Some(0));
    assert_eq!(report.log, log_file(dir.path(), "replay-server"));

    let log = log_text(dir.path(), "replay-server");
    for expected in [
        "hwr supervisor: starting replay-server",
        "starting",     // child's stdout
        "stderr works", // child's stderr
        "SERVING",      // printed after the health status flipped
        "got SIGTERM",  // the shutdown asked first
        "hwr supervisor: stopped: status 0",
    ] {
        assert!(log.contains(expected), "log lacks {expected:?}:\n{log}");
    }
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn never_healthy_role_times_out_naming_the_role_and_its_log() -> TestResult {
    let (dir, pids) = scratch()?;
    let addr = free_loopback_addr()?;
    let mut sup = Supervisor::new(config(dir.path()).health_timeout(Duration::from_millis(1500)))?;
    let started = Instant::now();
    let err = sup
        .start_role(
            child("learner", &pids)
                .health_on(addr)
                .args(["--never-serving"]),
        )
        .await
        .err()
        .ok_or("a never-serving role counted as healthy")?;
    let waited = started.elapsed();
    assert!(
        waited >= Duration::from_millis(1500) && waited < Duration::from_secs(4),
        "{waited:?}"
    );
    assert!(matches!(err, SupervisorError::NeverHealthy(_)), "{err:?}");
    let message = err.to_string();
    let log = log_file(dir.path(), "learner");
    assert!(
        message.starts_with("learner did not report SERVING"),
        "{message}"
    );
    assert!(message.contains("NOT_SERVING"), "{message}");
    assert!(message.contains(&log.display().to_string()), "{message}");
    let outcome = sup.shutdown().await;
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn unreachable_health_port_reports_what_the_probe_saw() -> TestResult {
    let (dir, pids) = scratch()?;
    let addr = free_loopback_addr()?; // nobody listens here
    let mut sup = Supervisor::new(config(dir.path()).health_timeout(Duration::from_millis(400)))?;
    let err = sup
        .start_role(child("replay-server", &pids).health_grpc(addr, ""))
        .await
        .err()
        .ok_or("health passed with nothing listening")?;
    let message = err.to_string().to_lowercase();
    assert!(message.contains("refused"), "{message}");
    let outcome = sup.shutdown().await;
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn role_exiting_during_startup_is_reported_with_its_status() -> TestResult {
    let (dir, pids) = scratch()?;
    let addr = free_loopback_addr()?;
    let mut sup = Supervisor::new(config(dir.path()))?;
    let started = Instant::now();
    let err = sup
        .start_role(
            child("learner", &pids)
                .health_on(addr)
                .args(["--never-serving"])
                .args(["--exit-after-ms", "200", "--exit-code", "3"]),
        )
        .await
        .err()
        .ok_or("start succeeded")?;
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "waited for the timeout instead"
    );
    let log = log_file(dir.path(), "learner");
    assert_eq!(
        err.to_string(),
        format!(
            "learner exited with status 3 before it became healthy; see {}",
            log.display()
        )
    );
    let outcome = sup.run(std::future::pending::<()>()).await;
    assert_eq!(outcome.failed_role(), Some("learner"));
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn crashed_restartable_role_is_restarted_with_capped_backoff() -> TestResult {
    let (dir, pids) = scratch()?;
    let starts = dir.path().join("starts");
    let mut sup = Supervisor::new(config(dir.path()))?;
    let mut progress = sup.subscribe();
    sup.start_role(child("replay-server", &pids)).await?;
    sup.start_role(
        RoleSpec::restartable(
            "actor-0",
            CHILD,
            BackoffConfig::new(Duration::from_millis(100), Duration::from_millis(120)),
            10,
        )
        .pid_file(&pids)
        .args(["--count-file", &path_arg(&starts)])
        .args([
            "--fail-first",
            "4",
            "--exit-after-ms",
            "50",
            "--exit-code",
            "1",
        ])
        // Given on restarts only (as the cluster gives the learner `--resume`).
        .restart_args(["--term-delay-ms", "0"]),
    )
    .await?;

    // Supervise in the background, as a caller drawing a progress bar would.
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let run = tokio::spawn(sup.run(stopped));

    // Watch the published states until the fourth restart is running.
    let mut saw_backoff = false;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let done = {
            let snapshot = progress.borrow_and_update();
            let actor = snapshot.role("actor-0").ok_or("actor missing")?;
            saw_backoff |= matches!(actor.state, RoleState::BackingOff { .. });
            assert_eq!(
                snapshot.role("replay-server").map(|r| r.restarts),
                Some(0),
                "the crash of one role touched another"
            );
            actor.restarts == 4 && actor.state == RoleState::Running
        };
        if done {
            break;
        }
        assert!(Instant::now() < deadline, "actor was not restarted 4 times");
        tokio::time::timeout(Duration::from_secs(5), progress.changed()).await??;
    }
    assert!(saw_backoff, "never published a BackingOff state");

    // Give a wrongly scheduled fifth restart the chance to show up before counting.
    tokio::time::sleep(Duration::from_millis(300)).await;
    stop.send(()).map_err(|()| "run ended early")?;
    let outcome = tokio::time::timeout(Duration::from_secs(5), run).await??;
    assert!(
        matches!(outcome.ending, Ending::ShutdownRequested),
        "{outcome}"
    );
    let actor = outcome.role("actor-0").ok_or("report missing")?;
    assert_eq!(actor.restarts, 4);
    assert_eq!(actor.stop, StopKind::Terminated);

    let times: Vec<u64> = std::fs::read_to_string(&starts)?
        .lines()
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    assert_eq!(times.len(), 5, "one start plus four restarts");
    let gaps: Vec<u64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    // Each gap is 50 ms of running plus the backoff: 100 ms, then capped at 120 ms.
    assert!(gaps[0] >= 150, "first restart too early: {gaps:?}");
    for gap in &gaps[1..] {
        assert!(*gap >= 170, "restart before its backoff: {gaps:?}");
    }
    // Uncapped doubling would wait 400 ms before the fourth restart (450 ms gap).
    assert!(gaps[3] < 400, "backoff not capped: {gaps:?}");
    let log = log_text(dir.path(), "actor-0");
    assert!(log.contains("restarting (restart 4) actor-0"), "{log}");
    let starts: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("starting") && l.contains("actor-0:"))
        .collect();
    assert_eq!(starts.len(), 5, "{log}");
    assert!(
        !starts[0].contains("--term-delay-ms"),
        "restart arguments on the first start: {log}"
    );
    assert!(
        starts[1..].iter().all(|l| l.ends_with("--term-delay-ms 0")),
        "restart arguments missing on a restart: {log}"
    );
    assert!(log.contains("exited with status 1"), "{log}");
    assert_recorded_all_dead(&pids, 6, "replay-server + five actor processes");
    Ok(())
}

#[tokio::test]
async fn restartable_role_out_of_restarts_fails_the_run() -> TestResult {
    let (dir, pids) = scratch()?;
    let backoff = BackoffConfig::new(Duration::from_millis(20), Duration::from_millis(40));
    let mut sup = Supervisor::new(config(dir.path()))?;
    sup.start_stage(vec![
        RoleSpec::restartable("actor-0", CHILD, backoff, 2)
            .pid_file(&pids)
            .args(["--exit-after-ms", "30", "--exit-code", "2"]),
        RoleSpec::restartable("actor-1", CHILD, backoff, 2).pid_file(&pids),
    ])
    .await?;
    let outcome = run_to_end(sup).await?;
    let failure = failure(&outcome)?;
    assert!(matches!(
        failure.reason,
        FailureReason::GaveUp { restarts: 2, .. }
    ));
    assert_eq!(
        failure.to_string(),
        format!(
            "actor-0 exited with status 2 after 2 restarts, the most allowed; see {}",
            log_file(dir.path(), "actor-0").display()
        )
    );
    assert_eq!(outcome.exit_code(), 1);
    assert_eq!(outcome.role("actor-0").map(|r| r.restarts), Some(2));
    assert_eq!(stop_of(&outcome, "actor-1"), Some(StopKind::Terminated));
    assert_recorded_all_dead(&pids, 4, "three actor-0 processes and one actor-1");
    Ok(())
}

#[tokio::test]
async fn crashed_critical_role_stops_the_run_and_every_child() -> TestResult {
    let (dir, pids) = scratch()?;
    let addr = free_loopback_addr()?;
    let mut sup = Supervisor::new(config(dir.path()).grace(Duration::from_millis(300)))?;
    let replay = child("replay-server", &pids)
        .args(["--exit-after-ms", "700", "--exit-code", "1"])
        .health_on(addr);
    sup.start_role(replay).await?;
    sup.start_role(child("learner", &pids)).await?;
    let actor = |i: usize| {
        RoleSpec::restartable(format!("actor-{i}"), CHILD, RESTART_BACKOFF, 5).pid_file(&pids)
    };
    sup.start_stage(vec![actor(0), actor(1).args(["--ignore-sigterm"])])
        .await?;
    wait_pids(&pids, 4);

    let outcome = run_to_end(sup).await?;
    let failure = failure(&outcome)?;
    assert_eq!(
        failure.to_string(),
        format!(
            "replay-server exited with status 1; see {}",
            log_file(dir.path(), "replay-server").display()
        )
    );
    assert_eq!(outcome.failed_role(), Some("replay-server"));
    assert_eq!(outcome.exit_code(), 1);
    let stop = |name| stop_of(&outcome, name);
    assert_eq!(stop("replay-server"), Some(StopKind::ExitedOnItsOwn));
    assert_eq!(stop("learner"), Some(StopKind::Terminated));
    assert_eq!(stop("actor-0"), Some(StopKind::Terminated));
    assert_eq!(stop("actor-1"), Some(StopKind::Killed));
    assert!(
        outcome
            .to_string()
            .contains("replay-server exited with status 1")
    );
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn unexpected_clean_exit_of_a_critical_role_fails_the_run() -> TestResult {
    let (dir, pids) = scratch()?;
    let mut sup = Supervisor::new(config(dir.path()))?;
    sup.start_role(child("replay-server", &pids).args(["--exit-after-ms", "100"]))
        .await?;
    let outcome = run_to_end(sup).await?;
    assert!(!outcome.success());
    assert_eq!(outcome.failed_role(), Some("replay-server"));
    let failure = failure(&outcome)?;
    assert!(
        failure
            .to_string()
            .starts_with("replay-server exited unexpectedly with status 0; see "),
        "{failure}"
    );
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn sigterm_ignoring_child_is_killed_after_the_grace_period() -> TestResult {
    let (dir, pids) = scratch()?;
    let grace = Duration::from_millis(400);
    let mut sup = Supervisor::new(config(dir.path()).grace(grace))?;
    sup.start_stage(vec![
        child("stubborn", &pids).args(["--ignore-sigterm"]),
        child("polite", &pids).args(["--term-delay-ms", "100"]),
    ])
    .await?;
    // Let the children install their signal handlers before they are signalled.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let started = Instant::now();
    let outcome = sup.shutdown().await;
    let took = started.elapsed();
    assert!(
        took >= grace,
        "SIGKILL before the grace period ended: {took:?}"
    );
    assert!(took < Duration::from_secs(2), "shutdown too slow: {took:?}");

    let stubborn = outcome.role("stubborn").ok_or("report missing")?;
    assert_eq!(stubborn.stop, StopKind::Killed);
    assert_eq!(stubborn.exit.and_then(|s| s.signal()), Some(libc::SIGKILL));
    let polite = outcome.role("polite").ok_or("report missing")?;
    assert_eq!(polite.stop, StopKind::Terminated);
    assert_eq!(polite.exit.and_then(|s| s.code()), Some(0));
    let log = log_text(dir.path(), "stubborn");
    assert!(
        log.contains("ignoring SIGTERM"),
        "SIGTERM was not sent first:\n{log}"
    );
    assert!(
        log.contains("killed with SIGKILL after the grace period"),
        "{log}"
    );
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn clean_exit_of_the_completing_role_ends_the_run() -> TestResult {
    let (dir, pids) = scratch()?;
    let mut sup = Supervisor::new(config(dir.path()))?;
    let started = Instant::now();
    sup.start_stage(vec![
        // The learner finishing its steps is not the end: the evaluator's final pass is.
        child("learner", &pids)
            .args(["--exit-after-ms", "100"])
            .on_clean_exit(CleanExit::Finished),
        child("evaluator", &pids)
            .args(["--exit-after-ms", "500"])
            .completes_run(),
        RoleSpec::restartable("actor-0", CHILD, RESTART_BACKOFF, 3).pid_file(&pids),
    ])
    .await?;
    let outcome = run_to_end(sup).await?;
    assert!(
        matches!(&outcome.ending, Ending::Completed { role } if role == "evaluator"),
        "{}",
        outcome.ending
    );
    assert!(
        started.elapsed() >= Duration::from_millis(500),
        "ended at the learner's exit"
    );
    assert!(outcome.success());
    assert_eq!(outcome.exit_code(), 0);
    assert_eq!(outcome.failed_role(), None);
    let learner = outcome.role("learner").ok_or("report missing")?;
    assert_eq!(learner.exit.and_then(|s| s.code()), Some(0));
    assert_eq!(learner.stop, StopKind::ExitedOnItsOwn);
    assert_eq!(stop_of(&outcome, "actor-0"), Some(StopKind::Terminated));
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn launch_starts_stages_in_order() -> TestResult {
    let (dir, pids) = scratch()?;
    let (replay_starts, learner_starts) = (dir.path().join("r"), dir.path().join("l"));
    let (replay, learner) = (free_loopback_addr()?, free_loopback_addr()?);
    let stages = vec![
        vec![
            child("replay-server", &pids)
                .args(["--count-file", &path_arg(&replay_starts)])
                .health_on(replay)
                .args(["--serving-after-ms", "300"]),
        ],
        vec![
            child("learner", &pids)
                .args(["--count-file", &path_arg(&learner_starts)])
                .health_on(learner)
                .args(["--exit-after-ms", "300"])
                .completes_run(),
        ],
        vec![RoleSpec::restartable("actor-0", CHILD, RESTART_BACKOFF, 3).pid_file(&pids)],
    ];
    let sup = Supervisor::new(config(dir.path()))?;
    let outcome = tokio::time::timeout(
        Duration::from_secs(10),
        sup.launch(stages, std::future::pending::<()>()),
    )
    .await?;
    assert!(outcome.success(), "{outcome}");
    let first = |p: &Path| -> Result<u64, Box<dyn std::error::Error>> {
        Ok(std::fs::read_to_string(p)?
            .lines()
            .next()
            .ok_or("no start recorded")?
            .parse()?)
    };
    let waited = first(&learner_starts)? - first(&replay_starts)?;
    assert!(
        waited >= 300,
        "learner started {waited} ms after replay-server, before it was healthy"
    );
    assert_eq!(
        outcome
            .roles
            .iter()
            .map(|r| r.name.as_str())
            .collect::<Vec<_>>(),
        ["replay-server", "learner", "actor-0"]
    );
    assert_eq!(outcome_pids(&outcome).len(), 3);
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn launch_reports_a_start_failure_and_stops_what_started() -> TestResult {
    let (dir, pids) = scratch()?;
    let missing = dir.path().join("no-such-program");
    let replay = free_loopback_addr()?;
    let stages = vec![
        vec![child("replay-server", &pids).health_on(replay)],
        vec![RoleSpec::critical("learner", &missing)],
    ];
    let sup = Supervisor::new(config(dir.path()))?;
    let outcome = sup.launch(stages, std::future::pending::<()>()).await;
    assert_eq!(
        pids_in(&pids).len(),
        1,
        "replay-server was up before the learner"
    );
    let Ending::StartupFailed(err) = &outcome.ending else {
        return Err(format!("expected a start failure, got {}", outcome.ending).into());
    };
    assert!(matches!(err, SupervisorError::Spawn { .. }), "{err:?}");
    let message = err.to_string();
    assert!(message.starts_with("cannot start learner ("), "{message}");
    assert!(message.contains("no-such-program"), "{message}");
    assert_eq!(outcome.failed_role(), Some("learner"));
    assert_eq!(outcome.exit_code(), 1);
    assert_eq!(
        stop_of(&outcome, "replay-server"),
        Some(StopKind::Terminated)
    );
    assert_all_dead_after(&pids, &outcome);
    Ok(())
}

#[tokio::test]
async fn bad_role_names_are_rejected_before_anything_starts() -> TestResult {
    let (dir, pids) = scratch()?;
    let mut sup = Supervisor::new(config(dir.path()))?;
    for bad in ["../escape", "", "a b"] {
        let err = sup.start_role(child(bad, &pids)).await.err();
        assert!(
            matches!(err, Some(SupervisorError::InvalidRoleName { .. })),
            "{bad:?}: {err:?}"
        );
    }
    let err = sup
        .start_stage(vec![child("actor-0", &pids), child("actor-0", &pids)])
        .await
        .err();
    assert!(
        matches!(err, Some(SupervisorError::InvalidRoleName { .. })),
        "{err:?}"
    );
    assert!(sup.snapshot().roles.is_empty());
    assert!(pids_in(&pids).is_empty(), "something was spawned");
    Ok(())
}

#[tokio::test]
async fn dropping_the_supervisor_kills_and_reaps_its_children() -> TestResult {
    let (dir, pids) = scratch()?;
    let mut sup = Supervisor::new(config(dir.path()))?;
    sup.start_stage(vec![
        child("a", &pids),
        child("b", &pids).args(["--ignore-sigterm"]),
    ])
    .await?;
    let all = wait_pids(&pids, 2);
    assert!(all.iter().all(|&p| is_alive(p)));
    drop(sup);
    assert_all_dead(&all);
    Ok(())
}

/// Starts `hwr-test-supervisor` (replay-server + 2 actors) and waits until its roles are up.
fn start_supervisor_process(
    dir: &Path,
    own_group: bool,
) -> Result<(std::process::Child, Vec<u32>), Box<dyn std::error::Error>> {
    let ready = dir.join("ready");
    let mut command = Command::new(SUPERVISOR);
    command
        .args(["--child", CHILD, "--grace-ms", "1000", "--actors", "2"])
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .arg("--ready-file")
        .arg(&ready)
        .stdin(Stdio::null())
        .stdout(Stdio::null());
    if own_group {
        command.process_group(0);
    }
    let mut supervisor = command.spawn()?;
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ready.exists() {
        if let Some(status) = supervisor.try_wait()? {
            return Err(format!("test supervisor exited early: {status}").into());
        }
        if Instant::now() > deadline {
            let _ = supervisor.kill();
            return Err("test supervisor never got ready".into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let pids = pids_in_ready(&ready)?;
    assert_eq!(pids.len(), 3, "replay-server and two actors");
    assert!(pids.iter().all(|&p| is_alive(p)));
    // Let the children install their signal handlers.
    std::thread::sleep(Duration::from_millis(200));
    Ok((supervisor, pids))
}

fn pids_in_ready(ready: &Path) -> Result<Vec<u32>, Box<dyn std::error::Error>> {
    let mut pids = Vec::new();
    for line in std::fs::read_to_string(ready)?.lines() {
        let (_, pid) = line.split_once(' ').ok_or("bad ready line")?;
        pids.push(pid.parse()?);
    }
    Ok(pids)
}

fn wait_exit(
    child: &mut std::process::Child,
    within: Duration,
) -> Result<std::process::ExitStatus, Box<dyn std::error::Error>> {
    let deadline = Instant::now() + within;
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(status);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return Err("process did not exit in time".into());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn signal(pid: i32, signal: libc::c_int) -> std::io::Result<()> {
    // SAFETY: kill(2) has no memory-safety preconditions.
    if unsafe { libc::kill(pid, signal) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[test]
fn sigkilled_supervisor_takes_its_children_along() -> TestResult {
    let dir = tempfile::tempdir()?;
    let (mut supervisor, pids) = start_supervisor_process(dir.path(), false)?;
    supervisor.kill()?; // SIGKILL: no chance to clean up
    let status = supervisor.wait()?;
    assert_eq!(status.signal(), Some(libc::SIGKILL));
    wait_all_dead(&pids, Duration::from_secs(3));
    Ok(())
}

/// Starts `hwr-test-supervisor`, sends it `signal_number` (with `to_group`, to the process group
/// it leads, as a terminal does), and checks that it exits with 130 having reaped its children.
/// Returns each role's log.
fn signal_the_supervisor_process(
    signal_number: libc::c_int,
    to_group: bool,
) -> Result<Vec<(&'static str, String)>, Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let (mut supervisor, pids) = start_supervisor_process(dir.path(), to_group)?;
    let pid = i32::try_from(supervisor.id())?;
    signal(if to_group { -pid } else { pid }, signal_number)?;
    let status = wait_exit(&mut supervisor, Duration::from_secs(5))?;
    assert_eq!(status.code(), Some(130), "{status}");
    // Reaped by the supervisor before it exited: dead at once, no waiting.
    assert_all_dead(&pids);
    let roles = ["replay-server", "actor-0", "actor-1"];
    Ok(roles.map(|role| (role, log_text(dir.path(), role))).into())
}

#[test]
fn sigterm_to_the_supervisor_stops_children_gracefully() -> TestResult {
    for (role, log) in signal_the_supervisor_process(libc::SIGTERM, false)? {
        assert!(log.contains("got SIGTERM"), "{role}:\n{log}");
    }
    Ok(())
}

#[test]
fn terminal_ctrl_c_reaches_only_the_supervisor() -> TestResult {
    // Like a shell job: the supervisor leads a process group, and Ctrl-C signals that group.
    for (role, log) in signal_the_supervisor_process(libc::SIGINT, true)? {
        assert!(
            log.contains("got SIGTERM"),
            "{role} was not stopped in order:\n{log}"
        );
        assert!(
            !log.contains("got SIGINT"),
            "{role} got the terminal's SIGINT:\n{log}"
        );
    }
    Ok(())
}
