//! `hwr campaign reevaluate`: a committed run's final rows are measured again with its own config
//! and episode counts, the old rows kept with the note; the same note twice changes nothing; bad
//! input is refused and writes nothing.

use std::path::{Path, PathBuf};
use std::process::Command;

fn hwr() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_hwr"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn read(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `results/quick/none-seed0` copied into `<dir>/quick/`, its final evaluation cut to 20
/// episodes a level so the re-evaluation is quick.
fn small_campaign(dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/quick/none-seed0");
    let run = dir.join("quick").join("none-seed0");
    std::fs::create_dir_all(&run).unwrap();
    for f in ["config.toml", "policy.safetensors"] {
        std::fs::copy(src.join(f), run.join(f)).unwrap();
    }
    let mut summary = read(&src.join("summary.json"));
    for l in summary["evaluation"]["levels"].as_array_mut().unwrap() {
        l["episodes"] = 20.into();
    }
    durable::write_atomic(
        &run.join("summary.json"),
        serde_json::to_string(&summary).unwrap().as_bytes(),
    )
    .unwrap();
    dir.join("quick")
}

#[test]
fn a_run_is_reevaluated_once_per_note_and_keeps_its_old_rows() {
    let dir = tempfile::tempdir().unwrap();
    let campaign = small_campaign(dir.path());
    let summary_path = campaign.join("none-seed0").join("summary.json");
    let before = read(&summary_path);
    let run = |note: &str| {
        let o = hwr()
            .args(["campaign", "reevaluate", "--note", note])
            .arg(&campaign)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let out = run("a test world");
    assert_eq!(out.lines().count(), 3, "a line per level: {out}");
    let after = read(&summary_path);
    assert_eq!(after["reevaluated"]["note"], "a test world");
    assert_eq!(
        after["reevaluated"]["previous"], before["evaluation"]["levels"],
        "the old rows are kept"
    );
    let levels = after["evaluation"]["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 3);
    for l in levels {
        assert_eq!(l["episodes"], 20, "{l}");
    }

    // The same note again: nothing is evaluated or written.
    let out = run("a test world");
    assert!(out.contains("already re-evaluated"), "{out}");
    assert_eq!(read(&summary_path), after);

    // Bad input: refused, nothing written.
    for (args, msg) in [
        (vec!["--note", " "], "--note must say why"),
        (vec!["--note", "x"], "holds no run that ships a policy"),
    ] {
        let target = if msg.contains("no run") {
            dir.path().to_path_buf()
        } else {
            campaign.clone()
        };
        let o = hwr()
            .args(["campaign", "reevaluate"])
            .args(&args)
            .arg(&target)
            .output()
            .unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(msg), "{err}");
        assert_eq!(read(&summary_path), after);
    }
}
