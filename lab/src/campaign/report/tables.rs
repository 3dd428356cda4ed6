//! The tables of a campaign's runs trained on medium: Tables I–III with our figures beside the
//! report's (one run per strategy), the table over seeds (mean and 95% t-interval per strategy
//! and level), and the table of each run (when one strategy's runs differ in settings).

use std::fmt::Write as _;

use super::paper::{MEDIUM_STRATEGIES, TABLE_LEVELS, paper};
use super::runs::{
    box_split, ci, kind, level_of, medium_order, pct, pct0, physical_split, setting_parts,
};
use crate::campaign::results::RunResult;
use crate::campaign::stats::mean_ci;

pub(super) fn tables(md: &mut String, runs: &[&RunResult]) {
    let numerals = ["I", "II", "III"];
    let has_physical = runs
        .iter()
        .flat_map(|r| r.evaluation.levels.iter())
        .any(|l| physical_split(l).is_some());
    for (i, level) in TABLE_LEVELS.iter().enumerate() {
        let _ = writeln!(
            md,
            "### Table {}: test accuracy on {} level workspaces\n",
            numerals[i],
            level.name()
        );
        let _ = write!(
            md,
            "| relabeling method | SL feasibility: report | ours (box) | total: report | ours | \
             SL: report | ours (box) | No SL: report | ours (box) |"
        );
        if has_physical {
            let _ = write!(
                md,
                " SL feasibility (physical) | SL (physical) | No SL (physical) |"
            );
        }
        let _ = writeln!(md, " episodes |");
        let cols = if has_physical { 13 } else { 10 };
        let _ = writeln!(md, "|{}", " --- |".repeat(cols));
        for s in MEDIUM_STRATEGIES {
            let Some(p) = paper(s, *level) else {
                continue;
            };
            let ours = runs
                .iter()
                .find(|r| kind(r).0 == s)
                .and_then(|r| level_of(r, *level));
            let b = ours.map(box_split);
            let _ = write!(
                md,
                "| {} (`{s}`) | {} | {} | {} | {} | {} | {} | {} | {} |",
                p.method,
                pct0(p.sl_feasible),
                pct(b.map(|b| b.feasible)),
                pct0(p.total),
                pct(ours.map(|l| l.success)),
                pct0(p.sl),
                pct(b.and_then(|b| b.sl)),
                pct0(p.no_sl),
                pct(b.and_then(|b| b.no_sl)),
            );
            if has_physical {
                let ph = ours.and_then(physical_split);
                let _ = write!(
                    md,
                    " {} | {} | {} |",
                    pct(ph.map(|p| p.feasible)),
                    pct(ph.and_then(|p| p.sl)),
                    pct(ph.and_then(|p| p.no_sl))
                );
            }
            let _ = writeln!(
                md,
                " {} |",
                ours.map_or("–".into(), |l| l.episodes.to_string())
            );
        }
        let _ = writeln!(md);
    }
}

