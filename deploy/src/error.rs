//! Typed errors. Every message that concerns a role names it and, where it has one, its log file.

use std::io;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;

use crate::process::describe_exit;

/// A role that ended the run: `"replay-server exited with status 1; see runs/x/logs/replay-server.log"`.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{role} {reason}; see {}", log.display())]
pub struct RoleFailure {
    /// The role's name.
    pub role: String,
    /// What happened.
    pub reason: FailureReason,
    /// The role's log file.
    pub log: PathBuf,
}

/// Why a role failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum FailureReason {
    /// A [`crate::RoleKind::Critical`] role exited (or exited 0 with
    /// [`crate::CleanExit::Unexpected`]).
    #[error("{}", describe_exit(*.0))]
    Exited(ExitStatus),
    /// The role exited while the supervisor was still waiting for it to become healthy.
    #[error("{} before it became healthy", describe_exit(*.0))]
    ExitedDuringStartup(ExitStatus),
    /// A [`crate::RoleKind::Restartable`] role crashed again after its last allowed restart.
    #[error("{} after {restarts} restarts, the most allowed", describe_exit(*status))]
    GaveUp {
        /// The last exit status.
        status: ExitStatus,
        /// How often it had been restarted.
        restarts: u32,
    },
    /// Restarting the role failed (e.g. its program disappeared).
    #[error("could not be restarted: {0}")]
    RestartFailed(String),
    /// Asking the OS about the process failed.
    #[error("could not be waited for: {0}")]
    WaitFailed(String),
}

/// Errors from setting up or starting roles.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// The log directory could not be created.
    #[error("cannot create the log directory {}: {source}", path.display())]
    LogDir {
        /// The directory.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// A role's log file could not be opened.
    #[error("cannot open the log file {} of {role}: {source}", log.display())]
    LogFile {
        /// The role's name.
        role: String,
        /// The log file.
        log: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The spawner thread could not be started.
    #[error("cannot start the supervisor's spawner thread: {0}")]
    SpawnerThread(io::Error),
    /// A role's name is empty, not file-safe, or already taken.
    #[error(
        "invalid role name {role:?}: {why} (use ASCII letters, digits, '-', '_', '.'; unique per run)"
    )]
    InvalidRoleName {
        /// The offending name.
        role: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// The OS refused to start the role's program.
    #[error("cannot start {role} ({}): {source}; see {}", program.display(), log.display())]
    Spawn {
        /// The role's name.
        role: String,
        /// The program.
        program: PathBuf,
        /// The role's log file.
        log: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The role kept running but never reported `SERVING` in time.
    #[error(transparent)]
    NeverHealthy(Box<HealthTimeout>),
    /// A role (the one starting or one started earlier) failed while roles were starting.
    #[error(transparent)]
    RoleFailed(#[from] RoleFailure),
    /// A role's clean exit ended the run while roles were still starting.
    #[error("{role} ended the run while roles were still starting")]
    RunEnded {
        /// The role whose clean exit ended the run.
        role: String,
    },
}

/// A role that kept running but never reported `SERVING` in time.
#[derive(Debug, Clone, thiserror::Error)]
#[error(
    "{role} did not report SERVING for service {service:?} on {addr} within {timeout:?} (last probe: {last_probe}); see {}",
    log.display()
)]
pub struct HealthTimeout {
    /// The role's name.
    pub role: String,
    /// The address probed.
    pub addr: SocketAddr,
    /// The service name probed.
    pub service: String,
    /// How long the supervisor waited.
    pub timeout: Duration,
    /// What the last probe saw.
    pub last_probe: String,
    /// The role's log file.
    pub log: PathBuf,
}
