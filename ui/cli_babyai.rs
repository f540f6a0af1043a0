//! `lcsd babyai ...`: replay snapshot records, write them, list levels.

use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use lcsd::env::babyai::replay::{check_record, BotSource, RecordedActions};
use lcsd::env::babyai::snapshot::{read_records, Located};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum Driver {
    /// Our expert bot chooses every action (checks the bot and the environment).
    Bot,
    /// The record's own actions are replayed (checks the environment, verifier and observations).
    Recorded,
}

#[derive(Subcommand)]
pub enum BabyaiCmd {
    /// Rebuild each record's start state, run our bot (or the recorded actions) and compare every
    /// recorded field; prints a per-level summary and the first divergence of each failing record.
    Replay {
        /// Snapshot files (.jsonl or .jsonl.gz).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Who chooses the actions.
        #[arg(long, value_enum, default_value = "bot")]
        actions: Driver,
        /// Print one JSON object per record instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(cmd: BabyaiCmd) -> Result<ExitCode> {
    match cmd {
        BabyaiCmd::Replay {
            files,
            actions,
            json,
        } => replay(&files, actions, json),
    }
}

struct Outcome {
    level: String,
    ok: bool,
    line: String,
}

fn check_one(r: &Located, driver: Driver) -> Outcome {
    let res = match driver {
        Driver::Recorded => check_record(&r.record, &mut RecordedActions::new(&r.record.actions)),
        Driver::Bot => check_record(&r.record, &mut BotSource::default()),
    };
    let (ok, line) = match res {
        Ok(_) => (true, String::new()),
        Err(d) => (
            false,
            format!(
                "{}:{}: {} seed {}: {d}",
                r.path.display(),
                r.line,
                r.record.level,
                r.record.seed
            ),
        ),
    };
    Outcome {
        level: r.record.level.clone(),
        ok,
        line,
    }
}

pub fn replay(files: &[PathBuf], driver: Driver, json: bool) -> Result<ExitCode> {
    let mut records = Vec::new();
    for f in files {
        let rs = read_records(f).with_context(|| "reading snapshot records".to_string())?;
        records.extend(rs);
    }
    if records.is_empty() {
        anyhow::bail!("no records in {} file(s)", files.len());
    }
    let outcomes: Vec<Outcome> = records.par_iter().map(|r| check_one(r, driver)).collect();
    let mut per_level: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for o in &outcomes {
        let e = per_level.entry(&o.level).or_default();
        e.0 += 1;
        e.1 += o.ok as usize;
    }
    if json {
        for (r, o) in records.iter().zip(&outcomes) {
            let v = serde_json::json!({
                "file": r.path.display().to_string(), "line": r.line, "level": r.record.level,
                "seed": r.record.seed, "ok": o.ok, "divergence": (!o.ok).then_some(&o.line),
            });
            println!("{v}");
        }
    } else {
        for o in outcomes.iter().filter(|o| !o.ok) {
            println!("MISMATCH {}", o.line);
        }
        println!(
            "{:<24} {:>8} {:>8} {:>8}   (actions: {})",
            "level",
            "records",
            "pass",
            "fail",
            match driver {
                Driver::Bot => "our bot",
                Driver::Recorded => "recorded",
            }
        );
        for (level, (n, ok)) in &per_level {
            println!("{level:<24} {n:>8} {ok:>8} {:>8}", n - ok);
        }
    }
    let failed = outcomes.iter().filter(|o| !o.ok).count();
    if failed > 0 {
        eprintln!("{failed} of {} records diverge", outcomes.len());
        Ok(ExitCode::from(1))
    } else {
        if !json {
            println!("all {} records match", outcomes.len());
        }
        Ok(ExitCode::SUCCESS)
    }
}
