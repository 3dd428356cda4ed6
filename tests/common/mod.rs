//! Helpers shared by the whole-system tests: in-memory replay and learner services, channels.

#![allow(dead_code)]

use std::sync::Arc;

use replay_server::{ReplayConfig, ReplayServer};
use tokio::sync::watch;
use transport::{ClientSecurity, ConnectOptions, Listen, ServerSecurity, Target};

/// A replay server on an in-memory listener; it serves until the sender is set to true.
pub async fn in_memory_replay(
    cfg: ReplayConfig,
) -> (
    Arc<ReplayServer>,
    transport::InMemoryConnector,
    watch::Sender<bool>,
) {
    let server = Arc::new(ReplayServer::new(cfg).await.unwrap());
    let (listener, connector) = transport::in_memory();
    let (stop_tx, mut stop_rx) = watch::channel(false);
    let routes = server.routes();
    tokio::spawn(async move {
        let stop = async move {
            let _ = stop_rx.wait_for(|v| *v).await;
        };
        transport::serve(
            routes,
            Listen::InMemory(listener),
            &ServerSecurity::insecure(),
            stop,
        )
        .await
    });
    (server, connector, stop_tx)
}

/// A learner service that never publishes weights: actors connected to it act randomly, as in
/// the warm-up.
pub fn silent_learner() -> transport::InMemoryConnector {
    let state = learner::LearnerState::new();
    let (listener, connector) = transport::in_memory();
    tokio::spawn(async move {
        let endpoint = learner::LearnerEndpoint::new(state).await;
        endpoint.ready().await;
        endpoint
            .serve(
                Listen::InMemory(listener),
                &ServerSecurity::insecure(),
                std::future::pending(),
            )
            .await
    });
    connector
}

pub async fn channel(c: &transport::InMemoryConnector) -> transport::AuthChannel {
    transport::connect(
        Target::InMemory(c.clone()),
        &ClientSecurity::insecure(),
        ConnectOptions::default(),
    )
    .await
    .unwrap()
}

