//! Evaluation: the deterministic policy on the test episodes (unseen workspaces, drawn as the
//! report's evaluation drew them, [`env::TestLevel`]), the report's Tables I–III columns per
//! level with the SL columns split by both straight-line tests ([`SlSplit`]: the report's box
//! test and the physical one), and the evaluator role that follows training.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use env::{Env, Episode, Level, Recorder, TestEpisode, TestLevel};
use learner_client::{EvaluationReport, LearnerClient, LevelReport, Weights};
use model::Policy;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::config::{EvalConfig, WorldConfig};
use crate::latent::{Latents, SharedEncoder};
use crate::weights::watch_weights;
use crate::{ACT_DIM, ActorError, LATENT_DIM, Observation};

/// Success split by one straight-line test. Fractions in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlSplit {
    /// Episodes the test calls straight-line feasible.
    pub feasible_episodes: usize,
    /// feasible_episodes / episodes.
    pub feasible: f64,
    /// Success on the feasible episodes; None when there are none.
    pub success_sl: Option<f64>,
    /// Success on the other episodes; None when there are none.
    pub success_no_sl: Option<f64>,
}

/// One row of the report's Tables I–III, with the SL columns for both straight-line tests.
/// Fractions in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LevelResult {
    pub level: Level,
    pub episodes: usize,
    pub success: f64,
    /// The report's clearance-box walk ([`env::sl_box`]).
    pub sl_box: SlSplit,
    /// The straight policy under the world's collision rule ([`env::sl_physical`]).
    pub sl_physical: SlSplit,
    /// Mean steps per episode.
    pub mean_length: f64,
    /// Episodes by outcome name.
    pub outcomes: BTreeMap<String, usize>,
    /// Which test loop flew the episodes: false, the policy saw its true position every step;
    /// true, the authors' loop ([`Rollouts::stale_position`]). Absent in files written before
    /// the option existed, which all used the true position.
    #[serde(default)]
    pub stale_position: bool,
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

/// One evaluated episode with both straight-line verdicts: a line of `hwr evaluate
/// --episodes-out` (the episode JSONL schema plus `sl_box` and `sl_physical`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluatedEpisode {
    #[serde(flatten)]
    pub episode: Episode,
    /// The report's clearance-box walk calls the start–goal line feasible.
    pub sl_box: bool,
    /// The straight policy reaches the goal under the collision rule.
    pub sl_physical: bool,
}

/// A time-out counts as circling the goal when its last [`ORBIT_STEPS`] positions are all within
/// this many cells of the goal (reaching it needs 1), and as stalled elsewhere when they are all
/// within this many cells of its last position instead.
pub const ORBIT_RADIUS: f64 = 2.5;
/// See [`ORBIT_RADIUS`].
pub const ORBIT_STEPS: usize = 10;

impl EvaluatedEpisode {
    /// A time-out whose last [`ORBIT_STEPS`] positions all lie within [`ORBIT_RADIUS`] of the
    /// goal: the policy came close and circled instead of stepping in.
    pub fn circled_the_goal(&self) -> bool {
        self.ended_timed_out_near(self.episode.goal)
    }

    /// A time-out that did not circle the goal but whose last [`ORBIT_STEPS`] positions all lie
    /// within [`ORBIT_RADIUS`] of its last one: the policy stopped somewhere else (often in a
    /// two-cycle, stepping back and forth) rather than wandering until the time ran out.
    pub fn stalled_elsewhere(&self) -> bool {
        self.episode
            .positions
            .last()
            .is_some_and(|&last| self.ended_timed_out_near(last))
            && !self.circled_the_goal()
    }

    /// A time-out whose last [`ORBIT_STEPS`] positions all lie within [`ORBIT_RADIUS`] of `point`.
    fn ended_timed_out_near(&self, point: [f64; 2]) -> bool {
        let e = &self.episode;
        e.outcome == env::Outcome::Timeout
            && e.positions.len() >= ORBIT_STEPS
            && e.positions[e.positions.len() - ORBIT_STEPS..]
                .iter()
                .all(|p| (p[0] - point[0]).hypot(p[1] - point[1]) <= ORBIT_RADIUS)
    }

