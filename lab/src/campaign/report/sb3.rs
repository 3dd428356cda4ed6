//! The section of `docs/results.md` that sets a peer beside us on our own world:
//! stable-baselines3's DDPG + `HerReplayBuffer` trained on `python/hwr-gym` by `scripts/sb3-her`
//! (`results/sb3-her/seed<N>.json`), beside the quick campaign's `her-future` and `ct` runs,
//! evaluated on the same test episodes.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use env::Level;
use serde::Deserialize;
use system::config::ExperimentConfig;

use super::files;
use super::runs::{Loaded, box_split, ci, kind, level_of, physical_split};
use crate::campaign::CampaignError;
use crate::campaign::results::RunResult;
use crate::campaign::stats::mean_ci;

/// The folder of `results/` that `scripts/sb3-her` writes its `seed<N>.json` files into.
pub const SB3_DIR: &str = "sb3-her";
/// The campaign whose runs the peer is compared with, and the strategies shown from it.
const OURS_CAMPAIGN: &str = "quick";
const OURS: [&str; 2] = ["her-future", "ct"];
const LEVELS: [Level; 3] = [Level::Easy, Level::Medium, Level::Hard];

/// One seed of `scripts/sb3-her`, as `scripts/sb3_her.py` writes it.
#[derive(Clone, Debug, Deserialize)]
pub struct Sb3Run {
    pub seed: u64,
    pub evaluation: Sb3Evaluation,
    pub updates: u64,
    pub env_steps: u64,
    /// Every setting the script ran with (the ones shared with our config are checked against
    /// the compared runs').
    pub settings: serde_json::Value,
    pub versions: BTreeMap<String, String>,
}

/// The final evaluation: our evaluator's rows, both straight-line splits included.
#[derive(Clone, Debug, Deserialize)]
pub struct Sb3Evaluation {
    pub levels: Vec<actor::LevelResult>,
}

/// Reads `results_root/sb3-her/seed<N>.json`, by seed; none if the folder is missing. A file
/// whose name does not match its seed is an error (a copy under the wrong name would count twice).
pub fn load(results_root: &Path) -> Result<Vec<Sb3Run>, CampaignError> {
    let mut runs: Vec<Sb3Run> = files::json_files(&results_root.join(SB3_DIR))
        .into_iter()
        .map(|path| {
            let run: Sb3Run = files::read_json(&path, "scripts/sb3-her")?;
            let want = format!("seed{}.json", run.seed);
            if path.file_name().is_none_or(|n| n.to_string_lossy() != want) {
                return Err(CampaignError::Invalid {
                    path,
                    message: format!("holds seed {}, so it must be {want}", run.seed),
                });
            }
            Ok(run)
        })
        .collect::<Result<_, _>>()?;
    runs.sort_by_key(|r| r.seed);
    Ok(runs)
}

