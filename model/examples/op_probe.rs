//! Probe: what the learner's ops cost at batch 256, f32 and bf16 — the matrix products at the
//! learner's shapes (addmm, mm + add, linear, mm), then the ops around them (bias add, ReLU,
//! casts, masks, reductions, thin and folded products). Figures quoted in `model/src/mlp.rs`
//! and the issue notes come from here. `op_probe [threads]` (microseconds, median of 7 rounds).
use std::time::Instant;

mod common;
use tch::{Device, Kind, Tensor};

fn time(f: &dyn Fn()) -> f64 {
    for _ in 0..50 {
        f();
    }
    let mut v: Vec<f64> = (0..7)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..300 {
                f();
            }
            t.elapsed().as_secs_f64() / 300.0
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    v[3] * 1e6
}

/// Prints `label` and the median time of `f`.
fn show(label: &str, f: &dyn Fn()) {
    println!("{label}{:7.1} us", time(f));
}

fn main() {
    common::threads_from_args();
    let _g = tch::no_grad_guard();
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
            let s1 = time(&|| {
                let _ = bias.addmm(&a, &b);
            });
            let s2 = time(&|| {
                let _ = a.mm(&b) + &bias;
            });
            let s3 = time(&|| {
                let _ = a.linear(&bt, Some(&bias));
            });
            let s4 = time(&|| {
                let _ = a.mm(&b);
            });
            println!(
                "{kind:?} {m}x{k}x{n}: addmm {:.1} us | mm+add {:.1} us | linear(W[out,in]) {:.1} us | mm {:.1} us ({:.0} GFLOP/s)",
                s1,
                s2,
                s3,
                s4,
                fl / s4 / 1e3
            );
        }
    }
    let x32 = Tensor::randn([256, 300], (Kind::Float, Device::Cpu));
    let b32 = Tensor::randn([300], (Kind::Float, Device::Cpu));
    for kind in [Kind::Float, Kind::BFloat16] {
        let x = x32.to_kind(kind);
        let b = b32.to_kind(kind);
        let w = Tensor::randn([400, 300], (Kind::Float, Device::Cpu)).to_kind(kind);
        let h = Tensor::randn([256, 400], (Kind::Float, Device::Cpu)).to_kind(kind);
        println!("{kind:?} 256x300:");
        show("  add bias       ", &|| {
            let _ = &x + &b;
        });
        show("  add_ bias      ", &|| {
            let mut y = x.copy();
            let _ = y.g_add_(&b);
        });
        show("  copy           ", &|| {
            let _ = x.copy();
        });
        show("  relu           ", &|| {
            let _ = x.relu();
        });
        show("  thresh_bwd     ", &|| {
            let _ = x.threshold_backward(&x, 0.0);
        });
        show("  sum dim0 f32   ", &|| {
            let _ = x.sum_dim_intlist(&[0i64][..], false, Kind::Float);
        });
        show("  to other kind  ", &|| {
            let _ = x.to_kind(if kind == Kind::Float {
                Kind::BFloat16
            } else {
                Kind::Float
            });
        });
        show("  mm W^T (dX)    ", &|| {
            let _ = x.mm(&w.tr());
        });
        show("  X^T mm (dW)    ", &|| {
            let _ = h.tr().mm(&x);
        });
        let out = x.zeros_like();
        show("  addmm_out      ", &|| {
            let _ = b.addmm_out(&out, &h, &w);
        });
        show("  w cast 400x300 ", &|| {
            let _ = w.to_kind(Kind::Float);
        });
    }
    {
        let bf = Kind::BFloat16;
        let h = Tensor::randn([256, 400], (Kind::Float, Device::Cpu)).to_kind(bf);
        let ones = Tensor::ones([256, 1], (bf, Device::Cpu));
        let ha = Tensor::cat(&[&h, &ones], 1);
        let wa = Tensor::randn([401, 300], (Kind::Float, Device::Cpu)).to_kind(bf);
        let wa8 = Tensor::randn([408, 300], (Kind::Float, Device::Cpu)).to_kind(bf);
        let ha8 = Tensor::cat(&[&h, &Tensor::ones([256, 8], (bf, Device::Cpu))], 1);
        let dz = Tensor::randn([256, 300], (Kind::Float, Device::Cpu)).to_kind(bf);
        show("bf16 mm 256x401x300      ", &|| {
            let _ = ha.mm(&wa);
        });
        show("bf16 mm 256x408x300      ", &|| {
            let _ = ha8.mm(&wa8);
        });
        show("bf16 cat ones 256x400    ", &|| {
            let _ = Tensor::cat(&[&h, &ones], 1);
        });
        show("bf16 dW aug 401x256x300  ", &|| {
            let _ = ha.tr().mm(&dz);
        });
        show("bf16 relu_ in place      ", &|| {
            let mut y = h.shallow_clone();
            let _ = y.relu_();
        });
        let h32 = h.to_kind(Kind::Float);
        show("f32 relu_ in place       ", &|| {
            let mut y = h32.shallow_clone();
            let _ = y.relu_();
        });
        let w2 = Tensor::randn([300, 2], (Kind::Float, Device::Cpu));
        let x32 = Tensor::randn([256, 300], (Kind::Float, Device::Cpu));
        show("f32 256x300x2 mm         ", &|| {
            let _ = x32.mm(&w2);
        });
        let w2t = w2.tr().contiguous();
        show("f32 (W^T x^T)^T          ", &|| {
            let _ = w2t.mm(&x32.tr());
        });
        show("f32 matmul via mul-sum   ", &|| {
            let _ = (x32.unsqueeze(1) * w2t.unsqueeze(0)).sum_dim_intlist(
                &[2i64][..],
                false,
                Kind::Float,
            );
        });
        let x16 = x32.to_kind(bf);
        let w2b = w2.to_kind(bf);
        show("bf16 256x300x2 mm        ", &|| {
            let _ = x16.mm(&w2b);
        });
        show("bf16->f32 then f32 mm N2 ", &|| {
            let _ = x16.to_kind(Kind::Float).mm(&w2);
        });
    }
    {
        let bf = Kind::BFloat16;
        let h16 = Tensor::randn([256, 400], (Kind::Float, Device::Cpu)).to_kind(bf);
        let w16 = Tensor::randn([400, 300], (Kind::Float, Device::Cpu)).to_kind(bf);
        let b32 = Tensor::randn([300], (Kind::Float, Device::Cpu));
        let z16 = h16.mm(&w16);
        show("mixed add bf16+f32 bias  ", &|| {
            let _ = &z16 + &b32;
        });
        show("cast then add_ bias      ", &|| {
            let mut z = z16.to_kind(Kind::Float);
            let _ = z.g_add_(&b32);
        });
        show("cast then add bias       ", &|| {
            let _ = z16.to_kind(Kind::Float) + &b32;
        });
        let z32 = z16.to_kind(Kind::Float);
        show("relu f32 256x300         ", &|| {
            let _ = z32.relu();
        });
        show("relu_ f32 (copy incl)    ", &|| {
            let mut z = z32.copy();
            let _ = z.relu_();
        });
        show("copy f32 256x300         ", &|| {
            let _ = z32.copy();
        });
        show("cast f32->bf16 256x400   ", &|| {
            let _ = h16.to_kind(Kind::Float).to_kind(bf);
        });
    }
    {
        // Backward through a thin output layer: dX = dz · Wᵀ with 1 or 2 outputs.
        let w1 = Tensor::randn([300, 1], (Kind::Float, Device::Cpu));
        let w2 = Tensor::randn([300, 2], (Kind::Float, Device::Cpu));
        let dz1 = Tensor::randn([256, 1], (Kind::Float, Device::Cpu));
        let dz2 = Tensor::randn([256, 2], (Kind::Float, Device::Cpu));
        show("dX K=1 mm                ", &|| {
            let _ = dz1.mm(&w1.tr());
        });
        show("dX K=1 broadcast mul     ", &|| {
            let _ = &dz1 * w1.tr();
        });
        show("dX K=2 mm                ", &|| {
            let _ = dz2.mm(&w2.tr());
        });
        show("dX K=2 (W dzT)T          ", &|| {
            let _ = w2.mm(&dz2.tr()).tr();
        });
        let x = Tensor::randn([256, 300], (Kind::Float, Device::Cpu));
        show("dW N=1 xT dz             ", &|| {
            let _ = x.tr().mm(&dz1);
        });
        show("dW N=2 (dzT x)T          ", &|| {
            let _ = dz2.tr().mm(&x).tr();
        });
        let obs = Tensor::randn([256, 22], (Kind::Float, Device::Cpu));
        let w0 = Tensor::randn([22, 400], (Kind::Float, Device::Cpu));
        let b0 = Tensor::randn([400], (Kind::Float, Device::Cpu));
        let obs1 = Tensor::cat(
            &[&obs, &Tensor::ones([256, 1], (Kind::Float, Device::Cpu))],
            1,
        );
        let w0b = Tensor::cat(&[&w0, &b0.view([1, 400])], 0);
        show("L0 addmm 256x22x400      ", &|| {
            let _ = b0.addmm(&obs, &w0);
        });
        show("L0 mm folded 256x23x400  ", &|| {
            let _ = obs1.mm(&w0b);
        });
        show("L0 cat ones 256x22       ", &|| {
            let _ = Tensor::cat(
                &[&obs, &Tensor::ones([256, 1], (Kind::Float, Device::Cpu))],
                1,
            );
        });
        show("L0 cat bias row          ", &|| {
            let _ = Tensor::cat(&[&w0, &b0.view([1, 400])], 0);
        });
        let dz0 = Tensor::randn([256, 400], (Kind::Float, Device::Cpu));
        show("L0 dW 22x256x400         ", &|| {
            let _ = obs.tr().mm(&dz0);
        });
        show("L0 db sum                ", &|| {
            let _ = dz0.sum_dim_intlist(&[0i64][..], false, Kind::Float);
        });
        show("huber (1 op)             ", &|| {
            let _ = dz1.huber_loss(&x.narrow(1, 0, 1), tch::Reduction::Mean, 1.0);
        });
        show("norm dim1 [256,2]        ", &|| {
            let _ = dz2.norm_scalaropt_dim(2.0, &[1i64][..], true);
        });
        show("tiny mul [256,2]         ", &|| {
            let _ = &dz2 * &dz2;
        });
    }
    let w32 = Tensor::randn([400, 300], (Kind::Float, Device::Cpu));
    show("f32->bf16 400x300 ", &|| {
        let _ = w32.to_kind(Kind::BFloat16);
    });
    show("empty op (zeros [1])  ", &|| {
        let _ = Tensor::zeros([1], (Kind::Float, Device::Cpu));
    });
}
