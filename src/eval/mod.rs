//! Evaluation (SPEC.md §6): rollouts of a checkpoint on level seeds disjoint from its training
//! seeds, success rates with confidence intervals, codebook statistics, LISA's skill-word map
//! and its mutual information, and language-reconstruction retrieval.
//!
//! * [`stats`]: the arithmetic (codebook usage and collapse, the skill-word map, MI, retrieval,
//!   the Wilson interval), on plain counts and vectors.
//! * [`load`]: a checkpoint ready to act ([`LoadedCheckpoint`]) and the space checks.
//! * [`rollout`]: [`evaluate`] (parallel, deterministic rollouts; success under the level's
//!   step limit and LISA's cap), [`evaluate_samplers`], `episodes.jsonl` and `summary.json`
//!   and their readers.
//! * [`rephrase`]: rephrase tables (`--rephrase FILE`) for instructions the policy never saw.
//! * [`dataset`]: skill statistics and language retrieval of a checkpoint on a dataset's
//!   episodes ([`dataset_report`]).

pub mod dataset;
pub mod error;
pub mod load;
pub mod rephrase;
pub mod rollout;
pub mod stats;

pub use dataset::{
    dataset_report, dataset_skill_stats, dataset_skills, language_report, DatasetReport,
};
pub use error::EvalError;
pub use load::{check_babyai_spaces, parse_sampler, sampler_name, LoadedCheckpoint};
pub use rephrase::{Rephrase, RephraseRule};
pub use rollout::{
    cap_result, eval_seeds, evaluate, evaluate_loaded, evaluate_samplers, lisa_cap_for,
    longest_episode, read_episodes, read_summary, sampler_slug, skill_stats, write_outputs,
    CapResult, EpisodeRecord, EvalOptions, EvalSummary, LisaCap, Outcome, OutcomeCounts, CHUNK,
    EPISODES_FILE, EVAL_SEEDS_PER_RUN, EVAL_SEED_BASE, SUMMARY_FILE,
};
pub use stats::{
    codebook_stats, count_codes, instruction_words, retrieval, wilson, CodebookStats, MapNorm,
    Retrieval, SkillWordMap, StopWords, Z_95,
};
