//! The measurement behind `hwr bench system`: the whole system's updates and env steps per
//! second over a fixed window after the warm-up, and each role's CPU share from `/proc`.
//!
//! Layout:
//! - [`Sample`]: what a running system shows at one moment (learner step, replay counters, CPU
//!   seconds per role); the CLI takes them from the cluster's gRPC polls or, in process, from the
//!   learner state and the replay server directly.
//! - [`measure`]: waits for the warm-up gate (the replay table holds `min_size_to_sample`
//!   transitions and the learner has updated, i.e. the rate limiter is in force), then a settle
//!   time, then takes the window; [`Window`] is the difference of its two ends.
//! - `/proc` readers: [`process_cpu_s`], [`threads_cpu_s`], [`MachineCpu`], [`load_average`];
//!   the CPU groups of the table: [`role_group`] (cluster processes), [`thread_group`] (threads
//!   of the in-process system).
//! - [`LearnerBenchFigure`]: the learner bench's figure, read from `hwr bench learner --json`.
//! - [`cluster_window`], [`in_process_window`] (`bench_system/systems.rs`): the two systems,
//!   started, measured with [`measure`] and stopped.
//!
//! Nothing here changes the system: the rate limiter, batch and networks are the config's.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::peer::PeerReport;
use system::tuning::RolePlan;

mod systems;
pub use systems::{cluster_window, in_process_window};

/// What a running system shows at one moment.
#[derive(Clone, Debug, Default)]
pub struct Sample {
    pub learner_step: u64,
    /// Real (not hindsight) transitions inserted: env steps.
    pub inserted_real: u64,
    /// Transitions sampled (batch × updates, plus batches prefetched but not yet used).
    pub sampled: u64,
    /// Transitions held by the learner's table.
    pub table_size: u64,
    /// CPU seconds (user + system) so far, per role.
    pub cpu_s: BTreeMap<String, f64>,
    pub machine: Option<MachineCpu>,
}

impl Sample {
    /// A sample from the replay server's tables (`table` is the learner's) and the CPU seconds
    /// per group; the machine's CPU counters are read now.
    pub fn from_tables(
        learner_step: u64,
        tables: &[proto::replay::TableInfo],
        table: &str,
        cpu_s: BTreeMap<String, f64>,
    ) -> Sample {
        Sample {
            learner_step,
            inserted_real: tables.iter().map(|t| t.inserted_real).sum(),
            sampled: tables.iter().map(|t| t.sampled).sum(),
            table_size: tables
                .iter()
                .find(|t| t.name == table)
                .map_or(0, |t| t.size),
            cpu_s,
            machine: MachineCpu::read(),
        }
    }
}

/// The CPU group of a cluster role: the actors together, every other role by its name.
pub fn role_group(role: &str) -> String {
    if role.starts_with("actor-") {
        "actors".into()
    } else {
        role.into()
    }
}

/// The CPU group of a thread of the in-process system, by the thread's name.
pub fn thread_group(thread: &str) -> &'static str {
    match thread {
        system::tuning::LEARNER_UPDATE_THREAD => "learner (update thread)",
        actor::runtime::CORE_THREAD_NAME => "actors (env threads)",
        n if n.starts_with("tokio-runtime") => "tokio workers (replay, gRPC, evaluator)",
        _ => "other threads",
    }
}

/// The learner bench's figure, run beside the system in the same invocation.
#[derive(Clone, Debug, Serialize)]
pub struct LearnerBenchFigure {
    pub updates_per_s: f64,
    pub updates_per_s_min: f64,
    pub updates_per_s_max: f64,
    pub threads: i64,
    pub precision: String,
    pub batch: i64,
    /// The environment it ran with (the learner role's).
    pub env: Vec<(String, String)>,
}

impl LearnerBenchFigure {
    /// Reads what `hwr bench learner --json` printed; only `updates_per_s` is required.
    pub fn from_json(stdout: &[u8], env: Vec<(String, String)>) -> Result<Self, String> {
        let v: serde_json::Value = serde_json::from_slice(stdout)
            .map_err(|e| format!("reading hwr bench learner's JSON: {e}"))?;
        let num = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
        let int = |k: &str| v.get(k).and_then(serde_json::Value::as_i64).unwrap_or(0);
        Ok(LearnerBenchFigure {
            updates_per_s: num("updates_per_s")
                .ok_or("hwr bench learner's JSON has no updates_per_s")?,
            updates_per_s_min: num("updates_per_s_min").unwrap_or(f64::NAN),
            updates_per_s_max: num("updates_per_s_max").unwrap_or(f64::NAN),
            threads: int("threads"),
            precision: v
                .get("precision")
                .and_then(serde_json::Value::as_str)
                .unwrap_or("?")
                .to_string(),
            batch: int("batch"),
            env,
        })
    }
}

