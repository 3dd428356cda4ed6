//! The [`Supervisor`]: starts roles in stages, waits for their health, restarts or fails on
//! crashes, and stops every child (SIGTERM, grace, SIGKILL) in reverse stage order.
//!
//! **Invariant: a child is signalled only while it is unreaped.** The supervisor is the only one
//! that waits on its children, and it checks `try_wait` right before each signal under `&mut self`,
//! so a pid it signals can never have been reused by an unrelated process.

use std::collections::HashMap;
use std::fmt;
use std::fs::{File, OpenOptions};
use std::future::Future;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::time::Duration;

use tokio::sync::watch;
use tokio::task::JoinSet;
use tokio::time::{Instant, MissedTickBehavior, interval, sleep};
use tracing::{error, info, warn};

use crate::error::{FailureReason, HealthTimeout, RoleFailure, SupervisorError};
use crate::health::wait_serving;
use crate::process::{ParentDeathSignal, SpawnRequest, Spawner, signal_group, status_text};
use crate::spec::{CleanExit, HealthCheck, RoleKind, RoleSpec};

/// How the supervisor behaves; [`SupervisorConfig::new`] gives the defaults.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SupervisorConfig {
    /// Each role's output goes to `<log_dir>/<role>.log` (created if missing).
    pub log_dir: PathBuf,
    /// How long a role with a [`HealthCheck`] may take to report `SERVING`. Default 30 s.
    pub health_timeout: Duration,
    /// Pause between health probes. Default 100 ms.
    pub health_poll: Duration,
    /// How long a role has to exit after SIGTERM before it gets SIGKILL. Default 5 s.
    pub grace: Duration,
    /// How often children are checked for exits. Default 20 ms.
    pub poll_interval: Duration,
    /// What children get if the supervisor dies without stopping them. Default SIGKILL.
    pub parent_death_signal: ParentDeathSignal,
}

impl SupervisorConfig {
    /// The defaults, logging to `log_dir`.
    pub fn new(log_dir: impl Into<PathBuf>) -> Self {
        Self {
            log_dir: log_dir.into(),
            health_timeout: Duration::from_secs(30),
            health_poll: Duration::from_millis(100),
            grace: Duration::from_secs(5),
            poll_interval: Duration::from_millis(20),
            parent_death_signal: ParentDeathSignal::Kill,
        }
    }

    /// Sets [`SupervisorConfig::grace`].
    pub fn grace(mut self, grace: Duration) -> Self {
        self.grace = grace;
        self
    }

    /// Sets [`SupervisorConfig::health_timeout`].
    pub fn health_timeout(mut self, timeout: Duration) -> Self {
        self.health_timeout = timeout;
        self
    }
}

/// Where a role is, as published through [`Supervisor::subscribe`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoleState {
    /// Spawned; waiting for its health check.
    Starting,
    /// Running (and healthy, if it has a health check).
    Running,
    /// Crashed; will be restarted at `restart_at`.
    BackingOff {
        /// When the restart is due.
        restart_at: std::time::Instant,
    },
    /// Exited cleanly and is done ([`CleanExit::Finished`] or [`CleanExit::EndsRun`]).
    Finished,
    /// Failed; this ended the run.
    Failed,
    /// Asked to stop (SIGTERM sent).
    Stopping,
    /// Not running any more after the run ended.
    Stopped,
}

/// One role in a [`Snapshot`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RoleProgress {
    /// The role's name.
    pub name: String,
    /// Its state.
    pub state: RoleState,
    /// Its current process, if one is running.
    pub pid: Option<u32>,
    /// How often it has been restarted.
    pub restarts: u32,
}

/// Every role's state, in start order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Snapshot {
    /// The roles, in start order.
    pub roles: Vec<RoleProgress>,
}

impl Snapshot {
    /// The role called `name`.
    pub fn role(&self, name: &str) -> Option<&RoleProgress> {
        self.roles.iter().find(|r| r.name == name)
    }
}

/// How a role's last process ended when the run was wound up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopKind {
    /// It had exited by itself before the shutdown reached it.
    ExitedOnItsOwn,
    /// It exited within the grace period after SIGTERM.
    Terminated,
    /// It was still running after the grace period and got SIGKILL.
    Killed,
    /// No process was running (it was waiting to be restarted).
    NotRunning,
}

