//! Configuration: the server, its tables and their rate limiters. Loaded from TOML (a `[replay]`
//! section of an experiment file, or a file that is only that section), then overridden by flags.
//! Defaults reproduce the paper: one table of 1 000 000 transitions, obs_dim 20, act_dim 2,
//! 256 sampled transitions per real one (one update of batch 256 per environment step) after a
//! warm-up of 10 000 real transitions.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error(transparent)]
    Read(#[from] durable::IoError),
    #[error("parsing {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

/// The replay server's whole configuration. Every field is also a flag of `hwr replay-server`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// gRPC listen address.
    pub listen: String,
    /// Prometheus text metrics at `http://<metrics_listen>/metrics`; empty disables it.
    pub metrics_listen: String,
    /// Largest gRPC message accepted or sent, in bytes. Larger inserts get RESOURCE_EXHAUSTED.
    pub max_message_bytes: usize,
    /// The longest any call may wait on a rate limiter, whatever the client asks for.
    #[serde(with = "duration_str")]
    pub max_wait: Duration,
    /// Where checkpoints go; none = no checkpoints (and nothing restored on start).
    pub checkpoint_dir: Option<PathBuf>,
    /// Write a checkpoint this often (needs `checkpoint_dir`); none = only on request and shutdown.
    #[serde(with = "opt_duration_str")]
    pub checkpoint_every: Option<Duration>,
    /// Complete checkpoints to keep; older ones are deleted after a new one is done.
    pub checkpoint_keep: usize,
    /// Rows copied per step while checkpointing; this bounds checkpoint memory (see `checkpoint`).
    pub checkpoint_chunk_rows: usize,
    /// On shutdown, how long to wait for in-flight calls before the final checkpoint.
    #[serde(with = "duration_str")]
    pub shutdown_grace: Duration,
    /// Log every stored batch to a write-ahead log in `<checkpoint_dir>/wal/` and acknowledge it
    /// only once the log is fsynced, so every acknowledged batch survives a crash. Needs
    /// `checkpoint_dir`. false: acknowledged batches since the newest checkpoint are lost on a
    /// crash (SIGKILL, power loss); a graceful shutdown still loses nothing.
    pub wal: bool,
    /// Write a checkpoint (which truncates the log) once the log has grown this many bytes.
    pub wal_checkpoint_bytes: u64,
    pub tables: Vec<TableConfig>,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:50051".into(),
            metrics_listen: "127.0.0.1:9464".into(),
            max_message_bytes: 4 * 1024 * 1024,
            max_wait: Duration::from_secs(30),
            checkpoint_dir: None,
            checkpoint_every: None,
            checkpoint_keep: 2,
            checkpoint_chunk_rows: 16 * 1024,
            shutdown_grace: Duration::from_secs(10),
            wal: true,
            wal_checkpoint_bytes: 1 << 30,
            tables: vec![TableConfig::default()],
        }
    }
}

/// One table: a FIFO ring of transitions with a uniform selector and a rate limiter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableConfig {
    pub name: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Transitions held; the oldest is evicted first when full.
    pub capacity: usize,
    /// Seed of the uniform selector; none = from the OS.
    pub seed: Option<u64>,
    pub rate_limiter: RateLimiterConfig,
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            name: "transitions".into(),
            obs_dim: 20,
            act_dim: 2,
            capacity: 1_000_000,
            seed: None,
            rate_limiter: RateLimiterConfig::default(),
        }
    }
}

/// Reverb's `SampleToInsertRatio`, counting only real environment transitions as inserts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RateLimiterConfig {
    /// false: no ratio is enforced; `min_size_to_sample` still gates sampling.
    pub enabled: bool,
    /// Sampled transitions per real inserted transition.
    pub samples_per_insert: f64,
    /// Real transitions inserted before any sample (the warm-up).
    pub min_size_to_sample: u64,
    /// Slack around the target, in sampled transitions; none = 1000 x samples_per_insert.
    /// Must be at least (samples_per_insert + 1) / 2, or inserts and samples could both block.
    pub error_buffer: Option<f64>,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            samples_per_insert: 256.0,
            min_size_to_sample: 10_000,
            error_buffer: None,
        }
    }
}

impl RateLimiterConfig {
    /// A limiter that never blocks inserts and lets samples through as soon as the table is
    /// non-empty (benchmarks, tests).
    pub fn disabled() -> Self {
        Self {
            enabled: false,
            samples_per_insert: 1.0,
            min_size_to_sample: 0,
            error_buffer: None,
        }
    }

    pub fn error_buffer(&self) -> f64 {
        self.error_buffer
            .unwrap_or(1000.0 * self.samples_per_insert)
    }

