//! Range readings: how far the robot can move along a heading before it would collide, under the
//! world's collision rule ([`Grid::contact`]: the centre of a blocked cell, walls included,
//! closer than 1.5), capped at a range. They are an optional part of the agent's observation
//! (`[world] rays`), beyond the report's position, goal and CAE latent: the latent summarises the
//! whole workspace in 16 numbers, and says little about the obstacle just ahead.

use crate::grid::{COLLISION_DISTANCE, Grid, SIZE};

/// How far a reading reaches, in cells: about a third of the workspace, the length of a short
/// detour around one obstacle.
pub const RAY_RANGE: f64 = 10.0;

/// The most readings an observation may have.
pub const MAX_RAYS: usize = 64;

/// The blocked cells (walls included) whose centres lie within `range` + 1.5 of `p`, as centre
/// offsets from `p`. Only the nearest ring of wall cells can matter: any wall cell further out is
/// behind one of them.
fn blocked_near(grid: &Grid, p: [f64; 2], range: f64) -> Vec<[f64; 2]> {
    let reach = range + COLLISION_DISTANCE;
    let lo = |v: f64| ((v - reach).floor() as i32).max(-1);
    let hi = |v: f64| ((v + reach).ceil() as i32).min(SIZE as i32);
    let mut out = Vec::new();
    for y in lo(p[1])..=hi(p[1]) {
        for x in lo(p[0])..=hi(p[0]) {
            if grid.is_blocked(x, y) {
                out.push([x as f64 - p[0], y as f64 - p[1]]);
            }
        }
    }
    out
}

/// The first t in [0, range] at which `u`·t enters the open disc of radius 1.5 around one of
/// `cells` (offsets from the robot), or `range` if none.
fn first_entry(cells: &[[f64; 2]], u: [f64; 2], range: f64) -> f64 {
    const R2: f64 = COLLISION_DISTANCE * COLLISION_DISTANCE;
    let mut best = range;
    for c in cells {
        let along = c[0] * u[0] + c[1] * u[1];
        let across = c[0] * u[1] - c[1] * u[0];
        let h2 = across * across;
        if h2 >= R2 {
            continue;
        }
        let half = (R2 - h2).sqrt();
        if along + half <= 0.0 {
            continue; // behind the robot
        }
        best = best.min((along - half).max(0.0));
    }
    best
}

/// How far the robot at `p` can move along the unit vector `u` before it collides, at most
/// `range`; 0 if it collides at `p` already.
pub fn free_distance(grid: &Grid, p: [f64; 2], u: [f64; 2], range: f64) -> f64 {
    first_entry(&blocked_near(grid, p, range), u, range)
}

/// Fills `out` with one reading per heading, the headings evenly spaced counter-clockwise from
/// +x, each the free distance scaled from [0, [`RAY_RANGE`]] to [-1, 1] like the rest of the
/// observation.
pub fn ray_readings(grid: &Grid, p: [f64; 2], out: &mut [f32]) {
    if out.is_empty() {
        return;
    }
    let cells = blocked_near(grid, p, RAY_RANGE);
    let n = out.len() as f64;
    for (k, o) in out.iter_mut().enumerate() {
        let a = std::f64::consts::TAU * k as f64 / n;
        let d = first_entry(&cells, [a.cos(), a.sin()], RAY_RANGE);
        *o = (2.0 * d / RAY_RANGE - 1.0) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Level;
    use rand::{Rng, SeedableRng};

    /// The free distance by marching in steps of `h` and asking the world's own rule.
    fn marched(grid: &Grid, p: [f64; 2], u: [f64; 2], range: f64, h: f64) -> f64 {
        let mut t = 0.0;
        while t <= range {
            if grid.contact([p[0] + t * u[0], p[1] + t * u[1]]).is_some() {
                return t;
            }
            t += h;
        }
        range
    }

    #[test]
    fn readings_agree_with_the_worlds_collision_rule() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let h = 1e-3;
        let mut hits = 0;
        for seed in 0..20 {
            let grid = Level::Medium.generate(seed).grid;
            for _ in 0..20 {
                let p = [rng.random_range(0.0..31.0), rng.random_range(0.0..31.0)];
                let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let u = [a.cos(), a.sin()];
                let ours = free_distance(&grid, p, u, RAY_RANGE);
                let theirs = marched(&grid, p, u, RAY_RANGE, h);
                assert!(
                    (ours - theirs).abs() <= h + 1e-9,
                    "seed {seed} p {p:?} heading {a}: {ours} against {theirs} marched"
                );
                if ours < RAY_RANGE {
                    hits += 1;
                    // Just short of the reading the robot is free, just past it it collides.
                    if ours > 1e-6 {
                        let before = ours - 1e-6;
                        assert!(
                            grid.contact([p[0] + before * u[0], p[1] + before * u[1]])
                                .is_none()
                        );
                    }
                    let after = ours + 1e-6;
                    assert!(
                        grid.contact([p[0] + after * u[0], p[1] + after * u[1]])
                            .is_some()
                    );
                }
            }
        }
        assert!(hits > 100, "most rays end on something ({hits} of 400)");
    }

    #[test]
    fn an_empty_workspace_reads_the_walls_and_a_colliding_robot_reads_zero() {
        let g = Grid::empty();
        // At (16, 16), heading +x: the wall cells are at x = 32, so the robot collides past 14.5.
        assert!((free_distance(&g, [16.0, 16.0], [1.0, 0.0], 100.0) - 14.5).abs() < 1e-12);
        assert_eq!(
            free_distance(&g, [16.0, 16.0], [1.0, 0.0], RAY_RANGE),
            RAY_RANGE
        );
        // Already within 1.5 of the wall at x = -1.
        assert_eq!(free_distance(&g, [0.2, 16.0], [1.0, 0.0], RAY_RANGE), 0.0);
        let mut out = [0f32; 8];
        ray_readings(&g, [2.0, 16.0], &mut out);
        // Heading -x (k = 4): 3 - 1.5 = 1.5 cells free, scaled; heading +x: the cap.
        assert!((out[4] - (2.0 * 1.5 / RAY_RANGE - 1.0) as f32).abs() < 1e-6);
        assert_eq!(out[0], 1.0);
        assert!(out.iter().all(|v| (-1.0..=1.0).contains(v)));
    }
}
