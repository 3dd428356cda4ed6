//! The report's published numbers and names: its Tables I–III ([`paper`]: success per method
//! and level, split by its box test), its five medium strategies and four empty ones in its
//! order, its test levels, its names of the methods and its figures' colours.

use env::Level;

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
