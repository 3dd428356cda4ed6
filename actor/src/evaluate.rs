//! Evaluation: the deterministic policy on the test buffers (unseen workspaces), the report's
//! Tables I–III columns per level, and the evaluator role that follows training.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use env::{Env, Episode, Level, Recorder, WorkspaceBuffer};
use model::Policy;
use proto::learner::v1 as wire;
use proto::learner::v1::learner_client::LearnerClient;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;
use transport::AuthChannel;

use crate::config::{EvalConfig, WorldConfig};
use crate::latent::{Latents, SharedEncoder};
use crate::weights::{WeightsUpdate, watch_weights};
use crate::{ACT_DIM, ActorError, OBS_DIM};

/// One row of the report's Tables I–III. Fractions in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelResult {
    pub level: Level,
    pub episodes: usize,
    /// Episodes a straight line solves.
    pub sl_episodes: usize,
    pub sl_feasible: f64,
    pub success: f64,
    /// Success on the SL-feasible episodes; `None` when there are none.
    pub success_sl: Option<f64>,
    /// Success on the other episodes; `None` when there are none.
    pub success_no_sl: Option<f64>,
    /// Mean steps per episode.
    pub mean_length: f64,
    /// Episodes by outcome name.
    pub outcomes: BTreeMap<String, usize>,
}

/// One evaluation of one set of weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    pub learner_step: u64,
    pub weights_version: u64,
    pub levels: Vec<LevelResult>,
    #[serde(rename = "final")]
    pub is_final: bool,
}

impl LevelResult {
    pub fn to_wire(&self) -> wire::LevelResult {
        wire::LevelResult {
            level: self.level.name().to_string(),
            episodes: self.episodes as u32,
            sl_feasible: self.sl_feasible,
            success: self.success,
            success_sl: self.success_sl.unwrap_or(0.0),
            success_no_sl: self.success_no_sl.unwrap_or(0.0),
            mean_length: self.mean_length,
            sl_episodes: self.sl_episodes as u32,
        }
    }
}

impl Evaluation {
    pub fn to_wire(&self) -> wire::Evaluation {
        wire::Evaluation {
            learner_step: self.learner_step,
            weights_version: self.weights_version,
            levels: self.levels.iter().map(LevelResult::to_wire).collect(),
            r#final: self.is_final,
        }
    }

    /// The report's table, one row per level, percentages.
    pub fn table(&self) -> String {
        let pct = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.1}%", 100.0 * v));
        let mut s = format!(
            "{:<8} {:>8} {:>12} {:>9} {:>9} {:>9} {:>11}\n",
            "level", "episodes", "SL feasible", "total", "SL", "no SL", "mean steps"
        );
        for l in &self.levels {
            s += &format!(
                "{:<8} {:>8} {:>12} {:>9} {:>9} {:>9} {:>11.1}\n",
                l.level.name(),
                l.episodes,
                pct(Some(l.sl_feasible)),
                pct(Some(l.success)),
                pct(l.success_sl),
                pct(l.success_no_sl),
                l.mean_length
            );
        }
        s
    }
}

/// The starts and goals an evaluation of `level` uses: the same for every evaluation with the
/// same seed, so learning curves compare like with like.
fn eval_envs(
    buffer: &WorkspaceBuffer,
    episodes: usize,
    seed: u64,
) -> Result<Vec<(Env, usize)>, ActorError> {
    let salt = buffer
        .level
        .name()
        .bytes()
        .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ salt);
    (0..episodes)
        .map(|_| {
            let (i, w) = buffer.sample(&mut rng);
            Ok((Env::in_workspace(w, &mut rng)?, i))
        })
        .collect()
}

