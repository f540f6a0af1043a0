//! `lcsd bench ...`: throughput figures as JSON (medians over repeated timed runs).

use anyhow::Result;
use clap::Subcommand;
use lcsd::bench::{bench_level, EnvBenchConfig, MINIGRID_REFERENCE};
use lcsd::env::babyai::Level;
use std::path::PathBuf;
use std::process::ExitCode;

/// 1 and all cores when no thread count is given.
fn default_threads(threads: Vec<usize>) -> Vec<usize> {
    let all = std::thread::available_parallelism().map_or(1, |n| n.get());
    match (threads.is_empty(), all > 1) {
        (false, _) => threads,
        (true, true) => vec![1, all],
        (true, false) => vec![1],
    }
}

#[derive(Subcommand)]
pub enum BenchCmd {
    /// Training-step and inference timings of the model: ms per full LCSD step at batch 256
    /// (1 and all threads) and ms per action for DDIM-10 and DDPM at batch 1 and 64, as JSON.
    /// `--workload dt`: the Decision-Transformer policy (lang-dt, LISA's sizes): ms per training
    /// step for batches of 256 transitions (trajectories of 64 steps), 64 and 512 windows of K,
    /// and ms per action (argmax on a full K-step context) at batch 1 and 64.
    Train {
        /// `default` (our BabyAI model), `ref` (the fixed reference workload) or `dt`
        /// (the Decision-Transformer policy).
        #[arg(long, default_value = "default")]
        workload: String,
        /// Timed runs per figure (the median is reported).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Thread counts (comma-separated; default: 1 and all cores).
        #[arg(long, value_delimiter = ',', value_parser = lcsd::limits::parse_threads)]
        threads: Vec<usize>,
        /// Print JSON (the default; accepted for symmetry with `bench env --json`).
        #[arg(long)]
        json: bool,
        /// Refuse to time anything when the load average says the machine is busy (other work
        /// on the cores); without it a busy machine only gets a warning on stderr.
        #[arg(long)]
        require_quiet: bool,
    },
    /// Inference time per episode: real rollouts of a checkpoint on evaluation level seeds, the
    /// evaluator's lockstep loop at each batch (environments per policy call) and thread count;
    /// seconds per episode, ms per environment step, as JSON (a table on stderr).
    Eval {
        /// Run folder (from `lcsd train`) or its ckpt/ folder.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Level (short name or gym id); default: the level of the checkpoint's training data.
        #[arg(long, value_parser = super::level_arg)]
        level: Option<Level>,
        /// Episodes per figure (level seeds 1e9 + SEED * 1e6 + i, the same for every figure).
        #[arg(long, default_value_t = 64, value_parser = lcsd::limits::parse_episodes_usize)]
        episodes: usize,
        /// Batches: environments stepping in lockstep (comma-separated; the evaluator's is 32).
        #[arg(long, value_delimiter = ',', default_value = "1,32")]
        batch: Vec<usize>,
        /// Thread counts (comma-separated; default: 1 and all cores).
        #[arg(long, value_delimiter = ',', value_parser = lcsd::limits::parse_threads)]
        threads: Vec<usize>,
        /// Diffusion samplers (ddpm, ddim, ddim:STEPS; comma-separated); default: the
        /// checkpoint's. Not for a Decision Transformer (it takes the most likely action).
        #[arg(long, value_delimiter = ',')]
        sampler: Vec<String>,
        /// Evaluation seed S (picks the level seeds, as `lcsd eval --seed`).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print JSON (the default prints JSON too, plus a table on stderr).
        #[arg(long)]
        json: bool,
        /// Refuse to time anything when the load average says the machine is busy.
        #[arg(long)]
        require_quiet: bool,
    },
    /// Environment throughput per level: resets/s, random steps/s, bot demos/s and bot env-steps/s,
    /// single-threaded and on all cores, with the ratio to MiniGrid 3.2.0's figures.
    Env {
        /// Levels to measure (comma-separated).
        #[arg(
            long,
            default_value = "GoToLocal,GoToSeq,SynthSeq,BossLevel",
            value_delimiter = ',',
            value_parser = super::level_arg
        )]
        levels: Vec<Level>,
        /// Seconds per timed run.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Timed runs per figure (the median is reported).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
        /// Thread counts (comma-separated; default: 1 and all cores).
        #[arg(long, value_delimiter = ',', value_parser = lcsd::limits::parse_threads)]
        threads: Vec<usize>,
        /// Print JSON (the default prints JSON too, plus a table on stderr).
        #[arg(long)]
        json: bool,
    },
}

/// The cores, for the load-average verdict.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// With `--require-quiet`, an error when the machine is busy now ([`lcsd::bench::busy_note`]).
fn check_quiet(require: bool) -> Result<()> {
    if require {
        if let Some(n) = lcsd::bench::busy_note(lcsd::bench::load_average(), cores()) {
            anyhow::bail!("--require-quiet: {n}");
        }
    }
    Ok(())
}

/// The warning on stderr when the load average before the timings says the machine was busy.
fn warn_if_busy(before: Option<[f64; 3]>) {
    if let Some(n) = lcsd::bench::busy_note(before, cores()) {
        eprintln!("warning: {n}");
    }
}

