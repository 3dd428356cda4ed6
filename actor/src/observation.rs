//! What the agent observes, as one row of floats: the scaled position and goal (4,
//! [`env::Env::obs_prefix`]), the workspace's CAE latent (16), then `rays` range readings
//! ([`env::sense`]) when `[world] rays` asks for them. With no rays (the default) this is the
//! report's observation.
//!
//! Every row is built here, whether the actor acts on it, stores it as a transition (real or
//! relabeled, in the relabeled workspace), or the evaluator or the imitation study acts on it,
//! so that a stored row is the row a policy would have seen.

use env::Grid;

use crate::LATENT_DIM;

/// The observation's layout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Observation {
    /// Range readings, evenly spaced headings from +x ([`env::sense::ray_readings`]).
    pub rays: usize,
}

impl Observation {
    /// The report's: position, goal and latent.
    pub const REPORT: Observation = Observation { rays: 0 };

    pub const fn with_rays(rays: usize) -> Self {
        Observation { rays }
    }

    /// Floats per row: 4 + 16 + rays.
    pub const fn dim(self) -> usize {
        4 + LATENT_DIM + self.rays
    }

    /// Writes into `row` (exactly [`dim`](Self::dim) long) the observation of a robot whose
    /// scaled position and goal are `prefix`, in `grid`, whose latent is `latent`. The readings
    /// are taken where `prefix` scales back to, so a row rebuilt from a stored transition is
    /// bit for bit the row that was acted on.
    pub fn fill(self, row: &mut [f32], prefix: &[f32; 4], grid: &Grid, latent: &[f32; LATENT_DIM]) {
        debug_assert_eq!(row.len(), self.dim());
        row[..4].copy_from_slice(prefix);
        row[4..4 + LATENT_DIM].copy_from_slice(latent);
        if self.rays > 0 {
            let p = env::world::unscale_position([prefix[0], prefix[1]]);
            env::sense::ray_readings(grid, p, &mut row[4 + LATENT_DIM..]);
        }
    }

    /// Appends one row to `out`.
    pub fn push(
        self,
        out: &mut Vec<f32>,
        prefix: &[f32; 4],
        grid: &Grid,
        latent: &[f32; LATENT_DIM],
    ) {
        let n = out.len();
        out.resize(n + self.dim(), 0.0);
        self.fill(&mut out[n..], prefix, grid, latent);
    }

    /// Checks that `policy_obs_dim` (a network's input size) fits this observation.
    pub fn check_policy(self, policy_obs_dim: usize) -> Result<(), String> {
        if policy_obs_dim == self.dim() {
            return Ok(());
        }
        Err(format!(
            "the policy takes {policy_obs_dim} observation numbers, but the observation has {} \
             (position and goal 4 + latent {LATENT_DIM} + world.rays {}): was it trained with \
             another [world] rays?",
            self.dim(),
            self.rays
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_layout_is_twenty_numbers_and_rays_follow_the_latent() {
        assert_eq!(Observation::REPORT.dim(), crate::OBS_DIM);
        let o = Observation::with_rays(8);
        assert_eq!(o.dim(), 28);
        let grid = Grid::empty();
        let prefix = env::world::scale_position([2.0, 16.0]);
        let prefix = [prefix[0], prefix[1], 0.5, -0.5];
        let latent = [0.25f32; LATENT_DIM];
        let mut row = Vec::new();
        o.push(&mut row, &prefix, &grid, &latent);
        assert_eq!(&row[..4], &prefix);
        assert_eq!(&row[4..20], &latent);
        let mut rays = [0f32; 8];
        env::sense::ray_readings(
            &grid,
            env::world::unscale_position([prefix[0], prefix[1]]),
            &mut rays,
        );
        assert_eq!(&row[20..], &rays);
        // Near the wall at x = -1 the reading towards it is short; away from it, the cap.
        assert!(row[20 + 4] < -0.5);
        assert_eq!(row[20], 1.0);
        assert!(o.check_policy(28).is_ok());
        let e = o.check_policy(20).unwrap_err();
        assert!(e.contains("takes 20") && e.contains("has 28"), "{e}");
    }
}
