//! Datasets of BabyAI expert demonstrations.
//!
//! A dataset is a directory holding `data.safetensors` (flat step arrays and per-episode arrays)
//! and `manifest.json` (level, generator, seeds, evaluation seed policy, counts, tensor specs and
//! the SHA-256 of the data file). `docs/data-format.md` specifies the format (version 1).
//!
//! * [`DatasetWriter`] / [`write_dataset`] build the flat buffers once and write them atomically
//!   (temporary file, fsync, rename; manifest last).
//! * [`Dataset::open`] memory-maps the data file, validates it against the schema and the manifest
//!   (including its hash; [`Dataset::open_unverified`] skips the hash) and serves zero-copy
//!   [`EpisodeView`]s.
//! * [`DatasetInfo::compute`] summarises a dataset for a text or JSON report.
//! * [`seeds_overlap`] checks evaluation seeds against the training seeds a manifest records.

mod dataset;
mod episode;
mod error;
mod format;
pub mod generate;
mod info;
mod manifest;

#[cfg(test)]
mod tests;

pub use dataset::Dataset;
pub use episode::{as_images, images_as_bytes, Episode, EpisodeView, Image};
pub use episode::{ACTION_NAMES, IMAGE_BYTES, NUM_ACTIONS, NUM_DIRECTIONS};
pub use error::DataError;
pub use format::{write_dataset, DatasetMeta, DatasetSummary, DatasetWriter};
pub use format::{
    T_ACTIONS, T_DIRECTIONS, T_EPISODE_MAX_STEPS, T_EPISODE_OFFSETS, T_EPISODE_SEEDS,
    T_EPISODE_SUCCESS, T_INSTRUCTIONS, T_INSTRUCTION_OFFSETS, T_OBSERVATIONS,
};
pub use generate::{
    demo_episode, generate_demos, write_bot_dataset, BotDatasetSummary, FailedSeed, GenConfig,
    GenOutput,
};
pub use info::{instruction_template, DatasetInfo, CONNECTIVES, LENGTH_BINS, TOP_TEMPLATES};
pub use info::{ActionCount, ConnectiveCount, LengthBin, LengthStats, TemplateCount};
pub use manifest::{seeds_overlap, EvalSeedPolicy, Manifest, SeedSet, TensorSpec};
pub use manifest::{
    DATA_FILE, DEFAULT_EVAL_SEED_END, DEFAULT_EVAL_SEED_START, FORMAT_NAME, FORMAT_VERSION,
    MANIFEST_FILE,
};
