//! Rollouts: a checkpoint acts in BabyAI levels on evaluation seeds, on all cores, with the same
//! results whatever the number of threads.
//!
//! **Seeds.** Episode `i` of an evaluation with `--seed S` uses level seed
//! `1_000_000_000 + S · 1_000_000 + i` (inside the range `[1e9, 2e9)` that dataset manifests
//! reserve for evaluation, one block of a million seeds per `S`, `S < 1000`), unless an explicit
//! first seed is given. Any seed in the checkpoint's training seeds is refused.
//!
//! **Determinism.** Episodes are cut into fixed chunks of [`CHUNK`] environments that step in
//! lockstep (one batched policy call per step; finished episodes drop out of the batch). Chunk
//! `c` draws its diffusion noise from its own generator, seeded from `(S, c)`, and the policy
//! runs single-threaded inside a chunk, so a chunk's episodes depend only on `(S, c)`; chunks run
//! in parallel with rayon and are collected in order.
//!
//! **Success** is the mission completed before the level's step limit (reward > 0), as in
//! BabyAI; an episode ends on success, on failure (the verifier says the mission can no longer
//! be completed, e.g. the wrong object was picked up) or on truncation at `max_steps`.
//!
//! **Two step caps** from the same rollouts (SPEC.md §9): the level's own limit (what the env
//! truncates at) and LISA's, twice the longest demonstration of the training data: an episode
//! counts as a success under LISA's cap only if it succeeded within `min(level limit, cap)`
//! steps. Since an episode's first `n` steps do not depend on the limit, this is the success
//! an evaluation truncated at the cap would have given. The cap comes from `--lisa-cap N` or
//! from the checkpoint's training dataset when it can be found ([`lisa_cap_for`]).
//!
//! **Rephrasing** ([`Rephrase`]): with a rephrase table, the policy is conditioned on the
//! rephrased instruction (its text embedding is computed from the rephrased text) while the
//! level's mission and verifier judge success; `episodes.jsonl` records both texts. The
//! skill-word map counts the words of the original mission.
//!
//! One step of a chunk is [`super::step::step_batch`], the step the explorer's rollouts take
//! too. The records, summaries and their files are in [`super::records`].

use super::error::{EvalError, Result};
use super::records::{
    cap_result, lisa_cap_for, prepare_output, skill_stats, write_outputs, EpisodeRecord,
    EvalSummary, OutcomeCounts,
};
// Their old home, which the experiment and the tests name.
pub(crate) use super::records::write_atomic;
pub use super::records::{SUMMARY_FORMAT, SUMMARY_VERSION};
use super::rephrase::Rephrase;
use super::sampler::{action_choice_name, sampler_slug};
use super::stats::{wilson, StopWords, Z_95};
use super::step::{step_batch, Actor, Outcome};
use crate::checkpoint::Checkpoint;
use crate::data::DEFAULT_EVAL_SEED_START;
use crate::env::babyai::{generate, BabyAiEnv, Level};
use crate::model::{ModelRng, ObsFeatures, Policy, SamplerSpec, SkillId, SkillTracker};
use crate::text::EmbeddingCache;
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Instant;

/// Environments stepping in lockstep per chunk. Part of what determines the results (it fixes
/// which episodes share a noise generator), so it is a constant, not an option.
pub const CHUNK: usize = 32;
/// First default evaluation seed (BabyAI evaluates from 1e9).
pub const EVAL_SEED_BASE: u64 = DEFAULT_EVAL_SEED_START;
/// Seeds per `--seed` block.
pub const EVAL_SEEDS_PER_RUN: u64 = 1_000_000;

