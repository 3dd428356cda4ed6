//! Development probe: time CAE forward/backward per batch size and thread count.
use std::time::Instant;

mod common;
fn main() {
    let threads = common::threads_from_args();
    let grids = model::cae::workspaces(model::cae::Source::Level(env::Level::Train), 512, 1);
    let cae = model::Cae::new(0, [32, 32, 16, 8], tch::Device::Cpu);
    for b in [32usize, 128, 512] {
        let x = model::cae::grids_tensor(&grids[..b], tch::Device::Cpu).unwrap();
        let mut best = f64::MAX;
        for _ in 0..10 {
            let t = Instant::now();
            let l = model::cae::loss(&cae, &x, 5.3).unwrap();
            l.backward();
            best = best.min(t.elapsed().as_secs_f64());
        }
        let t = Instant::now();
        for _ in 0..10 {
            let _ = tch::no_grad(|| cae.encode_tensor(&x));
        }
        let enc = t.elapsed().as_secs_f64() / 10.0;
        println!(
            "threads {threads} batch {b}: fwd+bwd {:.2} ms ({:.1} us/sample), encode {:.2} ms ({:.2} us/sample)",
            best * 1e3,
            best * 1e6 / b as f64,
            enc * 1e3,
            enc * 1e6 / b as f64
        );
    }
}
