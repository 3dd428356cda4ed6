//! Workspace levels, their generators, and the train/test buffers.
//!
//! - `empty`: no obstacles.
//! - `train`: 4–5 rectangles, may overlap. `medium`: as train, but a rectangle that would overlap
//!   an earlier one is drawn again. `easy`: 2–3 rectangles, may overlap.
//! - `hard`: comes with its own start and goal. Two rectangles stand either side of the
//!   start–goal line at a random point along it, each offset from the line by half its diagonal
//!   plus 1.5, so they form a narrow passage; then 3–4 more as in train (5–6 in all).
//!
//! Width and height are ~ N(8, 1), cut (truncated) to whole cells, at least 1. A rectangle's
//! origin (its top-left cell) is uniform over the grid, and it is clipped at the grid edge.
//! Every workspace has at least two start/goal positions (a free 7×7 block inside the grid
//! around the nearest cell) more than one cell apart, else it is drawn again.
//!
//! # Calibration against the report (SL-feasible fraction)
//! `hwr workspaces stats --level L --count 100 --episodes 1000 --seed S` (S = 0, 1, 2) gives easy
//! 0.896 / 0.868 / 0.867 (report 87–90%: matches), medium 0.740 / 0.751 / 0.742 (report 55–59%)
//! and hard 0.761 / 0.797 / 0.737 (report 1%). What we found, measuring variants of the
//! generator over 4000 draws (not kept in the code):
//! - medium: no variant of the rectangle rule moves it far: sides rounded instead of truncated
//!   0.79, sd 2 instead of 1 0.76. Dropping the 7×7 free block around start and goal (any
//!   collision-free position instead) gives medium 0.59, in the report's range, but then easy
//!   falls to 0.77, out of its range. No one rule we tried fits both; we keep the stated one
//!   (7×7 block), which fits easy.
//! - hard: with each passage rectangle *centred* half its diagonal + 1.5 from the line (the
//!   stated rule), the line clears both passage rectangles (the passage alone: 2000 of 2000
//!   straight lines feasible), so SL feasibility is set by the 3–4 other rectangles (≈ 0.76). Anchoring a passage rectangle's top-left
//!   cell at the offset point instead makes one of the pair reach across the line and gives 0.17.
//!   A 1% SL rate needs the passage itself to block the straight line almost always, which the
//!   stated offset rule rules out; the authors' generator must differ in a way NOTES.md does not
//!   record. We keep the stated rule.

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::grid::{Grid, Rect, SIZE};
use crate::world::{EnvError, reached};

/// Half-width of the free block a start or goal needs around its nearest cell (7×7).
pub const START_BLOCK_HALF: i32 = 3;
/// Mean and standard deviation of a level rectangle's width and height, in cells.
pub const RECT_SIDE_MEAN: f64 = 8.0;
pub const RECT_SIDE_SD: f64 = 1.0;
/// A hard workspace's start and goal are at least this far apart, so a passage fits between.
pub const HARD_MIN_START_GOAL: f64 = 10.0;
/// Where along the start–goal line the hard passage stands (fraction of the way).
pub const HARD_PASSAGE_ALONG: std::ops::Range<f64> = 0.3..0.7;
/// Extra distance, beyond half the diagonal, between a passage rectangle's centre and the line.
pub const HARD_PASSAGE_OFFSET: f64 = 1.5;

/// A workspace difficulty level. Names are lowercase: `empty`, `train`, `medium`, `easy`, `hard`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    Empty,
    Train,
    Medium,
    Easy,
    Hard,
}

impl Level {
    pub const ALL: [Level; 5] = [
        Level::Empty,
        Level::Train,
        Level::Medium,
        Level::Easy,
        Level::Hard,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Level::Empty => "empty",
            Level::Train => "train",
            Level::Medium => "medium",
            Level::Easy => "easy",
            Level::Hard => "hard",
        }
    }

    /// Generates this level's workspace from `seed`. The same seed always gives the same
    /// workspace.
    pub fn generate(self, seed: u64) -> Workspace {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        loop {
            let (grid, rects, fixed) = match self {
                Level::Empty => (Grid::empty(), Vec::new(), None),
                Level::Train => rectangles(&mut rng, 4, 5),
                Level::Easy => rectangles(&mut rng, 2, 3),
                Level::Medium => match medium(&mut rng) {
                    Some((g, r)) => (g, r, None),
                    None => continue,
                },
                Level::Hard => match hard(&mut rng) {
                    Some((g, r, sg)) => (g, r, Some(sg)),
                    None => continue,
                },
            };
            let ws = Workspace::new(self, seed, grid, rects, fixed);
            if ws.has_start_goal() {
                return ws;
            }
        }
    }
}

