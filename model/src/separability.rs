//! How well the CAE's latent tells two sets of workspaces apart: a held-out logistic-regression
//! accuracy, and the distance between the two sets' mean latents in units of their spread.
//!
//! Used to ask whether a relabeling strategy's workspaces (e.g. `rp`'s corridors) sit in a
//! region of latent space that the test workspaces never reach (`hwr cae eval --against medium`).
//! If a linear probe tells them apart almost perfectly, a critic can too: it can learn "this
//! latent means a hindsight success" instead of anything about obstacles (docs/rp-vs-ct.md).

use crate::cae::{Cae, LATENT};
use crate::error::{ModelError, Result};
use env::Grid;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Two sets of latents compared.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Separability {
    /// Workspaces per set.
    pub per_set: usize,
    /// Accuracy of a logistic regression on the 16 latent numbers, trained on one half of each
    /// set and scored on the other half. 0.5 = indistinguishable, 1.0 = linearly separable.
    pub probe_accuracy: f64,
    /// ‖mean(a) − mean(b)‖ divided by the root mean within-set variance summed over the 16
    /// dimensions (a multivariate effect size; 0 = same centre).
    pub centroid_distance: f64,
}

/// Compares the latents of `a` and `b` (equal numbers are used: the smaller set's size).
pub fn separability(cae: &Cae, a: &[Grid], b: &[Grid], seed: u64) -> Result<Separability> {
    let n = a.len().min(b.len());
    if n < 4 {
        return Err(ModelError::Config(format!(
            "separability needs at least 4 workspaces per set, got {n}"
        )));
    }
    let za = cae.encode(&a[..n])?;
    let zb = cae.encode(&b[..n])?;
    Ok(compare(&za, &zb, seed))
}

/// [`separability`] on latents already computed.
pub fn compare(za: &[[f32; LATENT]], zb: &[[f32; LATENT]], seed: u64) -> Separability {
    let n = za.len().min(zb.len());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rows: Vec<([f64; LATENT], f64)> = za[..n]
        .iter()
        .map(|z| (widen(z), 0.0))
        .chain(zb[..n].iter().map(|z| (widen(z), 1.0)))
        .collect();
    // Split each set in half, so both halves hold both labels equally.
    let (mut first, mut second): (Vec<_>, Vec<_>) = (Vec::new(), Vec::new());
    for label in [0.0, 1.0] {
        let mut set: Vec<_> = rows.iter().filter(|r| r.1 == label).cloned().collect();
        set.shuffle(&mut rng);
        let half = set.len() / 2;
        second.extend(set.split_off(half));
        first.extend(set);
    }
    rows.clear();
    let (mean, std) = standardisation(&first);
    let scale =
        |x: &[f64; LATENT]| -> [f64; LATENT] { std::array::from_fn(|i| (x[i] - mean[i]) / std[i]) };
    let train: Vec<_> = first.iter().map(|(x, y)| (scale(x), *y)).collect();
    let test: Vec<_> = second.iter().map(|(x, y)| (scale(x), *y)).collect();
    let (w, b) = fit_logistic(&train);
    let correct = test
        .iter()
        .filter(|(x, y)| (dot(&w, x) + b > 0.0) == (*y == 1.0))
        .count();
    Separability {
        per_set: n,
        probe_accuracy: correct as f64 / test.len() as f64,
        centroid_distance: centroid_distance(&za[..n], &zb[..n]),
    }
}

fn widen(z: &[f32; LATENT]) -> [f64; LATENT] {
    std::array::from_fn(|i| z[i] as f64)
}

