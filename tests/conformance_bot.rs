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