impl fmt::Display for Level {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown level name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown level {0:?}; valid levels: empty, train, medium, easy, hard")]
pub struct UnknownLevel(pub String);

impl FromStr for Level {
    type Err = UnknownLevel;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Level::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| UnknownLevel(s.to_string()))
    }
}

/// Width or height of a rectangle: ~ N(mean, sd), truncated to whole cells, at least 1.
pub fn rect_side<R: Rng + ?Sized>(rng: &mut R, mean: f64, sd: f64) -> i32 {
    let z: f64 = rng.sample(StandardNormal);
    ((mean + sd * z).trunc() as i32).max(1)
}

fn random_rect<R: Rng + ?Sized>(rng: &mut R) -> Rect {
    let w = rect_side(rng, RECT_SIDE_MEAN, RECT_SIDE_SD);
    let h = rect_side(rng, RECT_SIDE_MEAN, RECT_SIDE_SD);
    Rect {
        x: rng.random_range(0..SIZE as i32),
        y: rng.random_range(0..SIZE as i32),
        w,
        h,
    }
}

fn rectangles<R: Rng + ?Sized>(
    rng: &mut R,
    min: usize,
    max: usize,
) -> (Grid, Vec<Rect>, Option<StartGoal>) {
    let n = rng.random_range(min..=max);
    let mut grid = Grid::empty();
    let rects: Vec<Rect> = (0..n).map(|_| random_rect(rng)).collect();
    for &r in &rects {
        grid.fill_rect(r);
    }
    (grid, rects, None)
}

/// Medium: 4–5 rectangles, none sharing a cell with an earlier one. A rectangle that would is
/// drawn again (up to 1000 times, then the whole workspace is drawn again).
fn medium<R: Rng + ?Sized>(rng: &mut R) -> Option<(Grid, Vec<Rect>)> {
    let n = rng.random_range(4..=5);
    let mut grid = Grid::empty();
    let mut rects = Vec::with_capacity(n);
    for _ in 0..n {
        let mut placed = false;
        for _ in 0..1000 {
            let r = random_rect(rng);
            if r.clipped().is_some() && !grid.rect_has_obstacle(r) {
                grid.fill_rect(r);
                rects.push(r);
                placed = true;
                break;
            }
        }
        if !placed {
            return None;
        }
    }
    Some((grid, rects))
}

/// A uniformly drawn position in a cell whose 7×7 block is inside the empty grid.
fn position_in_empty<R: Rng + ?Sized>(rng: &mut R) -> [f64; 2] {
    let lo = START_BLOCK_HALF;
    let hi = SIZE as i32 - 1 - START_BLOCK_HALF;
    [
        rng.random_range(lo..=hi) as f64 + rng.random_range(-0.5..0.5),
        rng.random_range(lo..=hi) as f64 + rng.random_range(-0.5..0.5),
    ]
}