/// Mean ± interval over the seeds of each strategy, per level.
/// One row a run and level, with the settings that tell the run apart: for a campaign whose
/// runs of one relabeling differ in more than their seed, where means over them would mix
/// settings ([`mixed_settings`]).
pub(super) fn runs_table(md: &mut String, runs: &[&RunResult]) {
    let _ = writeln!(
        md,
        "### Each run (its runs of one relabeling differ in their settings)\n"
    );
    // What most runs share is said once; each row names what is its own and what that replaces.
    let parts: Vec<Vec<String>> = runs.iter().map(|r| setting_parts(r)).collect();
    let common = common_settings(&parts);
    let own = |ps: &Vec<String>| {
        let o: Vec<&str> = ps
            .iter()
            .map(String::as_str)
            .filter(|p| !common.contains(p))
            .collect();
        let lacks: Vec<&str> = common
            .iter()
            .copied()
            .filter(|c| !ps.iter().any(|p| p == c))
            .collect();
        match (o.is_empty(), lacks.is_empty()) {
            (true, true) => "–".to_string(),
            (false, true) => o.join(", "),
            // A setting left out is the default's (ours): say what it replaces.
            (true, false) => format!("the default instead of {}", lacks.join(", ")),
            (false, false) => format!("{} instead of {}", o.join(", "), lacks.join(", ")),
        }
    };
    if !common.is_empty() {
        let every = common
            .iter()
            .all(|c| parts.iter().all(|ps| ps.iter().any(|p| p == c)));
        let _ = writeln!(
            md,
            "{}: {}.\n",
            if every {
                "Every run"
            } else {
                "Every run, unless its row says otherwise"
            },
            common.join(", ")
        );
    }
    let _ = writeln!(
        md,
        "| level | run | strategy | its own settings | total | SL (box) | No SL (box) | report's total | SL (physical) | No SL (physical) |"
    );
    let _ = writeln!(md, "|{}", " --- |".repeat(10));
    for level in TABLE_LEVELS {
        for (r, ps) in runs.iter().zip(&parts) {
            let Some(l) = level_of(r, level) else {
                continue;
            };
            let s = kind(r).0;
            let (b, ph) = (box_split(l), physical_split(l));
            let _ = writeln!(
                md,
                "| {} | {} | {s} | {} | {} | {} | {} | {} | {} | {} |",
                level.name(),
                r.name,
                own(ps),
                pct(Some(l.success)),
                pct(b.sl),
                pct(b.no_sl),
                paper(&s, level).map_or("–".into(), |p| pct0(p.total)),
                pct(ph.as_ref().and_then(|p| p.sl)),
                pct(ph.as_ref().and_then(|p| p.no_sl)),
            );
        }
    }
    let _ = writeln!(md);
}

/// The settings more than half of the runs hold, in the order first met: what an ablation's
/// rows are read against (each row then names only what it adds or lacks).
fn common_settings(parts: &[Vec<String>]) -> Vec<&str> {
    let mut common: Vec<&str> = Vec::new();
    for p in parts.iter().flatten() {
        let held = parts.iter().filter(|ps| ps.contains(p)).count();
        if 2 * held > parts.len() && !common.contains(&p.as_str()) {
            common.push(p);
        }
    }
    common
}

pub(super) fn seeds_table(md: &mut String, runs: &[&RunResult]) {
    let has_physical = runs
        .iter()
        .flat_map(|r| r.evaluation.levels.iter())
        .any(|l| physical_split(l).is_some());
    let _ = writeln!(
        md,
        "### Over seeds: mean ± 95% interval (Student t, n − 1 degrees of freedom)\n"
    );
    let _ = write!(
        md,
        "| level | strategy | seeds | total | SL (box) | No SL (box) | report's total | report's No SL |"
    );
    if has_physical {
        let _ = write!(md, " SL (physical) | No SL (physical) |");
    }
    let _ = writeln!(md);
    let _ = writeln!(
        md,
        "|{}",
        " --- |".repeat(if has_physical { 10 } else { 8 })
    );
    let order = medium_order(runs);
    for level in TABLE_LEVELS {
        for s in &order {
            let s = s.as_str();
            let ls: Vec<&actor::LevelResult> = runs
                .iter()
                .filter(|r| kind(r).0 == s)
                .filter_map(|r| level_of(r, level))
                .collect();
            if ls.is_empty() {
                continue;
            }
            let m = |f: &dyn Fn(&actor::LevelResult) -> Option<f64>| {
                mean_ci(&ls.iter().filter_map(|l| f(l)).collect::<Vec<_>>())
            };
            let p = paper(s, level);
            let _ = write!(
                md,
                "| {} | {s} | {} | {} | {} | {} | {} | {} |",
                level.name(),
                ls.len(),
                ci(m(&|l| Some(l.success))),
                ci(m(&|l| box_split(l).sl)),
                ci(m(&|l| box_split(l).no_sl)),
                p.map_or("–".into(), |p| pct0(p.total)),
                p.map_or("–".into(), |p| pct0(p.no_sl)),
            );
            if has_physical {
                let _ = write!(
                    md,
                    " {} | {} |",
                    ci(m(&|l| physical_split(l).and_then(|p| p.sl))),
                    ci(m(&|l| physical_split(l).and_then(|p| p.no_sl)))
                );
            }
            let _ = writeln!(md);
        }
    }
    let _ = writeln!(md);
}
