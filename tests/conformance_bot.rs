//! Our expert bot against MiniGrid's: from every fixture record's start state our bot must take
//! exactly the recorded actions (and, in detailed records, reproduce every step's state, verifier
//! status and subgoal stack). The compact fixtures hold 1000 consecutive seeds per level.

use lcsd::env::babyai::bot::solve;
use lcsd::env::babyai::replay::{check_record, BotSource};
use lcsd::env::babyai::snapshot::read_records;
use lcsd::env::babyai::{generate, Level};
use rayon::prelude::*;
use std::path::Path;

fn check_file(name: &str) -> usize {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/snapshots")
        .join(name);
    let records = read_records(&path).unwrap_or_else(|e| panic!("{e}"));
    let failures: Vec<String> = records
        .par_iter()
        .filter_map(|r| {
            check_record(&r.record, &mut BotSource::default())
                .err()
                .map(|d| format!("{}:{} seed {}: {d}", name, r.line, r.record.seed))
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} records diverge: {:#?}",
        failures.len(),
        records.len(),
        &failures[..failures.len().min(5)]
    );
    records.len()
}

macro_rules! compact_tests {
    ($($name:ident => $short:literal),* $(,)?) => {$(
        mod $name {
            #[test]
            fn compact_1000_seeds_match_minigrid_bot() {
                assert_eq!(super::check_file(concat!($short, ".compact.jsonl.gz")), 1000);
            }
        }
    )*};
}

macro_rules! detailed_tests {
    ($($name:ident => $short:literal),* $(,)?) => {$(
        mod $name {
            #[test]
            fn detailed_records_match_step_by_step() {
                assert!(super::check_file(concat!($short, ".detailed.jsonl.gz")) >= 10);
            }
        }
    )*};
}

compact_tests! {
    gotoobj => "GoToObj",
    gotolocal => "GoToLocal",
    goto => "GoTo",
    pickup => "Pickup",
    pickuploc => "PickupLoc",
    putnextlocal => "PutNextLocal",
    open => "Open",
    unlock => "Unlock",
    gotoseq => "GoToSeq",
    synthseq => "SynthSeq",
    bosslevel => "BossLevel",
    minibosslevel => "MiniBossLevel",
}

mod detailed {
    use super::check_file;
    detailed_tests! {
        gotolocal => "GoToLocal",
        putnextlocal => "PutNextLocal",
        pickup => "Pickup",
        gotoseq => "GoToSeq",
        synthseq => "SynthSeq",
        bosslevel => "BossLevel",
    }
}

/// The bot solves 1000 consecutive seeds of every level issue 2 lists on which MiniGrid's own bot
/// does. On `Unlock` and `MiniBossLevel` MiniGrid's bot fails on a few seeds (it loops forever in
/// `replan` when the only matching key lies behind the locked door; it is truncated or trips an
/// assertion on MiniBossLevel seeds 526 and 797): the compact fixtures record those outcomes and
/// `compact_1000_seeds_match_minigrid_bot` checks that ours fails at the same step the same way.
#[test]
fn bot_solves_1000_consecutive_seeds_of_every_listed_level() {
    let levels = [
        "GoToObj",
        "GoToLocal",
        "GoTo",
        "Pickup",
        "PickupLoc",
        "PutNextLocal",
        "Open",
        "GoToSeq",
        "SynthSeq",
        "BossLevel",
    ];
    for name in levels {
        let level = Level::from_name(name).unwrap();
        let failed: Vec<(u64, String)> = (0..1000u64)
            .into_par_iter()
            .filter_map(|seed| {
                let mut env = generate(level, seed).env;
                match solve(&mut env) {
                    Ok(run) if run.success => None,
                    Ok(run) => Some((seed, format!("not solved in {} steps", run.actions.len()))),
                    Err(e) => Some((seed, e.to_string())),
                }
            })
            .collect();
        assert!(
            failed.is_empty(),
            "{name}: {} seeds failed: {:?}",
            failed.len(),
            &failed[..failed.len().min(5)]
        );
    }
}

/// Where MiniGrid's bot fails, ours fails at the same step and in the same way.
#[test]
fn reference_bot_failures_are_reproduced() {
    let mut seen = std::collections::BTreeMap::new();
    for name in ["Unlock.compact.jsonl.gz", "MiniBossLevel.compact.jsonl.gz"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/snapshots")
            .join(name);
        for r in read_records(&path).unwrap_or_else(|e| panic!("{e}")) {
            if r.record.outcome != "success" {
                *seen.entry(r.record.outcome.clone()).or_insert(0) += 1;
            }
        }
    }
    // Both kinds of failure are present, so the replay of them above is exercised.
    assert!(seen.get("bot_hang").copied().unwrap_or(0) >= 10, "{seen:?}");
    assert!(
        seen.contains_key("bot_exception:AssertionError"),
        "{seen:?}"
    );
    assert!(seen.contains_key("truncated"), "{seen:?}");
}

/// The three PutNext levels whose agent starts carrying the object to move. MiniGrid's
/// `PutNext.reset` takes that object out of its cell into the agent's hands after the verifier was
/// reset, so the move description still tracks it (at the cell it was taken from, until a drop).
const PUTNEXT_CARRYING: [&str; 3] = [
    "PutNextS5N2Carrying",
    "PutNextS6N3Carrying",
    "PutNextS7N4Carrying",
];

/// Our own records of the PutNext*Carrying levels (detailed and compact, written to a file and
/// read back) replay exactly, with our bot and with the recorded actions. They used to fail at
/// "step 0: instr desc #0 matches: expected [[x, y]], got []": the replay rebuilt the carried
/// object in the agent's hands without ever putting it where the descriptions had matched it.
#[test]
fn own_records_replay_exactly_putnext_carrying_item12() {
    use lcsd::env::babyai::record::record_episode;
    use lcsd::env::babyai::replay::RecordedActions;
    use lcsd::env::babyai::snapshot::write_records;
    let dir = tempfile::tempdir().unwrap();
    for name in PUTNEXT_CARRYING {
        let level = Level::from_name(name).unwrap();
        for detailed in [true, false] {
            let records: Vec<_> = (0..12u64)
                .map(|seed| record_episode(level, seed, detailed))
                .collect();
            let path = dir.path().join(format!("{name}.{detailed}.jsonl.gz"));
            write_records(&path, &records).unwrap();
            let back = read_records(&path).unwrap();
            assert_eq!(back.len(), records.len());
            for r in &back {
                let rec = &r.record;
                let what = format!("{name} seed {} (detailed {detailed})", rec.seed);
                // The move description matched the carried object in the cell it left empty.
                let carried = rec.init.carrying.as_ref().expect(&what);
                let lcsd::env::babyai::snapshot::InstrRec::Putnext { mv, .. } = &rec.instr else {
                    panic!("{what}: not a putnext instruction");
                };
                let objs = mv.match_objs.as_ref().unwrap();
                let cells = mv.matches.as_ref().unwrap();
                let k = objs
                    .iter()
                    .position(|(t, c)| *t == carried.typ && *c == carried.color)
                    .expect(&what);
                let [x, y] = cells[k];
                assert_eq!(
                    rec.init.grid_enc[x as usize][y as usize],
                    [1, 0, 0],
                    "{what}"
                );
                check_record(rec, &mut BotSource::default())
                    .unwrap_or_else(|d| panic!("{what}, our bot: {d}"));
                check_record(rec, &mut RecordedActions::new(&rec.actions))
                    .unwrap_or_else(|d| panic!("{what}, recorded actions: {d}"));
                // As MiniGrid's bot (its docstring: "unable to solve the bonus PutNextCarrying
                // configurations"), ours explores until nothing is left and gives up.
                assert_eq!(rec.outcome, "bot_exception:AssertionError", "{what}");
            }
        }
    }
}

/// MiniGrid's own bot-protocol records of the PutNext*Carrying levels (the `bot` subset of
/// `PutNextCarrying.detailed.jsonl.gz`): our bot takes the same actions with the same subgoal stack
/// at every step and fails at the same step with the same exception, and our own record of the
/// seed is the same record.
#[test]
fn reference_bot_records_replay_putnext_carrying_item12() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/snapshots/PutNextCarrying.detailed.jsonl.gz");
    let records = read_records(&path).unwrap_or_else(|e| panic!("{e}"));
    let mut per_level = std::collections::BTreeMap::new();
    for r in records
        .iter()
        .filter(|r| r.record.subset.as_deref() == Some("bot"))
    {
        let rec = &r.record;
        assert!(rec.init.carrying.is_some(), "line {}", r.line);
        assert_eq!(
            rec.outcome, "bot_exception:AssertionError",
            "line {}",
            r.line
        );
        check_record(rec, &mut BotSource::default())
            .unwrap_or_else(|d| panic!("line {} ({} seed {}): {d}", r.line, rec.level, rec.seed));
        // Our generator, bot and record writer give the same record, field for field (its
        // reset image included: the object still on the floor), apart from the informational
        // `subset` and the exception's message.
        let level = Level::from_name(&rec.level).unwrap();
        let mut ours = lcsd::env::babyai::record::record_episode(level, rec.seed, true);
        ours.subset = rec.subset.clone();
        assert!(ours.bot_exception_message.is_some());
        ours.bot_exception_message = rec.bot_exception_message.clone();
        assert_eq!(&ours, rec, "line {}", r.line);
        *per_level.entry(rec.level.clone()).or_insert(0) += 1;
    }
    for name in PUTNEXT_CARRYING {
        let n = per_level.get(&format!("BabyAI-{name}-v0")).copied();
        assert!(n >= Some(3), "{name}: {n:?} bot records in {per_level:?}");
    }
}