/// Hard: start and goal first, then the two passage rectangles, then 3–4 random ones. `None`
/// when start or goal ended up without a free 7×7 block (the caller draws again).
fn hard<R: Rng + ?Sized>(rng: &mut R) -> Option<(Grid, Vec<Rect>, StartGoal)> {
    let (start, goal) = loop {
        let s = position_in_empty(rng);
        let g = position_in_empty(rng);
        if (s[0] - g[0]).hypot(s[1] - g[1]) >= HARD_MIN_START_GOAL {
            break (s, g);
        }
    };
    let (dx, dy) = (goal[0] - start[0], goal[1] - start[1]);
    let len = dx.hypot(dy);
    let normal = [-dy / len, dx / len];
    let t = rng.random_range(HARD_PASSAGE_ALONG);
    let mid = [start[0] + t * dx, start[1] + t * dy];
    let mut rects = Vec::with_capacity(6);
    for side in [1.0, -1.0] {
        let w = rect_side(rng, RECT_SIDE_MEAN, RECT_SIDE_SD);
        let h = rect_side(rng, RECT_SIDE_MEAN, RECT_SIDE_SD);
        let offset = (w as f64).hypot(h as f64) / 2.0 + HARD_PASSAGE_OFFSET;
        let cx = mid[0] + side * offset * normal[0];
        let cy = mid[1] + side * offset * normal[1];
        // Cell centres x..x+w-1 are centred on x + (w-1)/2.
        let x = (cx - (w - 1) as f64 / 2.0).round() as i32;
        let y = (cy - (h - 1) as f64 / 2.0).round() as i32;
        rects.push(Rect { x, y, w, h });
    }
    let others = rng.random_range(3..=4);
    for _ in 0..others {
        rects.push(random_rect(rng));
    }
    let mut grid = Grid::empty();
    for &r in &rects {
        grid.fill_rect(r);
    }
    let ok =
        grid.block_is_free(start, START_BLOCK_HALF) && grid.block_is_free(goal, START_BLOCK_HALF);
    ok.then_some((grid, rects, StartGoal { start, goal }))
}

/// A start and a goal position.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartGoal {
    pub start: [f64; 2],
    pub goal: [f64; 2],
}

/// One workspace: its grid, how it was made, and (for `hard`) its own start and goal.
#[derive(Clone, Debug, PartialEq)]
pub struct Workspace {
    pub level: Level,
    /// The seed [`Level::generate`] made it from.
    pub seed: u64,
    pub grid: Grid,
    /// The rectangles drawn, before clipping (their number is the obstacle count).
    pub rects: Vec<Rect>,
    /// A fixed start and goal (hard level); `None` means every episode draws fresh ones.
    pub fixed: Option<StartGoal>,
    /// Cells (index y·32 + x) whose 7×7 block is free and inside the grid.
    start_cells: Vec<u16>,
}

impl Workspace {
    pub fn new(
        level: Level,
        seed: u64,
        grid: Grid,
        rects: Vec<Rect>,
        fixed: Option<StartGoal>,
    ) -> Self {
        let k = START_BLOCK_HALF as usize;
        let mut start_cells = Vec::new();
        for y in k..SIZE - k {
            let band = (y - k..=y + k).fold(0u32, |acc, yy| acc | grid.row_bits(yy));
            for x in k..SIZE - k {
                if band >> (x - k) & 0x7f == 0 {
                    start_cells.push((y * SIZE + x) as u16);
                }
            }
        }
        Workspace {
            level,
            seed,
            grid,
            rects,
            fixed,
            start_cells,
        }
    }

    /// Cells (index y·32 + x) a start or goal may be drawn in.
    pub fn start_cells(&self) -> &[u16] {
        &self.start_cells
    }

    /// Whether a start and goal can be drawn: a fixed pair, or two start cells more than one
    /// cell apart on some axis (so positions in them are always more than 1 apart).
    pub fn has_start_goal(&self) -> bool {
        if self.fixed.is_some() {
            return true;
        }
        let Some(&first) = self.start_cells.first() else {
            return false;
        };
        let (fx, fy) = (first as usize % SIZE, first as usize / SIZE);
        self.start_cells.iter().any(|&c| {
            let (x, y) = (c as usize % SIZE, c as usize / SIZE);
            x.abs_diff(fx) >= 2 || y.abs_diff(fy) >= 2
        })
    }

    /// The fixed start and goal, or a fresh pair: each uniform over the start cells' squares
    /// (cell ± 0.5), redrawn while the goal would be reached at the start.
    pub fn sample_start_goal<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<StartGoal, EnvError> {
        if let Some(sg) = self.fixed {
            return Ok(sg);
        }
        if self.start_cells.is_empty() {
            return Err(EnvError::NoStartGoal);
        }
        let draw = |rng: &mut R| {
            let c = self.start_cells[rng.random_range(0..self.start_cells.len())] as usize;
            [
                (c % SIZE) as f64 + rng.random_range(-0.5..0.5),
                (c / SIZE) as f64 + rng.random_range(-0.5..0.5),
            ]
        };
        for _ in 0..10_000 {
            let start = draw(rng);
            let goal = draw(rng);
            if !reached(start, goal) {
                return Ok(StartGoal { start, goal });
            }
        }
        Err(EnvError::NoStartGoal)
    }
}