    /// Runs both straight-line tests on the episode's grid, start and goal.
    pub fn new(episode: Episode) -> EvaluatedEpisode {
        let (g, s, t) = (&episode.grid, episode.start, episode.goal);
        EvaluatedEpisode {
            sl_box: env::sl_box(g, s, t),
            sl_physical: env::sl_physical(g, s, t),
            episode,
        }
    }
}

impl SlSplit {
    /// The split of `episodes` (success, feasible) pairs.
    pub fn of(episodes: impl Iterator<Item = (bool, bool)>) -> SlSplit {
        let (mut n, mut sl, mut ok_sl, mut ok_no_sl) = (0usize, 0usize, 0usize, 0usize);
        for (success, feasible) in episodes {
            n += 1;
            sl += feasible as usize;
            ok_sl += (success && feasible) as usize;
            ok_no_sl += (success && !feasible) as usize;
        }
        SlSplit {
            feasible_episodes: sl,
            feasible: frac(sl, n).unwrap_or(0.0),
            success_sl: frac(ok_sl, sl),
            success_no_sl: frac(ok_no_sl, n - sl),
        }
    }

    /// As the learner is told it.
    pub fn to_report(&self) -> learner_client::SlSplit {
        learner_client::SlSplit {
            feasible_episodes: self.feasible_episodes as u32,
            feasible: self.feasible,
            success_sl: self.success_sl,
            success_no_sl: self.success_no_sl,
        }
    }
}

fn frac(a: usize, b: usize) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

impl LevelResult {
    /// As the learner is told it (without the outcome counts).
    pub fn to_report(&self) -> LevelReport {
        LevelReport {
            level: self.level.name().to_string(),
            episodes: self.episodes as u32,
            success: self.success,
            mean_length: self.mean_length,
            sl_box: self.sl_box.to_report(),
            sl_physical: self.sl_physical.to_report(),
        }
    }
}

impl Evaluation {
    /// As the learner is told it.
    pub fn to_report(&self) -> EvaluationReport {
        EvaluationReport {
            learner_step: self.learner_step,
            weights_version: self.weights_version,
            levels: self.levels.iter().map(LevelResult::to_report).collect(),
            is_final: self.is_final,
        }
    }

    /// The report's table, one row per level, percentages: total success, then the SL columns
    /// split by the report's box test, then split by the physical test (ours).
    pub fn table(&self) -> String {
        let pct = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.1}%", 100.0 * v));
        let split = |t: &SlSplit| {
            format!(
                "{:>12} {:>7} {:>7}",
                pct(Some(t.feasible)),
                pct(t.success_sl),
                pct(t.success_no_sl)
            )
        };
        let mut s = format!(
            "{:<26} {:<28} {:<28}\n{:<8} {:>8} {:>8} {:>12} {:>7} {:>7} {:>12} {:>7} {:>7} {:>11}\n",
            "",
            "  report's box test",
            "  physical test (ours)",
            "level",
            "episodes",
            "total",
            "SL feasible",
            "SL",
            "no SL",
            "SL feasible",
            "SL",
            "no SL",
            "mean steps"
        );
        for l in &self.levels {
            s += &format!(
                "{:<8} {:>8} {:>8} {} {} {:>11.1}\n",
                l.level.name(),
                l.episodes,
                pct(Some(l.success)),
                split(&l.sl_box),
                split(&l.sl_physical),
                l.mean_length
            );
        }
        s
    }
}

/// How [`evaluate_level`] flies its episodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rollouts {
    /// How many test episodes.
    pub episodes: usize,
    /// How many fly at once (one batched forward per step).
    pub parallel: usize,
    /// The test seed: the same episodes every time ([`TestLevel::episodes`]).
    pub seed: u64,
    /// Gaussian noise N(0, σ) added to each action component before the environment normalises
    /// it, as the actors explore (`actor.sigma`). 0 is the deterministic policy: the report's
    /// evaluation, and every figure of the tables. The noise draws follow from `seed`.
    pub sigma: f64,
    /// The authors' test loop (their sixth defect, `docs/levels.md`): from the second step on
    /// the policy acts on the position of one step earlier, a_0 = π(p_0), a_k = π(p_(k−1)).
    /// The report's tables were measured this way; false (the default) is the true position.
    pub stale_position: bool,
}

