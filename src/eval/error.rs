//! The evaluator's error type: every way an evaluation, a statistic or an evaluation file can go
//! wrong, with the file, the line or the value concerned.

use crate::data::DataError;
use crate::model::ModelError;
use crate::text::TextError;
use crate::train::TrainError;
use std::path::PathBuf;

/// Everything that can go wrong in `eval`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// Nothing to compute on (no episodes, no rows).
    #[error("{0}")]
    Empty(String),

    /// Inputs whose lengths or dimensions do not fit together.
    #[error("{0}")]
    Mismatch(String),

    /// A NaN or infinity where a number is needed.
    #[error("non-finite value in {what} (row {row}, position {position})")]
    NonFinite {
        what: &'static str,
        row: usize,
        position: usize,
    },

    /// A statistic the method cannot have (skills for `lang-diffusion`, reconstruction without a
    /// decoder). Evaluations report it as "not applicable"; it is an error only where the caller
    /// asked for that statistic alone.
    #[error("not applicable: {0}")]
    NotApplicable(String),

    /// An option value that makes no sense.
    #[error("{0}")]
    Invalid(String),

    /// Evaluation seeds the checkpoint was trained on.
    #[error("evaluation seed {seed} is one of the training seeds of the checkpoint's dataset ({dataset}); evaluation must use level seeds the model never saw: choose another --seed (default seeds are {start} + S * 1000000 + i) or --first-seed outside the training seeds")]
    SeedOverlap {
        seed: u64,
        dataset: String,
        start: u64,
    },

    /// A checkpoint made for another observation space or level family than the one asked for.
    #[error("{0}")]
    ObsMismatch(String),

    /// A corrupt or truncated evaluation file: `FILE:LINE: problem`.
    #[error("{}:{line}: {message}", path.display())]
    Corrupt {
        path: PathBuf,
        line: usize,
        message: String,
    },

    /// An operating-system error.
    #[error("{}: I/O error while {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },

    /// Loading the checkpoint or its text encoder failed.
    #[error(transparent)]
    Train(Box<TrainError>),

    /// The model layer failed (checkpoint file, inference).
    #[error(transparent)]
    Model(Box<ModelError>),

    /// Opening or reading a dataset failed.
    #[error(transparent)]
    Data(Box<DataError>),

    /// Encoding an instruction failed.
    #[error("text encoder: {0}")]
    Text(Box<TextError>),
}

impl From<TrainError> for EvalError {
    fn from(e: TrainError) -> Self {
        EvalError::Train(Box::new(e))
    }
}

impl From<ModelError> for EvalError {
    fn from(e: ModelError) -> Self {
        EvalError::Model(Box::new(e))
    }
}

impl From<DataError> for EvalError {
    fn from(e: DataError) -> Self {
        EvalError::Data(Box::new(e))
    }
}

impl From<TextError> for EvalError {
    fn from(e: TextError) -> Self {
        EvalError::Text(Box::new(e))
    }
}

impl From<candle_core::Error> for EvalError {
    fn from(e: candle_core::Error) -> Self {
        EvalError::Model(Box::new(ModelError::from(e)))
    }
}

impl EvalError {
    /// Whether this is [`EvalError::NotApplicable`].
    pub fn is_not_applicable(&self) -> bool {
        matches!(self, EvalError::NotApplicable(_))
    }

    pub(crate) fn io(
        path: impl Into<PathBuf>,
        action: &'static str,
    ) -> impl FnOnce(std::io::Error) -> EvalError {
        let path = path.into();
        move |source| EvalError::Io {
            path,
            action,
            source,
        }
    }
}

/// The evaluator's result type.
pub type Result<T, E = EvalError> = std::result::Result<T, E>;