/// One role in a [`RunOutcome`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RoleReport {
    /// The role's name.
    pub name: String,
    /// Its log file.
    pub log: PathBuf,
    /// How often it was restarted.
    pub restarts: u32,
    /// How its last process exited (`None` if it never ran).
    pub exit: Option<ExitStatus>,
    /// How it stopped.
    pub stop: StopKind,
    /// The pid of its last process.
    pub last_pid: Option<u32>,
}

/// Why the run ended.
#[derive(Debug)]
pub enum Ending {
    /// A role with [`CleanExit::EndsRun`] exited cleanly.
    Completed {
        /// That role.
        role: String,
    },
    /// Every role exited cleanly and none ends the run (or there were none).
    AllFinished,
    /// A role failed (a critical crash, or a restartable role out of restarts).
    Failed(RoleFailure),
    /// Starting a role failed.
    StartupFailed(SupervisorError),
    /// The caller's shutdown future resolved (e.g. Ctrl-C) or it called [`Supervisor::shutdown`].
    ShutdownRequested,
}

impl fmt::Display for Ending {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Completed { role } => write!(f, "completed: {role} finished"),
            Self::AllFinished => write!(f, "completed: every role finished"),
            Self::Failed(failure) => write!(f, "failed: {failure}"),
            Self::StartupFailed(error) => write!(f, "failed to start: {error}"),
            Self::ShutdownRequested => write!(f, "stopped on request"),
        }
    }
}

/// The result of a run: why it ended and what became of each role.
#[derive(Debug)]
pub struct RunOutcome {
    /// Why the run ended.
    pub ending: Ending,
    /// Every role, in start order.
    pub roles: Vec<RoleReport>,
}

impl RunOutcome {
    /// Whether the run completed (as opposed to failing or being stopped).
    pub fn success(&self) -> bool {
        matches!(self.ending, Ending::Completed { .. } | Ending::AllFinished)
    }

    /// The role that failed the run, if one did.
    pub fn failed_role(&self) -> Option<&str> {
        match &self.ending {
            Ending::Failed(failure) => Some(&failure.role),
            Ending::StartupFailed(error) => match error {
                SupervisorError::LogFile { role, .. }
                | SupervisorError::Spawn { role, .. }
                | SupervisorError::InvalidRoleName { role, .. } => Some(role),
                SupervisorError::NeverHealthy(timeout) => Some(&timeout.role),
                SupervisorError::RoleFailed(failure) => Some(&failure.role),
                _ => None,
            },
            _ => None,
        }
    }

    /// A process exit code: 0 on success, 1 on failure, 130 when stopped on request (as a shell
    /// reports Ctrl-C).
    pub fn exit_code(&self) -> i32 {
        match self.ending {
            Ending::Completed { .. } | Ending::AllFinished => 0,
            Ending::Failed(_) | Ending::StartupFailed(_) => 1,
            Ending::ShutdownRequested => 130,
        }
    }

    /// The report of role `name`.
    pub fn role(&self, name: &str) -> Option<&RoleReport> {
        self.roles.iter().find(|r| r.name == name)
    }
}

impl fmt::Display for RunOutcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "run {}", self.ending)?;
        for role in &self.roles {
            let exit = role
                .exit
                .map_or_else(|| "never ran".to_string(), status_text);
            let stop = match role.stop {
                StopKind::ExitedOnItsOwn => "exited on its own",
                StopKind::Terminated => "stopped by SIGTERM",
                StopKind::Killed => "killed after the grace period",
                StopKind::NotRunning => "was not running",
            };
            writeln!(
                f,
                "  {}: {exit}, {stop}, {} restarts, log {}",
                role.name,
                role.restarts,
                role.log.display()
            )?;
        }
        Ok(())
    }
}

/// What a role's process is doing, as the supervisor tracks it.
#[derive(Debug)]
enum Proc {
    Running {
        child: Child,
        pid: u32,
        /// False while its health check is pending.
        healthy: bool,
        /// SIGTERM sent.
        stopping: bool,
    },
    BackingOff {
        until: Instant,
    },
    Finished,
    Failed,
    Stopped,
}

#[derive(Debug)]
struct Role {
    spec: RoleSpec,
    log: PathBuf,
    stage: usize,
    restarts: u32,
    proc: Proc,
    last_exit: Option<ExitStatus>,
    last_pid: Option<u32>,
    stop: Option<StopKind>,
}

