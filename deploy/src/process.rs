//! OS-process plumbing: spawning children that cannot outlive the supervisor, signalling their
//! process groups, and describing exit statuses.
//!
//! **Invariant: every child gets `PR_SET_PDEATHSIG`.** The kernel delivers that signal when the
//! *thread* that forked the child exits, not the process. Tokio may retire the worker or blocking
//! threads it spawns from, so all spawns go through one dedicated [`Spawner`] thread that lives
//! exactly as long as the supervisor. If the supervisor process is SIGKILLed the thread dies with
//! it and every child gets the signal.

use std::fs::File;
use std::io;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;

use tokio::sync::oneshot;

/// The signal a child receives when the supervisor dies without stopping it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ParentDeathSignal {
    /// SIGKILL: cannot be ignored, so no child survives. The default.
    #[default]
    Kill,
    /// SIGTERM: lets a child clean up, but a child that ignores SIGTERM survives.
    Term,
}

impl ParentDeathSignal {
    fn raw(self) -> libc::c_int {
        match self {
            Self::Kill => libc::SIGKILL,
            Self::Term => libc::SIGTERM,
        }
    }
}

/// What to spawn; built into a [`Command`] on the spawner thread.
#[derive(Debug)]
pub(crate) struct SpawnRequest {
    pub program: PathBuf,
    pub args: Vec<String>,
    pub env: Vec<(String, String)>,
    /// Receives both stdout and stderr (opened for appending).
    pub log: File,
    pub death_signal: ParentDeathSignal,
}

type Job = (SpawnRequest, oneshot::Sender<io::Result<Child>>);

/// A thread that forks every child, so that `PR_SET_PDEATHSIG` is tied to the supervisor's
/// lifetime (see the module docs). Dropping it ends the thread.
#[derive(Debug)]
pub(crate) struct Spawner {
    jobs: Option<mpsc::Sender<Job>>,
    thread: Option<JoinHandle<()>>,
}

impl Spawner {
    pub fn new() -> io::Result<Self> {
        let (tx, rx) = mpsc::channel::<Job>();
        let thread = std::thread::Builder::new()
            .name("hwr-spawner".into())
            .spawn(move || {
                while let Ok((request, reply)) = rx.recv() {
                    let result = spawn_now(request);
                    if let Err(Ok(mut orphan)) = reply.send(result) {
                        // Nobody is waiting for this child any more (the caller's future was
                        // dropped): don't leave it running untracked.
                        let _ = signal_group(orphan.id(), libc::SIGKILL);
                        let _ = orphan.wait();
                    }
                }
            })?;
        Ok(Self {
            jobs: Some(tx),
            thread: Some(thread),
        })
    }

    pub async fn spawn(&self, request: SpawnRequest) -> io::Result<Child> {
        let gone = || io::Error::other("the supervisor's spawner thread is gone");
        let (tx, rx) = oneshot::channel();
        self.jobs
            .as_ref()
            .ok_or_else(gone)?
            .send((request, tx))
            .map_err(|_| gone())?;
        rx.await.map_err(|_| gone())?
    }
}

impl Drop for Spawner {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn spawn_now(request: SpawnRequest) -> io::Result<Child> {
    let SpawnRequest {
        program,
        args,
        env,
        log,
        death_signal,
    } = request;
    let stderr = log.try_clone()?;
    let mut command = Command::new(&program);
    command
        .args(&args)
        .envs(env)
        .stdin(Stdio::null())
        .stdout(Stdio::from(log))
        .stderr(Stdio::from(stderr))
        // Its own process group: a terminal's Ctrl-C reaches only the supervisor, which then
        // stops the children in order; and a signal to the group reaches grandchildren too.
        .process_group(0);
    let parent = std::process::id();
    let signal = death_signal.raw();
    // SAFETY: the closure runs between fork and exec and only makes async-signal-safe syscalls
    // (prctl, getppid); it allocates nothing (`from_raw_os_error` and `last_os_error` don't).
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, signal as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(io::Error::last_os_error());
            }
            // The supervisor may have died between fork and prctl; then no signal will come.
            if libc::getppid() as u32 != parent {
                return Err(io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
    command.spawn()
}

/// Sends `signal` to the process group led by `pid` (every child leads its own group), or to
/// `pid` alone if that group is gone (the child moved itself to another group).
///
/// Only call this for a child that has not been reaped yet, so that `pid` cannot have been
/// reused.
pub(crate) fn signal_group(pid: u32, signal: libc::c_int) -> io::Result<()> {
    let pid = libc::pid_t::try_from(pid).map_err(|_| io::Error::other("pid out of range"))?;
    // SAFETY: kill(2) has no memory-safety preconditions.
    if unsafe { libc::kill(-pid, signal) } == 0 {
        return Ok(());
    }
    let err = io::Error::last_os_error();
    if err.raw_os_error() != Some(libc::ESRCH) {
        return Err(err);
    }
    // SAFETY: as above.
    if unsafe { libc::kill(pid, signal) } == 0 {
        return Ok(());
    }
    let err = io::Error::last_os_error();
    if err.raw_os_error() == Some(libc::ESRCH) {
        Ok(()) // already gone
    } else {
        Err(err)
    }
}

/// "exited with status 1", "exited unexpectedly with status 0", "was killed by signal 9 (SIGKILL)":
/// for a process that was not asked to stop.
pub fn describe_exit(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(0), _) => "exited unexpectedly with status 0".to_string(),
        (Some(code), _) => format!("exited with status {code}"),
        (None, Some(_)) => format!("was killed by {}", status_text(status)),
        (None, None) => format!("ended with {status}"),
    }
}

/// "status 1", "signal 15 (SIGTERM)": neutral, for reports.
pub fn status_text(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("status {code}"),
        (None, Some(signal)) => match signal_name(signal) {
            Some(name) => format!("signal {signal} ({name})"),
            None => format!("signal {signal}"),
        },
        (None, None) => status.to_string(),
    }
}

fn signal_name(signal: i32) -> Option<&'static str> {
    Some(match signal {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGALRM => "SIGALRM",
        libc::SIGTERM => "SIGTERM",
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_descriptions() {
        assert_eq!(
            describe_exit(ExitStatus::from_raw(1 << 8)),
            "exited with status 1"
        );
        assert_eq!(
            describe_exit(ExitStatus::from_raw(0)),
            "exited unexpectedly with status 0"
        );
        assert_eq!(
            describe_exit(ExitStatus::from_raw(libc::SIGKILL)),
            "was killed by signal 9 (SIGKILL)"
        );
    }
}
