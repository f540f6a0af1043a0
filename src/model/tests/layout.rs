//! The layout promises of issue 11 item 5, checked on the source itself: every file of
//! `src/model` (and `src/bench`) opens with a module doc and stays under 900 lines, and no two
//! files of `src/model` import each other, directly or around a longer circle.
//!
//! Imports are read from the code with comments and string literals removed: every `use`
//! statement (nested groups included) and every inline `super::…` or `crate::model::…` path. A
//! path names the file of the longest module prefix it spells (`crate::model::fused::trainer::X`
//! → `fused/trainer.rs`; `super::{ModelError, Result}` in `lcsd.rs` → `mod.rs`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const MAX_LINES: usize = 900;

/// A source file: its path under `src/` and its module path (`["fused", "trainer"]`).
struct Source {
    rel: String,
    module: Vec<String>,
    text: String,
}

fn sources(dir: &str) -> Vec<Source> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("read the source folder") {
            let p = e.expect("a folder entry").path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p.strip_prefix(root).expect("below the root").to_path_buf());
            }
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(dir);
    let mut files = Vec::new();
    walk(&root, &root, &mut files);
    files.sort();
    files
        .into_iter()
        .map(|rel| {
            let mut module: Vec<String> = rel
                .iter()
                .map(|c| c.to_string_lossy().trim_end_matches(".rs").to_string())
                .collect();
            if module.last().is_some_and(|m| m == "mod") {
                module.pop();
            }
            Source {
                rel: format!("{dir}/{}", rel.display()),
                module,
                text: std::fs::read_to_string(root.join(&rel)).expect("read a source file"),
            }
        })
        .collect()
}