#[derive(Debug, Serialize)]
/// What `hwr bench system` reports (`--json`), and as text (`Display`).
pub struct SystemReport {
    /// "cluster" or "in-process".
    pub mode: &'static str,
    pub config: PathBuf,
    pub name: String,
    pub actors: usize,
    pub hidden: Vec<usize>,
    pub batch: usize,
    pub samples_per_insert: f64,
    pub min_size_to_sample: u64,
    /// What the learner ran with.
    pub learner: RolePlan,
    #[serde(flatten)]
    pub window: Window,
    pub minutes_for_800k_updates: f64,
    /// The config's learner.total_updates at this rate.
    pub minutes_for_config_updates: f64,
    pub learner_bench: Option<LearnerBenchFigure>,
    /// Why there is no learner bench figure, if it failed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub learner_bench_error: Option<String>,
    /// System updates/s over the learner bench's.
    pub system_vs_learner_bench: Option<f64>,
    /// stable-baselines3 end to end (absent with --no-peer).
    pub peer: Option<PeerReport>,
    pub speedup_vs_peer: Option<f64>,
    pub load_average_before: Option<[f64; 3]>,
    pub load_average_after_window: Option<[f64; 3]>,
    pub cores: usize,
}

impl std::fmt::Display for SystemReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let o = self;
        let w = &o.window;
        writeln!(
            f,
            "system ({}): {:.1} updates/s, {:.1} env steps/s ({:.3} updates per env step) over {:.0} s after a {:.0} s warm-up; {} actors, nets {:?}, batch {}",
            o.mode,
            w.updates_per_s,
            w.env_steps_per_s,
            w.updates_per_env_step,
            w.seconds,
            w.warmup_s,
            o.actors,
            o.hidden,
            o.batch
        )?;
        writeln!(
            f,
            "800k updates would take {:.0} min ({:.1} h); this config's {} updates {:.0} min",
            o.minutes_for_800k_updates,
            o.minutes_for_800k_updates / 60.0,
            (o.minutes_for_config_updates * 60.0 * w.updates_per_s).round(),
            o.minutes_for_config_updates
        )?;
        match (&o.learner_bench, o.system_vs_learner_bench) {
            (Some(l), Some(r)) => writeln!(
                f,
                "learner bench, same run: {:.1} updates/s ({:.0}–{:.0}; {} on {} threads); system / learner bench = {r:.2}",
                l.updates_per_s, l.updates_per_s_min, l.updates_per_s_max, l.precision, l.threads
            ),
            _ => match &o.learner_bench_error {
                Some(e) => writeln!(f, "learner bench: failed: {e}"),
                None => writeln!(f, "learner bench: skipped"),
            },
        }?;
        match (&o.peer, o.speedup_vs_peer) {
            (Some(p), Some(x)) => {
                writeln!(f, "peer, end to end: {}; ours is {x:.2}x", p.describe())
            }
            (Some(p), None) => writeln!(f, "peer, end to end: {}", p.describe()),
            (None, _) => writeln!(f, "peer: skipped"),
        }?;
        let cpu: Vec<String> = w
            .cpu
            .iter()
            .map(|r| format!("{} {:.2}", r.role, r.cores))
            .collect();
        writeln!(f, "CPU (cores): {}", cpu.join(", "))?;
        if let Some(m) = w.machine_busy_cores {
            let per: Vec<String> = w
                .per_cpu_busy
                .iter()
                .map(|b| format!("{:.0}%", b * 100.0))
                .collect();
            writeln!(
                f,
                "machine: {m:.2} of {} cores busy (per CPU {}), {:.2} of them outside this system",
                o.cores,
                per.join(" "),
                w.other_busy_cores.unwrap_or(0.0)
            )?;
        }
        if let (Some(a), Some(b)) = (o.load_average_before, o.load_average_after_window) {
            writeln!(
                f,
                "load average (1/5/15 min): {:.2} {:.2} {:.2} before, {:.2} {:.2} {:.2} after the window",
                a[0], a[1], a[2], b[0], b[1], b[2]
            )?;
        }
        Ok(())
    }
}

