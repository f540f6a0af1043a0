//! [`SessionError`]: every way an explorer command can fail. Each message says what is wrong and,
//! where there is one, what to do first (`load checkpoint PATH`, `step`, ...); an error outcome
//! carries the message as its one line and as `{"error": MESSAGE}`.

use crate::checkpoint::CheckpointError;
use crate::data::DataError;
use crate::eval::EvalError;
use crate::model::{Method, ModelError, ObsError};
use crate::report::ReportError;
use crate::text::TextError;
use std::path::PathBuf;

/// Why a command failed. A failed command leaves the session as it was (a `run` stopped by an
/// error keeps the steps taken before it: [`SessionError::Step`]).
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The command needs a checkpoint and none is loaded.
    #[error("no checkpoint loaded: `load checkpoint PATH` first")]
    NoCheckpoint,
    /// An analysis (`what`) needs a checkpoint and none is loaded.
    #[error("{what} needs a checkpoint: `load checkpoint PATH` first")]
    NeedsCheckpoint { what: &'static str },
    /// An analysis (`what`) needs skill codes and the checkpoint's method has none.
    #[error("{what} needs skills, but a {method} checkpoint has none")]
    NoSkills { what: &'static str, method: Method },
    /// `context` on a checkpoint whose policy is not a Decision Transformer.
    #[error("context shows a Decision Transformer's window, but a {method} checkpoint has a diffusion policy (use lang-dt, lisa, lisa-init or lcsd-dt)")]
    NotDt { method: Method },
    /// `recon` on a checkpoint without a skill decoder.
    #[error("recon needs a skill decoder, but a {method} checkpoint has none")]
    NoDecoder { method: Method },
    /// The command needs a dataset and none is loaded.
    #[error("no dataset loaded: `load data PATH` first")]
    NoData,
    /// An analysis (`what`) needs a dataset and none is loaded.
    #[error("{what} needs a dataset: `load data PATH` first")]
    NeedsData { what: &'static str },
    /// `show episode` before any `episode K`.
    #[error("no dataset episode is being browsed: `episode K` picks one")]
    NoEpisode,
    /// `step` or `run` after the episode ended.
    #[error("the episode has ended ({outcome} after {steps} steps): `reset` starts it again")]
    EpisodeEnded { outcome: &'static str, steps: usize },
    /// `recon` (or `codebook rollout`) before the sequence has any skill.
    #[error("the {of} has no skills yet: `step` or `run` first")]
    NoSkillsYet { of: String },
    /// `codebook rollout` before the rollout took a step.
    #[error("the rollout has no steps yet: `step` or `run` first (or `codebook data` with a dataset loaded)")]
    NoRolloutSteps,
    /// An argument outside what the loaded state allows (an episode or frame out of range, more
    /// DDIM steps than the model has diffusion steps).
    #[error("{0}")]
    InvalidArgument(String),
    /// A file name the command cannot write (`problem` says what it must be).
    #[error("{}: {problem}", path.display())]
    BadPath {
        path: PathBuf,
        problem: &'static str,
    },
    /// Writing a file failed.
    #[error("cannot write {}: {err}", path.display())]
    Write { path: PathBuf, err: std::io::Error },
    /// A dataset folder with no episodes.
    #[error("{}: the dataset has no episodes", path.display())]
    EmptyDataset { path: PathBuf },
    /// Dataset content the explorer cannot use (corrupt observations, an unknown action).
    #[error("{0}")]
    CorruptData(String),
    /// `compare PATH` with a checkpoint whose comparison with the loaded one means nothing.
    #[error("cannot compare: {0}")]
    Incomparable(String),
    /// `export compare` before any `compare PATH`.
    #[error("no comparison to export: `compare PATH` first")]
    NoCompare,
    /// The skill-word map has no words to draw.
    #[error("the skill-word map is empty (no words outside the stop words)")]
    EmptyMap,
    /// The level and seed cannot be generated.
    #[error("{0}")]
    Level(String),
    /// The checkpoint's text encoder failed on an instruction.
    #[error("the checkpoint's text encoder {encoder} cannot encode {text:?}: {err}")]
    Encode {
        encoder: String,
        text: String,
        err: Box<TextError>,
    },
    /// The text encoder gave NaN or infinite values.
    #[error("the text encoder gave a non-finite embedding for {text:?}")]
    NonFinite { text: String },
    /// Sizes that must agree do not (the text encoder's against the model's).
    #[error("{0}")]
    Mismatch(String),
    /// A policy step failed: the steps before it are kept.
    #[error("step {step}: {err} (the {kept} steps before it are kept)")]
    Step {
        step: usize,
        kept: usize,
        err: Box<SessionError>,
    },
    /// The user stopped the work.
    #[error("cancelled")]
    Cancelled,
    /// A broken invariant of the session itself (a bug: please report it).
    #[error("{0}")]
    Internal(&'static str),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Obs(#[from] ObsError),
    #[error(transparent)]
    Text(#[from] TextError),
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error(transparent)]
    Report(#[from] ReportError),
    /// A result that could not be written as JSON.
    #[error("the result could not be written as JSON: {0}")]
    Json(#[from] serde_json::Error),
}

impl From<candle_core::Error> for SessionError {
    fn from(e: candle_core::Error) -> Self {
        SessionError::Model(e.into())
    }
}

/// A command's result.
pub type Result<T, E = SessionError> = std::result::Result<T, E>;
