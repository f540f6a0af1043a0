//! The layout rules of issue 11, checked on the source itself:
//! - the file-size rule (item 6 and its acceptance): no file in `src/` or `ui/` is over 900
//!   lines, except the faithful MiniGrid/BabyAI ports, which are kept whole so that they read
//!   beside the Python they port;
//! - one home per crate (item 4): every package of the workspace has its crate roots in `src/`
//!   or `ui/` (so the rules here see them), and no source file is compiled into a crate from
//!   elsewhere by a `#[path]` attribute or an `include!` of Rust source: a crate shared by two
//!   others (the GUI, used by the binary and the web page) is a package of its own.
//!
//! Files that are still over the limit and wait for their split are listed in [`NOT_YET_SPLIT`].
//! That list can only shrink: a file over the limit that is not listed fails the test, and so
//! does a listed file that is now under the limit (or gone), so that the list stays honest.

use std::path::{Path, PathBuf};

/// The most lines a file in `src/` or `ui/` may have.
const MAX_LINES: usize = 900;

/// The folders the rules cover, relative to the repository's root: the library and the front
/// ends (the binary's package `ui/`, the GUI crate `ui/gui`, the web crate `ui/web`).
const TREES: &[&str] = &["src", "ui"];

/// The faithful ports of MiniGrid's BabyAI (paths from the repository's root), exempt from the
/// limit.
const PORTS: &[&str] = &["src/env/babyai/bot.rs", "src/env/babyai/levels.rs"];

/// Files over the limit that are still to be split (paths from the repository's root), with
/// what splits them. Remove an entry when its file is split; never add one.
const NOT_YET_SPLIT: &[(&str, &str)] = &[];

/// The repository's root (this test belongs to the library's package, at the root).
fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file of [`TREES`], as paths from the repository's root with `/` separators,
/// sorted, with its text.
fn sources() -> Vec<(String, String)> {
    let mut out = Vec::new();
    for tree in TREES {
        for f in rust_files(&repo().join(tree)) {
            let p = repo().join(tree).join(&f);
            let text = std::fs::read_to_string(&p)
                .unwrap_or_else(|e| panic!("{}: reading: {e}", p.display()));
            out.push((format!("{tree}/{f}"), text));
        }
    }
    out
}

/// Every `.rs` file below `dir`, as paths relative to it with `/` separators, sorted.
fn rust_files(dir: &Path) -> Vec<String> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let entries =
            std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: reading: {e}", dir.display()));
        for e in entries {
            let p = e
                .unwrap_or_else(|e| panic!("{}: reading: {e}", dir.display()))
                .path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(dir, &mut files);
    let mut rel: Vec<String> = files
        .iter()
        .map(|p| {
            let r = p.strip_prefix(dir).expect("a file below the folder walked");
            r.iter()
                .map(|c| c.to_string_lossy())
                .collect::<Vec<_>>()
                .join("/")
        })
        .collect();
    rel.sort();
    rel
}

/// What breaks the rule, given each file's line count: files over the limit that are neither
/// ports nor listed, listed files that are no longer over it, and exempt or listed files that
/// do not exist. Empty when the rule holds.
fn violations(
    files: &[(String, usize)],
    ports: &[&str],
    not_yet_split: &[(&str, &str)],
) -> Vec<String> {
    let lines = |f: &str| files.iter().find(|(p, _)| p == f).map(|&(_, n)| n);
    let mut out = Vec::new();
    for (f, n) in files {
        let listed = not_yet_split.iter().any(|(l, _)| l == f);
        if *n > MAX_LINES && !ports.contains(&f.as_str()) && !listed {
            out.push(format!(
                "{f} has {n} lines, over the limit of {MAX_LINES}: split it by concern"
            ));
        }
    }
    for (f, why) in not_yet_split {
        match lines(f) {
            None => out.push(format!(
                "{f} is listed in NOT_YET_SPLIT ({why}) but does not exist: remove the entry"
            )),
            Some(n) if n <= MAX_LINES => out.push(format!(
                "{f} has {n} lines, within the limit of {MAX_LINES}: remove it from NOT_YET_SPLIT ({why})"
            )),
            Some(_) => {}
        }
    }
    for f in ports {
        if lines(f).is_none() {
            out.push(format!(
                "{f} is exempt as a port but does not exist: update PORTS"
            ));
        }
    }
    out
}

