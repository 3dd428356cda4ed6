//! `docs/results.md`, generated from `results/` by `hwr campaign report`: never edited by hand.
//!
//! Layout: [`paper`] (the report's published Tables I–III, the reference figures), [`build`]
//! (campaigns + their committed results → the markdown and the figures to draw), the sections it
//! writes (runs and wall times; Fig. 6; Tables I–III beside the report's; the quick-settings
//! table over seeds; Fig. 7; the discussion, every sentence of which is computed from the data).
//!
//! Which runs go where is read from each run's config: trained on `empty` → Fig. 6; trained on
//! `medium` → Fig. 7 and the tables. A campaign whose strategies have one run each gives Tables
//! I–III; one with several seeds per strategy gives the table of means with 95% t-intervals.
//!
//! Success figures say which straight-line test split them: the report's **box test** (the
//! authors' clearance-box walk, the tables' "SL"/"No SL") and the **physical** one (the straight
//! line under the collision rule); see `../shared/paper/NOTES.md`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use env::Level;
use serde::Deserialize;

use super::results::{self, RunResult};
use super::stats::{MeanCi, mean_ci};
use super::status::human_duration;
use super::{Campaign, CampaignError};

/// One row of the report's Tables I–III, in percent.
#[derive(Clone, Copy, Debug)]
pub struct PaperRow {
    /// The report's name of the method.
    pub method: &'static str,
    /// Ours (`actor.strategy`).
    pub strategy: &'static str,
    pub level: Level,
    pub sl_feasible: f64,
    pub total: f64,
    pub sl: f64,
    pub no_sl: f64,
}

/// The report's name of each medium strategy, in [`MEDIUM_STRATEGIES`] order.
const PAPER_METHODS: [&str; 5] = ["No relabeling", "CT-No-ZZ", "CT-ZZ", "RP-No-ZZ", "RP-ZZ"];

/// The report's Tables I (easy), II (medium) and III (hard), agents trained on medium, 1000 test
/// episodes per level; "SL" split by the box test. Copied from `hwr-report.txt`. One line per
/// table, one `[SL feasible, total, SL, No SL]` per strategy in [`MEDIUM_STRATEGIES`] order.
#[rustfmt::skip]
const PAPER_TABLES: [[[f64; 4]; 5]; 3] = [
    [[89.0, 88.0, 91.0, 62.0], [90.0, 96.0, 99.0, 70.0], [87.0, 95.0, 99.0, 65.0], [89.0, 94.0, 98.0, 61.0], [87.0, 90.0, 95.0, 60.0]],
    [[55.0, 62.0, 91.0, 25.0], [58.0, 64.0, 93.0, 23.0], [54.0, 63.0, 94.0, 27.0], [59.0, 70.0, 97.0, 31.0], [59.0, 67.0, 93.0, 30.0]],
    [[1.0, 31.0, 100.0, 30.0], [1.0, 32.0, 75.0, 32.0], [1.0, 34.0, 100.0, 34.0], [1.0, 40.0, 100.0, 40.0], [1.0, 38.0, 80.0, 38.0]],
];

/// The report's row for `strategy` on `level`, if it has one (Tables I–III cover the five medium
/// strategies on easy, medium and hard).
pub fn paper(strategy: &str, level: Level) -> Option<PaperRow> {
    let i = MEDIUM_STRATEGIES.iter().position(|s| *s == strategy)?;
    let t = TABLE_LEVELS.iter().position(|l| *l == level)?;
    let [sl_feasible, total, sl, no_sl] = PAPER_TABLES[t][i];
    Some(PaperRow {
        method: PAPER_METHODS[i],
        strategy: MEDIUM_STRATEGIES[i],
        level,
        sl_feasible,
        total,
        sl,
        no_sl,
    })
}

/// The medium strategies in the report's row order.
pub const MEDIUM_STRATEGIES: [&str; 5] =
    ["none", "ct", "ct+zigzag-filter", "rp", "rp+zigzag-filter"];
/// The empty-workspace strategies of Fig. 6.
pub const EMPTY_STRATEGIES: [&str; 4] = ["none", "ct", "ct+zigzag-filter", "sl"];
/// The test levels of Tables I–III.
pub const TABLE_LEVELS: [Level; 3] = [Level::Easy, Level::Medium, Level::Hard];

