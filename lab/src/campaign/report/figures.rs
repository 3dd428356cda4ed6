//! The figures: Fig. 6 (runs trained on the empty workspace) and Fig. 7 (trained on medium) as
//! curves in the report's colours, for the caller to draw ([`Figure`]; `lab::plot::draw_figure`),
//! and the pictures of our relabelings (`docs/img/`) with the commands that drew them.

use std::fmt::Write as _;
use std::path::PathBuf;

use env::Level;

use super::paper::{EMPTY_STRATEGIES, TABLE_LEVELS, colour};
use super::runs::{kind, level_of, medium_order, mixed_settings, pct};
use crate::campaign::Campaign;
use crate::campaign::results::RunResult;

/// One curve of a figure.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text; `None` for further seeds of a strategy already in the legend.
    pub label: Option<String>,
    /// The strategy's colour; `None` (a run of a strategy whose runs differ in settings, named
    /// in the legend) takes the next colour of the plot's palette.
    pub rgb: Option<(u8, u8, u8)>,
    /// (level, learner step, success fraction, box-test No-SL success).
    pub points: Vec<(Level, u64, f64, Option<f64>)>,
}

/// A figure the report references, for the caller to draw (plotters lives in the binary).
#[derive(Clone, Debug)]
pub struct Figure {
    /// Relative to the markdown file's folder.
    pub file: PathBuf,
    pub levels: Vec<Level>,
    pub series: Vec<Series>,
}

/// Our relabelings' pictures (`docs/img/`, beside `docs/results.md`), each with the commands that
/// drew it: (strategy, file, what it shows, commands).
pub const PICTURES: [(&str, &str, &str, &str); 4] = [
    (
        "rp+block",
        "img/rp-block.png",
        "a random-policy episode, relabeled: the small obstacle right of the start stands on the \
         straight line to the goal, and the path is clear of it",
        "hwr relabel --strategy rp+block --level medium --policy random --count 2000 --seed 1 \
         --out F; hwr render --episodes F --index 54 --out P",
    ),
    (
        "bend",
        "img/bend.png",
        "a straight-policy collision, relabeled: the middle of the path is an arc",
        "hwr relabel --strategy bend --level medium --policy straight --count 2000 --seed 1 \
         --out F; hwr render --episodes F --index 126 --out P",
    ),
    (
        "bend+block",
        "img/bend-block.png",
        "the same collision: the arc, and a 2x2 obstacle on the straight line inside it",
        "hwr relabel --strategy bend+block --level medium --policy straight --count 2000 --seed \
         1 --out F; hwr render --episodes F --index 126 --out P",
    ),
    (
        "prefill",
        "img/prefill.png",
        "a synthetic pre-fill episode: an arc in the empty workspace, whose obstacle's lower bar \
         crosses the straight line right after the start",
        "hwr episodes --synthetic --count 1000 --seed 1 --out F; hwr render --episodes F --index \
         0 --out P",
    ),
];

/// The pictures of our relabelings, with their commands (the strategies themselves and their
/// counts: `docs/detours.md`).
pub(super) fn pictures_section(md: &mut String) {
    let _ = writeln!(
        md,
        "## Our relabelings, drawn
"
    );
    let _ = writeln!(
        md,
        "What each of our strategies builds from a failed episode (`docs/detours.md` describes \
         them and how often each does what it is for). Each picture was drawn by the commands \
         under it.\n"
    );
    for (strategy, file, what, commands) in PICTURES {
        let _ = writeln!(
            md,
            "- `{strategy}`: {what}.\n\n  ![{strategy}]({file})\n\n  `{commands}`\n"
        );
    }
}

/// Curves of `runs`, one colour per strategy, the legend naming each strategy once.
pub(super) fn series<S: AsRef<str>>(runs: &[&RunResult], order: &[S]) -> Vec<Series> {
    let mut out = Vec::new();
    for s in order {
        let s = s.as_ref();
        let mut first = true;
        let of_s: Vec<&RunResult> = runs.iter().copied().filter(|r| kind(r).0 == s).collect();
        let n = of_s.len();
        // Runs that differ in more than their seed are not seeds of one curve: each is named.
        let mixed = !mixed_settings(&of_s).is_empty();
        for r in of_s {
            out.push(Series {
                label: if mixed {
                    Some(r.name.clone())
                } else {
                    first.then(|| {
                        if n > 1 {
                            format!("{s} ({n} seeds)")
                        } else {
                            s.to_string()
                        }
                    })
                },
                rgb: (!mixed).then(|| colour(s)),
                points: r
                    .curve
                    .iter()
                    .flat_map(|e| {
                        e.levels.iter().map(move |l| {
                            (l.level, e.learner_step, l.success, l.sl_box.success_no_sl)
                        })
                    })
                    .collect(),
            });
            first = false;
        }
    }
    out
}

