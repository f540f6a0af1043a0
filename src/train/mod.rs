//! Training: trajectory batching (`batch`), the configuration (`config`) and the training loop
//! with its metrics log and checkpoints (`trainer`).

pub mod batch;
pub mod config;
pub mod rundir;
pub mod trainer;

pub use batch::{BatchLimit, TrajBatch, TrajBatcher, TrajSlice};
pub use config::TrainConfig;
pub use trainer::{
    resolve_ckpt_dir, train, CheckpointMeta, DataId, EncoderId, Progress, TrainError, TrainOptions,
    TrainSummary, WeightFile,
};