fn dot(a: &[f64; LATENT], b: &[f64; LATENT]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn standardisation(rows: &[([f64; LATENT], f64)]) -> ([f64; LATENT], [f64; LATENT]) {
    let n = rows.len() as f64;
    let mean: [f64; LATENT] = std::array::from_fn(|i| rows.iter().map(|r| r.0[i]).sum::<f64>() / n);
    let std = std::array::from_fn(|i| {
        let v = rows.iter().map(|r| (r.0[i] - mean[i]).powi(2)).sum::<f64>() / n;
        v.sqrt().max(1e-6)
    });
    (mean, std)
}

/// L2-regularised (λ = 1e-3) logistic regression by full-batch gradient descent: the loss is
/// convex and the data small (16 features), so 2000 plain steps converge.
fn fit_logistic(rows: &[([f64; LATENT], f64)]) -> ([f64; LATENT], f64) {
    let (mut w, mut b) = ([0f64; LATENT], 0f64);
    let n = rows.len() as f64;
    let (lr, lambda) = (0.5, 1e-3);
    for _ in 0..2000 {
        let mut gw = [0f64; LATENT];
        let mut gb = 0f64;
        for (x, y) in rows {
            let p = 1.0 / (1.0 + (-(dot(&w, x) + b)).exp());
            let e = p - y;
            for i in 0..LATENT {
                gw[i] += e * x[i];
            }
            gb += e;
        }
        for i in 0..LATENT {
            w[i] -= lr * (gw[i] / n + lambda * w[i]);
        }
        b -= lr * gb / n;
    }
    (w, b)
}

fn centroid_distance(za: &[[f32; LATENT]], zb: &[[f32; LATENT]]) -> f64 {
    let mean = |z: &[[f32; LATENT]]| -> [f64; LATENT] {
        std::array::from_fn(|i| z.iter().map(|r| r[i] as f64).sum::<f64>() / z.len() as f64)
    };
    let (ma, mb) = (mean(za), mean(zb));
    let within = |z: &[[f32; LATENT]], m: &[f64; LATENT]| -> f64 {
        z.iter()
            .map(|r| {
                (0..LATENT)
                    .map(|i| (r[i] as f64 - m[i]).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / z.len() as f64
    };
    let spread = ((within(za, &ma) + within(zb, &mb)) / 2.0)
        .sqrt()
        .max(1e-12);
    let gap = (0..LATENT)
        .map(|i| (ma[i] - mb[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    gap / spread
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn cloud(n: usize, centre: f32, seed: u64) -> Vec<[f32; LATENT]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                std::array::from_fn(
                    |i| if i == 3 { centre } else { 0.0 } + rng.random_range(-1.0f32..1.0),
                )
            })
            .collect()
    }

    #[test]
    fn one_distribution_against_itself_is_a_coin_toss() {
        let s = compare(&cloud(400, 0.0, 1), &cloud(400, 0.0, 2), 7);
        assert!((0.4..=0.6).contains(&s.probe_accuracy), "{s:?}");
        assert!(s.centroid_distance < 0.1, "{s:?}");
    }

    #[test]
    fn shifted_clouds_are_told_apart_in_proportion_to_the_shift() {
        let near = compare(&cloud(400, 0.0, 1), &cloud(400, 0.5, 2), 7);
        let far = compare(&cloud(400, 0.0, 1), &cloud(400, 3.0, 2), 7);
        // One dimension of 16 moved by 3 (the uniform noise spans 2): fully separable.
        assert!(far.probe_accuracy > 0.97, "{far:?}");
        assert!(
            near.probe_accuracy > 0.55 && near.probe_accuracy < far.probe_accuracy,
            "{near:?}"
        );
        assert!(
            far.centroid_distance > near.centroid_distance * 4.0,
            "{near:?} {far:?}"
        );
    }

    #[test]
    fn the_shipped_cae_separates_what_differs_and_not_what_does_not() {
        let cae = Cae::load(
            concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/cae.safetensors"),
            crate::Device::Cpu,
        )
        .expect("assets/cae.safetensors");
        let medium =
            |seed| crate::cae::workspaces(crate::cae::Source::Level(env::Level::Medium), 200, seed);
        let same = separability(&cae, &medium(1), &medium(2), 3).expect("compare");
        let empty: Vec<Grid> = (0..200).map(|_| Grid::empty()).collect();
        let apart = separability(&cae, &medium(1), &empty, 3).expect("compare");
        assert!(same.probe_accuracy < 0.65, "{same:?}");
        assert!(apart.probe_accuracy > 0.95, "{apart:?}");
        assert!(separability(&cae, &empty[..3], &empty, 3).is_err());
    }
}
