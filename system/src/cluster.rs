//! The local cluster behind `hwr cluster up` (`src/cmd/cluster.rs` parses its flags and prints).
//!
//! Layout:
//! - [`up()`] (`cluster/up.rs`): one run, start to end, under `deploy::Supervisor`;
//! - [`Ports`]: the free loopback ports of one run;
//! - [`Plan`] → [`Plan::stages`]: the role specs in three stages (replay-server; learner;
//!   evaluator + actors), each with its flags, environment (`hwr::tuning`), restart policy and
//!   gRPC health check;
//! - [`fresh_run_dir`]: a previous run folder of the same name is moved aside;
//! - [`accounts`]: what the run's files and the supervisor's outcome say about it
//!   (`RunTotals` and the `cluster` section of `summary.json`);
//! - [`watch`]: the running cluster's progress (roles healthy, then the learner's status and
//!   the replay tables once a second into [`Seen`], the env-step rate over a [`RateWindow`]).

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actor::ActorSummary;
use deploy::{BackoffConfig, CleanExit, RoleSpec, RunOutcome};
use learner::LearnerSummary;
use learner_client::{LearnerClient, LearnerStatus};
use proto::replay::TableInfo;
use replay_client::ReplayClient;

use crate::config::ExperimentConfig;
use crate::files::read_json;
use crate::summary::{ClusterSection, RoleSummary, RunTotals};

mod up;
pub use up::{Ended, Observer, UpOptions, up};

/// The kinds of role, as `--role-restarts` names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoleKind {
    ReplayServer,
    Learner,
    Evaluator,
    Actor,
}

impl std::str::FromStr for RoleKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "replay-server" => Ok(RoleKind::ReplayServer),
            "learner" => Ok(RoleKind::Learner),
            "evaluator" => Ok(RoleKind::Evaluator),
            "actor" => Ok(RoleKind::Actor),
            other => Err(format!(
                "{other:?} is not a role; expected replay-server, learner, evaluator or actor"
            )),
        }
    }
}

/// Delay before a crashed role's first restart, and the cap of its doubling.
pub const ROLE_RESTART_BACKOFF: BackoffConfig =
    BackoffConfig::new(Duration::from_secs(1), Duration::from_secs(30));

/// Every port of one run, on loopback.
#[derive(Clone, Debug)]
pub struct Ports {
    pub replay: SocketAddr,
    pub metrics: SocketAddr,
    pub learner: SocketAddr,
    /// The evaluator's health-only port.
    pub evaluator_health: SocketAddr,
    /// Each actor's health-only port.
    pub actor_health: Vec<SocketAddr>,
}

impl Ports {
    /// Free loopback ports for a run of `actors` actors.
    pub fn free(actors: usize) -> std::io::Result<Ports> {
        let addr = deploy::free_loopback_addr;
        Ok(Ports {
            replay: addr()?,
            metrics: addr()?,
            learner: addr()?,
            evaluator_health: addr()?,
            actor_health: (0..actors).map(|_| addr()).collect::<Result<_, _>>()?,
        })
    }

    pub fn replay_url(&self) -> String {
        format!("http://{}", self.replay)
    }

    pub fn learner_url(&self) -> String {
        format!("http://{}", self.learner)
    }
}

/// What a cluster run is made of.
pub struct Plan<'a> {
    /// The `hwr` executable every role runs.
    pub hwr: &'a Path,
    /// The effective experiment (`actors`, `seed`, `[learner] checkpoint_every` are read here).
    pub cfg: &'a ExperimentConfig,
    /// Where `cfg` was written: every role reads this file.
    pub cfg_path: &'a Path,
    pub run_dir: &'a Path,
    /// Every role's `$HWR_TOKEN`.
    pub token: &'a str,
    pub ports: &'a Ports,
    /// How many restarts a role of each kind gets.
    pub restarts: &'a dyn Fn(RoleKind) -> u32,
    /// The learner step a resumed run continues from (`--resume` for the learner, fresh actor
    /// seeds derived from it, `hwr::rundir`).
    pub resumed_at: Option<u64>,
}

