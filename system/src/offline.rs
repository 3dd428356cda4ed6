//! One offline evaluation, what `hwr evaluate --checkpoint|--policy` runs: a learner checkpoint
//! or a shipped policy file, its config (given, or the `config.toml` of the run folder it is in),
//! and one level's test episodes — or the same kind of episodes on the training buffer's own
//! workspaces — flown deterministically or with the actors' exploration noise, seeing their own
//! workspaces' latents or another level's.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use env::Level;
use serde::Serialize;

use crate::ExperimentConfig;

/// What is evaluated.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// A complete learner checkpoint folder (`step-*`).
    Checkpoint(PathBuf),
    /// A policy file (`model::Policy` bytes, e.g. `results/<campaign>/<run>/policy.safetensors`).
    Policy(PathBuf),
}

impl Source {
    /// From the two flags, exactly one of which is given: a checkpoint folder, a `checkpoints/`
    /// folder or a run folder resolves to its newest complete checkpoint; a policy file must
    /// exist.
    pub fn from_flags(checkpoint: Option<&Path>, policy: Option<&Path>) -> anyhow::Result<Source> {
        match (checkpoint, policy) {
            (Some(c), None) => Ok(Source::Checkpoint(
                learner::checkpoint::resolve(c).map_err(|e| anyhow!("--checkpoint {e}"))?,
            )),
            (None, Some(p)) if p.is_file() => Ok(Source::Policy(p.to_path_buf())),
            (None, Some(p)) => bail!("--policy {}: no such file", p.display()),
            _ => bail!("give one of --checkpoint DIR and --policy FILE"),
        }
    }

    pub fn path(&self) -> &Path {
        match self {
            Source::Checkpoint(p) | Source::Policy(p) => p,
        }
    }

    fn load(&self) -> anyhow::Result<(model::Policy, learner::checkpoint::Meta)> {
        let cpu = model::Device::Cpu;
        match self {
            Source::Checkpoint(ckpt) => {
                let (meta, ddpg) = learner::checkpoint::load(ckpt, cpu)
                    .with_context(|| format!("loading the checkpoint {}", ckpt.display()))?;
                Ok((ddpg.policy(cpu)?, meta))
            }
            Source::Policy(p) => {
                let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
                let policy = model::Policy::from_bytes(&bytes, cpu)
                    .with_context(|| format!("--policy {}: not policy weights", p.display()))?;
                let meta = learner::checkpoint::Meta {
                    learner_step: policy.step(),
                    weights_version: 0,
                };
                Ok((policy, meta))
            }
        }
    }
}

/// Whose workspaces the episodes run in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Workspaces {
    /// The held-out test workspaces (every table).
    Test,
    /// The training buffer's workspaces (`world.train_level`'s).
    Train,
}

/// One offline evaluation.
#[derive(Clone, Debug)]
pub struct Request {
    pub source: Source,
    /// The experiment's config; `None`: the `config.toml` beside or above the source, else the
    /// defaults.
    pub config: Option<PathBuf>,
    pub level: Level,
    /// `None`: the config's `eval.episodes`.
    pub episodes: Option<usize>,
    /// Exploration noise N(0, σ) on each action component; 0 is the deterministic policy.
    pub sigma: f64,
    pub workspaces: Workspaces,
    /// A diagnostic: the policy sees the CAE latent of the same-numbered test workspace of this
    /// level instead of its own workspace's. `None`: its own (every table).
    pub latents_of: Option<Level>,
    /// The authors' test loop (`actor::Rollouts::stale_position`), whatever the config's
    /// `eval.stale_position` says; false: as the config says.
    pub stale_position: bool,
}

/// What an offline evaluation measured (the JSON of `hwr evaluate --json`).
#[derive(Debug, Serialize)]
pub struct Outcome {
    /// The checkpoint folder or the policy file evaluated.
    pub checkpoint: String,
    pub learner_step: u64,
    #[serde(skip)]
    pub weights_version: u64,
    /// The action noise (0: the deterministic policy).
    pub sigma: f64,
    pub workspaces: Workspaces,
    /// Time-outs that circled the goal (`actor::EvaluatedEpisode::circled_the_goal`).
    pub circled_the_goal: usize,
    /// Time-outs that stopped somewhere else (`actor::EvaluatedEpisode::stalled_elsewhere`).
    pub stalled_elsewhere: usize,
    /// Whose latents the policy saw (`Request::latents_of`); absent: its own workspaces'.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latents_of: Option<Level>,
    pub result: actor::LevelResult,
    pub seconds: f64,
    /// The episodes, with their straight-line verdicts.
    #[serde(skip)]
    pub episodes: Vec<actor::EvaluatedEpisode>,
}