/// PickupDist's colour-only descriptions ("pick up a grey object"): in MiniGrid walls are grey
/// objects, so such a description also matches every wall; the article is "a" and the recorded
/// `matches` list the walls. Our own records of seeds 0..199 replay exactly and equal MiniGrid's
/// (`PickupDist.compact.jsonl.gz`, made by `tools/make_fixtures.py`) field for field, apart from
/// the informational `subset`; MiniGrid's replay with our bot. Our records used to say "a grey
/// object" while their replay computed "the grey object".
#[test]
fn own_and_reference_records_replay_pickupdist_walls_item12() {
    use lcsd::env::babyai::record::record_episode;
    use lcsd::env::babyai::replay::RecordedActions;
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/snapshots/PickupDist.compact.jsonl.gz");
    let reference = read_records(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(reference.len(), 200);
    let level = Level::from_name("PickupDist").unwrap();
    let mut walls = 0;
    for r in &reference {
        let theirs = &r.record;
        let what = format!("PickupDist seed {}", theirs.seed);
        check_record(theirs, &mut BotSource::default())
            .unwrap_or_else(|d| panic!("{what}, MiniGrid's record, our bot: {d}"));
        for detailed in [false, true] {
            let ours = record_episode(level, theirs.seed, detailed);
            check_record(&ours, &mut BotSource::default())
                .unwrap_or_else(|d| panic!("{what}, our record, our bot: {d}"));
            check_record(&ours, &mut RecordedActions::new(&ours.actions))
                .unwrap_or_else(|d| panic!("{what}, our record, recorded actions: {d}"));
            if !detailed {
                let mut ours = ours;
                ours.subset = theirs.subset.clone();
                ours.bot_exception_message = None;
                assert_eq!(&ours, theirs, "{what}");
            }
        }
        let lcsd::env::babyai::snapshot::InstrRec::Pickup { desc } = &theirs.instr else {
            panic!("{what}: {:?}", theirs.instr);
        };
        if desc
            .match_objs
            .as_ref()
            .unwrap()
            .iter()
            .any(|(t, _)| t == "wall")
        {
            walls += 1;
            assert!(
                theirs.mission.starts_with("pick up a grey object"),
                "{what}"
            );
        }
    }
    // Seeds whose description matches the walls ("a grey object"): 14 of the 200.
    assert_eq!(walls, 14);
}
