//! The 32×32 occupancy grid and the collision rule.
//!
//! `grid[y][x]`, 1 = obstacle. Cell (x, y) has its centre at the continuous point (x, y). Every
//! cell outside the grid counts as an obstacle: those are the walls. Stored as one `u32` bit row
//! per y (bit x), so a grid is 128 bytes, `Copy` and `Hash`.

use std::fmt;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Side of the square grid, in cells.
pub const SIZE: usize = 32;
/// Number of cells.
pub const CELLS: usize = SIZE * SIZE;
/// The robot collides when its centre is closer than this to the centre of a blocked cell.
pub const COLLISION_DISTANCE: f64 = 1.5;
const COLLISION_D2: f64 = COLLISION_DISTANCE * COLLISION_DISTANCE;

/// What the robot touched: an obstacle cell inside the grid, or a cell outside it (a wall).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Contact {
    Obstacle,
    Wall,
}

/// An axis-aligned rectangle of cells: columns `x..x+w`, rows `y..y+h`. May reach past the grid;
/// drawing it clips it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Rect {
    pub x: i32,
    pub y: i32,
    pub w: i32,
    pub h: i32,
}

impl Rect {
    /// Columns `x..x+w`, rows `y..y+h`.
    pub const fn new(x: i32, y: i32, w: i32, h: i32) -> Rect {
        Rect { x, y, w, h }
    }

    /// The rectangle's cells that lie inside the grid, as an (x0, y0, x1, y1) inclusive range, or
    /// `None` when it lies entirely outside.
    pub fn clipped(&self) -> Option<(usize, usize, usize, usize)> {
        let x0 = self.x.max(0);
        let y0 = self.y.max(0);
        let x1 = (self.x + self.w - 1).min(SIZE as i32 - 1);
        let y1 = (self.y + self.h - 1).min(SIZE as i32 - 1);
        (self.w > 0 && self.h > 0 && x0 <= x1 && y0 <= y1).then_some((
            x0 as usize,
            y0 as usize,
            x1 as usize,
            y1 as usize,
        ))
    }
}

/// Bits `x0..=x1` set.
#[inline]
fn row_mask(x0: usize, x1: usize) -> u32 {
    debug_assert!(x0 <= x1 && x1 < SIZE);
    let upper = if x1 == SIZE - 1 {
        u32::MAX
    } else {
        (1u32 << (x1 + 1)) - 1
    };
    upper & !((1u32 << x0) - 1)
}

/// A 32×32 occupancy grid.
#[derive(Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct Grid {
    rows: [u32; SIZE],
}

impl Grid {
    /// A grid with no obstacles.
    pub const fn empty() -> Self {
        Grid { rows: [0; SIZE] }
    }

