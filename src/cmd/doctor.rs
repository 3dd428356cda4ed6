//! `hwr doctor`: what this build links against and can use.

use clap::Args;
use serde::Serialize;

#[derive(Args)]
pub struct DoctorArgs {
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    /// Show what each role of this experiment will use [default: the built-in defaults, which
    /// the paper configs keep].
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<std::path::PathBuf>,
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
    /// What each role will use (threads, environment, precision) in `hwr cluster up`.
    roles: Vec<hwr::tuning::RolePlan>,
}

pub fn run(args: DoctorArgs) -> anyhow::Result<()> {
    let cfg = match &args.config {
        Some(path) => hwr::ExperimentConfig::from_file(path)?,
        None => hwr::ExperimentConfig::default(),
    };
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
        roles: hwr::tuning::plans(&cfg),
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
        println!(
            "roles ({}):",
            args.config
                .as_ref()
                .map_or("defaults".to_string(), |p| p.display().to_string())
        );
        for r in &report.roles {
            let env: Vec<String> = r.env.iter().map(|(k, v)| format!("{k}={v}")).collect();
            println!(
                "  {:<13} threads {:<7} precision {:<10} env [{}]: {}",
                r.role,
                r.threads.map_or("default".to_string(), |t| t.to_string()),
                r.precision.unwrap_or("-"),
                env.join(" "),
                r.why
            );
        }
        Ok(())
    }
}
