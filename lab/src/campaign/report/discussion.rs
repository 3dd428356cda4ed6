//! The discussion at the end of the report, every sentence of which is computed from the
//! results: per campaign, whether the report's claims hold (relabeling against none, rp against
//! ct on each level in the report's own order, how fast each learns, collapses after a peak,
//! our goals beyond the report), how the training episodes ended, and each relabeling under the
//! settings of several campaigns side by side.

use std::fmt::Write as _;

use env::Level;

use super::paper::{EMPTY_STRATEGIES, MEDIUM_STRATEGIES, TABLE_LEVELS, paper};
use super::runs::{
    Loaded, box_split, ci, kind, level_of, medium_order, mixed_settings, pct0, physical_split,
    settings, trained_on,
};
use crate::campaign::results::RunResult;
use crate::campaign::stats::{MeanCi, mean_ci};
use crate::campaign::status::human_duration;

/// Mean total success of `strategy` on `level` over the runs that have it.
fn mean_total(runs: &[&RunResult], strategy: &str, level: Level) -> Option<MeanCi> {
    mean_ci(
        &runs
            .iter()
            .filter(|r| kind(r).0 == strategy)
            .filter_map(|r| level_of(r, level))
            .map(|l| l.success)
            .collect::<Vec<_>>(),
    )
}

/// A per-level figure of an evaluation (total success, a split's No-SL success, ...).
type Of = fn(&actor::LevelResult) -> Option<f64>;

/// The relabeling among `strategies` whose seeds' mean of `f` on `level` is highest (the first
/// on a tie), with that mean.
fn best_of<'a>(
    runs: &[&RunResult],
    strategies: impl Iterator<Item = &'a str>,
    level: Level,
    f: Of,
) -> Option<(&'a str, f64)> {
    strategies
        .filter_map(|s| mean_of(runs, s, level, f).map(|v| (s, v)))
        .fold(None, |b, x| match b {
            Some(b) if b.1 >= x.1 => Some(b),
            _ => Some(x),
        })
}

fn mean_of(
    runs: &[&RunResult],
    strategy: &str,
    level: Level,
    f: impl Fn(&actor::LevelResult) -> Option<f64>,
) -> Option<f64> {
    mean_ci(
        &runs
            .iter()
            .filter(|r| kind(r).0 == strategy)
            .filter_map(|r| level_of(r, level))
            .filter_map(f)
            .collect::<Vec<_>>(),
    )
    .map(|m| m.mean)
}

/// The first learner step at which a curve's success on `level` reaches `target`.
fn steps_to(r: &RunResult, level: Level, target: f64) -> Option<u64> {
    r.curve
        .iter()
        .filter(|e| !e.is_final)
        .find(|e| level_of_eval(e, level).is_some_and(|s| s >= target))
        .map(|e| e.learner_step)
}

fn level_of_eval(e: &actor::Evaluation, level: Level) -> Option<f64> {
    e.levels
        .iter()
        .find(|l| l.level == level)
        .map(|l| l.success)
}

/// Success that fell from its peak: (peak, final, step of the peak), when the final value is
/// more than 20 points below the curve's peak.
fn collapse(r: &RunResult, level: Level) -> Option<(f64, f64, u64)> {
    let pts: Vec<(u64, f64)> = r
        .curve
        .iter()
        .filter(|e| !e.is_final)
        .filter_map(|e| level_of_eval(e, level).map(|s| (e.learner_step, s)))
        .collect();
    let (peak_step, peak) = pts
        .iter()
        .copied()
        .fold(None, |m: Option<(u64, f64)>, p| match m {
            Some(m) if m.1 >= p.1 => Some(m),
            _ => Some(p),
        })?;
    let last = level_of(r, level).map(|l| l.success)?;
    (peak - last > 0.2).then_some((peak, last, peak_step))
}

/// How the training episodes ended, per training level and relabeling (shares summed over its
/// runs' actors): shows what an agent learned to do where it learned nothing else (e.g. hover
/// until the time-out). Runs trained on another level are never summed together: an empty
/// workspace's episodes would drown a medium run's.
fn training_outcomes(md: &mut String, runs: &[&RunResult]) {
    for level in [Level::Medium, Level::Empty] {
        training_outcomes_on(md, &trained_on(runs, level), level);
    }
}

