//! The section of `docs/results.md` that says how far the agent's observation can take a policy:
//! `hwr imitate` results (`results/imitate/<label>/imitate.json`), the planner and the network
//! that clones it, beside the best RL run of the campaigns on the same split and the same
//! observation.

use std::fmt::Write as _;
use std::path::Path;

use actor::imitate::ImitationReport;
use env::Level;

use super::files;
use super::runs::pct;
use crate::campaign::CampaignError;
use crate::campaign::results::RunResult;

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
    files::subdirs(&results_root.join(IMITATE_DIR))
        .into_iter()
        .filter(|dir| dir.join(REPORT_FILE).is_file())
        .map(|dir| {
            let report = files::read_json(&dir.join(REPORT_FILE), "`hwr imitate`")?;
            let label = files::stem(&dir);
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

/// The best physical No-SL success on `level` among the `runs` that see the observation with
/// `rays` range readings, as (`campaign/run`, fraction). A clone is only compared with RL on the
/// observation it was given: the rays campaign's runs say nothing of the report's observation.
fn best_rl(runs: &[&RunResult], level: Level, rays: usize) -> Option<(String, f64)> {
    runs.iter()
        .filter(|r| r.config.world.rays == rays)
        .filter_map(|r| {
            let l = r.evaluation.levels.iter().find(|l| l.level == level)?;
            let name = format!("{}/{}", r.campaign.campaign, r.name);
            Some((name, l.sl_physical.success_no_sl?))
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
        "| run | config | observation | level | episodes | total | SL (physical) | No SL (physical) | No SL (box) | best RL No SL (physical), same observation |"
    );
    let _ = writeln!(md, "|{}", " --- |".repeat(10));
    for im in imitations {
        for p in &im.report.levels {
            let (pl, net) = (&p.planner, &p.network);
            let best = best_rl(runs, pl.level, im.report.rays).map_or("–".into(), |(name, v)| {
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
            let rl = best_rl(runs, Level::Medium, im.report.rays).map(|(_, v)| v);
            let _ = writeln!(
                md,
                "  - Medium episodes a straight line cannot solve (physical): the planner solves \
                 {}%, the network that imitates it on the {} observation {}%, {}. {}",
                pct(Some(pl)),
                observation(im.report.rays),
                pct(Some(net)),
                rl.map_or("no RL run on it in the results".into(), |v| format!(
                    "the best RL run on it {}%",
                    pct(Some(v))
                )),
                if net >= 0.5 && rl.is_some_and(|rl| rl >= 0.5) {
                    "The observation supports the 50% goal, and RL on it reaches it too."
                } else if net >= 0.5 {
                    "The observation supports the 50% goal: what RL lacks is the training signal."
                } else if pl >= 0.5 && rl.is_some_and(|rl| rl > net) {
                    "The planner clears 50%; RL on this observation already does better than this \
                     clone, so the clone is bounded by its supervision and does not show where \
                     the observation stops."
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
            stale_position: false,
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
        system::files::write_json(&run.join(REPORT_FILE), &report(0.42)).expect("write");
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
    fn the_clone_is_compared_with_rl_on_its_own_observation_only() {
        use crate::campaign::report::tests::run;
        // The report's observation: physical No-SL 25% (the helper's); with rays: 61%.
        let plain = run("ct", 0, 0.7);
        let mut rays = run("rp", 2, 0.9);
        rays.config.world.rays = 16;
        rays.campaign.campaign = "rays".into();
        for l in &mut rays.evaluation.levels {
            l.sl_physical.success_no_sl = Some(0.61);
        }
        let runs = [&plain, &rays];
        let ours = |r: usize| {
            let mut md = String::new();
            let im = Imitation {
                label: "p".into(),
                report: ImitationReport {
                    rays: r,
                    ..report(0.08)
                },
            };
            section(&mut md, &[im], &runs, Path::new("results"));
            md
        };
        let md = ours(0);
        assert!(md.contains("| 25.0 (`c/ct-seed0`) |"), "{md}");
        assert!(md.contains("the best RL run on it 25.0%"), "{md}");
        assert!(
            !md.contains("61.0"),
            "a rays run is not beside the report's observation: {md}"
        );
        // RL on this observation beats the clone: the clone does not bound the observation.
        assert!(
            md.contains("does not show where the observation stops"),
            "{md}"
        );
        let md = ours(16);
        assert!(md.contains("| 61.0 (`rays/rp-seed2`) |"), "{md}");
        // No run sees 8 rays: no comparison, and the older verdict.
        let md = ours(8);
        assert!(
            md.contains("| – |") && md.contains("8.0%, no RL run on it in the results."),
            "{md}"
        );
        assert!(
            md.contains("its clone on this observation does not"),
            "{md}"
        );
    }

    #[test]
    fn a_file_that_is_not_imitate_output_is_an_error_naming_it() {
        let dir = tempfile::tempdir().expect("tmp");
        let run = dir.path().join(IMITATE_DIR).join("bad");
        std::fs::create_dir_all(&run).expect("mkdir");
        system::files::write_bytes(&run.join(REPORT_FILE), b"{\"config\": 3}").expect("write");
        let err = load(dir.path()).expect_err("refused").to_string();
        assert!(
            err.contains("bad/imitate.json") && err.contains("not `hwr imitate` output"),
            "{err}"
        );
    }
}
