//! `record-fixtures ROOT OUT`: writes, into OUT, the fixtures of the Python package's tests that
//! no `hwr` command prints.
//!
//! - `latents.json`: grids and the 16-number latent the shipped encoder (ROOT/assets/
//!   cae.safetensors, loaded by `model::Cae`, run by libtorch exactly as the actors and the
//!   evaluator run it: one batched `Cae::encode`) gives each. The grids: the empty one, the first
//!   four workspaces of the seed-0 buffer of train, medium, easy and hard, the first four of the
//!   evaluator's hard test episodes (held-out bases of buffer seed 0, evaluation seed 12345, each
//!   with its own passage), and a random grid with 30% obstacles.
//! - `raw-steps-<level>-seed<S>.jsonl`: episodes with raw steps (`Env::with_raw_steps(true)`),
//!   drawn as `hwr episodes --level L --policy random --seed S` draws its episodes (the buffer of
//!   seed S, episode stream 1, one u64 per episode for the action stream), with actions uniform in
//!   [-1.5, 1.5]^2, so some are clipped.

use std::io::Write;

use env::measure::stream;
use env::{Env, Grid, Level, TestLevel, WorkspaceBuffer, run_episode};
use model::{Cae, Device};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    assert_eq!(args.len(), 3, "usage: record-fixtures ROOT OUT");
    let (root, out) = (&args[1], std::path::Path::new(&args[2]));
    let weights = format!("{root}/assets/cae.safetensors");
    let cae = Cae::load(&weights, Device::Cpu).expect("load the shipped CAE");

    let mut named: Vec<(String, Grid)> = vec![("empty".into(), Grid::empty())];
    for level in [Level::Train, Level::Medium, Level::Easy, Level::Hard] {
        let buffer = WorkspaceBuffer::generate(level, 100, 0);
        for (i, ws) in buffer.workspaces.iter().take(4).enumerate() {
            named.push((format!("{level} buffer seed 0, workspace {i}"), ws.grid));
        }
    }
    let test = TestLevel::held_out(Level::Hard, 100, 0, None);
    for (i, e) in test.episodes(4, 12_345).unwrap().iter().enumerate() {
        named.push((format!("hard evaluator test episode {i}"), e.grid));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut noise = Grid::empty();
    for y in 0..32 {
        for x in 0..32 {
            noise.set(x, y, rng.random_bool(0.3));
        }
    }
    named.push(("random 30%".into(), noise));
    let grids: Vec<Grid> = named.iter().map(|(_, g)| *g).collect();
    let latents = cae.encode(&grids).expect("encode");
    let entries: Vec<serde_json::Value> = named
        .iter()
        .zip(&latents)
        .map(|((name, grid), z)| serde_json::json!({"name": name, "grid": grid, "latent": z.to_vec()}))
        .collect();
    let doc = serde_json::json!({
        "generated_by": "python/hwr-gym/tools/record-fixtures (model::Cae::encode, libtorch)",
        "weights": "assets/cae.safetensors",
        "entries": entries,
    });
    std::fs::write(
        out.join("latents.json"),
        serde_json::to_string_pretty(&doc).unwrap() + "\n",
    )
    .unwrap();

    for (level, seed) in [(Level::Medium, 3u64), (Level::Train, 4)] {
        let path = out.join(format!("raw-steps-{level}-seed{seed}.jsonl"));
        let mut f = std::fs::File::create(&path).unwrap();
        let buffer = WorkspaceBuffer::generate(level, 100, seed);
        let mut rng = stream(seed, 1);
        for _ in 0..20 {
            let (_, ws) = buffer.sample(&mut rng);
            let mut env = Env::in_workspace(ws, &mut rng)
                .unwrap()
                .with_raw_steps(true);
            let mut act = ChaCha8Rng::seed_from_u64(rng.random());
            let ep = run_episode(&mut env, |_| {
                [act.random_range(-1.5..1.5), act.random_range(-1.5..1.5)]
            })
            .unwrap();
            ep.validate().unwrap();
            writeln!(f, "{}", serde_json::to_string(&ep).unwrap()).unwrap();
        }
    }
}
