//! The model layer's error type ([`ModelError`]) and result alias.

use super::obs::ObsError;
use std::path::PathBuf;

/// Everything that can go wrong in the model layer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// An impossible or inconsistent configuration value.
    #[error("model config: `{field}`: {message}")]
    Config { field: String, message: String },

    /// A batch whose shapes or values do not fit the model.
    #[error("batch: {0}")]
    Batch(String),

    /// An observation the feature map cannot encode.
    #[error(transparent)]
    Obs(#[from] ObsError),

    /// A checkpoint that cannot be read, or belongs to another model.
    #[error("checkpoint {}: {message}", .path.display())]
    Checkpoint { path: PathBuf, message: String },

    /// An operating-system error. (The I/O error is part of the message and not a `source`,
    /// so that an error chain does not print it twice.)
    #[error("{}: I/O error while {action}: {err}", .path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        err: std::io::Error,
    },

    /// A candle error (shape mismatches inside the model are bugs; please report them). Boxed:
    /// candle's error type is large and this enum travels in every `Result`.
    #[error("candle: {0}")]
    Candle(Box<candle_core::Error>),
}

impl From<candle_core::Error> for ModelError {
    fn from(e: candle_core::Error) -> Self {
        ModelError::Candle(Box::new(e))
    }
}

impl ModelError {
    pub(crate) fn config(field: &str, message: impl Into<String>) -> Self {
        ModelError::Config {
            field: field.to_string(),
            message: message.into(),
        }
    }
}

/// The model layer's result type.
pub type Result<T, E = ModelError> = std::result::Result<T, E>;