/// A buffer of workspaces of one level, generated from distinct seeds.
#[derive(Clone, Debug)]
pub struct WorkspaceBuffer {
    pub level: Level,
    pub workspaces: Vec<Workspace>,
}

/// The distinct workspace seeds derived from `seed`: the first `count` make the training buffer,
/// the next `count` the test buffer.
pub fn workspace_seeds(seed: u64, n: usize) -> Vec<u64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut seen = std::collections::HashSet::with_capacity(n);
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let s: u64 = rng.random();
        if seen.insert(s) {
            out.push(s);
        }
    }
    out
}

impl WorkspaceBuffer {
    /// `count` workspaces from the seeds derived from `seed` (the training buffer of
    /// [`WorkspaceBuffer::train_test`]).
    pub fn generate(level: Level, count: usize, seed: u64) -> Self {
        let seeds = workspace_seeds(seed, count);
        WorkspaceBuffer {
            level,
            workspaces: seeds.into_iter().map(|s| level.generate(s)).collect(),
        }
    }

    /// A training and a test buffer of `count` workspaces each, all from distinct seeds.
    pub fn train_test(level: Level, count: usize, seed: u64) -> (Self, Self) {
        let seeds = workspace_seeds(seed, 2 * count);
        let make = |s: &[u64]| WorkspaceBuffer {
            level,
            workspaces: s.iter().map(|&s| level.generate(s)).collect(),
        };
        (make(&seeds[..count]), make(&seeds[count..]))
    }

    pub fn len(&self) -> usize {
        self.workspaces.len()
    }

    pub fn is_empty(&self) -> bool {
        self.workspaces.is_empty()
    }