/// The config of an evaluation of `origin`: `explicit`, else the first `config.toml` in a folder
/// above it (its run folder), else the defaults (with a warning).
pub fn config_for(origin: &Path, explicit: Option<&Path>) -> anyhow::Result<ExperimentConfig> {
    if let Some(p) = explicit {
        return Ok(ExperimentConfig::from_file(p)?);
    }
    let beside = origin
        .ancestors()
        .skip(1)
        .map(|a| a.join("config.toml"))
        .find(|c| c.is_file());
    Ok(match beside {
        Some(c) => {
            tracing::info!(config = %c.display(), "using the config beside it");
            ExperimentConfig::from_file(&c)?
        }
        None => {
            tracing::warn!("no --config and no config.toml beside or above it: using the defaults");
            ExperimentConfig::default()
        }
    })
}

/// What one evaluation flies: the test episodes, how many, and the level whose test workspaces
/// give the latents when they are borrowed (`Request::latents_of`).
#[derive(Debug)]
struct Plan {
    test: env::TestLevel,
    episodes: usize,
    latents_of: Option<env::TestLevel>,
}

/// The test episodes `req` asks for under `cfg`; refused before any work.
fn episodes_of(req: &Request, cfg: &ExperimentConfig) -> anyhow::Result<Plan> {
    if !actor::config::valid_sigma(req.sigma) {
        bail!("--sigma {}: must be a finite number >= 0", req.sigma);
    }
    let episodes = req.episodes.unwrap_or(cfg.eval.episodes);
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let train = cfg.world.train_level;
    let test = match req.workspaces {
        Workspaces::Test => cfg.world.test_level(req.level),
        Workspaces::Train if req.level == train => cfg.world.training_workspaces_level(),
        Workspaces::Train => bail!(
            "--workspaces train: the training workspaces are {train} ones (world.train_level); give --level {train}"
        ),
    };
    let latents_of = match req.latents_of {
        None => None,
        Some(_) if req.level == Level::Hard => bail!(
            "--latents-of: not on {} episodes, whose workspaces are built per episode and encoded on their own",
            req.level
        ),
        Some(other) => {
            let lender = cfg.world.test_level(other);
            let (n, m) = (
                lender.bases().workspaces.len(),
                test.bases().workspaces.len(),
            );
            if n != m {
                bail!(
                    "--latents-of {other}: its test buffer holds {n} workspaces, this level's {m}"
                );
            }
            Some(lender)
        }
    };
    Ok(Plan {
        test,
        episodes,
        latents_of,
    })
}

