//! Architecture invariants that the compiler does not check by itself (ARCHITECTURE.md,
//! "Architecture invariants"): which crates may depend on the replay server and the learner,
//! where each service's generated wire types may be named, and that the CLI's files stay thin. (The one-serve-path, one-signal-listener and
//! one-file-writer rules are clippy's: `clippy.toml`, `scripts/lint`.)

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file of the checkout, outside `target/` and hidden folders.
fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("readable folder") {
        let path = entry.expect("entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if name.starts_with('.') || name == "target" {
            continue;
        }
        if path.is_dir() {
            rust_files(&path, out);
        } else if name.ends_with(".rs") {
            out.push(path);
        }
    }
}

fn members() -> Vec<String> {
    let text = std::fs::read_to_string(root().join("Cargo.toml")).expect("Cargo.toml");
    let manifest: toml::Value = toml::from_str(&text).expect("Cargo.toml parses");
    manifest["workspace"]["members"]
        .as_array()
        .expect("members")
        .iter()
        .map(|m| m.as_str().expect("a path").to_string())
        .collect()
}

/// The members other than the root and `service` whose manifests name `service`.
fn dependents_of(service: &str) -> Vec<String> {
    let mut offenders = Vec::new();
    for member in members() {
        if member == "." || member == service {
            continue;
        }
        let path = root().join(&member).join("Cargo.toml");
        let text = std::fs::read_to_string(&path).expect("member manifest");
        let manifest: toml::Value = toml::from_str(&text).expect("manifest parses");
        for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
            if manifest.get(section).and_then(|d| d.get(service)).is_some() {
                offenders.push(format!("{member} [{section}]"));
            }
        }
    }
    offenders
}

#[test]
fn only_the_root_crate_depends_on_the_services() {
    for (service, client) in [
        ("replay-server", "replay-client"),
        ("learner", "learner-client"),
    ] {
        let offenders = dependents_of(service);
        assert!(
            offenders.is_empty(),
            "these crates depend on {service}; use {client} instead: {offenders:?}"
        );
    }
}

/// The checkout's files (relative, `/`-separated) whose text contains any of `needles` and that
/// are not in `allowed`.
fn naming_outside(needles: &[&str], allowed: &[&str]) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(&root(), &mut files);
    assert!(files.len() > 50, "found only {} .rs files", files.len());
    let mut offenders = Vec::new();
    for f in files {
        let rel = f
            .strip_prefix(root())
            .expect("inside the checkout")
            .to_string_lossy()
            .replace('\\', "/");
        let text = std::fs::read_to_string(&f).expect("readable source");
        if needles.iter().any(|n| text.contains(n)) && !allowed.contains(&rel.as_str()) {
            offenders.push(rel);
        }
    }
    offenders
}

/// Fails, naming the files and what to do `instead`, if a file outside `allowed` names
/// `proto::<service>::v1` (as `<service>::v1` or `<service>::{v1`).
fn assert_wire_types_named_only_in(service: &str, allowed: &[&str], instead: &str) {
    let needles = [format!("{service}::v1"), format!("{service}::{{v1")];
    let needles: Vec<&str> = needles.iter().map(String::as_str).collect();
    let offenders = naming_outside(&needles, allowed);
    assert!(
        offenders.is_empty(),
        "these files name proto::{service}::v1; {instead}: {offenders:?}"
    );
}

#[test]
fn the_replay_wire_types_are_named_only_at_the_edges() {
    // The generated code's home, the client, the server's gRPC edge (which hands the tables the
    // received columns as a borrowed `WireColumns`, logged without decoding); the server's gRPC
    // tests speak the wire on purpose.
    let allowed = [
        "proto/src/lib.rs",
        "proto/src/replay.rs",
        "proto/src/replay_info.rs",
        "replay-client/src/lib.rs",
        "replay-server/src/server.rs",
        "replay-server/src/service.rs",
        "replay-server/tests/grpc.rs",
        "tests/invariants.rs",
    ];
    assert_wire_types_named_only_in(
        "replay",
        &allowed,
        "convert to domain types at the edge instead",
    );
}

#[test]
fn the_learner_wire_types_are_named_only_at_the_edges() {
    // The generated code's home with its domain types, the client, the service's gRPC edge; the
    // service's gRPC tests speak the wire on purpose.
    let allowed = [
        "proto/src/lib.rs",
        "proto/src/learner.rs",
        "learner-client/src/lib.rs",
        "learner/src/service.rs",
        "learner/tests/report_evaluation.rs",
        "tests/invariants.rs",
    ];
    assert_wire_types_named_only_in(
        "learner",
        &allowed,
        "use learner-client's domain types instead",
    );
}

/// The CLI is thin: a subcommand's file parses flags, calls a library function and prints, so
/// none grows past this many lines (logic goes into the crate it belongs to, with unit tests).
const CMD_FILE_MAX_LINES: usize = 300;

#[test]
fn the_cli_files_stay_thin() {
    let mut files = Vec::new();
    rust_files(&root().join("src").join("cmd"), &mut files);
    assert!(files.len() > 10, "src/cmd/ should hold the subcommands");
    let mut long: Vec<String> = files
        .iter()
        .filter_map(|f| {
            let lines = std::fs::read_to_string(f)
                .expect("readable")
                .lines()
                .count();
            let rel = f.strip_prefix(root()).unwrap_or(f).display().to_string();
            (lines > CMD_FILE_MAX_LINES).then(|| format!("{rel}: {lines} lines"))
        })
        .collect();
    long.sort();
    assert!(
        long.is_empty(),
        "src/cmd/ files above {CMD_FILE_MAX_LINES} lines (move their logic into a library \
         module with tests): {long:?}"
    );
}
