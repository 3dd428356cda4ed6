//! Evidence for the `precision` default: trains the same DDPG (same seeds, same data stream) in
//! f32 and in bf16 mixed precision on the empty workspace, then measures the greedy policy's
//! success on the same 300 held-out start/goal pairs.
//!
//! `cargo run --release -p model --example precision_compare -- [steps] [seeds]`
//! Learning rates are raised (actor 1e-4, critic 1e-3) so that a short run learns something; the
//! comparison is between precisions, not against the paper.

use env::{Env, Level};
use model::{Batch, Columns, Ddpg, DdpgConfig, Precision};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn obs(e: &Env) -> [f32; 20] {
    let mut o = [0f32; 20];
    o[..4].copy_from_slice(&e.obs_prefix());
    o
}

fn run(precision: Precision, steps: usize, seed: u64) -> (f64, f64, f64) {
    let cfg = DdpgConfig {
        precision,
        seed,
        actor_lr: 1e-4,
        critic_lr: 1e-3,
        ..Default::default()
    };
    let mut ddpg = Ddpg::new(cfg, tch::Device::Cpu).unwrap();
    let ws = Level::Empty.generate(0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut o_buf, mut a_buf, mut r_buf, mut n_buf, mut t_buf) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut env = Env::in_workspace(&ws, &mut rng).unwrap();
    let warmup = 2000;
    let mut last_q = 0.0;
    let t0 = std::time::Instant::now();
    for step in 0..steps {
        let o = obs(&env);
        let a: [f64; 2] = if step < warmup {
            env::episode::random_action(&mut rng)
        } else {
            let p = ddpg
                .act(&tch::Tensor::from_slice(&o).view([1, 20]))
                .unwrap();
            let p = Vec::<f32>::try_from(&p.view([-1])).unwrap();
            let n: [f64; 2] = [
                rng.sample(rand_distr::StandardNormal),
                rng.sample(rand_distr::StandardNormal),
            ];
            [p[0] as f64 + 0.1 * n[0], p[1] as f64 + 0.1 * n[1]]
        };
        let s = env.step(a).unwrap();
        o_buf.extend_from_slice(&o);
        a_buf.extend([s.action[0] as f32, s.action[1] as f32]);
        r_buf.push(s.reward);
        n_buf.extend_from_slice(&obs(&env));
        t_buf.push(if s.terminal { 1.0 } else { 0.0 });
        if s.outcome.is_some() {
            env = Env::in_workspace(&ws, &mut rng).unwrap();
        }
        if step >= warmup {
            let n = r_buf.len();
            let idx: Vec<usize> = (0..256).map(|_| rng.random_range(0..n)).collect();
            let pick = |v: &[f32], w: usize| -> Vec<f32> {
                idx.iter()
                    .flat_map(|&i| v[i * w..(i + 1) * w].to_vec())
                    .collect()
            };
            let (o, a, r, nx, t) = (
                pick(&o_buf, 20),
                pick(&a_buf, 2),
                pick(&r_buf, 1),
                pick(&n_buf, 20),
                pick(&t_buf, 1),
            );
            let b = Batch::from_columns(
                Columns {
                    obs: &o,
                    action: &a,
                    reward: &r,
                    next_obs: &nx,
                    terminal: &t,
                },
                20,
                2,
                tch::Device::Cpu,
            )
            .unwrap();
            last_q = ddpg.update(&b).unwrap().mean_q;
        }
    }
    let train_s = t0.elapsed().as_secs_f64();
    // Greedy evaluation on fixed pairs.
    let mut eval_rng = ChaCha8Rng::seed_from_u64(12345);
    let policy = ddpg.policy(tch::Device::Cpu).unwrap();
    let mut wins = 0;
    let episodes = 300;
    for _ in 0..episodes {
        let mut e = Env::in_workspace(&ws, &mut eval_rng).unwrap();
        loop {
            let a = policy.act(&obs(&e)).unwrap();
            let s = e.step([a[0] as f64, a[1] as f64]).unwrap();
            if let Some(out) = s.outcome {
                wins += (out == env::Outcome::Goal) as usize;
                break;
            }
        }
    }
    (wins as f64 / episodes as f64, last_q, train_s)
}

fn main() {
    let steps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(12000);
    let seeds: u64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(
        std::env::args()
            .nth(3)
            .and_then(|s| s.parse().ok())
            .unwrap_or(2),
    );
    for seed in 0..seeds {
        for p in [Precision::F32, Precision::Bf16] {
            let (succ, q, secs) = run(p, steps, seed);
            println!(
                "{{\"precision\":\"{}\",\"seed\":{seed},\"steps\":{steps},\"greedy_success\":{succ:.3},\"last_mean_q\":{q:.3},\"train_s\":{secs:.1}}}",
                p.name()
            );
        }
    }
}
