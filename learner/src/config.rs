//! The learner's settings.

use serde::{Deserialize, Serialize};

/// Learner settings. `Default` follows the report: batch 256, 800 000 updates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Replay table to sample from.
    pub table: String,
    pub batch_size: usize,
    /// Updates to run; the learner then publishes its final weights and reports `finished`.
    pub total_updates: u64,
    /// Publish actor weights every this many updates (and always after the last one).
    pub publish_every: u64,
    /// Batches sampled ahead of the update thread (server-side in flight and queued locally).
    pub prefetch: usize,
    /// The longest one sample may wait on the replay server's rate limiter before the learner
    /// asks again (it logs that it is waiting; warm-up makes this normal at the start).
    pub sample_timeout_ms: u64,
    /// Write an update-metrics line every this many updates.
    pub metrics_every: u64,
    /// Write a checkpoint every this many updates; 0 = only at the end.
    pub checkpoint_every: u64,
    /// Complete checkpoints to keep.
    pub keep_checkpoints: usize,
    /// `cpu` or `cuda` / `cuda:N`.
    pub device: String,
    /// libtorch intra-op threads; 0 = libtorch's default.
    pub threads: i32,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            table: "transitions".into(),
            batch_size: 256,
            total_updates: 800_000,
            publish_every: 200,
            prefetch: 4,
            sample_timeout_ms: 5_000,
            metrics_every: 500,
            checkpoint_every: 50_000,
            keep_checkpoints: 2,
            device: "cpu".into(),
            threads: 0,
        }
    }
}

impl LearnerConfig {
    /// Checks every value; the message names the field and what it must be.
    pub fn validate(&self) -> Result<(), String> {
        if self.table.is_empty() {
            return Err("learner.table must not be empty".into());
        }
        if self.batch_size == 0 {
            return Err("learner.batch_size must be at least 1".into());
        }
        if self.total_updates == 0 {
            return Err("learner.total_updates must be at least 1".into());
        }
        if self.publish_every == 0 {
            return Err("learner.publish_every must be at least 1".into());
        }
        if self.prefetch == 0 || self.prefetch > 64 {
            return Err(format!(
                "learner.prefetch must be in 1..=64, got {}",
                self.prefetch
            ));
        }
        if self.sample_timeout_ms == 0 {
            return Err("learner.sample_timeout_ms must be at least 1".into());
        }
        if self.metrics_every == 0 {
            return Err("learner.metrics_every must be at least 1".into());
        }
        if self.keep_checkpoints == 0 {
            return Err("learner.keep_checkpoints must be at least 1".into());
        }
        if self.threads < 0 {
            return Err(format!(
                "learner.threads must be >= 0, got {}",
                self.threads
            ));
        }
        Ok(())
    }
}