/// The level seeds of an evaluation: `first .. first + episodes`, where `first` is
/// `1_000_000_000 + seed · 1_000_000` unless `first_seed` is given.
pub fn eval_seeds(
    seed: u64,
    episodes: usize,
    first_seed: Option<u64>,
) -> Result<std::ops::Range<u64>> {
    let n = episodes as u64;
    let first = match first_seed {
        Some(f) => f,
        None => {
            if seed >= 1000 {
                return Err(EvalError::Invalid(format!(
                    "--seed {seed}: the default evaluation seeds 1e9 + S * 1e6 + i stay in the reserved range [1e9, 2e9) only for S < 1000; choose a smaller --seed or give --first-seed"
                )));
            }
            if n > EVAL_SEEDS_PER_RUN {
                return Err(EvalError::Invalid(format!(
                    "{episodes} episodes: at most {EVAL_SEEDS_PER_RUN} per --seed (the next seed's block would overlap); give --first-seed for more"
                )));
            }
            EVAL_SEED_BASE + seed * EVAL_SEEDS_PER_RUN
        }
    };
    let end = first.checked_add(n).ok_or_else(|| {
        EvalError::Invalid(format!(
            "--first-seed {first} + {episodes} episodes overflows"
        ))
    })?;
    Ok(first..end)
}

/// What to evaluate.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// A run folder or its `ckpt/` folder.
    pub checkpoint: PathBuf,
    /// The level; `None` = the level of the checkpoint's training data.
    pub level: Option<Level>,
    /// Number of episodes (at least 1).
    pub episodes: usize,
    /// Evaluation seed S (level seeds and diffusion noise derive from it).
    pub seed: u64,
    /// Level seed of episode 0, instead of the default `1e9 + S · 1e6`.
    pub first_seed: Option<u64>,
    /// Sampler; `None` = the checkpoint's configured one.
    pub sampler: Option<SamplerSpec>,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
    /// Stop words of the skill-word map; `None` = [`StopWords::for_level`].
    pub stop_words: Option<StopWords>,
    /// Write `episodes.jsonl` and `summary.json` here.
    pub out: Option<PathBuf>,
    /// LISA's step cap, given explicitly (`--lisa-cap N`); `None` = twice the longest
    /// demonstration of the checkpoint's training data when that dataset can be found
    /// ([`lisa_cap_for`]).
    pub lisa_cap: Option<u32>,
    /// Rephrase the instructions the policy sees.
    pub rephrase: Option<Rephrase>,
}

impl EvalOptions {
    /// `episodes` episodes of the checkpoint's own level with seed `seed`, everything else
    /// default.
    pub fn new(checkpoint: impl Into<PathBuf>, episodes: usize, seed: u64) -> Self {
        EvalOptions {
            checkpoint: checkpoint.into(),
            level: None,
            episodes,
            seed,
            first_seed: None,
            sampler: None,
            threads: 0,
            stop_words: None,
            out: None,
            lisa_cap: None,
            rephrase: None,
        }
    }
}

