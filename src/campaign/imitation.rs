//! The section of `docs/results.md` that says how far the agent's observation can take a policy:
//! `hwr imitate` results (`results/imitate/<label>/imitate.json`), the planner and the network
//! that clones it, beside the best RL run of the campaigns on the same split.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use actor::imitate::ImitationReport;
use env::Level;

use super::CampaignError;
use super::results::RunResult;

/// The folder of `results/` that holds one folder per `hwr imitate --out` run.
pub const IMITATE_DIR: &str = "imitate";
/// The file `hwr imitate` writes into its folder.
pub const REPORT_FILE: &str = "imitate.json";

/// One committed `hwr imitate` run.
#[derive(Clone, Debug)]
pub struct Imitation {
    /// Its folder's name.
    pub label: String,
    pub report: ImitationReport,
}

/// Reads `results_root/imitate/*/imitate.json`, by folder name; none if the folder is missing.
pub fn load(results_root: &Path) -> Result<Vec<Imitation>, CampaignError> {
    let Ok(entries) = std::fs::read_dir(results_root.join(IMITATE_DIR)) else {
        return Ok(Vec::new());
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join(REPORT_FILE).is_file())
        .collect();
    dirs.sort();
    dirs.into_iter()
        .map(|dir| {
            let path = dir.join(REPORT_FILE);
            let text = std::fs::read_to_string(&path).map_err(|source| CampaignError::Read {
                path: path.clone(),
                source,
            })?;
            let report = serde_json::from_str(&text).map_err(|e| CampaignError::Invalid {
                path: path.clone(),
                message: format!("not `hwr imitate` output: {e}"),
            })?;
            let label = dir
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            Ok(Imitation { label, report })
        })
        .collect()
}

/// The observation in words: the report's, or with range readings.
fn observation(rays: usize) -> String {
    match rays {
        0 => "report's (20)".to_string(),
        n => format!("+{n} rays ({})", actor::Observation::with_rays(n).dim()),
    }
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{:.1}", 100.0 * v))
}

