//! Workspace levels, their generators, the train/test buffers, and the test episodes as the
//! report's evaluation drew them.
//!
//! - `empty`: no obstacles.
//! - `train`: 4–5 rectangles, may overlap. `medium`: as train, but a rectangle that would overlap
//!   an earlier one is drawn again. `easy`: 2–3 rectangles, may overlap.
//! - `hard`: a base of 3–4 rectangles that never overlap (medium's rule), a start and goal drawn
//!   on it by the common rule, then the passage for them ([`passage`]): two rectangles of one
//!   shared size, one each side of the start–goal line at a uniform fraction of the way along
//!   it, centres half the diagonal + 1 from the line (5–6 rectangles in all). If the 7×7 block
//!   around start or goal is then blocked, its inner 5×5 is cleared. A hard [`Workspace`] is one
//!   such episode's workspace, with its start and goal fixed.
//!
//! Width and height are ~ N(8, 1), cut (truncated) to whole cells, at least 1. A rectangle's
//! origin (its top-left cell) is uniform over the grid, and it is clipped at the grid edge.
//! Starts and goals are drawn as the authors' code drew them ([`Workspace::sample_start_goal`]):
//! a whole-cell start and a float goal, each in a cell 1..=29 whose window ([`window_is_free`]:
//! 7×7, clipped to the grid, never the last row or column) is free. Every workspace has two such
//! cells two or more apart, else it is drawn again.
//!
//! Test episodes ([`TestLevel`]): a buffer of base workspaces and a rule per level. `easy`
//! draws the goal within ±15 of the start on each axis ([`EASY_GOAL_CAP`]); `hard` adds a new
//! passage to a base workspace for every episode ([`hard_episode`]), so 1000 hard test episodes
//! see 1000 passages; the other levels draw start and goal by the common rule. The episodes are
//! a pure function of the bases, the cap and the evaluation seed ([`TestLevel::episodes`]).
//! `docs/levels.md` lists every rule and where it comes from.
//!
//! # Calibration against the report (SL-feasible fraction of the test episodes)
//! `hwr workspaces stats --level L --count 100 --episodes 1000 --seed S` (S = 0, 1, 2, 11), as
//! `sl_box` (the report's clearance-box test) / `sl_physical` (the straight policy under the
//! collision rule), since the world became the authors' (issue 30): easy 0.909 / 0.970,
//! 0.858 / 0.956, 0.870 / 0.957, 0.874 / 0.963 (report 87–90%); medium 0.569 / 0.737,
//! 0.536 / 0.702, 0.537 / 0.680, 0.568 / 0.746 (report 55–59%); hard 0.000 / 0.521,
//! 0.000 / 0.567, 0.001 / 0.503, 0.008 / 0.533 (report 1%; the authors' generators ≈ 0.50
//! physical). The test `calibration_box_test_matches_the_report` holds the box figures to bands.
//! `docs/levels.md` has each rule's source and what it moved.

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::grid::{Grid, Rect, SIZE};
use crate::world::rules::{EnvError, reached};

/// Half-width of the free window a start or goal needs around its cell (7×7, clipped; see
/// [`window_is_free`]).
pub const START_BLOCK_HALF: i32 = 3;
/// The cells a start or goal may be in, on each axis: the authors' `uniform(1, 30)` cut to whole
/// cells, 1..=29.
pub const START_CELL_MIN: i32 = 1;
pub const START_CELL_MAX: i32 = SIZE as i32 - 3;

/// The authors' start and goal window along one axis around cell `c`: `max(c − 3, 0)` to
/// `min(c + 4, 31)`, end exclusive. Clipped to the grid, and never the last row or column
/// (their bound was `grid_size − 1`).
pub fn start_window(c: i32) -> (i32, i32) {
    (
        (c - START_BLOCK_HALF).max(0),
        (c + START_BLOCK_HALF + 1).min(SIZE as i32 - 1),
    )
}

