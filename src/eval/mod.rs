//! Evaluation (SPEC.md §6): rollouts of a checkpoint on level seeds disjoint from its training
//! seeds, success rates with confidence intervals, codebook statistics, LISA's skill-word map
//! and its mutual information, and language-reconstruction retrieval.
//!
//! * [`embedding`]: a seeded sample of the skill encoder's outputs and the codebook's vectors
//!   ([`encoder_sample`]), for the 2-D embedding view.
//! * [`pmi`]: lift and PMI of the skill-word map (the `lift` and `pmi` [`MapNorm`]s).
//! * [`stats`]: the arithmetic (codebook usage and collapse, the skill-word map, MI, retrieval,
//!   the Wilson interval), on plain counts and vectors.
//! * [`step`]: one batched rollout step ([`step_batch`]) and how an episode ends
//!   ([`Outcome`]), shared by the evaluator and the explorer.
//! * [`rollout`]: [`evaluate`] (parallel, deterministic rollouts in lockstep chunks; success
//!   under the level's step limit and LISA's cap), [`evaluate_samplers`].
//! * [`records`]: `episodes.jsonl` and `summary.json` ([`EpisodeRecord`], [`EvalSummary`]), the
//!   step caps, and their writers and readers.
//! * [`sampler`]: samplers as the command line names them.
//! * [`rephrase`]: rephrase tables (`--rephrase FILE`) for instructions the policy never saw.
//! * [`dataset`]: skill statistics and language retrieval of a checkpoint on a dataset's
//!   episodes ([`dataset_report`]).
//!
//! Checkpoints are opened by [`crate::checkpoint::Checkpoint::open`].

pub mod dataset;
pub mod embedding;
pub mod error;
pub mod pmi;
pub mod records;
pub mod rephrase;
pub mod rollout;
pub mod sampler;
pub mod stats;
pub mod step;

pub use dataset::{
    dataset_report, dataset_report_of, dataset_skill_stats, dataset_skills, language_report,
    DatasetReport,
};
pub use embedding::{encoder_sample, EncodedStep, EncoderSample};
pub use error::EvalError;
pub use records::{
    cap_result, lisa_cap_for, longest_episode, read_episodes, read_summary, skill_stats,
    write_outputs, CapResult, EpisodeRecord, EvalSummary, LisaCap, OutcomeCounts, EPISODES_FILE,
    SUMMARY_FILE,
};
pub use rephrase::{Rephrase, RephraseRule};
pub use rollout::{
    eval_seeds, evaluate, evaluate_loaded, evaluate_samplers, EvalOptions, CHUNK,
    EVAL_SEEDS_PER_RUN, EVAL_SEED_BASE,
};
pub use sampler::{parse_sampler, sampler_name, sampler_slug};
pub use stats::{
    codebook_stats, count_codes, instruction_words, retrieval, wilson, CodebookStats, MapNorm,
    Retrieval, SkillWordMap, StopWords, Z_95,
};
pub use step::{step_batch, Actor, Outcome, Step};