impl Plan<'_> {
    /// Where actor `i` writes its summary and appends its acknowledged counts.
    pub fn actor_files(run_dir: &Path, i: usize) -> (PathBuf, PathBuf) {
        let dir = run_dir.join("actors");
        (
            dir.join(format!("actor-{i}.json")),
            dir.join(format!("actor-{i}.acks")),
        )
    }

    /// The three stages `deploy::Supervisor::launch` starts in order, each waited on through
    /// gRPC health: the replay server; the learner; the evaluator and the actors.
    pub fn stages(&self) -> Vec<Vec<RoleSpec>> {
        let (cfg, ports) = (self.cfg, self.ports);
        let cfg_arg = self.cfg_path.display().to_string();
        let run_arg = self.run_dir.display().to_string();
        let (replay_url, learner_url) = (ports.replay_url(), ports.learner_url());
        let common = |spec: RoleSpec| spec.env("HWR_TOKEN", self.token);
        let role = |name: String, kind: RoleKind| {
            common(RoleSpec::restartable(
                name,
                self.hwr,
                ROLE_RESTART_BACKOFF,
                (self.restarts)(kind),
            ))
        };

        // Restarted on the same port; it restores its newest checkpoint and the log after it.
        let replay = role("replay-server".into(), RoleKind::ReplayServer)
            .on_clean_exit(CleanExit::Unexpected)
            .args(["replay-server", "--config", &cfg_arg])
            .args(["--listen", &ports.replay.to_string()])
            .args(["--metrics-listen", &ports.metrics.to_string()])
            .health_grpc(ports.replay, "");
        // Restarted with --resume: its newest checkpoint, weights versions above the last ones
        // published. Without checkpoints a restart would start training over, so then a crash
        // ends the run.
        let learner_spec = if cfg.learner.checkpoint_every > 0 {
            role("learner".into(), RoleKind::Learner)
                .on_clean_exit(CleanExit::Unexpected)
                .restart_args(["--resume"])
        } else {
            common(RoleSpec::critical("learner", self.hwr))
        };
        let mut learner = with_env(learner_spec, &crate::tuning::learner(cfg).env)
            .args(["learner", "--config", &cfg_arg, "--run-dir", &run_arg])
            .args([
                "--listen",
                &ports.learner.to_string(),
                "--replay",
                &replay_url,
            ])
            .args(["--connect-timeout", "30s"])
            .health_grpc(ports.learner, "");
        if self.resumed_at.is_some() {
            learner = learner.args(["--resume"]);
        }
        // Restarted, it continues the curve after its last line (and does not evaluate the
        // final weights twice).
        let mut last = vec![
            one_thread(role("evaluator".into(), RoleKind::Evaluator))
                .args(["evaluate", "--config", &cfg_arg, "--run-dir", &run_arg])
                .args(["--learner", &learner_url])
                .args(["--health-listen", &ports.evaluator_health.to_string()])
                .args(["--connect-timeout", "30s"])
                .health_grpc(ports.evaluator_health, "")
                .completes_run(),
        ];
        for (i, health) in ports.actor_health.iter().enumerate().take(cfg.actors) {
            let (summary, acks) = Self::actor_files(self.run_dir, i);
            let seed = crate::rundir::actor_seed(cfg.seed, i as u64, self.resumed_at);
            last.push(
                one_thread(role(format!("actor-{i}"), RoleKind::Actor))
                    .args(["actor", "--config", &cfg_arg, "--id", &i.to_string()])
                    .args(["--seed", &seed.to_string()])
                    .args(["--replay", &replay_url, "--learner", &learner_url])
                    .args(["--health-listen", &health.to_string()])
                    .args(["--connect-timeout", "30s"])
                    .args(["--summary-out", &summary.display().to_string()])
                    .args(["--acks-out", &acks.display().to_string()])
                    .args(["--run-dir", &run_arg])
                    .health_grpc(*health, ""),
            );
        }
        vec![vec![replay], vec![learner], last]
    }
}

/// Actors and the evaluator run one libtorch thread each unless the user chose otherwise, so
/// that N processes don't oversubscribe the cores (`hwr::tuning`).
fn one_thread(spec: RoleSpec) -> RoleSpec {
    with_env(spec, &crate::tuning::inference("actor").env)
}

/// A role's environment from its `hwr::tuning` plan.
fn with_env(spec: RoleSpec, env: &[(String, String)]) -> RoleSpec {
    env.iter().fold(spec, |spec, (k, v)| spec.env(k, v))
}

