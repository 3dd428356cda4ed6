//! The local multi-process cluster's supervisor: runs each role (replay-server, learner, actors,
//! evaluator) as its own OS process, waits for gRPC health, restarts crashed actors with capped
//! exponential backoff, stops the run when a critical role dies, and never leaves a process behind.
//!
//! # Layout
//! - [`spec`]: what to run — [`RoleSpec`], [`RoleKind`], [`CleanExit`], [`BackoffConfig`],
//!   [`HealthCheck`], and [`free_loopback_port`].
//! - [`supervisor`]: the [`Supervisor`] — start in stages, supervise, stop (SIGTERM, grace,
//!   SIGKILL, last stage first) — and what it reports: [`Snapshot`] (live, via a `watch`) and
//!   [`RunOutcome`].
//! - `process`: spawning through one dedicated thread so `PR_SET_PDEATHSIG` holds for the
//!   supervisor's whole life; each child in its own process group; exit-status wording.
//! - `health`: `grpc.health.v1.Health/Check` probes until `SERVING` or a deadline.
//! - [`error`]: [`SupervisorError`] (start-up) and [`RoleFailure`] (a role that ended the run).
//! - `src/bin/hwr-test-child.rs`, `src/bin/hwr-test-supervisor.rs`: small programs the tests run
//!   as real children (health server, crash on cue, ignore SIGTERM, write pids).
//!
//! **Architecture Invariant: no orphans.** Children are stopped on every ending (completion,
//! failure, Ctrl-C/SIGTERM through [`termination_signal`], drop), and if the supervisor itself is
//! SIGKILLed the kernel kills them (`PR_SET_PDEATHSIG`, SIGKILL by default).
//!
//! # Example
//! ```no_run
//! # async fn cluster(hwr: std::path::PathBuf, n: usize) -> Result<i32, Box<dyn std::error::Error>> {
//! use deploy::{RESTART_BACKOFF, RoleSpec, Supervisor, SupervisorConfig, free_loopback_addr};
//! let (replay, learner) = (free_loopback_addr()?, free_loopback_addr()?);
//! let replay_role = RoleSpec::critical("replay-server", &hwr)
//!     .args(["replay-server", "--listen", &replay.to_string()])
//!     .health_grpc(replay, "");
//! let learner_role = RoleSpec::critical("learner", &hwr)
//!     .args(["learner", "--listen", &learner.to_string(), "--replay", &replay.to_string()])
//!     .health_grpc(learner, "")
//!     .on_clean_exit(deploy::CleanExit::Finished);
//! let mut last = vec![RoleSpec::critical("evaluator", &hwr)
//!     .args(["evaluate", "--learner", &learner.to_string()])
//!     .completes_run()];
//! last.extend((0..n).map(|i| {
//!     RoleSpec::restartable(format!("actor-{i}"), &hwr, RESTART_BACKOFF, 5)
//!         .args(["actor", "--replay", &replay.to_string(), "--learner", &learner.to_string()])
//! }));
//! let supervisor = Supervisor::new(SupervisorConfig::new("runs/x/logs"))?;
//! let progress = supervisor.subscribe(); // watch::Receiver<Snapshot> for a progress bar
//! let stages = vec![vec![replay_role], vec![learner_role], last];
//! let outcome = supervisor.launch(stages, deploy::termination_signal()?).await;
//! eprint!("{outcome}"); // names the failed role and its log, if any
//! # drop(progress);
//! Ok(outcome.exit_code())
//! # }
//! ```

pub mod error;
mod health;
mod process;
pub mod spec;
pub mod supervisor;

pub use error::{FailureReason, HealthTimeout, RoleFailure, SupervisorError};
pub use process::{ParentDeathSignal, describe_exit, status_text};
pub use spec::{
    BackoffConfig, CleanExit, HealthCheck, RESTART_BACKOFF, RoleKind, RoleSpec, free_loopback_addr,
    free_loopback_port,
};
pub use supervisor::{
    Ending, RoleProgress, RoleReport, RoleState, RunOutcome, Snapshot, StopKind, Supervisor,
    SupervisorConfig,
};

/// SIGINT / SIGTERM for [`Supervisor::run`] / [`Supervisor::launch`]: `transport`'s, the one
/// place a process hears them. Children run in their own process groups, so a terminal's Ctrl-C
/// reaches only the supervisor, which then stops them in order.
pub use transport::shutdown::{TerminationSignal, termination_signal};
