//! The stable-baselines3 peer of `hwr bench learner` and `hwr bench system`: SB3's DDPG with the
//! report's networks and batch, measured on this machine in the same run as ours, where a Python
//! with stable-baselines3 is at hand (`scripts/sb3_peer.py`, embedded in the binary and fed to
//! the interpreter on stdin).
//!
//! Which Python: `--peer-python`, else `$HWR_SB3_PYTHON`, else `python3`. Without
//! stable-baselines3 (or without Python) the report says so and why; nothing fails.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// The peer's script (see its docstring for what it measures).
pub const SCRIPT: &str = include_str!("../../scripts/sb3_peer.py");

/// The environment variable naming the Python to use.
pub const PYTHON_ENV: &str = "HWR_SB3_PYTHON";

/// What the peer measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PeerMode {
    /// `DDPG.train` on a filled replay buffer: the peer of `hwr bench learner`.
    Learner,
    /// `DDPG.learn` end to end, one update per env step, after the warm-up.
    System,
}

impl PeerMode {
    fn arg(self) -> &'static str {
        match self {
            PeerMode::Learner => "learner",
            PeerMode::System => "system",
        }
    }
}

/// The peer's figure, or why there is none.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PeerReport {
    pub available: bool,
    /// The interpreter used.
    #[serde(default)]
    pub python: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub updates_per_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_steps_per_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sb3_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torch_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hidden: Option<Vec<i64>>,
}

impl PeerReport {
    fn unavailable(python: &Path, reason: impl Into<String>) -> PeerReport {
        PeerReport {
            available: false,
            python: python.display().to_string(),
            reason: Some(reason.into()),
            ..Default::default()
        }
    }

    /// One line for text output: the figure, or why there is none.
    pub fn describe(&self) -> String {
        match (self.available, self.updates_per_s) {
            (true, Some(u)) => format!(
                "{u:.0} updates/s (stable-baselines3 {} DDPG, torch {}, {} threads, batch {}, nets {:?}; {})",
                self.sb3_version.as_deref().unwrap_or("?"),
                self.torch_version.as_deref().unwrap_or("?"),
                self.threads.unwrap_or(0),
                self.batch.unwrap_or(0),
                self.hidden.as_deref().unwrap_or(&[]),
                self.python
            ),
            _ => format!(
                "not available ({}: {}); point --peer-python or ${PYTHON_ENV} at a Python with stable-baselines3",
                self.python,
                self.reason.as_deref().unwrap_or("no figure")
            ),
        }
    }
}

/// The interpreter to run the peer with: the flag, else `$HWR_SB3_PYTHON`, else `python3`.
pub fn python(flag: Option<&Path>) -> PathBuf {
    flag.map(Path::to_path_buf)
        .or_else(|| std::env::var_os(PYTHON_ENV).map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"))
}

/// What to run.
#[derive(Clone, Debug)]
pub struct PeerSpec {
    pub mode: PeerMode,
    /// Measurement time (the system mode adds its warm-up; the learner mode splits it in rounds).
    pub seconds: f64,
    /// torch threads; `None` = torch's default.
    pub threads: Option<i32>,
    pub batch: usize,
    pub hidden: Vec<usize>,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Env steps before learning starts (system mode).
    pub learning_starts: u64,
}

/// Runs the peer with `python`. Never fails: a missing interpreter, a missing package, a crash
/// or a time-out comes back as `available: false` with the reason.
pub fn run(python: &Path, spec: &PeerSpec) -> PeerReport {
    let hidden: Vec<String> = spec.hidden.iter().map(|h| h.to_string()).collect();
    let mut cmd = Command::new(python);
    cmd.arg("-")
        .args(["--mode", spec.mode.arg()])
        .args(["--seconds", &spec.seconds.to_string()])
        .args(["--threads", &spec.threads.unwrap_or(0).to_string()])
        .args(["--batch", &spec.batch.to_string()])
        .args(["--hidden", &hidden.join(",")])
        .args(["--obs-dim", &spec.obs_dim.to_string()])
        .args(["--act-dim", &spec.act_dim.to_string()])
        .args(["--learning-starts", &spec.learning_starts.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = match cmd.spawn() {
        Ok(c) => c,
        Err(e) => return PeerReport::unavailable(python, format!("cannot run it: {e}")),
    };
    if let Some(mut stdin) = child.stdin.take()
        && let Err(e) = stdin.write_all(SCRIPT.as_bytes())
    {
        let _ = child.kill();
        let _ = child.wait();
        return PeerReport::unavailable(python, format!("writing the script to it: {e}"));
    }
    // Readers on their own threads, so a full pipe cannot stall the child.
    let read = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut s = String::new();
            if let Some(mut r) = r {
                let _ = r.read_to_string(&mut s);
            }
            s
        })
    };
    let out = read(
        child
            .stdout
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    let err = read(
        child
            .stderr
            .take()
            .map(|r| Box::new(r) as Box<dyn Read + Send>),
    );
    // Start-up (imports, the learner mode's buffer fill, the system mode's warm-up) on top.
    let deadline = Instant::now() + Duration::from_secs_f64(spec.seconds * 3.0 + 300.0);
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break Ok(s),
            Ok(None) if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                break Err("timed out".to_string());
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => break Err(e.to_string()),
        }
    };
    let (stdout, stderr) = (
        out.join().unwrap_or_default(),
        err.join().unwrap_or_default(),
    );
    match status {
        Err(e) => PeerReport::unavailable(python, e),
        Ok(s) if !s.success() => {
            let tail: String = stderr.lines().rev().take(3).collect::<Vec<_>>().join(" | ");
            PeerReport::unavailable(python, format!("the peer failed ({s}): {tail}"))
        }
        Ok(_) => parse(python, &stdout),
    }
}

/// The report from the script's stdout (its last line is one JSON object).
fn parse(python: &Path, stdout: &str) -> PeerReport {
    let line = stdout
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("");
    match serde_json::from_str::<PeerReport>(line) {
        Ok(mut r) => {
            r.python = python.display().to_string();
            if r.available && r.updates_per_s.is_none() {
                return PeerReport::unavailable(python, "the peer printed no updates_per_s");
            }
            r
        }
        Err(e) => PeerReport::unavailable(python, format!("unreadable output {line:?}: {e}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_interpreter_or_package_is_reported_not_fatal() {
        let spec = PeerSpec {
            mode: PeerMode::Learner,
            seconds: 1.0,
            threads: Some(1),
            batch: 8,
            hidden: vec![4],
            obs_dim: 20,
            act_dim: 2,
            learning_starts: 10,
        };
        let r = run(Path::new("/nonexistent/python-for-hwr"), &spec);
        assert!(!r.available);
        assert!(
            r.reason.as_deref().unwrap_or("").contains("cannot run"),
            "{r:?}"
        );
        assert!(r.describe().contains("not available"));

        let r = parse(
            Path::new("py"),
            "noise\n{\"available\": false, \"reason\": \"No module named 'stable_baselines3'\"}\n",
        );
        assert!(!r.available);
        assert!(r.describe().contains("stable_baselines3"));
        let r = parse(
            Path::new("py"),
            "{\"available\": true, \"updates_per_s\": 97.5, \"threads\": 2}",
        );
        assert!(r.available);
        assert_eq!(r.updates_per_s, Some(97.5));
        assert!(!parse(Path::new("py"), "not json").available);
        assert!(!parse(Path::new("py"), "{\"available\": true}").available);
    }

    #[test]
    fn the_script_is_embedded() {
        assert!(SCRIPT.contains("stable_baselines3"));
        assert!(SCRIPT.contains("--mode"));
    }
}
