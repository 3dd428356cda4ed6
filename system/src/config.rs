//! The experiment configuration: one TOML file per experiment (see `configs/`). Every role reads
//! the same file and takes its own section; flags of the role commands override single values.
//! `Default` reproduces the report (minus its known defects, see `model::DdpgConfig`).

use std::path::{Path, PathBuf};

use actor::{ActorConfig, EvalConfig, WorldConfig};
use learner::LearnerConfig;
use model::DdpgConfig;
use replay_server::ReplayConfig;
use serde::{Deserialize, Serialize};

/// Where the frozen CAE comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CaeSection {
    /// safetensors weights of the CAE; relative paths are relative to the working directory.
    pub weights: PathBuf,
}

impl Default for CaeSection {
    fn default() -> Self {
        CaeSection {
            weights: PathBuf::from("assets/cae.safetensors"),
        }
    }
}

/// One experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// The run's name: its folder is `<runs_dir>/<name>`.
    pub name: String,
    /// Folder holding the run folders.
    pub runs_dir: PathBuf,
    /// Seeds the actors (actor i uses `seed + i`); the networks' seed is `ddpg.seed`, the
    /// workspace buffers' `world.buffer_seed`.
    pub seed: u64,
    /// Actors in `hwr train` and `hwr cluster up` (the latter's `--actors` overrides it).
    pub actors: usize,
    pub cae: CaeSection,
    pub world: WorldConfig,
    pub ddpg: DdpgConfig,
    pub replay: ReplayConfig,
    pub learner: LearnerConfig,
    pub actor: ActorConfig,
    pub eval: EvalConfig,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            name: "default".into(),
            runs_dir: PathBuf::from("runs"),
            seed: 0,
            actors: 2,
            cae: CaeSection::default(),
            world: WorldConfig::default(),
            ddpg: DdpgConfig::default(),
            replay: ReplayConfig::default(),
            learner: LearnerConfig::default(),
            actor: ActorConfig::default(),
            eval: EvalConfig::default(),
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error(transparent)]
    Read(#[from] durable::IoError),
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

impl ExperimentConfig {
    /// Reads and validates a TOML file. Unknown keys are errors, so typos don't pass silently.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(durable::io("reading", path))?;
        Self::from_toml(&text, path)
    }

    /// Loads the experiment's CAE (`[cae] weights`) on the CPU, shared by the tasks of a process.
    pub fn load_encoder(&self) -> anyhow::Result<actor::SharedEncoder> {
        use anyhow::Context;
        let weights = &self.cae.weights;
        actor::load_encoder(weights).with_context(|| {
            format!(
                "loading the CAE from {} (the config's [cae] weights; make one with `hwr cae train --out {}`)",
                weights.display(),
                weights.display()
            )
        })
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let cfg: ExperimentConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.validate().map_err(|message| ConfigError::Invalid {
            path: origin.to_path_buf(),
            message,
        })?;
        Ok(cfg)
    }

    /// Checks every section, and that the sections agree with each other.
    pub fn validate(&self) -> Result<(), String> {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
            || self.name.starts_with('.')
        {
            return Err(format!(
                "name {:?} must be non-empty and use only letters, digits, '-', '_' and '.'",
                self.name
            ));
        }
        if self.actors == 0 {
            return Err("actors must be at least 1".into());
        }
        self.world.validate()?;
        self.ddpg.validate().map_err(|e| e.to_string())?;
        self.replay.validate().map_err(|e| e.to_string())?;
        self.learner.validate()?;
        self.actor.validate()?;
        self.eval.validate()?;
        let obs_dim = self.world.observation().dim();
        if self.ddpg.obs_dim != obs_dim || self.ddpg.act_dim != actor::ACT_DIM {
            return Err(format!(
                "ddpg.obs_dim/act_dim must be {obs_dim}/{} (position 2 + goal 2 + latent {} + \
                 world.rays {}, action 2); set obs_dim = {obs_dim} in [ddpg] and in the replay table",
                actor::ACT_DIM,
                actor::LATENT_DIM,
                self.world.rays
            ));
        }
        let table = self
            .replay
            .tables
            .iter()
            .find(|t| t.name == self.learner.table)
            .ok_or_else(|| {
                format!(
                    "learner.table {:?} is not one of the replay tables {:?}",
                    self.learner.table,
                    self.replay
                        .tables
                        .iter()
                        .map(|t| &t.name)
                        .collect::<Vec<_>>()
                )
            })?;
        if self.actor.table != self.learner.table {
            return Err(format!(
                "actor.table {:?} and learner.table {:?} must be the same table",
                self.actor.table, self.learner.table
            ));
        }
        if table.obs_dim != self.ddpg.obs_dim || table.act_dim != self.ddpg.act_dim {
            return Err(format!(
                "replay table {:?} has obs_dim/act_dim {}/{}, the networks {}/{}",
                table.name, table.obs_dim, table.act_dim, self.ddpg.obs_dim, self.ddpg.act_dim
            ));
        }
        if self.learner.batch_size > table.capacity {
            return Err(format!(
                "learner.batch_size {} exceeds the replay table's capacity {}",
                self.learner.batch_size, table.capacity
            ));
        }
        Ok(())
    }

    /// The run folder, `<runs_dir>/<name>`.
    pub fn run_dir(&self) -> PathBuf {
        self.runs_dir.join(&self.name)
    }

    /// The config as TOML (written into every run folder, so a run records what it used).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# could not serialise: {e}\n"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_round_trips_through_toml() {
        let cfg = ExperimentConfig::default();
        cfg.validate().unwrap();
        let back = ExperimentConfig::from_toml(&cfg.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn bad_configs_are_refused_with_the_field_named() {
        let cases = [
            ("actors = 0", "actors"),
            ("name = \"a b\"", "name"),
            ("[learner]\ntable = \"nope\"", "learner.table"),
            ("[actor]\nsigma = -1.0", "sigma"),
            ("[actor]\nstrategy = \"bogus\"", "strategy"),
            ("[world]\ntrain_level = \"impossible\"", "impossible"),
            (
                "[world]\neasy_test_goal_cap = 0.5",
                "world.easy_test_goal_cap",
            ),
            (
                "[world]\neasy_test_goal_cap = -3.0",
                "world.easy_test_goal_cap",
            ),
            (
                "[world]\neasy_test_goal_cap = inf",
                "world.easy_test_goal_cap",
            ),
            ("[ddpg]\nobs_dim = 7", "obs_dim"),
            ("[world]\nrays = 65", "world.rays must be at most 64"),
            ("[world]\nrays = 8", "set obs_dim = 28"),
            ("typo_key = 1", "typo_key"),
        ];
        for (text, needle) in cases {
            let err = ExperimentConfig::from_toml(text, Path::new("bad.toml"))
                .expect_err(text)
                .to_string();
            assert!(
                err.contains(needle),
                "{text:?} gave {err:?}, which does not name {needle:?}"
            );
        }
    }

    #[test]
    fn rays_lengthen_the_observation_and_the_networks_and_table_follow() {
        let table = "[[replay.tables]]\nname = \"transitions\"\nact_dim = 2\ncapacity = 100000\n";
        let ok = format!("[world]\nrays = 8\n[ddpg]\nobs_dim = 28\n{table}obs_dim = 28\n");
        let cfg = ExperimentConfig::from_toml(&ok, Path::new("rays.toml")).expect("valid");
        assert_eq!(cfg.world.observation().dim(), 28);
        let bad = format!("[world]\nrays = 8\n[ddpg]\nobs_dim = 28\n{table}obs_dim = 20\n");
        let err = ExperimentConfig::from_toml(&bad, Path::new("rays.toml")).unwrap_err();
        assert!(err.to_string().contains("obs_dim/act_dim 20/2"), "{err}");
    }
}
