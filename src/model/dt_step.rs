//! The training loss of the Decision-Transformer presets (`lang-dt`, `lisa`, `lisa-init`,
//! `lcsd-dt`) on candle's autograd: `L = α L_skill + γ L_action`, with `L_skill` from the same
//! skill half as the diffusion presets (encoder, quantisation with LISA's holding, decoder) and
//! `L_action` the cross-entropy of the taken actions under the [`DecisionTransformer`] over
//! each trajectory's K-step windows ([`Batch::dt_windows`]). The condition of every step
//! (z_q, or the scaled text embedding) enters the transformer with its gradient, so the skill
//! encoder learns from the action loss through the straight-through estimator.
//!
//! `lisa` and `lisa-init` choose their options with LISA's option selector
//! ([`super::option_selector`]) over each trajectory from its start: its outputs at the option
//! steps (the first step and every `horizon`-th episode position) are quantised, and each option
//! is held until the next option step. As in LISA's code, only the option step itself passes the
//! action loss's gradient back to the selector (straight through the VQ); the steps that hold it
//! read a detached copy. `L = L_action + w_commit L_commit` (α = γ = 1).

use super::batch::{Batch, DtWindows};
use super::codebook::CodebookUpdate;
use super::dt::{cross_entropy, dropout_mask, DecisionTransformer, DtInput};
use super::error::{ModelError, Result};
use super::fused::dt::{flat_weights, DtLayout, DtMasks, DtWindowsIn};
use super::fused::FusedTrainer;
use super::lcsd::{Model, PolicyHead, SkillForward};
use super::optim::FusedAdamW;
use super::option_selector::{OptionSelector, SelectorInput};
use super::rng::ModelRng;
use super::skill_decoder::mean_run_length;
use super::step::{Losses, SkillStats, StepReport};
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use std::collections::HashMap;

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

/// The option selector's outputs at a batch's option steps.
pub(super) struct SelectorOptions {
    /// (A, d): one row per option step, before quantisation.
    pub z: Tensor,
    /// The batch step of each option step (A entries, in step order).
    pub anchors: Vec<u32>,
    /// For every batch step, the index (into `anchors`) of the option it holds.
    pub of_step: Vec<u32>,
}

impl Model {
    /// The selector over every trajectory of `batch` from its start, read at the option steps
    /// ([`Batch::hold_anchors`]). `dropout_rng`: training, or `None` (no dropout).
    pub(super) fn selector_options(
        &self,
        sel: &OptionSelector,
        batch: &Batch,
        dropout_rng: Option<&mut ModelRng>,
    ) -> Result<SelectorOptions> {
        let dev = Device::Cpu;
        let ep = batch.selector_episodes();
        let (s, _, _) = batch.dims();
        let (n, w) = (ep.trajectories, ep.width);
        let x = SelectorInput {
            text: (&batch.text * self.cfg.text_input_scale() as f64)?,
            states: Tensor::from_vec(ep.states, (n, w, s), &dev)?,
            timesteps: ep.timesteps,
        };
        let out = sel.forward(&x, dropout_rng)?; // (N, W, d)
        let d = out.dims3()?.2;
        let (anchors, of_step) = batch.hold_anchors(self.cfg.horizon);
        let slots: Vec<u32> = anchors
            .iter()
            .map(|&i| ep.slot_of_step[i as usize])
            .collect();
        let z = out
            .reshape((n * w, d))?
            .index_select(&Tensor::from_slice(&slots, slots.len(), &dev)?, 0)?; // (A, d)
        Ok(SelectorOptions {
            z,
            anchors,
            of_step,
        })
    }

