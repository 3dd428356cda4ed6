//! The module graph of a crate, for `tests/invariants.rs`: its files (from the crate root's
//! `mod NAME;` lines, test-only modules left out), and which files each file names outside its
//! test code: its `use` lines (groups expanded), its `crate::`, `super::` and `self::` paths, and
//! its paths through modules it declares. A path through a re-export (`pub use`) names the file
//! that defines the item; the re-export itself names nothing. [`circles`] finds the files that
//! reach themselves that way. Comments and string literals are not read.

use std::path::{Path, PathBuf};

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
pub struct ModuleGraph {
    pub files: std::collections::BTreeMap<Vec<String>, PathBuf>,
    pub edges: std::collections::BTreeSet<(PathBuf, PathBuf)>,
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

pub fn module_graph(crate_root: &Path) -> ModuleGraph {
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
pub fn circles<N: Ord + Clone>(edges: &std::collections::BTreeSet<(N, N)>) -> Vec<Vec<N>> {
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
