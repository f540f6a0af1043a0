//! What one training step produces: the loss of a batch ([`Losses`], with the skill half's
//! bookkeeping in [`SkillStats`]) and the figures the metrics log records ([`StepReport`]).
//! Both the candle path ([`Model::loss_with`](super::Model::loss_with)) and the fused kernels
//! ([`fused`](super::fused)) fill them in.

use super::codebook::ReinitEvent;
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// What the skill half of a step produced, for the codebook's bookkeeping and the metrics.
#[derive(Clone, Debug, Default)]
pub struct SkillStats {
    /// Encoder outputs, row-major (rows · d): one row per step, or per anchor for `diffusion-lisa`.
    pub z: Vec<f32>,
    /// The code chosen for each encoder row.
    pub indices: Vec<u32>,
    /// The code in force at each step.
    pub step_indices: Vec<u32>,
    /// [`mean_run_length`](super::skill_decoder::mean_run_length) of `step_indices` over the batch's trajectories.
    pub mean_run_length: f64,
}

/// The loss of one batch.
#[derive(Clone, Debug)]
pub struct Losses {
    /// `α L_skill + γ L_ddpm` (scalar, with its autograd graph).
    pub total: Tensor,
    /// ε-prediction MSE.
    pub ddpm: f32,
    /// Reconstruction loss under [`ModelConfig::recon_reduction`](super::ModelConfig::recon_reduction) (0 without a decoder).
    pub recon: f32,
    /// Commitment MSE (0 without skills).
    pub commit: f32,
    /// Codebook MSE (reported also with EMA updates, where it is not trained on).
    pub codebook: f32,
    /// The Decision Transformer's action cross-entropy (`None` for the diffusion policy).
    pub action_ce: Option<f32>,
    pub stats: SkillStats,
}

/// One training step's figures, for the metrics log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    pub total: f32,
    pub ddpm: f32,
    pub recon: f32,
    pub commit: f32,
    pub codebook: f32,
    /// The Decision Transformer's action cross-entropy (absent for the diffusion policy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_ce: Option<f32>,
    /// Distinct codes selected in the batch.
    pub codes_used: usize,
    /// exp(H) of the batch's code distribution.
    pub perplexity: f64,
    /// SPEC.md §6 MI of the batch's encoder outputs, bits.
    pub mi_bits: f64,
    /// The same with the temperature relative to the codebook's spread
    /// ([`ModelConfig::mi_relative_temperature`](super::ModelConfig::mi_relative_temperature)), bits.
    pub mi_relative_bits: f64,
    /// Mean length of the runs of equal consecutive skills within the batch's trajectories (1:
    /// the skill switches every step). 0 without skills.
    #[serde(default)]
    pub mean_run_length: f64,
    /// Codes reset after this step.
    pub reinit: Vec<ReinitEvent>,
}