/// How the window is taken.
#[derive(Clone, Debug)]
pub struct WindowSpec {
    /// The rate limiter's `min_size_to_sample` of the learner's table.
    pub min_size_to_sample: u64,
    /// Time after the gate before the window opens (start-up transients, the limiter's slack).
    pub settle: Duration,
    /// The window's length.
    pub duration: Duration,
    /// How often the system is looked at while waiting.
    pub poll: Duration,
    /// Give up if the gate is not reached within this time.
    pub max_wait: Duration,
}

/// Why no window was measured.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(
        "the warm-up did not end within {waited_s:.0} s: the table holds {size} of the \
         {min_size_to_sample} transitions min_size_to_sample needs, learner step {step}"
    )]
    WarmupTimeout {
        waited_s: f64,
        size: u64,
        min_size_to_sample: u64,
        step: u64,
    },
    #[error("the system stopped during the measurement: {0}")]
    Stopped(String),
}

/// One role's CPU use over the window, in cores (1.0 = one CPU busy all the time).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RoleCpu {
    pub role: String,
    pub cores: f64,
}

/// The measured window.
#[derive(Clone, Debug, Serialize)]
pub struct Window {
    /// From the start of `measure` to the gate (warm-up: start-up plus filling
    /// `min_size_to_sample`).
    pub warmup_s: f64,
    pub seconds: f64,
    pub updates: u64,
    pub env_steps: u64,
    pub updates_per_s: f64,
    pub env_steps_per_s: f64,
    /// Updates per real env step in the window: what the rate limiter held (1 for the report's
    /// samples_per_insert = batch; slack lets it drift a little).
    pub updates_per_env_step: f64,
    /// Per role, largest first.
    pub cpu: Vec<RoleCpu>,
    /// Busy cores of the whole machine (all processes, ours and others'), if /proc/stat exists.
    pub machine_busy_cores: Option<f64>,
    /// Busy share of each CPU, in /proc/stat order.
    pub per_cpu_busy: Vec<f64>,
    /// Busy cores not accounted for by the roles: other processes on the machine.
    pub other_busy_cores: Option<f64>,
}

impl Window {
    /// The window between two samples taken `seconds` apart.
    pub fn between(a: &Sample, b: &Sample, seconds: f64, warmup_s: f64) -> Window {
        let s = seconds.max(1e-9);
        let updates = b.learner_step.saturating_sub(a.learner_step);
        let env_steps = b.inserted_real.saturating_sub(a.inserted_real);
        let mut cpu: Vec<RoleCpu> = b
            .cpu_s
            .iter()
            .map(|(role, &t1)| {
                let t0 = a.cpu_s.get(role).copied().unwrap_or(0.0);
                RoleCpu {
                    role: role.clone(),
                    cores: ((t1 - t0) / s).max(0.0),
                }
            })
            .collect();
        cpu.sort_by(|x, y| y.cores.total_cmp(&x.cores).then(x.role.cmp(&y.role)));
        let (machine_busy_cores, per_cpu_busy) = match (&a.machine, &b.machine) {
            (Some(m0), Some(m1)) => m1.busy_since(m0),
            _ => (None, Vec::new()),
        };
        let ours: f64 = cpu.iter().map(|r| r.cores).sum();
        Window {
            warmup_s,
            seconds,
            updates,
            env_steps,
            updates_per_s: updates as f64 / s,
            env_steps_per_s: env_steps as f64 / s,
            updates_per_env_step: updates as f64 / (env_steps.max(1)) as f64,
            cpu,
            other_busy_cores: machine_busy_cores.map(|m| (m - ours).max(0.0)),
            machine_busy_cores,
            per_cpu_busy,
        }
    }
}

/// Waits for the gate, settles, then measures one window. `sample` returns `Ok(None)` while the
/// system is not up yet and `Err` when it has died.
pub fn measure(
    spec: &WindowSpec,
    mut sample: impl FnMut() -> Result<Option<Sample>, String>,
) -> Result<Window, BenchError> {
    let started = Instant::now();
    let mut last = Sample::default();
    let gate_at = loop {
        if let Some(s) = sample().map_err(BenchError::Stopped)? {
            if s.table_size >= spec.min_size_to_sample && s.learner_step > 0 {
                break Instant::now();
            }
            last = s;
        }
        if started.elapsed() > spec.max_wait {
            return Err(BenchError::WarmupTimeout {
                waited_s: started.elapsed().as_secs_f64(),
                size: last.table_size,
                min_size_to_sample: spec.min_size_to_sample,
                step: last.learner_step,
            });
        }
        std::thread::sleep(spec.poll);
    };
    let warmup_s = (gate_at - started).as_secs_f64();
    wait_alive(spec.settle, spec.poll, &mut sample)?;
    let (t0, a) = take(&mut sample)?;
    wait_alive(spec.duration, spec.poll, &mut sample)?;
    let (t1, b) = take(&mut sample)?;
    Ok(Window::between(&a, &b, (t1 - t0).as_secs_f64(), warmup_s))
}