impl Rollouts {
    /// `episodes` deterministic episodes, `parallel` at a time, on the test seed `seed`.
    pub fn deterministic(episodes: usize, parallel: usize, seed: u64) -> Rollouts {
        Rollouts {
            episodes,
            parallel,
            seed,
            sigma: 0.0,
            stale_position: false,
        }
    }
}

/// Runs `run.episodes` episodes of `policy` on the test episodes of `test` (deterministic
/// unless `run.sigma` > 0). `latents` are those of `test`'s bases; an episode whose grid differs
/// from its base's (a hard episode's passage) is encoded here. Returns the table row and the
/// episodes with their straight-line verdicts.
pub fn evaluate_level(
    policy: &Policy,
    observation: Observation,
    test: &TestLevel,
    latents: &Latents,
    run: Rollouts,
) -> Result<(LevelResult, Vec<EvaluatedEpisode>), ActorError> {
    let Rollouts {
        episodes,
        parallel,
        seed,
        sigma,
        stale_position,
    } = run;
    if episodes == 0 || parallel == 0 {
        return Err(ActorError::Config(
            "episodes and parallel must be at least 1".into(),
        ));
    }
    if !crate::config::valid_sigma(sigma) {
        return Err(ActorError::Config(format!(
            "the evaluation's action noise sigma must be finite and >= 0, got {sigma}"
        )));
    }
    let mut noise = (sigma > 0.0).then(|| {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        // Not the stream the test episodes are drawn from.
        rng.set_stream(3);
        let normal = rand_distr::Normal::new(0.0, sigma).expect("sigma is finite and > 0");
        (rng, normal)
    });
    observation
        .check_policy(policy.obs_dim())
        .map_err(ActorError::Config)?;
    let all = test.episodes(episodes, seed)?;
    let bases = &test.bases().workspaces;
    let own: Vec<usize> = (0..all.len())
        .filter(|&i| all[i].grid != bases[all[i].index].grid)
        .collect();
    let encoded = latents.encode(&own.iter().map(|&i| all[i].grid).collect::<Vec<_>>())?;
    let mut lat: Vec<&[f32; LATENT_DIM]> = all.iter().map(|e| latents.of(e.index)).collect();
    for (k, &i) in own.iter().enumerate() {
        lat[i] = &encoded[k];
    }
    let mut done: Vec<Episode> = Vec::with_capacity(episodes);
    let d = observation.dim();
    let mut obs = vec![0f32; parallel * d];
    for (chunk, lat) in all.chunks(parallel).zip(lat.chunks(parallel)) {
        let mut envs: Vec<Env> = chunk
            .iter()
            .map(TestEpisode::env)
            .collect::<Result<_, env::EnvError>>()?;
        let mut recs: Vec<Option<Recorder>> = envs.iter().map(|e| Some(Recorder::new(e))).collect();
        let mut finished: Vec<Option<Episode>> = vec![None; envs.len()];
        // What each episode's policy saw at its previous step (the stale loop's next input).
        let mut previous: Vec<Option<[f32; 4]>> = vec![None; envs.len()];
        loop {
            let active: Vec<usize> = (0..envs.len()).filter(|&i| finished[i].is_none()).collect();
            if active.is_empty() {
                break;
            }
            for (row, &i) in active.iter().enumerate() {
                let o = &mut obs[row * d..(row + 1) * d];
                let now = envs[i].obs_prefix();
                let seen = match previous[i] {
                    Some(before) if stale_position => before,
                    _ => now,
                };
                previous[i] = Some(now);
                observation.fill(o, &seen, envs[i].grid(), lat[i]);
            }
            let act = policy.act(&obs[..active.len() * d])?;
            for (row, &i) in active.iter().enumerate() {
                let mut a = [act[row * ACT_DIM] as f64, act[row * ACT_DIM + 1] as f64];
                if let Some((rng, normal)) = &mut noise {
                    use rand_distr::Distribution;
                    a[0] += normal.sample(rng);
                    a[1] += normal.sample(rng);
                }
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
    let done: Vec<EvaluatedEpisode> = done.into_iter().map(EvaluatedEpisode::new).collect();
    let mut result = summarise(test.level(), &done);
    result.stale_position = stale_position;
    Ok((result, done))
}

/// The table row of a set of evaluated episodes.
pub fn summarise(level: Level, episodes: &[EvaluatedEpisode]) -> LevelResult {
    let n = episodes.len();
    let mut steps = 0usize;
    let mut ok = 0usize;
    let mut outcomes = BTreeMap::new();
    for e in episodes {
        ok += e.episode.is_success() as usize;
        steps += e.episode.len();
        *outcomes
            .entry(e.episode.outcome.name().to_string())
            .or_default() += 1;
    }
    let split = |test: fn(&EvaluatedEpisode) -> bool| {
        SlSplit::of(episodes.iter().map(|e| (e.episode.is_success(), test(e))))
    };
    LevelResult {
        level,
        episodes: n,
        success: frac(ok, n).unwrap_or(0.0),
        sl_box: split(|e| e.sl_box),
        sl_physical: split(|e| e.sl_physical),
        mean_length: frac(steps, n).unwrap_or(0.0),
        outcomes,
        stale_position: false,
    }
}

/// The test levels evaluated, with the latents of their bases, and what the policy observes.
pub struct TestSet {
    pub levels: Vec<(TestLevel, Latents)>,
    pub observation: Observation,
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
                let t = world.test_level(l);
                let lat = Latents::for_buffer(cae.clone(), t.bases())?;
                Ok((t, lat))
            })
            .collect::<Result<Vec<_>, ActorError>>()?;
        Ok(TestSet {
            levels,
            observation: world.observation(),
        })
    }

    /// Evaluates `policy` on every level: `episodes` deterministic episodes of each, flown as
    /// `cfg` says (parallel environments, test seed, test loop).
    pub fn evaluate(
        &self,
        policy: &Policy,
        episodes: usize,
        cfg: &EvalConfig,
    ) -> Result<Vec<LevelResult>, ActorError> {
        self.levels
            .iter()
            .map(|(t, l)| {
                let run = Rollouts {
                    stale_position: cfg.stale_position,
                    ..Rollouts::deterministic(episodes, cfg.parallel_envs, cfg.seed)
                };
                evaluate_level(policy, self.observation, t, l, run).map(|r| r.0)
            })
            .collect()
    }
}