/// The report's colours (Fig. 6 and 7 captions): orange none, dark blue ct, red
/// ct+zigzag-filter, light blue sl (Fig. 6) or rp (Fig. 7), pink rp+zigzag-filter.
pub fn colour(strategy: &str) -> (u8, u8, u8) {
    match strategy {
        "none" => (255, 127, 14),
        "ct" => (20, 40, 140),
        "ct+zigzag-filter" => (214, 39, 40),
        "sl" | "rp" => (90, 180, 235),
        "rp+zigzag-filter" => (230, 110, 190),
        // Ours, beyond the report.
        "her-future" => (44, 160, 44),
        "rp+block" => (148, 103, 189),
        "bend" => (140, 86, 75),
        "bend+block" => (188, 189, 34),
        s if s.ends_with("+prefill") => (23, 190, 207),
        _ => (110, 110, 110),
    }
}

/// The report's name of one of our strategies.
pub fn paper_method(strategy: &str) -> &'static str {
    match strategy {
        "sl" => "Straight line",
        s => MEDIUM_STRATEGIES
            .iter()
            .position(|m| *m == s)
            .map_or("–", |i| PAPER_METHODS[i]),
    }
}

/// One curve of a figure.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text; `None` for further seeds of a strategy already in the legend.
    pub label: Option<String>,
    pub rgb: (u8, u8, u8),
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

/// The generated report.
#[derive(Clone, Debug)]
pub struct Report {
    pub markdown: String,
    pub figures: Vec<Figure>,
}

/// The straight-line split of one level result: (feasible fraction, success on SL episodes,
/// success on the others).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Split {
    pub feasible: f64,
    pub sl: Option<f64>,
    pub no_sl: Option<f64>,
}

impl From<&actor::evaluate::SlSplit> for Split {
    fn from(s: &actor::evaluate::SlSplit) -> Split {
        Split {
            feasible: s.feasible,
            sl: s.success_sl,
            no_sl: s.success_no_sl,
        }
    }
}

/// The box-test split (the report's).
pub fn box_split(l: &actor::LevelResult) -> Split {
    Split::from(&l.sl_box)
}

/// The physical split (the straight line under the collision rule).
pub fn physical_split(l: &actor::LevelResult) -> Option<Split> {
    Some(Split::from(&l.sl_physical))
}

/// A run's relabeling (the strategy, `+prefill` when pre-filled) and training level, from its
/// config.
fn kind(r: &RunResult) -> (String, Level) {
    (
        r.config.actor.relabeling_label(),
        r.config.world.train_level,
    )
}

/// The runs of `runs` trained on `level`, in their order.
fn trained_on<'a>(runs: &[&'a RunResult], level: Level) -> Vec<&'a RunResult> {
    runs.iter()
        .copied()
        .filter(|r| kind(r).1 == level)
        .collect()
}

/// The relabelings among `runs`: the report's five (those present) in the report's order, then
/// ours in the order they first appear.
fn medium_order(runs: &[&RunResult]) -> Vec<String> {
    let mut out: Vec<String> = MEDIUM_STRATEGIES
        .iter()
        .filter(|s| runs.iter().any(|r| kind(r).0 == **s))
        .map(|s| s.to_string())
        .collect();
    for r in runs {
        let k = kind(r).0;
        if !out.contains(&k) {
            out.push(k);
        }
    }
    out
}

fn level_of(r: &RunResult, level: Level) -> Option<&actor::LevelResult> {
    r.evaluation.levels.iter().find(|l| l.level == level)
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{:.1}", 100.0 * v))
}

fn pct0(v: f64) -> String {
    format!("{v:.0}")
}

fn ci(m: Option<MeanCi>) -> String {
    match m {
        None => "–".into(),
        Some(m) => match m.half_width {
            Some(h) => format!("{:.1} ± {:.1}", 100.0 * m.mean, 100.0 * h),
            None => format!("{:.1}", 100.0 * m.mean),
        },
    }
}

/// A campaign with what `results/` holds of it.
pub struct Loaded<'a> {
    pub campaign: &'a Campaign,
    /// In the campaign's order; `None` for runs not in `results/` yet.
    pub runs: Vec<(String, Option<RunResult>)>,
}

