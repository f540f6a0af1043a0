//! The evaluator's error type: every way an evaluation, a statistic or an evaluation file can go
//! wrong, with the file, the line or the value concerned.

use crate::checkpoint::CheckpointError;
use crate::data::DataError;
use crate::model::ModelError;
use crate::text::TextError;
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

    /// An operating-system error. (The OS error is part of the message, not a separate
    /// `source`, so that an error chain printed whole, `{:#}`, says it once.)
    #[error("{}: I/O error while {action}: {err}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        err: std::io::Error,
    },

    /// Opening the checkpoint failed (see [`crate::checkpoint::Checkpoint::open`]).
    #[error(transparent)]
    Checkpoint(Box<CheckpointError>),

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

impl From<CheckpointError> for EvalError {
    fn from(e: CheckpointError) -> Self {
        EvalError::Checkpoint(Box::new(e))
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
        move |err| EvalError::Io { path, action, err }
    }
}

/// The evaluator's result type.
pub type Result<T, E = EvalError> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 10 item 13 (leftover): an evaluation I/O error prints the OS error once in the
    /// whole chain (`error: {:#}`, as `lcsd` prints it), also when it comes from the dataset
    /// layer: `lcsd eval --out /proc/x`, `report heatmap --episodes MISSING` and `eval
    /// --rephrase MISSING` printed it twice.
    #[test]
    fn eval_errors_say_the_os_error_once_item13() {
        let printed = |e: EvalError| format!("{:#}", anyhow::Error::new(e));
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing");
        let cases = [
            crate::eval::records::read_episodes(&missing.join("episodes.jsonl")).unwrap_err(),
            crate::eval::records::read_summary(&missing.join("summary.json")).unwrap_err(),
            crate::eval::Rephrase::load(&missing.join("r.txt")).unwrap_err(),
            EvalError::from(crate::data::Dataset::open(&missing).err().unwrap()),
            EvalError::from(crate::data::DataError::io(
                &missing,
                "reading",
                std::io::Error::from_raw_os_error(2),
            )),
        ];
        for e in cases {
            let text = printed(e);
            assert!(text.contains("missing"), "{text}");
            assert!(text.matches("(os error").count() <= 1, "{text}");
            assert_eq!(
                text.matches("No such file").count(),
                text.matches("(os error").count()
            );
        }
        let file = dir.path().join("file");
        std::fs::write(&file, "x").unwrap();
        let e = crate::eval::records::prepare_output(&file.join("eval")).unwrap_err();
        let text = printed(e);
        assert_eq!(text.matches("(os error").count(), 1, "{text}");
    }
}
