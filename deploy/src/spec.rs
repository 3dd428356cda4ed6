//! What to run: one [`RoleSpec`] per OS process, how it is supervised ([`RoleKind`],
//! [`CleanExit`], [`BackoffConfig`]) and how it reports that it is ready ([`HealthCheck`]).

use std::collections::BTreeSet;
use std::io;
use std::net::{Ipv4Addr, SocketAddr, TcpListener};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

pub use transport::BackoffConfig;

/// One role of the cluster: a program the supervisor runs as a separate OS process.
///
/// The process's stdout and stderr are appended to `<log_dir>/<name>.log`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RoleSpec {
    /// Unique within a run, e.g. `replay-server` or `actor-0`. Also the log file's stem, so it
    /// may hold only ASCII letters, digits, `-`, `_` and `.` (and may not start with `.`).
    pub name: String,
    /// The executable. A bare name is looked up on `PATH`.
    pub program: PathBuf,
    /// Arguments, without the program itself.
    pub args: Vec<String>,
    /// Arguments appended after `args` when the role is restarted (not on its first start), e.g.
    /// `--resume` for a learner that continues from its newest checkpoint.
    pub restart_args: Vec<String>,
    /// Extra environment variables; the supervisor's own environment is inherited.
    pub env: Vec<(String, String)>,
    /// What happens when the process crashes.
    pub kind: RoleKind,
    /// What a clean exit (status 0) means.
    pub on_clean_exit: CleanExit,
    /// How the supervisor learns that the role is ready. `None`: ready as soon as it is spawned.
    /// Checked at start-up only; a restarted role counts as running once it is spawned.
    pub health: Option<HealthCheck>,
}

/// What a crash (non-zero exit status, or death by a signal) of a role means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoleKind {
    /// The run cannot go on without it (replay-server, learner): a crash stops the run.
    Critical,
    /// Restarted after a crash (actors), after `backoff.ceiling(restarts_so_far)`. The crash after
    /// `max_restarts` restarts stops the run: a role that keeps crashing is a bug, not bad luck.
    Restartable {
        /// Delay before each restart.
        backoff: BackoffConfig,
        /// How many restarts a role gets over the whole run.
        max_restarts: u32,
    },
}

/// What a clean exit (status 0) of a role means. Which role's clean exit ends the run is the
/// caller's choice: the learner finishing its steps, or the evaluator finishing the final
/// evaluation (with the learner then marked [`CleanExit::Finished`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CleanExit {
    /// The run is complete: every other role is stopped and the run succeeds.
    EndsRun,
    /// The role is done; the run goes on without it and it is not restarted.
    Finished,
    /// The role should never exit on its own: treated like a crash (a [`RoleKind::Critical`] role
    /// stops the run, a [`RoleKind::Restartable`] one is restarted).
    Unexpected,
}

/// The restart backoff a role gets unless the caller chooses another: 500 ms, doubling up to
/// 30 s. Restart `n` (0-based) waits exactly `RESTART_BACKOFF.ceiling(n)`; the clients' shape
/// and arithmetic are the same (`transport::BackoffConfig`), they only add jitter.
pub const RESTART_BACKOFF: BackoffConfig =
    BackoffConfig::new(Duration::from_millis(500), Duration::from_secs(30));

/// How a role reports that it is ready.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HealthCheck {
    /// The standard gRPC health protocol (`grpc.health.v1.Health/Check`): ready once `service`
    /// reports `SERVING` on `addr` (plaintext HTTP/2). `service = ""` is the whole server.
    Grpc {
        /// Where the role serves gRPC.
        addr: SocketAddr,
        /// The service name to check; `""` for the server as a whole.
        service: String,
    },
}

impl RoleSpec {
    /// A [`RoleKind::Critical`] role whose clean exit is [`CleanExit::Unexpected`].
    pub fn critical(name: impl Into<String>, program: impl Into<PathBuf>) -> Self {
        Self {
            name: name.into(),
            program: program.into(),
            args: Vec::new(),
            restart_args: Vec::new(),
            env: Vec::new(),
            kind: RoleKind::Critical,
            on_clean_exit: CleanExit::Unexpected,
            health: None,
        }
    }

    /// A [`RoleKind::Restartable`] role whose clean exit is [`CleanExit::Finished`].
    pub fn restartable(
        name: impl Into<String>,
        program: impl Into<PathBuf>,
        backoff: BackoffConfig,
        max_restarts: u32,
    ) -> Self {
        Self {
            kind: RoleKind::Restartable {
                backoff,
                max_restarts,
            },
            on_clean_exit: CleanExit::Finished,
            ..Self::critical(name, program)
        }
    }

    /// Appends arguments.
    pub fn args<I, S>(mut self, args: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        self.args.extend(args.into_iter().map(Into::into));
        self
    }

    /// Appends arguments given only when the role is restarted (see [`RoleSpec::restart_args`]).
    pub fn restart_args<I, S>(mut self, args: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        self.restart_args.extend(args.into_iter().map(Into::into));
        self
    }

