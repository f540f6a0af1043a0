//! Expert demonstrations: run MiniGrid's BabyAI bot (our port) on consecutive level seeds, on all
//! cores, recording the observation BEFORE each action as the public BabyAI demos do.
//!
//! Determinism: episode `k` always uses level seed `seed + k` and results are collected in seed
//! order, so the dataset is the same whatever the number of threads.

use super::episode::Episode;
use super::error::DataError;
use crate::env::babyai::bot::{solve_with_bot, Bot};
use crate::env::babyai::{generate, Level};
use rayon::prelude::*;

/// What to generate.
#[derive(Clone, Debug)]
pub struct GenConfig {
    pub level: Level,
    /// Number of level seeds to run (`seed .. seed + episodes`).
    pub episodes: u64,
    /// First level seed.
    pub seed: u64,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
}

impl GenConfig {
    /// The end (exclusive) of the seed range, `seed + episodes`; an error naming both (as the
    /// `--seed` and `--episodes` of `lcsd gen`) when that is past `u64::MAX` (the seeds would
    /// wrap around to 0).
    pub fn seed_end(&self) -> Result<u64, DataError> {
        self.seed.checked_add(self.episodes).ok_or_else(|| {
            DataError::InvalidSettings {
                reason: format!(
                    "--seed {} + --episodes {} is past the largest level seed {} (the seeds would wrap around to 0); choose a smaller --seed or fewer --episodes",
                    self.seed,
                    self.episodes,
                    u64::MAX
                ),
            }
        })
    }
}

/// A seed whose episode was not kept.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FailedSeed {
    pub seed: u64,
    pub reason: String,
}

/// The demonstrations, in seed order, and the seeds that failed.
#[derive(Clone, Debug)]
pub struct GenOutput {
    pub episodes: Vec<Episode>,
    pub failed: Vec<FailedSeed>,
}

/// Generates one demonstration: `reset(seed)`, then the bot until the episode ends.
/// An episode the bot does not complete (an internal bot error, or truncation) is an `Err`.
pub fn demo_episode(level: Level, seed: u64, bot: &mut Bot) -> Result<Episode, String> {
    let mut env = generate(level, seed).env;
    let mut images = Vec::with_capacity(64);
    let mut directions = Vec::with_capacity(64);
    let mut actions = Vec::with_capacity(64);
    let run = solve_with_bot(bot, &mut env, |env, _, a| {
        images.push(env.obs());
        directions.push(env.world.agent_dir);
        actions.push(a.index());
    })
    .map_err(|e| format!("bot error: {e}"))?;
    if !run.success {
        return Err(format!(
            "bot did not complete the mission in {} steps",
            run.actions.len()
        ));
    }
    Ok(Episode {
        level,
        seed,
        instruction: env.mission.clone(),
        images,
        directions,
        actions,
        success: true,
        max_steps: env.world.max_steps,
    })
}

/// Runs the bot on seeds `seed .. seed + episodes` in parallel; `on_done` is called once per
/// finished seed (for progress bars). A seed range past `u64::MAX` is refused before any episode
/// runs ([`GenConfig::seed_end`]), as is a thread pool that cannot start.
pub fn generate_demos(
    cfg: &GenConfig,
    on_done: &(dyn Fn() + Sync),
) -> Result<GenOutput, DataError> {
    cfg.seed_end()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .build()
        .map_err(|e| DataError::InvalidSettings {
            reason: format!(
                "--threads {}: cannot start the worker threads: {e}",
                cfg.threads
            ),
        })?;
    let level = cfg.level;
    let results: Vec<Result<Episode, FailedSeed>> = pool.install(|| {
        (0..cfg.episodes)
            .into_par_iter()
            .map_init(
                || None::<Bot>,
                |bot, k| {
                    let seed = cfg.seed + k;
                    let bot = bot.get_or_insert_with(|| Bot::new(&generate(level, seed).env));
                    let r = demo_episode(level, seed, bot)
                        .map_err(|reason| FailedSeed { seed, reason });
                    on_done();
                    r
                },
            )
            .collect()
    });
    let mut out = GenOutput {
        episodes: Vec::with_capacity(results.len()),
        failed: Vec::new(),
    };
    for r in results {
        match r {
            Ok(e) => out.episodes.push(e),
            Err(f) => out.failed.push(f),
        }
    }
    Ok(out)
}

/// What [`write_bot_dataset`] did.
#[derive(Clone, Debug)]
pub struct BotDatasetSummary {
    pub written: super::format::DatasetSummary,
    pub episodes: usize,
    pub steps: usize,
    /// Seeds whose episode was left out.
    pub failed: Vec<FailedSeed>,
    pub generation_seconds: f64,
    pub writing_seconds: f64,
    pub threads: usize,
}

/// Generates `cfg`'s bot demonstrations and writes them as a dataset in `out` (atomically; an
/// existing dataset there is replaced only with `overwrite`). `on_done` is called once per seed.
///
/// Before any episode is generated, the seed range is checked (it must not pass `u64::MAX` nor
/// meet the evaluation seeds) and `out` is created and checked writable, so that these fail at
/// once rather than after the generation.
pub fn write_bot_dataset(
    cfg: &GenConfig,
    out: &std::path::Path,
    overwrite: bool,
    on_done: &(dyn Fn() + Sync),
) -> Result<BotDatasetSummary, DataError> {
    use super::format::{DatasetMeta, DatasetWriter};
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.threads
    };
    let end = cfg.seed_end()?;
    // Every episode is held in memory until the dataset is written (see `crate::limits`).
    crate::limits::check_count(
        "episodes",
        cfg.episodes,
        crate::limits::MAX_EPISODES,
        "MAX_EPISODES",
    )
    .and_then(|()| crate::limits::check_threads("threads", cfg.threads))
    .map_err(|e| DataError::InvalidSettings {
        reason: e.to_string(),
    })?;
    let mut meta = DatasetMeta::new(cfg.level, "expert-bot");
    let p = &meta.eval_seed_policy;
    if cfg.episodes > 0 && cfg.seed < p.end && p.start < end {
        return Err(DataError::SeedOverlap {
            path: out.to_path_buf(),
            seed: cfg.seed.max(p.start),
            start: p.start,
            end: p.end,
        });
    }
    crate::tmpfile::check_writable_dir(out).map_err(|e| DataError::io(&e.path, e.action, e.err))?;
    let t0 = std::time::Instant::now();
    let gen = generate_demos(cfg, on_done)?;
    let generation_seconds = t0.elapsed().as_secs_f64();
    let steps: usize = gen.episodes.iter().map(|e| e.actions.len()).sum();
    let (first, last) = (cfg.seed, end);
    meta.seed_note = format!(
        "level seeds {first}..{last} (env.reset(seed)); failed seeds are listed in extra.failed_seeds"
    );
    meta.note = format!(
        "lcsd gen --level {} --episodes {} --seed {}",
        cfg.level.short_name(),
        cfg.episodes,
        cfg.seed
    );
    meta.extra = serde_json::json!({
        "failed_seeds": gen.failed,
        "generation_seconds": generation_seconds,
        "threads": threads,
    });
    let mut w = DatasetWriter::with_capacity(meta, gen.episodes.len(), steps).overwrite(overwrite);
    for e in &gen.episodes {
        w.push(e)?;
    }
    let t1 = std::time::Instant::now();
    let written = w.finish(out)?;
    Ok(BotDatasetSummary {
        written,
        episodes: gen.episodes.len(),
        steps,
        failed: gen.failed,
        generation_seconds,
        writing_seconds: t1.elapsed().as_secs_f64(),
        threads,
    })
}