    /// The skill half of `lisa` and `lisa-init` (see the module doc): the per-step condition
    /// (the held option's code), `α w_commit L_commit` and the codebook statistics.
    pub(super) fn selector_forward(
        &self,
        sel: &OptionSelector,
        batch: &Batch,
        rng: &mut ModelRng,
    ) -> Result<SkillForward> {
        let dev = Device::Cpu;
        let cb = self.codebook.as_ref().ok_or_else(|| {
            ModelError::config("method", format!("{} has no codebook", self.cfg.method))
        })?;
        let o = self.selector_options(sel, batch, Some(rng))?;
        let vq = cb.quantize(&o.z)?;
        let b = batch.len();
        let idx = Tensor::from_slice(&o.of_step, b, &dev)?;
        let held = vq.z_q.index_select(&idx, 0)?; // (B, d)
        let frozen = vq.z_q.detach().index_select(&idx, 0)?; // (B, d), no gradient
        let mut at = vec![0f32; b];
        for &a in &o.anchors {
            at[a as usize] = 1.0;
        }
        let at = Tensor::from_vec(at, (b, 1), &dev)?;
        // the same values; the gradient reaches the selector only at the option steps
        let cond = (&frozen + (held - &frozen)?.broadcast_mul(&at)?)?;
        let c = &self.cfg;
        let mut skill = (&vq.commit * c.w_commit)?;
        if c.codebook_update == CodebookUpdate::Loss {
            skill = (skill + (&vq.codebook * c.w_codebook)?)?;
        }
        let step_indices: Vec<u32> = o.of_step.iter().map(|&a| vq.indices[a as usize]).collect();
        let (commit, codebook) = (
            vq.commit.to_scalar::<f32>()?,
            vq.codebook.to_scalar::<f32>()?,
        );
        Ok(SkillForward {
            cond,
            loss: Some((skill * c.alpha)?),
            recon: 0.0,
            commit,
            codebook,
            stats: SkillStats {
                z: o.z.flatten_all()?.to_vec1::<f32>()?,
                indices: vq.indices,
                mean_run_length: mean_run_length(&step_indices, &batch.offsets),
                step_indices,
            },
        })
    }

    /// `batch` cut into the DT's windows, refused when a step lies beyond its timestep table.
    fn checked_windows(&self, dt: &DecisionTransformer, batch: &Batch) -> Result<DtWindows> {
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
        Ok(windows)
    }

