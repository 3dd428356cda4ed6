//! The section on the CAE: each evaluated CAE's reconstruction of each kind of workspace (pixel
//! accuracy and obstacle IoU, `results/cae/<label>.json` from `hwr cae eval --json`), and
//! whether it beats the shipped one on every test level.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Deserialize;

use super::files;
use crate::campaign::CampaignError;

/// The folder of `results/` that holds `hwr cae eval --json` outputs, one file per CAE.
pub const CAE_DIR: &str = "cae";

/// The shipped CAE, the reference the others are compared with.
pub(super) const SHIPPED_CAE: &str = "assets/cae.safetensors";

/// One CAE's evaluation (`hwr cae eval --json`, saved as `results/cae/<label>.json`).
#[derive(Clone, Debug, Deserialize)]
pub struct CaeEval {
    #[serde(skip)]
    pub label: String,
    pub weights: String,
    /// Level or hindsight source name → metrics.
    pub levels: BTreeMap<String, model::cae::Metrics>,
}

/// Reads `results_root/cae/*.json`, by file name; none if the folder is missing.
pub fn load_cae(results_root: &Path) -> Result<Vec<CaeEval>, CampaignError> {
    files::json_files(&results_root.join(CAE_DIR))
        .into_iter()
        .map(|path| {
            let mut e: CaeEval = files::read_json(&path, "`hwr cae eval --json`")?;
            e.label = files::stem(&path);
            Ok(e)
        })
        .collect()
}

/// The order CAE columns are shown in: the test levels, the training level, then hindsight.
const CAE_ORDER: [&str; 9] = [
    "easy",
    "medium",
    "hard",
    "train",
    "empty",
    "rp",
    "rp+block",
    "bend",
    "bend+block",
];

pub(super) fn cae_section(md: &mut String, cae: &[CaeEval], results_root: &Path) {
    if cae.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## The CAE on each kind of workspace
"
    );
    let _ = writeln!(
        md,
        "Pixel accuracy / obstacle IoU of each CAE's reconstruction on held-out workspaces, from \
         `hwr cae eval --weights W --levels … --workspaces N --json > {}/{CAE_DIR}/<label>.json`. \
         Hindsight columns (`rp`, `rp+block`, `bend`, `bend+block`) are workspaces those \
         strategies build from failed noisy straight-line episodes: what the agent sees of its \
         own relabeled data.\n",
        results_root.display()
    );
    let mut cols: Vec<&str> = CAE_ORDER
        .iter()
        .copied()
        .filter(|c| cae.iter().any(|e| e.levels.contains_key(*c)))
        .collect();
    for e in cae {
        for k in e.levels.keys() {
            if !cols.contains(&k.as_str()) {
                cols.push(k);
            }
        }
    }
    let _ = writeln!(md, "| CAE | weights | {} |", cols.join(" | "));
    let _ = writeln!(md, "|{}", " --- |".repeat(cols.len() + 2));
    for e in cae {
        let cells: Vec<String> = cols
            .iter()
            .map(|c| {
                e.levels.get(*c).map_or("–".into(), |m| {
                    format!("{:.3} / {:.3}", m.pixel_accuracy, m.obstacle_iou)
                })
            })
            .collect();
        let _ = writeln!(
            md,
            "| {} | `{}` | {} |",
            e.label,
            e.weights,
            cells.join(" | ")
        );
    }
    let _ = writeln!(md);
    let Some(shipped) = cae.iter().find(|e| e.weights == SHIPPED_CAE) else {
        return;
    };
    for e in cae.iter().filter(|e| e.weights != SHIPPED_CAE) {
        let diffs: Vec<(&str, f64)> = cols
            .iter()
            .filter_map(|c| {
                let (a, b) = (e.levels.get(*c)?, shipped.levels.get(*c)?);
                Some((*c, a.obstacle_iou - b.obstacle_iou))
            })
            .collect();
        let test: Vec<&(&str, f64)> = diffs
            .iter()
            .filter(|(c, _)| ["easy", "medium", "hard"].contains(c))
            .collect();
        let verdict = if test.is_empty() {
            "has no test level to compare on"
        } else if test.iter().all(|(_, d)| *d > 0.0) {
            "is better than the shipped CAE on every test level"
        } else {
            "is not better than the shipped CAE on every test level, so the shipped one stays the default"
        };
        let listed: Vec<String> = diffs.iter().map(|(c, d)| format!("{c} {d:+.3}")).collect();
        let _ = writeln!(
            md,
            "- `{}` {verdict}. Obstacle IoU against the shipped CAE: {}.",
            e.label,
            listed.join(", ")
        );
    }
    let _ = writeln!(md);
}