/// Whether the authors' window around `cell` (x, y) holds no obstacle ([`start_window`] on
/// each axis): what a start or goal in that cell needs.
pub fn window_is_free(grid: &Grid, (x, y): (i32, i32)) -> bool {
    let ((x0, x1), (y0, y1)) = (start_window(x), start_window(y));
    !grid.rect_has_obstacle(Rect::new(x0, y0, x1 - x0, y1 - y0))
}

/// The cell the authors' window is taken around for a position: (⌊x⌋, ⌊y⌋).
pub fn position_cell(p: [f64; 2]) -> (i32, i32) {
    (p[0].floor() as i32, p[1].floor() as i32)
}
/// Mean and standard deviation of a level rectangle's width and height, in cells.
pub const RECT_SIDE_MEAN: f64 = 8.0;
pub const RECT_SIDE_SD: f64 = 1.0;
/// Distance, beyond half the diagonal, between a passage rectangle's centre and the line.
pub const HARD_PASSAGE_OFFSET: f64 = 1.0;
/// Easy test episodes draw the goal within ± this of the start on each axis (the report's
/// evaluation; a `[world]` setting).
pub const EASY_GOAL_CAP: f64 = 15.0;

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
    /// workspace. A hard workspace is [`Level::generate_base`]`(seed)` plus one passage, for a
    /// start and goal drawn on it, which become its fixed start and goal.
    pub fn generate(self, seed: u64) -> Workspace {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        loop {
            let base = self.draw_base(seed, &mut rng);
            if self != Level::Hard {
                return base;
            }
            // Fails only if no start and goal is found in 10 000 draws; then draw again.
            if let Ok(ws) = hard_episode(&base, &mut rng) {
                return ws;
            }
        }
    }

    /// The workspace test episodes of this level are drawn on: [`Level::generate`] for every
    /// level but `hard`, whose base has its 3–4 rectangles and no passage (no fixed start and
    /// goal).
    pub fn generate_base(self, seed: u64) -> Workspace {
        self.draw_base(seed, &mut ChaCha8Rng::seed_from_u64(seed))
    }

    fn draw_base(self, seed: u64, rng: &mut ChaCha8Rng) -> Workspace {
        loop {
            let (grid, rects) = match self {
                Level::Empty => (Grid::empty(), Vec::new()),
                Level::Train => rectangles(rng, 4, 5),
                Level::Easy => rectangles(rng, 2, 3),
                Level::Medium => match non_overlapping(rng, 4, 5) {
                    Some(r) => r,
                    None => continue,
                },
                Level::Hard => match non_overlapping(rng, 3, 4) {
                    Some(r) => r,
                    None => continue,
                },
            };
            let ws = Workspace::new(self, seed, grid, rects, None);
            if ws.has_start_goal() {
                return ws;
            }
        }
    }

    /// The goal cap of this level's test episodes by default: [`EASY_GOAL_CAP`] for `easy`,
    /// none for the others.
    pub fn default_goal_cap(self) -> Option<f64> {
        (self == Level::Easy).then_some(EASY_GOAL_CAP)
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

fn rectangles<R: Rng + ?Sized>(rng: &mut R, min: usize, max: usize) -> (Grid, Vec<Rect>) {
    let n = rng.random_range(min..=max);
    let mut grid = Grid::empty();
    let rects: Vec<Rect> = (0..n).map(|_| random_rect(rng)).collect();
    for &r in &rects {
        grid.fill_rect(r);
    }
    (grid, rects)
}

/// `min`–`max` rectangles, none sharing a cell with an earlier one (medium, and hard's base).
/// A rectangle that would is drawn again (up to 1000 times, then the whole workspace is drawn
/// again).
fn non_overlapping<R: Rng + ?Sized>(
    rng: &mut R,
    min: usize,
    max: usize,
) -> Option<(Grid, Vec<Rect>)> {
    let n = rng.random_range(min..=max);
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

/// The hard passage for `start` and `goal` (which must be more than 1 apart): two rectangles of
/// one shared size (each side ~ N(8, 1), truncated), centred at a uniform fraction t ∈ [0, 1) of
/// the way along the start–goal line, one on each side, their centres half the diagonal + 1
/// from the line. A rectangle of centre c spans the cells from ⌊c − w/2⌋ (its origin; the
/// authors' `int(c − w/2)` on the grid) for w cells, so its cells sit up to a cell off centre
/// towards −x and −y; the rectangles are clipped to the grid when drawn.
pub fn passage<R: Rng + ?Sized>(rng: &mut R, start: [f64; 2], goal: [f64; 2]) -> [Rect; 2] {
    let w = rect_side(rng, RECT_SIDE_MEAN, RECT_SIDE_SD);
    let h = rect_side(rng, RECT_SIDE_MEAN, RECT_SIDE_SD);
    let t: f64 = rng.random_range(0.0..1.0);
    let (dx, dy) = (goal[0] - start[0], goal[1] - start[1]);
    let len = dx.hypot(dy);
    let normal = [-dy / len, dx / len];
    let mid = [start[0] + t * dx, start[1] + t * dy];
    let offset = (w as f64).hypot(h as f64) / 2.0 + HARD_PASSAGE_OFFSET;
    [1.0, -1.0].map(|side| {
        let cx = mid[0] + side * offset * normal[0];
        let cy = mid[1] + side * offset * normal[1];
        Rect {
            x: (cx - w as f64 / 2.0).floor() as i32,
            y: (cy - h as f64 / 2.0).floor() as i32,
            w,
            h,
        }
    })
}

/// One hard episode on `base`: a start and goal drawn by the common rule
/// ([`Workspace::sample_start_goal`]), then the [`passage`] for them. Where the passage blocks
/// the 7×7 block around the start or the goal, the inner 5×5 is cleared, so neither starts in
/// collision. The result keeps the base's level and seed, lists the base's rectangles then the
/// passage pair, and has the start and goal fixed.
pub fn hard_episode<R: Rng + ?Sized>(base: &Workspace, rng: &mut R) -> Result<Workspace, EnvError> {
    let sg = base.sample_start_goal(rng)?;
    let pair = passage(rng, sg.start, sg.goal);
    let mut grid = base.grid;
    for r in pair {
        grid.fill_rect(r);
    }
    for p in [sg.start, sg.goal] {
        let cell = position_cell(p);
        if !window_is_free(&grid, cell) {
            // The window without its outer ring: the 5×5 around the cell, where not clipped.
            let ((x0, x1), (y0, y1)) = (start_window(cell.0), start_window(cell.1));
            grid.clear_rect(Rect::new(x0 + 1, y0 + 1, x1 - x0 - 2, y1 - y0 - 2));
            // Where the window is clipped at the grid's far edge, that 5×5 can leave an
            // obstacle cell within 1.5 of the position (the authors' episode then began in
            // collision); ours clears the whole window instead, so no episode does.
            if grid.contact(p).is_some() {
                grid.clear_rect(Rect::new(x0, y0, x1 - x0, y1 - y0));
            }
        }
    }
    let mut rects = base.rects.clone();
    rects.extend(pair);
    Ok(Workspace::new(base.level, base.seed, grid, rects, Some(sg)))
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
        let mut start_cells = Vec::new();
        for y in START_CELL_MIN..=START_CELL_MAX {
            for x in START_CELL_MIN..=START_CELL_MAX {
                if window_is_free(&grid, (x, y)) {
                    start_cells.push((y as usize * SIZE + x as usize) as u16);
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

    /// A start: a start cell's centre (a whole-cell position), uniform over the start cells.
    /// Needs a start cell.
    fn draw_start<R: Rng + ?Sized>(&self, rng: &mut R) -> [f64; 2] {
        let c = self.start_cells[rng.random_range(0..self.start_cells.len())] as usize;
        [(c % SIZE) as f64, (c / SIZE) as f64]
    }

    /// A goal: uniform over the start cells' squares [x, x + 1) × [y, y + 1), the authors'
    /// float goal in [1, 30) whose cell ⌊g⌋ has a free window. Needs a start cell.
    fn draw_goal<R: Rng + ?Sized>(&self, rng: &mut R) -> [f64; 2] {
        let c = self.start_cells[rng.random_range(0..self.start_cells.len())] as usize;
        [
            (c % SIZE) as f64 + rng.random_range(0.0..1.0),
            (c / SIZE) as f64 + rng.random_range(0.0..1.0),
        ]
    }

    /// The fixed start and goal, or a fresh pair as the authors drew them: the start a
    /// whole-cell position, the goal a float position, each in a start cell (see
    /// [`window_is_free`]), redrawn while the goal would be reached at the start.
    pub fn sample_start_goal<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<StartGoal, EnvError> {
        if let Some(sg) = self.fixed {
            return Ok(sg);
        }
        if self.start_cells.is_empty() {
            return Err(EnvError::NoStartGoal);
        }
        for _ in 0..10_000 {
            let start = self.draw_start(rng);
            let goal = self.draw_goal(rng);
            if !reached(start, goal) {
                return Ok(StartGoal { start, goal });
            }
        }
        Err(EnvError::NoStartGoal)
    }

    /// Like [`Workspace::sample_start_goal`], with the goal within ± `cap` of the start on each
    /// axis (the report's easy test episodes), as the authors drew it: the start first, then the
    /// goal uniform in the box [clip(s − cap), clip(s + cap)) on each axis (clipped to [1, 30)),
    /// redrawn until its cell has a free window and it is not reached at the start (a start
    /// with no such goal in 1000 draws is drawn again).
    pub fn sample_start_goal_capped<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        cap: f64,
    ) -> Result<StartGoal, EnvError> {
        if let Some(sg) = self.fixed {
            return Ok(sg);
        }
        if self.start_cells.is_empty() {
            return Err(EnvError::NoStartGoal);
        }
        let (lo, hi) = (START_CELL_MIN as f64, (START_CELL_MAX + 1) as f64);
        for _ in 0..100 {
            let start = self.draw_start(rng);
            let bounds = |s: f64| ((s - cap).clamp(lo, hi), (s + cap).clamp(lo, hi));
            let (bx, by) = (bounds(start[0]), bounds(start[1]));
            for _ in 0..1000 {
                let goal = [
                    bx.0 + (bx.1 - bx.0) * rng.random::<f64>(),
                    by.0 + (by.1 - by.0) * rng.random::<f64>(),
                ];
                if window_is_free(&self.grid, position_cell(goal)) && !reached(start, goal) {
                    return Ok(StartGoal { start, goal });
                }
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

/// One test episode: the workspace it runs in, its start and its goal (its env:
/// [`TestEpisode::env`], beside [`crate::Env`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TestEpisode {
    /// Index of its base workspace in the [`TestLevel`]'s buffer.
    pub index: usize,
    pub level: Level,
    /// Its base workspace's seed ([`Level::generate_base`]).
    pub seed: u64,
    /// The grid it runs in: its base's, or for `hard` the base plus this episode's passage.
    pub grid: Grid,
    /// The rectangles drawn: the base's, for `hard` then the passage pair.
    pub rects: Vec<Rect>,
    pub start: [f64; 2],
    pub goal: [f64; 2],
}

/// A level's test episodes as the report's evaluation drew them: a buffer of base workspaces
/// ([`Level::generate_base`]) and the level's rule for one episode on them (see the module
/// header). Build it with [`TestLevel::generate`] or [`TestLevel::held_out`].
#[derive(Clone, Debug)]
pub struct TestLevel {
    bases: WorkspaceBuffer,
    goal_cap: Option<f64>,
}

impl TestLevel {
    fn from_seeds(level: Level, seeds: &[u64], goal_cap: Option<f64>) -> TestLevel {
        TestLevel {
            bases: WorkspaceBuffer {
                level,
                workspaces: seeds.iter().map(|&s| level.generate_base(s)).collect(),
            },
            goal_cap,
        }
    }

    /// `count` bases from the workspace seeds [`WorkspaceBuffer::generate`] uses for `seed`
    /// (`hwr workspaces stats`). `goal_cap`: the goal within ± this of the start on each axis
    /// (see [`Level::default_goal_cap`]); `None` for none.
    pub fn generate(level: Level, count: usize, seed: u64, goal_cap: Option<f64>) -> TestLevel {
        TestLevel::from_seeds(level, &workspace_seeds(seed, count), goal_cap)
    }

    /// `count` bases from the seeds of [`WorkspaceBuffer::train_test`]'s test buffer: unseen by
    /// the training buffer of the same `seed` (the evaluator).
    pub fn held_out(level: Level, count: usize, seed: u64, goal_cap: Option<f64>) -> TestLevel {
        TestLevel::from_seeds(level, &workspace_seeds(seed, 2 * count)[count..], goal_cap)
    }

    /// The bases of [`WorkspaceBuffer::train_test`]'s *training* buffer for `seed`, with test
    /// episodes drawn on them as on any test level: a diagnostic of how much a policy does better
    /// on the workspaces it trained on than on unseen ones. For `hard` these are the training
    /// workspaces' bases, each episode with a new passage.
    pub fn on_training_workspaces(
        level: Level,
        count: usize,
        seed: u64,
        goal_cap: Option<f64>,
    ) -> TestLevel {
        TestLevel::from_seeds(level, &workspace_seeds(seed, 2 * count)[..count], goal_cap)
    }

    pub fn level(&self) -> Level {
        self.bases.level
    }

    /// The base workspaces (for `hard` without their passages).
    pub fn bases(&self) -> &WorkspaceBuffer {
        &self.bases
    }

    pub fn goal_cap(&self) -> Option<f64> {
        self.goal_cap
    }

    /// Draws one test episode: a base uniformly, then start and goal (and for `hard` the
    /// passage).
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<TestEpisode, EnvError> {
        if self.bases.is_empty() {
            return Err(EnvError::EmptyBuffer);
        }
        let (index, base) = self.bases.sample(rng);
        let (grid, rects, sg) = if self.level() == Level::Hard {
            let ws = hard_episode(base, rng)?;
            let sg = ws.fixed.ok_or(EnvError::NoStartGoal)?;
            (ws.grid, ws.rects, sg)
        } else {
            let sg = match self.goal_cap {
                Some(cap) => base.sample_start_goal_capped(rng, cap)?,
                None => base.sample_start_goal(rng)?,
            };
            (base.grid, base.rects.clone(), sg)
        };
        Ok(TestEpisode {
            index,
            level: base.level,
            seed: base.seed,
            grid,
            rects,
            start: sg.start,
            goal: sg.goal,
        })
    }

    /// The first `n` test episodes of evaluation seed `seed`, drawn from one ChaCha8 stream
    /// seeded by `seed` and the level's name. A pure function of the bases, the cap, `n` and
    /// `seed`: every evaluation with the same seed sees the same episodes, and a shorter list is
    /// a prefix of a longer one.
    pub fn episodes(&self, n: usize, seed: u64) -> Result<Vec<TestEpisode>, EnvError> {
        let salt = self
            .level()
            .name()
            .bytes()
            .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ salt);
        (0..n).map(|_| self.draw(&mut rng)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::Env;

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
                }
                let base = if l == Level::Hard {
                    // The passage pair comes last; where it blocked a start's or goal's
                    // window, the window without its outer ring was cleared (the whole window
                    // where that left the position in collision).
                    let sg = ws.fixed.expect("hard has a fixed start and goal");
                    for p in [sg.start, sg.goal] {
                        let c = position_cell(p);
                        if !window_is_free(&g, c) {
                            let ((x0, x1), (y0, y1)) = (start_window(c.0), start_window(c.1));
                            g.clear_rect(Rect::new(x0 + 1, y0 + 1, x1 - x0 - 2, y1 - y0 - 2));
                            if g.contact(p).is_some() {
                                g.clear_rect(Rect::new(x0, y0, x1 - x0, y1 - y0));
                            }
                        }
                    }
                    &ws.rects[..ws.rects.len() - 2]
                } else {
                    &ws.rects[..]
                };
                for r in base {
                    assert!((0..32).contains(&r.x) && (0..32).contains(&r.y));
                    sides.extend([r.w, r.h]);
                }
                assert_eq!(
                    g, ws.grid,
                    "the grid is exactly the union of its rectangles (hard: minus the cleared blocks)"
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

    /// Checks one hard episode's workspace: its base, its passage pair and its start and goal.
    fn check_hard(ws: &Workspace, base: &Workspace) {
        let sg = ws.fixed.expect("a hard episode has a fixed start and goal");
        let n = ws.rects.len();
        assert_eq!(
            &ws.rects[..n - 2],
            &base.rects[..],
            "the base's rectangles come first"
        );
        assert!((3..=4).contains(&base.rects.len()));
        // The base never overlaps: medium's rule.
        let mut g = Grid::empty();
        for r in &base.rects {
            assert!(!g.rect_has_obstacle(*r));
            g.fill_rect(*r);
        }
        assert_eq!(g, base.grid);
        assert!(
            window_is_free(&base.grid, position_cell(sg.start))
                && window_is_free(&base.grid, position_cell(sg.goal))
        );
        // The start is never in collision: its window is free, or the clearing made it free of
        // contact. (A goal by the last column or row may touch an obstacle there, as the
        // authors' could; it is reached before any collision counts.)
        assert_eq!(ws.grid.contact(sg.start), None, "{:?}", sg.start);
        assert!(Env::new(ws.grid, ws.level, ws.seed, sg.start, sg.goal).is_ok());
        // The pair: one shared size, centres on opposite sides, each half the diagonal + 1 from
        // the line (give or take the rounding to whole cells), at a fraction in [0, 1] along it.
        let (a, b) = (ws.rects[n - 2], ws.rects[n - 1]);
        assert_eq!((a.w, a.h), (b.w, b.h));
        let (dx, dy) = (sg.goal[0] - sg.start[0], sg.goal[1] - sg.start[1]);
        let len = dx.hypot(dy);
        let place = |r: &Rect| {
            // The centre c the origin ⌊c − w/2⌋ came from lies in [x + w/2, x + w/2 + 1).
            let cx = r.x as f64 + r.w as f64 / 2.0 + 0.5 - sg.start[0];
            let cy = r.y as f64 + r.h as f64 / 2.0 + 0.5 - sg.start[1];
            let cross = (dx * cy - dy * cx) / len;
            let along = (dx * cx + dy * cy) / len;
            let want = (r.w as f64).hypot(r.h as f64) / 2.0 + HARD_PASSAGE_OFFSET;
            assert!((cross.abs() - want).abs() <= 0.75, "{cross} vs {want}");
            assert!((-0.75..=len + 0.75).contains(&along), "{along} of {len}");
            cross.signum()
        };
        assert_eq!(place(&a), -place(&b));
    }

    #[test]
    fn hard_is_a_base_plus_the_passage_for_its_start_and_goal() {
        for seed in 0..300 {
            let ws = Level::Hard.generate(seed);
            let base = Level::Hard.generate_base(seed);
            assert_eq!(
                (base.fixed, base.level, base.seed),
                (None, Level::Hard, seed)
            );
            check_hard(&ws, &base);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            assert_eq!(ws.sample_start_goal(&mut rng).unwrap(), ws.fixed.unwrap());
        }
        // Other levels: the base is the workspace.
        for l in [Level::Empty, Level::Train, Level::Medium, Level::Easy] {
            for seed in 0..20 {
                assert_eq!(l.generate(seed), l.generate_base(seed));
            }
        }
    }

    #[test]
    fn hard_test_episodes_see_a_passage_each() {
        let test = TestLevel::held_out(Level::Hard, 100, 3, None);
        let eps = test.episodes(1000, 7).unwrap();
        let mut grids = std::collections::HashSet::new();
        let mut cleared = 0;
        for ep in &eps {
            let base = &test.bases().workspaces[ep.index];
            assert_eq!(base.fixed, None);
            let ws = Workspace::new(
                ep.level,
                ep.seed,
                ep.grid,
                ep.rects.clone(),
                Some(StartGoal {
                    start: ep.start,
                    goal: ep.goal,
                }),
            );
            check_hard(&ws, base);
            assert!(ep.env().is_ok());
            cleared += !window_is_free(&ep.grid, position_cell(ep.start)) as usize;
            grids.insert(ep.grid);
        }
        assert!(grids.len() >= 990, "{} distinct grids", grids.len());
        // Not vacuous: the clearing happens.
        assert!(cleared > 20, "{cleared} starts cleared");
    }

    #[test]
    fn easy_test_goals_lie_within_the_cap() {
        let capped = TestLevel::held_out(Level::Easy, 100, 1, Level::Easy.default_goal_cap());
        let free = TestLevel::held_out(Level::Easy, 100, 1, None);
        assert_eq!(capped.goal_cap(), Some(EASY_GOAL_CAP));
        let beyond = |eps: &[TestEpisode]| {
            eps.iter()
                .filter(|e| {
                    (e.goal[0] - e.start[0]).abs() > 15.0 || (e.goal[1] - e.start[1]).abs() > 15.0
                })
                .count()
        };
        let eps = capped.episodes(2000, 4).unwrap();
        assert_eq!(beyond(&eps), 0);
        for e in &eps {
            let ws = &capped.bases().workspaces[e.index];
            assert!(
                window_is_free(&ws.grid, position_cell(e.start))
                    && window_is_free(&ws.grid, position_cell(e.goal))
            );
            assert!(!reached(e.start, e.goal));
        }
        assert!(beyond(&free.episodes(2000, 4).unwrap()) > 200);
        // A cap no goal fits gives an error, not a hang.
        let tight = TestLevel::held_out(Level::Easy, 5, 1, Some(0.5));
        assert_eq!(tight.episodes(1, 0), Err(EnvError::NoStartGoal));
        // Medium and hard draw no cap by default.
        assert_eq!(Level::Medium.default_goal_cap(), None);
        assert_eq!(Level::Hard.default_goal_cap(), None);
    }

    #[test]
    fn training_workspace_episodes_are_drawn_on_the_training_buffer() {
        for l in [Level::Train, Level::Medium, Level::Easy, Level::Empty] {
            let (train, test) = WorkspaceBuffer::train_test(l, 30, 7);
            let on = TestLevel::on_training_workspaces(l, 30, 7, None);
            assert_eq!(on.bases().workspaces, train.workspaces, "{l}");
            if l != Level::Empty {
                assert_ne!(on.bases().workspaces, test.workspaces, "{l}");
            }
            // Episodes are drawn on them as on a held-out level.
            let eps = on.episodes(50, 1).unwrap();
            assert!(
                eps.iter().all(|e| e.grid == train.workspaces[e.index].grid),
                "{l}"
            );
        }
        // Hard: the training workspaces' bases, each episode with its own passage.
        let on = TestLevel::on_training_workspaces(Level::Hard, 30, 7, None);
        let train = WorkspaceBuffer::train_test(Level::Hard, 30, 7).0;
        assert!(
            on.bases()
                .workspaces
                .iter()
                .zip(&train.workspaces)
                .all(|(b, t)| b.seed == t.seed)
        );
    }

    #[test]
    fn test_episodes_are_a_function_of_the_evaluation_seed() {
        for l in [Level::Easy, Level::Medium, Level::Hard] {
            let a = TestLevel::held_out(l, 100, 0, l.default_goal_cap());
            let b = TestLevel::held_out(l, 100, 0, l.default_goal_cap());
            let ea = a.episodes(1000, 12_345).unwrap();
            assert_eq!(ea, b.episodes(1000, 12_345).unwrap(), "{l}");
            assert_eq!(
                &ea[..200],
                &a.episodes(200, 12_345).unwrap()[..],
                "{l}: a prefix"
            );
            assert_ne!(ea, a.episodes(1000, 12_346).unwrap(), "{l}");
            // Held out: no base is a training workspace.
            let train = WorkspaceBuffer::train_test(l, 100, 0).0;
            assert!(
                a.bases()
                    .workspaces
                    .iter()
                    .all(|w| train.workspaces.iter().all(|t| t.seed != w.seed))
            );
        }
    }

    /// The SL-feasible fractions of `hwr workspaces stats --level L --count 100 --episodes 1000
    /// --seed S`: the report's box test, ours (physical), and the box test with the authors'
    /// window (no last row and column).
    fn sl_fractions(level: Level, seed: u64, cap: Option<f64>) -> (f64, f64, f64) {
        let eps = TestLevel::generate(level, 100, seed, cap)
            .episodes(1000, seed)
            .unwrap();
        let frac = |f: &dyn Fn(&TestEpisode) -> bool| {
            eps.iter().filter(|e| f(e)).count() as f64 / eps.len() as f64
        };
        (
            frac(&|e| crate::sl_box(&e.grid, e.start, e.goal)),
            frac(&|e| crate::sl_physical(&e.grid, e.start, e.goal)),
            frac(&|e| crate::episode::box_walk(&e.grid, e.start, e.goal, SIZE as i32 - 2)),
        )
    }

    /// The calibration against the report's Tables I–III "SL feasible" column (box test):
    /// 87–90% easy, 55–59% medium, 1% hard. Seeds 0–2, and 11 (picked before measuring).
    #[test]
    fn calibration_box_test_matches_the_report() {
        let bands = [
            (Level::Easy, 0.84, 0.91),
            (Level::Medium, 0.53, 0.63),
            (Level::Hard, 0.0, 0.03),
        ];
        let mut failures = Vec::new();
        for (level, lo, hi) in bands {
            for seed in [0, 1, 2, 11] {
                let (b, p, authors) = sl_fractions(level, seed, level.default_goal_cap());
                println!(
                    "{level:<6} seed {seed:>2}: sl_box {b:.3} (band {lo}–{hi}), sl_physical {p:.3}, \
                     box without last row/column {authors:.3}"
                );
                if !(lo..=hi).contains(&b) {
                    failures.push(format!(
                        "{level} seed {seed}: sl_box {b:.3} not in [{lo}, {hi}]"
                    ));
                }
            }
        }
        for seed in [0, 1, 2] {
            let (b, p, _) = sl_fractions(Level::Easy, seed, None);
            println!(
                "easy   seed {seed:>2} without the goal cap: sl_box {b:.3}, sl_physical {p:.3}"
            );
        }
        assert!(failures.is_empty(), "{failures:#?}");
    }

    #[test]
    fn starts_and_goals_have_a_free_block_and_are_apart() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for l in [Level::Empty, Level::Train, Level::Medium, Level::Easy] {
            for seed in 0..100 {
                let ws = l.generate(seed);
                for _ in 0..20 {
                    let sg = ws.sample_start_goal(&mut rng).unwrap();
                    // The authors' rule: a whole-cell start, a float goal, each in a cell
                    // 1..=29 whose window is free.
                    assert_eq!(sg.start, sg.start.map(f64::floor), "{l} {seed}");
                    for p in [sg.start, sg.goal] {
                        let c = position_cell(p);
                        assert!(window_is_free(&ws.grid, c), "{l} {seed} {p:?}");
                        assert!((1..=29).contains(&c.0) && (1..=29).contains(&c.1), "{p:?}");
                    }
                    // A start is never in contact (the window reaches 2 cells past it); a goal
                    // by the last column or row may be, as the authors' could.
                    assert_eq!(ws.grid.contact(sg.start), None);
                    assert!(!reached(sg.start, sg.goal));
                }
            }
        }
    }

    #[test]
    fn start_cells_are_exactly_the_cells_with_a_free_block() {
        for seed in 0..50 {
            let ws = Level::Train.generate(seed);
            // The authors' window: rows and columns max(c − 3, 0) .. min(c + 4, 31), end
            // exclusive, for cells 1..=29.
            let brute: Vec<u16> = (0..1024u16)
                .filter(|&c| {
                    let (x, y) = ((c % 32) as usize, (c / 32) as usize);
                    (1..=29).contains(&x)
                        && (1..=29).contains(&y)
                        && (y.saturating_sub(3)..(y + 4).min(31)).all(|yy| {
                            (x.saturating_sub(3)..(x + 4).min(31)).all(|xx| !ws.grid.get(xx, yy))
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
