//! lcsd: language-conditioned skill discovery.
//!
//! The library holds everything that is not a front end: the BabyAI environment (`env`), datasets
//! (`data`), and (in later modules) the model, trainer, evaluator and the explorer's session core.

// On wasm32-unknown-unknown (the web explorer) std's `File` is a stub without `Drop`, so the
// explicit `drop(file)` that closes a file before a rename elsewhere reads as a no-op there.
#![cfg_attr(target_arch = "wasm32", allow(clippy::drop_non_drop))]

pub mod bench;
pub mod checkpoint;
pub mod data;
pub mod env;
pub mod eval;
pub mod experiment;
pub mod frontend;
pub mod limits;
pub mod model;
pub mod report;
pub mod sample_data;
pub mod session;
pub mod suggest;
pub mod text;
pub mod tmpfile;
pub mod train;
pub mod vfs;
