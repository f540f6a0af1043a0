//! [`CheckpointError`]: every way opening, checking or writing a checkpoint can fail. Each
//! message names the file or folder and says what is wrong with it.

use crate::model::ModelError;
use crate::text::TextError;
use std::path::PathBuf;

/// Everything that can go wrong with a checkpoint.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// The path given does not exist.
    #[error("{}: no such file or folder (give a training run folder or its ckpt/ folder)", path.display())]
    NotFound { path: PathBuf },

    /// The path exists but holds no `checkpoint.json` (nor does its `ckpt/` folder).
    #[error("{}: not a checkpoint (no checkpoint.json in it or in its ckpt/ folder); give a training run folder or its ckpt/ folder", path.display())]
    NotACheckpoint { path: PathBuf },

    /// The folder has a `checkpoint.json` but no weights.
    #[error("{}: missing; the checkpoint folder holds checkpoint.json but no weights", path.display())]
    MissingWeights { path: PathBuf },

    /// A file of the checkpoint that is not what it should be: an unreadable or invalid
    /// `checkpoint.json`, another format or version, a weight file whose hash or size differs
    /// from the recorded one.
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },

    /// Files of the checkpoint that do not belong together, or a checkpoint that does not fit
    /// what it is used for (another observation or action space, text encoder, dataset).
    #[error("{}: {message}", path.display())]
    Mismatch { path: PathBuf, message: String },

    /// An operating-system error. (The OS error is part of the message, not a separate
    /// `source`, so that an error chain printed whole, `{:#}`, says it once.)
    #[error("{}: {action}: {err}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        err: std::io::Error,
    },

    /// The weights file (`model.safetensors`): unreadable, another model, a missing or extra
    /// tensor, a wrong shape, a non-finite value.
    #[error(transparent)]
    Weights(Box<ModelError>),

    /// The text encoder the checkpoint names cannot be loaded.
    #[error("text encoder: {0}")]
    Encoder(Box<TextError>),
}

impl From<ModelError> for CheckpointError {
    fn from(e: ModelError) -> Self {
        CheckpointError::Weights(Box::new(e))
    }
}

impl From<TextError> for CheckpointError {
    fn from(e: TextError) -> Self {
        CheckpointError::Encoder(Box::new(e))
    }
}

impl From<candle_core::Error> for CheckpointError {
    fn from(e: candle_core::Error) -> Self {
        CheckpointError::Weights(Box::new(ModelError::from(e)))
    }
}

impl CheckpointError {
    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
    ) -> impl FnOnce(std::io::Error) -> CheckpointError {
        let path = path.into();
        move |err| CheckpointError::Io { path, action, err }
    }

    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        CheckpointError::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }

    pub(crate) fn mismatch(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        CheckpointError::Mismatch {
            path: path.into(),
            message: message.into(),
        }
    }

    /// The file or folder the error is about (`None` for the encoder's own errors, which name
    /// their files themselves).
    pub fn path(&self) -> Option<&std::path::Path> {
        match self {
            CheckpointError::NotFound { path }
            | CheckpointError::NotACheckpoint { path }
            | CheckpointError::MissingWeights { path }
            | CheckpointError::Invalid { path, .. }
            | CheckpointError::Mismatch { path, .. }
            | CheckpointError::Io { path, .. } => Some(path),
            CheckpointError::Weights(e) => match e.as_ref() {
                ModelError::Checkpoint { path, .. } | ModelError::Io { path, .. } => Some(path),
                _ => None,
            },
            CheckpointError::Encoder(_) => None,
        }
    }
}

/// The checkpoint module's result type.
pub type Result<T, E = CheckpointError> = std::result::Result<T, E>;
