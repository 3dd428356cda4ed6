//! Architecture invariants that the compiler does not check by itself (ARCHITECTURE.md,
//! "Architecture invariants"): which crates may depend on the replay server, the learner and the
//! lab, where each service's generated wire types may be named, that the CLI's files stay thin,
//! that no file grows past 1000 lines of code, and that no two files of a crate import each
//! other. (The one-serve-path, one-signal-listener and one-file-writer rules are clippy's:
//! `clippy.toml`, `scripts/lint`.)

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

// The module graph of each crate, from its files' `mod`, `use` and path lines: no two files of a
// crate import each other, directly or around a loop.

/// A source file as tokens: identifiers, `::` and single punctuation characters, with comments,
/// string and character literals and numbers left out.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Tok {
    Ident(String),
    Colons,
    Punct(char),
}

fn tokens(src: &str) -> Vec<Tok> {
    let c: Vec<char> = src.chars().collect();
    let at = |i: usize| c.get(i).copied().unwrap_or('\0');
    let mut out = Vec::new();
    let mut i = 0;
    while i < c.len() {
        let ch = c[i];
        if ch == '/' && at(i + 1) == '/' {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && at(i + 1) == '*' {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && at(i + 1) == '*' {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && at(i + 1) == '/' {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
        } else if ch == '"' {
            i += 1;
            while i < c.len() && c[i] != '"' {
                i += if c[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
        } else if ch == '\'' {
            if at(i + 1) == '\\' {
                // An escaped character literal: '\n', '\'', '\u{…}'.
                i += 3;
                while i < c.len() && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if at(i + 2) == '\'' {
                i += 3;
            } else {
                // A lifetime or a label: its name follows as an identifier.
                i += 1;
            }
        } else if ch.is_alphabetic() || ch == '_' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            // Raw strings (r"…", r#"…"#, br"…") and byte strings or characters (b"…", b'…').
            let hashes = (i..).take_while(|&j| at(j) == '#').count();
            if (word == "r" || word == "br") && at(i + hashes) == '"' {
                i += hashes + 1;
                while i < c.len() && !(c[i] == '"' && (1..=hashes).all(|k| at(i + k) == '#')) {
                    i += 1;
                }
                i += hashes + 1;
            } else if word == "r" && hashes == 1 {
                // A raw identifier, r#name: the name follows.
                i += 1;
            } else if word != "b" || (at(i) != '"' && at(i) != '\'') {
                out.push(Tok::Ident(word));
            }
        } else if ch.is_ascii_digit() {
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
        } else if ch == ':' && at(i + 1) == ':' {
            out.push(Tok::Colons);
            i += 2;
        } else {
            if !ch.is_whitespace() {
                out.push(Tok::Punct(ch));
            }
            i += 1;
        }
    }
    out
}

fn is_ident(t: Option<&Tok>, word: &str) -> bool {
    matches!(t, Some(Tok::Ident(w)) if w == word)
}

/// The paths a `use` tree names, each from its first segment (`crate`, `super`, `self`, a
/// module or an outside crate; `::` for a leading `::`): groups are expanded, `self` in a group
/// is the group's prefix, a glob ends in `*`, and `as` renames are dropped. `t` is the tree's
/// tokens, without `use` and `;`.
fn use_paths(t: &[Tok]) -> Vec<Vec<String>> {
    fn tree(t: &[Tok], i: &mut usize, prefix: &[String], out: &mut Vec<Vec<String>>) {
        let mut path = prefix.to_vec();
        if *i == 0 && t.first() == Some(&Tok::Colons) {
            path.push("::".into());
            *i += 1;
        }
        loop {
            match t.get(*i) {
                Some(Tok::Ident(s)) if s != "as" => {
                    path.push(s.clone());
                    *i += 1;
                    if t.get(*i) == Some(&Tok::Colons) {
                        *i += 1;
                        continue;
                    }
                    break;
                }
                Some(Tok::Punct('{')) => {
                    *i += 1;
                    while *i < t.len() && t[*i] != Tok::Punct('}') {
                        let before = *i;
                        tree(t, i, &path, out);
                        if t.get(*i) == Some(&Tok::Punct(',')) || *i == before {
                            *i += 1;
                        }
                    }
                    *i += 1;
                    return;
                }
                Some(Tok::Punct('*')) => {
                    path.push("*".into());
                    *i += 1;
                    break;
                }
                _ => break,
            }
        }
        if is_ident(t.get(*i), "as") {
            *i += 2;
        }
        if path.len() > 1 && path.last().is_some_and(|s| s == "self") {
            path.pop();
        }
        if !path.is_empty() {
            out.push(path);
        }
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < t.len() {
        let before = i;
        tree(t, &mut i, &[], &mut out);
        if i == before {
            i += 1;
        }
    }
    out
}

/// A path a file names: where it stands (inside which inline modules of the file) and whether it
/// is a `pub use` (a re-export).
#[derive(Debug)]
struct Named {
    inline: Vec<String>,
    path: Vec<String>,
    reexport: bool,
}

/// What the module graph needs of one file: its `mod NAME;` declarations and the paths it names,
/// outside test code (items under `#[cfg(test)]`).
#[derive(Debug, Default)]
struct Scan {
    modules: Vec<String>,
    named: Vec<Named>,
}

/// The index just past the item that starts at `i`: its `;` or its `{ … }` block, whichever
/// comes first at its own depth.
fn item_end(t: &[Tok], mut i: usize) -> usize {
    let mut depth = 0i32;
    while i < t.len() {
        match t[i] {
            Tok::Punct('(' | '[') => depth += 1,
            Tok::Punct(')' | ']') => depth -= 1,
            Tok::Punct('{') => depth += 1,
            Tok::Punct('}') => {
                depth -= 1;
                if depth == 0 {
                    return i + 1;
                }
            }
            Tok::Punct(';') if depth == 0 => return i + 1,
            _ => {}
        }
        i += 1;
    }
    i
}

fn scan(src: &str) -> Scan {
    let t = tokens(src);
    let cfg_test = [
        Tok::Punct('#'),
        Tok::Punct('['),
        Tok::Ident("cfg".into()),
        Tok::Punct('('),
        Tok::Ident("test".into()),
        Tok::Punct(')'),
        Tok::Punct(']'),
    ];
    let mut out = Scan::default();
    // One entry per open brace: the inline module it opens, if it opens one.
    let mut braces: Vec<Option<String>> = Vec::new();
    let mut opens_module: Option<String> = None;
    let mut i = 0;
    while i < t.len() {
        let inline = || -> Vec<String> { braces.iter().flatten().cloned().collect() };
        let prev = i.checked_sub(1).map(|p| &t[p]);
        if t[i..].starts_with(&cfg_test) {
            i = item_end(&t, i + cfg_test.len());
            continue;
        }
        match &t[i] {
            Tok::Punct('{') => braces.push(opens_module.take()),
            Tok::Punct('}') => {
                braces.pop();
            }
            Tok::Ident(w) if w == "mod" && prev != Some(&Tok::Colons) => {
                if let Some(Tok::Ident(name)) = t.get(i + 1) {
                    match t.get(i + 2) {
                        Some(Tok::Punct(';')) => {
                            assert!(
                                braces.is_empty(),
                                "`mod {name};` inside a block is not supported by this check"
                            );
                            out.modules.push(name.clone());
                        }
                        Some(Tok::Punct('{')) => opens_module = Some(name.clone()),
                        _ => {}
                    }
                }
            }
            Tok::Ident(w) if w == "use" && prev != Some(&Tok::Colons) => {
                let end = (i..t.len())
                    .find(|&j| t[j] == Tok::Punct(';'))
                    .unwrap_or(t.len());
                // `pub use`, `pub(crate) use`, `pub(in path) use`: a re-export.
                let reexport = is_ident(prev, "pub")
                    || (prev == Some(&Tok::Punct(')'))
                        && (0..i)
                            .rev()
                            .find(|&j| t[j] == Tok::Punct('('))
                            .is_some_and(|j| j > 0 && is_ident(t.get(j - 1), "pub")));
                for path in use_paths(&t[i + 1..end]) {
                    out.named.push(Named {
                        inline: inline(),
                        path,
                        reexport,
                    });
                }
                i = end + 1;
                continue;
            }
            // A path in code: `crate::…`, `super::…`, `self::…`, or `NAME::…` (NAME a module
            // declared here, told apart when the graph is built); not a visibility,
            // `pub(in crate::x)`, not a method's turbofish, `.name::<T>()`, not the tail of a
            // longer path.
            Tok::Ident(first)
                if t.get(i + 1) == Some(&Tok::Colons)
                    && !matches!(prev, Some(Tok::Colons | Tok::Punct('.')))
                    && !is_ident(prev, "in") =>
            {
                let mut path = vec![first.clone()];
                let mut j = i + 1;
                while t.get(j) == Some(&Tok::Colons) {
                    match t.get(j + 1) {
                        Some(Tok::Ident(s)) => path.push(s.clone()),
                        _ => break,
                    }
                    j += 2;
                }
                out.named.push(Named {
                    inline: inline(),
                    path,
                    reexport: false,
                });
                i = j;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    out
}

/// The module graph of one crate: every file with its module path, from the crate root's
/// `mod` declarations (test-only modules left out), and which files each file names.
struct ModuleGraph {
    files: std::collections::BTreeMap<Vec<String>, PathBuf>,
    edges: std::collections::BTreeSet<(PathBuf, PathBuf)>,
}

/// The files of the module `name` declared in `file` (module path `module`): `name.rs` or
/// `name/mod.rs`, beside a crate root or a `mod.rs`, else in the folder named after `file`.
fn module_file(file: &Path, is_root: bool, name: &str) -> PathBuf {
    let dir = file.parent().expect("a folder");
    let dir = if is_root || file.file_name().is_some_and(|n| n == "mod.rs") {
        dir.to_path_buf()
    } else {
        dir.join(file.file_stem().expect("a file name"))
    };
    let flat = dir.join(format!("{name}.rs"));
    if flat.is_file() {
        flat
    } else {
        dir.join(name).join("mod.rs")
    }
}

fn module_graph(crate_root: &Path) -> ModuleGraph {
    use std::collections::{BTreeMap, BTreeSet};
    let mut files: BTreeMap<Vec<String>, PathBuf> = BTreeMap::new();
    let mut scans: BTreeMap<Vec<String>, Scan> = BTreeMap::new();
    let mut todo = vec![(Vec::<String>::new(), crate_root.to_path_buf())];
    while let Some((module, file)) = todo.pop() {
        let text = std::fs::read_to_string(&file)
            .unwrap_or_else(|e| panic!("{}: {e} (a declared module's file)", file.display()));
        let s = scan(&text);
        for name in &s.modules {
            let mut child = module.clone();
            child.push(name.clone());
            todo.push((child, module_file(&file, module.is_empty(), name)));
        }
        files.insert(module.clone(), file);
        scans.insert(module, s);
    }
    // The file that holds the module `path` names: its longest prefix that is a file's module.
    let file_of = |path: &[String]| -> Vec<String> {
        (0..=path.len())
            .rev()
            .map(|n| path[..n].to_vec())
            .find(|p| files.contains_key(p))
            .unwrap_or_default()
    };
    // Absolute module paths of every re-export (`pub use`), by file and the name it gives.
    let mut reexports: BTreeMap<(Vec<String>, String), Vec<String>> = BTreeMap::new();
    let absolute = |module: &[String], named: &Named| -> Option<Vec<String>> {
        let here: Vec<String> = module.iter().chain(&named.inline).cloned().collect();
        let p = &named.path;
        match p[0].as_str() {
            "crate" => Some(p[1..].to_vec()),
            "self" => Some(here.into_iter().chain(p[1..].iter().cloned()).collect()),
            "super" => {
                let ups = p.iter().take_while(|s| *s == "super").count();
                let base = here.len().checked_sub(ups)?;
                Some(here[..base].iter().chain(&p[ups..]).cloned().collect())
            }
            // A module declared in this file (not in an inline module of it).
            first
                if named.inline.is_empty()
                    && scans
                        .get(module)
                        .is_some_and(|s| s.modules.iter().any(|m| m == first)) =>
            {
                Some(module.iter().chain(p).cloned().collect())
            }
            _ => None,
        }
    };
    for (module, s) in &scans {
        for n in s.named.iter().filter(|n| n.reexport) {
            if let (Some(abs), Some(last)) = (absolute(module, n), n.path.last())
                && last != "*"
            {
                reexports.insert((module.clone(), last.clone()), abs);
            }
        }
    }
    // The file a path's item lives in, through re-exports (a few hops at most).
    let target = |mut path: Vec<String>| -> Vec<String> {
        for _ in 0..8 {
            let m = file_of(&path);
            let Some(next) = path
                .get(m.len())
                .and_then(|name| reexports.get(&(m.clone(), name.clone())))
            else {
                return m;
            };
            path = next.clone();
        }
        file_of(&path)
    };
    let mut edges = BTreeSet::new();
    for (module, s) in &scans {
        for n in &s.named {
            let Some(abs) = absolute(module, n) else {
                continue;
            };
            let to = target(abs);
            // A module's own items are no edge, nor is a re-export: it gives an item another
            // public path (looked through above), it does not use it.
            if &to == module || n.reexport {
                continue;
            }
            edges.insert((files[module].clone(), files[&to].clone()));
        }
    }
    ModuleGraph { files, edges }
}

/// The circles of a directed graph: its strongly connected components of two or more nodes
/// (Tarjan's algorithm), each sorted; a node's edge to itself is no circle.
fn circles<N: Ord + Clone>(edges: &std::collections::BTreeSet<(N, N)>) -> Vec<Vec<N>> {
    use std::collections::BTreeMap;
    let mut next: BTreeMap<&N, Vec<&N>> = BTreeMap::new();
    for (a, b) in edges {
        next.entry(a).or_default().push(b);
        next.entry(b).or_default();
    }
    struct State<'a, N> {
        next: BTreeMap<&'a N, Vec<&'a N>>,
        index: BTreeMap<&'a N, usize>,
        low: BTreeMap<&'a N, usize>,
        stack: Vec<&'a N>,
        on_stack: std::collections::BTreeSet<&'a N>,
        out: Vec<Vec<N>>,
    }
    fn visit<'a, N: Ord + Clone>(s: &mut State<'a, N>, v: &'a N) {
        let i = s.index.len();
        s.index.insert(v, i);
        s.low.insert(v, i);
        s.stack.push(v);
        s.on_stack.insert(v);
        for w in s.next[v].clone() {
            if !s.index.contains_key(w) {
                visit(s, w);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(lw);
            } else if s.on_stack.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut component = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on_stack.remove(w);
                component.push(w.clone());
                if w == v {
                    break;
                }
            }
            if component.len() > 1 {
                component.sort();
                s.out.push(component);
            }
        }
    }
    let nodes: Vec<&N> = next.keys().copied().collect();
    let mut s = State {
        next,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: std::collections::BTreeSet::new(),
        out: Vec::new(),
    };
    for v in nodes {
        if !s.index.contains_key(v) {
            visit(&mut s, v);
        }
    }
    s.out.sort();
    s.out
}

#[test]
fn the_circle_finder_finds_every_loop_and_nothing_else() {
    let graph = |e: &[(&'static str, &'static str)]| e.iter().copied().collect();
    // Two files that import each other, and a loop of three beside a file both reach.
    let g = graph(&[
        ("a", "b"),
        ("b", "a"),
        ("c", "d"),
        ("d", "e"),
        ("e", "c"),
        ("e", "f"),
    ]);
    assert_eq!(circles(&g), vec![vec!["a", "b"], vec!["c", "d", "e"]]);
    // One-way layers, a diamond and a file naming itself are no circle.
    let g = graph(&[("a", "b"), ("a", "c"), ("b", "d"), ("c", "d"), ("d", "d")]);
    assert!(circles(&g).is_empty());
    // A long loop is one circle, however it is entered.
    let g = graph(&[("x", "a"), ("a", "b"), ("b", "c"), ("c", "d"), ("d", "a")]);
    assert_eq!(circles(&g), vec![vec!["a", "b", "c", "d"]]);
}

#[test]
fn use_trees_expand_into_their_paths() {
    let paths = |src: &str| -> Vec<String> {
        let t = tokens(src);
        use_paths(&t).iter().map(|p| p.join("::")).collect()
    };
    assert_eq!(
        paths("crate::{a, b::{c, d::E}, f as g, self, h::*}"),
        [
            "crate::a",
            "crate::b::c",
            "crate::b::d::E",
            "crate::f",
            "crate",
            "crate::h::*"
        ]
    );
    assert_eq!(
        paths("super::super::x::{self, Y}"),
        ["super::super::x", "super::super::x::Y"]
    );
    assert_eq!(paths("::system::cluster"), ["::::system::cluster"]);
    // Comments and strings inside a tree are not paths.
    assert_eq!(
        paths("crate::{a /* crate::b */, c}"),
        ["crate::a", "crate::c"]
    );
    assert!(tokens("\"crate::x\" r#\"super::y\"# 'c' b'd' // self::z").is_empty());
}

/// A small crate in a temporary folder, `files` as (path under `src/`, text).
fn small_crate(files: &[(&str, &str)]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    for (path, text) in files {
        let p = dir.path().join("src").join(path);
        std::fs::create_dir_all(p.parent().expect("a folder")).expect("folders");
        durable::write_atomic(&p, text.as_bytes()).expect("write");
    }
    dir
}

fn named_circles(crate_root: &Path) -> Vec<Vec<String>> {
    let src = crate_root.parent().expect("src");
    circles(&module_graph(crate_root).edges)
        .into_iter()
        .map(|c| {
            c.iter()
                .map(|f| f.strip_prefix(src).expect("in src").display().to_string())
                .collect()
        })
        .collect()
}

#[test]
fn the_module_graph_finds_a_real_circle() {
    // `a` and `b` import each other: `b` through a group, `a` through a path in its code.
    let dir = small_crate(&[
        ("lib.rs", "pub mod a;\nmod b;\npub use b::B;\n"),
        (
            "a.rs",
            "pub struct A;\npub fn f() -> usize { super::b::size() }\n",
        ),
        (
            "b.rs",
            "use crate::{a::{self, A}};\npub struct B(A);\npub fn size() -> usize { 1 }\n",
        ),
    ]);
    assert_eq!(
        named_circles(&dir.path().join("src/lib.rs")),
        [["a.rs", "b.rs"]]
    );
    // Around a loop of three, one leg through a re-export of the crate root and one through a
    // module declared in the file (`c` in `a/mod.rs`, named `c::…` in its code).
    let dir = small_crate(&[
        ("lib.rs", "mod a;\nmod x;\npub use x::X;\n"),
        ("a/mod.rs", "mod c;\npub struct A;\nfn f() { c::g() }\n"),
        ("a/c.rs", "pub fn g() { let _ = crate::X; }\n"),
        ("x.rs", "pub struct X;\nfn h() { let _ = crate::a::A; }\n"),
    ]);
    assert_eq!(
        named_circles(&dir.path().join("src/lib.rs")),
        [["a/c.rs", "a/mod.rs", "x.rs"]]
    );
    // No circle: a parent that re-exports its child's items while the child uses the parent's,
    // a file that re-exports a sibling's item the sibling's own code needs from it, a test
    // module that imports back, an inline module's `super`, doc comments.
    let dir = small_crate(&[
        ("lib.rs", "mod p;\nmod s;\npub use p::{Q, q::R};\n"),
        ("s.rs", "pub use crate::p::Q;\npub struct S;\n"),
        (
            "p.rs",
            "pub mod q;\npub use q::R;\npub struct Q;\nfn f() { let _ = crate::s::S; }\nmod inner {\n    use super::Q;\n}\n",
        ),
        (
            "p/q.rs",
            "//! Uses [`crate::p::Q`].\nuse super::Q;\npub struct R(Q);\n\n#[cfg(test)]\nmod tests {\n    use crate::Q;\n    use crate::p::Q as P;\n}\n",
        ),
    ]);
    assert!(named_circles(&dir.path().join("src/lib.rs")).is_empty());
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
