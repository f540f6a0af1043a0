//! `lcsd babyai ...`: replay snapshot records, write them, list levels.

use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use lcsd::env::babyai::record::record_episode;
use lcsd::env::babyai::replay::{check_record, BotSource, RecordedActions};
use lcsd::env::babyai::snapshot::{read_records, write_records, Located};
use lcsd::env::babyai::Level;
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
    /// Generate a level with our generator, run our bot, and write the episode as a snapshot
    /// record (detailed by default).
    Snapshot {
        /// Level name (`GoToSeq` or `BabyAI-GoToSeq-v0`; see `lcsd babyai levels`).
        #[arg(long, value_parser = super::level_arg)]
        level: Level,
        /// Level seed (as `env.reset(seed=...)`).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of consecutive seeds to record.
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// Write compact records (actions, final state and an observation hash).
        #[arg(long)]
        compact: bool,
        /// Output file (.jsonl, or .jsonl.gz for gzip); default LEVEL-SEED.jsonl.
        #[arg(long, short)]
        out: Option<PathBuf>,
    },
    /// List the BabyAI levels.
    Levels,
}

pub fn run(cmd: BabyaiCmd) -> Result<ExitCode> {
    match cmd {
        BabyaiCmd::Replay {
            files,
            actions,
            json,
        } => replay(&files, actions, json),
        BabyaiCmd::Snapshot {
            level,
            seed,
            count,
            compact,
            out,
        } => snapshot(level, seed, count, compact, out),
        BabyaiCmd::Levels => {
            println!(
                "{:<32} {:<20} {:>6} {:>10}",
                "gym id", "short", "grid", "rooms"
            );
            for l in Level::ALL {
                let lay = l.layout();
                println!(
                    "{:<32} {:<20} {:>6} {:>10}",
                    l.gym_id(),
                    l.short_name(),
                    format!("{}x{}", lay.width(), lay.height()),
                    format!("{}x{} of {}", lay.num_cols, lay.num_rows, lay.room_size)
                );
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn snapshot(
    level: Level,
    seed: u64,
    count: u64,
    compact: bool,
    out: Option<PathBuf>,
) -> Result<ExitCode> {
    let out = out.unwrap_or_else(|| {
        PathBuf::from(format!(
            "{}-{seed}{}.jsonl",
            level.short_name(),
            if compact { ".compact" } else { "" }
        ))
    });
    let records: Vec<_> = (seed..seed + count)
        .into_par_iter()
        .map(|s| record_episode(level, s, !compact))
        .collect();
    // What a killed `snapshot` left beside the output goes first.
    lcsd::tmpfile::sweep_stale(lcsd::tmpfile::parent(&out));
    write_records(&out, &records).with_context(|| format!("writing {}", out.display()))?;
    let ok = records.iter().filter(|r| r.outcome == "success").count();
    println!(
        "wrote {} {} record(s) of {} (seeds {seed}..{}) to {}; bot success {ok}/{}",
        records.len(),
        if compact { "compact" } else { "detailed" },
        level.gym_id(),
        seed + count,
        out.display(),
        records.len()
    );
    if let Some(r) = records.first() {
        println!("first mission: {}", r.mission);
    }
    Ok(ExitCode::SUCCESS)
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
        Err(d) if d.field == "record" => (
            false,
            format!(
                "INVALID {}:{}: {} seed {}: {}",
                r.path.display(),
                r.line,
                r.record.level,
                r.record.seed,
                d.got
            ),
        ),
        Err(d) => (
            false,
            format!(
                "MISMATCH {}:{}: {} seed {}: {d}",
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
            println!("{}", o.line);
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
