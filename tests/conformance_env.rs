//! The environment alone against MiniGrid: every fixture record's start state is rebuilt and its
//! recorded actions are replayed through our env; descriptions, mission, max_steps, every reward,
//! pose, carried object and observation image (or their hash) must match.

use lcsd::env::babyai::replay::{check_record, RecordedActions};
use lcsd::env::babyai::snapshot::read_records;
use std::path::Path;

fn fixture_files() -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/snapshots");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with(".jsonl.gz"))
        .collect();
    v.sort();
    v
}

#[test]
fn recorded_actions_reproduce_minigrid() {
    let files = fixture_files();
    assert!(files.len() >= 6, "expected fixture files, found {files:?}");
    let mut total = 0;
    let mut failures = Vec::new();
    for f in &files {
        for r in read_records(f).unwrap() {
            total += 1;
            let mut src = RecordedActions::new(&r.record.actions);
            if let Err(d) = check_record(&r.record, &mut src) {
                failures.push(format!(
                    "{}:{} ({} seed {}): {d}",
                    f.display(),
                    r.line,
                    r.record.level,
                    r.record.seed
                ));
            }
        }
    }
    assert!(total >= 100, "only {total} records");
    assert!(
        failures.is_empty(),
        "{} of {total} records diverge; first: {:#?}",
        failures.len(),
        &failures[..failures.len().min(10)]
    );
}
