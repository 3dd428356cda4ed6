//! Probe: libtorch GEMM speed at the learner's shapes (f32 and bf16), for the benchmark notes.
use std::time::Instant;
use tch::{Device, Kind, Tensor};

fn time(n: usize, f: &dyn Fn()) -> f64 {
    for _ in 0..20 {
        f();
    }
    let mut v: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..n {
                f();
            }
            t.elapsed().as_secs_f64() / n as f64
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v[2]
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
            (256, 400, 300),
            (256, 22, 400),
            (300, 256, 400),
            (256, 300, 400),
        ] {
            let a = Tensor::randn([m, k], (Kind::Float, Device::Cpu)).to_kind(kind);
            let b = Tensor::randn([k, n], (Kind::Float, Device::Cpu)).to_kind(kind);
            let bias = Tensor::randn([n], (Kind::Float, Device::Cpu)).to_kind(kind);
            let s = time(200, &|| {
                let _ = bias.addmm(&a, &b);
            });
            let at = a.tr().contiguous().tr();
            let s2 = time(200, &|| {
                let _ = at.mm(&b);
            });
            let fl = 2.0 * (m * k * n) as f64;
            println!(
                "{kind:?} {m}x{k}x{n}: addmm {:.1} us {:.0} GFLOP/s; mm(a^T-layout) {:.1} us {:.0} GFLOP/s",
                s * 1e6,
                fl / s / 1e9,
                s2 * 1e6,
                fl / s2 / 1e9
            );
        }
    }
    let x = Tensor::randn([120000], (Kind::Float, Device::Cpu));
    let s = time(200, &|| {
        let _ = x.to_kind(Kind::BFloat16);
    });
    println!("cast 120k f32->bf16: {:.1} us", s * 1e6);
    let s = time(200, &|| {
        let _ = x.relu();
    });
    println!("relu 120k: {:.1} us", s * 1e6);
}