impl Role {
    fn failure(&self, reason: FailureReason) -> RoleFailure {
        RoleFailure {
            role: self.spec.name.clone(),
            reason,
            log: self.log.clone(),
        }
    }

    fn progress(&self) -> RoleProgress {
        let (state, pid) = match &self.proc {
            Proc::Running {
                pid,
                healthy,
                stopping,
                ..
            } => {
                let state = if *stopping {
                    RoleState::Stopping
                } else if *healthy {
                    RoleState::Running
                } else {
                    RoleState::Starting
                };
                (state, Some(*pid))
            }
            Proc::BackingOff { until } => (
                RoleState::BackingOff {
                    restart_at: until.into_std(),
                },
                None,
            ),
            Proc::Finished => (RoleState::Finished, None),
            Proc::Failed => (RoleState::Failed, None),
            Proc::Stopped => (RoleState::Stopped, None),
        };
        RoleProgress {
            name: self.spec.name.clone(),
            state,
            pid,
            restarts: self.restarts,
        }
    }
}

/// Something in the supervision loop that ends the run.
enum Event {
    Completed(String),
    Failed(RoleFailure),
}

/// Runs the roles of a cluster as child processes; see the crate docs for an example.
///
/// Dropping a `Supervisor` without [`Supervisor::run`] or [`Supervisor::shutdown`] SIGKILLs every
/// child (no grace period) and reaps it.
#[derive(Debug)]
pub struct Supervisor {
    config: SupervisorConfig,
    roles: Vec<Role>,
    stages: usize,
    /// Set when the run ended while roles were still being started.
    ended: Option<Event>,
    progress: watch::Sender<Snapshot>,
    // Declared last: dropped after the children are killed in `Drop`.
    spawner: Spawner,
}

impl fmt::Debug for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Completed(role) => write!(f, "Completed({role})"),
            Self::Failed(failure) => write!(f, "Failed({failure})"),
        }
    }
}

impl Supervisor {
    /// Creates the log directory and the spawner thread. Starts no role yet.
    pub fn new(config: SupervisorConfig) -> Result<Self, SupervisorError> {
        std::fs::create_dir_all(&config.log_dir).map_err(|source| SupervisorError::LogDir {
            path: config.log_dir.clone(),
            source,
        })?;
        let spawner = Spawner::new().map_err(SupervisorError::SpawnerThread)?;
        Ok(Self {
            config,
            roles: Vec::new(),
            stages: 0,
            ended: None,
            progress: watch::Sender::new(Snapshot::default()),
            spawner,
        })
    }

    /// Every role's state, updated on each change (for a progress bar).
    pub fn subscribe(&self) -> watch::Receiver<Snapshot> {
        self.progress.subscribe()
    }