fn training_outcomes_on(md: &mut String, runs: &[&RunResult], level: Level) {
    let mut parts = Vec::new();
    for s in medium_order(runs) {
        let mut sum = std::collections::BTreeMap::<&str, u64>::new();
        for r in runs.iter().filter(|r| kind(r).0 == s) {
            for (k, v) in &r.train_outcomes {
                *sum.entry(k.as_str()).or_default() += v;
            }
        }
        let n: u64 = sum.values().sum();
        if n == 0 {
            continue;
        }
        let share = |k: &str| 100.0 * sum.get(k).copied().unwrap_or(0) as f64 / n as f64;
        parts.push(format!(
            "{s} goal {:.1}%, time-out {:.1}%, collision {:.1}%, wall {:.1}%",
            share("goal"),
            share("timeout"),
            share("collision"),
            share("wall")
        ));
    }
    if !parts.is_empty() {
        let _ = writeln!(
            md,
            "- How training episodes on {} ended (all actors, all seeds): {}.",
            level.name(),
            parts.join("; ")
        );
    }
}

/// Which of the report's claims hold here, computed from the data.
pub(super) fn discussion(md: &mut String, loaded: &[Loaded]) {
    let _ = writeln!(md, "## Discussion (computed from the results above)\n");
    let mut any = false;
    for l in loaded {
        let runs: Vec<&RunResult> = l.runs.iter().filter_map(|(_, r)| r.as_ref()).collect();
        let medium = trained_on(&runs, Level::Medium);
        let empty = trained_on(&runs, Level::Empty);
        if medium.is_empty() && empty.is_empty() {
            continue;
        }
        any = true;
        let _ = writeln!(md, "### Campaign `{}`\n", l.campaign.name);
        let missing = l.runs.iter().filter(|(_, r)| r.is_none()).count();
        if missing > 0 {
            let _ = writeln!(
                md,
                "- {missing} of {} runs are not in the results yet; what follows uses the others.",
                l.runs.len()
            );
        }
        if !empty.is_empty() {
            for s in EMPTY_STRATEGIES {
                if let Some(m) = mean_total(&empty, s, Level::Empty) {
                    let _ = writeln!(
                        md,
                        "- Empty workspace, `{s}`: {:.1}% final success{}.",
                        100.0 * m.mean,
                        if s == "sl" {
                            if m.mean >= 0.99 {
                                " — the report's expectation (straight-line relabeling reaches 100%) holds"
                            } else {
                                " — the report expected 100%; not reached here"
                            }
                        } else {
                            ""
                        }
                    );
                }
            }
        }
        let mixed = mixed_settings(&medium);
        if !mixed.is_empty() {
            let _ = writeln!(
                md,
                "- Runs of one relabeling differ in their settings here ({}), so the report's claims \
                 and our goals are not computed for this campaign, whose means would mix them; \
                 \"One relabeling under several settings\" below sets them side by side.",
                mixed.join("; ")
            );
        } else if !medium.is_empty() {
            medium_claims(md, &medium);
        }
        // Collapse (e.g. with the report's gamma 0.99), on any level.
        let mut collapsed = Vec::new();
        for r in &runs {
            for lv in r.evaluation.levels.iter().map(|l| l.level) {
                if let Some((peak, last, at)) = collapse(r, lv) {
                    collapsed.push(format!(
                        "`{}` on {} (peak {:.1}% at step {at}, final {:.1}%, gamma {})",
                        r.name,
                        lv.name(),
                        100.0 * peak,
                        100.0 * last,
                        r.config.ddpg.gamma
                    ));
                }
            }
        }
        if collapsed.is_empty() {
            let gammas: Vec<String> = {
                let mut g: Vec<String> = runs
                    .iter()
                    .map(|r| r.config.ddpg.gamma.to_string())
                    .collect();
                g.sort();
                g.dedup();
                g
            };
            let _ = writeln!(
                md,
                "- No run's success fell more than 20 points below its curve's peak (gamma {}).",
                gammas.join(", ")
            );
        } else {
            let _ = writeln!(
                md,
                "- Success fell more than 20 points below its peak (a collapse) in: {}.",
                collapsed.join("; ")
            );
        }
        training_outcomes(md, &runs);
        let total: f64 = runs.iter().map(|r| r.campaign.wall_s).sum();
        let _ = writeln!(
            md,
            "- Wall time: {} over {} run{} (each run's is in the runs table).\n",
            human_duration(total),
            runs.len(),
            if runs.len() == 1 { "" } else { "s" }
        );
    }
    if !any {
        let _ = writeln!(md, "No results yet.\n");
    }
    across_campaigns(md, loaded);
}