    /// Whether cell (x, y) inside the grid is an obstacle.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> bool {
        debug_assert!(x < SIZE && y < SIZE);
        self.rows[y] >> x & 1 == 1
    }

    /// Whether cell (x, y) is blocked; every cell outside the grid is (the walls).
    #[inline]
    pub fn is_blocked(&self, x: i32, y: i32) -> bool {
        if (x as u32) < SIZE as u32 && (y as u32) < SIZE as u32 {
            self.rows[y as usize] >> x & 1 == 1
        } else {
            true
        }
    }

    pub fn set(&mut self, x: usize, y: usize, obstacle: bool) {
        if obstacle {
            self.rows[y] |= 1 << x;
        } else {
            self.rows[y] &= !(1 << x);
        }
    }

    /// Row `y` as a bit set (bit x = cell (x, y)).
    pub fn row_bits(&self, y: usize) -> u32 {
        self.rows[y]
    }

    /// Marks the rectangle's cells inside the grid as obstacles.
    pub fn fill_rect(&mut self, r: Rect) {
        if let Some((x0, y0, x1, y1)) = r.clipped() {
            let m = row_mask(x0, x1);
            for row in &mut self.rows[y0..=y1] {
                *row |= m;
            }
        }
    }

    /// Frees the rectangle's cells inside the grid.
    pub fn clear_rect(&mut self, r: Rect) {
        if let Some((x0, y0, x1, y1)) = r.clipped() {
            let m = row_mask(x0, x1);
            for row in &mut self.rows[y0..=y1] {
                *row &= !m;
            }
        }
    }

    /// Whether any cell of the rectangle inside the grid is an obstacle.
    pub fn rect_has_obstacle(&self, r: Rect) -> bool {
        match r.clipped() {
            Some((x0, y0, x1, y1)) => {
                let m = row_mask(x0, x1);
                self.rows[y0..=y1].iter().any(|row| row & m != 0)
            }
            None => false,
        }
    }

    /// Whether the rectangle lies entirely inside the grid and all its cells are free.
    pub fn rect_is_free_inside(&self, r: Rect) -> bool {
        r.w > 0
            && r.h > 0
            && r.x >= 0
            && r.y >= 0
            && r.x + r.w <= SIZE as i32
            && r.y + r.h <= SIZE as i32
            && !self.rect_has_obstacle(r)
    }

    /// The (2k+1)×(2k+1) block of cells centred on the cell nearest to `p`, which must lie
    /// inside the grid and be free.
    pub fn block_is_free(&self, p: [f64; 2], k: i32) -> bool {
        let (cx, cy) = nearest_cell(p);
        self.rect_is_free_inside(Rect::new(cx - k, cy - k, 2 * k + 1, 2 * k + 1))
    }

    /// Number of obstacle cells.
    pub fn obstacle_cells(&self) -> u32 {
        self.rows.iter().map(|r| r.count_ones()).sum()
    }

    /// Fraction of cells that are free.
    pub fn free_fraction(&self) -> f64 {
        1.0 - self.obstacle_cells() as f64 / CELLS as f64
    }

    /// Whether the two grids share an obstacle cell.
    pub fn overlaps(&self, other: &Grid) -> bool {
        self.rows.iter().zip(&other.rows).any(|(a, b)| a & b != 0)
    }

    /// Whether every obstacle cell of `other` is one of this grid's too.
    pub fn contains(&self, other: &Grid) -> bool {
        self.rows.iter().zip(&other.rows).all(|(a, b)| a & b == *b)
    }

    /// Number of 4-connected components of obstacle cells: the obstacles one sees.
    pub fn obstacle_components(&self) -> u32 {
        let mut seen = Grid::empty();
        let mut stack = Vec::new();
        let mut count = 0;
        for y in 0..SIZE {
            for x in 0..SIZE {
                if !self.get(x, y) || seen.get(x, y) {
                    continue;
                }
                count += 1;
                seen.set(x, y, true);
                stack.push((x, y));
                while let Some((cx, cy)) = stack.pop() {
                    let neighbours = [
                        (cx.wrapping_sub(1), cy),
                        (cx + 1, cy),
                        (cx, cy.wrapping_sub(1)),
                        (cx, cy + 1),
                    ];
                    for (nx, ny) in neighbours {
                        if nx < SIZE && ny < SIZE && self.get(nx, ny) && !seen.get(nx, ny) {
                            seen.set(nx, ny, true);
                            stack.push((nx, ny));
                        }
                    }
                }
            }
        }
        count
    }

    /// The grid moved by (dx, dy) cells: cell (x, y) goes to (x + dx, y + dy). Cells moved out
    /// are lost; cells moved in are free.
    pub fn shifted(&self, dx: i32, dy: i32) -> Grid {
        let mut out = Grid::empty();
        if dx.unsigned_abs() as usize >= SIZE || dy.unsigned_abs() as usize >= SIZE {
            return out;
        }
        for y in 0..SIZE as i32 {
            let ny = y + dy;
            if !(0..SIZE as i32).contains(&ny) {
                continue;
            }
            let row = self.rows[y as usize];
            out.rows[ny as usize] = if dx >= 0 { row << dx } else { row >> -dx };
        }
        out
    }

    /// Row-major bytes (index `y * 32 + x`), 1 = obstacle.
    pub fn to_bytes(&self) -> [u8; CELLS] {
        let mut out = [0u8; CELLS];
        for (y, chunk) in out.chunks_exact_mut(SIZE).enumerate() {
            for (x, v) in chunk.iter_mut().enumerate() {
                *v = self.get(x, y) as u8;
            }
        }
        out
    }

    /// Row-major floats (index `y * 32 + x`), 1.0 = obstacle: the CAE encoder's input.
    pub fn to_f32(&self) -> [f32; CELLS] {
        let mut out = [0f32; CELLS];
        for (y, chunk) in out.chunks_exact_mut(SIZE).enumerate() {
            for (x, v) in chunk.iter_mut().enumerate() {
                *v = self.get(x, y) as u8 as f32;
            }
        }
        out
    }

    /// From row-major bytes (index `y * 32 + x`), each 0 or 1.
    pub fn from_bytes(bytes: &[u8]) -> Result<Grid, GridError> {
        if bytes.len() != CELLS {
            return Err(GridError::Length(bytes.len()));
        }
        let mut g = Grid::empty();
        for (i, &b) in bytes.iter().enumerate() {
            match b {
                0 => {}
                1 => g.set(i % SIZE, i / SIZE, true),
                other => {
                    return Err(GridError::Value {
                        index: i,
                        value: other,
                    });
                }
            }
        }
        Ok(g)
    }

    /// 32 strings of 32 '0'/'1' characters, index = y, character index = x.
    pub fn to_rows(&self) -> Vec<String> {
        (0..SIZE)
            .map(|y| {
                (0..SIZE)
                    .map(|x| if self.get(x, y) { '1' } else { '0' })
                    .collect()
            })
            .collect()
    }

    /// The inverse of [`Grid::to_rows`].
    pub fn from_rows<S: AsRef<str>>(rows: &[S]) -> Result<Grid, GridError> {
        if rows.len() != SIZE {
            return Err(GridError::Rows(rows.len()));
        }
        let mut g = Grid::empty();
        for (y, row) in rows.iter().enumerate() {
            let row = row.as_ref();
            if row.len() != SIZE {
                return Err(GridError::RowLength {
                    y,
                    len: row.chars().count(),
                });
            }
            for (x, c) in row.bytes().enumerate() {
                match c {
                    b'0' => {}
                    b'1' => g.set(x, y, true),
                    _ => return Err(GridError::Char { x, y }),
                }
            }
        }
        Ok(g)
    }

    /// Whether a robot centred at `p` collides, and with what. When several blocked cells are
    /// closer than 1.5, the nearest one decides; on a tie an obstacle wins over a wall.
    ///
    /// Only the cells whose centres lie within 1.5 of `p` on both axes can matter: at most 3×3.
    #[inline]
    pub fn contact(&self, p: [f64; 2]) -> Option<Contact> {
        let [px, py] = p;
        // Smallest integer strictly above px - 1.5, largest strictly below px + 1.5.
        let x_lo = (px - COLLISION_DISTANCE).floor() as i32 + 1;
        let x_hi = (px + COLLISION_DISTANCE).ceil() as i32 - 1;
        let y_lo = (py - COLLISION_DISTANCE).floor() as i32 + 1;
        let y_hi = (py + COLLISION_DISTANCE).ceil() as i32 - 1;
        let mut best = COLLISION_D2;
        let mut found = None;
        for y in y_lo..=y_hi {
            let dy = py - y as f64;
            let dy2 = dy * dy;
            for x in x_lo..=x_hi {
                if !self.is_blocked(x, y) {
                    continue;
                }
                let dx = px - x as f64;
                let d2 = dx * dx + dy2;
                let wall = !((x as u32) < SIZE as u32 && (y as u32) < SIZE as u32);
                if d2 < best || (d2 == best && found == Some(Contact::Wall) && !wall) {
                    best = d2;
                    found = Some(if wall {
                        Contact::Wall
                    } else {
                        Contact::Obstacle
                    });
                }
            }
        }
        found
    }

    /// Distance from `p` to the centre of the nearest blocked cell, walls included. The robot
    /// collides exactly when this is below 1.5.
    pub fn clearance(&self, p: [f64; 2]) -> f64 {
        let [px, py] = p;
        // Nearest wall cell: column -1 or 32, or row -1 or 32, at the nearest integer along it.
        let fx = px - px.round();
        let fy = py - py.round();
        let mut best = f64::INFINITY;
        for (d_axis, d_other) in [
            (px + 1.0, fy),
            (SIZE as f64 - px, fy),
            (py + 1.0, fx),
            (SIZE as f64 - py, fx),
        ] {
            if d_axis >= 0.0 {
                best = best.min(d_axis * d_axis + d_other * d_other);
            } else {
                // p is beyond the wall: every lattice point there is a wall cell.
                best = best.min(fx * fx + fy * fy);
            }
        }
        for y in 0..SIZE {
            let mut bits = self.rows[y];
            while bits != 0 {
                let x = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let dx = px - x as f64;
                let dy = py - y as f64;
                best = best.min(dx * dx + dy * dy);
            }
        }
        best.sqrt()
    }
}

