//! An actor's own metrics, written by the process that runs it: every [`EVERY`] a line in
//! `<run>/actors/actor-<id>.metrics.jsonl` and the same numbers as TensorBoard scalars in
//! `<run>/tb/actor-<id>` (`actor/…`), from [`ActorProgress`], the live counters the runtime
//! shares.
//!
//! The step of both is the actor's real env steps, counted on from the last step its event folder
//! holds: an actor process restarted by the cluster starts counting at 0 again, and its curves
//! continue where the previous process's stopped instead of going back.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use tensorboard::EventWriter;
use tokio::sync::watch;

use crate::ActorError;
use crate::core::ActorStats;

/// Live counters, shared with whoever wants to watch the actor (progress bars, tests).
#[derive(Clone, Debug, Default)]
pub struct ActorProgress {
    pub env_steps: u64,
    /// The writer id this process inserts as (`actor-<id>-<nonce>`).
    pub writer: String,
    /// Batches the replay server acknowledged. Sequence numbers start at 1 and are acknowledged
    /// in order, so this is also the writer's last acknowledged sequence number.
    pub batches_acked: u64,
    pub transitions_acked: u64,
    pub weights_version: u64,
    /// The core's counters, as of the last finished episode.
    pub stats: ActorStats,
}

/// How often an actor records its metrics.
pub const EVERY: Duration = Duration::from_secs(10);

/// The fields of a line that are not scalars of the event files.
const NOT_SCALARS: &[&str] = &["kind", "step", "wall_s"];

/// `<run>/actors/actor-<id>.metrics.jsonl`.
pub fn metrics_file(run_dir: &Path, id: u64) -> PathBuf {
    run_dir
        .join("actors")
        .join(format!("actor-{id}.metrics.jsonl"))
}

/// One actor's metrics files, and what the last line was measured against.
pub struct ActorMetrics {
    path: PathBuf,
    file: std::fs::File,
    events: EventWriter,
    /// The step this process's env step 0 is: the last step of an earlier process, if any.
    base: u64,
    started: Instant,
    last: (Instant, ActorStats),
}

impl ActorMetrics {
    /// Opens (appends to) actor `id`'s files under `run_dir`.
    pub fn open(run_dir: &Path, id: u64) -> Result<Self, ActorError> {
        let path = metrics_file(run_dir, id);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(durable::io("create", parent))?;
        }
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(durable::io("open", &path))?;
        let events = EventWriter::open(&tensorboard::role_dir(run_dir, &format!("actor-{id}")))?;
        let base = events.max_step().map_or(0, |s| s.max(0) as u64);
        let now = Instant::now();
        Ok(ActorMetrics {
            path,
            file,
            events,
            base,
            started: now,
            last: (now, ActorStats::default()),
        })
    }

    /// The line for `p`: this process's counts, and the rates since the last line.
    fn line(&self, p: &ActorProgress, now: Instant) -> serde_json::Value {
        let (then, before) = &self.last;
        let s = &p.stats;
        let dt = now.duration_since(*then).as_secs_f64().max(1e-9);
        let episodes = s.episodes.saturating_sub(before.episodes);
        let mut v = serde_json::json!({
            "kind": "actor",
            "step": self.base + s.env_steps,
            "wall_s": now.duration_since(self.started).as_secs_f64(),
            "env_steps": s.env_steps,
            "env_steps_per_s": s.env_steps.saturating_sub(before.env_steps) as f64 / dt,
            "episodes": s.episodes,
            "successes": s.successes,
            "relabeled": s.relabeled,
            "relabeled_since_last": s.relabeled.saturating_sub(before.relabeled),
            "skipped": s.skipped,
            "outcomes": s.outcomes,
            "real_transitions": s.real_transitions,
            "hindsight_transitions": s.hindsight_transitions,
            "random_steps": s.random_steps,
            "prefilled": s.prefilled,
            "weights_version": p.weights_version,
        });
        if episodes > 0 {
            // The training episodes' success rate since the last line (exploration on).
            v["success_rate"] =
                (s.successes.saturating_sub(before.successes) as f64 / episodes as f64).into();
        }
        v
    }

    /// Appends the line for `p` and writes its scalars.
    pub fn record(&mut self, p: &ActorProgress) -> Result<(), ActorError> {
        use std::io::Write;
        let now = Instant::now();
        let v = self.line(p, now);
        self.file
            .write_all(format!("{v}\n").as_bytes())
            .map_err(durable::io("write", &self.path))?;
        let step = i64::try_from(self.base + p.stats.env_steps).unwrap_or(i64::MAX);
        self.events.write(
            step,
            &tensorboard::scalars_from_json("actor", &v, NOT_SCALARS),
        )?;
        self.last = (now, p.stats.clone());
        Ok(())
    }
}

/// Records `progress` every [`EVERY`] until its sender is gone, then once more (the actor's last
/// counts). A failing write is logged and ends the recording, not the actor.
pub async fn record_until_done(
    mut metrics: ActorMetrics,
    mut progress: watch::Receiver<ActorProgress>,
) {
    let mut tick = tokio::time::interval(EVERY);
    tick.tick().await;
    loop {
        let done = tokio::select! {
            _ = tick.tick() => false,
            r = progress.changed() => match r {
                Ok(()) => continue,
                Err(_) => true,
            },
        };
        let p = progress.borrow_and_update().clone();
        if let Err(e) = metrics.record(&p) {
            tracing::warn!(error = %e, "cannot record the actor's metrics; stopping that");
            return;
        }
        if done {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(env_steps: u64, episodes: u64, successes: u64) -> ActorProgress {
        ActorProgress {
            env_steps,
            stats: ActorStats {
                env_steps,
                episodes,
                successes,
                ..ActorStats::default()
            },
            ..ActorProgress::default()
        }
    }

    #[test]
    fn a_restarted_actor_continues_its_steps_and_lines_match_the_events() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = ActorMetrics::open(dir.path(), 3).unwrap();
        m.record(&progress(100, 10, 4)).unwrap();
        m.record(&progress(250, 20, 9)).unwrap();
        drop(m);
        // The process restarts: its counts start at 0 again, its steps go on from 250.
        let mut m = ActorMetrics::open(dir.path(), 3).unwrap();
        m.record(&progress(50, 5, 5)).unwrap();
        let text = std::fs::read_to_string(metrics_file(dir.path(), 3)).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let steps: Vec<u64> = lines.iter().map(|l| l["step"].as_u64().unwrap()).collect();
        assert_eq!(steps, vec![100, 250, 300]);
        // Success since the last line: 4/10, 5/10, then the new process's 5/5.
        let rates: Vec<f64> = lines
            .iter()
            .map(|l| l["success_rate"].as_f64().unwrap())
            .collect();
        assert_eq!(rates, vec![0.4, 0.5, 1.0]);
        let events = tensorboard::read_dir(&tensorboard::role_dir(dir.path(), "actor-3")).unwrap();
        let rate: Vec<(i64, f32)> = events
            .iter()
            .filter(|s| s.tag == "actor/success_rate")
            .map(|s| (s.step, s.value))
            .collect();
        assert_eq!(rate, vec![(100, 0.4), (250, 0.5), (300, 1.0)]);
        assert!(events.iter().any(|s| s.tag == "actor/env_steps_per_s"));
    }
}