/// Each relabeling trained on medium under more than one group of settings (another campaign,
/// or other settings in one): its total success on every level under each, so that what the
/// settings do is read beside what the relabeling does.
pub(super) fn across_campaigns(md: &mut String, loaded: &[Loaded]) {
    // (relabeling, campaign, settings) -> runs, in the order first met.
    type Key = (String, String, String);
    let mut groups: Vec<(Key, Vec<&RunResult>)> = Vec::new();
    for l in loaded {
        let runs: Vec<&RunResult> = l.runs.iter().filter_map(|(_, r)| r.as_ref()).collect();
        for r in trained_on(&runs, Level::Medium) {
            let key = (kind(r).0, l.campaign.name.clone(), settings(r));
            match groups.iter_mut().find(|(k, _)| *k == key) {
                Some((_, rs)) => rs.push(r),
                None => groups.push((key, vec![r])),
            }
        }
    }
    let mut strategies: Vec<&str> = Vec::new();
    for ((s, _, _), _) in &groups {
        if !strategies.contains(&s.as_str()) {
            strategies.push(s);
        }
    }
    let mut lines = Vec::new();
    for s in strategies {
        let mine: Vec<_> = groups.iter().filter(|((g, _, _), _)| g == s).collect();
        if mine.len() < 2 {
            continue;
        }
        let parts: Vec<String> = mine
            .iter()
            .map(|((_, campaign, how), rs)| {
                let levels: Vec<String> = TABLE_LEVELS
                    .iter()
                    .map(|&lv| ci(mean_total(rs, s, lv)))
                    .collect();
                format!(
                    "`{campaign}` {} ({} run{}; {how})",
                    levels.join(" / "),
                    rs.len(),
                    if rs.len() == 1 { "" } else { "s" }
                )
            })
            .collect();
        lines.push(format!(
            "- `{s}`, total success easy / medium / hard: {}.",
            parts.join("; ")
        ));
    }
    if lines.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "### One relabeling under several settings
"
    );
    let _ = writeln!(
        md,
        "Trained on medium; 1000 test episodes per level; mean ± 95% interval where there are \
         seeds.\n"
    );
    for line in lines {
        let _ = writeln!(md, "{line}");
    }
    let _ = writeln!(md);
}

/// Which of rp and ct is ahead, given their totals.
fn order(rp: f64, ct: f64) -> &'static str {
    if rp > ct {
        "rp ahead"
    } else if ct > rp {
        "ct ahead"
    } else {
        "even"
    }
}