pub fn run(cmd: BenchCmd) -> Result<ExitCode> {
    match cmd {
        BenchCmd::Train {
            workload,
            repeats,
            threads,
            json: _,
            require_quiet,
        } => {
            check_quiet(require_quiet)?;
            use lcsd::bench::model as bench;
            use lcsd::model::{Method, ModelConfig};
            let threads = default_threads(threads);
            if threads.contains(&0) || repeats == 0 {
                anyhow::bail!("--threads must be positive and --repeats at least 1");
            }
            let (label, cfg) = match workload.as_str() {
                "default" => ("babyai-default", ModelConfig::babyai(Method::Lcsd)),
                "ref" => ("reference", ModelConfig::reference_workload()),
                "dt" => {
                    let opts = lcsd::bench::dt::DtBenchConfig {
                        repeats,
                        threads,
                        ..Default::default()
                    };
                    let cfg = lcsd::bench::dt::workload();
                    let report = lcsd::bench::dt::run("dt", &cfg, &opts)?;
                    warn_if_busy(report.load_average_before);
                    println!("{}", serde_json::to_string_pretty(&report)?);
                    return Ok(ExitCode::SUCCESS);
                }
                other => anyhow::bail!("--workload {other}: expected default, ref or dt"),
            };
            let opts = bench::ModelBenchConfig {
                repeats,
                threads,
                ..Default::default()
            };
            let report = bench::run(label, &cfg, &opts)?;
            warn_if_busy(report.load_average_before);
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(ExitCode::SUCCESS)
        }
        BenchCmd::Eval {
            checkpoint,
            level,
            episodes,
            batch,
            threads,
            sampler,
            seed,
            json: _,
            require_quiet,
        } => {
            check_quiet(require_quiet)?;
            let ck = lcsd::checkpoint::Checkpoint::open(&checkpoint)?;
            let samplers = sampler
                .iter()
                .map(|s| lcsd::eval::parse_sampler(s, ck.config().diffusion_steps))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| anyhow::anyhow!("--sampler: {e}"))?;
            let opts = lcsd::bench::eval::EvalBenchConfig {
                level,
                episodes,
                batches: batch,
                threads: default_threads(threads),
                samplers,
                seed,
            };
            let report = lcsd::bench::eval::run(&ck, &opts)?;
            warn_if_busy(report.load_average_before);
            for f in &report.figures {
                eprintln!(
                    "{:<12} batch {:>3}, {} thread(s): {} episodes, {} steps, {:.1} s: {:.3} s/episode, {:.3} ms/step ({} successes)",
                    f.action_choice, f.batch, f.threads, f.episodes, f.steps, f.seconds, f.s_per_episode, f.ms_per_step, f.successes
                );
            }
            println!("{}", serde_json::to_string_pretty(&report)?);
            Ok(ExitCode::SUCCESS)
        }
        BenchCmd::Env {
            levels,
            seconds,
            repeats,
            threads,
            json,
        } => {
            let all = std::thread::available_parallelism().map_or(1, |n| n.get());
            let threads = default_threads(threads);
            if seconds <= 0.0 || !seconds.is_finite() || repeats == 0 {
                anyhow::bail!("--seconds must be positive and --repeats at least 1");
            }
            let cfg = EnvBenchConfig {
                levels: levels.clone(),
                threads: threads.clone(),
                seconds,
                repeats,
            };
            let mut results = Vec::new();
            for &l in &levels {
                for &t in &threads {
                    let b = bench_level(l, t, &cfg);
                    let reference = MINIGRID_REFERENCE.iter().find(|r| r.0 == l.gym_id());
                    let ratios = reference.map(|r| {
                        serde_json::json!({
                            "resets": b.resets_per_s.median / r.1,
                            "random_steps": b.random_steps_per_s.median / r.2,
                            "bot_demos": b.bot_demos_per_s.median / r.3,
                        })
                    });
                    eprintln!(
                        "{:<22} threads {t}: resets/s {:>9.0}  random steps/s {:>10.0}  bot demos/s {:>8.1}  bot env-steps/s {:>9.0}{}",
                        l.short_name(),
                        b.resets_per_s.median,
                        b.random_steps_per_s.median,
                        b.bot_demos_per_s.median,
                        b.bot_env_steps_per_s.median,
                        reference.map_or(String::new(), |r| format!(
                            "   x MiniGrid: {:.0} / {:.0} / {:.0}",
                            b.resets_per_s.median / r.1,
                            b.random_steps_per_s.median / r.2,
                            b.bot_demos_per_s.median / r.3
                        ))
                    );
                    let mut v = serde_json::to_value(&b)?;
                    if let (Some(o), Some(r)) = (v.as_object_mut(), ratios) {
                        o.insert("ratio_vs_minigrid".into(), r);
                    }
                    results.push(v);
                }
            }
            let reference: Vec<_> = MINIGRID_REFERENCE
                .iter()
                .map(|r| serde_json::json!({"level": r.0, "resets_per_s": r.1, "random_steps_per_s": r.2, "bot_demos_per_s": r.3}))
                .collect();
            let out = serde_json::json!({
                "bench": "env",
                "lcsd_version": env!("CARGO_PKG_VERSION"),
                "cores": all,
                "seconds_per_run": seconds,
                "repeats": repeats,
                "results": results,
                "minigrid_reference": reference,
                "minigrid_reference_note": "minigrid 3.2.0, single process, same 2-core machine (issue 2)",
            });
            let _ = json;
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(ExitCode::SUCCESS)
        }
    }
}