    /// Adds one environment variable.
    pub fn env(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    /// Sets what a clean exit means.
    pub fn on_clean_exit(mut self, on_clean_exit: CleanExit) -> Self {
        self.on_clean_exit = on_clean_exit;
        self
    }

    /// Shorthand for `on_clean_exit(CleanExit::EndsRun)`.
    pub fn completes_run(self) -> Self {
        self.on_clean_exit(CleanExit::EndsRun)
    }

    /// Waits for `service` to be `SERVING` on `addr` before the role counts as started.
    pub fn health_grpc(mut self, addr: SocketAddr, service: impl Into<String>) -> Self {
        self.health = Some(HealthCheck::Grpc {
            addr,
            service: service.into(),
        });
        self
    }

    /// Whether `name` is usable as a role name (see [`RoleSpec::name`]).
    pub fn valid_name(name: &str) -> bool {
        !name.is_empty()
            && !name.starts_with('.')
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
///
/// It binds `127.0.0.1:<port>`, closes the socket and returns the port, for a role to bind later.
/// There is a race: another process may take the port before the role binds it, and a role that
/// loses it fails to bind and shows up as a start failure naming it and its log. Two things keep
/// the race rare even on a busy machine:
/// - the port is drawn at random from just below the kernel's ephemeral range
///   (`/proc/sys/net/ipv4/ip_local_port_range`), so it is never one that an outgoing connection
///   (of which a cluster makes many) is handed in the meantime, as `bind(0)` ports can be;
/// - one process does not hand out the same port twice, so the ports of one cluster are distinct.
///
/// Where no such port is free it falls back to one the kernel picks (`bind(0)`), still new to
/// this process unless it has handed out tens of thousands.
pub fn free_loopback_port() -> io::Result<u16> {
    Ok(free_loopback_addr()?.port())
}

/// How many ports below the ephemeral range [`free_loopback_port`] draws from.
const PORT_SPAN: u16 = 12_000;

/// [`free_loopback_port`] as a full `127.0.0.1:<port>` address. Same race.
pub fn free_loopback_addr() -> io::Result<SocketAddr> {
    use std::hash::{BuildHasher, Hasher};
    static HANDED_OUT: Mutex<BTreeSet<u16>> = Mutex::new(BTreeSet::new());
    let mut handed_out = HANDED_OUT.lock().unwrap_or_else(|e| e.into_inner());
    let (low, high) = port_pool().unwrap_or((0, 0));
    // A random draw per call: std's hasher keys are random per process and per `RandomState`.
    let mut draw = std::collections::hash_map::RandomState::new().build_hasher();
    for attempt in (0u32..64).filter(|_| low < high) {
        draw.write_u32(attempt);
        let port = low + (draw.finish() % u64::from(high - low)) as u16;
        if handed_out.contains(&port) {
            continue;
        }
        if let Ok(listener) = TcpListener::bind((Ipv4Addr::LOCALHOST, port)) {
            handed_out.insert(port);
            return listener.local_addr();
        }
    }
    // The kernel's pick, a new one if it can (a process that has handed out tens of thousands
    // of ports may get one again).
    let mut addr = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?.local_addr()?;
    for _ in 0..64 {
        if handed_out.insert(addr.port()) {
            break;
        }
        addr = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?.local_addr()?;
    }
    Ok(addr)
}

/// The ports `[low, high)` that [`free_loopback_addr`] draws from: the `PORT_SPAN` ports below the
/// kernel's ephemeral range (Linux's default floor, 32768, where it cannot be read), never below
/// 1024. `None` where the range starts too low to leave room below it.
fn port_pool() -> Option<(u16, u16)> {
    let floor = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u16>().ok())
        .unwrap_or(32_768);
    let low = floor.saturating_sub(PORT_SPAN).max(1024);
    (floor >= low + 1024).then_some((low, floor))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_and_caps() {
        let b = BackoffConfig::new(Duration::from_millis(100), Duration::from_millis(1000));
        let delays: Vec<u128> = (0..6).map(|n| b.ceiling(n).as_millis()).collect();
        assert_eq!(delays, vec![100, 200, 400, 800, 1000, 1000]);
        // No overflow for absurd restart counts.
        assert_eq!(b.ceiling(u32::MAX), Duration::from_millis(1000));
    }

    #[test]
    fn role_names_are_file_safe() {
        assert!(RoleSpec::valid_name("actor-0"));
        assert!(RoleSpec::valid_name("replay_server.v2"));
        for bad in ["", ".", "..", ".hidden", "a/b", "a b", "ä"] {
            assert!(!RoleSpec::valid_name(bad), "{bad:?} accepted");
        }
    }

    #[test]
    fn builders_set_supervision_defaults() {
        let c = RoleSpec::critical("learner", "hwr").args(["learner", "--steps", "5"]);
        assert_eq!(c.kind, RoleKind::Critical);
        assert_eq!(c.on_clean_exit, CleanExit::Unexpected);
        assert_eq!(c.args, vec!["learner", "--steps", "5"]);
        let r = RoleSpec::restartable("actor-0", "hwr", RESTART_BACKOFF, 3).completes_run();
        assert!(matches!(
            r.kind,
            RoleKind::Restartable {
                max_restarts: 3,
                ..
            }
        ));
        assert_eq!(r.on_clean_exit, CleanExit::EndsRun);
    }

    #[test]
    fn free_port_is_bindable() -> io::Result<()> {
        let addr = free_loopback_addr()?;
        assert!(addr.ip().is_loopback());
        assert_ne!(addr.port(), 0);
        let _again = TcpListener::bind(addr)?;
        Ok(())
    }

    #[test]
    fn free_ports_are_distinct_and_outside_the_ephemeral_range() -> io::Result<()> {
        let (low, high) = port_pool().expect("this machine's ephemeral range leaves room below it");
        assert!(low >= 1024 && low < high, "{low}..{high}");
        let ports: Vec<u16> = (0..200)
            .map(|_| free_loopback_port())
            .collect::<io::Result<_>>()?;
        let distinct: BTreeSet<u16> = ports.iter().copied().collect();
        assert_eq!(distinct.len(), ports.len(), "a port was handed out twice");
        // Taken ports fall back to the kernel's pick, so allow a few outside the pool.
        let inside = ports.iter().filter(|p| (low..high).contains(*p)).count();
        assert!(
            inside >= 190,
            "{inside} of 200 ports in {low}..{high}: {ports:?}"
        );
        Ok(())
    }
}
