//! `hwr movie`: a valid animated GIF with one frame per position of every episode drawn (steps
//! + 1 an episode), the same episodes `hwr evaluate` flies; bad input is refused before work.

use std::path::Path;
use std::process::Command;

fn hwr() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hwr"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// A small untrained policy file in `dir`.
/// Runs `cmd`, which must succeed (its stderr is the failure message).
fn succeeds(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn policy(dir: &Path) -> std::path::PathBuf {
    let cfg = model::DdpgConfig {
        hidden: vec![16],
        seed: 3,
        ..model::DdpgConfig::default()
    };
    let ddpg = model::Ddpg::new(cfg, model::Device::Cpu).unwrap();
    let path = dir.join("policy.safetensors");
    durable::write_atomic(&path, &ddpg.actor_bytes().unwrap()).unwrap();
    path
}

#[test]
fn a_movie_has_a_frame_per_position_of_every_episode() {
    let dir = tempfile::tempdir().unwrap();
    let p = policy(dir.path());
    let gif_path = dir.path().join("m.gif");
    let jsonl = dir.path().join("e.jsonl");
    let common = ["--config", "configs/empty-sl.toml", "--level", "medium"];
    let out = succeeds(
        hwr()
            .args(["movie", "--policy"])
            .arg(&p)
            .args(common)
            .args(["--count", "3", "--out"])
            .arg(&gif_path),
    );
    // The same episodes, flown by the evaluator.
    succeeds(
        hwr()
            .args(["evaluate", "--policy"])
            .arg(&p)
            .args(common)
            .args(["--episodes", "3", "--episodes-out"])
            .arg(&jsonl),
    );
    let want: usize = std::fs::read_to_string(&jsonl)
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["positions"].as_array().unwrap().len()
        })
        .sum();
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts
        .read_info(std::fs::File::open(&gif_path).unwrap())
        .unwrap();
    assert_eq!((dec.width(), dec.height()), (520, 560));
    let mut frames = 0;
    while dec.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert!(want >= 3 * 2, "{want}");
    assert_eq!(frames, want, "one frame per position");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(&format!("{want} frames")), "{stdout}");

    // --width scales the frames, the height following.
    let small = dir.path().join("small.gif");
    succeeds(
        hwr()
            .args(["movie", "--policy"])
            .arg(&p)
            .args(common)
            .args(["--count", "1", "--width", "260", "--out"])
            .arg(&small),
    );
    let dec = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(&small).unwrap())
        .unwrap();
    assert_eq!((dec.width(), dec.height()), (260, 280));
}

#[test]
fn bad_movie_requests_are_refused_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let p = policy(dir.path());
    let gif_path = dir.path().join("m.gif");
    for (extra, msg) in [
        (vec!["--count", "0"], "--count must be 1 to 100"),
        (vec!["--frame-ms", "5"], "--frame-ms"),
        (vec!["--width", "100"], "--width must be 200 to 1600"),
    ] {
        let out = hwr()
            .args(["movie", "--policy"])
            .arg(&p)
            .args([
                "--config",
                "configs/empty-sl.toml",
                "--level",
                "easy",
                "--out",
            ])
            .arg(&gif_path)
            .args(&extra)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(msg), "{err}");
        assert!(!gif_path.exists());
    }
    let out = hwr()
        .args([
            "movie",
            "--policy",
            "/nonexistent.safetensors",
            "--level",
            "easy",
            "--out",
        ])
        .arg(&gif_path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(!gif_path.exists());
}