    /// A uniformly drawn workspace and its index. Panics on an empty buffer.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> (usize, &Workspace) {
        let i = rng.random_range(0..self.workspaces.len());
        (i, &self.workspaces[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_lowercase() {
        for l in Level::ALL {
            assert_eq!(l.to_string().parse::<Level>().unwrap(), l);
            assert_eq!(serde_json::to_string(&l).unwrap(), format!("\"{l}\""));
        }
        let err = "Medium".parse::<Level>().unwrap_err().to_string();
        assert!(err.contains("empty, train, medium, easy, hard"), "{err}");
    }

    #[test]
    fn generation_is_deterministic_per_seed() {
        for l in Level::ALL {
            for seed in 0..20 {
                assert_eq!(l.generate(seed), l.generate(seed));
            }
        }
        assert_ne!(Level::Train.generate(1).grid, Level::Train.generate(2).grid);
    }

    #[test]
    fn rectangle_counts_and_sizes_per_level() {
        let mut sides = Vec::new();
        for seed in 0..500 {
            assert!(Level::Empty.generate(seed).grid == Grid::empty());
            for (l, lo, hi) in [
                (Level::Train, 4, 5),
                (Level::Medium, 4, 5),
                (Level::Easy, 2, 3),
                (Level::Hard, 5, 6),
            ] {
                let ws = l.generate(seed);
                assert!(
                    (lo..=hi).contains(&ws.rects.len()),
                    "{l}: {}",
                    ws.rects.len()
                );
                let mut g = Grid::empty();
                for r in &ws.rects {
                    assert!(r.w >= 1 && r.h >= 1);
                    g.fill_rect(*r);
                    if l != Level::Hard {
                        assert!((0..32).contains(&r.x) && (0..32).contains(&r.y));
                        sides.extend([r.w, r.h]);
                    }
                }
                assert_eq!(
                    g, ws.grid,
                    "the grid is exactly the union of its rectangles"
                );
            }
        }
        let mean = sides.iter().sum::<i32>() as f64 / sides.len() as f64;
        // N(8, 1) truncated to whole cells: mean ≈ 7.5.
        assert!((mean - 7.5).abs() < 0.1, "mean side {mean}");
    }

    #[test]
    fn medium_rectangles_never_overlap_but_train_ones_may() {
        let mut train_overlaps = 0;
        for seed in 0..300 {
            let ws = Level::Medium.generate(seed);
            let mut g = Grid::empty();
            for r in &ws.rects {
                let mut one = Grid::empty();
                one.fill_rect(*r);
                assert!(!g.overlaps(&one), "seed {seed}");
                g.fill_rect(*r);
            }
            let ws = Level::Train.generate(seed);
            let cells: u32 = ws
                .rects
                .iter()
                .map(|r| {
                    let mut one = Grid::empty();
                    one.fill_rect(*r);
                    one.obstacle_cells()
                })
                .sum();
            train_overlaps += (cells > ws.grid.obstacle_cells()) as u32;
        }
        assert!(train_overlaps > 10);
    }

    #[test]
    fn hard_has_its_start_goal_and_a_passage_across_the_line() {
        for seed in 0..300 {
            let ws = Level::Hard.generate(seed);
            let sg = ws.fixed.expect("hard has a fixed start and goal");
            assert!(ws.grid.block_is_free(sg.start, 3) && ws.grid.block_is_free(sg.goal, 3));
            let (dx, dy) = (sg.goal[0] - sg.start[0], sg.goal[1] - sg.start[1]);
            assert!(dx.hypot(dy) >= HARD_MIN_START_GOAL);
            // The first two rectangles' centres lie on opposite sides of the line, each at least
            // half its diagonal + 1.5 away, give or take the rounding to whole cells.
            let side = |r: &Rect| {
                let cx = r.x as f64 + (r.w - 1) as f64 / 2.0 - sg.start[0];
                let cy = r.y as f64 + (r.h - 1) as f64 / 2.0 - sg.start[1];
                let cross = (dx * cy - dy * cx) / dx.hypot(dy);
                let want = (r.w as f64).hypot(r.h as f64) / 2.0 + HARD_PASSAGE_OFFSET;
                assert!(
                    (cross.abs() - want).abs() <= 0.75,
                    "seed {seed}: {cross} vs {want}"
                );
                cross.signum()
            };
            assert_eq!(side(&ws.rects[0]), -side(&ws.rects[1]));
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            assert_eq!(ws.sample_start_goal(&mut rng).unwrap(), sg);
        }
    }

    #[test]
    fn starts_and_goals_have_a_free_block_and_are_apart() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for l in [Level::Empty, Level::Train, Level::Medium, Level::Easy] {
            for seed in 0..100 {
                let ws = l.generate(seed);
                for _ in 0..20 {
                    let sg = ws.sample_start_goal(&mut rng).unwrap();
                    for p in [sg.start, sg.goal] {
                        assert!(ws.grid.block_is_free(p, 3), "{l} {seed} {p:?}");
                        assert_eq!(ws.grid.contact(p), None);
                    }
                    assert!(!reached(sg.start, sg.goal));
                }
            }
        }
    }

    #[test]
    fn start_cells_are_exactly_the_cells_with_a_free_block() {
        for seed in 0..50 {
            let ws = Level::Train.generate(seed);
            let brute: Vec<u16> = (0..1024u16)
                .filter(|&c| {
                    let (x, y) = ((c % 32) as i32, (c / 32) as i32);
                    ws.grid.rect_is_free_inside(Rect {
                        x: x - 3,
                        y: y - 3,
                        w: 7,
                        h: 7,
                    })
                })
                .collect();
            assert_eq!(ws.start_cells(), &brute[..]);
        }
    }

    #[test]
    fn buffers_come_from_distinct_seeds() {
        let (train, test) = WorkspaceBuffer::train_test(Level::Medium, 100, 5);
        assert_eq!((train.len(), test.len()), (100, 100));
        let mut seeds: Vec<u64> = train
            .workspaces
            .iter()
            .chain(&test.workspaces)
            .map(|w| w.seed)
            .collect();
        seeds.sort();
        seeds.dedup();
        assert_eq!(seeds.len(), 200);
        assert_eq!(
            WorkspaceBuffer::generate(Level::Medium, 100, 5).workspaces,
            train.workspaces
        );
        let (train2, _) = WorkspaceBuffer::train_test(Level::Medium, 100, 6);
        assert_ne!(train2.workspaces, train.workspaces);
    }
}