/// Moves a previous run folder aside to `<dir>.previous` (replacing an older one), so this
/// run's files are its own, and creates `dir`. Returns where the previous folder went.
pub fn fresh_run_dir(dir: &Path) -> std::io::Result<Option<PathBuf>> {
    let mut moved = None;
    if dir.exists() {
        let prev = PathBuf::from(format!("{}.previous", dir.display()));
        if prev.exists() {
            std::fs::remove_dir_all(&prev)?;
        }
        std::fs::rename(dir, &prev)?;
        moved = Some(prev);
    }
    std::fs::create_dir_all(dir)?;
    Ok(moved)
}

/// What the cluster saw of a run, beside its files.
pub struct Observed<'a> {
    pub wall_s: f64,
    /// Seconds from the start until every role was healthy, if they all were.
    pub startup_s: Option<f64>,
    /// The replay server's tables as last seen.
    pub tables: &'a [TableInfo],
    /// The learner's updates/s as last seen, used when the learner wrote no summary.
    pub updates_per_s: Option<f64>,
}

/// The run's totals (from the learner's and actors' summary files in `run_dir` and what was
/// observed) and the `cluster` section (from the supervisor's outcome).
pub fn accounts(
    run_dir: &Path,
    actors: usize,
    seen: &Observed<'_>,
    outcome: &RunOutcome,
) -> (RunTotals, ClusterSection) {
    let learner: Option<LearnerSummary> = read_json(&run_dir.join("learner").join("learner.json"));
    let actor_summaries: Vec<ActorSummary> = (0..actors)
        .filter_map(|i| read_json(&Plan::actor_files(run_dir, i).0))
        .collect();
    let mut totals = RunTotals::new(
        run_dir.to_path_buf(),
        seen.wall_s,
        learner,
        actor_summaries,
        seen.tables,
    );
    if totals.updates_per_s.is_none() {
        totals.updates_per_s = seen.updates_per_s;
    }
    let cluster = ClusterSection {
        startup_s: seen.startup_s,
        actors,
        ending: outcome.ending.to_string(),
        roles: outcome
            .roles
            .iter()
            .map(|r| RoleSummary {
                name: r.name.clone(),
                log: r.log.clone(),
                restarts: r.restarts,
                last_pid: r.last_pid,
                exit: r.exit.map(deploy::status_text),
            })
            .collect(),
    };
    (totals, cluster)
}

/// What a cluster's watcher saw last ([`watch`]).
#[derive(Default)]
pub struct Seen {
    pub status: Option<LearnerStatus>,
    pub tables: Vec<TableInfo>,
    pub all_healthy_at: Option<Instant>,
    /// Each role's current process id (from the supervisor).
    pub pids: Vec<(String, u32)>,
}

/// What [`watch`] polls and shows.
pub struct Watch {
    /// Draw a progress bar (a terminal), else log a line every 10 s.
    pub bar: bool,
    pub replay_url: String,
    pub learner_url: String,
    pub token: String,
    /// The learner's `total_updates`.
    pub target: u64,
    /// How many roles must be healthy before polling starts.
    pub roles: usize,
}

/// The rate of a growing count over about the last `span`: readings older than `span` are
/// dropped, but two are always kept.
pub struct RateWindow {
    span: Duration,
    points: VecDeque<(Instant, u64)>,
}

impl RateWindow {
    pub fn new(span: Duration) -> Self {
        RateWindow {
            span,
            points: VecDeque::new(),
        }
    }

    /// Adds a reading; the rate per second over the window, once there are two readings.
    pub fn push(&mut self, now: Instant, count: u64) -> Option<f64> {
        self.points.push_back((now, count));
        while self.points.len() > 2 && now - self.points[0].0 > self.span {
            self.points.pop_front();
        }
        let &(t0, c0) = self.points.front()?;
        (self.points.len() > 1)
            .then(|| count.saturating_sub(c0) as f64 / (now - t0).as_secs_f64().max(1e-9))
    }
}

/// Each role's current process id.
pub fn role_pids(s: &deploy::Snapshot) -> Vec<(String, u32)> {
    s.roles
        .iter()
        .filter_map(|r| Some((r.name.clone(), r.pid?)))
        .collect()
}