/// The cell whose centre is nearest to `p` (halves round away from zero).
#[inline]
pub fn nearest_cell(p: [f64; 2]) -> (i32, i32) {
    (p[0].round() as i32, p[1].round() as i32)
}

/// Errors reading a grid.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GridError {
    #[error("a grid has {CELLS} cells, got {0}")]
    Length(usize),
    #[error("grid cell {index} is {value}, expected 0 or 1")]
    Value { index: usize, value: u8 },
    #[error("a grid has {SIZE} rows, got {0}")]
    Rows(usize),
    #[error("grid row {y} has {len} characters, expected {SIZE}")]
    RowLength { y: usize, len: usize },
    #[error("grid row {y} column {x} is not '0' or '1'")]
    Char { x: usize, y: usize },
}

impl fmt::Debug for Grid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Grid [")?;
        for row in self.to_rows() {
            writeln!(f, "  {}", row.replace('0', ".").replace('1', "#"))?;
        }
        write!(f, "]")
    }
}

impl Serialize for Grid {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_rows().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Grid {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let rows = Vec::<String>::deserialize(d)?;
        Grid::from_rows(&rows).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_grid(rng: &mut ChaCha8Rng, density: f64) -> Grid {
        let mut g = Grid::empty();
        for y in 0..SIZE {
            for x in 0..SIZE {
                g.set(x, y, rng.random_bool(density));
            }
        }
        g
    }