    pub fn validate(&self, table: &str) -> Result<(), ConfigError> {
        let spi = self.samples_per_insert;
        if !(spi.is_finite() && spi > 0.0) {
            return Err(ConfigError::Invalid(format!(
                "table `{table}`: samples_per_insert must be a positive number, got {spi}"
            )));
        }
        let eb = self.error_buffer();
        if !(eb.is_finite() && eb >= 0.0) {
            return Err(ConfigError::Invalid(format!(
                "table `{table}`: error_buffer must be a non-negative number, got {eb}"
            )));
        }
        if self.enabled && 2.0 * eb < spi + 1.0 {
            return Err(ConfigError::Invalid(format!(
                "table `{table}`: error_buffer {eb} is below (samples_per_insert + 1) / 2 = {}, \
                 so inserts and samples could both block forever",
                (spi + 1.0) / 2.0
            )));
        }
        Ok(())
    }
}

impl TableConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        validate_table_name(&self.name)?;
        let t = &self.name;
        if self.obs_dim == 0 || self.act_dim == 0 {
            return Err(ConfigError::Invalid(format!(
                "table `{t}`: obs_dim and act_dim must be at least 1 (got {} and {})",
                self.obs_dim, self.act_dim
            )));
        }
        if self.capacity == 0 {
            return Err(ConfigError::Invalid(format!(
                "table `{t}`: capacity must be at least 1"
            )));
        }
        if self.rate_limiter.min_size_to_sample > self.capacity as u64 && self.rate_limiter.enabled
        {
            // Real inserts keep counting past capacity, so this is not a deadlock, but it is
            // almost certainly a mistake.
            tracing::warn!(
                table = %t,
                min_size = self.rate_limiter.min_size_to_sample,
                capacity = self.capacity,
                "min_size_to_sample exceeds capacity"
            );
        }
        self.rate_limiter.validate(t)
    }

    /// Bytes one stored transition takes: obs, next_obs, action, reward (f32) and one byte of
    /// flags (terminal, hindsight).
    pub fn row_bytes(&self) -> usize {
        4 * (2 * self.obs_dim + self.act_dim + 1) + 1
    }

    /// Bytes one transition takes on the wire: the f32 columns, terminal included, and the
    /// hindsight byte.
    pub fn wire_row_bytes(&self) -> usize {
        4 * (2 * self.obs_dim + self.act_dim + 2) + 1
    }
}

/// Table names go into file names and metric labels: `[A-Za-z0-9_.-]{1,64}`, not starting with `.`.
pub fn validate_table_name(name: &str) -> Result<(), ConfigError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.');
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid(format!(
            "table name {name:?} must be 1-64 characters of [A-Za-z0-9_.-], not starting with '.'"
        )))
    }
}

impl ReplayConfig {
    /// Reads `path`: its `[replay]` section if it has one, else the whole file.
    pub fn from_toml_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(durable::io("reading", path))?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.to_owned(),
                message,
            },
            other => other,
        })
    }

    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let parse_err = |e: toml::de::Error| ConfigError::Parse {
            path: PathBuf::from("<string>"),
            message: e.to_string(),
        };
        let mut doc: toml::Table = toml::from_str(text).map_err(parse_err)?;
        let section = match doc.remove("replay") {
            Some(toml::Value::Table(t)) => t,
            Some(_) => {
                return Err(ConfigError::Parse {
                    path: PathBuf::from("<string>"),
                    message: "`replay` must be a table".into(),
                });
            }
            None => doc,
        };
        let cfg: Self = section.try_into().map_err(parse_err)?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.tables.is_empty() {
            return Err(ConfigError::Invalid("no tables configured".into()));
        }
        for (i, t) in self.tables.iter().enumerate() {
            t.validate()?;
            if self.tables[..i].iter().any(|u| u.name == t.name) {
                return Err(ConfigError::Invalid(format!(
                    "table `{}` is defined twice",
                    t.name
                )));
            }
        }
        if self.max_message_bytes < 1024 {
            return Err(ConfigError::Invalid(format!(
                "max_message_bytes {} is below 1024",
                self.max_message_bytes
            )));
        }
        if self.max_wait.is_zero() {
            return Err(ConfigError::Invalid("max_wait must be positive".into()));
        }
        if self.checkpoint_every.is_some() && self.checkpoint_dir.is_none() {
            return Err(ConfigError::Invalid(
                "checkpoint_every needs checkpoint_dir".into(),
            ));
        }
        if self.checkpoint_every.is_some_and(|d| d.is_zero()) {
            return Err(ConfigError::Invalid(
                "checkpoint_every must be positive".into(),
            ));
        }
        if self.checkpoint_keep == 0 {
            return Err(ConfigError::Invalid(
                "checkpoint_keep must be at least 1".into(),
            ));
        }
        if self.wal_checkpoint_bytes == 0 {
            return Err(ConfigError::Invalid(
                "wal_checkpoint_bytes must be at least 1".into(),
            ));
        }
        if self.checkpoint_chunk_rows == 0 {
            return Err(ConfigError::Invalid(
                "checkpoint_chunk_rows must be at least 1".into(),
            ));
        }
        Ok(())
    }
}

