//! Inference time per episode (`lcsd bench eval`, the paper's inference-time table): real
//! rollouts of a checkpoint on evaluation level seeds, the evaluator's own chunk loop
//! ([`run_chunk`]: the environments of a batch step in lockstep, one policy call per step,
//! finished episodes drop out), at a chosen batch and thread count instead of the evaluator's
//! fixed chunk of [`CHUNK`](crate::eval::CHUNK). Each figure is the wall time of the whole
//! evaluation divided by its episodes, beside its environment steps (episode lengths differ
//! between policies, so seconds per episode and ms per step are both given).
//!
//! The missions' text embeddings are computed before the clock starts, as a warm evaluation's
//! cache would hold them.

use crate::checkpoint::Checkpoint;
use crate::env::babyai::{generate, Level};
use crate::eval::error::{EvalError, Result};
use crate::eval::rollout::{eval_seeds, run_chunk, EVAL_SEED_BASE};
use crate::eval::sampler::action_choice_name;
use crate::model::SamplerSpec;
use rayon::prelude::*;
use serde::Serialize;
use std::sync::mpsc;
use std::time::Instant;

/// What [`run`] measures.
#[derive(Clone, Debug)]
pub struct EvalBenchConfig {
    /// The level; `None` = the level of the checkpoint's training data.
    pub level: Option<Level>,
    /// Episodes per figure (the same level seeds for every figure).
    pub episodes: usize,
    /// Environments stepping in lockstep (the evaluator's chunk is 32).
    pub batches: Vec<usize>,
    /// Worker threads (chunks run in parallel on them, as in the evaluator).
    pub threads: Vec<usize>,
    /// Diffusion samplers; empty = the checkpoint's own. A Decision Transformer takes none.
    pub samplers: Vec<SamplerSpec>,
    /// Evaluation seed S: level seeds `1e9 + S · 1e6 + i`, as `lcsd eval --seed S`.
    pub seed: u64,
}

/// One figure: an evaluation of `episodes` episodes at `batch` on `threads` threads.
#[derive(Clone, Debug, Serialize)]
pub struct EvalFigure {
    /// `DDPM-50`, `DDIM-10`, `argmax (DT)`.
    pub action_choice: String,
    pub batch: usize,
    pub threads: usize,
    pub episodes: usize,
    pub successes: usize,
    /// Environment steps of all the episodes.
    pub steps: usize,
    pub seconds: f64,
    pub s_per_episode: f64,
    /// Wall time per environment step (a batch's steps share one policy call).
    pub ms_per_step: f64,
    pub episodes_per_s: f64,
}

/// Everything [`run`] measured, ready for `--json`.
#[derive(Clone, Debug, Serialize)]
pub struct EvalBenchReport {
    pub checkpoint: String,
    pub method: String,
    pub level: Level,
    pub first_seed: u64,
    pub figures: Vec<EvalFigure>,
    /// `/proc/loadavg` when the timings started and ended (see [`super::load_average`]).
    pub load_average_before: Option<[f64; 3]>,
    pub load_average_after: Option<[f64; 3]>,
    pub cores: usize,
}

/// Rolls `ck` out `episodes` times per (sampler, batch, threads) and times each evaluation.
pub fn run(ck: &Checkpoint, opts: &EvalBenchConfig) -> Result<EvalBenchReport> {
    let cfg = &ck.policy.cfg;
    crate::eval::rollout::check_episodes(opts.episodes)?;
    if opts.batches.contains(&0) || opts.threads.contains(&0) {
        return Err(EvalError::Invalid(
            "--batch and --threads must be at least 1".into(),
        ));
    }
    if cfg.method.uses_dt() && !opts.samplers.is_empty() {
        return Err(EvalError::Invalid(format!(
            "--sampler: {} is a Decision-Transformer policy, which takes the most likely action: no diffusion sampler applies",
            cfg.method
        )));
    }
    let samplers = if opts.samplers.is_empty() {
        vec![cfg.sampler]
    } else {
        opts.samplers.clone()
    };
    let level = opts.level.unwrap_or(ck.meta.data.level);
    let seeds = eval_seeds(opts.seed, opts.episodes, None)?;
    if let Some(seed) = ck.meta.data.seeds.first_in_range(seeds.start, seeds.end) {
        return Err(EvalError::SeedOverlap {
            seed,
            dataset: ck.meta.data.dir.clone(),
            start: EVAL_SEED_BASE,
        });
    }
    let all: Vec<u64> = seeds.clone().collect();
    for &s in &all {
        ck.cache.get(&generate(level, s).env.mission)?;
    }
    let load_average_before = super::load_average();
    let mut figures = Vec::new();
    for sampler in &samplers {
        for &batch in &opts.batches {
            for &threads in &opts.threads {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| {
                        EvalError::Invalid(format!("cannot start {threads} threads: {e}"))
                    })?;
                let chunks: Vec<(usize, &[u64])> = all.chunks(batch).enumerate().collect();
                // as the evaluator: candle's matmuls get the threads the chunks leave over
                let _candle = crate::model::fused::CandleThreads::for_chunks(threads, chunks.len());
                let (tx, _rx) = mpsc::channel::<usize>();
                let t0 = Instant::now();
                let records: Vec<_> = pool.install(|| {
                    chunks
                        .par_iter()
                        .map(|&(c, s)| {
                            run_chunk(
                                &ck.policy,
                                ck.features.as_ref(),
                                &ck.cache,
                                level,
                                s,
                                c * batch,
                                sampler,
                                None,
                                c as u64,
                                &tx,
                            )
                        })
                        .collect::<Result<Vec<_>>>()
                })?;
                let seconds = t0.elapsed().as_secs_f64();
                let records: Vec<_> = records.into_iter().flatten().collect();
                let steps: usize = records.iter().map(|r| r.steps).sum();
                let n = records.len();
                figures.push(EvalFigure {
                    action_choice: action_choice_name(cfg, sampler),
                    batch,
                    threads,
                    episodes: n,
                    successes: records.iter().filter(|r| r.success).count(),
                    steps,
                    seconds,
                    s_per_episode: seconds / n.max(1) as f64,
                    ms_per_step: seconds * 1e3 / steps.max(1) as f64,
                    episodes_per_s: n as f64 / seconds.max(1e-9),
                });
            }
        }
    }
    Ok(EvalBenchReport {
        checkpoint: ck.dir.display().to_string(),
        method: cfg.method.name().into(),
        level,
        first_seed: seeds.start,
        figures,
        load_average_before,
        load_average_after: super::load_average(),
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
    })
}