fn medium_claims(md: &mut String, runs: &[&RunResult]) {
    let seeded = MEDIUM_STRATEGIES
        .iter()
        .any(|s| runs.iter().filter(|r| kind(r).0 == *s).count() > 1);
    let mean = |s: &str, lv: Level| mean_total(runs, s, lv);
    let relabel = ["ct", "ct+zigzag-filter", "rp", "rp+zigzag-filter"];
    // 1. Relabeling beats none (the report: "about 10%").
    for lv in TABLE_LEVELS {
        let Some(none) = mean("none", lv) else {
            continue;
        };
        let diffs: Vec<(String, f64)> = relabel
            .iter()
            .filter_map(|s| mean(s, lv).map(|m| (s.to_string(), 100.0 * (m.mean - none.mean))))
            .collect();
        if diffs.is_empty() {
            continue;
        }
        let better = diffs.iter().filter(|d| d.1 > 0.0).count();
        let _ = writeln!(
            md,
            "- {}: relabeling vs none (the report: relabeling helps, about 10 points): {} of {} \
             relabeling strategies beat none ({}).",
            lv.name(),
            better,
            diffs.len(),
            diffs
                .iter()
                .map(|(s, d)| format!("{s} {d:+.1}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    // 2. rp against ct: whether ours are in the report's own order on each level.
    for lv in TABLE_LEVELS {
        if let (Some(rp), Some(ct), Some(p_rp), Some(p_ct)) = (
            mean("rp", lv),
            mean("ct", lv),
            paper("rp", lv),
            paper("ct", lv),
        ) {
            let overlap = match (rp.half_width, ct.half_width) {
                (Some(a), Some(b)) => {
                    if (rp.mean - ct.mean).abs() > a + b {
                        " (intervals disjoint)"
                    } else {
                        " (intervals overlap)"
                    }
                }
                _ => "",
            };
            let theirs = order(p_rp.total, p_ct.total);
            let ours = order(rp.mean, ct.mean);
            let _ = writeln!(
                md,
                "- {}: rp vs ct (the report: rp {} vs ct {}, {theirs}): ours {:.1} vs {:.1}, \
                 {ours}{overlap} — {}.",
                lv.name(),
                pct0(p_rp.total),
                pct0(p_ct.total),
                100.0 * rp.mean,
                100.0 * ct.mean,
                if ours == theirs {
                    "the report's order holds"
                } else {
                    "the report's order does not hold"
                }
            );
        }
    }
    // 3. Learning speed: updates to reach none's final medium success.
    if let Some(none_final) = mean("none", Level::Medium) {
        let mut parts = Vec::new();
        for s in MEDIUM_STRATEGIES {
            let steps: Vec<f64> = runs
                .iter()
                .filter(|r| kind(r).0 == s)
                .filter_map(|r| steps_to(r, Level::Medium, none_final.mean))
                .map(|s| s as f64)
                .collect();
            let n = runs.iter().filter(|r| kind(r).0 == s).count();
            if n == 0 {
                continue;
            }
            parts.push(match mean_ci(&steps) {
                Some(m) if steps.len() == n => format!("{s} {:.0}", m.mean),
                Some(m) => format!("{s} {:.0} ({} of {n} runs got there)", m.mean, steps.len()),
                None => format!("{s} never"),
            });
        }
        let _ = writeln!(
            md,
            "- Learning speed (the report: much faster with relabeling): learner updates until the \
             medium curve first reaches no-relabeling's final {:.1}%{}: {}.",
            100.0 * none_final.mean,
            if seeded { " (mean over seeds)" } else { "" },
            parts.join(", ")
        );
    }
    // 4. The goals: our best beats the report's best column on every level.
    let goals = [
        (Level::Easy, 96.0, "total"),
        (Level::Medium, 70.0, "total"),
        (Level::Hard, 40.0, "total"),
        (Level::Medium, 31.0, "No SL (box)"),
    ];
    for (lv, target, what) in goals {
        let f: Of = if what == "total" {
            |l| Some(l.success)
        } else {
            |l| box_split(l).no_sl
        };
        if let Some((s, v)) = best_of(runs, MEDIUM_STRATEGIES.iter().copied(), lv, f) {
            let _ = writeln!(
                md,
                "- Goal: our best on {} {what} beats the report's best ({target:.0}%): ours {:.1}% \
                 (`{s}`) — {}.",
                lv.name(),
                100.0 * v,
                if 100.0 * v > target { "met" } else { "not met" }
            );
        }
    }
    // 4b. Beyond the report (issue 15): the same totals over every relabeling of the campaign,
    // ours included, and detours a straight line cannot fly.
    let beyond: [(Level, &str, f64, Of); 5] = [
        (Level::Easy, "total", 96.0, |l| Some(l.success)),
        (Level::Medium, "total", 70.0, |l| Some(l.success)),
        (Level::Hard, "total", 40.0, |l| Some(l.success)),
        (Level::Medium, "No SL (physical)", 50.0, |l| {
            physical_split(l).and_then(|s| s.no_sl)
        }),
        (Level::Medium, "No SL (box)", 60.0, |l| box_split(l).no_sl),
    ];
    let order = medium_order(runs);
    for (lv, what, target, f) in beyond {
        if let Some((s, v)) = best_of(runs, order.iter().map(String::as_str), lv, f) {
            let (claim, met) = if what == "total" {
                (
                    format!("beats the report's best ({target:.0}%)"),
                    100.0 * v > target,
                )
            } else {
                (format!("reaches {target:.0}%"), 100.0 * v >= target)
            };
            let _ = writeln!(
                md,
                "- Goal beyond the report: our best relabeling (ours included) on {} {what} \
                 {claim}: ours {:.1}% (`{s}`) — {}.",
                lv.name(),
                100.0 * v,
                if met { "met" } else { "not met" }
            );
        }
    }
    // 5. The zig-zag filter.
    for (base, zz) in [("ct", "ct+zigzag-filter"), ("rp", "rp+zigzag-filter")] {
        let diffs: Vec<String> = TABLE_LEVELS
            .iter()
            .filter_map(|&lv| {
                Some(format!(
                    "{} {:+.1}",
                    lv.name(),
                    100.0 * (mean(zz, lv)?.mean - mean(base, lv)?.mean)
                ))
            })
            .collect();
        if !diffs.is_empty() {
            let _ = writeln!(
                md,
                "- Zig-zag filter, {zz} minus {base} (points of total success): {}.",
                diffs.join(", ")
            );
        }
    }
    // 6. What the box test hides on hard (NOTES.md: about half of hard "No SL" is a straight line).
    let hard_phys: Vec<f64> = runs
        .iter()
        .filter_map(|r| level_of(r, Level::Hard))
        .filter_map(|l| physical_split(l).map(|p| p.feasible))
        .collect();
    if let (Some(b), Some(p)) = (
        mean_ci(
            &runs
                .iter()
                .filter_map(|r| level_of(r, Level::Hard))
                .map(|l| box_split(l).feasible)
                .collect::<Vec<_>>(),
        ),
        mean_ci(&hard_phys),
    ) {
        let _ = writeln!(
            md,
            "- Hard test episodes a straight line solves: {:.1}% by the report's box test, {:.1}% \
             physically, so the box test's \"No SL\" column on hard holds many straight-line episodes.",
            100.0 * b.mean,
            100.0 * p.mean
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::campaign::report::tests::{campaign, run};

    #[test]
    fn one_relabeling_under_two_campaigns_settings_is_shown_side_by_side() {
        let (a, b) = (campaign("paper"), campaign("fast"));
        let mut slow = run("ct", 0, 0.6);
        slow.config.ddpg.hidden = vec![400, 300];
        slow.config.learner.total_updates = 800_000;
        let fast: Vec<(String, Option<RunResult>)> = (0..2)
            .map(|i| (format!("ct-{i}"), Some(run("ct", i, 0.8 + 0.02 * i as f64))))
            .collect();
        let only_once = ("rp".to_string(), Some(run("rp", 0, 0.7)));
        let loaded = [
            Loaded {
                campaign: &a,
                runs: vec![("ct".into(), Some(slow)), only_once],
            },
            Loaded {
                campaign: &b,
                runs: fast,
            },
        ];
        let mut md = String::new();
        across_campaigns(&mut md, &loaded);
        assert!(
            md.contains("### One relabeling under several settings"),
            "{md}"
        );
        let line = md
            .lines()
            .find(|l| l.starts_with("- `ct`"))
            .expect("a ct line");
        // The paper group: one run, its own figures and settings; the fast group: two seeds.
        assert!(
            line.contains("`paper` 60.0 / 50.0 / 40.0 (1 run; 800k updates, networks 400-300"),
            "{line}"
        );
        let fast_medium = mean_ci(&[0.7, 0.72]).unwrap();
        assert!(
            line.contains(&format!(
                "`fast` 81.0 ± {:.1}",
                100.0 * fast_medium.half_width.unwrap()
            )),
            "{line}"
        );
        assert!(line.contains(&ci(Some(fast_medium))), "{line}");
        assert!(
            !md.contains("- `rp`"),
            "rp has one group of settings only: {md}"
        );
        // One campaign and one group of settings: nothing to set side by side.
        let mut none = String::new();
        across_campaigns(&mut none, &loaded[1..]);
        assert!(none.is_empty(), "{none}");
    }
}
