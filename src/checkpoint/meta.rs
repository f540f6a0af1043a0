//! `checkpoint.json`: what a checkpoint folder's weights are (method, text encoder, dataset,
//! training configuration, iteration, hashes of the weight files), how it is read and checked,
//! and how a checkpoint folder is written (weights first, fsynced, `checkpoint.json` last and
//! atomically, so a folder holding `checkpoint.json` always holds a whole checkpoint).

use super::error::{CheckpointError, Result};
use super::layout::{resolve_dir, META_FILE, MODEL_FILE, OPTIMIZER_FILE};
use crate::env::babyai::Level;
use crate::model::Model;
// The training configuration is a leaf (it depends only on `model`), not the trainer.
use crate::train::config::TrainConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Format name of `checkpoint.json`.
pub const RUN_FORMAT: &str = "lcsd-checkpoint";
/// Its version.
pub const RUN_VERSION: u32 = 1;

/// Which text encoder made the embeddings a checkpoint was trained on.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncoderId {
    /// What `load_encoder` was given (`builtin`, `bert:PATH`, ...).
    pub spec: String,
    pub name: String,
    pub dim: usize,
    /// SHA-256 of the encoder's weights/vocabulary/parameters.
    pub fingerprint: String,
}

/// The dataset a run was trained on.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataId {
    pub dir: String,
    /// Stored as the gym id (`"BabyAI-GoToSeq-v0"`).
    pub level: Level,
    pub sha256: String,
    pub episodes: usize,
    pub steps: usize,
    /// The dataset's level seeds (evaluation must use others).
    pub seeds: crate::data::SeedSet,
}

/// `checkpoint.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: String,
    pub version: u32,
    pub method: String,
    pub text_encoder: EncoderId,
    pub data: DataId,
    pub config: TrainConfig,
    /// Optimizer steps done.
    pub iteration: u64,
    /// Epoch of the next step.
    pub epoch: u64,
    /// Index of the next batch within that epoch.
    pub batch_in_epoch: usize,
    pub lcsd_version: String,
    /// The last step's figures (losses, codes used, perplexity, MI).
    pub last: Option<serde_json::Value>,
    /// SHA-256 and size of each weight file of the folder (`model.safetensors`, and
    /// `optimizer.safetensors` where written), checked by [`CheckpointMeta::verify_weight_file`]
    /// before the file is used. Checkpoints written before it was recorded have none and load
    /// unchecked (their tensors are still checked finite).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<Vec<WeightFile>>,
}

/// A weight file of a checkpoint folder as it was written.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct WeightFile {
    /// File name inside the checkpoint folder (`model.safetensors`).
    pub name: String,
    /// SHA-256 of its bytes, lowercase hex.
    pub sha256: String,
    pub bytes: u64,
}

impl WeightFile {
    /// Hashes `dir/name` as it is on disk now.
    pub fn of(dir: &Path, name: &str) -> Result<WeightFile> {
        let path = dir.join(name);
        let bytes =
            crate::vfs::read(&path).map_err(CheckpointError::io(&path, "reading the weights"))?;
        Ok(WeightFile {
            name: name.to_string(),
            sha256: sha256_hex(&bytes),
            bytes: bytes.len() as u64,
        })
    }
}

fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The first 12 hex digits of a hash, for messages.
pub(crate) fn short(h: &str) -> &str {
    &h[..h.len().min(12)]
}

impl CheckpointMeta {
    /// Reads and checks `DIR/checkpoint.json` (DIR is a run's `ckpt/` folder, or the run folder;
    /// see [`resolve_dir`]). Returns the checkpoint folder and its description.
    pub fn load(dir: &Path) -> Result<(PathBuf, CheckpointMeta)> {
        let dir = resolve_dir(dir);
        let path = dir.join(META_FILE);
        let text = crate::limits::read_json_file_bounded(&path)
            .map_err(CheckpointError::io(&path, "reading the checkpoint"))?;
        let bad = |e: serde_json::Error| {
            CheckpointError::invalid(
                &path,
                format!("not a valid lcsd checkpoint description: {e}"),
            )
        };
        let mut value: serde_json::Value = serde_json::from_str(&text).map_err(bad)?;
        // Checkpoints of older versions: the options they did not know take the values they
        // trained with.
        if let Some(m) = value.pointer_mut("/config/model") {
            crate::model::ModelConfig::upgrade_stored(m);
        }
        // A `lisa` checkpoint from before the DT presets: its top-level name follows the
        // upgraded configuration's (`diffusion-lisa`).
        let upgraded = value
            .pointer("/config/model/method")
            .and_then(|m| serde_json::from_value::<crate::model::Method>(m.clone()).ok());
        if let (Some(m), Some(top)) = (upgraded, value.get_mut("method")) {
            if m.old_name().is_some() && top.as_str() == m.old_name() {
                *top = serde_json::json!(m.name());
            }
        }
        let meta: CheckpointMeta = serde_json::from_value(value).map_err(bad)?;
        if meta.format != RUN_FORMAT || meta.version != RUN_VERSION {
            return Err(CheckpointError::invalid(
                path,
                format!(
                    "format {:?} version {} (expected {RUN_FORMAT:?} version {RUN_VERSION})",
                    meta.format, meta.version
                ),
            ));
        }
        Ok((dir, meta))
    }