/// The settings SB3 and our config both have, where `settings` differs from `config`: each as
/// `name: sb3 ≠ ours`.
fn mismatches(settings: &serde_json::Value, config: &ExperimentConfig) -> Vec<String> {
    let d = &config.ddpg;
    let hidden: Vec<serde_json::Value> = d.hidden.iter().map(|&h| h.into()).collect();
    let ours: [(&str, serde_json::Value); 11] = [
        ("hidden", hidden.into()),
        ("actor_lr", d.actor_lr.into()),
        ("critic_lr", d.critic_lr.into()),
        ("gamma", d.gamma.into()),
        ("tau", d.tau.into()),
        ("weight_decay", d.weight_decay.into()),
        ("batch_size", config.learner.batch_size.into()),
        ("updates", config.learner.total_updates.into()),
        ("sigma", config.actor.sigma.into()),
        ("train_level", config.world.train_level.name().into()),
        ("workspaces", config.world.buffer_size.into()),
    ];
    ours.into_iter()
        .filter_map(|(name, want)| {
            let got = settings
                .get(name)
                .cloned()
                .unwrap_or(serde_json::Value::Null);
            let same = match (got.as_f64(), want.as_f64()) {
                (Some(a), Some(b)) => (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                _ => got == want,
            };
            (!same).then(|| format!("{name}: {got} ≠ {want}"))
        })
        .collect()
}

fn steps_per_update(env_steps: f64, updates: f64) -> String {
    if updates > 0.0 {
        format!("{:.2}", env_steps / updates)
    } else {
        "–".into()
    }
}

/// One row: `system`, its seeds' level rows, and its real env steps and updates (means).
fn row(
    md: &mut String,
    level: Level,
    system: &str,
    rows: &[&actor::LevelResult],
    env_steps: Option<f64>,
    updates: f64,
) {
    let m = |f: &dyn Fn(&actor::LevelResult) -> Option<f64>| {
        ci(mean_ci(
            &rows.iter().filter_map(|l| f(l)).collect::<Vec<_>>(),
        ))
    };
    let _ = writeln!(
        md,
        "| {} | {system} | {} | {} | {} | {} | {} | {:.0}k | {} |",
        level.name(),
        rows.len(),
        m(&|l| Some(l.success)),
        m(&|l| box_split(l).no_sl),
        m(&|l| physical_split(l).and_then(|p| p.no_sl)),
        env_steps.map_or("–".into(), |s| format!("{:.0}k", s / 1000.0)),
        updates / 1000.0,
        env_steps.map_or("–".into(), |s| steps_per_update(s, updates)),
    );
}

fn mean(xs: impl Iterator<Item = f64>) -> Option<f64> {
    mean_ci(&xs.collect::<Vec<_>>()).map(|m| m.mean)
}

/// Writes the section; nothing when there are no SB3 results.
pub(super) fn section(md: &mut String, sb3: &[Sb3Run], loaded: &[Loaded], root: &Path) {
    if sb3.is_empty() {
        return;
    }
    let ours: Vec<(&str, Vec<&RunResult>)> = OURS
        .iter()
        .map(|&s| {
            let runs = loaded
                .iter()
                .filter(|l| l.campaign.name == OURS_CAMPAIGN)
                .flat_map(|l| l.runs.iter().filter_map(|(_, r)| r.as_ref()))
                .filter(|r| kind(r).0 == s)
                .collect();
            (s, runs)
        })
        .collect();
    let seeds: Vec<String> = sb3.iter().map(|r| r.seed.to_string()).collect();
    let versions = &sb3[0].versions;
    let version = |k: &str| versions.get(k).map_or("?", |v| v.as_str());
    let _ = writeln!(
        md,
        "## A peer on our world: stable-baselines3's DDPG + HER\n"
    );
    let _ = writeln!(
        md,
        "stable-baselines3 {} (DDPG with its `HerReplayBuffer`, goal strategy `future`, 4 \
         sampled goals per transition), trained on our world through the Gymnasium package \
         (`python/hwr-gym`, the shipped CAE's latent, unit steps) at our quick settings, by \
         `scripts/sb3-her --seed N` ({} {}; `{}/{SB3_DIR}/seed<N>.json`), and evaluated on \
         the evaluator's own test episodes (`hwr_gym.make_eval_env`: the same episodes as our \
         runs' final evaluation, deterministic, true position). Beside it, our quick campaign's \
         `her-future` (our HER: the same idea, relabeled at insertion) and `ct`. Success %, mean \
         ± 95% interval over seeds (Student t); **box** is the report's straight-line test, \
         **physical** ours.\n",
        version("stable_baselines3"),
        if seeds.len() == 1 { "seed" } else { "seeds" },
        seeds.join(", "),
        root.display(),
    );
    let mut all_mismatches = Vec::new();
    let mut missing = Vec::new();
    for (s, runs) in &ours {
        for r in runs {
            for run in sb3 {
                for m in mismatches(&run.settings, &r.config) {
                    all_mismatches.push(format!("seed {} against `{}`: {m}", run.seed, r.name));
                }
            }
        }
        if runs.is_empty() {
            missing.push(format!("`{s}`"));
        }
    }
    if all_mismatches.is_empty() {
        let _ = writeln!(
            md,
            "The settings both systems have are equal in every file shown (read from each \
             SB3 file and each run's `config.toml`): networks, both learning rates, γ, τ, \
             weight decay, batch, updates, exploration σ, the training level and its number of \
             workspaces.\n"
        );
    } else {
        let _ = writeln!(
            md,
            "**Not a like-for-like comparison:** {}.\n",
            all_mismatches.join("; ")
        );
    }
    if !missing.is_empty() {
        let _ = writeln!(
            md,
            "The `{OURS_CAMPAIGN}` campaign has no committed run of {} yet.\n",
            missing.join(" or ")
        );
    }
    let _ = writeln!(
        md,
        "| level | system | seeds | total | No SL (box) | No SL (physical) | real env steps | updates | env steps per update |"
    );
    let _ = writeln!(md, "|{}", " --- |".repeat(9));
    for level in LEVELS {
        let rows: Vec<&actor::LevelResult> = sb3
            .iter()
            .filter_map(|r| r.evaluation.levels.iter().find(|l| l.level == level))
            .collect();
        let steps = mean(sb3.iter().map(|r| r.env_steps as f64));
        let updates = mean(sb3.iter().map(|r| r.updates as f64)).unwrap_or(0.0);
        row(md, level, "SB3 DDPG + HER", &rows, steps, updates);
        for (s, runs) in &ours {
            let rows: Vec<&actor::LevelResult> =
                runs.iter().filter_map(|r| level_of(r, level)).collect();
            if rows.is_empty() {
                continue;
            }
            let steps = if runs.iter().all(|r| r.env_steps.is_some()) {
                mean(runs.iter().filter_map(|r| r.env_steps.map(|s| s as f64)))
            } else {
                None
            };
            let updates = mean(runs.iter().map(|r| r.learner_step as f64)).unwrap_or(0.0);
            row(md, level, &format!("ours, `{s}`"), &rows, steps, updates);
        }
    }
    let _ = writeln!(md);
    let gaps: Vec<String> = LEVELS
        .iter()
        .filter_map(|&level| {
            let theirs = mean(
                sb3.iter()
                    .filter_map(|r| r.evaluation.levels.iter().find(|l| l.level == level))
                    .map(|l| l.success),
            )?;
            let (_, runs) = &ours[0];
            let mine = mean(
                runs.iter()
                    .filter_map(|r| level_of(r, level))
                    .map(|l| l.success),
            )?;
            Some(format!("{} {:+.1}", level.name(), 100.0 * (theirs - mine)))
        })
        .collect();
    if !gaps.is_empty() {
        let _ = writeln!(
            md,
            "SB3's mean total success minus our `{}`'s, in points: {}.\n",
            ours[0].0,
            gaps.join(", ")
        );
    }
    let _ = writeln!(
        md,
        "Where the two differ (what the table does not hold equal; all of it in \
         `scripts/sb3_her.py`'s docstring):\n\n\
         - **One process against the distributed system.** SB3 alternates one environment step \
         and one gradient step in one process. Ours runs 2 actor processes of 8 environments, a \
         replay server and a learner, and the rate limiter holds the update rate to the insert \
         rate, so actors act with weights up to `publish_every` updates old; the last column \
         shows how many real steps each system took per update.\n\
         - **Where HER relabels.** SB3 relabels at sampling time (80% of a batch gets a later \
         achieved goal of the same episode) and stores only real steps; ours stores the \
         relabeled copies beside the real step, so the same 200k replay holds fewer real steps. \
         SB3 keeps the episode's done flag for a relabeled goal; ours ends the relabeled \
         episode where the new goal is reached.\n\
         - **Actions.** SB3's actor ends in tanh and the world makes its output a unit step; \
         ours normalises inside the network, so the critic sees the unit step taken.\n\
         - **Loss and initialisation.** SB3: squared error, no gradient clipping, PyTorch's \
         initialisation; ours: Huber (δ = 1), clipping at norm 1, output layers at 3e-3.\n\
         - **Wall time** is not compared: the runs shared this two-core machine with others.\n"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::report::tests::{campaign, run};

    fn settings_of(c: &ExperimentConfig) -> serde_json::Value {
        serde_json::json!({
            "hidden": c.ddpg.hidden, "actor_lr": c.ddpg.actor_lr, "critic_lr": c.ddpg.critic_lr,
            "gamma": c.ddpg.gamma, "tau": c.ddpg.tau, "weight_decay": c.ddpg.weight_decay,
            "batch_size": c.learner.batch_size, "updates": c.learner.total_updates,
            "sigma": c.actor.sigma, "train_level": c.world.train_level.name(),
            "workspaces": c.world.buffer_size,
        })
    }

    fn sb3_run(seed: u64, settings: serde_json::Value) -> Sb3Run {
        let levels = run("ct", 0, 0.6).evaluation.levels;
        Sb3Run {
            seed,
            evaluation: Sb3Evaluation { levels },
            updates: 200_000,
            env_steps: 202_000,
            settings,
            versions: [("stable_baselines3".to_string(), "9.9".to_string())].into(),
        }
    }

    #[test]
    fn equal_settings_match_and_a_changed_one_is_named() {
        let c = run("ct", 0, 0.5).config;
        assert_eq!(mismatches(&settings_of(&c), &c), Vec::<String>::new());
        let mut s = settings_of(&c);
        s["critic_lr"] = serde_json::json!(1e-3);
        s.as_object_mut().unwrap().remove("sigma");
        let m = mismatches(&s, &c);
        assert_eq!(m.len(), 2, "{m:?}");
        assert!(m[0].starts_with("critic_lr: 0.001 ≠"), "{m:?}");
        assert!(m[1].starts_with("sigma: null ≠"), "{m:?}");
    }

    #[test]
    fn the_section_has_a_row_per_level_and_system_and_says_when_settings_differ() {
        let c = campaign(OURS_CAMPAIGN);
        let ours = run("her-future", 0, 0.7);
        let settings = settings_of(&ours.config);
        let loaded = [Loaded {
            campaign: &c,
            runs: vec![("her-future-seed0".into(), Some(ours.clone()))],
        }];
        let sb3 = [sb3_run(0, settings.clone()), sb3_run(1, settings.clone())];
        let mut md = String::new();
        section(&mut md, &sb3, &loaded, Path::new("results"));
        assert!(md.contains("seeds 0, 1"), "{md}");
        assert!(md.contains("are equal in every file shown"), "{md}");
        assert!(
            md.contains("| medium | SB3 DDPG + HER | 2 | 50.0 ± 0.0 | 13.3 ± 0.0 |"),
            "{md}"
        );
        assert!(
            md.contains(
                "| medium | ours, `her-future` | 1 | 60.0 | 13.3 | 25.0 | 1k | 1k | 1.20 |"
            ),
            "{md}"
        );
        // No committed ct run: said, not hidden.
        assert!(
            md.contains("The `quick` campaign has no committed run of `ct` yet."),
            "{md}"
        );
        let mut other = settings;
        other["gamma"] = serde_json::json!(0.5);
        let mut md = String::new();
        section(&mut md, &[sb3_run(0, other)], &loaded, Path::new("results"));
        assert!(md.contains("**Not a like-for-like comparison:** seed 0 against `her-future-seed0`: gamma: 0.5 ≠"), "{md}");
        let mut md = String::new();
        section(&mut md, &[], &loaded, Path::new("results"));
        assert!(md.is_empty());
    }

    #[test]
    fn load_reads_by_seed_and_rejects_a_misnamed_or_bad_file() {
        let dir = tempfile::tempdir().unwrap();
        assert!(load(dir.path()).unwrap().is_empty());
        let sub = dir.path().join(SB3_DIR);
        std::fs::create_dir_all(&sub).unwrap();
        let file = |seed: u64| {
            serde_json::json!({
                "seed": seed, "updates": 10, "env_steps": 12, "settings": {},
                "versions": {"stable_baselines3": "2.9.2"},
                "evaluation": {"final": true, "levels": run("ct", 0, 0.5).evaluation.levels},
            })
            .to_string()
        };
        durable::write_atomic(&sub.join("seed1.json"), file(1).as_bytes()).unwrap();
        durable::write_atomic(&sub.join("seed0.json"), file(0).as_bytes()).unwrap();
        let runs = load(dir.path()).unwrap();
        assert_eq!(runs.iter().map(|r| r.seed).collect::<Vec<_>>(), [0, 1]);
        durable::write_atomic(&sub.join("seed2.json"), file(3).as_bytes()).unwrap();
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("holds seed 3, so it must be seed3.json"), "{e}");
        durable::write_atomic(&sub.join("seed2.json"), b"{}").unwrap();
        let e = load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("not scripts/sb3-her output"), "{e}");
    }

    /// The committed SB3 files load, and their shared settings are our quick runs'.
    #[test]
    fn the_committed_sb3_runs_are_at_the_quick_settings() {
        let root = crate::in_checkout();
        let runs = load(&root.join("results")).unwrap();
        assert!(!runs.is_empty());
        let ours =
            crate::campaign::results::read(&root.join("results/quick/her-future-seed0")).unwrap();
        for r in &runs {
            assert_eq!(mismatches(&r.settings, &ours.config), Vec::<String>::new());
            assert_eq!(r.evaluation.levels.len(), 3);
            assert!(r.evaluation.levels.iter().all(|l| l.episodes == 1000));
        }
    }
}
