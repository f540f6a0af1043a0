//! The LCSD model on candle: skill encoder, codebook (VQ + reinitialisation), skill decoder,
//! diffusion policy, the method presets, the fused optimizer and the codebook statistics.
//!
//! Read top to bottom: [`obs`] (state features) → [`skill_encoder`] → [`codebook`] →
//! [`skill_decoder`] → [`diffusion`] → [`policy`] (the [`Model`], its loss and inference) →
//! [`optim`] → [`mi`] → [`checkpoint`]. [`fused`] is a hand-fused CPU implementation of the same
//! training step and inference (checked against the candle one in its tests), used where speed
//! matters.
//!
//! Text embeddings come in as plain tensors (N, text_dim); this module does not know which
//! encoder made them.

pub mod bench;
pub mod checkpoint;
pub mod codebook;
pub mod diffusion;
pub mod fused;
pub mod linear;
pub mod mi;
pub mod obs;
pub mod ops;
pub mod optim;
pub mod params;
pub mod policy;
pub mod rng;
pub mod skill_decoder;
pub mod skill_encoder;

#[cfg(test)]
mod tests;

pub use codebook::{Codebook, CodebookUpdate, ReinitConfig, ReinitEvent, ReinitMode};
pub use diffusion::{
    ActionSpec, BetaSchedule, DdimSampler, DdpmSampler, NoiseSchedule, SamplerSpec,
};
pub use obs::{
    Minigrid151, Minigrid151Unit, MinigridOneHot, ObsError, ObsFeatures, ObsSpec, Observation,
    StateVector,
};
pub use optim::{FusedAdamW, OptimConfig};
pub use params::ParamStore;
pub use policy::{
    Act, Batch, Losses, MemoryEstimate, Method, Model, ModelConfig, NoiseDraw, ParamCount, Policy,
    ReconReduction, SkillId, SkillTracker, StepReport, TextInput,
};
pub use rng::ModelRng;
pub use skill_decoder::{DecoderInput, PadMode};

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

    /// An operating-system error.
    #[error("{}: I/O error while {action}: {source}", .path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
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