    /// `α L_skill + γ L_action` for `batch`, dropout drawn from `rng` (see the module doc).
    pub(super) fn dt_loss(
        &self,
        dt: &DecisionTransformer,
        batch: &Batch,
        rng: &mut ModelRng,
    ) -> Result<Losses> {
        let windows = self.checked_windows(dt, batch)?;
        let sk = match &self.selector {
            Some(sel) => self.selector_forward(sel, batch, rng)?,
            None => self.skill_forward(batch)?,
        };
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

/// Rows `index` of `x` (rows of `d`), zeros where the index is `x`'s row count (padding).
fn gather_rows(x: &[f32], d: usize, index: &[u32]) -> Vec<f32> {
    let rows = x.len() / d.max(1);
    let mut out = vec![0f32; index.len() * d];
    for (o, &i) in out.chunks_exact_mut(d).zip(index) {
        if (i as usize) < rows {
            o.copy_from_slice(&x[i as usize * d..(i as usize + 1) * d]);
        }
    }
    out
}

impl Model {
    /// [`Model::train_step`] for the Decision-Transformer presets: the skill half (encoder,
    /// selector, quantisation, decoder) on candle's autograd as in [`Model::train_step_candle`],
    /// the transformer, its cross-entropy and its backward on the fused path
    /// ([`FusedTrainer::dt_grads`]) with the same dropout masks from the same random stream.
    /// The condition's gradient from the fused backward enters candle's backward of the skill
    /// half as `Σ cond ⊙ ∂L/∂cond`, so the encoder learns from the action loss as before.
    pub(super) fn dt_fused_step(
        &mut self,
        trainer: &FusedTrainer,
        batch: &Batch,
        opt: &mut FusedAdamW,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        self.maybe_kmeans_init(batch, rng)?;
        let (losses, grads) = self.dt_fused_grads(trainer, batch, rng)?;
        let total = losses.total.to_scalar::<f32>()?;
        opt.step(&grads)?;
        self.report(total, &losses, iteration, epoch, rng)
    }

    /// The losses and the gradient of every trainable weight for [`Model::dt_fused_step`]
    /// (no weight is changed).
    pub(crate) fn dt_fused_grads(
        &self,
        trainer: &FusedTrainer,
        batch: &Batch,
        rng: &mut ModelRng,
    ) -> Result<(Losses, GradStore)> {
        let dt = match &self.head {
            PolicyHead::Dt(dt) => dt,
            PolicyHead::Diffusion { .. } => {
                return Err(ModelError::config(
                    "method",
                    format!("{} has no Decision Transformer", self.cfg.method),
                ))
            }
        };
        let windows = self.checked_windows(dt, batch)?;
        let count: f32 = windows.weight.iter().sum();
        if count <= 0.0 {
            return Err(ModelError::Batch(
                "a batch without a step to train on".into(),
            ));
        }
        let sk = match &self.selector {
            Some(sel) => self.selector_forward(sel, batch, rng)?,
            None => self.skill_forward(batch)?,
        };
        let (s_dim, _, a_dim) = batch.dims();
        let c_dim = sk.cond.dims2()?.1;
        let cond_host = sk.cond.flatten_all()?.to_vec1::<f32>()?;
        let states = gather_rows(&batch.obs_host, s_dim, &windows.index);
        let cond = gather_rows(&cond_host, c_dim, &windows.index);
        let masks = if dt.cfg.dropout > 0.0 {
            let p = dt.cfg.dropout;
            let mut draw = |n: usize| dropout_mask(rng, p, n);
            DtMasks::new(&dt.cfg, windows.windows, windows.width, Some(&mut draw))
        } else {
            DtMasks::new(&dt.cfg, windows.windows, windows.width, None)
        };
        let lay = DtLayout::new(&dt.cfg, s_dim, c_dim, a_dim, "policy.dt");
        let named: HashMap<String, Tensor> = dt.named_tensors("policy.dt").into_iter().collect();
        let w = flat_weights(&lay, &named)?;
        let x = DtWindowsIn {
            windows: windows.windows,
            width: windows.width,
            states: &states,
            cond: &cond,
            actions: &windows.actions,
            timesteps: &windows.timesteps,
            targets: &windows.targets,
            weight: &windows.weight,
        };
        let need_dcond = sk.loss.is_some();
        let scale = (self.cfg.gamma / count as f64) as f32;
        let (g, nll, dcond) = trainer.dt_grads(&lay, &w, &x, &masks, scale, need_dcond);
        let ce = (nll / count as f64) as f32;
        let mut total = self.cfg.gamma * ce as f64;
        let mut grads = match (&sk.loss, dcond) {
            (Some(skill), Some(dc)) => {
                total += skill.to_scalar::<f32>()? as f64;
                // ∂L/∂cond per batch step: the window slots' gradients summed
                let b = batch.len();
                let mut gc = vec![0f32; b * c_dim];
                for (slot, &i) in windows.index.iter().enumerate() {
                    if (i as usize) < b {
                        let (dst, src) = (
                            &mut gc[i as usize * c_dim..(i as usize + 1) * c_dim],
                            &dc[slot * c_dim..(slot + 1) * c_dim],
                        );
                        for (d, &v) in dst.iter_mut().zip(src) {
                            *d += v;
                        }
                    }
                }
                let gc = Tensor::from_vec(gc, (b, c_dim), &Device::Cpu)?;
                (skill + (&sk.cond * gc)?.sum_all()?)?.backward()?
            }
            // without a skill loss nothing on candle's side is trained (the condition is data)
            _ => Tensor::new(0f32, &Device::Cpu)?.backward()?,
        };
        for (name, off, shape) in &lay.entries {
            let len: usize = shape.iter().product();
            let gt = Tensor::from_slice(&g[*off..off + len], shape.as_slice(), &Device::Cpu)?;
            grads.insert(&named[name], gt);
        }
        let losses = Losses {
            total: Tensor::new(total as f32, &Device::Cpu)?,
            ddpm: 0.0,
            recon: sk.recon,
            commit: sk.commit,
            codebook: sk.codebook,
            action_ce: Some(ce),
            stats: sk.stats,
        };
        Ok((losses, grads))
    }
}