/// Reads the committed results of `campaigns` under `results_root`.
pub fn load<'a>(
    campaigns: &'a [Campaign],
    results_root: &Path,
) -> Result<Vec<Loaded<'a>>, CampaignError> {
    campaigns
        .iter()
        .map(|c| {
            let runs = c
                .runs
                .iter()
                .map(|r| {
                    let dir = results::run_results_dir(results_root, &c.name, &r.name);
                    let res = if dir.join(results::SUMMARY).is_file() {
                        Some(results::read(&dir)?)
                    } else {
                        None
                    };
                    Ok((r.name.clone(), res))
                })
                .collect::<Result<Vec<_>, CampaignError>>()?;
            Ok(Loaded { campaign: c, runs })
        })
        .collect()
}

/// Builds the report. `command` is the command line that generates it (quoted in the file);
/// `out_dir` is the markdown file's folder (figure paths are relative to it).
pub fn build(
    loaded: &[Loaded],
    cae: &[CaeEval],
    imitations: &[super::imitation::Imitation],
    authors: &[super::authors_networks::NetworkEval],
    results_root: &Path,
    command: &str,
) -> Report {
    let mut md = String::new();
    let mut figures = Vec::new();
    let _ = writeln!(md, "# Results\n");
    let _ = writeln!(
        md,
        "<!-- Generated by `{command}` from {}/. Never edit by hand: change the code \
         (src/campaign/report.rs) or the results and regenerate. -->\n",
        results_root.display()
    );
    let _ = writeln!(
        md,
        "Generated by `{command}` from the committed results in `{root}/` (one folder per run: \
         `summary.json`, `evaluations.jsonl`, `config.toml`, `policy.safetensors`). Success rates \
         are percentages of the final evaluation's test episodes. \"SL\" / \"No SL\" split the \
         episodes by whether a straight line solves them: **box** is the report's clearance-box \
         test (its tables' split), **physical** the straight line under the collision rule \
         (`../shared/paper/NOTES.md`). Any shipped policy re-evaluates with \
         `hwr evaluate --policy {root}/<campaign>/<run>/policy.safetensors --level L --episodes N` \
         (the same test seed as the table).\n",
        root = results_root.display()
    );
    super::authors_networks::section(&mut md, authors, results_root);
    for l in loaded {
        campaign_section(&mut md, &mut figures, l, command);
    }
    cae_section(&mut md, cae, results_root);
    pictures_section(&mut md);
    let runs: Vec<&RunResult> = loaded
        .iter()
        .flat_map(|l| l.runs.iter().filter_map(|(_, r)| r.as_ref()))
        .collect();
    super::imitation::section(&mut md, imitations, &runs, results_root);
    discussion(&mut md, loaded);
    Report {
        markdown: md,
        figures,
    }
}

