//! The checkpoint format's one home: what a trained model is on disk and how it is opened.
//!
//! * [`layout`]: the folders and files of a run and a checkpoint folder, and the rule that
//!   turns `RUN` or `RUN/ckpt` into the checkpoint folder (pure path functions, also used by
//!   the web build).
//! * [`meta`]: `checkpoint.json` ([`CheckpointMeta`]: method, text encoder [`EncoderId`],
//!   dataset [`DataId`], training configuration, iteration, weight-file hashes
//!   [`WeightFile`]), its reader and checks, and [`write_dir`], which writes a whole
//!   checkpoint folder (weights fsynced, `checkpoint.json` atomically and last).
//! * [`weights`]: `model.safetensors` (`Model::save`, `Model::load`, `Model::load_weights`,
//!   [`read_checkpoint`]).
//! * [`Checkpoint::open`]: the one way a reader (evaluation, the explorer, `check`, the
//!   experiment, the command line) gets a checkpoint ready to act, with every check: the
//!   description, the recorded hashes, the weights (format, shapes, finite values), weights
//!   and description from the same run (text dimension, method), BabyAI's observation and
//!   action spaces, the feature map, the text encoder's fingerprint and dimension.
//!
//! Errors are [`CheckpointError`]s that name the file or folder and the problem.

pub mod error;
pub mod layout;
pub mod meta;
pub mod weights;

pub use error::CheckpointError;
pub use meta::{write_dir, CheckpointMeta, DataId, EncoderId, WeightFile, RUN_FORMAT, RUN_VERSION};
pub use weights::{read_checkpoint, CHECKPOINT_FORMAT, CHECKPOINT_VERSION};

use crate::data::Dataset;
use crate::env::grid::Action;
use crate::model::{ActionSpec, Model, ModelConfig, ObsFeatures, ObsSpec, Policy};
use crate::text::{load_encoder, EmbeddingCache};
use error::Result;
use layout::{resolve_dir, META_FILE, MODEL_FILE};
use meta::short;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A checkpoint ready to act: its folder and description, the inference policy
/// (single-threaded fused inference: the evaluator parallelises over environments instead),
/// the embedding cache of its text encoder and its observation features.
pub struct Checkpoint {
    /// The checkpoint folder (`RUN/ckpt`).
    pub dir: PathBuf,
    pub meta: CheckpointMeta,
    pub policy: Policy,
    pub cache: Arc<EmbeddingCache>,
    pub features: Box<dyn ObsFeatures>,
}

impl Checkpoint {
    /// Opens `path` (a run folder or its `ckpt/` folder) and checks everything a reader relies
    /// on; see the [module documentation](self).
    pub fn open(path: &Path) -> Result<Checkpoint> {
        if !crate::vfs::exists(path) {
            return Err(CheckpointError::NotFound {
                path: path.to_path_buf(),
            });
        }
        if !crate::vfs::exists(&resolve_dir(path).join(META_FILE)) {
            return Err(CheckpointError::NotACheckpoint {
                path: path.to_path_buf(),
            });
        }
        let (dir, meta) = CheckpointMeta::load(path)?;
        let weights = dir.join(MODEL_FILE);
        if !crate::vfs::exists(&weights) {
            return Err(CheckpointError::MissingWeights { path: weights });
        }
        meta.verify_weight_file(&dir, MODEL_FILE)?;
        let model = Model::load(&weights)?;
        let policy = model.policy()?.with_fused_threads(1);
        let cfg = &policy.cfg;
        if cfg.text_dim != meta.text_encoder.dim {
            return Err(CheckpointError::mismatch(
                &dir,
                format!(
                    "the weights take {}-d text embeddings, but checkpoint.json names text encoder {} with {}-d embeddings: the weights come from another run",
                    cfg.text_dim, meta.text_encoder.name, meta.text_encoder.dim
                ),
            ));
        }
        if cfg.method.name() != meta.method {
            return Err(CheckpointError::mismatch(
                &dir,
                format!(
                    "the weights are a {} model but checkpoint.json says {}: the files come from different runs",
                    cfg.method, meta.method
                ),
            ));
        }
        check_babyai_spaces(cfg, &dir)?;
        let features = cfg.obs.build();
        if features.dim() != cfg.state_dim {
            return Err(CheckpointError::mismatch(
                &dir,
                format!(
                    "observation features {} have {} values but the model takes {}",
                    features.name(),
                    features.dim(),
                    cfg.state_dim
                ),
            ));
        }
        let cache = open_encoder(&dir, &meta)?;
        if cache.dim() != cfg.text_dim {
            return Err(CheckpointError::mismatch(
                &dir,
                format!(
                    "the model takes {}-d text embeddings but its text encoder {} gives {}-d ones",
                    cfg.text_dim,
                    meta.text_encoder.name,
                    cache.dim()
                ),
            ));
        }
        Ok(Checkpoint {
            dir,
            meta,
            policy,
            cache: Arc::new(cache),
            features,
        })
    }