/// Seed of chunk `c`'s noise generator.
fn chunk_seed(seed: u64, chunk: u64) -> u64 {
    // splitmix64 of the pair, so neighbouring (seed, chunk) pairs give unrelated streams.
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(chunk.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

struct Running {
    env: BabyAiEnv,
    rephrased: Option<String>,
    text: std::sync::Arc<[f32]>,
    tracker: SkillTracker,
    skills: Vec<SkillId>,
    actions: Vec<u8>,
    ret: f64,
    outcome: Option<Outcome>,
}

/// Runs the episodes of one chunk (`seeds`, the first of which is episode `first_index`) to the
/// end; `done` is told of every finished episode.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_chunk(
    policy: &Policy,
    features: &dyn ObsFeatures,
    cache: &EmbeddingCache,
    level: Level,
    seeds: &[u64],
    first_index: usize,
    sampler: &SamplerSpec,
    rephrase: Option<&Rephrase>,
    rng_seed: u64,
    done: &mpsc::Sender<usize>,
) -> Result<Vec<EpisodeRecord>> {
    let mut rng = ModelRng::new(rng_seed);
    let mut envs: Vec<Running> = Vec::with_capacity(seeds.len());
    for &s in seeds {
        let env = generate(level, s).env;
        // The policy's instruction; the env keeps its mission for the verifier.
        let rephrased = rephrase.map(|r| r.apply(&env.mission));
        let text = cache.get(rephrased.as_deref().unwrap_or(&env.mission))?;
        envs.push(Running {
            env,
            rephrased,
            text,
            tracker: SkillTracker::new(),
            skills: Vec::new(),
            actions: Vec::new(),
            ret: 0.0,
            outcome: None,
        });
    }
    while envs.iter().any(|r| r.outcome.is_none()) {
        // The episodes still running, in order (finished ones drop out of the batch).
        let mut batch: Vec<Actor<'_>> = envs
            .iter_mut()
            .filter(|r| r.outcome.is_none())
            .map(|r| Actor {
                env: &mut r.env,
                text: &r.text,
                tracker: &mut r.tracker,
            })
            .collect();
        let steps = step_batch(policy, features, &mut batch, sampler, &mut rng)?;
        drop(batch);
        let running = envs.iter_mut().filter(|r| r.outcome.is_none());
        for (r, step) in running.zip(steps) {
            if let Some(k) = step.skill {
                r.skills.push(k);
            }
            r.actions.push(step.action.index());
            r.ret += step.reward;
            r.outcome = step.outcome;
            if r.outcome.is_some() {
                let _ = done.send(1);
            }
        }
    }
    Ok(envs
        .into_iter()
        .zip(seeds)
        .enumerate()
        .map(|(k, (r, &seed))| {
            let outcome = r.outcome.unwrap_or(Outcome::Truncated);
            EpisodeRecord {
                index: first_index + k,
                seed,
                instruction: r.env.mission,
                rephrased: r.rephrased,
                success: outcome == Outcome::Success,
                outcome,
                steps: r.actions.len(),
                ret: r.ret,
                max_steps: r.env.world.max_steps,
                skills: r.skills,
                actions: r.actions,
            }
        })
        .collect())
}

/// Runs an evaluation: opens the checkpoint ([`Checkpoint::open`]), checks the level and the seeds, rolls out on all
/// cores, summarises, and writes `episodes.jsonl` and `summary.json` into `opts.out` if given.
/// `progress(done, total)` is called from the calling thread as episodes finish.
pub fn evaluate(opts: &EvalOptions, progress: &mut dyn FnMut(usize, usize)) -> Result<EvalSummary> {
    let ck = Checkpoint::open(&opts.checkpoint)?;
    evaluate_loaded(&ck, opts, progress)
}

/// [`evaluate`] on an already opened checkpoint (`opts.checkpoint` is only recorded).
/// `--episodes`: at least 1 and at most `MAX_EPISODES` (the evaluator's and `lcsd bench eval`'s rule).
pub(crate) fn check_episodes(episodes: usize) -> Result<()> {
    if episodes == 0 {
        return Err(EvalError::Invalid("--episodes must be at least 1".into()));
    }
    crate::limits::check_count(
        "--episodes",
        episodes as u64,
        crate::limits::MAX_EPISODES,
        "MAX_EPISODES",
    )
    .map_err(|e| EvalError::Invalid(e.to_string()))
}

pub fn evaluate_loaded(
    ck: &Checkpoint,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<EvalSummary> {
    check_episodes(opts.episodes)?;
    crate::limits::check_threads("--threads", opts.threads)
        .map_err(|e| EvalError::Invalid(e.to_string()))?;
    let cfg = &ck.policy.cfg;
    let trained_level = ck.meta.data.level;
    let level = opts.level.unwrap_or(trained_level);
    let seeds = eval_seeds(opts.seed, opts.episodes, opts.first_seed)?;
    if let Some(seed) = ck.meta.data.seeds.first_in_range(seeds.start, seeds.end) {
        return Err(EvalError::SeedOverlap {
            seed,
            dataset: ck.meta.data.dir.clone(),
            start: EVAL_SEED_BASE,
        });
    }
    let sampler = opts.sampler.unwrap_or(cfg.sampler);
    if let SamplerSpec::Ddim { steps, .. } = sampler {
        if steps == 0 || steps > cfg.diffusion_steps {
            return Err(EvalError::Invalid(format!(
                "DDIM with {steps} steps: must be in 1..={} (the model's diffusion steps)",
                cfg.diffusion_steps
            )));
        }
    }
    if opts.lisa_cap == Some(0) {
        return Err(EvalError::Invalid("--lisa-cap must be at least 1".into()));
    }
    if let Some(out) = &opts.out {
        prepare_output(out)?;
    }
    let (lisa_cap, lisa_cap_missing) = match lisa_cap_for(ck, opts.lisa_cap) {
        Ok(c) => (Some(c), None),
        Err(why) => (None, Some(why)),
    };
    let stop = opts
        .stop_words
        .clone()
        .unwrap_or_else(|| StopWords::for_level(level));
    let threads = if opts.threads == 0 {
        crate::model::fused::default_threads()
    } else {
        opts.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| EvalError::Invalid(format!("cannot start {threads} threads: {e}")))?;
    let all: Vec<u64> = seeds.clone().collect();
    let chunks: Vec<(usize, &[u64])> = all.chunks(CHUNK).enumerate().collect();
    // The chunks run in parallel; candle's matmuls (the DT policies act through them) get the
    // threads the chunks leave over, so that a matmul never splits itself inside a busy pool.
    let _candle = crate::model::fused::CandleThreads::for_chunks(threads, chunks.len());
    let total = all.len();
    let t0 = Instant::now();
    let (tx, rx) = mpsc::channel::<usize>();
    let results: Vec<Result<Vec<EpisodeRecord>>> = std::thread::scope(|scope| {
        let worker = scope.spawn(|| {
            let tx = tx;
            pool.install(|| {
                chunks
                    .par_iter()
                    .map(|&(c, s)| {
                        run_chunk(
                            &ck.policy,
                            ck.features.as_ref(),
                            &ck.cache,
                            level,
                            s,
                            c * CHUNK,
                            &sampler,
                            opts.rephrase.as_ref(),
                            chunk_seed(opts.seed, c as u64),
                            &tx,
                        )
                    })
                    .collect()
            })
        });
        let mut done = 0;
        progress(0, total);
        // Ends when the worker drops the last sender.
        for k in rx.iter() {
            done += k;
            progress(done, total);
        }
        worker
            .join()
            .unwrap_or_else(|p| std::panic::resume_unwind(p))
    });
    let mut records = Vec::with_capacity(total);
    for r in results {
        records.extend(r?);
    }
    let elapsed_s = t0.elapsed().as_secs_f64();

    let n = records.len();
    let nf = n as f64;
    let successes = records.iter().filter(|r| r.success).count();
    let mut outcomes = OutcomeCounts::default();
    for r in &records {
        match r.outcome {
            Outcome::Success => outcomes.success += 1,
            Outcome::Failure => outcomes.failure += 1,
            Outcome::Truncated => outcomes.truncated += 1,
        }
    }
    let steps: usize = records.iter().map(|r| r.steps).sum();
    let success_steps: usize = records.iter().filter(|r| r.success).map(|r| r.steps).sum();
    let (lo, hi) = wilson(successes as u64, n as u64, Z_95);
    let (codebook, mi, map, not_applicable) = if cfg.method.uses_skills() {
        let (cs, map) = skill_stats(&records, cfg.num_codes, &stop)?;
        (
            Some(cs),
            Some(map.mutual_information_bits()),
            Some(map),
            None,
        )
    } else {
        (
            None,
            None,
            None,
            Some(format!(
                "{} has no skills: codebook statistics and the skill-word map do not apply",
                cfg.method
            )),
        )
    };
    let mut caps = vec![cap_result(&records, None)];
    if let Some(c) = &lisa_cap {
        caps.push(cap_result(&records, Some(c.steps)));
    }
    let rephrased_episodes = opts.rephrase.as_ref().map(|_| {
        records
            .iter()
            .filter(|r| r.rephrased.as_ref().is_some_and(|t| *t != r.instruction))
            .count()
    });
    let summary = EvalSummary {
        format: SUMMARY_FORMAT.into(),
        version: SUMMARY_VERSION,
        checkpoint: ck.dir.display().to_string(),
        method: cfg.method.name().into(),
        train_iteration: ck.meta.iteration,
        level,
        trained_level,
        episodes: n,
        seed: opts.seed,
        first_seed: seeds.start,
        seed_rule: match opts.first_seed {
            Some(f) => format!("explicit: {f} + i"),
            None => format!("{EVAL_SEED_BASE} + seed * {EVAL_SEEDS_PER_RUN} + i"),
        },
        sampler,
        sampler_name: action_choice_name(cfg, &sampler),
        chunk: CHUNK,
        threads,
        successes,
        success_rate: successes as f64 / nf,
        ci95: [lo, hi],
        outcomes,
        mean_return: records.iter().map(|r| r.ret).sum::<f64>() / nf,
        mean_steps: steps as f64 / nf,
        mean_steps_success: (successes > 0).then(|| success_steps as f64 / successes as f64),
        lisa_cap,
        lisa_cap_missing,
        caps,
        rephrase: opts.rephrase.clone(),
        rephrased_episodes,
        codebook,
        skill_word_mi_bits: mi,
        skill_word_map: map,
        stop_words: stop.words().map(String::from).collect(),
        not_applicable,
        elapsed_s,
        episodes_per_s: nf / elapsed_s.max(1e-9),
        steps_per_s: steps as f64 / elapsed_s.max(1e-9),
        lcsd_version: env!("CARGO_PKG_VERSION").into(),
        records,
    };
    if let Some(out) = &opts.out {
        write_outputs(out, &summary)?;
    }
    Ok(summary)
}

/// [`evaluate_loaded`] once per sampler, on the same level seeds and noise seeds (`opts.sampler`
/// is ignored; an empty `samplers` means the checkpoint's own). With `opts.out`, a single
/// sampler writes into `opts.out` itself and several write into `opts.out/SLUG/`
/// ([`sampler_slug`]). `progress(sampler index, done, total)` counts each sampler's episodes.
pub fn evaluate_samplers(
    ck: &Checkpoint,
    opts: &EvalOptions,
    samplers: &[SamplerSpec],
    progress: &mut dyn FnMut(usize, usize, usize),
) -> Result<Vec<EvalSummary>> {
    let own = [ck.policy.cfg.sampler];
    let samplers = if samplers.is_empty() {
        &own[..]
    } else {
        samplers
    };
    let steps = ck.policy.cfg.diffusion_steps;
    if samplers
        .iter()
        .enumerate()
        .any(|(i, s)| samplers[..i].contains(s))
    {
        return Err(EvalError::Invalid(
            "the same sampler is listed twice".into(),
        ));
    }
    let runs: Vec<EvalOptions> = samplers
        .iter()
        .map(|s| {
            let mut o = opts.clone();
            o.sampler = Some(*s);
            if samplers.len() > 1 {
                o.out = opts.out.as_ref().map(|d| d.join(sampler_slug(s, steps)));
            }
            o
        })
        .collect();
    // Every output folder is checked before the first rollout.
    for o in &runs {
        if let Some(dir) = &o.out {
            prepare_output(dir)?;
        }
    }
    let mut out = Vec::with_capacity(runs.len());
    for (i, o) in runs.iter().enumerate() {
        out.push(evaluate_loaded(ck, o, &mut |d, t| progress(i, d, t))?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_seeds() {
        assert_eq!(
            eval_seeds(0, 3, None).unwrap(),
            1_000_000_000..1_000_000_003
        );
        assert_eq!(
            eval_seeds(7, 2, None).unwrap(),
            1_007_000_000..1_007_000_002
        );
        assert_eq!(eval_seeds(7, 2, Some(5)).unwrap(), 5..7);
        assert!(eval_seeds(1000, 2, None).is_err());
        assert!(eval_seeds(0, 1_000_001, None).is_err());
        assert!(eval_seeds(0, 2, Some(u64::MAX)).is_err());
    }

    #[test]
    fn chunk_seeds_differ() {
        let s: std::collections::HashSet<u64> = (0..4)
            .flat_map(|seed| (0..100).map(move |c| chunk_seed(seed, c)))
            .collect();
        assert_eq!(s.len(), 400);
    }
}
