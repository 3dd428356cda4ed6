//! The learner's settings.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// How many libtorch intra-op threads the learner's updates use.
///
/// `Auto` resolves to what is fastest in the whole system (measured with `hwr bench system`,
/// ARCHITECTURE.md "Defaults and their evidence"): **1 on the CPU**. With more, every one of an
/// update's ~120 small operations forks and joins an OpenMP team; on this 2-vCPU machine that cost
/// the whole system a factor of about 2.5 (74–85 vs 194–219 updates/s in the cluster), because the
/// second vCPU is a hyperthread of the first and is also wanted by the actors and the replay
/// server. On CUDA, libtorch's default (the kernels run on the GPU; host threads only launch).
///
/// In TOML: `threads = "auto"` or `threads = N` (N ≥ 1); `threads = 0` is read as `"auto"` (what
/// 0 meant before: "not set").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Threads {
    #[default]
    Auto,
    Fixed(u16),
}

impl Threads {
    /// The thread count for the learner on `device`: `Fixed(n)` is `n`; `Auto` is 1 on the CPU
    /// and `None` (leave libtorch's default) elsewhere.
    pub fn resolve(self, device: tch::Device) -> Option<i32> {
        match self {
            Threads::Fixed(n) => Some(n as i32),
            Threads::Auto if device == tch::Device::Cpu => Some(1),
            Threads::Auto => None,
        }
    }
}

impl std::fmt::Display for Threads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Threads::Auto => f.write_str("auto"),
            Threads::Fixed(n) => write!(f, "{n}"),
        }
    }
}

impl std::str::FromStr for Threads {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "auto" | "0" => Ok(Threads::Auto),
            n => match n.parse::<u16>() {
                Ok(n) => Ok(Threads::Fixed(n)),
                Err(_) => Err(format!(
                    "threads must be \"auto\" or a count from 1 to {}, got {n:?}",
                    u16::MAX
                )),
            },
        }
    }
}

impl Serialize for Threads {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Threads::Auto => s.serialize_str("auto"),
            Threads::Fixed(n) => s.serialize_u16(*n),
        }
    }
}

impl<'de> Deserialize<'de> for Threads {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Count(i64),
            Name(String),
        }
        let parsed = match Raw::deserialize(d)? {
            Raw::Count(n) => n.to_string().parse(),
            Raw::Name(s) => s.parse(),
        };
        parsed.map_err(serde::de::Error::custom)
    }
}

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
    /// libtorch intra-op threads of the update: `"auto"` (the default) or a count. See
    /// [`Threads`].
    pub threads: Threads,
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
            threads: Threads::Auto,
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
        if self.threads == Threads::Fixed(0) {
            return Err("learner.threads must be \"auto\" or at least 1".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    struct T {
        threads: Threads,
    }

    #[test]
    fn threads_read_auto_counts_and_refuse_the_rest() {
        let read = |s: &str| toml::from_str::<T>(s).map(|t| t.threads);
        assert_eq!(read("threads = \"auto\"").unwrap(), Threads::Auto);
        assert_eq!(read("threads = 0").unwrap(), Threads::Auto);
        assert_eq!(read("threads = 3").unwrap(), Threads::Fixed(3));
        for bad in [
            "threads = -1",
            "threads = \"many\"",
            "threads = 70000",
            "threads = 1.5",
        ] {
            assert!(read(bad).is_err(), "{bad} was accepted");
        }
        for t in [Threads::Auto, Threads::Fixed(2)] {
            let text = toml::to_string(&T { threads: t }).unwrap();
            assert_eq!(read(&text).unwrap(), t, "{text}");
        }
        assert_eq!(Threads::Auto.resolve(tch::Device::Cpu), Some(1));
        assert_eq!(Threads::Auto.resolve(tch::Device::Cuda(0)), None);
        assert_eq!(Threads::Fixed(2).resolve(tch::Device::Cpu), Some(2));
    }
}