    /// The model configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.policy.cfg
    }

    /// Checks that the observations of `ds` are readable by this checkpoint's feature map.
    pub fn check_dataset(&self, ds: &Dataset) -> Result<()> {
        let Some(ep) = ds.iter().find(|e| !e.is_empty()) else {
            return Ok(());
        };
        self.features
            .minigrid_vec(&ep.images[..1], &ep.directions[..1])
            .map_err(|e| {
                CheckpointError::mismatch(
                    ds.dir(),
                    format!(
                        "its observations do not fit the checkpoint's {} features: {e}",
                        self.features.name()
                    ),
                )
            })?;
        Ok(())
    }
}

/// Checks that a model reads BabyAI's observations (a MiniGrid 7×7×3 view and the direction)
/// and emits its 7 discrete actions; `dir` names the checkpoint in the message.
pub fn check_babyai_spaces(cfg: &ModelConfig, dir: &Path) -> Result<()> {
    if !cfg.obs.is_minigrid() || cfg.state_dim != cfg.obs.dim() {
        let had = match cfg.obs {
            ObsSpec::State { dim } => {
                format!("a {dim}-d continuous state (a LORel/CALVIN-style observation)")
            }
            o => format!("{o:?} features of dimension {}", cfg.state_dim),
        };
        return Err(CheckpointError::mismatch(
            dir,
            format!(
                "the checkpoint was trained on {had}, but BabyAI gives MiniGrid observations (a 7x7x3 view and the agent direction, features minigrid151 or minigrid-onehot); use it on the environment it was trained for"
            ),
        ));
    }
    match &cfg.action {
        ActionSpec::Discrete { n } if *n == Action::COUNT => Ok(()),
        a => Err(CheckpointError::mismatch(
            dir,
            format!(
                "the checkpoint's action space is {a:?}, but BabyAI has {} discrete actions",
                Action::COUNT
            ),
        )),
    }
}

/// Loads the text encoder a checkpoint names (`dir` is its folder) and checks its fingerprint.
pub fn open_encoder(dir: &Path, meta: &CheckpointMeta) -> Result<EmbeddingCache> {
    let enc = load_encoder(&meta.text_encoder.spec)?;
    if enc.fingerprint() != meta.text_encoder.fingerprint {
        return Err(CheckpointError::mismatch(
            dir.join(META_FILE),
            format!(
                "the checkpoint was trained with text encoder {} (fingerprint {}), but {} loads {} (fingerprint {}); use the same encoder files",
                meta.text_encoder.name,
                short(&meta.text_encoder.fingerprint),
                meta.text_encoder.spec,
                enc.name(),
                short(&enc.fingerprint())
            ),
        ));
    }
    Ok(EmbeddingCache::persistent(
        Arc::from(enc),
        crate::text::default_cache_dir().as_deref(),
    ))
}

#[cfg(test)]
mod tests;
