//! Training: trajectory batching (`batch`), the configuration (`config`), the training loop
//! with its metrics log (`trainer`) and the run folder's crash safety (`rundir`). The checkpoint
//! format it writes is [`crate::checkpoint`]'s.

pub mod batch;
pub mod config;
pub mod rundir;
pub mod trainer;

pub use batch::{BatchLimit, TrajBatch, TrajBatcher, TrajSlice};
pub use config::TrainConfig;
pub use trainer::{train, Progress, TrainError, TrainOptions, TrainSummary};
// The integration tests name these by their old paths.
pub use crate::checkpoint::{CheckpointMeta, WeightFile};
