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

/// MiniGrid's records of the PutNext*Carrying levels (the agent starts carrying the object to
/// move; `tests/fixtures/make_putnext_carrying.py`). The `scripted` ones drop the carried object
/// next to the fixed one, which succeeds only if the move description tracks the carried object;
/// seven (two or more per level) drop on the first step, which does not succeed (`preCarrying` is
/// still None), then pick the object up and drop it again. Each record replays exactly from its start state, and
/// our generator with the record's seed gives the same start: mission, grid, carried object and
/// the observation `reset()` returned, which MiniGrid computed before the object was taken into
/// the agent's hands (the object on the floor, nothing carried).
#[test]
fn reference_records_replay_putnext_carrying_item12() {
    use lcsd::env::babyai::{generate, Level};
    use lcsd::env::grid::Action;
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/snapshots/PutNextCarrying.detailed.jsonl.gz");
    let records = read_records(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(records.len(), 36);
    let (mut scripted, mut drop_first) = (0, 0);
    for r in &records {
        let rec = &r.record;
        let what = format!("line {} ({} seed {})", r.line, rec.level, rec.seed);
        let ok = check_record(rec, &mut RecordedActions::new(&rec.actions))
            .unwrap_or_else(|d| panic!("{what}: {d}"));
        // Our generator, from the record's seed.
        let level = Level::from_name(&rec.level).unwrap();
        let mut env = generate(level, rec.seed).env;
        assert_eq!(env.mission, rec.mission, "{what}");
        let grid: Vec<u8> = rec
            .init
            .grid_enc
            .iter()
            .flatten()
            .flatten()
            .copied()
            .collect();
        assert_eq!(env.world.encode_grid(), grid, "{what}");
        let carried = env.world.carrying.map(|id| env.world.obj(id).encode());
        assert_eq!(carried, rec.init.carrying.as_ref().unwrap().enc, "{what}");
        let image =
            lcsd::env::babyai::snapshot::image_from_rec(rec.init.obs.image.as_ref().unwrap())
                .unwrap();
        assert_eq!(env.obs(), image, "{what}: reset observation");
        // The reset observation shows empty hands although the agent carries the object.
        assert_eq!(image[(3 * 7 + 6) * 3], 1, "{what}");
        assert_ne!(env.obs(), env.world.gen_obs(), "{what}");
        if rec.subset.as_deref() != Some("scripted") {
            continue;
        }
        scripted += 1;
        assert!(ok.success, "{what}");
        drop_first += usize::from(rec.actions[0] == Action::Drop.index());
        let mut last = None;
        for &a in &rec.actions {
            last = Some(env.step(Action::from_index(a).unwrap()));
        }
        let last = last.unwrap();
        assert!(last.terminated && last.reward > 0.0, "{what}: {last:?}");
    }
    assert_eq!((scripted, drop_first), (24, 7));
}