/// The folder of `results/` that holds `hwr cae eval --json` outputs, one file per CAE.
pub const CAE_DIR: &str = "cae";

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
fn pictures_section(md: &mut String) {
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
/// The shipped CAE, the reference the others are compared with.
const SHIPPED_CAE: &str = "assets/cae.safetensors";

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
    let dir = results_root.join(CAE_DIR);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(Vec::new());
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|path| {
            let text = std::fs::read_to_string(&path).map_err(|source| CampaignError::Read {
                path: path.clone(),
                source,
            })?;
            let mut e: CaeEval =
                serde_json::from_str(&text).map_err(|e| CampaignError::Invalid {
                    path: path.clone(),
                    message: format!("not `hwr cae eval --json` output: {e}"),
                })?;
            e.label = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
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

fn cae_section(md: &mut String, cae: &[CaeEval], results_root: &Path) {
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

/// Says which of the campaign's runs had their final evaluation re-evaluated after the run, and
/// why (`hwr campaign reevaluate`): their rows are the new world's, their curves the old one's.
fn reevaluation_note(md: &mut String, l: &Loaded) {
    let mut notes: Vec<(&str, Vec<&str>)> = Vec::new();
    for (name, r) in &l.runs {
        if let Some(note) = r.as_ref().and_then(|r| r.reevaluated.as_ref()) {
            match notes.iter_mut().find(|(n, _)| *n == note.note) {
                Some((_, runs)) => runs.push(name),
                None => notes.push((&note.note, vec![name])),
            }
        }
    }
    for (note, runs) in notes {
        let which = if runs.len() == l.runs.len() {
            "every run".to_string()
        } else {
            runs.join(", ")
        };
        let _ = writeln!(
            md,
            "**Re-evaluated:** the final-evaluation rows of {which} were re-evaluated after the run \
             ({note}); the learning curves were measured in the world the runs trained in.\n"
        );
    }
}

fn campaign_section(md: &mut String, figures: &mut Vec<Figure>, l: &Loaded, command: &str) {
    let c = l.campaign;
    let _ = writeln!(md, "## Campaign `{}` ({})\n", c.name, c.file.display());
    if !c.description.is_empty() {
        let _ = writeln!(md, "{}\n", c.description);
    }
    reevaluation_note(md, l);
    // Runs and their wall times.
    let _ = writeln!(
        md,
        "| run | base config | strategy | trained on | seed | updates | wall time | attempts |"
    );
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, r) in &l.runs {
        let planned = c.run(name);
        match r {
            Some(r) => {
                let (s, lv) = kind(r);
                let _ = writeln!(
                    md,
                    "| {name} | `{}` | {s} | {} | {} | {} | {} | {} |",
                    r.campaign.base_config.display(),
                    lv.name(),
                    r.campaign.seed.map_or("–".into(), |s| s.to_string()),
                    r.learner_step,
                    human_duration(r.campaign.wall_s),
                    r.campaign.attempts
                );
            }
            None => {
                let _ = writeln!(
                    md,
                    "| {name} | `{}` | {} | {} | {} | not in results yet | – | – |",
                    planned.map_or("?".into(), |p| p.base_config.display().to_string()),
                    planned.map_or("?", |p| p.config.actor.strategy.name()),
                    planned.map_or("?", |p| p.config.world.train_level.name()),
                    planned
                        .and_then(|p| p.seed)
                        .map_or("–".into(), |s| s.to_string()),
                );
            }
        }
    }
    let _ = writeln!(md);
    let done: Vec<&RunResult> = l.runs.iter().filter_map(|(_, r)| r.as_ref()).collect();
    let empty = trained_on(&done, Level::Empty);
    let medium = trained_on(&done, Level::Medium);
    if !empty.is_empty() {
        fig6(md, figures, c, &empty, command);
    }
    if !medium.is_empty() {
        let seeded = medium_order(&medium)
            .iter()
            .any(|s| medium.iter().filter(|r| kind(r).0 == *s).count() > 1);
        if !mixed_settings(&medium).is_empty() {
            runs_table(md, &medium);
        } else if seeded {
            seeds_table(md, &medium);
        } else {
            tables(md, &medium);
        }
        fig7(md, figures, c, &medium, command);
    }
}

/// Curves of `runs`, one colour per strategy, the legend naming each strategy once.
fn series<S: AsRef<str>>(runs: &[&RunResult], order: &[S]) -> Vec<Series> {
    let mut out = Vec::new();
    for s in order {
        let s = s.as_ref();
        let mut first = true;
        for r in runs.iter().filter(|r| kind(r).0 == s) {
            let n = runs.iter().filter(|r| kind(r).0 == s).count();
            out.push(Series {
                label: first.then(|| {
                    if n > 1 {
                        format!("{s} ({n} seeds)")
                    } else {
                        s.to_string()
                    }
                }),
                rgb: colour(s),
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

fn fig6(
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

fn fig7(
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
         strategy share its colour; our strategies beyond the report's: green `her-future`, \
         purple `rp+block`, brown `bend`, olive `bend+block`, cyan pre-filled, grey any other. \
         The report's Fig. 7 shows the same five strategies on \
         medium; its data are not published; its conclusion says that with relabeling the agent \
         learns much faster than without.* Made by `{command}`.\n"
    );
}

fn tables(md: &mut String, runs: &[&RunResult]) {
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
fn runs_table(md: &mut String, runs: &[&RunResult]) {
    let _ = writeln!(
        md,
        "### Each run (its runs of one relabeling differ in their settings)\n"
    );
    let _ = writeln!(
        md,
        "| level | run | strategy | settings | total | SL (box) | No SL (box) | report's total | SL (physical) | No SL (physical) |"
    );
    let _ = writeln!(md, "|{}", " --- |".repeat(10));
    for level in TABLE_LEVELS {
        for r in runs {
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
                settings(r),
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

fn seeds_table(md: &mut String, runs: &[&RunResult]) {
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
fn discussion(md: &mut String, loaded: &[Loaded]) {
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

/// The relabelings of `runs` whose runs do not all share one [`settings`], each with the
/// settings its runs differ in (`none`: … against …), in the order first met.
fn mixed_settings(runs: &[&RunResult]) -> Vec<String> {
    let mut seen: Vec<(String, Vec<String>)> = Vec::new();
    for r in runs {
        let (s, how) = (kind(r).0, settings(r));
        match seen.iter_mut().find(|(k, _)| *k == s) {
            Some((_, hows)) if !hows.contains(&how) => hows.push(how),
            Some(_) => {}
            None => seen.push((s, vec![how])),
        }
    }
    seen.into_iter()
        .filter(|(_, hows)| hows.len() > 1)
        .map(|(s, hows)| format!("`{s}`: {}", hows.join(" against ")))
        .collect()
}

/// The settings that tell two groups of runs of one relabeling apart in the report's prose.
fn settings(r: &RunResult) -> String {
    let c = &r.config;
    let hidden: Vec<String> = c.ddpg.hidden.iter().map(|h| h.to_string()).collect();
    let rays = match c.world.rays {
        0 => String::new(),
        n => format!(", {n} range readings"),
    };
    // The report's (and the default) training buffer goes unsaid.
    let workspaces = match c.world.buffer_size {
        n if n == actor::WorldConfig::default().buffer_size => String::new(),
        n => format!(", {n} training workspaces"),
    };
    // So do the default optimiser's gradient clipping and weight decay.
    let optimiser = {
        let d = model::DdpgConfig::default();
        let mut o = String::new();
        if c.ddpg.max_grad_norm != d.max_grad_norm {
            match c.ddpg.max_grad_norm {
                Some(m) => o += &format!(", gradient clipped to norm {m:e}"),
                None => o += ", no gradient clipping",
            }
        }
        if c.ddpg.weight_decay != d.weight_decay {
            o += &format!(", weight decay {}", c.ddpg.weight_decay);
        }
        if c.ddpg.action_norm == model::ActionNorm::Batch {
            o += ", actions normalised over the batch in the update";
        }
        if c.actor.terminal_timeouts {
            o += ", time-outs stored as terminal";
        }
        o
    };
    format!(
        "{}k updates, networks {}, gamma {}, actor/critic lr {:e}/{:e}{rays}{workspaces}{optimiser}",
        c.learner.total_updates / 1000,
        hidden.join("-"),
        c.ddpg.gamma,
        c.ddpg.actor_lr,
        c.ddpg.critic_lr
    )
}

/// Each relabeling trained on medium under more than one group of settings (another campaign,
/// or other settings in one): its total success on every level under each, so that what the
/// settings do is read beside what the relabeling does.
fn across_campaigns(md: &mut String, loaded: &[Loaded]) {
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
    // 4. The issue's goals: our best beats the report's best column on every level.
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
pub(super) mod tests {
    use super::*;
    use crate::campaign::results::CampaignSection;
    use system::ExperimentConfig;

    fn split(feasible: f64, sl: f64, no_sl: f64) -> actor::evaluate::SlSplit {
        actor::evaluate::SlSplit {
            feasible_episodes: (1000.0 * feasible) as usize,
            feasible,
            success_sl: Some(sl),
            success_no_sl: Some(no_sl),
        }
    }

    /// A run of campaign `c` on medium with the given total success (minus 10 points a level
    /// from easy on), box No-SL 12.3% (+1 a level) and physical No-SL 25%.
    pub(in crate::campaign) fn run(strategy: &str, seed: u64, success: f64) -> RunResult {
        let mut config = ExperimentConfig::default();
        config.world.train_level = Level::Medium;
        config.actor.strategy = strategy.parse().unwrap();
        let levels: Vec<actor::LevelResult> = TABLE_LEVELS
            .iter()
            .enumerate()
            .map(|(i, &level)| actor::LevelResult {
                level,
                episodes: 1000,
                success: success - 0.1 * i as f64,
                sl_box: split(0.5, 0.9, 0.123 + 0.01 * i as f64),
                sl_physical: split(0.75, 0.8, 0.25),
                mean_length: 20.0,
                outcomes: Default::default(),
                stale_position: false,
            })
            .collect();
        let evaluation = actor::Evaluation {
            learner_step: 1000,
            weights_version: 5,
            levels,
            is_final: true,
        };
        RunResult {
            name: format!("{strategy}-seed{seed}"),
            dir: PathBuf::from("r"),
            learner_step: 1000,
            curve: vec![evaluation.clone()],
            train_outcomes: [("goal".to_string(), 3), ("timeout".to_string(), 1)].into(),
            evaluation,
            campaign: CampaignSection {
                campaign: "c".into(),
                run: format!("{strategy}-seed{seed}"),
                group: strategy.into(),
                base_config: PathBuf::from("configs/x.toml"),
                seed: Some(seed),
                wall_s: 60.0,
                attempts: 1,
            },
            config,
            reevaluated: None,
        }
    }

    fn campaign(name: &str) -> Campaign {
        Campaign {
            name: name.into(),
            file: PathBuf::from(format!("campaigns/{name}.toml")),
            description: String::new(),
            dir: PathBuf::from("/r"),
            runs: vec![],
        }
    }

    #[test]
    fn tables_put_our_json_beside_the_reports_figures() {
        let c = campaign("one");
        let runs: Vec<(String, Option<RunResult>)> = MEDIUM_STRATEGIES
            .iter()
            .enumerate()
            .map(|(i, s)| (s.to_string(), Some(run(s, 0, 0.5 + 0.05 * i as f64))))
            .collect();
        let loaded = [Loaded { campaign: &c, runs }];
        let r = build(
            &loaded,
            &[],
            &[],
            &[],
            Path::new("results"),
            "hwr campaign report x",
        );
        // Table II (medium), rp: the report's 59/70/97/31, ours box 50.0, total 65.0 (0.5 + 3 *
        // 0.05 - 0.1 on medium), SL 90.0, No SL 13.3; physical 75.0 / 80.0 / 25.0.
        let row = "| RP-No-ZZ (`rp`) | 59 | 50.0 | 70 | 55.0 | 97 | 90.0 | 31 | 13.3 | 75.0 | 80.0 | 25.0 | 1000 |";
        assert!(r.markdown.contains(row), "{}", r.markdown);
        assert!(r.markdown.contains("### Table III: test accuracy on hard"));
        assert_eq!(r.figures.len(), 1, "Fig. 7");
        assert_eq!(r.figures[0].series.len(), 5);
        assert_eq!(r.figures[0].series[0].rgb, colour("none"));
        assert!(r.markdown.contains("Goal: our best on easy total"));
        let beyond = r
            .markdown
            .lines()
            .find(|l| {
                l.starts_with(
                    "- Goal beyond the report: our best relabeling (ours included) on medium No \
                     SL (physical)",
                )
            })
            .expect("the physical No-SL goal");
        assert!(beyond.ends_with("— not met."), "{beyond}");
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

    #[test]
    fn the_cae_section_compares_each_cae_with_the_shipped_one() {
        let dir = tempfile::tempdir().unwrap();
        let cae = dir.path().join(CAE_DIR);
        std::fs::create_dir_all(&cae).unwrap();
        let m = |acc: f64, iou: f64| {
            serde_json::json!({"workspaces": 10, "pixel_accuracy": acc, "obstacle_iou": iou,
                "mean_workspace_iou": iou})
        };
        let shipped = serde_json::json!({"weights": SHIPPED_CAE, "goal": "x",
            "levels": {"medium": m(0.95, 0.79), "rp": m(0.96, 0.65)}});
        let other = serde_json::json!({"weights": "/tmp/h.safetensors",
            "levels": {"medium": m(0.94, 0.78), "rp": m(0.97, 0.70)}});
        system::files::write_bytes(&cae.join("a-shipped.json"), shipped.to_string().as_bytes())
            .unwrap();
        system::files::write_bytes(&cae.join("b-hindsight.json"), other.to_string().as_bytes())
            .unwrap();
        system::files::write_bytes(&cae.join("notes.txt"), "not read".as_bytes()).unwrap();
        let evals = load_cae(dir.path()).unwrap();
        assert_eq!(evals.len(), 2);
        let md = build(&[], &evals, &[], &[], dir.path(), "cmd").markdown;
        assert!(md.contains("| CAE | weights | medium | rp |"), "{md}");
        assert!(
            md.contains("| a-shipped | `assets/cae.safetensors` | 0.950 / 0.790 | 0.960 / 0.650 |"),
            "{md}"
        );
        assert!(
            md.contains("- `b-hindsight` is not better than the shipped CAE on every test level, so the shipped one stays the default. Obstacle IoU against the shipped CAE: medium -0.010, rp +0.050."),
            "{md}"
        );
        // A file that is not an evaluation is an error naming it.
        system::files::write_bytes(&cae.join("c-bad.json"), "{}".as_bytes()).unwrap();
        let err = load_cae(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("c-bad.json") && err.contains("hwr cae eval --json"),
            "{err}"
        );
        // No folder: no section.
        let none = tempfile::tempdir().unwrap();
        assert!(load_cae(none.path()).unwrap().is_empty());
    }

    #[test]
    fn settings_name_a_training_buffer_other_than_the_reports() {
        let mut r = run("ct", 0, 0.5);
        assert!(
            !settings(&r).contains("training workspaces"),
            "{}",
            settings(&r)
        );
        r.config.world.buffer_size = 10_000;
        assert!(
            settings(&r).ends_with(", 10000 training workspaces"),
            "{}",
            settings(&r)
        );
    }

    #[test]
    fn a_campaign_whose_runs_of_one_relabeling_differ_makes_no_claims() {
        let plain = run("none", 0, 0.07);
        let mut unclipped = run("none", 1, 0.08);
        unclipped.config.ddpg.max_grad_norm = Some(1e9);
        let ct = run("ct", 0, 0.77);
        assert!(mixed_settings(&[&plain, &run("none", 1, 0.06), &ct]).is_empty());
        let mixed = mixed_settings(&[&plain, &unclipped, &ct]);
        assert_eq!(mixed.len(), 1, "{mixed:?}");
        assert!(
            mixed[0].starts_with("`none`: ") && mixed[0].contains("gradient clipped to norm 1e9"),
            "{mixed:?}"
        );
        // Its section lists each run rather than a mean over them, and its discussion says why
        // it makes no claims.
        let c = campaign("defects");
        let runs = [plain, unclipped, ct]
            .into_iter()
            .map(|r| (r.name.clone(), Some(r)))
            .collect();
        let loaded = [Loaded { campaign: &c, runs }];
        let md = build(&loaded, &[], &[], &[], Path::new("results"), "cmd").markdown;
        assert!(md.contains("### Each run"), "{md}");
        assert!(!md.contains("### Over seeds"), "{md}");
        assert!(md.contains("are not computed for this campaign"), "{md}");
        assert!(!md.contains("relabeling vs none"), "{md}");
    }

    #[test]
    fn settings_name_an_optimiser_other_than_the_default() {
        let mut r = run("none", 0, 0.1);
        assert!(!settings(&r).contains("gradient"), "{}", settings(&r));
        assert!(!settings(&r).contains("weight decay"), "{}", settings(&r));
        // Each change, in turn, and how the settings end after it.
        type Step = (fn(&mut RunResult), &'static str);
        let steps: [Step; 4] = [
            (
                |r| {
                    r.config.ddpg.max_grad_norm = Some(1e9);
                    r.config.ddpg.weight_decay = 0.0;
                },
                ", gradient clipped to norm 1e9, weight decay 0",
            ),
            (
                |r| r.config.ddpg.max_grad_norm = None,
                ", no gradient clipping, weight decay 0",
            ),
            (
                |r| r.config.ddpg.action_norm = model::ActionNorm::Batch,
                ", actions normalised over the batch in the update",
            ),
            (
                |r| r.config.actor.terminal_timeouts = true,
                ", time-outs stored as terminal",
            ),
        ];
        for (change, ending) in steps {
            change(&mut r);
            assert!(settings(&r).ends_with(ending), "{}", settings(&r));
        }
    }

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

    #[test]
    fn training_outcomes_never_sum_runs_trained_on_different_levels() {
        let c = campaign("report");
        let medium = run("none", 0, 0.1);
        // The empty-workspace run of the same strategy: all goals, many more episodes.
        let mut empty = run("none", 0, 1.0);
        empty.config.world.train_level = Level::Empty;
        empty.train_outcomes = [("goal".to_string(), 996)].into();
        let loaded = [Loaded {
            campaign: &c,
            runs: vec![
                ("medium-none".into(), Some(medium)),
                ("empty-none".into(), Some(empty)),
            ],
        }];
        let md = build(&loaded, &[], &[], &[], Path::new("results"), "cmd").markdown;
        assert!(
            md.contains("How training episodes on medium ended (all actors, all seeds): none goal 75.0%, time-out 25.0%"),
            "{md}"
        );
        assert!(
            md.contains("How training episodes on empty ended (all actors, all seeds): none goal 100.0%, time-out 0.0%"),
            "{md}"
        );
    }

    #[test]
    fn rp_against_ct_is_judged_by_the_reports_own_order_on_each_level() {
        // rp 10 points ahead of ct on every level; the report has ct ahead on easy (96 vs 94)
        // and rp ahead on medium (70 vs 64) and hard (40 vs 32).
        let c = campaign("one");
        let runs = vec![
            ("rp".to_string(), Some(run("rp", 0, 0.8))),
            ("ct".to_string(), Some(run("ct", 0, 0.7))),
        ];
        let loaded = [Loaded { campaign: &c, runs }];
        let md = build(&loaded, &[], &[], &[], Path::new("results"), "cmd").markdown;
        let line = |level: &str| {
            md.lines()
                .find(|l| l.starts_with(&format!("- {level}: rp vs ct")))
                .unwrap_or_else(|| panic!("no rp vs ct line for {level}: {md}"))
                .to_string()
        };
        assert_eq!(
            line("easy"),
            "- easy: rp vs ct (the report: rp 94 vs ct 96, ct ahead): ours 80.0 vs 70.0, rp \
             ahead — the report's order does not hold."
        );
        for level in ["medium", "hard"] {
            let l = line(level);
            assert!(l.ends_with("rp ahead — the report's order holds."), "{l}");
        }
    }

    #[test]
    fn seeds_get_a_mean_and_a_t_interval() {
        let c = campaign("quick");
        let runs: Vec<(String, Option<RunResult>)> = [0.5, 0.6, 0.7]
            .iter()
            .enumerate()
            .map(|(i, &v)| (format!("ct-seed{i}"), Some(run("ct", i as u64, v))))
            .chain(std::iter::once(("none-seed0".to_string(), None)))
            .collect();
        let loaded = [Loaded { campaign: &c, runs }];
        let r = build(&loaded, &[], &[], &[], Path::new("results"), "cmd");
        // easy: 60.0 ± 4.303 * 0.1 / sqrt(3) = 24.8; No SL (box) is the same on every seed.
        let row = "| easy | ct | 3 | 60.0 ± 24.8 | 90.0 ± 0.0 | 12.3 ± 0.0 | 96 | 70 | 80.0 ± 0.0 | 25.0 ± 0.0 |";
        assert!(r.markdown.contains(row), "{}", r.markdown);
        assert!(
            r.markdown.contains("| none-seed0 |"),
            "missing runs are listed"
        );
        assert!(
            r.markdown
                .contains("1 of 4 runs are not in the results yet")
        );
        // Training outcomes, summed over the three seeds (3 goals and 1 time-out each).
        assert!(
            r.markdown.contains(
                "How training episodes on medium ended (all actors, all seeds): ct goal 75.0%, time-out 25.0%, collision 0.0%, wall 0.0%."
            ),
            "{}",
            r.markdown
        );
    }

    #[test]
    fn our_strategies_get_rows_after_the_reports_and_prefill_its_own_label() {
        let c = campaign("quick");
        let mut prefill = run("rp", 0, 0.5);
        prefill.config.actor.prefill = 10;
        let runs: Vec<(String, Option<RunResult>)> = vec![
            ("bend-seed0".into(), Some(run("bend+block", 0, 0.4))),
            ("bend-seed1".into(), Some(run("bend+block", 1, 0.6))),
            ("rp-seed0".into(), Some(run("rp", 0, 0.7))),
            ("rp-seed1".into(), Some(run("rp", 1, 0.7))),
            ("rp-prefill-seed0".into(), Some(prefill)),
        ];
        let loaded = [Loaded { campaign: &c, runs }];
        let md = build(&loaded, &[], &[], &[], Path::new("results"), "cmd").markdown;
        let at = |needle: &str| {
            md.find(needle)
                .unwrap_or_else(|| panic!("{needle:?} missing:\n{md}"))
        };
        // The report's strategy first, then ours in the order they appear.
        assert!(at("| easy | rp | 2 |") < at("| easy | bend+block | 2 |"));
        assert!(at("| easy | bend+block | 2 |") < at("| easy | rp+prefill | 1 |"));
    }
}
