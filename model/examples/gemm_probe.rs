//! Probe: libtorch GEMM speed at the learner's shapes (f32 and bf16), for the benchmark notes.
//! `gemm_probe [threads]`
use std::time::Instant;
use tch::{Device, Kind, Tensor};

fn time(n: usize, f: &dyn Fn()) -> f64 {
    for _ in 0..20 {
        f();
    }
    let mut v: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..n {
                f();
            }
            t.elapsed().as_secs_f64() / n as f64
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v[3]
}

fn main() {
    let threads: i32 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(threads);
    println!(
        "mkl {} mkldnn {} openmp {} threads {}",
        tch::utils::has_mkl(),
        tch::utils::has_mkldnn(),
        tch::utils::has_openmp(),
        tch::get_num_threads()
    );
    for kind in [Kind::Float, Kind::BFloat16] {
        for (m, k, n) in [
            (256, 22, 400),
            (256, 400, 300),
            (256, 300, 1),
            (256, 300, 2),
        ] {
            let a = Tensor::randn([m, k], (Kind::Float, Device::Cpu)).to_kind(kind);
            let b = Tensor::randn([k, n], (Kind::Float, Device::Cpu)).to_kind(kind);
            let bt = b.tr().contiguous();
            let bias = Tensor::randn([n], (Kind::Float, Device::Cpu)).to_kind(kind);
            let fl = 2.0 * (m * k * n) as f64;
            let s1 = time(200, &|| {
                let _ = bias.addmm(&a, &b);
            });
            let s2 = time(200, &|| {
                let _ = a.mm(&b) + &bias;
            });
            let s3 = time(200, &|| {
                let _ = a.linear(&bt, Some(&bias));
            });
            let s4 = time(200, &|| {
                let _ = a.mm(&b);
            });
            println!(
                "{kind:?} {m}x{k}x{n}: addmm {:.1} us | mm+add {:.1} us | linear(W[out,in]) {:.1} us | mm {:.1} us ({:.0} GFLOP/s)",
                s1 * 1e6,
                s2 * 1e6,
                s3 * 1e6,
                s4 * 1e6,
                fl / s4 / 1e9
            );
        }
    }
}