    /// The rule stated plainly: scan every cell, inside and (far enough) outside the grid.
    fn brute_force(g: &Grid, p: [f64; 2]) -> Option<Contact> {
        let mut best: Option<(f64, Contact)> = None;
        for y in -4..SIZE as i32 + 4 {
            for x in -4..SIZE as i32 + 4 {
                let inside = (0..SIZE as i32).contains(&x) && (0..SIZE as i32).contains(&y);
                let blocked = !inside || g.get(x as usize, y as usize);
                if !blocked {
                    continue;
                }
                let d = ((p[0] - x as f64).powi(2) + (p[1] - y as f64).powi(2)).sqrt();
                if d < 1.5 {
                    let kind = if inside {
                        Contact::Obstacle
                    } else {
                        Contact::Wall
                    };
                    let better = match best {
                        None => true,
                        Some((bd, bk)) => d < bd || (d == bd && bk == Contact::Wall && inside),
                    };
                    if better {
                        best = Some((d, kind));
                    }
                }
            }
        }
        best.map(|(_, k)| k)
    }

    #[test]
    fn collision_rule_matches_brute_force_on_random_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut hits = [0usize; 3];
        for round in 0..200 {
            let g = random_grid(&mut rng, [0.0, 0.02, 0.1, 0.3][round % 4]);
            for _ in 0..500 {
                let p = [rng.random_range(-1.0..33.0), rng.random_range(-1.0..33.0)];
                let fast = g.contact(p);
                assert_eq!(fast, brute_force(&g, p), "p = {p:?}\n{g:?}");
                // Collision exactly when clearance < 1.5.
                assert_eq!(fast.is_some(), g.clearance(p) < 1.5, "p = {p:?}");
                hits[match fast {
                    None => 0,
                    Some(Contact::Obstacle) => 1,
                    Some(Contact::Wall) => 2,
                }] += 1;
            }
            // Points on the lattice and at exactly 1.5, where rounding matters most.
            for _ in 0..100 {
                let x = rng.random_range(-1..33) as f64;
                let y = rng.random_range(-1..33) as f64;
                for p in [
                    [x, y],
                    [x + 0.5, y],
                    [x + 1.5, y],
                    [x, y - 1.5],
                    [x + 0.5, y + 0.5],
                ] {
                    assert_eq!(g.contact(p), brute_force(&g, p), "p = {p:?}");
                }
            }
        }
        assert!(
            hits.iter().all(|&h| h > 1000),
            "every kind is exercised: {hits:?}"
        );
    }