fn append_jsonl(path: &Path, v: &impl Serialize) -> Result<(), ActorError> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(durable::io("open", path))?;
    let line = serde_json::to_string(v)
        .map_err(|e| durable::io("encode", path)(std::io::Error::other(e)))?;
    writeln!(f, "{line}").map_err(durable::io("write", path))?;
    Ok(())
}

/// The file the evaluator appends each evaluation to (the learning curve).
pub const CURVE_FILE: &str = "evaluations.jsonl";

/// The fields of a level's result that are not scalars of the event files.
const NOT_SCALARS: &[&str] = &["level", "episodes", "stale_position"];

/// The evaluator's records: the curve file and its TensorBoard twin (`<run>/tb/evaluator`), where
/// each level's numbers are `eval/<level>/…` at the learner step (`final/<level>/…` for the
/// final evaluation, which has its own episode count).
struct Records {
    curve: PathBuf,
    events: tensorboard::EventWriter,
}

impl Records {
    fn open(run_dir: &Path) -> Result<Self, ActorError> {
        let events = tensorboard::EventWriter::open(&tensorboard::role_dir(run_dir, "evaluator"))?;
        Ok(Records {
            curve: run_dir.join(CURVE_FILE),
            events,
        })
    }

    fn append(&mut self, e: &Evaluation) -> Result<(), ActorError> {
        append_jsonl(&self.curve, e)?;
        let kind = if e.is_final { "final" } else { "eval" };
        let mut scalars = Vec::new();
        for l in &e.levels {
            let v = serde_json::to_value(l)
                .map_err(|err| durable::io("encode", &self.curve)(std::io::Error::other(err)))?;
            let prefix = format!("{kind}/{}", l.level.name());
            scalars.extend(tensorboard::scalars_from_json(&prefix, &v, NOT_SCALARS));
        }
        let step = i64::try_from(e.learner_step).unwrap_or(i64::MAX);
        if let Err(err) = self.events.write(step, &scalars) {
            tracing::warn!(error = %err, "cannot write the evaluation's TensorBoard events");
        }
        Ok(())
    }
}

/// The learner step of the last readable evaluation in a curve file, if any. The evaluator of a
/// resumed run continues its curve from there instead of starting it again.
pub fn curve_last_step(path: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .filter_map(|l| serde_json::from_str::<Evaluation>(l).ok())
        .map(|e| e.learner_step)
        .max()
}