/// One sample that must exist (the system is up by now), with the moment it was taken.
fn take(
    sample: &mut impl FnMut() -> Result<Option<Sample>, String>,
) -> Result<(Instant, Sample), BenchError> {
    let t = Instant::now();
    match sample().map_err(BenchError::Stopped)? {
        Some(s) => Ok((t, s)),
        None => Err(BenchError::Stopped("the system stopped answering".into())),
    }
}

/// Sleeps `total` in steps of `poll`, checking that the system is still alive.
fn wait_alive(
    total: Duration,
    poll: Duration,
    sample: &mut impl FnMut() -> Result<Option<Sample>, String>,
) -> Result<(), BenchError> {
    let until = Instant::now() + total;
    // Looking costs CPU (gRPC calls, /proc reads); inside the window look only every few seconds.
    let step = poll.max(Duration::from_secs(2)).min(total.max(poll));
    while Instant::now() < until {
        std::thread::sleep(step.min(until.saturating_duration_since(Instant::now())));
        sample().map_err(BenchError::Stopped)?;
    }
    Ok(())
}

/// Clock ticks per second of the `/proc` time fields.
fn ticks_per_s() -> f64 {
    // SAFETY: sysconf only reads a system constant.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 { t as f64 } else { 100.0 }
}

/// utime + stime in seconds from the text of a `/proc/.../stat` file (the command name may hold
/// spaces and parentheses, so fields are counted after its last `)`).
fn stat_cpu_s(stat: &str) -> Option<f64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // After the name: state (field 3) … utime (14), stime (15).
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    Some((utime + stime) / ticks_per_s())
}

/// CPU seconds a process has used (all its threads), or `None` if it is gone.
pub fn process_cpu_s(pid: u32) -> Option<f64> {
    stat_cpu_s(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)
}

/// CPU seconds of a process's live threads, summed per thread name (`comm`).
pub fn threads_cpu_s(pid: u32) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for task in dir.flatten() {
        let p = task.path();
        let (Ok(comm), Ok(stat)) = (
            std::fs::read_to_string(p.join("comm")),
            std::fs::read_to_string(p.join("stat")),
        ) else {
            continue;
        };
        if let Some(s) = stat_cpu_s(&stat) {
            *out.entry(comm.trim_end().to_string()).or_insert(0.0) += s;
        }
    }
    out
}

/// Busy and total ticks of each CPU, from `/proc/stat`.
#[derive(Clone, Debug, Default)]
pub struct MachineCpu {
    /// (busy, total) per CPU.
    pub per_cpu: Vec<(u64, u64)>,
}

impl MachineCpu {
    pub fn read() -> Option<MachineCpu> {
        Self::parse(&std::fs::read_to_string("/proc/stat").ok()?)
    }

    fn parse(text: &str) -> Option<MachineCpu> {
        let per_cpu: Vec<(u64, u64)> = text
            .lines()
            .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
            .filter_map(|l| {
                let v: Vec<u64> = l
                    .split_whitespace()
                    .skip(1)
                    .filter_map(|x| x.parse().ok())
                    .collect();
                // user nice system idle iowait irq softirq steal (guest time is inside user).
                let total: u64 = v.iter().take(8).sum();
                let idle = v.get(3)? + v.get(4).copied().unwrap_or(0);
                Some((total.saturating_sub(idle), total))
            })
            .collect();
        (!per_cpu.is_empty()).then_some(MachineCpu { per_cpu })
    }

