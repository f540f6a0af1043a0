//! The file-size rule of issue 11 (item 6 and its acceptance), checked on the source itself: no
//! file in `src/` is over 900 lines, except the faithful MiniGrid/BabyAI ports, which are kept
//! whole so that they read beside the Python they port.
//!
//! Files that are still over the limit and wait for their split are listed in [`NOT_YET_SPLIT`].
//! That list can only shrink: a file over the limit that is not listed fails the test, and so
//! does a listed file that is now under the limit (or gone), so that the list stays honest.

use std::path::{Path, PathBuf};

/// The most lines a file in `src/` may have.
const MAX_LINES: usize = 900;

/// The faithful ports of MiniGrid's BabyAI (paths under `src/`), exempt from the limit.
const PORTS: &[&str] = &["env/babyai/bot.rs", "env/babyai/levels.rs"];

/// Files over the limit that are still to be split (paths under `src/`), with what splits them.
/// Remove an entry when its file is split; never add one.
const NOT_YET_SPLIT: &[(&str, &str)] = &[];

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
                "src/{f} has {n} lines, over the limit of {MAX_LINES}: split it by concern"
            ));
        }
    }
    for (f, why) in not_yet_split {
        match lines(f) {
            None => out.push(format!(
                "src/{f} is listed in NOT_YET_SPLIT ({why}) but does not exist: remove the entry"
            )),
            Some(n) if n <= MAX_LINES => out.push(format!(
                "src/{f} has {n} lines, within the limit of {MAX_LINES}: remove it from NOT_YET_SPLIT ({why})"
            )),
            Some(_) => {}
        }
    }
    for f in ports {
        if lines(f).is_none() {
            out.push(format!(
                "src/{f} is exempt as a port but does not exist: update PORTS"
            ));
        }
    }
    out
}

#[test]
fn src_files_stay_within_900_lines_item6() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let files: Vec<(String, usize)> = rust_files(&src)
        .into_iter()
        .map(|f| {
            let p = src.join(&f);
            let text = std::fs::read_to_string(&p)
                .unwrap_or_else(|e| panic!("{}: reading: {e}", p.display()));
            let n = text.lines().count();
            (f, n)
        })
        .collect();
    assert!(
        files.iter().any(|(f, _)| f == "lib.rs"),
        "the walk found the crate root: {files:?}"
    );
    let v = violations(&files, PORTS, NOT_YET_SPLIT);
    assert!(v.is_empty(), "the file-size rule:\n{}", v.join("\n"));
}

/// The checker itself: it reports a new long file, a listed file that shrank, and entries for
/// files that are gone, and accepts ports and listed files over the limit.
#[test]
fn layout_rule_reports_long_files_and_stale_entries_item6() {
    let f = |p: &str, n: usize| (p.to_string(), n);
    let files = [
        f("lib.rs", 20),
        f("a/port.rs", 5000),
        f("a/long.rs", MAX_LINES + 1),
        f("a/edge.rs", MAX_LINES),
        f("a/listed.rs", 2000),
        f("a/shrunk.rs", 100),
    ];
    let v = violations(
        &files,
        &["a/port.rs", "a/gone_port.rs"],
        &[
            ("a/listed.rs", "x"),
            ("a/shrunk.rs", "y"),
            ("a/gone.rs", "z"),
        ],
    );
    assert_eq!(v.len(), 4, "{v:#?}");
    assert!(v[0].contains("src/a/long.rs has 901 lines"), "{}", v[0]);
    assert!(v[1].contains("src/a/shrunk.rs has 100 lines") && v[1].contains("remove it"));
    assert!(v[2].contains("src/a/gone.rs") && v[2].contains("does not exist"));
    assert!(v[3].contains("src/a/gone_port.rs") && v[3].contains("PORTS"));
    assert!(violations(&files[..2], &["a/port.rs"], &[]).is_empty());
}
