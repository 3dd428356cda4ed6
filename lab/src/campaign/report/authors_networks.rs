//! The section of `docs/results.md` on the authors' own networks in our world: the nine
//! published networks (`assets/authors/`, `hwr import authors`), each on its levels, with the
//! true position and with the authors' stale-position test loop, both straight-line splits,
//! beside the report's figures. The evaluations are committed by `scripts/authors-networks`
//! (`results/authors-networks/<network>/<level>[-stale].json`, `hwr evaluate --json` output).

use std::fmt::Write as _;
use std::path::Path;

use env::Level;

use super::files;
use super::paper::{EMPTY_STRATEGIES, MEDIUM_STRATEGIES, TABLE_LEVELS, paper};
use super::runs::pct;
use crate::campaign::CampaignError;

/// The folder of `results/` that `scripts/authors-networks` writes.
pub const DIR: &str = "authors-networks";

/// One committed evaluation of one network on one level with one test loop.
#[derive(Clone, Debug)]
pub struct NetworkEval {
    /// The network's name: the report's run (`medium-ct`, `empty-sl`, …).
    pub network: String,
    pub result: actor::LevelResult,
}

/// Reads `results_root/authors-networks/*/*.json`, by network then file name; none if the folder
/// is missing.
pub fn load(results_root: &Path) -> Result<Vec<NetworkEval>, CampaignError> {
    let mut evals = Vec::new();
    for dir in files::subdirs(&results_root.join(DIR)) {
        let network = files::stem(&dir);
        for path in files::json_files(&dir) {
            let v: serde_json::Value = files::read_json(&path, "`hwr evaluate --json`")?;
            let invalid = |message: String| CampaignError::Invalid {
                path: path.clone(),
                message,
            };
            let result: actor::LevelResult = serde_json::from_value(v["result"].clone())
                .map_err(|e| invalid(format!("its `result` is not a level's result: {e}")))?;
            let want = format!(
                "{}{}",
                result.level.name(),
                if result.stale_position { "-stale" } else { "" }
            );
            if files::stem(&path) != want {
                return Err(invalid(format!(
                    "holds {want} (level and test loop), not what its name says"
                )));
            }
            evals.push(NetworkEval {
                network: network.clone(),
                result,
            });
        }
    }
    Ok(evals)
}

/// The report's strategy of a network's name (`medium-ct-zigzag-filter` → `ct+zigzag-filter`).
fn strategy_of(network: &str) -> Option<String> {
    let s = network
        .strip_prefix("medium-")
        .or_else(|| network.strip_prefix("empty-"))?;
    Some(s.replace("-zigzag-filter", "+zigzag-filter"))
}

/// How far our world's stale-loop totals are from the report's Tables I–III: the mean absolute
/// difference over the cells both have, the largest, and the number of cells.
pub fn fidelity(evals: &[NetworkEval]) -> Option<(f64, f64, usize)> {
    let diffs: Vec<f64> = evals
        .iter()
        .filter(|e| e.result.stale_position && e.network.starts_with("medium-"))
        .filter_map(|e| {
            let row = paper(&strategy_of(&e.network)?, e.result.level)?;
            Some((100.0 * e.result.success - row.total).abs())
        })
        .collect();
    if diffs.is_empty() {
        return None;
    }
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let max = diffs.iter().cloned().fold(0.0, f64::max);
    Some((mean, max, diffs.len()))
}

