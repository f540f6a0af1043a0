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

use super::error::{EvalError, Result};
use super::load::{check_babyai_spaces, sampler_name, LoadedCheckpoint};
use super::rephrase::Rephrase;
use super::stats::{
    codebook_stats, count_codes, wilson, CodebookStats, SkillWordMap, StopWords, Z_95,
};
use crate::data::{Dataset, DEFAULT_EVAL_SEED_START};
use crate::env::babyai::{generate, BabyAiEnv, Level};
use crate::env::grid::Action;
use crate::model::{ModelRng, ObsFeatures, Policy, SamplerSpec, SkillId, SkillTracker};
use crate::text::EmbeddingCache;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

/// Environments stepping in lockstep per chunk. Part of what determines the results (it fixes
/// which episodes share a noise generator), so it is a constant, not an option.
pub const CHUNK: usize = 32;
/// First default evaluation seed (BabyAI evaluates from 1e9).
pub const EVAL_SEED_BASE: u64 = DEFAULT_EVAL_SEED_START;
/// Seeds per `--seed` block.
pub const EVAL_SEEDS_PER_RUN: u64 = 1_000_000;
/// `summary.json`'s `format`.
pub const SUMMARY_FORMAT: &str = "lcsd-eval";
/// Its version.
pub const SUMMARY_VERSION: u32 = 1;
/// File names inside an evaluation's output folder.
pub const EPISODES_FILE: &str = "episodes.jsonl";
pub const SUMMARY_FILE: &str = "summary.json";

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

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Mission completed (reward > 0).
    Success,
    /// The verifier declared the mission failed.
    Failure,
    /// The step limit was reached.
    Truncated,
}

/// One line of `episodes.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// Position in the evaluation (0-based).
    pub index: usize,
    /// Level seed.
    pub seed: u64,
    /// The level's mission (what the verifier judges).
    pub instruction: String,
    /// What the policy was given instead, under `--rephrase` (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rephrased: Option<String>,
    pub success: bool,
    pub outcome: Outcome,
    /// Actions taken.
    pub steps: usize,
    /// The episode's return (BabyAI: `1 − 0.9 · steps / max_steps` on success, else 0).
    #[serde(rename = "return")]
    pub ret: f64,
    /// The level's step limit.
    pub max_steps: u32,
    /// The skill in force at every step (empty for methods without skills).
    pub skills: Vec<SkillId>,
    /// The action taken at every step (MiniGrid indices).
    pub actions: Vec<u8>,
}

/// Counts of each [`Outcome`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutcomeCounts {
    pub success: usize,
    pub failure: usize,
    pub truncated: usize,
}

/// LISA's step cap of an evaluation and where it came from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LisaCap {
    /// The cap in steps.
    pub steps: u32,
    /// The longest training demonstration, when the cap was derived from the dataset.
    pub longest_demo: Option<u32>,
    /// `"--lisa-cap"` or `"dataset"`.
    pub source: String,
    /// For people: which file or flag gave it.
    pub note: String,
}

/// Success under one step cap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CapResult {
    /// `"level"` (the level's own limit) or `"lisa"` (2 × the longest training demonstration).
    pub cap: String,
    /// The cap in steps; `None` for the level's limit (per episode, `max_steps`).
    pub steps: Option<u32>,
    pub successes: usize,
    pub episodes: usize,
    pub success_rate: f64,
    /// 95% Wilson score interval.
    pub ci95: [f64; 2],
    /// Mean length of the episodes that count as successes under this cap.
    pub mean_steps_success: Option<f64>,
}

/// Success of `records` under a step cap: an episode counts if it succeeded within
/// `min(max_steps, cap)` steps (`cap = None`: the level's limit).
pub fn cap_result(records: &[EpisodeRecord], cap: Option<u32>) -> CapResult {
    let ok: Vec<&EpisodeRecord> = records
        .iter()
        .filter(|r| r.success && cap.is_none_or(|c| r.steps <= c as usize))
        .collect();
    let n = records.len();
    let k = ok.len();
    let (lo, hi) = wilson(k as u64, n as u64, Z_95);
    CapResult {
        cap: if cap.is_some() { "lisa" } else { "level" }.into(),
        steps: cap,
        successes: k,
        episodes: n,
        success_rate: if n == 0 { 0.0 } else { k as f64 / n as f64 },
        ci95: [lo, hi],
        mean_steps_success: (k > 0)
            .then(|| ok.iter().map(|r| r.steps as f64).sum::<f64>() / k as f64),
    }
}

