//! [`ParamSnapshot`]: all the fused kernels know of a model, a plain struct the model builds.

use crate::model::config::ModelConfig;
use crate::model::diffusion::NoiseSchedule;
use crate::model::error::{ModelError, Result};
use candle_core::Tensor;

/// What the fused kernels read of a model, built by the model
/// ([`Model::param_snapshot`](crate::model::Model::param_snapshot) for inference,
/// [`Model::train_snapshot`](crate::model::Model::train_snapshot) for training): its configuration, its
/// noise schedule, every weight under its checkpoint name (`skill.encoder.{i}.weight`,
/// `policy.denoiser.blocks.{j}.context.bias`, ...: see [`Model::new`](crate::model::Model::new)), and
/// for training the trainable weights in the optimizer's order. The kernels find the layers by
/// these names and know nothing else of the model.
#[derive(Clone, Debug)]
pub struct ParamSnapshot<'a> {
    pub cfg: &'a ModelConfig,
    pub schedule: &'a NoiseSchedule,
    /// Every weight with its checkpoint name (the tensors are shared, not copied).
    pub tensors: Vec<(String, Tensor)>,
    /// Name and element count of each trainable weight, in the optimizer's order; empty in a
    /// snapshot for inference.
    pub trainable: Vec<(String, usize)>,
}

impl ParamSnapshot<'_> {
    /// The weight called `name`, if the model has it.
    pub fn tensor(&self, name: &str) -> Option<&Tensor> {
        self.tensors.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }

    /// The weight called `name`, or an error naming it.
    pub fn require(&self, name: &str) -> Result<&Tensor> {
        self.tensor(name)
            .ok_or_else(|| ModelError::config("weights", format!("fused path: no tensor {name}")))
    }

    /// How many layers `{prefix}.0`, `{prefix}.1`, ... (consecutive, each with a weight) the
    /// model has under `prefix` (0 for a part it does not have).
    pub fn layers(&self, prefix: &str) -> usize {
        (0..)
            .take_while(|i| self.tensor(&format!("{prefix}.{i}.weight")).is_some())
            .count()
    }

    /// The denoiser's blocks (`policy.denoiser.blocks.{j}.hidden`, consecutive): for each,
    /// whether it has a context projection (`policy.denoiser.blocks.{j}.context`). An error when
    /// the snapshot holds no block.
    pub fn blocks(&self) -> Result<Vec<bool>> {
        let name = |j: usize, part: &str| format!("policy.denoiser.blocks.{j}.{part}.weight");
        let blocks: Vec<bool> = (0..)
            .take_while(|&j| self.tensor(&name(j, "hidden")).is_some())
            .map(|j| self.tensor(&name(j, "context")).is_some())
            .collect();
        if blocks.is_empty() {
            return Err(ModelError::config(
                "weights",
                format!("fused path: no tensor {}", name(0, "hidden")),
            ));
        }
        Ok(blocks)
    }
}
