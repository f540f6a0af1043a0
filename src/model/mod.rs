//! The LCSD model on candle: skill encoder, codebook (VQ + reinitialisation), skill decoder,
//! diffusion policy, the method presets, the fused CPU kernels, the optimizer and the codebook
//! statistics.
//!
//! Read top to bottom; each file uses only files listed before it, so no two files import each
//! other (`tests/layout.rs` checks it on the source):
//!
//! 1. Building blocks: [`rng`], [`ops`] (Mish), [`linear`] (layers and MLPs), [`params`] (the
//!    seeded parameter store), [`obs`] (state features), [`error`] ([`ModelError`]), [`optim`]
//!    (the fused AdamW and its configuration), [`mi`] (codebook statistics).
//! 2. The parts: [`skill_encoder`], [`codebook`] (VQ, reinitialisation, [`SkillId`]),
//!    [`skill_decoder`], [`diffusion`] (noise schedule, denoiser, samplers), [`dt`] (the
//!    Decision-Transformer policy), [`option_selector`] (LISA's option selector, on the DT's
//!    blocks).
//! 3. What a model is and what it eats: [`method`] (the presets) → [`config`] ([`ModelConfig`],
//!    validation, parameter and memory estimates) → [`batch`] ([`Batch`], [`NoiseDraw`]); what a
//!    step returns: [`step`] ([`Losses`], [`StepReport`]) and [`act`] ([`SkillTracker`], [`Act`]).
//! 4. [`fused`]: the same training step and inference hand-fused on raw f32 buffers (checked
//!    against candle's autograd in its tests). It reads a model only through a
//!    [`fused::ParamSnapshot`] (configuration, schedule, weights by checkpoint name).
//! 5. [`lcsd`]: the [`Model`] (its parts, the loss `L = α L_skill + γ L_ddpm` on candle, the fused
//!    training step, the codebook's bookkeeping), which builds that snapshot; [`dt_step`]: the
//!    loss of the Decision-Transformer presets (`α L_skill + γ L_action`).
//! 6. [`policy`]: the inference [`Policy`], taken from a model by [`Model::policy`].
//!
//! Saving and loading a model (`Model::save`, `Model::load`) belong to the checkpoint format,
//! in [`crate::checkpoint`].
//!
//! This file only declares and re-exports: every type keeps its short path (`lcsd::model::Model`,
//! `lcsd::model::Batch`, ...).
//!
//! Benchmarks of this module live in [`crate::bench::model`].
//!
//! Text embeddings come in as plain tensors (N, text_dim); this module does not know which
//! encoder made them.

pub mod act;
pub mod batch;
pub mod codebook;
pub mod config;
pub mod diffusion;
pub mod dt;
pub mod dt_step;
pub mod error;
pub mod fused;
pub mod lcsd;
pub mod linear;
pub mod method;
pub mod mi;
pub mod obs;
pub mod ops;
pub mod optim;
pub mod option_selector;
pub mod params;
pub mod policy;
pub mod rng;
pub mod skill_decoder;
pub mod skill_encoder;
pub mod step;

#[cfg(test)]
mod tests;

pub use act::{Act, ContextStep, SkillTracker};
pub use batch::{Batch, NoiseDraw};
pub use codebook::{Codebook, CodebookUpdate, ReinitConfig, ReinitEvent, ReinitMode, SkillId};
pub use config::{MemoryEstimate, ModelConfig, ParamCount, ReconReduction, TextInput};
pub use diffusion::{
    ActionSpec, BetaSchedule, DdimSampler, DdpmSampler, NoiseSchedule, SamplerSpec,
};
pub use dt::DtConfig;
pub use error::{ModelError, Result};
pub use lcsd::{Model, PolicyHead};
pub use method::Method;
pub use obs::{
    Minigrid151, Minigrid151Unit, MinigridOneHot, ObsError, ObsFeatures, ObsSpec, Observation,
    StateVector,
};
pub use optim::{FusedAdamW, OptimConfig};
pub use option_selector::{OptionSelector, SelectorInput};
pub use params::ParamStore;
pub use policy::Policy;
pub use rng::ModelRng;
pub use skill_decoder::{DecoderInput, PadMode};
pub use step::{Losses, StepReport};