    #[test]
    fn collision_is_strictly_closer_than_one_and_a_half() {
        let mut g = Grid::empty();
        g.set(10, 10, true);
        assert_eq!(g.contact([11.5, 10.0]), None);
        assert_eq!(g.contact([11.49, 10.0]), Some(Contact::Obstacle));
        assert_eq!(g.contact([10.0, 8.5]), None);
        assert_eq!(g.contact([10.0, 8.51]), Some(Contact::Obstacle));
        assert_eq!(g.contact([11.0, 11.0]), Some(Contact::Obstacle)); // √2 < 1.5
        assert_eq!(g.contact([11.1, 11.1]), None); // 1.556
    }

    #[test]
    fn cells_outside_the_grid_are_walls() {
        let g = Grid::empty();
        assert_eq!(g.contact([0.5, 10.0]), None); // 1.5 from column -1
        assert_eq!(g.contact([0.49, 10.0]), Some(Contact::Wall));
        assert_eq!(g.contact([30.5, 10.0]), None);
        assert_eq!(g.contact([30.51, 10.0]), Some(Contact::Wall));
        assert_eq!(g.contact([10.0, 0.4]), Some(Contact::Wall));
        assert_eq!(g.contact([10.0, 30.6]), Some(Contact::Wall));
        assert_eq!(g.contact([15.0, 15.0]), None);
        // An obstacle nearer than the wall is reported as the obstacle.
        let mut g = Grid::empty();
        g.set(1, 10, true);
        assert_eq!(g.contact([0.9, 10.0]), Some(Contact::Obstacle));
        assert_eq!(g.contact([0.2, 12.0]), Some(Contact::Wall));
    }

    #[test]
    fn grid_is_indexed_y_then_x() {
        let mut g = Grid::empty();
        g.set(3, 1, true);
        let rows = g.to_rows();
        assert_eq!(&rows[1][3..4], "1");
        assert_eq!(rows[3].chars().filter(|&c| c == '1').count(), 0);
        assert_eq!(g.to_bytes()[32 + 3], 1);
        assert_eq!(g.to_f32()[32 + 3], 1.0);
        assert_eq!(g.obstacle_cells(), 1);
    }

    #[test]
    fn rows_bytes_and_json_round_trip() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..50 {
            let g = random_grid(&mut rng, 0.3);
            assert_eq!(Grid::from_rows(&g.to_rows()).unwrap(), g);
            assert_eq!(Grid::from_bytes(&g.to_bytes()).unwrap(), g);
            let json = serde_json::to_string(&g).unwrap();
            assert_eq!(serde_json::from_str::<Grid>(&json).unwrap(), g);
        }
        assert!(matches!(
            Grid::from_rows(&["0"; 31]),
            Err(GridError::Rows(31))
        ));
        let mut rows = Grid::empty().to_rows();
        rows[4].replace_range(0..1, "2");
        assert!(matches!(
            Grid::from_rows(&rows),
            Err(GridError::Char { x: 0, y: 4 })
        ));
        assert!(Grid::from_bytes(&[2u8; CELLS]).is_err());
    }

    #[test]
    fn rectangles_are_clipped_and_shifts_fill_with_free_cells() {
        let mut g = Grid::empty();
        g.fill_rect(Rect::new(28, -2, 8, 4));
        assert_eq!(g.obstacle_cells(), 4 * 2);
        assert!(g.get(31, 0) && g.get(28, 1) && !g.get(27, 1) && !g.get(28, 2));
        let s = g.shifted(-3, 2);
        assert_eq!(s.obstacle_cells(), 8);
        assert!(s.get(25, 2) && s.get(28, 3) && !s.get(29, 3));
        let s = g.shifted(2, 0);
        assert_eq!(s.obstacle_cells(), 4); // two columns moved out
        assert_eq!(g.obstacle_components(), 1);
        let mut h = g;
        h.fill_rect(Rect::new(0, 20, 3, 3));
        assert_eq!(h.obstacle_components(), 2);
        h.clear_rect(Rect::new(0, 0, 32, 32));
        assert_eq!(h, Grid::empty());
    }
}
