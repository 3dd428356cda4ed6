//! Quick learner benchmark without the CLI: `cargo run --release -p model --example learner_bench
//! -- [threads] [f32|bf16] [rounds]`. `hwr bench learner` is the supported entry point.

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: i32 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(2);
    let precision = args.get(2).and_then(|s| s.parse().ok()).unwrap_or_default();
    let rounds = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(7);
    tch::set_num_threads(threads);
    let mut cfg = model::bench::LearnerBenchConfig {
        rounds,
        compare_unfused: true,
        ..Default::default()
    };
    cfg.ddpg.precision = precision;
    let report = model::bench::bench_learner(&cfg).expect("benchmark");
    println!("{}", serde_json::to_string_pretty(&report).expect("json"));
}