    /// Every role's state now.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            roles: self.roles.iter().map(Role::progress).collect(),
        }
    }

    /// Where role `name` logs: `<log_dir>/<name>.log`.
    pub fn log_path(&self, name: &str) -> PathBuf {
        self.config.log_dir.join(format!("{name}.log"))
    }

    /// Starts one role and waits until it is healthy: [`Supervisor::start_stage`] with one role.
    pub async fn start_role(&mut self, spec: RoleSpec) -> Result<(), SupervisorError> {
        self.start_stage(vec![spec]).await
    }

    /// Spawns every role of the stage and waits until all are healthy (those without a health
    /// check count as healthy once spawned). Meanwhile the roles started earlier are supervised
    /// as in [`Supervisor::run`]: a crashed restartable role is restarted, a failure is returned.
    ///
    /// A role of this stage that exits before it is healthy is an error whatever its kind.
    /// On error the roles started so far keep running: call [`Supervisor::shutdown`] (or
    /// [`Supervisor::run`], which then returns at once if the error ended the run). Dropping the
    /// future part-way (e.g. on Ctrl-C) leaves every spawned role tracked, so a following
    /// `shutdown` stops them.
    pub async fn start_stage(&mut self, specs: Vec<RoleSpec>) -> Result<(), SupervisorError> {
        if let Some(ended) = &self.ended {
            return Err(match ended {
                Event::Completed(role) => SupervisorError::RunEnded { role: role.clone() },
                Event::Failed(failure) => SupervisorError::RoleFailed(failure.clone()),
            });
        }
        for (n, spec) in specs.iter().enumerate() {
            let why = if !RoleSpec::valid_name(&spec.name) {
                Some("not usable as a file name")
            } else if self.roles.iter().any(|r| r.spec.name == spec.name)
                || specs[..n].iter().any(|s| s.name == spec.name)
            {
                Some("taken by another role")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(SupervisorError::InvalidRoleName {
                    role: spec.name.clone(),
                    why,
                });
            }
        }

        let stage = self.stages;
        self.stages += 1;
        let deadline = Instant::now() + self.config.health_timeout;
        let mut probes = JoinSet::new();
        let mut probe_roles = HashMap::new();
        for spec in specs {
            let index = self.roles.len();
            let log = self.log_path(&spec.name);
            let health = spec.health.clone();
            let child = self.spawn_process(&spec, &log, 0).await?;
            let pid = child.id();
            self.roles.push(Role {
                spec,
                log,
                stage,
                restarts: 0,
                proc: Proc::Running {
                    child,
                    pid,
                    healthy: health.is_none(),
                    stopping: false,
                },
                last_exit: None,
                last_pid: Some(pid),
                stop: None,
            });
            if let Some(HealthCheck::Grpc { addr, service }) = health {
                let every = self.config.health_poll;
                let task = probes.spawn(async move {
                    let result = wait_serving(addr, &service, deadline, every).await;
                    (index, result)
                });
                probe_roles.insert(task.id(), index);
            }
        }
        self.publish();

        let mut ticker = interval(self.config.poll_interval);
        ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
        while !probes.is_empty() {
            tokio::select! {
                joined = probes.join_next_with_id() => {
                    let Some(joined) = joined else { break };
                    let (index, result) = match joined {
                        Ok((_, done)) => done,
                        // Only a panic in the probe gets here; blame the role it probed.
                        Err(e) => match probe_roles.get(&e.id()) {
                            Some(&index) => (index, Err(format!("probe task failed: {e}"))),
                            None => continue,
                        },
                    };
                    match result {
                        Ok(()) => self.mark_healthy(index),
                        Err(last_probe) => {
                            // The role may have died just now; report that rather than the timeout.
                            if let Some(event) = self.poll().await {
                                return Err(self.end_during_startup(event));
                            }
                            let role = &self.roles[index];
                            if let Some(HealthCheck::Grpc { addr, service }) = &role.spec.health {
                                return Err(SupervisorError::NeverHealthy(Box::new(HealthTimeout {
                                    role: role.spec.name.clone(),
                                    addr: *addr,
                                    service: service.clone(),
                                    timeout: self.config.health_timeout,
                                    last_probe,
                                    log: role.log.clone(),
                                })));
                            }
                        }
                    }
                }
                _ = ticker.tick() => {
                    if let Some(event) = self.poll().await {
                        return Err(self.end_during_startup(event));
                    }
                }
            }
        }
        Ok(())
    }

    /// Supervises until a role ends the run, every role has finished, or `shutdown` resolves;
    /// then stops every child (see [`Supervisor::shutdown`]) and reports.
    ///
    /// Roles are watched only while `start_stage` or `run` is being awaited; an exit in between
    /// is not lost, it is handled at the next poll. To draw progress meanwhile, `tokio::spawn`
    /// this and read [`Supervisor::subscribe`]'s receiver.
    pub async fn run<F: Future>(mut self, shutdown: F) -> RunOutcome {
        let ending = self.supervise(shutdown).await;
        self.stop_all(ending).await
    }

    /// Stops every child: stage by stage in reverse start order (actors before the learner
    /// before the replay server), SIGTERM to each process group, up to
    /// [`SupervisorConfig::grace`] to exit, then SIGKILL. Every child is reaped before this
    /// returns. Worst case it takes one grace period per stage.
    pub async fn shutdown(mut self) -> RunOutcome {
        let ending = match self.ended.take() {
            Some(event) => ending_of(event),
            None => Ending::ShutdownRequested,
        };
        self.stop_all(ending).await
    }

    /// Starts `stages` in order (each waits for the previous one to be healthy), then
    /// [`Supervisor::run`]s. Start failures and `shutdown` during start-up also stop every child;
    /// the outcome says what happened.
    pub async fn launch<F: Future>(
        mut self,
        stages: Vec<Vec<RoleSpec>>,
        shutdown: F,
    ) -> RunOutcome {
        let mut shutdown = std::pin::pin!(shutdown);
        for stage in stages {
            let started = tokio::select! {
                result = self.start_stage(stage) => Some(result),
                _ = &mut shutdown => None,
            };
            match started {
                None => return self.stop_all(Ending::ShutdownRequested).await,
                Some(Ok(())) => {}
                Some(Err(SupervisorError::RunEnded { role })) => {
                    return self.stop_all(Ending::Completed { role }).await;
                }
                Some(Err(error)) => return self.stop_all(Ending::StartupFailed(error)).await,
            }
        }
        let ending = self.supervise(shutdown).await;
        self.stop_all(ending).await
    }

    async fn supervise<F: Future>(&mut self, shutdown: F) -> Ending {
        if let Some(event) = self.ended.take() {
            return ending_of(event);
        }
        let mut shutdown = std::pin::pin!(shutdown);
        let mut ticker = interval(self.config.poll_interval);
        ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                biased;
                _ = &mut shutdown => {
                    info!("shutdown requested; stopping every role");
                    return Ending::ShutdownRequested;
                }
                _ = ticker.tick() => {
                    if let Some(event) = self.poll().await {
                        return ending_of(event);
                    }
                    let alive = self.roles.iter().any(|r| matches!(r.proc, Proc::Running { .. } | Proc::BackingOff { .. }));
                    if !alive {
                        info!("every role has finished");
                        return Ending::AllFinished;
                    }
                }
            }
        }
    }

    fn end_during_startup(&mut self, event: Event) -> SupervisorError {
        let error = match &event {
            Event::Completed(role) => SupervisorError::RunEnded { role: role.clone() },
            Event::Failed(failure) => SupervisorError::RoleFailed(failure.clone()),
        };
        self.ended = Some(event);
        error
    }

    fn mark_healthy(&mut self, index: usize) {
        let Some(role) = self.roles.get_mut(index) else {
            return;
        };
        if let Proc::Running { healthy, pid, .. } = &mut role.proc {
            *healthy = true;
            info!(role = %role.spec.name, pid = *pid, "role is healthy");
            self.publish();
        }
    }

    fn publish(&self) {
        self.progress.send_replace(self.snapshot());
    }

    /// Opens the log, writes a header and spawns the role's program.
    async fn spawn_process(
        &self,
        spec: &RoleSpec,
        log: &Path,
        restarts: u32,
    ) -> Result<Child, SupervisorError> {
        let log_error = |source| SupervisorError::LogFile {
            role: spec.name.clone(),
            log: log.to_path_buf(),
            source,
        };
        let mut file = open_log(log).map_err(log_error)?;
        let what = if restarts == 0 {
            "starting".to_string()
        } else {
            format!("restarting (restart {restarts})")
        };
        let mut args = spec.args.clone();
        if restarts > 0 {
            args.extend(spec.restart_args.iter().cloned());
        }
        writeln!(
            file,
            "--- hwr supervisor: {what} {}: {} {}",
            spec.name,
            spec.program.display(),
            args.join(" ")
        )
        .map_err(log_error)?;
        let request = SpawnRequest {
            program: spec.program.clone(),
            args,
            env: spec.env.clone(),
            log: file,
            death_signal: self.config.parent_death_signal,
        };
        let child = self
            .spawner
            .spawn(request)
            .await
            .map_err(|source| SupervisorError::Spawn {
                role: spec.name.clone(),
                program: spec.program.clone(),
                log: log.to_path_buf(),
                source,
            })?;
        info!(role = %spec.name, pid = child.id(), restarts, log = %log.display(), "role spawned");
        Ok(child)
    }

    /// One pass over every role: reaps exits, schedules or performs restarts. Returns the first
    /// event that ends the run.
    async fn poll(&mut self) -> Option<Event> {
        let mut changed = false;
        let mut outcome = None;
        for index in 0..self.roles.len() {
            if let Some(event) = self.poll_role(index, &mut changed).await {
                outcome = Some(event);
                break;
            }
        }
        if changed || outcome.is_some() {
            self.publish();
        }
        outcome
    }

    async fn poll_role(&mut self, index: usize, changed: &mut bool) -> Option<Event> {
        let now = Instant::now();
        let role = &mut self.roles[index];
        match &mut role.proc {
            Proc::Running { child, healthy, .. } => {
                let was_healthy = *healthy;
                let status = match child.try_wait() {
                    Ok(None) => return None,
                    Ok(Some(status)) => status,
                    Err(e) => {
                        error!(role = %role.spec.name, error = %e, "cannot wait for role");
                        return Some(Event::Failed(
                            role.failure(FailureReason::WaitFailed(e.to_string())),
                        ));
                    }
                };
                *changed = true;
                role.last_exit = Some(status);
                note(&role.log, &format!("exited with {}", status_text(status)));
                let name = role.spec.name.clone();
                if !was_healthy {
                    role.proc = Proc::Failed;
                    let failure = role.failure(FailureReason::ExitedDuringStartup(status));
                    error!(role = %name, status = %status_text(status), log = %role.log.display(), "role exited before it became healthy");
                    return Some(Event::Failed(failure));
                }
                if status.success() {
                    match role.spec.on_clean_exit {
                        CleanExit::EndsRun => {
                            role.proc = Proc::Finished;
                            info!(role = %name, "role finished; this completes the run");
                            return Some(Event::Completed(name));
                        }
                        CleanExit::Finished => {
                            role.proc = Proc::Finished;
                            info!(role = %name, "role finished");
                            return None;
                        }
                        CleanExit::Unexpected => {}
                    }
                }
                match role.spec.kind {
                    RoleKind::Critical => {
                        role.proc = Proc::Failed;
                        let failure = role.failure(FailureReason::Exited(status));
                        error!(role = %name, status = %status_text(status), log = %role.log.display(), "critical role exited; stopping the run");
                        Some(Event::Failed(failure))
                    }
                    RoleKind::Restartable {
                        backoff,
                        max_restarts,
                    } => {
                        if role.restarts >= max_restarts {
                            role.proc = Proc::Failed;
                            let failure = role.failure(FailureReason::GaveUp {
                                status,
                                restarts: role.restarts,
                            });
                            error!(role = %name, status = %status_text(status), restarts = role.restarts, log = %role.log.display(), "role out of restarts; stopping the run");
                            return Some(Event::Failed(failure));
                        }
                        let delay = backoff.ceiling(role.restarts);
                        warn!(role = %name, status = %status_text(status), restarts = role.restarts, delay_ms = delay.as_millis() as u64, log = %role.log.display(), "role crashed; restarting after backoff");
                        role.proc = Proc::BackingOff { until: now + delay };
                        None
                    }
                }
            }
            Proc::BackingOff { until } if *until <= now => {
                *changed = true;
                let restarts = role.restarts + 1;
                let spec = role.spec.clone();
                let log = role.log.clone();
                let spawned = self.spawn_process(&spec, &log, restarts).await;
                let role = &mut self.roles[index];
                role.restarts = restarts;
                match spawned {
                    Ok(child) => {
                        let pid = child.id();
                        role.last_pid = Some(pid);
                        role.proc = Proc::Running {
                            child,
                            pid,
                            healthy: true,
                            stopping: false,
                        };
                        None
                    }
                    Err(e) => {
                        role.proc = Proc::Failed;
                        error!(role = %spec.name, error = %e, "restart failed; stopping the run");
                        Some(Event::Failed(
                            role.failure(FailureReason::RestartFailed(e.to_string())),
                        ))
                    }
                }
            }
            _ => None,
        }
    }

    /// Stops every role, last stage first; see [`Supervisor::shutdown`].
    async fn stop_all(&mut self, ending: Ending) -> RunOutcome {
        let grace = self.config.grace;
        for stage in (0..self.stages).rev() {
            let members: Vec<usize> = (0..self.roles.len())
                .filter(|&i| self.roles[i].stage == stage)
                .collect();
            for &i in &members {
                let role = &mut self.roles[i];
                match &mut role.proc {
                    Proc::Running {
                        child,
                        pid,
                        stopping,
                        ..
                    } => match child.try_wait() {
                        Ok(Some(status)) => {
                            role.last_exit = Some(status);
                            role.stop = Some(StopKind::ExitedOnItsOwn);
                            role.proc = Proc::Stopped;
                        }
                        _ => {
                            if let Err(e) = signal_group(*pid, libc::SIGTERM) {
                                warn!(role = %role.spec.name, pid = *pid, error = %e, "SIGTERM failed");
                            }
                            *stopping = true;
                            note(&role.log, "sent SIGTERM");
                            info!(role = %role.spec.name, pid = *pid, "sent SIGTERM");
                        }
                    },
                    Proc::BackingOff { .. } => {
                        role.stop = Some(StopKind::NotRunning);
                        role.proc = Proc::Stopped;
                    }
                    Proc::Finished | Proc::Failed | Proc::Stopped => {
                        role.stop.get_or_insert(StopKind::ExitedOnItsOwn);
                    }
                }
            }
            self.publish();

            let deadline = Instant::now() + grace;
            loop {
                let mut left = false;
                for &i in &members {
                    let role = &mut self.roles[i];
                    if let Proc::Running { child, .. } = &mut role.proc {
                        match child.try_wait() {
                            Ok(Some(status)) => {
                                role.last_exit = Some(status);
                                role.stop = Some(StopKind::Terminated);
                                role.proc = Proc::Stopped;
                                note(&role.log, &format!("stopped: {}", status_text(status)));
                            }
                            _ => left = true,
                        }
                    }
                }
                if !left || Instant::now() >= deadline {
                    break;
                }
                sleep(self.config.poll_interval).await;
            }

            for &i in &members {
                let role = &mut self.roles[i];
                if let Proc::Running { child, pid, .. } = &mut role.proc {
                    warn!(role = %role.spec.name, pid = *pid, grace_ms = grace.as_millis() as u64, "still running after the grace period; sending SIGKILL");
                    if let Err(e) = signal_group(*pid, libc::SIGKILL) {
                        warn!(role = %role.spec.name, pid = *pid, error = %e, "SIGKILL failed");
                    }
                    let status = reap_killed(child).await;
                    role.last_exit = status;
                    role.stop = Some(StopKind::Killed);
                    role.proc = Proc::Stopped;
                    note(&role.log, "killed with SIGKILL after the grace period");
                }
            }
            self.publish();
        }
        match &ending {
            Ending::Failed(failure) => error!(%failure, "run failed"),
            Ending::StartupFailed(e) => error!(error = %e, "run failed to start"),
            other => info!(ending = %other, "run ended"),
        }
        RunOutcome {
            ending,
            roles: self
                .roles
                .iter()
                .map(|r| RoleReport {
                    name: r.spec.name.clone(),
                    log: r.log.clone(),
                    restarts: r.restarts,
                    exit: r.last_exit,
                    stop: r.stop.unwrap_or(StopKind::NotRunning),
                    last_pid: r.last_pid,
                })
                .collect(),
        }
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        for role in &mut self.roles {
            if let Proc::Running { child, pid, .. } = &mut role.proc {
                if let Ok(None) = child.try_wait() {
                    let _ = signal_group(*pid, libc::SIGKILL);
                    let _ = child.wait();
                }
                role.proc = Proc::Stopped;
            }
        }
        // `spawner` drops after this, ending its thread.
    }
}