/// Watches a running cluster until the task is aborted: waits until every role is healthy,
/// then polls the learner's status and the replay server's tables once a second into `seen`,
/// and shows the progress line (a bar on a terminal, else a log line every 10 s).
pub async fn watch(
    w: Watch,
    mut snapshots: tokio::sync::watch::Receiver<deploy::Snapshot>,
    seen: Arc<Mutex<Seen>>,
) {
    let Watch {
        bar,
        replay_url,
        learner_url,
        token,
        target,
        roles: n_roles,
    } = w;
    let pb = bar.then(|| {
        let pb = indicatif::ProgressBar::new(target);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} {bar:30} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb.set_message("starting roles");
        pb
    });
    // Wait until every role is up, reporting start-up as it goes.
    loop {
        let (healthy, total) = {
            let s = snapshots.borrow_and_update();
            let healthy = s
                .roles
                .iter()
                .filter(|r| matches!(r.state, deploy::RoleState::Running))
                .count();
            (healthy, s.roles.len())
        };
        if let Some(pb) = &pb {
            pb.set_message(format!("starting roles: {healthy}/{n_roles} healthy"));
        }
        if healthy == n_roles && total == n_roles {
            break;
        }
        if snapshots.changed().await.is_err() {
            return;
        }
    }
    {
        let mut s = seen.lock().unwrap_or_else(|e| e.into_inner());
        s.all_healthy_at = Some(Instant::now());
        s.pids = role_pids(&snapshots.borrow());
    }
    tracing::info!("every role is healthy");

    let sec = transport::ClientSecurity {
        tls: None,
        token: transport::Secret::new(token).ok(),
    };
    let opts = transport::ConnectOptions {
        deadline: Duration::from_secs(10),
        request_timeout: Some(Duration::from_secs(5)),
        ..Default::default()
    };
    let Ok(replay) = transport::connect(transport::Target::url(&replay_url), &sec, opts).await
    else {
        tracing::warn!("progress: cannot reach the replay server");
        return;
    };
    let Ok(learner) = transport::connect(transport::Target::url(&learner_url), &sec, opts).await
    else {
        tracing::warn!("progress: cannot reach the learner");
        return;
    };
    let replay = ReplayClient::new(replay);
    let mut learner = LearnerClient::new(learner);
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    // Actors insert in batches (and wait on the rate limiter), so the rate is taken over the last
    // ~30 s, not the last tick.
    let mut window = RateWindow::new(Duration::from_secs(30));
    let mut rate = 0.0;
    let mut last_log = Instant::now();
    loop {
        tick.tick().await;
        let status = learner.status().await.ok();
        let tables = replay.info(None).await.ok();
        if let Some(t) = &tables {
            let real: u64 = t.iter().map(|t| t.inserted_real).sum();
            if let Some(r) = window.push(Instant::now(), real) {
                rate = r;
            }
        }
        let mut s = seen.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(st) = status {
            s.status = Some(st);
        }
        if let Some(t) = tables {
            s.tables = t;
        }
        s.pids = role_pids(&snapshots.borrow());
        let Some(st) = s.status.clone() else { continue };
        drop(s);
        let line = crate::system::progress_line(
            st.learner_step,
            target,
            rate,
            st.updates_per_s,
            st.latest_evaluation.as_ref(),
        );
        let line = if st.finished {
            format!("{line} | learner finished; final evaluation running")
        } else {
            line
        };
        match &pb {
            Some(pb) => {
                pb.set_position(st.learner_step);
                pb.set_message(line);
            }
            None if last_log.elapsed() >= Duration::from_secs(10) => {
                last_log = Instant::now();
                tracing::info!("{line}");
            }
            None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deploy::RoleKind as SupervisedKind;

    fn plan_with(
        checkpoint_every: u64,
        resumed_at: Option<u64>,
        f: impl FnOnce(Vec<Vec<RoleSpec>>, &Ports),
    ) {
        let mut cfg = ExperimentConfig {
            actors: 2,
            seed: 7,
            ..Default::default()
        };
        cfg.learner.checkpoint_every = checkpoint_every;
        let ports = Ports::free(cfg.actors).unwrap();
        let restarts = |k: RoleKind| match k {
            RoleKind::Actor => 9,
            _ => 3,
        };
        let plan = Plan {
            hwr: Path::new("/bin/hwr"),
            cfg: &cfg,
            cfg_path: Path::new("/runs/x/config.toml"),
            run_dir: Path::new("/runs/x"),
            token: "tok",
            ports: &ports,
            restarts: &restarts,
            resumed_at,
        };
        f(plan.stages(), &ports)
    }

    fn arg_after<'a>(spec: &'a RoleSpec, flag: &str) -> Option<&'a str> {
        let i = spec.args.iter().position(|a| a == flag)?;
        spec.args.get(i + 1).map(String::as_str)
    }

    #[test]
    fn three_stages_each_role_with_its_flags_restarts_and_token() {
        plan_with(1000, None, |stages, ports| {
            let names: Vec<Vec<&str>> = stages
                .iter()
                .map(|s| s.iter().map(|r| r.name.as_str()).collect())
                .collect();
            assert_eq!(
                names,
                [
                    vec!["replay-server"],
                    vec!["learner"],
                    vec!["evaluator", "actor-0", "actor-1"]
                ]
            );
            for spec in stages.iter().flatten() {
                assert!(
                    spec.env.contains(&("HWR_TOKEN".into(), "tok".into())),
                    "{}",
                    spec.name
                );
                assert!(spec.health.is_some(), "{} is waited on", spec.name);
                assert_eq!(arg_after(spec, "--config"), Some("/runs/x/config.toml"));
            }
            let replay = &stages[0][0];
            assert_eq!(
                arg_after(replay, "--listen"),
                Some(&*ports.replay.to_string())
            );
            let learner = &stages[1][0];
            assert_eq!(
                learner.restart_args,
                ["--resume"],
                "a restarted learner resumes"
            );
            assert!(
                !learner.args.contains(&"--resume".to_string()),
                "a fresh run starts afresh"
            );
            assert!(matches!(
                learner.kind,
                SupervisedKind::Restartable {
                    max_restarts: 3,
                    ..
                }
            ));
            let actor1 = &stages[2][2];
            assert!(matches!(
                actor1.kind,
                SupervisedKind::Restartable {
                    max_restarts: 9,
                    ..
                }
            ));
            let seed = crate::rundir::actor_seed(7, 1, None).to_string();
            assert_eq!(arg_after(actor1, "--seed"), Some(&*seed));
            assert_eq!(
                arg_after(actor1, "--acks-out"),
                Some("/runs/x/actors/actor-1.acks")
            );
            assert_eq!(
                arg_after(actor1, "--health-listen"),
                Some(&*ports.actor_health[1].to_string())
            );
        });
    }

    #[test]
    fn a_resumed_run_resumes_the_learner_and_reseeds_actors() {
        plan_with(1000, Some(5000), |stages, _| {
            let learner = &stages[1][0];
            assert!(learner.args.contains(&"--resume".to_string()));
            let seed = crate::rundir::actor_seed(7, 0, Some(5000)).to_string();
            assert_eq!(arg_after(&stages[2][1], "--seed"), Some(&*seed));
        });
    }

    #[test]
    fn without_learner_checkpoints_a_learner_crash_ends_the_run() {
        plan_with(0, None, |stages, _| {
            assert!(matches!(stages[1][0].kind, SupervisedKind::Critical));
        });
    }

    #[test]
    fn role_kinds_parse_and_others_are_named_in_the_error() {
        assert_eq!("learner".parse::<RoleKind>(), Ok(RoleKind::Learner));
        assert_eq!(" actor".parse::<RoleKind>(), Ok(RoleKind::Actor));
        let e = "leaner".parse::<RoleKind>().unwrap_err();
        assert!(
            e.contains("\"leaner\"") && e.contains("replay-server"),
            "{e}"
        );
    }

    #[test]
    fn the_rate_is_taken_over_the_window() {
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        let mut w = RateWindow::new(Duration::from_secs(30));
        assert_eq!(w.push(at(0), 0), None, "one reading has no rate");
        assert_eq!(w.push(at(10), 100), Some(10.0));
        assert_eq!(w.push(at(20), 300), Some(15.0));
        // At 50 s the readings from 0 and 10 s are older than the window: it spans 20 → 50 s.
        assert_eq!(w.push(at(50), 900), Some(20.0));
        assert_eq!(
            w.push(at(50), 800),
            Some(500.0 / 30.0),
            "rates from the window's start"
        );
        assert_eq!(
            w.push(at(200), 100),
            Some(0.0),
            "a count that went back is no negative rate"
        );
    }

    #[test]
    fn a_previous_run_folder_is_moved_aside() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        assert_eq!(fresh_run_dir(&dir).unwrap(), None);
        crate::files::write_bytes(&dir.join("old.txt"), b"1").unwrap();
        let prev = fresh_run_dir(&dir).unwrap().unwrap();
        assert!(prev.join("old.txt").is_file());
        assert!(dir.is_dir() && !dir.join("old.txt").exists());
    }
}