/// The code without comments, string and character literals (each replaced by a space), so
/// that braces and paths in them are not read.
fn strip(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < c.len() {
        if c[i] == '/' && c.get(i + 1) == Some(&'/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if c[i] == '/' && c.get(i + 1) == Some(&'*') {
            i += 2;
            while i + 1 < c.len() && !(c[i] == '*' && c[i + 1] == '/') {
                i += 1;
            }
            i += 2;
            out.push(' ');
        } else if c[i] == 'r'
            && (i == 0 || !is_ident(c[i - 1]) || c[i - 1] == 'b')
            && (c.get(i + 1) == Some(&'"') || c.get(i + 1) == Some(&'#'))
        {
            // a raw string r"…" or r#"…"#
            let mut j = i + 1;
            let mut hashes = 0;
            while c.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if c.get(j) != Some(&'"') {
                out.push(c[i]);
                i += 1;
                continue;
            }
            j += 1;
            loop {
                if j >= c.len() {
                    break;
                }
                if c[j] == '"' && (0..hashes).all(|h| c.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break;
                }
                j += 1;
            }
            i = j;
            out.push(' ');
        } else if c[i] == '"' {
            i += 1;
            while i < c.len() && c[i] != '"' {
                i += if c[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            out.push(' ');
        } else if c[i] == '\'' && (c.get(i + 2) == Some(&'\'') || (c.get(i + 1) == Some(&'\\'))) {
            // a character literal ('x', '\n', '\''), not a lifetime
            i += 1;
            while i < c.len() && c[i] != '\'' {
                i += if c[i] == '\\' { 2 } else { 1 };
            }
            i += 1;
            out.push(' ');
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The paths of a `use` tree starting at `s` (after `use`), each as its segments; `*` and
/// `self` inside groups end a path.
fn use_paths(s: &str) -> Vec<Vec<String>> {
    fn tree(c: &[char], i: &mut usize, prefix: &[String], out: &mut Vec<Vec<String>>) {
        let mut path = prefix.to_vec();
        loop {
            while *i < c.len() && c[*i].is_whitespace() {
                *i += 1;
            }
            if *i < c.len() && c[*i] == '{' {
                *i += 1;
                loop {
                    tree(c, i, &path, out);
                    while *i < c.len() && c[*i].is_whitespace() {
                        *i += 1;
                    }
                    match c.get(*i) {
                        Some(',') => *i += 1,
                        Some('}') => {
                            *i += 1;
                            return;
                        }
                        _ => return,
                    }
                    while *i < c.len() && c[*i].is_whitespace() {
                        *i += 1;
                    }
                    if c.get(*i) == Some(&'}') {
                        *i += 1;
                        return;
                    }
                }
            }
            let start = *i;
            while *i < c.len() && (is_ident(c[*i]) || c[*i] == '*') {
                *i += 1;
            }
            let seg: String = c[start..*i].iter().collect();
            if !seg.is_empty() && seg != "*" && seg != "self" {
                path.push(seg);
            }
            if c.get(*i) == Some(&':') && c.get(*i + 1) == Some(&':') {
                *i += 2;
                continue;
            }
            // `as name`, then the end of this path
            while *i < c.len() && !matches!(c[*i], ',' | '}' | ';') {
                *i += 1;
            }
            out.push(path);
            return;
        }
    }
    let c: Vec<char> = s.chars().collect();
    let mut out = Vec::new();
    tree(&c, &mut 0, &[], &mut out);
    out
}

/// Every module path `src` refers to, absolute within `crate::model` (or the folder checked).
fn references(src: &Source, root: &str, modules: &BTreeSet<Vec<String>>) -> Vec<Vec<String>> {
    let code = strip(&src.text);
    let c: Vec<char> = code.chars().collect();
    // The module at each position: the file's, plus the inline `mod name {` blocks open there.
    let mut inline: Vec<(String, usize)> = Vec::new();
    let mut depth = 0usize;
    let mut out = Vec::new();
    let word_at = |i: usize, w: &str| {
        let n = w.len();
        c.len() >= i + n
            && c[i..i + n].iter().copied().eq(w.chars())
            && (i == 0 || !is_ident(c[i - 1]))
            && !c.get(i + n).is_some_and(|&x| is_ident(x))
    };
    let mut i = 0;
    while i < c.len() {
        match c[i] {
            '{' => depth += 1,
            '}' => {
                depth = depth.saturating_sub(1);
                if inline.last().is_some_and(|(_, d)| *d == depth) {
                    inline.pop();
                }
            }
            _ => {}
        }
        if word_at(i, "mod") {
            let rest: String = c[i + 3..].iter().take(80).collect();
            let name: String = rest
                .trim_start()
                .chars()
                .take_while(|&x| is_ident(x))
                .collect();
            let after = rest.trim_start()[name.len()..].trim_start().to_string();
            if !name.is_empty() && after.starts_with('{') {
                inline.push((name, depth));
            }
        }
        // `pub(super)`, `pub(crate)`: a visibility, not a path
        let path_at = |w: &str| {
            let n = w.len();
            word_at(i, w) && c.get(i + n) == Some(&':') && c.get(i + n + 1) == Some(&':')
        };
        let starts_path = word_at(i, "use") || path_at("super") || path_at("crate");
        if starts_path {
            let is_use = word_at(i, "use");
            let from = if is_use { i + 3 } else { i };
            let end = (from..c.len())
                .find(|&j| c[j] == ';' || !(is_use || is_ident(c[j]) || c[j] == ':'))
                .unwrap_or(c.len());
            let stmt: String = c[from..end].iter().collect();
            let here: Vec<String> = src
                .module
                .iter()
                .cloned()
                .chain(inline.iter().map(|(n, _)| n.clone()))
                .collect();
            for p in use_paths(&stmt) {
                if let Some(abs) = resolve(&p, &here, root, modules) {
                    out.push(abs);
                }
            }
            i = end.max(i + 1);
            continue;
        }
        i += 1;
    }
    out
}

/// `path` as seen from module `here`, absolute; `None` for paths
/// outside the checked folder (std, other crates, other modules of lcsd).
fn resolve(
    path: &[String],
    here: &[String],
    root: &str,
    modules: &BTreeSet<Vec<String>>,
) -> Option<Vec<String>> {
    let mut base: Vec<String> = here.to_vec();
    let mut rest = path;
    match rest.first().map(String::as_str) {
        Some("crate") => {
            if rest.get(1).map(String::as_str) != Some(root) {
                return None;
            }
            base.clear();
            rest = &rest[2..];
        }
        Some("super") => {
            while rest.first().map(String::as_str) == Some("super") {
                base.pop()?;
                rest = &rest[1..];
            }
        }
        Some("self") => rest = &rest[1..],
        Some(first) => {
            // a child module of the current one, else another crate
            let mut child = base.clone();
            child.push(first.to_string());
            if !modules.contains(&child) {
                return None;
            }
        }
        None => return None,
    }
    let mut abs = base;
    abs.extend(rest.iter().cloned());
    // the longest prefix that is a file's module
    (0..=abs.len())
        .rev()
        .map(|n| abs[..n].to_vec())
        .find(|m| modules.contains(m))
}

/// The file-to-file import graph of `src/<dir>`.
fn graph(dir: &str) -> BTreeMap<String, BTreeSet<String>> {
    let files = sources(dir);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| f.module.clone()).collect();
    let name = |m: &Vec<String>| {
        files
            .iter()
            .find(|f| &f.module == m)
            .map(|f| f.rel.clone())
            .expect("a module's file")
    };
    files
        .iter()
        .map(|f| {
            let to: BTreeSet<String> = references(f, dir, &modules)
                .iter()
                .filter(|m| **m != f.module)
                .map(name)
                .collect();
            (f.rel.clone(), to)
        })
        .collect()
}

/// A circle in `g`, as the files around it, if there is one.
fn find_cycle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        stack.push(n.to_string());
        for m in g.get(n).into_iter().flatten() {
            match state.get(m.as_str()) {
                Some(1) => {
                    let at = stack.iter().position(|s| s == m).expect("on the stack");
                    let mut c = stack[at..].to_vec();
                    c.push(m.clone());
                    return Some(c);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(m, g, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in g.keys() {
        if !state.contains_key(n.as_str()) {
            if let Some(c) = visit(n, g, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn model_files_import_each_other_in_one_direction_only_item5() {
    let g = graph("model");
    // The reader finds what the module doc promises: the kernels never reach back to the model.
    for (file, not) in [
        ("model/fused/trainer.rs", "model/lcsd.rs"),
        ("model/fused/infer.rs", "model/lcsd.rs"),
        ("model/fused/part.rs", "model/lcsd.rs"),
        ("model/lcsd.rs", "model/policy.rs"),
        ("model/config.rs", "model/batch.rs"),
    ] {
        assert!(
            !g[file].contains(not),
            "{file} imports {not}: {:?}",
            g[file]
        );
    }
    assert!(g["model/policy.rs"].contains("model/lcsd.rs"));
    assert!(g["model/lcsd.rs"].contains("model/fused/mod.rs"));
    if let Some(c) = find_cycle(&g) {
        panic!("import circle between files: {}", c.join(" -> "));
    }
    let bench = graph("bench");
    assert_eq!(find_cycle(&bench), None);
}

#[test]
fn the_circle_check_sees_circles_item5() {
    // The parser and the check on made-up sources: the check must be able to fail.
    let modules: BTreeSet<Vec<String>> = [vec![], vec!["a".to_string()], vec!["b".to_string()]]
        .into_iter()
        .collect();
    let src = |module: &str, text: &str| Source {
        rel: format!("{module}.rs"),
        module: vec![module.to_string()],
        text: text.to_string(),
    };
    let a = src(
        "a",
        "//! doc\nuse super::b::{X, y::Z};\n// use super::root_only;\nfn f() { let s = \"super::c\"; }\n#[cfg(test)]\nmod tests { use super::*; }\n",
    );
    let b = src(
        "b",
        "use crate::model::{a::Y, Thing};\npub(super) fn g() { super::a::h(); }\n",
    );
    let ra = references(&a, "model", &modules);
    assert_eq!(
        ra,
        vec![
            vec!["b".to_string()],
            vec!["b".to_string()],
            vec!["a".to_string()]
        ]
    );
    let rb = references(&b, "model", &modules);
    assert_eq!(
        rb,
        vec![vec!["a".to_string()], vec![], vec!["a".to_string()]]
    );
    let g: BTreeMap<String, BTreeSet<String>> = [
        (
            "a.rs".to_string(),
            ["b.rs".to_string()].into_iter().collect(),
        ),
        (
            "b.rs".to_string(),
            ["a.rs".to_string()].into_iter().collect(),
        ),
    ]
    .into_iter()
    .collect();
    assert_eq!(
        find_cycle(&g),
        Some(vec!["a.rs".into(), "b.rs".into(), "a.rs".into()])
    );
}

#[test]
fn model_and_bench_files_are_short_and_documented_item5() {
    for dir in ["model", "bench"] {
        for f in sources(dir) {
            let lines = f.text.lines().count();
            assert!(
                lines <= MAX_LINES,
                "src/{}: {lines} lines, over {MAX_LINES}: split it by concern",
                f.rel
            );
            let first = f.text.lines().find(|l| !l.trim().is_empty()).unwrap_or("");
            assert!(
                first.starts_with("//!"),
                "src/{}: no module doc (first line {first:?})",
                f.rel
            );
        }
    }
}