#[test]
fn src_files_stay_within_900_lines_item6() {
    let files: Vec<(String, usize)> = sources()
        .into_iter()
        .map(|(f, text)| (f, text.lines().count()))
        .collect();
    for root in ["src/lib.rs", "ui/main.rs", "ui/gui/lib.rs"] {
        assert!(
            files.iter().any(|(f, _)| f == root),
            "the walk found the crate root {root}: {files:?}"
        );
    }
    let v = violations(&files, PORTS, NOT_YET_SPLIT);
    assert!(v.is_empty(), "the file-size rule:\n{}", v.join("\n"));
}

/// The checker itself: it reports a new long file, a listed file that shrank, and entries for
/// files that are gone, and accepts ports and listed files over the limit.
#[test]
fn layout_rule_reports_long_files_and_stale_entries_item6() {
    let f = |p: &str, n: usize| (p.to_string(), n);
    let files = [
        f("src/lib.rs", 20),
        f("src/a/port.rs", 5000),
        f("ui/a/long.rs", MAX_LINES + 1),
        f("src/a/edge.rs", MAX_LINES),
        f("src/a/listed.rs", 2000),
        f("src/a/shrunk.rs", 100),
    ];
    let v = violations(
        &files,
        &["src/a/port.rs", "src/a/gone_port.rs"],
        &[
            ("src/a/listed.rs", "x"),
            ("src/a/shrunk.rs", "y"),
            ("src/a/gone.rs", "z"),
        ],
    );
    assert_eq!(v.len(), 4, "{v:#?}");
    assert!(v[0].contains("ui/a/long.rs has 901 lines"), "{}", v[0]);
    assert!(v[1].contains("src/a/shrunk.rs has 100 lines") && v[1].contains("remove it"));
    assert!(v[2].contains("src/a/gone.rs") && v[2].contains("does not exist"));
    assert!(v[3].contains("src/a/gone_port.rs") && v[3].contains("PORTS"));
    assert!(violations(&files[..2], &["src/a/port.rs"], &[]).is_empty());
}

/// Source compiled into a crate from another file's folder: every `#[path = ...]` attribute
/// (outer or inner) and every `include!` of a `.rs` file, as `FILE:LINE: what`. Comments are
/// skipped; empty when the rule holds.
fn borrowed_sources(files: &[(String, String)]) -> Vec<String> {
    let mut out = Vec::new();
    for (f, text) in files {
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("").trim();
            let squeezed: String = code.chars().filter(|c| !c.is_whitespace()).collect();
            if squeezed.starts_with("#[path") || squeezed.starts_with("#![path") {
                out.push(format!(
                    "{f}:{}: a #[path] attribute ({code}): make the module a file of its own crate, or the shared code a crate of its own",
                    i + 1
                ));
            } else if squeezed.contains("include!(") && squeezed.contains(".rs\"") {
                out.push(format!(
                    "{f}:{}: an include! of Rust source ({code}): make the shared code a crate of its own",
                    i + 1
                ));
            }
        }
    }
    out
}

/// The package manifests of the workspace (the root's and its members'), each with the crate
/// roots its targets name (`[lib]`, `[[bin]]`, `[[test]]`, `[[bench]]` paths), from the
/// repository's root, normalised (`ui/../tests/cli.rs` is `tests/cli.rs`).
fn crate_roots() -> Vec<(String, Vec<String>)> {
    let read = |rel: &str| -> toml::Value {
        let p = repo().join(rel).join("Cargo.toml");
        let text =
            std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: reading: {e}", p.display()));
        toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    };
    let root = read(".");
    let members: Vec<String> = root["workspace"]["members"]
        .as_array()
        .expect("Cargo.toml: workspace.members is a list")
        .iter()
        .map(|m| m.as_str().expect("a member is a path").to_string())
        .collect();
    members
        .iter()
        .map(|m| {
            let manifest = read(m);
            let mut paths = Vec::new();
            if let Some(p) = manifest.get("lib").and_then(|l| l.get("path")) {
                paths.push(p.as_str().expect("lib.path is a string").to_string());
            }
            for kind in ["bin", "test", "bench"] {
                for t in manifest
                    .get(kind)
                    .and_then(|t| t.as_array())
                    .into_iter()
                    .flatten()
                {
                    if let Some(p) = t.get("path") {
                        paths.push(p.as_str().expect("a target path is a string").to_string());
                    }
                }
            }
            let normal = |p: &str| {
                let mut parts: Vec<&str> = Vec::new();
                for c in m.split('/').chain(p.split('/')) {
                    match c {
                        "." | "" => {}
                        ".." => {
                            parts.pop();
                        }
                        c => parts.push(c),
                    }
                }
                parts.join("/")
            };
            (
                m.clone(),
                paths.iter().map(|p| normal(p.as_str())).collect(),
            )
        })
        .collect()
}