/// Appends the section (nothing when no evaluation is committed).
pub fn section(md: &mut String, evals: &[NetworkEval], results_root: &Path) {
    if evals.is_empty() {
        return;
    }
    let _ = writeln!(md, "## The authors' networks in our world\n");
    let _ = writeln!(
        md,
        "The report's authors' own trained networks (`assets/authors/`: the actors of its nine \
         runs and the CAE encoder they all used, exported unchanged from their repository; \
         `hwr import authors`), evaluated by `hwr evaluate` on our test episodes with their \
         encoder, 1000 per level (`scripts/authors-networks`, committed in \
         `{}/{DIR}/`). *stale* is the authors' test loop, in which the policy acts on its \
         position of one step earlier from the second step on, as the report's tables were \
         measured (`docs/levels.md`); *true* gives it its true position. Box and physical are the \
         two straight-line splits (SL / No SL). The report's figures are its Tables I–III \
         (box split).\n",
        results_root.display()
    );
    let _ = writeln!(
        md,
        "| network | level | report total (SL / No SL) | stale: total | box SL / No SL | physical SL / No SL | true: total | box SL / No SL | physical SL / No SL |"
    );
    let _ = writeln!(
        md,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    // The report's order: the medium runs as in Tables I–III, then the empty ones as in Fig. 6.
    let mut networks: Vec<&str> = evals.iter().map(|e| e.network.as_str()).collect();
    let order = |n: &&str| {
        let s = strategy_of(n).unwrap_or_default();
        let rank = |list: &[&str]| list.iter().position(|x| *x == s).unwrap_or(list.len());
        if n.starts_with("medium-") {
            (0, rank(&MEDIUM_STRATEGIES), n.to_string())
        } else {
            (1, rank(&EMPTY_STRATEGIES), n.to_string())
        }
    };
    networks.sort_by_key(order);
    networks.dedup();
    let levels: Vec<Level> = std::iter::once(Level::Empty).chain(TABLE_LEVELS).collect();
    for net in networks {
        for &level in &levels {
            let find = |stale: bool| {
                evals
                    .iter()
                    .find(|e| {
                        e.network == net
                            && e.result.level == level
                            && e.result.stale_position == stale
                    })
                    .map(|e| &e.result)
            };
            let (stale, true_pos) = (find(true), find(false));
            if stale.is_none() && true_pos.is_none() {
                continue;
            }
            let report = strategy_of(net)
                .filter(|_| net.starts_with("medium-"))
                .and_then(|s| paper(&s, level))
                .map_or("–".into(), |r| {
                    format!("{:.0} ({:.0} / {:.0})", r.total, r.sl, r.no_sl)
                });
            let cells = |r: Option<&actor::LevelResult>| match r {
                None => "– | – | –".to_string(),
                Some(r) => format!(
                    "{} | {} / {} | {} / {}",
                    pct(Some(r.success)),
                    pct(r.sl_box.success_sl),
                    pct(r.sl_box.success_no_sl),
                    pct(r.sl_physical.success_sl),
                    pct(r.sl_physical.success_no_sl)
                ),
            };
            let _ = writeln!(
                md,
                "| `{net}` | {level} | {report} | {} | {} |",
                cells(stale),
                cells(true_pos)
            );
        }
    }
    let _ = writeln!(md);
    if let Some((mean, max, n)) = fidelity(evals) {
        let _ = writeln!(
            md,
            "With the authors' test loop, the five medium networks' totals are {mean:.1} points \
             from the report's on average over the {n} cells of Tables I–III, {max:.1} at most \
             (one draw of 100 test workspaces against another moves a cell by about ±2.5).\n"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, net: &str, file: &str, level: &str, stale: bool, success: f64) {
        let split = serde_json::json!({"feasible_episodes": 1, "feasible": 0.5, "success_sl": 1.0, "success_no_sl": 0.25});
        let v = serde_json::json!({"checkpoint": "x", "result": {
            "level": level, "episodes": 1000, "success": success, "sl_box": split,
            "sl_physical": split, "mean_length": 20.0, "outcomes": {}, "stale_position": stale}});
        std::fs::create_dir_all(dir.join(DIR).join(net)).unwrap();
        durable::write_atomic(
            &dir.join(DIR).join(net).join(file),
            v.to_string().as_bytes(),
        )
        .unwrap();
    }

    #[test]
    fn the_section_sets_both_loops_beside_the_report_and_measures_the_gap() {
        let d = tempfile::tempdir().unwrap();
        write(
            d.path(),
            "medium-ct",
            "medium-stale.json",
            "medium",
            true,
            0.66,
        );
        write(d.path(), "medium-ct", "medium.json", "medium", false, 0.70);
        write(
            d.path(),
            "medium-none",
            "hard-stale.json",
            "hard",
            true,
            0.25,
        );
        write(d.path(), "empty-sl", "empty.json", "empty", false, 1.0);
        let evals = load(d.path()).unwrap();
        assert_eq!(evals.len(), 4);
        // medium-ct on medium: report 64, ours 66 (2 off); medium-none on hard: 31 vs 25 (6).
        let (mean, max, n) = fidelity(&evals).unwrap();
        assert_eq!(n, 2);
        assert!((mean - 4.0).abs() < 1e-9 && (max - 6.0).abs() < 1e-9);
        let mut md = String::new();
        section(&mut md, &evals, Path::new("results"));
        assert!(
            md.contains("| `medium-ct` | medium | 64 (93 / 23) | 66.0 | 100.0 / 25.0 | 100.0 / 25.0 | 70.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| `empty-sl` | empty | – | – | – | – | 100.0 |"),
            "{md}"
        );
        assert!(md.find("medium-none").unwrap() < md.find("medium-ct").unwrap());
        assert!(md.find("medium-ct").unwrap() < md.find("empty-sl").unwrap());
        assert!(md.contains("4.0 points from the report's on average over the 2 cells"));
        // A file whose contents do not match its name is refused.
        write(d.path(), "medium-ct", "easy.json", "hard", false, 0.5);
        let e = load(d.path()).unwrap_err().to_string();
        assert!(e.contains("not what its name says"), "{e}");
    }
}
