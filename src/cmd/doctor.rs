//! `hwr doctor`: what this build links against and can use.

use clap::Args;
use serde::Serialize;

#[derive(Args)]
pub struct DoctorArgs {
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Doctor {
    hwr_version: &'static str,
    libtorch_threads: i32,
    cuda_available: bool,
    cuda_devices: i64,
    /// Whether the CPU has AMX-BF16 units, and so what `precision = "auto"` means on the CPU.
    cpu_amx_bf16: bool,
    cpu_auto_precision: &'static str,
    /// A real tensor operation, `[[1,2],[3,4]] @ [[5,6],[7,8]]`, computed by libtorch.
    matmul_check: Vec<f32>,
}

pub fn run(args: DoctorArgs) -> anyhow::Result<()> {
    let a = tch::Tensor::from_slice(&[1f32, 2., 3., 4.]).reshape([2, 2]);
    let b = tch::Tensor::from_slice(&[5f32, 6., 7., 8.]).reshape([2, 2]);
    let product = a.matmul(&b).reshape([-1]);
    let matmul_check = Vec::<f32>::try_from(&product)?;
    let report = Doctor {
        hwr_version: env!("CARGO_PKG_VERSION"),
        libtorch_threads: tch::get_num_threads(),
        cuda_available: tch::Cuda::is_available(),
        cuda_devices: tch::Cuda::device_count(),
        cpu_amx_bf16: model::cpu_has_amx_bf16(),
        cpu_auto_precision: model::Precision::Auto.resolve(model::Device::Cpu).name(),
        matmul_check,
    };
    if args.json {
        crate::cmd::print_json(&report)
    } else {
        println!("hwr {}", report.hwr_version);
        println!("libtorch threads: {}", report.libtorch_threads);
        println!(
            "CUDA: {} ({} devices)",
            report.cuda_available, report.cuda_devices
        );
        println!(
            "CPU AMX-BF16: {} (precision \"auto\" on the CPU: {})",
            report.cpu_amx_bf16, report.cpu_auto_precision
        );
        println!(
            "matmul check: {:?} (expected [19, 22, 43, 50])",
            report.matmul_check
        );
        Ok(())
    }
}