pub(super) fn fig6(
    md: &mut String,
    figures: &mut Vec<Figure>,
    c: &Campaign,
    runs: &[&RunResult],
    command: &str,
) {
    let file = PathBuf::from("figures").join(format!("{}-fig6.png", c.name));
    figures.push(Figure {
        file: file.clone(),
        levels: vec![Level::Empty],
        series: series(runs, &EMPTY_STRATEGIES),
    });
    let _ = writeln!(md, "### Fig. 6: sanity check in the empty workspace\n");
    let _ = writeln!(md, "![Fig. 6, campaign {}]({})\n", c.name, file.display());
    let _ = writeln!(
        md,
        "*Success on the empty test workspaces against learner updates (curve episodes per \
         point as in each config's `eval.curve_episodes`). Orange: no relabeling (`none`), dark \
         blue: cutting trajectory (`ct`), red: cutting trajectory with the zig-zag filter \
         (`ct+zigzag-filter`), light blue: straight line (`sl`), the report's colours. The \
         report's Fig. 6 shows the same four strategies; its data are not published, and its \
         text says only that straight-line relabeling was expected to reach 100% very fast.* \
         Made by `{command}`.\n"
    );
    let _ = writeln!(md, "| strategy | success on empty (final) | episodes |");
    let _ = writeln!(md, "| --- | --- | --- |");
    for s in EMPTY_STRATEGIES {
        for r in runs.iter().filter(|r| kind(r).0 == s) {
            if let Some(l) = level_of(r, Level::Empty) {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} |",
                    r.name,
                    pct(Some(l.success)),
                    l.episodes
                );
            }
        }
    }
    let _ = writeln!(md);
}

pub(super) fn fig7(
    md: &mut String,
    figures: &mut Vec<Figure>,
    c: &Campaign,
    runs: &[&RunResult],
    command: &str,
) {
    let file = PathBuf::from("figures").join(format!("{}-fig7.png", c.name));
    let mut levels: Vec<Level> = runs
        .iter()
        .flat_map(|r| {
            r.curve
                .iter()
                .flat_map(|e| e.levels.iter().map(|l| l.level))
        })
        .collect();
    levels.sort_by_key(|l| TABLE_LEVELS.iter().position(|t| t == l).unwrap_or(9));
    levels.dedup();
    figures.push(Figure {
        file: file.clone(),
        levels,
        series: series(runs, &medium_order(runs)),
    });
    let _ = writeln!(md, "### Fig. 7: training in medium workspaces\n");
    let _ = writeln!(md, "![Fig. 7, campaign {}]({})\n", c.name, file.display());
    let _ = writeln!(
        md,
        "*Success on the test workspaces of each level against learner updates. Orange: no \
         relabeling (`none`), dark blue: cutting trajectory (`ct`), red: cutting trajectory with \
         the zig-zag filter (`ct+zigzag-filter`), light blue: random passage (`rp`), pink: random \
         passage with the zig-zag filter (`rp+zigzag-filter`), the report's colours; seeds of one \
         strategy share its colour (runs of one strategy that differ in their settings each have \
         a colour of their own and their name in the legend); our strategies beyond the \
         report's: green `her-future`, purple `rp+block`, brown `bend`, olive `bend+block`, cyan \
         pre-filled, grey any other. \
         The report's Fig. 7 shows the same five strategies on \
         medium; its data are not published; its conclusion says that with relabeling the agent \
         learns much faster than without.* Made by `{command}`.\n"
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeds of one strategy are one legend entry in its colour; runs of one strategy that
    /// differ in their settings are each named, each in a colour of its own.
    #[test]
    fn runs_that_differ_in_settings_are_named_seeds_are_not() {
        use crate::campaign::report::tests::run;
        let seeds = [run("ct", 0, 0.5), run("ct", 1, 0.6)];
        let s = series(&seeds.iter().collect::<Vec<_>>(), &["ct"]);
        let labels: Vec<Option<&str>> = s.iter().map(|s| s.label.as_deref()).collect();
        assert_eq!(labels, [Some("ct (2 seeds)"), None]);
        assert!(s.iter().all(|s| s.rgb == Some(colour("ct"))));
        let mut other = run("none", 1, 0.6);
        other.config.ddpg.action_norm = model::ActionNorm::Batch;
        let mixed = [run("none", 0, 0.1), other];
        let s = series(&mixed.iter().collect::<Vec<_>>(), &["none"]);
        let labels: Vec<Option<&str>> = s.iter().map(|s| s.label.as_deref()).collect();
        assert_eq!(labels, [Some("none-seed0"), Some("none-seed1")]);
        assert!(s.iter().all(|s| s.rgb.is_none()));
    }

    /// The pictures the report links to are committed beside `docs/results.md`.
    #[test]
    fn every_picture_the_report_shows_is_committed() {
        let docs = crate::in_checkout().join("docs");
        let mut md = String::new();
        pictures_section(&mut md);
        for (strategy, file, _, _) in PICTURES {
            assert!(docs.join(file).is_file(), "{file} is missing");
            assert!(md.contains(&format!("![{strategy}]({file})")), "{md}");
        }
    }
}