fn ending_of(event: Event) -> Ending {
    match event {
        Event::Completed(role) => Ending::Completed { role },
        Event::Failed(failure) => Ending::Failed(failure),
    }
}

fn open_log(path: &Path) -> io::Result<File> {
    OpenOptions::new().create(true).append(true).open(path)
}

/// Appends a supervisor line to a role's log; a failure to do so is only worth a warning.
fn note(log: &Path, message: &str) {
    let written = open_log(log).and_then(|mut f| writeln!(f, "--- hwr supervisor: {message}"));
    if let Err(e) = written {
        warn!(log = %log.display(), error = %e, "cannot write to role log");
    }
}

/// Waits for a SIGKILLed child. That is near-instant unless it is stuck in the kernel; give up
/// after 10 s rather than hang the shutdown.
async fn reap_killed(child: &mut Child) -> Option<ExitStatus> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if Instant::now() < deadline => sleep(Duration::from_millis(2)).await,
            Ok(None) => {
                error!(pid = child.id(), "child did not die within 10 s of SIGKILL");
                return None;
            }
            Err(e) => {
                error!(pid = child.id(), error = %e, "cannot wait for killed child");
                return None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The caller can `tokio::spawn` a whole run.
    #[allow(dead_code)]
    fn run_futures_are_send(supervisor: Supervisor, other: Supervisor) {
        fn is_send<T: Send>(_: T) {}
        is_send(supervisor.run(std::future::pending::<()>()));
        is_send(other.launch(Vec::new(), std::future::pending::<()>()));
    }
}