/// The longest episode of a dataset, in steps (0 for an empty one).
pub fn longest_episode(ds: &Dataset) -> u32 {
    ds.episode_offsets()
        .windows(2)
        .map(|w| (w[1] - w[0]) as u32)
        .max()
        .unwrap_or(0)
}

/// LISA's cap for a checkpoint: `explicit` if given, else twice the longest demonstration of
/// its training data. The dataset is looked for at the path the checkpoint records, as given
/// and relative to the run folder and its parents, and must be the one trained on (same data
/// hash). `Err(why)` when no cap can be had.
pub fn lisa_cap_for(
    ck: &LoadedCheckpoint,
    explicit: Option<u32>,
) -> std::result::Result<LisaCap, String> {
    if let Some(n) = explicit {
        return Ok(LisaCap {
            steps: n,
            longest_demo: None,
            source: "--lisa-cap".into(),
            note: format!("given: --lisa-cap {n}"),
        });
    }
    let recorded = PathBuf::from(&ck.meta.data.dir);
    let mut candidates = vec![recorded.clone()];
    if recorded.is_relative() {
        // The run folder is ck.dir's parent (ck.dir is RUN/ckpt).
        candidates.extend(
            ck.dir
                .ancestors()
                .skip(1)
                .take(5)
                .map(|a| a.join(&recorded)),
        );
    }
    let mut why = Vec::new();
    for c in candidates {
        if !c.join(crate::data::MANIFEST_FILE).exists() {
            continue;
        }
        match Dataset::open_unverified(&c) {
            Ok(ds) if ds.data_sha256() == ck.meta.data.sha256 => {
                let longest = longest_episode(&ds);
                return Ok(LisaCap {
                    steps: longest.saturating_mul(2),
                    longest_demo: Some(longest),
                    source: "dataset".into(),
                    note: format!(
                        "2 x {longest} steps: the longest of the {} demonstrations in {}, the checkpoint's training data",
                        ds.len_episodes(),
                        c.display()
                    ),
                });
            }
            Ok(_) => why.push(format!("{} holds other data (another hash)", c.display())),
            Err(e) => why.push(format!("{}: {e}", c.display())),
        }
    }
    Err(format!(
        "the checkpoint's training data {} was not found{}; give --lisa-cap N (2 x its longest demonstration)",
        ck.meta.data.dir,
        if why.is_empty() {
            String::new()
        } else {
            format!(" ({})", why.join("; "))
        }
    ))
}

/// `summary.json`: the figures of one evaluation. `records` (the episodes) is not part of the
/// JSON; it travels in `episodes.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    pub format: String,
    pub version: u32,
    /// The checkpoint folder.
    pub checkpoint: String,
    pub method: String,
    /// Optimizer steps of the checkpoint.
    pub train_iteration: u64,
    /// Gym id of the evaluated level.
    pub level: String,
    /// Level of the training data.
    pub trained_level: String,
    pub episodes: usize,
    /// Evaluation seed S.
    pub seed: u64,
    /// Level seeds `first_seed .. first_seed + episodes`.
    pub first_seed: u64,
    /// How the level seeds were chosen.
    pub seed_rule: String,
    pub sampler: SamplerSpec,
    /// `DDIM-10`, `DDPM-50`.
    pub sampler_name: String,
    /// Environments per lockstep chunk.
    pub chunk: usize,
    /// Worker threads used (the results do not depend on it).
    pub threads: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// 95% Wilson score interval of the success rate.
    pub ci95: [f64; 2],
    pub outcomes: OutcomeCounts,
    pub mean_return: f64,
    /// Mean episode length in steps.
    pub mean_steps: f64,
    /// Mean length of the successful episodes (`None` without successes).
    pub mean_steps_success: Option<f64>,
    /// LISA's step cap (`None`: unknown; see `lisa_cap_missing`).
    #[serde(default)]
    pub lisa_cap: Option<LisaCap>,
    /// Why there is no LISA cap, when there is none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lisa_cap_missing: Option<String>,
    /// Success under each step cap: the level's limit, then LISA's (when known). Empty in
    /// summaries written before the caps were reported.
    #[serde(default)]
    pub caps: Vec<CapResult>,
    /// The rephrase table the policy's instructions went through (`None`: the missions as
    /// they are).
    #[serde(default)]
    pub rephrase: Option<Rephrase>,
    /// Episodes whose instruction the table changed.
    #[serde(default)]
    pub rephrased_episodes: Option<usize>,
    /// Usage of the skills chosen during the evaluation (`None`: not applicable).
    pub codebook: Option<CodebookStats>,
    /// Plug-in MI between the selected code and instruction words, bits (`None`: not
    /// applicable).
    pub skill_word_mi_bits: Option<f64>,
    /// LISA's skill-word map of the evaluation (`None`: not applicable).
    pub skill_word_map: Option<SkillWordMap>,
    pub stop_words: Vec<String>,
    /// Why the skill statistics are absent, when they are.
    pub not_applicable: Option<String>,
    pub elapsed_s: f64,
    pub episodes_per_s: f64,
    pub steps_per_s: f64,
    pub lcsd_version: String,
    /// The episodes (also in `episodes.jsonl`).
    #[serde(skip)]
    pub records: Vec<EpisodeRecord>,
}

