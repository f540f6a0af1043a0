//! `lcsd eval` (rollouts on held-out level seeds) and `lcsd stats` (skill statistics and
//! language retrieval of a checkpoint on a dataset, or of a finished evaluation).

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lcsd::checkpoint::Checkpoint;
use lcsd::env::babyai::Level;
use lcsd::eval::{
    dataset_report, evaluate_samplers, parse_sampler, read_summary, sampler_slug, skill_stats,
    CodebookStats, EvalOptions, EvalSummary, Rephrase, SkillWordMap, StopWords, EPISODES_FILE,
    SUMMARY_FILE,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
#[command(
    after_help = "Level seeds: episode i uses seed 1000000000 + SEED * 1000000 + i (the range \
[1e9, 2e9) dataset manifests reserve for evaluation), or FIRST_SEED + i; seeds the checkpoint was \
trained on are refused. Results are the same for any --threads. Several samplers (--sampler \
ddpm,ddim:10) roll out the same level seeds with the same noise seeds, one after the other. \
Success is reported under two step caps from the same rollouts: the level's own limit and \
LISA's, 2 x the longest demonstration of the checkpoint's training data (found through \
checkpoint.json, or given with --lisa-cap N); an episode counts under LISA's cap only if it \
succeeded within min(level limit, cap) steps. --rephrase FILE replaces words or phrases of each \
instruction before the policy sees it (lines `pick up => grab`, `#` comments; whole words, \
case-insensitive, longest first) while the level's mission still judges success. With --out \
DIR: DIR/episodes.jsonl (seed, instruction, rephrased instruction, success, steps, return, the \
skill and action of every step) and DIR/summary.json; with several samplers, one folder per \
sampler (DIR/ddpm-50, DIR/ddim-10)."
)]
pub struct EvalArgs {
    /// Run folder (from `lcsd train`) or its ckpt/ folder.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Level (short name or gym id); default: the level of the checkpoint's training data.
    #[arg(long, value_parser = super::level_arg)]
    pub level: Option<Level>,
    /// Number of episodes (per sampler).
    #[arg(long, default_value_t = 100, value_parser = lcsd::limits::parse_episodes_usize)]
    pub episodes: usize,
    /// Evaluation seed S: picks the level seeds and the diffusion noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Level seed of the first episode (instead of 1e9 + S * 1e6).
    #[arg(long)]
    pub first_seed: Option<u64>,
    /// Samplers, comma-separated or repeated: ddpm (the model's T steps), ddim, ddim:STEPS or
    /// ddim:STEPS:ETA; default: the checkpoint's (DDIM-10). Not for a Decision-Transformer
    /// checkpoint, which takes the most likely action ("argmax (DT)").
    #[arg(long, value_delimiter = ',')]
    pub sampler: Vec<String>,
    /// LISA's step cap in steps (default: 2 x the longest demonstration of the checkpoint's
    /// training data, when that dataset is found).
    #[arg(long)]
    pub lisa_cap: Option<u32>,
    /// Rephrase table: lines `WORDS => REPLACEMENT` applied to each instruction the policy sees.
    #[arg(long)]
    pub rephrase: Option<PathBuf>,
    /// Write episodes.jsonl and summary.json into this folder (one subfolder per sampler when
    /// there are several).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0, value_parser = lcsd::limits::parse_threads)]
    pub threads: usize,
    /// Stop words of the skill-word map, comma-separated; default: the, a, to (+ go for GoToSeq).
    #[arg(long)]
    pub stop_words: Option<String>,
    /// Print the summary as JSON on stdout instead of text (an array with several samplers).
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
#[command(
    after_help = "With --data: the skill encoder's choices on every demonstration of the \
dataset (codebook usage, collapse verdict, LISA's skill-word map and its plug-in MI) and, for \
methods with a skill decoder, language reconstruction: MSE and cosine to the instruction \
embedding and top-1/top-5 retrieval of the true instruction among the dataset's distinct \
instructions. With --eval: the codebook usage and skill-word map of a finished `lcsd eval --out` \
(recomputed, e.g. with other --stop-words). Figures a method cannot have are reported as not \
applicable."
)]
pub struct StatsArgs {
    /// Run folder or its ckpt/ folder (with --data).
    #[arg(long, requires = "data")]
    pub checkpoint: Option<PathBuf>,
    /// Dataset directory to analyse (no rollouts).
    #[arg(long, requires = "checkpoint", conflicts_with = "eval")]
    pub data: Option<PathBuf>,
    /// An evaluation's output folder (or its summary.json).
    #[arg(long)]
    pub eval: Option<PathBuf>,
    /// Stop words of the skill-word map, comma-separated; default: the, a, to (+ go for GoToSeq).
    #[arg(long)]
    pub stop_words: Option<String>,
    /// Also write the JSON report to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the report as JSON on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

fn progress_bar() -> ProgressBar {
    // indicatif draws to stderr and hides itself when stderr is not a terminal.
    let pb = ProgressBar::new(0);
    pb.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {per_sec}  ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

fn pct(x: f64) -> String {
    format!("{:.1}%", 100.0 * x)
}

fn print_codebook(cs: &CodebookStats) {
    println!("  codebook: {}", cs.verdict);
    if cs.total > 0 {
        let usage: Vec<String> = cs
            .counts
            .iter()
            .enumerate()
            .map(|(k, c)| format!("{k}:{c}"))
            .collect();
        println!(
            "    {} selections, {}/{} codes used, perplexity {:.2}, dead codes {:?}",
            cs.total,
            cs.used,
            cs.num_codes(),
            cs.perplexity,
            cs.dead
        );
        println!("    usage {}", usage.join(" "));
    }
}

fn print_map(map: &SkillWordMap, mi: f64, stop: &[String]) {
    if map.is_empty() {
        println!("  skill-word map: empty (no selections or only stop words)");
        return;
    }
    println!(
        "  skill-word MI {mi:.3} bits over {} words (stop words: {})",
        map.words.len(),
        if stop.is_empty() {
            "none".to_string()
        } else {
            stop.join(", ")
        }
    );
    let mut codes: Vec<(usize, u64)> = map
        .counts
        .iter()
        .enumerate()
        .map(|(k, r)| (k, r.iter().sum::<u64>()))
        .filter(|&(_, s)| s > 0)
        .collect();
    codes.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    for (k, _) in codes.into_iter().take(8) {
        let words: Vec<String> = map
            .top_words(k, 4)
            .into_iter()
            .map(|(w, f)| format!("{w} {:.0}%", 100.0 * f))
            .collect();
        println!("    code {k:>3}: {}", words.join(", "));
    }
}

pub fn eval(a: EvalArgs) -> Result<ExitCode> {
    let level = a.level;
    let rephrase = a.rephrase.as_deref().map(Rephrase::load).transpose()?;
    let ck = Checkpoint::open(&a.checkpoint)?;
    if ck.config().method.uses_dt() && !a.sampler.is_empty() {
        bail!(
            "--sampler: {} is a Decision-Transformer policy, which takes the most likely action ({}): no diffusion sampler applies; leave --sampler out",
            ck.config().method,
            lcsd::eval::sampler::DT_ACTION_CHOICE
        );
    }
    let samplers = a
        .sampler
        .iter()
        .map(|s| parse_sampler(s, ck.config().diffusion_steps))
        .collect::<Result<Vec<_>, _>>()
        .context("--sampler")?;
    let opts = EvalOptions {
        checkpoint: a.checkpoint.clone(),
        level,
        episodes: a.episodes,
        seed: a.seed,
        first_seed: a.first_seed,
        sampler: None,
        threads: a.threads,
        stop_words: a.stop_words.as_deref().map(StopWords::parse),
        out: a.out.clone(),
        lisa_cap: a.lisa_cap,
        rephrase,
    };
    let pb = progress_bar();
    let n_samplers = samplers.len().max(1);
    let all = evaluate_samplers(&ck, &opts, &samplers, &mut |i, done, total| {
        let total_all = (total * n_samplers) as u64;
        if pb.length() != Some(total_all) {
            pb.set_length(total_all);
        }
        pb.set_position((i * total + done) as u64);
    })?;
    pb.finish_and_clear();
    if a.json {
        let json = if all.len() == 1 {
            serde_json::to_string_pretty(&all[0])?
        } else {
            serde_json::to_string_pretty(&all)?
        };
        println!("{json}");
        return Ok(ExitCode::SUCCESS);
    }
    let s0 = &all[0];
    println!(
        "eval: {} checkpoint {} (iteration {}, trained on {}) on {}",
        s0.method, s0.checkpoint, s0.train_iteration, s0.trained_level, s0.level
    );
    match (&s0.lisa_cap, &s0.lisa_cap_missing) {
        (Some(c), _) => println!("  LISA's step cap: {} steps ({})", c.steps, c.note),
        (None, Some(why)) => println!("  LISA's step cap: not reported: {why}"),
        (None, None) => {}
    }
    if let (Some(r), Some(n)) = (&s0.rephrase, s0.rephrased_episodes) {
        println!(
            "  rephrased: {} rules from {}; {n} of {} instructions changed",
            r.rules.len(),
            r.file,
            s0.episodes
        );
    }
    for s in &all {
        print_summary(s);
        if let Some(out) = &a.out {
            let dir = if all.len() == 1 {
                out.clone()
            } else {
                out.join(sampler_slug(&s.sampler, ck.config().diffusion_steps))
            };
            println!(
                "  wrote {} and {}",
                dir.join(EPISODES_FILE).display(),
                dir.join(SUMMARY_FILE).display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn print_summary(s: &EvalSummary) {
    println!(
        "{}: {} episodes on level seeds {}..={} (seed {}), {} threads: {:.1} s ({:.1} episodes/s, {:.0} steps/s)",
        s.sampler_name,
        s.episodes,
        s.first_seed,
        s.first_seed + s.episodes as u64 - 1,
        s.seed,
        s.threads,
        s.elapsed_s,
        s.episodes_per_s,
        s.steps_per_s
    );
    for c in &s.caps {
        let what = match c.steps {
            None => "the level's step limit".to_string(),
            Some(n) => format!("LISA's cap ({n} steps)"),
        };
        println!(
            "  success under {what}: {} ({}/{}), 95% Wilson interval [{}, {}]{}",
            pct(c.success_rate),
            c.successes,
            c.episodes,
            pct(c.ci95[0]),
            pct(c.ci95[1]),
            c.mean_steps_success
                .map(|m| format!(", {m:.1} steps per success"))
                .unwrap_or_default()
        );
    }
    println!(
        "  outcomes: {} success, {} failure (mission failed), {} truncated (step limit)",
        s.outcomes.success, s.outcomes.failure, s.outcomes.truncated
    );
    println!(
        "  mean return {:.3}, mean length {:.1} steps{}",
        s.mean_return,
        s.mean_steps,
        s.mean_steps_success
            .map(|m| format!(" ({m:.1} for successes)"))
            .unwrap_or_default()
    );
    if let Some(cs) = &s.codebook {
        print_codebook(cs);
    }
    if let (Some(map), Some(mi)) = (&s.skill_word_map, s.skill_word_mi_bits) {
        print_map(map, mi, &s.stop_words);
    }
    if let Some(na) = &s.not_applicable {
        println!("  not applicable: {na}");
    }
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    lcsd::tmpfile::write_atomic(path, &serde_json::to_vec_pretty(v)?)?;
    Ok(())
}

pub fn stats(a: StatsArgs) -> Result<ExitCode> {
    // An unwritable --out fails now, not after the analysis.
    if let Some(out) = &a.out {
        lcsd::tmpfile::check_writable_file(out)?;
    }
    let stop = a.stop_words.as_deref().map(StopWords::parse);
    let (json, text): (serde_json::Value, Box<dyn Fn()>) = match (&a.data, &a.eval) {
        (Some(data), None) => {
            let ck = a
                .checkpoint
                .as_ref()
                .expect("clap: --data requires --checkpoint");
            let r = dataset_report(ck, data, stop)?;
            let json = serde_json::to_value(&r)?;
            let show = move || {
                println!(
                    "stats: {} checkpoint {} (iteration {}) on {} ({}, {} episodes, {} steps, {} distinct instructions{})",
                    r.method,
                    r.checkpoint,
                    r.train_iteration,
                    r.data,
                    r.level,
                    r.episodes,
                    r.steps,
                    r.instructions,
                    if r.training_data { "; the checkpoint's training data" } else { "" }
                );
                if let Some(cs) = &r.codebook {
                    print_codebook(cs);
                }
                if let (Some(map), Some(mi)) = (&r.skill_word_map, r.skill_word_mi_bits) {
                    print_map(map, mi, &r.stop_words);
                }
                if let Some(q) = &r.retrieval {
                    println!(
                        "  language reconstruction over {} episodes: MSE {:.5}, cosine {:.3}, retrieval top-1 {}, top-5 {} (among {} instructions)",
                        q.n,
                        q.mse,
                        q.cosine,
                        pct(q.top1),
                        pct(q.top5),
                        r.instructions
                    );
                }
                for na in &r.not_applicable {
                    println!("  not applicable: {na}");
                }
            };
            (json, Box::new(show))
        }
        (None, Some(eval)) => {
            let path = if eval.is_dir() {
                eval.join(SUMMARY_FILE)
            } else {
                eval.clone()
            };
            let s = read_summary(&path)?;
            if s.records.is_empty() {
                bail!(
                    "{}: no {EPISODES_FILE} beside it: the skill statistics need the episodes",
                    path.display()
                );
            }
            let stop = stop.unwrap_or_else(|| StopWords::for_level(s.level));
            let stop_list: Vec<String> = stop.words().map(String::from).collect();
            match &s.codebook {
                Some(cb) => {
                    let (cs, map) =
                        skill_stats(&s.records, cb.num_codes(), &stop).with_context(|| {
                            path.with_file_name(EPISODES_FILE).display().to_string()
                        })?;
                    let mi = map.mutual_information_bits();
                    let json = serde_json::json!({
                        "eval": path.display().to_string(),
                        "method": s.method,
                        "level": s.level,
                        "episodes": s.records.len(),
                        "codebook": cs,
                        "skill_word_mi_bits": mi,
                        "skill_word_map": map,
                        "stop_words": stop_list,
                    });
                    let head = format!(
                        "stats: evaluation {} ({} on {}, {} episodes)",
                        path.display(),
                        s.method,
                        s.level,
                        s.records.len()
                    );
                    let show = move || {
                        println!("{head}");
                        print_codebook(&cs);
                        print_map(&map, mi, &stop_list);
                    };
                    (json, Box::new(show) as Box<dyn Fn()>)
                }
                None => {
                    let json = serde_json::json!({
                        "eval": path.display().to_string(),
                        "method": s.method,
                        "not_applicable": s.not_applicable,
                    });
                    let na = s.not_applicable.clone().unwrap_or_default();
                    (
                        json,
                        Box::new(move || println!("stats: not applicable: {na}")) as Box<dyn Fn()>,
                    )
                }
            }
        }
        _ => bail!(
            "give --checkpoint C --data D (a dataset) or --eval DIR (an `lcsd eval --out` folder)"
        ),
    };
    finish(&a, json, text)
}

fn finish(a: &StatsArgs, json: serde_json::Value, text: Box<dyn Fn()>) -> Result<ExitCode> {
    if let Some(out) = &a.out {
        write_json(out, &json)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    } else {
        text();
        if let Some(out) = &a.out {
            println!("wrote {}", out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