/// One home per crate (item 4): no source file is borrowed by another crate through `#[path]`
/// or `include!` (the web page uses the GUI as the crate `lcsd-gui`), and every package's
/// library and binary roots lie in `src/` or `ui/`, where the rules look.
#[test]
fn no_crate_borrows_another_crates_files_item4() {
    let files = sources();
    let v = borrowed_sources(&files);
    assert!(v.is_empty(), "borrowed sources:\n{}", v.join("\n"));
    let packages = crate_roots();
    for want in [".", "ui", "ui/gui", "ui/web"] {
        assert!(
            packages.iter().any(|(m, _)| m == want),
            "the workspace has the package {want}: {packages:?}"
        );
    }
    for (m, roots) in &packages {
        for r in roots {
            assert!(
                repo().join(r).is_file(),
                "{m}/Cargo.toml names {r}, which does not exist"
            );
            let covered = TREES.iter().any(|t| r.starts_with(&format!("{t}/")))
                || r.starts_with("tests/")
                || r.starts_with("benches/");
            assert!(
                covered,
                "{m}/Cargo.toml: the crate root {r} is outside src/ and ui/ (and tests/, benches/)"
            );
        }
    }
    // The GUI is the web page's dependency, not its module.
    let (_, web) = packages.iter().find(|(m, _)| m == "ui/web").unwrap();
    assert_eq!(web, &["ui/web/src/lib.rs".to_string()]);
    let web: toml::Value =
        toml::from_str(&std::fs::read_to_string(repo().join("ui/web/Cargo.toml")).unwrap())
            .unwrap();
    let gui = &web["target"]["cfg(target_arch = \"wasm32\")"]["dependencies"]["lcsd-gui"];
    assert_eq!(
        gui["path"].as_str(),
        Some("../gui"),
        "ui/web/Cargo.toml depends on lcsd-gui"
    );
}

/// The checker of borrowed sources: it finds outer and inner `#[path]` attributes, spaced or
/// not, and `include!` of Rust source, and passes comments, other attributes and `include_str!`.
#[test]
fn borrowed_sources_checker_finds_path_and_include_item4() {
    let f = |p: &str, t: &str| (p.to_string(), t.to_string());
    let files = [
        f(
            "ui/web/src/lib.rs",
            "#[path = \"../../gui/app/mod.rs\"]\nmod app;\n",
        ),
        f(
            "src/a.rs",
            "//! no\n  # [ path = \"x.rs\" ]\nmod x;\n#![path = \"y\"]\n",
        ),
        f(
            "src/b.rs",
            "include!(\"gen.rs\");\nconst T: &str = include_str!(\"t.txt\");\n",
        ),
        f(
            "src/c.rs",
            "// #[path = \"old.rs\"] was here\n#[cfg(test)]\n/// see `#[path]`\nmod t;\n",
        ),
    ];
    let v = borrowed_sources(&files);
    assert_eq!(v.len(), 4, "{v:#?}");
    assert!(
        v[0].starts_with("ui/web/src/lib.rs:1: a #[path]"),
        "{}",
        v[0]
    );
    assert!(v[1].starts_with("src/a.rs:2: a #[path]"), "{}", v[1]);
    assert!(v[2].starts_with("src/a.rs:4: a #[path]"), "{}", v[2]);
    assert!(
        v[3].starts_with("src/b.rs:1: an include! of Rust source"),
        "{}",
        v[3]
    );
}
