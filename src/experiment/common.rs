//! What every part of the experiment shares: the fixed seeds and names, the error type, and
//! the file helpers (bounded reads, atomic writes, level and method names).

use crate::env::babyai::Level;
use crate::model::Method;
use std::path::{Path, PathBuf};

/// First level seed of the held-out retrieval demonstrations: far from the training seeds
/// (`0..N`) and outside the evaluation range `[1e9, 2e9)`.
pub const HELDOUT_SEED: u64 = 500_000_000;
/// First level seed of the training demonstrations.
pub const DATA_SEED: u64 = 0;
/// `format` of a results row.
pub const ROW_FORMAT: &str = "lcsd-experiment-row";
/// Its version (the first session's rows, without `format`, are version 1: [`super::v1`]).
pub const ROW_VERSION: u32 = 2;
/// The committed results file.
pub const DEFAULT_RESULTS: &str = "docs/experiment/results.jsonl";
/// The committed protocol.
pub const DEFAULT_PROTOCOL: &str = "docs/experiment/protocol.toml";
/// Marker lines around the generated tables in the README.
pub const TABLE_BEGIN: &str = "<!-- experiment-table:begin -->";
pub const TABLE_END: &str = "<!-- experiment-table:end -->";
/// The method name of the uniformly random floor's cells.
pub const RANDOM: &str = "random";

/// The evaluation slug of a Decision-Transformer cell: it acts by argmax, so it has one
/// evaluation whatever the protocol's samplers (the table shows it in the first sampler's
/// columns).
pub const DT_SLUG: &str = "argmax";
/// What the canonical protocol JSON is tagged with (part of the hash).
pub(super) const HASH_FORMAT: &str = "lcsd-experiment-protocol/2";

/// Everything that can go wrong in an experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Data(#[from] crate::data::DataError),
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    #[error("{}: {msg}", .path.display())]
    File { path: PathBuf, msg: String },
    #[error("{0}")]
    Config(String),
}

pub(super) type Result<T> = std::result::Result<T, ExperimentError>;

pub(super) fn file_err(path: &Path, msg: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File {
        path: path.to_path_buf(),
        msg: msg.to_string(),
    }
}

pub(super) fn config_err(msg: impl Into<String>) -> ExperimentError {
    ExperimentError::Config(msg.into())
}

/// A configuration file (the protocol, its `train_file`), read whole through
/// [`crate::limits::MAX_CONFIG_FILE_BYTES`].
pub(super) fn read_config(path: &Path) -> Result<String> {
    crate::limits::read_to_string_bounded(
        path,
        crate::limits::MAX_CONFIG_FILE_BYTES,
        "MAX_CONFIG_FILE_BYTES",
    )
    .map_err(|e| file_err(path, e))
}

/// A JSON file this module wrote to reuse later (`train_done.json`, `heldout.json`), read
/// through [`crate::limits::MAX_JSON_FILE_BYTES`]: `None` when it is missing, unreadable or
/// does not parse (it is then made again), an error when it is over the limit (something else
/// stands there: a file lcsd never writes, a device).
pub(super) fn read_cached<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<T>> {
    match crate::limits::read_json_file_bounded(path) {
        Ok(t) => Ok(serde_json::from_str(&t).ok()),
        Err(e) if e.kind() == std::io::ErrorKind::FileTooLarge => Err(file_err(path, e)),
        Err(_) => Ok(None),
    }
}

pub(super) fn parse_level(s: &str) -> Result<Level> {
    Level::from_name(s).map_err(|e| config_err(e.to_string()))
}

pub(super) fn parse_method(s: &str) -> Result<Option<Method>> {
    if s == RANDOM {
        return Ok(None);
    }
    s.parse::<Method>()
        .map(Some)
        .map_err(|e| config_err(format!("method {s}: {e}")))
}

pub(super) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    // The evaluator's: temporary file beside it, fsync, rename.
    Ok(crate::eval::rollout::write_atomic(path, bytes)?)
}