    /// Checks `dir/name` (a weight file of this checkpoint folder) against the SHA-256 and size
    /// `checkpoint.json` records for it: every loader calls this before reading the file. A
    /// checkpoint that records none (written before hashes were) passes unchecked.
    pub fn verify_weight_file(&self, dir: &Path, name: &str) -> Result<()> {
        let Some(want) = self
            .weights
            .as_ref()
            .and_then(|w| w.iter().find(|f| f.name == name))
        else {
            return Ok(());
        };
        // At most the recorded size is read: a larger file (or a device) is refused unread.
        let path = dir.join(name);
        let bytes = crate::limits::read_bounded(
            &path,
            want.bytes,
            "the size checkpoint.json records for it: the file was changed or is corrupt",
        )
        .map_err(CheckpointError::io(&path, "reading the weights"))?;
        let found = WeightFile {
            name: name.to_string(),
            sha256: sha256_hex(&bytes),
            bytes: bytes.len() as u64,
        };
        if found.sha256 != want.sha256 || found.bytes != want.bytes {
            return Err(CheckpointError::invalid(
                path,
                format!(
                    "{name} is {} bytes / sha256 {}… but checkpoint.json records {} bytes / sha256 {}…: the file was changed or is corrupt",
                    found.bytes,
                    short(&found.sha256),
                    want.bytes,
                    short(&want.sha256)
                ),
            ));
        }
        Ok(())
    }
}

/// fsyncs a file that something else wrote.
fn sync_file(path: &Path) -> Result<()> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(CheckpointError::io(path, "syncing"))
}

/// Writes a whole checkpoint into the (existing) folder `dir`: `model.safetensors`, then
/// `optimizer.safetensors` when `optimizer` holds the optimizer's state (a snapshot has none),
/// each fsynced, then `checkpoint.json` (`meta` with the hashes of those files) atomically and
/// last, so that `dir` is complete exactly when `checkpoint.json` is there. Publishing the
/// folder (the swap of `ckpt.new/` into `ckpt/`) is the run folder's business
/// (`train::rundir`).
pub fn write_dir(
    dir: &Path,
    model: &Model,
    optimizer: Option<&[(String, candle_core::Tensor)]>,
    meta: &CheckpointMeta,
) -> Result<()> {
    let model_path = dir.join(MODEL_FILE);
    model.save(&model_path)?;
    sync_file(&model_path)?;
    let mut weights = vec![WeightFile::of(dir, MODEL_FILE)?];
    if let Some(tensors) = optimizer {
        let data: Vec<(&str, &candle_core::Tensor)> =
            tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let opt_path = dir.join(OPTIMIZER_FILE);
        safetensors::tensor::serialize_to_file(data, None, &opt_path)
            .map_err(|e| CheckpointError::invalid(&opt_path, format!("writing: {e}")))?;
        sync_file(&opt_path)?;
        weights.push(WeightFile::of(dir, OPTIMIZER_FILE)?);
    }
    let meta = CheckpointMeta {
        weights: Some(weights),
        ..meta.clone()
    };
    let path = dir.join(META_FILE);
    let json = serde_json::to_vec_pretty(&meta)
        .map_err(|e| CheckpointError::invalid(&path, format!("serialising: {e}")))?;
    crate::tmpfile::write_atomic(&path, &json).map_err(|e| CheckpointError::Io {
        path: e.path,
        action: e.action,
        err: e.err,
    })
}
