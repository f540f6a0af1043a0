//! Training: trajectory batching (`batch`); the training loop, configuration, metrics log and
//! checkpoints are built on the model in `crate::model`.

pub mod batch;

pub use batch::{TrajBatch, TrajBatcher, TrajSlice};