/// Trains a tiny CAE (64 workspaces, one epoch) into `dir/cae.safetensors` with the `hwr`
/// binary, for tests that start real processes.
pub fn tiny_cae(dir: &std::path::Path) -> std::path::PathBuf {
    let out = dir.join("cae.safetensors");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_hwr"))
        .args(["cae", "train", "--workspaces", "64", "--epochs", "1"])
        .args(["--batch", "32", "--threads", "1", "--out"])
        .arg(&out)
        .output()
        .expect("run hwr cae train");
    assert!(
        o.status.success(),
        "hwr cae train failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// The tiny experiment the process tests run (empty workspace, 4 envs per actor, 20 test
/// episodes, a 20k replay table), with `overrides` (TOML) merged over it: tables merge key by
/// key, the replay tables element by element, anything else replaces.
pub fn tiny_config(cae: &std::path::Path, overrides: &str) -> String {
    let mut base: toml::Table = toml::from_str(&format!(
        r#"
name = "tiny"
actors = 1

[cae]
weights = "{cae}"

[world]
train_level = "empty"
buffer_size = 8

[learner]
batch_size = 32
publish_every = 50
metrics_every = 50
threads = 1

[actor]
envs = 4
flush_transitions = 64

[eval]
episodes = 20
curve_episodes = 10
levels = ["empty"]
parallel_envs = 20

[[replay.tables]]
name = "transitions"
obs_dim = 20
act_dim = 2
capacity = 20000
rate_limiter = {{ samples_per_insert = 32.0, min_size_to_sample = 500 }}
"#,
        cae = cae.display()
    ))
    .expect("the tiny config parses");
    let overrides: toml::Table = toml::from_str(overrides).expect("the overrides parse");
    merge(&mut base, overrides);
    toml::to_string(&base).expect("the tiny config serialises")
}

fn merge(into: &mut toml::Table, from: toml::Table) {
    for (k, v) in from {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge(a, b),
            (Some(toml::Value::Array(a)), toml::Value::Array(b))
                if a.iter().chain(&b).all(toml::Value::is_table) =>
            {
                for (i, item) in b.into_iter().enumerate() {
                    match (a.get_mut(i), item) {
                        (Some(toml::Value::Table(x)), toml::Value::Table(y)) => merge(x, y),
                        (_, item) => a.push(item),
                    }
                }
            }
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// Waits for `child` to exit, calling `poll` about every 50 ms meanwhile. Kills it and panics,
/// naming `what`, once `limit` has passed since `since`.
pub fn wait_for_exit(
    child: &mut std::process::Child,
    since: std::time::Instant,
    limit: std::time::Duration,
    what: &str,
    mut poll: impl FnMut(&std::process::Child),
) -> std::process::ExitStatus {
    loop {
        poll(child);
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if since.elapsed() > limit {
            let _ = child.kill();
            panic!("{what} did not finish within {limit:?}");
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Sends `signal` (`KILL`, `TERM`, …) to process `pid` with kill(1).
pub fn send_signal(pid: u32, signal: &str) {
    assert!(try_signal(pid, signal), "kill -{signal} {pid}");
}

/// `kill -<signal> <pid>`; whether it was delivered.
pub fn try_signal(pid: u32, signal: &str) -> bool {
    std::process::Command::new("kill")
        .args([format!("-{signal}"), pid.to_string()])
        .status()
        .is_ok_and(|s| s.success())
}

/// A process as `/proc` shows it.
pub struct Proc {
    pub pid: u32,
    pub ppid: u32,
    /// Exited, not yet reaped by its parent.
    pub zombie: bool,
    /// Its command line, argument by argument.
    pub args: Vec<String>,
}

/// Every process `/proc` lists (one that exits while it is being read is left out).
pub fn processes() -> Vec<Proc> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // The fields after the parenthesised command name: state, then ppid.
        let Some((_, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let mut fields = rest.split_whitespace();
        let (Some(state), Some(ppid)) = (fields.next(), fields.next().and_then(|s| s.parse().ok()))
        else {
            continue;
        };
        let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
            continue;
        };
        // Each argument ends with a NUL; an empty command line (a kernel thread) has none.
        let args = cmd
            .strip_suffix(&[0])
            .map_or(Vec::new(), |c| c.split(|b| *b == 0).collect())
            .into_iter()
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        out.push(Proc {
            pid,
            ppid,
            zombie: state == "Z",
            args,
        });
    }
    out
}

/// The live role processes whose parent is `parent` (a cluster or a campaign runner):
/// (role, pid), the role being `replay-server`, `learner`, `evaluate` or `actor-<id>` (from
/// their command lines).
pub fn roles_of(parent: u32) -> Vec<(String, u32)> {
    processes()
        .into_iter()
        .filter(|p| p.ppid == parent && !p.zombie)
        .filter_map(|p| {
            let role = p.args.get(1)?;
            let role = if role == "actor" {
                let id = p
                    .args
                    .iter()
                    .position(|a| a == "--id")
                    .and_then(|i| p.args.get(i + 1))
                    .cloned()
                    .unwrap_or_default();
                format!("actor-{id}")
            } else {
                role.clone()
            };
            Some((role, p.pid))
        })
        .collect()
}

/// The pid of `parent`'s child `role`, as [`roles_of`] names it.
pub fn pid_of(parent: u32, role: &str) -> Option<u32> {
    roles_of(parent)
        .into_iter()
        .find(|(r, _)| r == role)
        .map(|(_, p)| p)
}

/// A process held with SIGSTOP until this is dropped (a failing test included), then SIGCONT.
/// The process tests hold the learner to pace a run whose tiny learner would otherwise finish
/// before the test's next step on a quiet machine: with it stopped the run cannot end, and its
/// peers see a silent connection, as on a stalled host.
pub struct Paused(u32);

impl Paused {
    /// Stops `role` (as [`pid_of`] names it), a child of `parent`; panics if there is none.
    pub fn role(parent: u32, role: &str) -> Paused {
        let pid = pid_of(parent, role).unwrap_or_else(|| panic!("no {role} process to pause"));
        send_signal(pid, "STOP");
        Paused(pid)
    }
}

impl Drop for Paused {
    fn drop(&mut self) {
        // Not `send_signal`: it asserts, and this may run while a test is already failing.
        try_signal(self.0, "CONT");
    }
}

/// A JSON file the test needs.
pub fn read_json(path: &std::path::Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}