/// Runs `episodes` deterministic episodes of `policy` on `buffer`, `parallel` at a time with one
/// batched forward per step. Returns the table row and the episodes.
pub fn evaluate_level(
    policy: &Policy,
    buffer: &WorkspaceBuffer,
    latents: &Latents,
    episodes: usize,
    parallel: usize,
    seed: u64,
) -> Result<(LevelResult, Vec<Episode>), ActorError> {
    if episodes == 0 || parallel == 0 {
        return Err(ActorError::Config(
            "episodes and parallel must be at least 1".into(),
        ));
    }
    let all = eval_envs(buffer, episodes, seed)?;
    let mut done: Vec<Episode> = Vec::with_capacity(episodes);
    let mut obs = vec![0f32; parallel * OBS_DIM];
    for chunk in all.chunks(parallel) {
        let mut envs: Vec<Env> = chunk.iter().map(|(e, _)| e.clone()).collect();
        let ws: Vec<usize> = chunk.iter().map(|(_, i)| *i).collect();
        let mut recs: Vec<Option<Recorder>> = envs.iter().map(|e| Some(Recorder::new(e))).collect();
        let mut finished: Vec<Option<Episode>> = vec![None; envs.len()];
        loop {
            let active: Vec<usize> = (0..envs.len()).filter(|&i| finished[i].is_none()).collect();
            if active.is_empty() {
                break;
            }
            for (row, &i) in active.iter().enumerate() {
                let o = &mut obs[row * OBS_DIM..(row + 1) * OBS_DIM];
                o[..4].copy_from_slice(&envs[i].obs_prefix());
                o[4..].copy_from_slice(latents.of(ws[i]));
            }
            let act = policy.act(&obs[..active.len() * OBS_DIM])?;
            for (row, &i) in active.iter().enumerate() {
                let a = [act[row * ACT_DIM] as f64, act[row * ACT_DIM + 1] as f64];
                let a = if a[0] * a[0] + a[1] * a[1] < 1e-12 {
                    [1.0, 0.0]
                } else {
                    a
                };
                let s = envs[i].step(a)?;
                let rec = recs[i].as_mut().expect("active episodes have a recorder");
                rec.record(&s);
                if s.outcome.is_some() {
                    finished[i] = recs[i].take().and_then(Recorder::finish);
                }
            }
        }
        done.extend(finished.into_iter().flatten());
    }
    Ok((summarise(buffer.level, &done), done))
}

/// The table row of a set of episodes.
pub fn summarise(level: Level, episodes: &[Episode]) -> LevelResult {
    let n = episodes.len();
    let mut sl = 0usize;
    let (mut ok, mut ok_sl, mut ok_no_sl, mut steps) = (0usize, 0usize, 0usize, 0usize);
    let mut outcomes = BTreeMap::new();
    for ep in episodes {
        let feasible = env::sl_feasible(&ep.grid, ep.start, ep.goal);
        let success = ep.is_success();
        sl += feasible as usize;
        ok += success as usize;
        ok_sl += (success && feasible) as usize;
        ok_no_sl += (success && !feasible) as usize;
        steps += ep.len();
        *outcomes.entry(ep.outcome.name().to_string()).or_default() += 1;
    }
    let frac = |a: usize, b: usize| (b > 0).then(|| a as f64 / b as f64);
    LevelResult {
        level,
        episodes: n,
        sl_episodes: sl,
        sl_feasible: frac(sl, n).unwrap_or(0.0),
        success: frac(ok, n).unwrap_or(0.0),
        success_sl: frac(ok_sl, sl),
        success_no_sl: frac(ok_no_sl, n - sl),
        mean_length: frac(steps, n).unwrap_or(0.0),
        outcomes,
    }
}

/// The test buffers of the evaluated levels with their latents.
pub struct TestSet {
    pub levels: Vec<(WorkspaceBuffer, Latents)>,
}

impl TestSet {
    pub fn new(
        cae: SharedEncoder,
        world: &WorldConfig,
        levels: &[Level],
    ) -> Result<TestSet, ActorError> {
        let levels = levels
            .iter()
            .map(|&l| {
                let b = world.test_buffer(l);
                let lat = Latents::for_buffer(cae.clone(), &b)?;
                Ok((b, lat))
            })
            .collect::<Result<Vec<_>, ActorError>>()?;
        Ok(TestSet { levels })
    }

    /// Evaluates `policy` on every level.
    pub fn evaluate(
        &self,
        policy: &Policy,
        episodes: usize,
        parallel: usize,
        seed: u64,
    ) -> Result<Vec<LevelResult>, ActorError> {
        self.levels
            .iter()
            .map(|(b, l)| evaluate_level(policy, b, l, episodes, parallel, seed).map(|r| r.0))
            .collect()
    }
}

fn append_jsonl(path: &Path, v: &impl Serialize) -> Result<(), ActorError> {
    let io = |op, source| ActorError::Io {
        op,
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| io("open", e))?;
    let line = serde_json::to_string(v).map_err(|e| io("encode", std::io::Error::other(e)))?;
    writeln!(f, "{line}").map_err(|e| io("write", e))
}