/// The last readable final evaluation in a curve file, if any: an evaluator restarted after
/// writing it (killed before it could exit) returns it instead of evaluating the same weights
/// again.
pub fn curve_final(path: &Path) -> Option<Evaluation> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .rev()
        .filter_map(|l| serde_json::from_str::<Evaluation>(l).ok())
        .find(|e| e.is_final)
}

/// The evaluator role: evaluates whenever the weights advance by `every_updates` learner
/// updates (appending to `dir/evaluations.jsonl` and reporting to the learner), and once the
/// learner reports `finished`, evaluates its final weights with `episodes` per level and
/// returns that evaluation. Returns `None` if stopped by `shutdown` first.
pub async fn run_evaluator(
    cfg: EvalConfig,
    world: WorldConfig,
    cae: SharedEncoder,
    learner: LearnerClient,
    dir: PathBuf,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<Option<Evaluation>, ActorError> {
    cfg.validate().map_err(ActorError::Config)?;
    world.validate().map_err(ActorError::Config)?;
    std::fs::create_dir_all(&dir).map_err(durable::io("create", &dir))?;
    let mut records = Records::open(&dir)?;
    let tests = {
        let (cae, world, levels) = (cae.clone(), world.clone(), cfg.levels.clone());
        let t = tokio::task::spawn_blocking(move || TestSet::new(cae, &world, &levels));
        Arc::new(t.await.map_err(|e| ActorError::Join(e.to_string()))??)
    };
    let (stop_tx, stop_rx) = watch::channel(false);
    let (wtx, mut wrx) = watch::channel::<Option<Weights>>(None);
    let watcher = tokio::spawn(watch_weights(learner.clone(), wtx, stop_rx));
    let mut status_client = learner.call_timeout(Duration::from_secs(5));
    let mut last_eval_step: Option<u64> = curve_last_step(&dir.join(CURVE_FILE));
    let done_final = curve_final(&dir.join(CURVE_FILE));
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    tokio::pin!(shutdown);

    let eval = |w: Weights, episodes: usize, is_final: bool| {
        let (tests, cfg) = (tests.clone(), cfg.clone());
        async move {
            tokio::task::spawn_blocking(move || -> Result<Evaluation, ActorError> {
                // One libtorch thread, as the cluster gives the evaluator (see the actor's core).
                tch::set_num_threads(1);
                let policy = Policy::from_bytes(&w.actor, model::Device::Cpu)?;
                let levels = tests.evaluate(&policy, episodes, &cfg)?;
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
                    records.append(&e)?;
                    tracing::info!(step = e.learner_step, success = ?e.levels.iter().map(|l| (l.level.name(), l.success)).collect::<Vec<_>>(), "evaluation");
                    report(&mut status_client, &e).await;
                }
            }
            _ = tick.tick() => {
                let Ok(status) = status_client.status().await else { continue };
                let held = wrx.borrow().clone();
                if status.finished
                    && let Some(w) = held
                    && w.version >= status.weights_version
                {
                    if let Some(e) = done_final.as_ref().filter(|e| e.learner_step == w.learner_step) {
                        tracing::info!(step = e.learner_step, "the final evaluation of these weights is already in the curve");
                        report(&mut status_client, e).await;
                        break Some(e.clone());
                    }
                    let e = eval(w, cfg.episodes, true).await?;
                    records.append(&e)?;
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

async fn report(client: &mut LearnerClient, e: &Evaluation) {
    if let Err(e) = client.report_evaluation(e.to_report()).await {
        tracing::warn!(error = %e, "could not report the evaluation to the learner");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use env::{Grid, Rect};

    /// A straight-line episode (the straight policy) from `start` to `goal` in `grid`.
    fn straight(grid: Grid, start: [f64; 2], goal: [f64; 2]) -> EvaluatedEpisode {
        let mut env = Env::new(grid, Level::Medium, 1, start, goal).expect("a valid start");
        EvaluatedEpisode::new(env::run_episode(&mut env, env::straight_action).expect("runs"))
    }

    #[test]
    fn a_time_out_circling_the_goal_is_told_from_a_stall_elsewhere_and_from_wandering() {
        let (s, g) = ([5.5, 15.5], [12.5, 15.5]);
        let fly = |policy: fn(&Env) -> [f64; 2]| {
            let mut env = Env::new(Grid::empty(), Level::Medium, 1, s, g).expect("a valid start");
            EvaluatedEpisode::new(env::run_episode(&mut env, policy).expect("runs"))
        };
        // Up and down, a step at a time.
        fn bob(e: &Env) -> [f64; 2] {
            if (e.position()[1] - 15.5).abs() < 0.5 {
                [0.0, 1.0]
            } else {
                [0.0, -1.0]
            }
        }
        // Up to 2 cells short of the goal, then bobbing there: a two-cycle beside it.
        let circling = fly(|e| {
            if e.goal()[0] - e.position()[0] > 2.0 {
                [1.0, 0.0]
            } else {
                bob(e)
            }
        });
        assert_eq!(circling.episode.outcome, env::Outcome::Timeout);
        assert!(circling.circled_the_goal());
        assert!(
            !circling.stalled_elsewhere(),
            "circling the goal is counted once"
        );
        // Back and forth at the start: a time-out, but far from the goal: a stall elsewhere.
        let hovering = fly(bob);
        assert_eq!(hovering.episode.outcome, env::Outcome::Timeout);
        assert!(!hovering.circled_the_goal());
        assert!(hovering.stalled_elsewhere());
        // Wandering until the time runs out (round a square of 4 cells a side, 3 from the goal
        // at its nearest) is neither.
        let wandering = fly(|e| {
            let side = (e.steps() % 16 / 4) as usize;
            [[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]][side]
        });
        assert_eq!(wandering.episode.outcome, env::Outcome::Timeout);
        assert!(!wandering.circled_the_goal() && !wandering.stalled_elsewhere());
        // Reaching the goal is neither.
        let reached = straight(Grid::empty(), s, g);
        assert!(reached.episode.is_success() && !reached.circled_the_goal());
        assert!(!reached.stalled_elsewhere());
    }

    #[test]
    fn both_tests_split_success_on_their_own_episodes() {
        // A wall with a 6-cell gap: the straight line passes physically but not the box test.
        let mut gap = Grid::empty();
        gap.fill_rect(Rect::new(15, 0, 1, 32));
        gap.clear_rect(Rect::new(15, 12, 1, 6));
        let (s, g) = ([5.5, 15.5], [25.5, 15.5]);
        let through = straight(gap, s, g);
        assert!(through.episode.is_success() && through.sl_physical && !through.sl_box);
        let open = straight(Grid::empty(), s, g);
        assert!(open.episode.is_success() && open.sl_physical && open.sl_box);
        let blocked = straight(gap, [5.5, 5.5], [25.5, 5.5]);
        assert!(!blocked.episode.is_success() && !blocked.sl_physical && !blocked.sl_box);

        let r = summarise(Level::Medium, &[through, open, blocked]);
        assert_eq!((r.episodes, r.success), (3, 2.0 / 3.0));
        assert_eq!(
            r.sl_box,
            SlSplit {
                feasible_episodes: 1,
                feasible: 1.0 / 3.0,
                success_sl: Some(1.0),
                success_no_sl: Some(0.5),
            }
        );
        assert_eq!(
            r.sl_physical,
            SlSplit {
                feasible_episodes: 2,
                feasible: 2.0 / 3.0,
                success_sl: Some(1.0),
                success_no_sl: Some(0.0),
            }
        );
        // No infeasible episodes: the no-SL success is absent, not 0.
        let all_open = summarise(Level::Medium, &[straight(Grid::empty(), s, g)]);
        assert_eq!(all_open.sl_box.success_no_sl, None);
        assert_eq!(all_open.to_report().sl_box.success_no_sl, None);

        // The JSON names say which test each number is for.
        let v = serde_json::to_value(&r).unwrap();
        for test in ["sl_box", "sl_physical"] {
            for key in [
                "feasible_episodes",
                "feasible",
                "success_sl",
                "success_no_sl",
            ] {
                assert!(v[test].get(key).is_some(), "{test}.{key} in {v}");
            }
        }
        assert!(v.get("sl_feasible").is_none() && v.get("success_sl").is_none());
        let back: LevelResult = serde_json::from_value(v).unwrap();
        assert_eq!(back, r);

        // The table: the report's columns (box) first, then ours.
        let e = Evaluation {
            learner_step: 1,
            weights_version: 1,
            levels: vec![r],
            is_final: true,
        };
        let t = e.table();
        let header = t.lines().next().unwrap();
        assert!(
            header.find("box").unwrap() < header.find("physical").unwrap(),
            "{t}"
        );
        let row = t.lines().nth(2).unwrap();
        let cells: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(
            cells,
            [
                "medium",
                "3",
                "66.7%",
                "33.3%",
                "100.0%",
                "50.0%",
                "66.7%",
                "100.0%",
                "0.0%",
                format!("{:.1}", e.levels[0].mean_length).as_str()
            ],
            "{t}"
        );
    }

    #[test]
    fn evaluated_episode_lines_are_episode_lines_plus_both_verdicts() {
        let ep = straight(Grid::empty(), [5.5, 15.5], [25.5, 15.5]);
        let line = serde_json::to_string(&ep).unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(
            (v["sl_box"].as_bool(), v["sl_physical"].as_bool()),
            (Some(true), Some(true))
        );
        // A reader of the episode schema ignores the two fields.
        let plain: Episode = serde_json::from_str(&line).unwrap();
        assert_eq!(plain, ep.episode);
        plain.validate().unwrap();
        let back: EvaluatedEpisode = serde_json::from_str(&line).unwrap();
        assert_eq!(back, ep);
    }

    /// The stale loop, by the authors' README's formula: a_0 = π(p_0), a_k = π(p_(k−1)).
    #[test]
    fn the_stale_position_loop_acts_on_the_position_of_one_step_earlier() {
        use crate::latent::SharedEncoder;
        use std::sync::Mutex;
        let encoder: SharedEncoder = Arc::new(Mutex::new(model::Cae::new(
            0,
            [8, 8, 4, 4],
            model::Device::Cpu,
        )));
        let cfg = model::DdpgConfig {
            hidden: vec![16, 16],
            seed: 4,
            ..model::DdpgConfig::default()
        };
        let policy = model::Ddpg::new(cfg, model::Device::Cpu)
            .unwrap()
            .policy(model::Device::Cpu)
            .unwrap();
        let test = TestLevel::generate(Level::Medium, 6, 9, None);
        let latents = Latents::for_buffer(encoder, test.bases()).unwrap();
        let run = |stale_position| {
            let r = Rollouts {
                stale_position,
                ..Rollouts::deterministic(12, 5, 3)
            };
            evaluate_level(&policy, Observation::REPORT, &test, &latents, r).unwrap()
        };
        let ((stale, stale_eps), (fresh, fresh_eps)) = (run(true), run(false));
        assert!(stale.stale_position && !fresh.stale_position);
        // Every episode again by hand, one at a time.
        let mut differ = 0;
        for (k, ep) in test.episodes(12, 3).unwrap().iter().enumerate() {
            let mut env = ep.env().unwrap();
            let mut seen = env.obs_prefix();
            let mut positions = vec![env.position()];
            while !env.is_done() {
                let mut row = vec![0f32; Observation::REPORT.dim()];
                Observation::REPORT.fill(&mut row, &seen, env.grid(), latents.of(ep.index));
                let a = policy.act(&row).unwrap();
                seen = env.obs_prefix();
                env.step([a[0] as f64, a[1] as f64]).unwrap();
                positions.push(env.position());
            }
            // The evaluator's batched forwards round differently from one row's, by ~1e-7.
            let close = |a: &[[f64; 2]], b: &[[f64; 2]]| {
                a.len() == b.len()
                    && a.iter()
                        .zip(b)
                        .all(|(p, q)| (p[0] - q[0]).abs() < 1e-4 && (p[1] - q[1]).abs() < 1e-4)
            };
            assert!(
                close(&stale_eps[k].episode.positions, &positions),
                "episode {k}: {:?} vs {positions:?}",
                stale_eps[k].episode.positions
            );
            differ += !close(&fresh_eps[k].episode.positions, &positions) as usize;
        }
        assert!(
            differ > 0,
            "the stale loop flies other paths than the true one"
        );
        // What a file says of the loop, and an older file without the field.
        let mut v = serde_json::to_value(&stale).unwrap();
        assert_eq!(v["stale_position"], true);
        v.as_object_mut().unwrap().remove("stale_position");
        let old: LevelResult = serde_json::from_value(v).unwrap();
        assert!(!old.stale_position);
    }
}
