//! Development probe: pixel accuracy and IoU of a CAE checkpoint at several probability thresholds.
fn main() {
    let path = std::env::args().nth(1).unwrap();
    tch::set_num_threads(1);
    let cae = model::Cae::load(&path, tch::Device::Cpu).unwrap();
    for level in [env::Level::Medium, env::Level::Hard] {
        let g =
            model::cae::workspaces(model::cae::Source::Level(level), 300, model::cae::EVAL_SEED);
        let p = Vec::<f32>::try_from(&cae.reconstruct(&g).unwrap().reshape([-1])).unwrap();
        let truth: Vec<bool> = g.iter().flat_map(|g| g.to_f32()).map(|v| v > 0.5).collect();
        for th in [0.3f32, 0.5, 0.7, 0.842, 0.9] {
            let (mut ok, mut i, mut u) = (0usize, 0usize, 0usize);
            for (&pp, &t) in p.iter().zip(&truth) {
                let pr = pp >= th;
                ok += (pr == t) as usize;
                i += (pr && t) as usize;
                u += (pr || t) as usize;
            }
            println!(
                "{level} th {th}: acc {:.4} iou {:.4}",
                ok as f64 / p.len() as f64,
                i as f64 / u as f64
            );
        }
    }
}
