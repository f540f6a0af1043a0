//! The training loss of the Decision-Transformer presets (`lang-dt`, `lisa`, `lisa-init`,
//! `lcsd-dt`) on candle's autograd: `L = α L_skill + γ L_action`, with `L_skill` from the same
//! skill half as the diffusion presets (encoder, quantisation with LISA's holding, decoder) and
//! `L_action` the cross-entropy of the taken actions under the [`DecisionTransformer`] over
//! each trajectory's K-step windows ([`Batch::dt_windows`]). The condition of every step
//! (z_q, or the scaled text embedding) enters the transformer with its gradient, so the skill
//! encoder learns from the action loss through the straight-through estimator.

use super::batch::{Batch, DtWindows};
use super::dt::{cross_entropy, DecisionTransformer, DtInput};
use super::error::{ModelError, Result};
use super::lcsd::Model;
use super::rng::ModelRng;
use super::step::Losses;
use candle_core::{Device, Tensor};

/// Rows `index` of `x` (B, D), where index B is a zero row: (W, width, D).
fn gather(x: &Tensor, w: &DtWindows) -> Result<Tensor> {
    let d = x.dims()[1];
    let padded = Tensor::cat(&[x, &Tensor::zeros((1, d), x.dtype(), x.device())?], 0)?;
    let idx = Tensor::from_slice(&w.index, w.index.len(), &Device::Cpu)?;
    Ok(padded
        .index_select(&idx, 0)?
        .reshape((w.windows, w.width, d))?)
}

/// The transformer's input for `windows` of a batch whose steps have observations `obs` (B, S)
/// and conditions `cond` (B, C).
pub(super) fn window_input(obs: &Tensor, cond: &Tensor, w: &DtWindows) -> Result<DtInput> {
    let a = w.actions.len() / w.index.len().max(1);
    Ok(DtInput {
        states: gather(obs, w)?,
        cond: gather(cond, w)?,
        actions: Tensor::from_slice(&w.actions, (w.windows, w.width, a), &Device::Cpu)?,
        timesteps: w.timesteps.clone(),
    })
}

impl Model {
    /// `α L_skill + γ L_action` for `batch`, dropout drawn from `rng` (see the module doc).
    pub(super) fn dt_loss(
        &self,
        dt: &DecisionTransformer,
        batch: &Batch,
        rng: &mut ModelRng,
    ) -> Result<Losses> {
        batch.check_fits(&self.cfg)?;
        let windows = batch.dt_windows(self.cfg.dt.context);
        if let Some(i) = (0..windows.index.len()).find(|&i| {
            windows.weight[i] > 0.0 && windows.timesteps[i] as usize >= dt.cfg.max_timestep
        }) {
            return Err(ModelError::Batch(format!(
                "a step at episode position {} is beyond the Decision Transformer's timestep table (dt.max_timestep = {}): raise dt.max_timestep or train on shorter episodes",
                windows.timesteps[i], dt.cfg.max_timestep
            )));
        }
        let sk = self.skill_forward(batch)?;
        let x = window_input(&batch.obs, &sk.cond, &windows)?;
        let logits = dt.forward(&x, Some(rng))?; // (W, width, A)
        let (w, t, a) = logits.dims3()?;
        let ce = cross_entropy(
            &logits.reshape((w * t, a))?,
            &windows.targets,
            &windows.weight,
        )?;
        let ce_v = ce.to_scalar::<f32>()?;
        let mut total = (ce * self.cfg.gamma)?;
        if let Some(s) = sk.loss {
            total = (total + s)?;
        }
        Ok(Losses {
            total,
            ddpm: 0.0,
            recon: sk.recon,
            commit: sk.commit,
            codebook: sk.codebook,
            action_ce: Some(ce_v),
            stats: sk.stats,
        })
    }
}
