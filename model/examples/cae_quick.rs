//! Development probe: train a CAE with the library defaults overridden from the command line and
//! print validation metrics per epoch. `hwr cae train` is the supported entry point.
//! Usage: cae_quick WORKSPACES EPOCHS BATCH LR OUT THREADS

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let get = |i: usize, d: &str| a.get(i).cloned().unwrap_or_else(|| d.to_string());
    let cfg = model::CaeConfig {
        workspaces: get(1, "2000").parse().unwrap(),
        epochs: get(2, "5").parse().unwrap(),
        batch: get(3, "32").parse().unwrap(),
        lr: get(4, "0.001").parse().unwrap(),
        ..Default::default()
    };
    let out = get(5, "/tmp/cae_quick.safetensors");
    tch::set_num_threads(get(6, "1").parse().unwrap());
    let t0 = std::time::Instant::now();
    let cae = model::cae::train(
        &cfg,
        tch::Device::Cpu,
        |_, _| {},
        |l, cae| {
            println!(
                "{:.1}s {}",
                t0.elapsed().as_secs_f64(),
                serde_json::to_string(l).unwrap()
            );
            cae.save(&out)
        },
    )
    .unwrap();
    for level in [env::Level::Medium, env::Level::Hard] {
        let g =
            model::cae::workspaces(model::cae::Source::Level(level), 300, model::cae::EVAL_SEED);
        println!("{level}: {:?}", model::cae::evaluate(&cae, &g).unwrap());
    }
}
