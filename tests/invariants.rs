//! Architecture invariants that the compiler does not check by itself (ARCHITECTURE.md,
//! "Architecture invariants"): which crates may depend on the replay server, the learner and the
//! lab, where each service's generated wire types may be named, that the CLI's files stay thin,
//! that no file grows past 1000 lines of code, and that no two files of a crate import each
//! other. (The one-serve-path, one-signal-listener and one-file-writer rules are clippy's:
//! `clippy.toml`, `scripts/lint`.)

use std::path::{Path, PathBuf};

mod module_graph;
use module_graph::{circles, module_graph};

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

/// The crates that may depend on the two services: the root (the CLI, whose role commands run
/// them) and the system's library (`system/`: the whole system in one process, the cluster, the
/// config that holds each service's settings; it was the root crate's library until the lab moved
/// out beside it).
const SERVICE_USERS: [&str; 2] = [".", "system"];

/// The members other than [`SERVICE_USERS`] and `service` whose manifests name `service`.
fn dependents_of(service: &str) -> Vec<String> {
    let mut offenders = Vec::new();
    for member in members() {
        if SERVICE_USERS.contains(&member.as_str()) || member == service {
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
fn only_the_cli_and_the_system_depend_on_the_services() {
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

/// No file of any crate holds more than this many lines of non-test code (an inline
/// `#[cfg(test)] mod … { … }` at the end of the file does not count): a longer one is split by
/// what its parts do.
const FILE_MAX_CODE_LINES: usize = 1000;

/// The lines of `text` before its trailing test module: a `#[cfg(test)]` line followed by
/// `mod NAME {` at the start of a line, where nothing after it starts at the start of a line but
/// the module's closing `}` (the last line; the checkout is rustfmt-formatted). All of `text`
/// when it has no such module.
fn non_test_lines(text: &str) -> usize {
    let lines: Vec<&str> = text.lines().collect();
    // `mod NAME {`, `pub mod NAME {`, `pub(super) mod NAME {`, …
    let opens_module = |l: &str| {
        let l = match l.strip_prefix("pub") {
            Some(rest) if rest.starts_with('(') => rest.split_once(") ").map_or(l, |(_, r)| r),
            Some(rest) => rest.trim_start(),
            None => l,
        };
        l.starts_with("mod ") && l.ends_with('{')
    };
    for (i, line) in lines.iter().enumerate() {
        if line.trim_end() != "#[cfg(test)]" || !lines.get(i + 1).is_some_and(|l| opens_module(l)) {
            continue;
        }
        let top_level: Vec<&&str> = lines[i + 2..]
            .iter()
            .filter(|l| l.starts_with(|c: char| !c.is_whitespace()))
            .collect();
        if top_level.len() == 1 && top_level[0].trim_end() == "}" {
            return i;
        }
    }
    lines.len()
}

#[test]
fn the_test_module_at_the_end_does_not_count() {
    let text = "use x;\n\nfn f() {}\n\n#[cfg(test)]\nmod tests {\n    #[test]\n    fn t() {}\n}\n";
    assert_eq!(non_test_lines(text), 4);
    let visible = "fn f() {}\n#[cfg(test)]\npub(super) mod tests {\n    pub fn run() {}\n}\n";
    assert_eq!(non_test_lines(visible), 1);
    // A test module with code after it is not the trailing one: everything counts.
    let later = "fn f() {}\n#[cfg(test)]\nmod tests {\n}\n\nfn g() {}\n";
    assert_eq!(non_test_lines(later), 6);
    // Nor is a `#[cfg(test)]` item that is not a module.
    let item = "fn f() {}\n#[cfg(test)]\nfn helper() {\n}\n";
    assert_eq!(non_test_lines(item), 4);
    assert_eq!(non_test_lines("fn f() {}\n"), 1);
}

#[test]
fn no_file_holds_more_than_1000_lines_of_non_test_code() {
    let mut files = Vec::new();
    rust_files(&root(), &mut files);
    assert!(files.len() > 50, "found only {} .rs files", files.len());
    let mut long: Vec<String> = files
        .iter()
        .filter_map(|f| {
            let lines = non_test_lines(&std::fs::read_to_string(f).expect("readable"));
            let rel = f.strip_prefix(root()).unwrap_or(f).display().to_string();
            (lines > FILE_MAX_CODE_LINES).then(|| format!("{rel}: {lines} lines"))
        })
        .collect();
    long.sort();
    assert!(
        long.is_empty(),
        "files above {FILE_MAX_CODE_LINES} lines of non-test code (split them by what their \
         parts do): {long:?}"
    );
}

/// Each member's package name, keyed by its folder (`.` for the root), with the names of the
/// workspace members it depends on (normal, dev and build dependencies).
fn internal_dependencies() -> std::collections::BTreeMap<String, (String, Vec<String>)> {
    let manifest = |member: &str| -> toml::Value {
        let path = root().join(member).join("Cargo.toml");
        let text = std::fs::read_to_string(&path).expect("member manifest");
        toml::from_str(&text).expect("manifest parses")
    };
    let names: Vec<(String, String)> = members()
        .into_iter()
        .map(|m| {
            let name = manifest(&m)["package"]["name"]
                .as_str()
                .expect("a package name")
                .to_string();
            (m, name)
        })
        .collect();
    let is_member = |n: &str| names.iter().any(|(_, name)| name == n);
    names
        .iter()
        .map(|(member, name)| {
            let m = manifest(member);
            let mut deps = Vec::new();
            for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
                for (key, spec) in m
                    .get(section)
                    .and_then(|d| d.as_table())
                    .into_iter()
                    .flatten()
                {
                    // A renamed dependency names its package.
                    let package = spec.get("package").and_then(|p| p.as_str()).unwrap_or(key);
                    if is_member(package) && !deps.iter().any(|d| d == package) {
                        deps.push(package.to_string());
                    }
                }
            }
            (member.clone(), (name.clone(), deps))
        })
        .collect()
}

/// The lab (campaigns, their runner and report, imitation's section, the SB3 peer, the system
/// bench, plotting) sits beside the system: only the root crate, whose CLI calls into both, may
/// depend on it, directly or through another crate.
#[test]
fn no_system_crate_depends_on_the_lab() {
    let graph = internal_dependencies();
    assert!(
        graph.values().any(|(name, _)| name == "lab"),
        "the lab crate should be a workspace member"
    );
    let deps_of = |name: &str| -> Vec<String> {
        graph
            .values()
            .find(|(n, _)| n == name)
            .map(|(_, d)| d.clone())
            .unwrap_or_default()
    };
    let mut offenders = Vec::new();
    for (member, (name, direct)) in &graph {
        if member == "." || name == "lab" {
            continue;
        }
        // Every crate this one depends on, directly or not, with the path to it.
        let mut seen: Vec<(String, String)> = Vec::new();
        let mut todo: Vec<(String, String)> = direct
            .iter()
            .map(|d| (d.clone(), format!("{name} → {d}")))
            .collect();
        while let Some((crate_name, path)) = todo.pop() {
            if seen.iter().any(|(c, _)| *c == crate_name) {
                continue;
            }
            for d in deps_of(&crate_name) {
                todo.push((d.clone(), format!("{path} → {d}")));
            }
            seen.push((crate_name, path));
        }
        offenders.extend(seen.into_iter().filter(|(c, _)| c == "lab").map(|(_, p)| p));
    }
    assert!(
        offenders.is_empty(),
        "system crates depend on the lab (only the root crate, the CLI, may): {offenders:?}"
    );
}

/// The crate roots of every member: `src/lib.rs`, `src/main.rs` and `src/bin/*.rs`.
fn crate_roots() -> Vec<PathBuf> {
    let mut roots = Vec::new();
    for member in members() {
        let src = root().join(&member).join("src");
        for file in ["lib.rs", "main.rs"] {
            if src.join(file).is_file() {
                roots.push(src.join(file));
            }
        }
        if let Ok(bins) = std::fs::read_dir(src.join("bin")) {
            let mut bins: Vec<PathBuf> = bins.map(|e| e.expect("entry").path()).collect();
            bins.retain(|p| p.extension().is_some_and(|e| e == "rs"));
            bins.sort();
            roots.extend(bins);
        }
    }
    roots
}

/// Every crate's files are layered: a file's `use` lines, its `crate::`, `super::` and `self::`
/// paths and its paths through modules it declares name files of its crate, and no file reaches
/// itself that way. A path through a re-export (`pub use`) counts as naming the file that
/// defines the item; the re-export itself, test modules and comments are not counted.
#[test]
fn no_two_files_of_a_crate_import_each_other() {
    let roots = crate_roots();
    assert!(roots.len() > 10, "found only {} crate roots", roots.len());
    let mut found = Vec::new();
    let mut files = 0;
    for crate_root in roots {
        let graph = module_graph(&crate_root);
        files += graph.files.len();
        for circle in circles(&graph.edges) {
            let names: Vec<String> = circle
                .iter()
                .map(|f| f.strip_prefix(root()).unwrap_or(f).display().to_string())
                .collect();
            found.push(names.join(" ↔ "));
        }
    }
    assert!(files > 100, "the module graphs hold only {files} files");
    assert!(
        found.is_empty(),
        "files that import each other, directly or around a loop (move what they share into a \
         file both may use): {found:#?}"
    );
}
