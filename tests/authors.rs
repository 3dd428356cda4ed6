//! The authors' published networks in our world (`hwr import authors`, `model::authors`):
//! - the imported actors and encoder reproduce TensorFlow's own outputs on fixed inputs
//!   (`tests/data/authors-reference.json`, made once by `scripts/authors-reference.py` from the
//!   original checkpoints and h5 file);
//! - the committed encoder-only CAE (`assets/authors-cae.safetensors`) is exactly what the importer
//!   makes of `assets/authors/`, and refuses to decode;
//! - the regression test: the authors' `medium-ct` on 300 fixed medium test episodes lands in its
//!   band, so that no change to the world drifts silently.

use std::path::{Path, PathBuf};

use serde::Deserialize;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

#[derive(Deserialize)]
struct Reference {
    workspaces: Vec<Workspace>,
    latents: Vec<Vec<f32>>,
    observations: Vec<Vec<f32>>,
    actors: std::collections::BTreeMap<String, ActorReference>,
}

#[derive(Deserialize)]
struct Workspace {
    name: String,
    grid: Vec<Vec<u8>>,
}

#[derive(Deserialize)]
struct ActorReference {
    tanh: Vec<Vec<f32>>,
    unit: Vec<Vec<f32>>,
}

fn reference() -> Reference {
    let text = std::fs::read_to_string(repo("tests/data/authors-reference.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn imported() -> (tempfile::TempDir, Vec<model::authors::Imported>) {
    let out = tempfile::tempdir().unwrap();
    let done = model::authors::import_folder(&repo("assets/authors"), out.path()).unwrap();
    (out, done)
}

#[test]
fn imported_actors_compute_what_tensorflow_computed() {
    let reference = reference();
    let (out, done) = imported();
    assert_eq!(done.iter().filter(|i| i.kind == "policy").count(), 9);
    assert_eq!(reference.actors.len(), 9);
    let obs: Vec<f32> = reference.observations.concat();
    for (name, want) in &reference.actors {
        let path = out.path().join(format!("{name}.policy.safetensors"));
        let policy =
            model::Policy::from_bytes(&std::fs::read(&path).unwrap(), model::Device::Cpu).unwrap();
        let tanh = policy.act_unnormalised(&obs).unwrap();
        let unit = policy.act(&obs).unwrap();
        for (k, (t, u)) in want.tanh.iter().zip(&want.unit).enumerate() {
            let got_t = &tanh[2 * k..2 * k + 2];
            let got_u = &unit[2 * k..2 * k + 2];
            for i in 0..2 {
                assert!(
                    (got_t[i] - t[i]).abs() < 1e-6,
                    "{name} observation {k}: tanh {got_t:?}, TensorFlow {t:?}"
                );
                // The unit action divides by ‖tanh‖, as short as 0.002 for these networks:
                // float32 rounding of 1e-7 becomes up to 1e-7/‖tanh‖ there.
                let norm = t[0].hypot(t[1]);
                let tol = 2e-6 + 3e-7 / norm;
                assert!(
                    (got_u[i] - u[i]).abs() < tol,
                    "{name} observation {k}: unit {got_u:?}, TensorFlow {u:?} (‖tanh‖ {norm})"
                );
            }
        }
    }
    // The update counts come along (their checkpoints' optimizer steps).
    let ct = done.iter().find(|i| i.name == "medium-ct").unwrap();
    assert_eq!(ct.step, Some(790_000));
}

#[test]
fn the_imported_encoder_computes_what_tensorflow_computed_and_cannot_decode() {
    let reference = reference();
    let (out, _) = imported();
    let cae = model::Cae::load(
        out.path().join("cae-encoder.safetensors"),
        model::Device::Cpu,
    )
    .unwrap();
    assert!(!cae.has_decoder());
    assert!(cae.source().unwrap().contains("model_num_5_size_8.h5"));
    let grids: Vec<env::Grid> = reference
        .workspaces
        .iter()
        .map(|w| {
            assert_eq!(w.grid.len(), 32, "{}", w.name);
            env::Grid::from_bytes(&w.grid.concat()).unwrap()
        })
        .collect();
    let latents = cae.encode(&grids).unwrap();
    for ((w, got), want) in reference
        .workspaces
        .iter()
        .zip(&latents)
        .zip(&reference.latents)
    {
        for (g, t) in got.iter().zip(want) {
            assert!(
                (g - t).abs() < 2e-6,
                "{}: latent {got:?}, TensorFlow {want:?}",
                w.name
            );
        }
    }
    // Decoding with an encoder alone is an error that says so, not a drawing.
    let err = cae.reconstruct(&grids).err().unwrap().to_string();
    assert!(err.contains("only an encoder"), "{err}");
    assert!(cae.reconstruct_binary(&grids).is_err());
    assert!(model::cae::evaluate(&cae, &grids).is_err());
    // The file round-trips as encoder-only.
    let back = model::Cae::from_bytes(&cae.to_bytes().unwrap(), model::Device::Cpu).unwrap();
    assert!(!back.has_decoder());
    assert_eq!(back.encode(&grids).unwrap(), latents);
}

#[test]
fn the_committed_authors_cae_is_what_the_importer_makes() {
    let (out, _) = imported();
    let made = std::fs::read(out.path().join("cae-encoder.safetensors")).unwrap();
    let committed = std::fs::read(repo("assets/authors-cae.safetensors")).unwrap();
    assert!(
        made == committed,
        "assets/authors-cae.safetensors is stale: hwr import authors --from assets/authors --out DIR and copy DIR/cae-encoder.safetensors"
    );
    assert!(
        out.path().join("LICENCE.txt").is_file(),
        "the licence travels with the copies"
    );
}

#[test]
fn a_bad_authors_folder_is_refused_and_nothing_is_written() {
    let from = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    // No networks at all.
    let err = model::authors::import_folder(from.path(), out.path()).unwrap_err();
    assert!(err.to_string().contains("no *.actor.safetensors"), "{err}");
    // A good actor beside a broken one: neither is written.
    std::fs::copy(
        repo("assets/authors/medium-ct.actor.safetensors"),
        from.path().join("a-good.actor.safetensors"),
    )
    .unwrap();
    let bytes = std::fs::read(repo("assets/authors/medium-ct.actor.safetensors")).unwrap();
    durable::write_atomic(
        &from.path().join("z-cut.actor.safetensors"),
        &bytes[..bytes.len() / 2],
    )
    .unwrap();
    let err = model::authors::import_folder(from.path(), out.path()).unwrap_err();
    assert!(err.to_string().contains("z-cut.actor.safetensors"), "{err}");
    assert_eq!(std::fs::read_dir(out.path()).unwrap().count(), 0);
    // An encoder file in the actor's place names what is missing.
    std::fs::remove_file(from.path().join("z-cut.actor.safetensors")).unwrap();
    std::fs::copy(
        repo("assets/authors/cae-encoder.safetensors"),
        from.path().join("b.actor.safetensors"),
    )
    .unwrap();
    let err = model::authors::import_folder(from.path(), out.path()).unwrap_err();
    assert!(
        err.to_string()
            .contains("missing tensor \"actor.l1.kernel\""),
        "{err}"
    );
    assert_eq!(std::fs::read_dir(out.path()).unwrap().count(), 0);
}

/// The world's regression test. The authors' `medium-ct` network on the first 300 medium test
/// episodes of `configs/authors/medium-ct.toml` (true position) scored 59.7% when the world was
/// made the authors' (issue 30; 62.4% on all 1000, `scripts/authors-networks`; the report: 64).
/// A change to the world's rules (generators, start and goal sampling, the step, the collision
/// rule, the test episodes) that moves it out of [57, 63] must be a deliberate one: rerun
/// `scripts/authors-networks`, check the table of `docs/results.md` against the report, and
/// restate the band here.
#[test]
fn the_authors_medium_ct_network_still_scores_as_in_the_authors_world() {
    let (out, _) = imported();
    let req = hwr::offline::Request {
        source: hwr::offline::Source::Policy(out.path().join("medium-ct.policy.safetensors")),
        config: Some(repo("configs/authors/medium-ct.toml")),
        level: env::Level::Medium,
        episodes: Some(300),
        sigma: 0.0,
        workspaces: hwr::offline::Workspaces::Test,
        latents_of: None,
        stale_position: false,
    };
    let got = hwr::offline::evaluate(&req).unwrap();
    assert_eq!(got.result.episodes, 300);
    assert!(!got.result.stale_position);
    let pct = 100.0 * got.result.success;
    assert!(
        (57.0..=63.0).contains(&pct),
        "the authors' medium-ct scores {pct:.1}% on 300 medium test episodes, outside [57, 63]: the world changed"
    );
}