/// Per-code usage and the skill-word map of evaluated episodes. The codebook has `num_codes`
/// codes; a record selecting a skill outside it (from another checkpoint, or edited) is an
/// error naming the episode, the step, the skill and `num_codes`, never silently left out.
pub fn skill_stats(
    records: &[EpisodeRecord],
    num_codes: usize,
    stop: &StopWords,
) -> Result<(CodebookStats, SkillWordMap)> {
    for r in records {
        if let Some((t, s)) = r
            .skills
            .iter()
            .enumerate()
            .find(|(_, s)| s.0 as usize >= num_codes)
        {
            return Err(EvalError::Invalid(format!(
                "episode {} (seed {}) selects skill {} at step {t}, but the codebook has num_codes = {num_codes} codes (skills 0..={}); the episodes are not from a checkpoint of this codebook size",
                r.index,
                r.seed,
                s.0,
                num_codes.saturating_sub(1)
            )));
        }
    }
    let mut counts = vec![0u64; num_codes];
    for r in records {
        for (c, k) in counts.iter_mut().zip(count_codes(&r.skills, num_codes)) {
            *c += k;
        }
    }
    let map = SkillWordMap::build(
        records
            .iter()
            .map(|r| (r.instruction.as_str(), r.skills.as_slice())),
        num_codes,
        stop,
    );
    Ok((codebook_stats(&counts), map))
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
fn run_chunk(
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
    let (s_dim, l_dim) = (policy.cfg.state_dim, policy.cfg.text_dim);
    let mut active: Vec<usize> = (0..envs.len()).collect();
    let mut images = Vec::with_capacity(envs.len());
    let mut dirs = Vec::with_capacity(envs.len());
    let mut text = Vec::with_capacity(envs.len() * l_dim);
    let mut trackers = Vec::with_capacity(envs.len());
    while !active.is_empty() {
        images.clear();
        dirs.clear();
        text.clear();
        trackers.clear();
        for &i in &active {
            let r = &envs[i];
            images.push(r.env.obs());
            dirs.push(r.env.world.agent_dir);
            text.extend_from_slice(&r.text);
            trackers.push(r.tracker);
        }
        let obs = features
            .minigrid_vec(&images, &dirs)
            .map_err(crate::model::ModelError::from)?;
        debug_assert_eq!(obs.len(), active.len() * s_dim);
        let act = policy.act_slices(&obs, &text, &mut trackers, sampler, &mut rng)?;
        let discrete = act.discrete.as_ref().ok_or_else(|| {
            EvalError::ObsMismatch("the policy did not return discrete actions".into())
        })?;
        for (row, &i) in active.iter().enumerate() {
            let r = &mut envs[i];
            r.tracker = trackers[row];
            let a = Action::from_index(discrete[row] as u8).ok_or_else(|| {
                EvalError::ObsMismatch(format!(
                    "the policy chose action {} (BabyAI has {})",
                    discrete[row],
                    Action::COUNT
                ))
            })?;
            if let Some(k) = act.skills[row] {
                r.skills.push(k);
            }
            r.actions.push(a.index());
            let step = r.env.step(a);
            r.ret += step.reward;
            if step.reward > 0.0 {
                r.outcome = Some(Outcome::Success);
            } else if step.terminated {
                r.outcome = Some(Outcome::Failure);
            } else if step.truncated {
                r.outcome = Some(Outcome::Truncated);
            }
            if r.outcome.is_some() {
                let _ = done.send(1);
            }
        }
        active.retain(|&i| envs[i].outcome.is_none());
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

/// Runs an evaluation: loads the checkpoint, checks the level and the seeds, rolls out on all
/// cores, summarises, and writes `episodes.jsonl` and `summary.json` into `opts.out` if given.
/// `progress(done, total)` is called from the calling thread as episodes finish.
pub fn evaluate(opts: &EvalOptions, progress: &mut dyn FnMut(usize, usize)) -> Result<EvalSummary> {
    let ck = LoadedCheckpoint::load(&opts.checkpoint)?;
    evaluate_loaded(&ck, opts, progress)
}

/// [`evaluate`] on an already loaded checkpoint (`opts.checkpoint` is only recorded).
pub fn evaluate_loaded(
    ck: &LoadedCheckpoint,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<EvalSummary> {
    if opts.episodes == 0 {
        return Err(EvalError::Invalid("--episodes must be at least 1".into()));
    }
    crate::limits::check_count(
        "--episodes",
        opts.episodes as u64,
        crate::limits::MAX_EPISODES,
        "MAX_EPISODES",
    )
    .and_then(|()| crate::limits::check_threads("--threads", opts.threads))
    .map_err(|e| EvalError::Invalid(e.to_string()))?;
    let cfg = &ck.policy.cfg;
    let trained_level = ck.meta.data.level.clone();
    let level = match opts.level {
        Some(l) => l,
        None => Level::from_name(&trained_level).map_err(|e| {
            EvalError::Invalid(format!(
                "{}: the training data's level '{trained_level}' is not a BabyAI level this build generates ({e}); give --level",
                ck.dir.display()
            ))
        })?,
    };
    check_babyai_spaces(cfg, &ck.dir, level.gym_id())?;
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
        .unwrap_or_else(|| StopWords::for_level(level.short_name()));
    let threads = if opts.threads == 0 {
        crate::model::fused::default_threads()
    } else {
        opts.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| EvalError::Invalid(format!("cannot start {threads} threads: {e}")))?;
    let features = cfg.obs.build();
    let all: Vec<u64> = seeds.clone().collect();
    let chunks: Vec<(usize, &[u64])> = all.chunks(CHUNK).enumerate().collect();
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
                            features.as_ref(),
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
        level: level.gym_id().into(),
        trained_level,
        episodes: n,
        seed: opts.seed,
        first_seed: seeds.start,
        seed_rule: match opts.first_seed {
            Some(f) => format!("explicit: {f} + i"),
            None => format!("{EVAL_SEED_BASE} + seed * {EVAL_SEEDS_PER_RUN} + i"),
        },
        sampler,
        sampler_name: sampler_name(&sampler, cfg.diffusion_steps),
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

/// The folder name of a sampler's outputs when one evaluation covers several samplers:
/// `ddpm-50`, `ddim-10`, `ddim-10-eta0.5`.
pub fn sampler_slug(s: &SamplerSpec, diffusion_steps: usize) -> String {
    match *s {
        SamplerSpec::Ddpm => format!("ddpm-{diffusion_steps}"),
        SamplerSpec::Ddim { steps, eta } => {
            if eta == 0.0 {
                format!("ddim-{steps}")
            } else {
                format!("ddim-{steps}-eta{eta}")
            }
        }
    }
}

/// [`evaluate_loaded`] once per sampler, on the same level seeds and noise seeds (`opts.sampler`
/// is ignored; an empty `samplers` means the checkpoint's own). With `opts.out`, a single
/// sampler writes into `opts.out` itself and several write into `opts.out/SLUG/`
/// ([`sampler_slug`]). `progress(sampler index, done, total)` counts each sampler's episodes.
pub fn evaluate_samplers(
    ck: &LoadedCheckpoint,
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

/// Writes `bytes` to `path` atomically: a temporary file beside it (removed again if anything
/// fails), fsync, rename, fsync of the folder ([`crate::tmpfile::write_atomic`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::tmpfile::write_atomic(path, bytes).map_err(|e| EvalError::io(e.path, e.action)(e.err))
}

/// Creates an evaluation's output folder and checks that files can be written there, before
/// any rollout; removes the temporary files a killed evaluation left in it.
pub(crate) fn prepare_output(dir: &Path) -> Result<()> {
    crate::tmpfile::check_writable_dir(dir).map_err(|e| EvalError::io(e.path, e.action)(e.err))?;
    crate::tmpfile::sweep_stale(dir);
    Ok(())
}

/// Writes `DIR/episodes.jsonl` (one [`EpisodeRecord`] per line) and `DIR/summary.json`, each
/// atomically, the summary last.
pub fn write_outputs(dir: &Path, summary: &EvalSummary) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(EvalError::io(dir, "creating the output folder"))?;
    let mut lines = Vec::new();
    for r in &summary.records {
        serde_json::to_writer(&mut lines, r)
            .map_err(|e| EvalError::Invalid(format!("serialising episode {}: {e}", r.index)))?;
        lines.push(b'\n');
    }
    write_atomic(&dir.join(EPISODES_FILE), &lines)?;
    let json = serde_json::to_vec_pretty(summary)
        .map_err(|e| EvalError::Invalid(format!("serialising the summary: {e}")))?;
    write_atomic(&dir.join(SUMMARY_FILE), &json)
}

/// Reads an `episodes.jsonl`. A line that is not a complete record (a truncated or corrupt
/// file) is an error `FILE:LINE: problem`; so is an empty file. The file is read one line at a
/// time and each line is bounded ([`crate::limits::MAX_LINE_BYTES`]), as is the number of
/// records ([`crate::limits::MAX_EPISODES`]), so a corrupt file or a device (a symlink to
/// `/dev/zero`) is refused after at most that much, not read without end.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRecord>> {
    use crate::limits::{read_line_bounded, LineRead, MAX_EPISODES, MAX_LINE_BYTES};
    let file =
        std::fs::File::open(path).map_err(EvalError::io(path, "reading the episodes file"))?;
    let mut reader = std::io::BufReader::new(file);
    let corrupt = |line: usize, message: String| EvalError::Corrupt {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut out = Vec::new();
    let mut buf = Vec::new();
    // The first blank line before any record: an error once a record follows it (a file of
    // blank lines only is an empty file).
    let mut blank = None;
    for no in 1.. {
        let newline = match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES)
            .map_err(EvalError::io(path, "reading the episodes file"))?
        {
            LineRead::Eof => break,
            LineRead::Line { newline } => newline,
            LineRead::TooLong => {
                return Err(corrupt(
                    no,
                    crate::limits::line_too_long("an episodes file"),
                ));
            }
        };
        if no as u64 > MAX_EPISODES {
            return Err(corrupt(
                no,
                format!(
                    "more than {MAX_EPISODES} lines, the most episodes one evaluation holds (MAX_EPISODES in lcsd::limits)"
                ),
            ));
        }
        let Ok(line) = std::str::from_utf8(&buf) else {
            return Err(corrupt(
                no,
                "not UTF-8 text: not an episodes file, or a corrupt one".into(),
            ));
        };
        if line.trim().is_empty() {
            if !out.is_empty() {
                return Err(corrupt(
                    no,
                    "empty line where an episode record was expected".into(),
                ));
            }
            blank.get_or_insert(no);
            continue;
        }
        if let Some(b) = blank {
            return Err(corrupt(
                b,
                "empty line where an episode record was expected".into(),
            ));
        }
        let r: EpisodeRecord = serde_json::from_str(line).map_err(|e| {
            if !newline {
                corrupt(
                    no,
                    format!(
                        "incomplete last record ({e}): the file is truncated; rerun the evaluation"
                    ),
                )
            } else {
                corrupt(no, format!("not a valid episode record: {e}"))
            }
        })?;
        if r.actions.len() != r.steps || (!r.skills.is_empty() && r.skills.len() != r.steps) {
            return Err(corrupt(
                no,
                format!(
                    "episode {} has {} steps but {} actions and {} skills",
                    r.index,
                    r.steps,
                    r.actions.len(),
                    r.skills.len()
                ),
            ));
        }
        if !r.ret.is_finite() {
            return Err(corrupt(
                no,
                format!("episode {}: non-finite return", r.index),
            ));
        }
        out.push(r);
    }
    if out.is_empty() {
        return Err(corrupt(
            1,
            "the file holds no episode records (an empty evaluation file); rerun `lcsd eval --out`"
                .into(),
        ));
    }
    Ok(out)
}

/// Reads a `summary.json`, and its episodes from `episodes.jsonl` beside it when that exists.
pub fn read_summary(path: &Path) -> Result<EvalSummary> {
    let text = crate::limits::read_json_file_bounded(path)
        .map_err(EvalError::io(path, "reading the summary"))?;
    let mut s: EvalSummary = serde_json::from_str(&text).map_err(|e| EvalError::Corrupt {
        path: path.to_path_buf(),
        line: e.line(),
        message: format!("not a valid evaluation summary: {e}"),
    })?;
    if s.format != SUMMARY_FORMAT || s.version != SUMMARY_VERSION {
        return Err(EvalError::Corrupt {
            path: path.to_path_buf(),
            line: 1,
            message: format!(
                "format {:?} version {} (expected {SUMMARY_FORMAT:?} version {SUMMARY_VERSION})",
                s.format, s.version
            ),
        });
    }
    let episodes = path.with_file_name(EPISODES_FILE);
    if episodes.exists() {
        s.records = read_episodes(&episodes)?;
    }
    Ok(s)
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

    fn record(i: usize) -> EpisodeRecord {
        EpisodeRecord {
            index: i,
            seed: 10 + i as u64,
            instruction: "go to the red ball".into(),
            rephrased: None,
            success: i.is_multiple_of(2),
            outcome: if i.is_multiple_of(2) {
                Outcome::Success
            } else {
                Outcome::Truncated
            },
            steps: 2,
            ret: 0.5,
            max_steps: 64,
            skills: vec![SkillId(1), SkillId(i as u32 % 3)],
            actions: vec![2, 0],
        }
    }

    #[test]
    fn episodes_roundtrip_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("episodes.jsonl");
        let mut text = String::new();
        for i in 0..3 {
            text.push_str(&serde_json::to_string(&record(i)).unwrap());
            text.push('\n');
        }
        std::fs::write(&p, &text).unwrap();
        let back = read_episodes(&p).unwrap();
        assert_eq!(back, (0..3).map(record).collect::<Vec<_>>());
        assert!(text.contains("\"return\":0.5"), "{text}");

        // Truncated in the middle of the last line.
        std::fs::write(&p, &text[..text.len() - 20]).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(
            e.contains("episodes.jsonl:3: incomplete last record"),
            "{e}"
        );
        assert!(e.contains("truncated"), "{e}");
        // A corrupt line in the middle.
        let bad = text.replacen("\"seed\":11", "\"seed\":\"x\"", 1);
        std::fs::write(&p, &bad).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(
            e.contains("episodes.jsonl:2: not a valid episode record"),
            "{e}"
        );
        // Inconsistent lengths.
        let mut r = record(0);
        r.steps = 5;
        std::fs::write(&p, serde_json::to_string(&r).unwrap() + "\n").unwrap();
        assert!(read_episodes(&p)
            .unwrap_err()
            .to_string()
            .contains(":1: episode 0 has 5 steps"));
        // Empty.
        std::fs::write(&p, "").unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains(":1: the file holds no episode records"), "{e}");
        // Missing.
        let e = read_episodes(&dir.path().join("nope.jsonl")).unwrap_err();
        assert!(matches!(e, EvalError::Io { .. }));
    }

    /// Issue 10 item 9: `episodes.jsonl` is read one bounded line at a time: a device without
    /// end (a symlink to `/dev/zero`) and a file whose second line is over the limit are refused
    /// quickly, naming the file, the line, the limit and its constant; blank lines keep their
    /// old meaning.
    #[test]
    fn episodes_file_is_read_in_bounded_lines_item9() {
        use crate::limits::MAX_LINE_BYTES;
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("zero.jsonl");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = read_episodes(&zero).unwrap_err().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(
            e.contains(
                "zero.jsonl:1: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"
            ),
            "{e}"
        );
        let p = dir.path().join("episodes.jsonl");
        let mut text = serde_json::to_string(&record(0)).unwrap();
        text.push('\n');
        text.push_str(&" ".repeat(MAX_LINE_BYTES + 1));
        text.push('\n');
        std::fs::write(&p, &text).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(
            e.contains("episodes.jsonl:2: line longer than") && e.contains("MAX_LINE_BYTES"),
            "{e}"
        );
        // Exactly at the limit is a line like any other (here: blank after a record).
        text.truncate(text.len() - 2);
        text.push('\n');
        std::fs::write(&p, &text).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl:2: empty line"), "{e}");
        // Blank lines before a record, and a file of blank lines only.
        let one = serde_json::to_string(&record(0)).unwrap();
        std::fs::write(&p, format!("\n \n{one}\n")).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl:1: empty line"), "{e}");
        std::fs::write(&p, "\n \n").unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains(":1: the file holds no episode records"), "{e}");
        // A line that is not UTF-8, and CRLF line ends (read as before).
        let mut bytes = format!("{one}\n").into_bytes();
        bytes.extend_from_slice(b"\xff\xfe\n");
        std::fs::write(&p, &bytes).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl:2: not UTF-8"), "{e}");
        std::fs::write(&p, format!("{one}\r\n{one}\r\n")).unwrap();
        assert_eq!(read_episodes(&p).unwrap().len(), 2);
    }

    #[test]
    fn caps_count_successes_within_the_cap() {
        let mut recs: Vec<EpisodeRecord> = (0..4).map(record).collect();
        // Successes: episodes 0 (2 steps) and 2; make episode 2 long.
        recs[2].steps = 50;
        recs[2].actions = vec![2; 50];
        recs[2].skills = vec![SkillId(0); 50];
        let level = cap_result(&recs, None);
        assert_eq!(
            (level.cap.as_str(), level.successes, level.episodes),
            ("level", 2, 4)
        );
        assert_eq!(level.success_rate, 0.5);
        assert_eq!(level.mean_steps_success, Some(26.0));
        assert_eq!(level.ci95, {
            let (a, b) = wilson(2, 4, Z_95);
            [a, b]
        });
        // A cap of 10 steps keeps episode 0 only; a cap equal to the length keeps both.
        let lisa = cap_result(&recs, Some(10));
        assert_eq!(
            (lisa.cap.as_str(), lisa.steps, lisa.successes),
            ("lisa", Some(10), 1)
        );
        assert_eq!(lisa.mean_steps_success, Some(2.0));
        assert_eq!(cap_result(&recs, Some(50)).successes, 2);
        assert_eq!(cap_result(&recs, Some(1)).mean_steps_success, None);
        assert_eq!(cap_result(&[], None).success_rate, 0.0);
    }

    #[test]
    fn old_records_load_and_rephrased_is_optional() {
        let r = record(0);
        let line = serde_json::to_string(&r).unwrap();
        assert!(!line.contains("rephrased"), "{line}");
        let mut r2 = record(1);
        r2.rephrased = Some("walk to the red sphere".into());
        let line2 = serde_json::to_string(&r2).unwrap();
        assert!(line2.contains("\"rephrased\":\"walk to the red sphere\""));
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&line2).unwrap(), r2);
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&line).unwrap(), r);
    }

    #[test]
    fn slugs() {
        assert_eq!(sampler_slug(&SamplerSpec::Ddpm, 50), "ddpm-50");
        assert_eq!(sampler_slug(&SamplerSpec::default(), 50), "ddim-10");
        assert_eq!(
            sampler_slug(&SamplerSpec::Ddim { steps: 5, eta: 0.5 }, 50),
            "ddim-5-eta0.5"
        );
    }

    #[test]
    fn stats_of_records() {
        let recs: Vec<EpisodeRecord> = (0..3).map(record).collect();
        let (cs, map) = skill_stats(&recs, 4, &StopWords::for_level("GoToSeq")).unwrap();
        assert_eq!(cs.counts, vec![1, 4, 1, 0]);
        assert_eq!(cs.dead, vec![3]);
        assert_eq!(map.words, vec!["ball", "red"]);
        assert_eq!(map.count(1, "red"), 4);
    }

    /// Issue 10 item 12: a skill outside the codebook is refused, naming it and num_codes.
    #[test]
    fn skills_outside_the_codebook_are_refused_item12() {
        let recs: Vec<EpisodeRecord> = (0..3).map(record).collect();
        let top = recs
            .iter()
            .flat_map(|r| r.skills.iter().map(|s| s.0 as usize))
            .max()
            .unwrap();
        let stop = StopWords::for_level("GoToSeq");
        assert!(skill_stats(&recs, top + 1, &stop).is_ok());
        let e = skill_stats(&recs, top, &stop).unwrap_err().to_string();
        assert!(
            e.contains(&format!("selects skill {top}"))
                && e.contains(&format!("num_codes = {top}")),
            "{e}"
        );
    }
}