    /// Busy cores of the whole machine since `earlier`, and each CPU's busy share.
    fn busy_since(&self, earlier: &MachineCpu) -> (Option<f64>, Vec<f64>) {
        if self.per_cpu.len() != earlier.per_cpu.len() {
            return (None, Vec::new());
        }
        let shares: Vec<f64> = self
            .per_cpu
            .iter()
            .zip(&earlier.per_cpu)
            .map(|(&(b1, t1), &(b0, t0))| {
                let dt = t1.saturating_sub(t0);
                if dt == 0 {
                    0.0
                } else {
                    b1.saturating_sub(b0) as f64 / dt as f64
                }
            })
            .collect();
        (Some(shares.iter().sum()), shares)
    }
}

/// The 1, 5 and 15 minute load averages.
pub fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = text
        .split_whitespace()
        .take(3)
        .filter_map(|x| x.parse().ok())
        .collect();
    Some([*v.first()?, *v.get(1)?, *v.get(2)?])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_reads_as_text() {
        let a = Sample {
            table_size: 10,
            ..Default::default()
        };
        let b = Sample {
            learner_step: 4000,
            inserted_real: 4000,
            sampled: 4000 * 256,
            table_size: 4010,
            ..Default::default()
        };
        let window = Window::between(&a, &b, 100.0, 30.0);
        let r = SystemReport {
            mode: "cluster",
            config: "c.toml".into(),
            name: "x".into(),
            actors: 2,
            hidden: vec![400, 300],
            batch: 256,
            samples_per_insert: 256.0,
            min_size_to_sample: 10_000,
            learner: system::tuning::learner(&system::ExperimentConfig::default()),
            minutes_for_800k_updates: 800_000.0 / window.updates_per_s / 60.0,
            minutes_for_config_updates: 1.0,
            window,
            learner_bench: None,
            learner_bench_error: Some("boom".into()),
            system_vs_learner_bench: None,
            peer: None,
            speedup_vs_peer: None,
            load_average_before: None,
            load_average_after_window: None,
            cores: 2,
        };
        let text = r.to_string();
        for want in [
            "system (cluster): 40.0 updates/s, 40.0 env steps/s",
            "800k updates would take 333 min (5.6 h)",
            "learner bench: failed: boom",
            "peer: skipped",
        ] {
            assert!(text.contains(want), "{want:?} missing from:\n{text}");
        }
        assert!(
            serde_json::to_value(&r).unwrap()["updates_per_s"].is_number(),
            "the window is flat"
        );
    }

    #[test]
    fn samples_groups_and_the_learner_bench_figure() {
        let table = |name: &str, size, inserted_real, sampled| proto::replay::TableInfo {
            name: name.into(),
            size,
            inserted_real,
            sampled,
            ..Default::default()
        };
        let s = Sample::from_tables(
            7,
            &[table("a", 5, 10, 100), table("b", 3, 1, 2)],
            "b",
            BTreeMap::new(),
        );
        assert_eq!(
            (s.learner_step, s.inserted_real, s.sampled, s.table_size),
            (7, 11, 102, 3)
        );
        assert_eq!(
            Sample::from_tables(0, &[], "b", BTreeMap::new()).table_size,
            0
        );

        assert_eq!(role_group("actor-12"), "actors");
        assert_eq!(role_group("learner"), "learner");
        assert_eq!(
            thread_group(system::tuning::LEARNER_UPDATE_THREAD),
            "learner (update thread)"
        );
        assert_eq!(
            thread_group("tokio-runtime-worker"),
            "tokio workers (replay, gRPC, evaluator)"
        );
        assert_eq!(thread_group("hwr"), "other threads");

        let env = vec![("OMP_NUM_THREADS".to_string(), "1".to_string())];
        let f = LearnerBenchFigure::from_json(
            br#"{"updates_per_s": 41.5, "threads": 1, "precision": "f32", "batch": 256}"#,
            env.clone(),
        )
        .unwrap();
        assert_eq!((f.updates_per_s, f.threads, f.batch), (41.5, 1, 256));
        assert_eq!(f.precision, "f32");
        assert!(f.updates_per_s_min.is_nan());
        assert_eq!(f.env, env);
        let e = LearnerBenchFigure::from_json(br#"{"threads": 1}"#, vec![]).unwrap_err();
        assert!(e.contains("updates_per_s"), "{e}");
        assert!(LearnerBenchFigure::from_json(b"not json", vec![]).is_err());
    }

    #[test]
    fn stat_fields_are_read_after_the_name() {
        // A name with a space and a parenthesis, as /proc allows; utime 250, stime 50 ticks.
        let line = "42 (a b) c) S 1 42 42 0 -1 4194560 100 0 0 0 250 50 0 0 20 0 3 0 1000 1 1";
        let s = stat_cpu_s(line).unwrap();
        assert!((s - 300.0 / ticks_per_s()).abs() < 1e-9, "{s}");
        assert_eq!(stat_cpu_s("garbage"), None);
        // This process is alive and has used some CPU.
        assert!(process_cpu_s(std::process::id()).is_some());
        assert!(!threads_cpu_s(std::process::id()).is_empty());
        assert_eq!(process_cpu_s(u32::MAX), None);
    }

    #[test]
    fn machine_busy_is_the_difference_of_two_readings() {
        let a = MachineCpu::parse("cpu 9 9 9 9\ncpu0 10 0 10 80 0 0 0 0 0 0\ncpu1 0 0 0 100 0\n");
        let b = MachineCpu::parse("cpu 9 9 9 9\ncpu0 40 0 20 140 0 0 0 0 0 0\ncpu1 50 0 0 150 0\n");
        let (a, b) = (a.unwrap(), b.unwrap());
        let (cores, shares) = b.busy_since(&a);
        // cpu0: 40 busy of 100 ticks; cpu1: 50 of 100.
        assert_eq!(shares, vec![0.4, 0.5]);
        assert!((cores.unwrap() - 0.9).abs() < 1e-12);
        assert!(MachineCpu::parse("nothing here").is_none());
    }

    #[test]
    fn a_window_is_the_difference_of_its_ends() {
        let a = Sample {
            learner_step: 100,
            inserted_real: 1000,
            cpu_s: BTreeMap::from([("learner".into(), 5.0), ("actor-0".into(), 1.0)]),
            ..Default::default()
        };
        let b = Sample {
            learner_step: 400,
            inserted_real: 1300,
            cpu_s: BTreeMap::from([("learner".into(), 6.8), ("actor-0".into(), 1.2)]),
            ..Default::default()
        };
        let w = Window::between(&a, &b, 2.0, 7.0);
        assert_eq!((w.updates, w.env_steps), (300, 300));
        assert!((w.updates_per_s - 150.0).abs() < 1e-9);
        assert!((w.updates_per_env_step - 1.0).abs() < 1e-9);
        assert_eq!(w.cpu[0].role, "learner");
        assert!((w.cpu[0].cores - 0.9).abs() < 1e-9);
        assert!((w.cpu[1].cores - 0.1).abs() < 1e-9);
        assert_eq!(w.machine_busy_cores, None);
    }

    /// A fake system: not up for two looks, then warming up, then updating at a steady pace.
    #[test]
    fn measure_waits_for_the_gate_and_counts_only_after_it() {
        let t0 = Instant::now();
        let mut looks = 0;
        let spec = WindowSpec {
            min_size_to_sample: 500,
            settle: Duration::from_millis(50),
            duration: Duration::from_millis(200),
            poll: Duration::from_millis(10),
            max_wait: Duration::from_secs(5),
        };
        let w = measure(&spec, || {
            looks += 1;
            if looks <= 2 {
                return Ok(None);
            }
            // 1000 transitions/s arrive; the learner starts at 500 stored, 1 update per step.
            let ms = t0.elapsed().as_millis() as u64;
            let size = ms;
            Ok(Some(Sample {
                table_size: size,
                inserted_real: size,
                learner_step: size.saturating_sub(500),
                ..Default::default()
            }))
        })
        .unwrap();
        assert!(w.warmup_s >= 0.45, "gate at {} s", w.warmup_s);
        assert!(w.seconds >= 0.2);
        assert!(w.updates > 0 && w.updates <= w.env_steps + 5, "{w:?}");

        // A system that never warms up is reported, not waited on forever.
        let short = WindowSpec {
            max_wait: Duration::from_millis(50),
            ..spec.clone()
        };
        let e = measure(&short, || {
            Ok(Some(Sample {
                table_size: 3,
                ..Default::default()
            }))
        })
        .unwrap_err();
        assert!(
            matches!(e, BenchError::WarmupTimeout { size: 3, .. }),
            "{e}"
        );
        // A system that dies mid-window is an error.
        let mut n = 0;
        let e = measure(&spec, || {
            n += 1;
            if n > 3 {
                return Err("learner exited".into());
            }
            Ok(Some(Sample {
                table_size: 1000,
                learner_step: 1,
                ..Default::default()
            }))
        })
        .unwrap_err();
        assert!(e.to_string().contains("learner exited"), "{e}");
    }
}