/// The file the evaluator appends each evaluation to (the learning curve).
pub const CURVE_FILE: &str = "evaluations.jsonl";

/// The learner step of the last readable evaluation in a curve file, if any. The evaluator of a
/// resumed run continues its curve from there instead of starting it again.
pub fn curve_last_step(path: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .filter_map(|l| serde_json::from_str::<Evaluation>(l).ok())
        .map(|e| e.learner_step)
        .max()
}

/// The evaluator role: evaluates whenever the weights advance by `every_updates` learner
/// updates (appending to `dir/evaluations.jsonl` and reporting to the learner), and once the
/// learner reports `finished`, evaluates its final weights with `episodes` per level and
/// returns that evaluation. Returns `None` if stopped by `shutdown` first.
pub async fn run_evaluator(
    cfg: EvalConfig,
    world: WorldConfig,
    cae: SharedEncoder,
    learner: LearnerClient<AuthChannel>,
    dir: PathBuf,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<Option<Evaluation>, ActorError> {
    cfg.validate().map_err(ActorError::Config)?;
    world.validate().map_err(ActorError::Config)?;
    std::fs::create_dir_all(&dir).map_err(|source| ActorError::Io {
        op: "create",
        path: dir.clone(),
        source,
    })?;
    let tests = {
        let (cae, world, levels) = (cae.clone(), world.clone(), cfg.levels.clone());
        let t = tokio::task::spawn_blocking(move || TestSet::new(cae, &world, &levels));
        Arc::new(t.await.map_err(|e| ActorError::Join(e.to_string()))??)
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let (wtx, mut wrx) = watch::channel::<Option<WeightsUpdate>>(None);
    let watcher = tokio::spawn(watch_weights(learner.clone(), wtx, stop_rx));
    let mut status_client = learner;
    let mut last_eval_step: Option<u64> = curve_last_step(&dir.join(CURVE_FILE));
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    tokio::pin!(shutdown);

    let eval = |w: WeightsUpdate, episodes: usize, is_final: bool| {
        let (tests, cfg) = (tests.clone(), cfg.clone());
        async move {
            tokio::task::spawn_blocking(move || -> Result<Evaluation, ActorError> {
                let policy = Policy::from_bytes(&w.actor, model::Device::Cpu)?;
                let levels = tests.evaluate(&policy, episodes, cfg.parallel_envs, cfg.seed)?;
                Ok(Evaluation {
                    learner_step: w.learner_step,
                    weights_version: w.version,
                    levels,
                    is_final,
                })
            })
            .await
            .map_err(|e| ActorError::Join(e.to_string()))?
        }
    };

    let result = loop {
        tokio::select! {
            _ = &mut shutdown => break None,
            changed = wrx.changed() => {
                if changed.is_err() { break None; }
                let w = wrx.borrow_and_update().clone();
                let Some(w) = w else { continue };
                let due = cfg.every_updates > 0
                    && last_eval_step.is_none_or(|s| w.learner_step >= s + cfg.every_updates);
                if due {
                    let e = eval(w.clone(), cfg.curve_episodes, false).await?;
                    last_eval_step = Some(w.learner_step);
                    append_jsonl(&dir.join(CURVE_FILE), &e)?;
                    tracing::info!(step = e.learner_step, success = ?e.levels.iter().map(|l| (l.level.name(), l.success)).collect::<Vec<_>>(), "evaluation");
                    report(&mut status_client, &e).await;
                }
            }
            _ = tick.tick() => {
                let mut req = tonic::Request::new(wire::GetStatusRequest {});
                req.set_timeout(Duration::from_secs(5));
                let Ok(status) = status_client.get_status(req).await else { continue };
                let status = status.into_inner();
                let held = wrx.borrow().clone();
                if status.finished
                    && let Some(w) = held
                    && w.version >= status.weights_version
                {
                    let e = eval(w, cfg.episodes, true).await?;
                    append_jsonl(&dir.join(CURVE_FILE), &e)?;
                    report(&mut status_client, &e).await;
                    break Some(e);
                }
            }
        }
    };
    let _ = stop_tx.send(true);
    watcher.abort();
    Ok(result)
}

async fn report(client: &mut LearnerClient<AuthChannel>, e: &Evaluation) {
    let mut req = tonic::Request::new(e.to_wire());
    req.set_timeout(Duration::from_secs(5));
    if let Err(status) = client.report_evaluation(req).await {
        tracing::warn!(%status, "could not report the evaluation to the learner");
    }
}