/// The best physical No-SL success on `level` among `runs` (run name, fraction).
fn best_rl<'a>(runs: &[&'a RunResult], level: Level) -> Option<(&'a str, f64)> {
    runs.iter()
        .filter_map(|r| {
            let l = r.evaluation.levels.iter().find(|l| l.level == level)?;
            Some((r.name.as_str(), l.sl_physical.success_no_sl?))
        })
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Writes the section; nothing when there are no imitation results. `runs` are every campaign
/// run with results, for the comparison.
pub fn section(md: &mut String, imitations: &[Imitation], runs: &[&RunResult], root: &Path) {
    if imitations.is_empty() {
        return;
    }
    let _ = writeln!(md, "## What the observation supports: cloning a planner\n");
    let _ = writeln!(
        md,
        "The agent sees its position, the goal and 16 CAE numbers (the report's observation; \
         `[world] rays` adds range readings). Whether that is enough to fly \
         detours is a question about the observation, not about RL, so `hwr imitate` asks it \
         directly: the config's actor network is trained by supervised learning to imitate a \
         planner that knows the world's rules (A* over unit steps, `env::plan`), with DAgger \
         (each round flies the network and labels the states it reaches with the planner's next \
         step). Both are then evaluated on the test episodes of `hwr evaluate`. The planner's \
         figures are the ceiling of any policy (some episodes have no path within 50 steps). \
         Success %, planner / network; the split is the **physical** straight-line test unless \
         it says box. Made by `hwr imitate --config C --out {}/{IMITATE_DIR}/<label>` (options \
         below).\n",
        root.display()
    );
    let _ = writeln!(
        md,
        "| run | config | observation | level | episodes | total | SL (physical) | No SL (physical) | No SL (box) | best RL No SL (physical) |"
    );
    let _ = writeln!(md, "|{}", " --- |".repeat(10));
    for im in imitations {
        for p in &im.report.levels {
            let (pl, net) = (&p.planner, &p.network);
            let best = best_rl(runs, pl.level).map_or("–".into(), |(name, v)| {
                format!("{} (`{name}`)", pct(Some(v)))
            });
            let _ = writeln!(
                md,
                "| {} | `{}` | {} | {} | {} | {} / {} | {} / {} | {} / {} | {} / {} | {best} |",
                im.label,
                im.report.config,
                observation(im.report.rays),
                pl.level.name(),
                net.episodes,
                pct(Some(pl.success)),
                pct(Some(net.success)),
                pct(pl.sl_physical.success_sl),
                pct(net.sl_physical.success_sl),
                pct(pl.sl_physical.success_no_sl),
                pct(net.sl_physical.success_no_sl),
                pct(pl.sl_box.success_no_sl),
                pct(net.sl_box.success_no_sl),
            );
        }
    }
    let _ = writeln!(md);
    for im in imitations {
        let o = &im.report.options;
        let last = im.report.rounds.last();
        let _ = writeln!(
            md,
            "- `{}`: {} DAgger rounds after the planner's, {} training episodes and {} steps of \
             batch {} (lr {}) per round, seed {}; {} labelled states; last round's loss {}, its \
             roll-outs' success on the training workspaces {}%; {:.0} s.",
            im.label,
            o.rounds,
            o.episodes_per_round,
            o.steps_per_round,
            o.batch,
            o.lr,
            o.seed,
            last.map_or(0, |r| r.total_labelled),
            last.map_or("–".into(), |r| format!("{:.4}", r.loss)),
            pct(last.map(|r| r.rollout_success)),
            im.report.seconds
        );
        if let Some(p) = im
            .report
            .levels
            .iter()
            .find(|p| p.planner.level == Level::Medium)
            && let (Some(pl), Some(net)) = (
                p.planner.sl_physical.success_no_sl,
                p.network.sl_physical.success_no_sl,
            )
        {
            let rl = best_rl(runs, Level::Medium).map(|(_, v)| v);
            let _ = writeln!(
                md,
                "  - Medium episodes a straight line cannot solve (physical): the planner solves \
                 {}%, the network that imitates it on the {} observation {}%, the best RL \
                 run {}%. {}",
                pct(Some(pl)),
                observation(im.report.rays),
                pct(Some(net)),
                pct(rl),
                if net >= 0.5 {
                    "The observation supports the 50% goal: what RL lacks is the training signal."
                } else if pl >= 0.5 {
                    "The planner clears 50% but its clone on this observation does not: the \
                     observation, or this much supervision, is the limit before RL is."
                } else {
                    "Even the planner is below 50%: the goal exceeds what paths within 50 steps \
                     allow."
                }
            );
        }
    }
    let _ = writeln!(md);
}

#[cfg(test)]
mod tests {
    use super::*;
    use actor::imitate::{ImitateOptions, PlannerAndNetwork, Round};
    use actor::{LevelResult, SlSplit};

    fn level(level: Level, success: f64, no_sl_physical: f64, no_sl_box: f64) -> LevelResult {
        let split = |no_sl| SlSplit {
            feasible_episodes: 60,
            feasible: 0.6,
            success_sl: Some(0.95),
            success_no_sl: Some(no_sl),
        };
        LevelResult {
            level,
            episodes: 100,
            success,
            sl_box: split(no_sl_box),
            sl_physical: split(no_sl_physical),
            mean_length: 20.0,
            outcomes: Default::default(),
        }
    }

    fn report(network_no_sl: f64) -> ImitationReport {
        ImitationReport {
            config: "configs/paper/medium-ct.toml".into(),
            rays: 0,
            options: ImitateOptions {
                rounds: 2,
                episodes_per_round: 300,
                steps_per_round: 3000,
                batch: 256,
                lr: 1e-3,
                seed: 0,
            },
            rounds: vec![Round {
                round: 0,
                rolled_out_by: "planner".into(),
                rollout_success: 0.9,
                labelled: 9000,
                total_labelled: 9000,
                unlabelled: 12,
                loss: 0.0123,
            }],
            levels: vec![PlannerAndNetwork {
                planner: level(Level::Medium, 0.97, 0.91, 0.93),
                network: level(Level::Medium, 0.81, network_no_sl, 0.66),
            }],
            seconds: 420.0,
        }
    }

    #[test]
    fn the_section_reads_committed_runs_and_shows_planner_beside_network() {
        let dir = tempfile::tempdir().expect("tmp");
        assert!(load(dir.path()).expect("no folder is fine").is_empty());
        let run = dir.path().join(IMITATE_DIR).join("paper-medium");
        std::fs::create_dir_all(&run).expect("mkdir");
        crate::files::write_json(&run.join(REPORT_FILE), &report(0.42)).expect("write");
        // A folder without imitate.json is not a run.
        std::fs::create_dir_all(dir.path().join(IMITATE_DIR).join("empty")).expect("mkdir");
        let loaded = load(dir.path()).expect("loads");
        assert_eq!(loaded.len(), 1);
        assert_eq!(loaded[0].label, "paper-medium");
        assert_eq!(loaded[0].report, report(0.42));
        let mut md = String::new();
        section(&mut md, &loaded, &[], dir.path());
        assert!(
            md.contains("| paper-medium | `configs/paper/medium-ct.toml` | report's (20) | medium | 100 | 97.0 / 81.0 | 95.0 / 95.0 | 91.0 / 42.0 | 93.0 / 66.0 | – |"),
            "{md}"
        );
        assert!(md.contains("the planner solves 91.0%, the network that imitates it on the report's (20) observation 42.0%"), "{md}");
        assert!(
            md.contains("its clone on this observation does not"),
            "{md}"
        );
        let mut md = String::new();
        let high = vec![Imitation {
            label: "x".into(),
            report: ImitationReport {
                rays: 16,
                ..report(0.6)
            },
        }];
        section(&mut md, &high, &[], dir.path());
        assert!(md.contains("The observation supports the 50% goal"), "{md}");
        assert!(md.contains("| +16 rays (36) | medium |"), "{md}");
        // A report written before the field reads as the report's observation.
        let mut old = serde_json::to_value(report(0.42)).unwrap();
        old.as_object_mut().unwrap().remove("rays");
        let old: ImitationReport = serde_json::from_value(old).unwrap();
        assert_eq!(old.rays, 0);
        let mut none = String::new();
        section(&mut none, &[], &[], dir.path());
        assert!(none.is_empty());
    }

    #[test]
    fn a_file_that_is_not_imitate_output_is_an_error_naming_it() {
        let dir = tempfile::tempdir().expect("tmp");
        let run = dir.path().join(IMITATE_DIR).join("bad");
        std::fs::create_dir_all(&run).expect("mkdir");
        crate::files::write_bytes(&run.join(REPORT_FILE), b"{\"config\": 3}").expect("write");
        let err = load(dir.path()).expect_err("refused").to_string();
        assert!(
            err.contains("bad/imitate.json") && err.contains("not `hwr imitate` output"),
            "{err}"
        );
    }
}