/// Runs the evaluation `req` describes.
pub fn evaluate(req: &Request) -> anyhow::Result<Outcome> {
    let cfg = config_for(req.source.path(), req.config.as_deref())?;
    let Plan {
        test,
        episodes,
        latents_of,
    } = episodes_of(req, &cfg)?;
    let started = std::time::Instant::now();
    let (policy, meta) = req.source.load()?;
    // Workspace i's episodes see the latent of workspace i of the lender's test buffer, if any.
    let bases = latents_of.as_ref().unwrap_or(&test).bases();
    let latents = actor::Latents::for_buffer(cfg.load_encoder()?, bases)?;
    tracing::info!(source = %req.source.path().display(), step = meta.learner_step,
        level = %req.level, episodes, sigma = req.sigma, workspaces = ?req.workspaces, "evaluating");
    let (result, eps) = actor::evaluate_level(
        &policy,
        cfg.world.observation(),
        &test,
        &latents,
        actor::Rollouts {
            sigma: req.sigma,
            stale_position: req.stale_position || cfg.eval.stale_position,
            ..actor::Rollouts::deterministic(episodes, cfg.eval.parallel_envs, cfg.eval.seed)
        },
    )?;
    Ok(Outcome {
        checkpoint: req.source.path().display().to_string(),
        learner_step: meta.learner_step,
        weights_version: meta.weights_version,
        sigma: req.sigma,
        workspaces: req.workspaces,
        circled_the_goal: eps.iter().filter(|e| e.circled_the_goal()).count(),
        stalled_elsewhere: eps.iter().filter(|e| e.stalled_elsewhere()).count(),
        latents_of: req.latents_of,
        result,
        seconds: started.elapsed().as_secs_f64(),
        episodes: eps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(workspaces: Workspaces, level: Level, sigma: f64) -> Request {
        Request {
            source: Source::Policy(PathBuf::from("p.safetensors")),
            config: None,
            level,
            episodes: Some(10),
            sigma,
            workspaces,
            latents_of: None,
            stale_position: false,
        }
    }

    #[test]
    fn borrowed_latents_need_a_buffer_of_the_same_size_and_no_per_episode_grids() {
        let mut cfg = ExperimentConfig::default();
        cfg.world.train_level = Level::Medium;
        let mut req = request(Workspaces::Test, Level::Empty, 0.0);
        req.latents_of = Some(Level::Medium);
        let plan = episodes_of(&req, &cfg).unwrap();
        assert_eq!(
            plan.latents_of.expect("a lender").bases().workspaces,
            cfg.world.test_level(Level::Medium).bases().workspaces
        );
        req.level = Level::Hard;
        let err = episodes_of(&req, &cfg).unwrap_err().to_string();
        assert!(err.contains("--latents-of: not on hard"), "{err}");
    }

    #[test]
    fn the_training_workspaces_are_the_train_levels_and_bad_noise_is_refused() {
        let mut cfg = ExperimentConfig::default();
        cfg.world.train_level = Level::Medium;
        let plan = episodes_of(&request(Workspaces::Train, Level::Medium, 0.0), &cfg).unwrap();
        let (on_train, n) = (plan.test, plan.episodes);
        assert_eq!(n, 10);
        assert_eq!(
            on_train.bases().workspaces,
            cfg.world.train_buffer().workspaces
        );
        let held_out = episodes_of(&request(Workspaces::Test, Level::Medium, 0.1), &cfg)
            .unwrap()
            .test;
        assert_ne!(held_out.bases().workspaces, on_train.bases().workspaces);
        let err = episodes_of(&request(Workspaces::Train, Level::Easy, 0.0), &cfg)
            .unwrap_err()
            .to_string();
        assert!(err.contains("give --level medium"), "{err}");
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            let err = episodes_of(&request(Workspaces::Test, Level::Easy, bad), &cfg)
                .unwrap_err()
                .to_string();
            assert!(err.contains("--sigma"), "{err}");
        }
        let mut none = request(Workspaces::Test, Level::Easy, 0.0);
        none.episodes = Some(0);
        assert!(episodes_of(&none, &cfg).is_err());
    }

    #[test]
    fn the_config_is_the_given_one_else_the_run_folders_else_the_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let deep = run.join("learner").join("checkpoints").join("step-1");
        std::fs::create_dir_all(&deep).unwrap();
        crate::files::write_bytes(&run.join("config.toml"), b"name = \"beside\"\n").unwrap();
        assert_eq!(config_for(&deep, None).unwrap().name, "beside");
        let other = dir.path().join("other.toml");
        crate::files::write_bytes(&other, b"name = \"given\"\n").unwrap();
        assert_eq!(config_for(&deep, Some(&other)).unwrap().name, "given");
        let lone = tempfile::tempdir().unwrap();
        let file = lone.path().join("policy.safetensors");
        assert_eq!(
            config_for(&file, None).unwrap().name,
            ExperimentConfig::default().name
        );
        assert!(config_for(&deep, Some(&dir.path().join("missing.toml"))).is_err());
    }

    #[test]
    fn exactly_one_source_is_taken_and_a_missing_file_is_named() {
        let err = Source::from_flags(None, None).unwrap_err().to_string();
        assert!(err.contains("give one of"), "{err}");
        let p = Path::new("/nonexistent/policy.safetensors");
        let err = Source::from_flags(None, Some(p)).unwrap_err().to_string();
        assert!(
            err.contains("--policy /nonexistent/policy.safetensors: no such file"),
            "{err}"
        );
        assert!(Source::from_flags(Some(p), Some(p)).is_err());
    }
}