/// Parses `"250ms"`, `"30s"`, `"10m"`, `"2h"` or a bare number of seconds (`"1.5"`).
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let (num, scale) = if let Some(n) = t.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = t.strip_suffix('s') {
        (n, 1.0)
    } else if let Some(n) = t.strip_suffix('m') {
        (n, 60.0)
    } else if let Some(n) = t.strip_suffix('h') {
        (n, 3600.0)
    } else {
        (t, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a duration (try 250ms, 30s, 10m, 2h)"))?;
    Duration::try_from_secs_f64(v * scale).map_err(|e| format!("{text:?}: {e}"))
}

/// Formats a duration the way [`parse_duration`] reads it.
pub fn format_duration(d: Duration) -> String {
    if d.subsec_nanos() == 0 {
        format!("{}s", d.as_secs())
    } else {
        format!("{}ms", d.as_millis())
    }
}

mod duration_str {
    use super::*;
    pub fn serialize<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format_duration(*d))
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Duration, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            S(String),
            N(f64),
        }
        match Raw::deserialize(d)? {
            Raw::S(s) => parse_duration(&s).map_err(serde::de::Error::custom),
            Raw::N(n) => Duration::try_from_secs_f64(n).map_err(serde::de::Error::custom),
        }
    }
}

mod opt_duration_str {
    use super::*;
    pub fn serialize<S: serde::Serializer>(d: &Option<Duration>, s: S) -> Result<S::Ok, S::Error> {
        match d {
            Some(d) => s.serialize_str(&format_duration(*d)),
            None => s.serialize_none(),
        }
    }
    pub fn deserialize<'de, D: serde::Deserializer<'de>>(
        d: D,
    ) -> Result<Option<Duration>, D::Error> {
        duration_str::deserialize(d).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_section_and_defaults() {
        let cfg = ReplayConfig::from_toml_str(
            r#"
            [learner]
            anything = 1
            [replay]
            listen = "0.0.0.0:7000"
            checkpoint_dir = "/tmp/x"
            checkpoint_every = "10m"
            max_wait = 2.5
            [[replay.tables]]
            name = "her"
            capacity = 5000
            rate_limiter = { samples_per_insert = 8, min_size_to_sample = 100, error_buffer = 64 }
            "#,
        )
        .expect("parses");
        assert_eq!(cfg.listen, "0.0.0.0:7000");
        assert_eq!(cfg.checkpoint_every, Some(Duration::from_secs(600)));
        assert_eq!(cfg.max_wait, Duration::from_millis(2500));
        assert_eq!(cfg.tables.len(), 1);
        assert_eq!(cfg.tables[0].obs_dim, 20);
        assert_eq!(cfg.tables[0].rate_limiter.error_buffer(), 64.0);
        cfg.validate().expect("valid");
        // Round trip through TOML.
        let text = toml::to_string(&cfg).expect("serialises");
        assert_eq!(ReplayConfig::from_toml_str(&text).expect("reparses"), cfg);
    }

    #[test]
    fn refuses_bad_values() {
        assert!(ReplayConfig::from_toml_str("bogus = 1").is_err());
        let mut cfg = ReplayConfig::default();
        cfg.tables[0].rate_limiter.error_buffer = Some(10.0);
        let err = cfg.validate().expect_err("deadlock-prone");
        assert!(err.to_string().contains("both block"), "{err}");
        let mut cfg = ReplayConfig::default();
        cfg.tables[0].name = "../etc".into();
        assert!(cfg.validate().is_err());
        let mut cfg = ReplayConfig::default();
        cfg.tables.push(TableConfig::default());
        assert!(cfg.validate().unwrap_err().to_string().contains("twice"));
        let cfg = ReplayConfig {
            checkpoint_every: Some(Duration::from_secs(1)),
            ..Default::default()
        };
        assert!(cfg.validate().is_err());
        assert_eq!(parse_duration("250ms"), Ok(Duration::from_millis(250)));
        assert!(parse_duration("ten").is_err());
    }
}
