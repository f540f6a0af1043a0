//! The [`Model`] (any preset): its parts built from a [`VarBuilder`] under their checkpoint
//! names, the training loss on the candle path ([`Model::loss_with`], autograd), the training
//! step on the fused path ([`Model::train_step`]) and the codebook's bookkeeping after each step.
//! [`Model::policy`] (in `policy.rs`) takes a snapshot of the weights for inference.
//!
//! Total loss (SPEC.md §2, the paper's Algorithm 1): `L = α L_skill + γ L_ddpm` with
//! `L_skill = w_rec ‖q_φ(U(z_q)) − E(l)‖² + w_commit ‖p_θ(s,l) − sg(z_q)‖²
//! (+ w_codebook ‖sg(p_θ(s,l)) − z_q‖² unless the codebook is EMA-updated)` and
//! `L_ddpm = ‖ε − ε_θ(√ᾱ_t a + √(1−ᾱ_t) ε, s, c, t)‖²`, the condition c being the quantised
//! skill z_q (or the text embedding for `lang-diffusion`). The Decision-Transformer presets
//! replace `L_ddpm` by the action cross-entropy `L_action` of [`super::dt`]
//! (`L = α L_skill + γ L_action`, in `dt_step.rs`), trained on the candle path.

use super::batch::{Batch, NoiseDraw};
use super::codebook::{Codebook, CodebookUpdate, ReinitEvent, ReinitMode};
use super::config::{ModelConfig, ReconReduction};
use super::diffusion::{Denoiser, NoiseSchedule, TimeEmbedding};
use super::dt::DecisionTransformer;
use super::error::{ModelError, Result};
use super::fused::{FusedTrainer, ParamSnapshot};
use super::linear::Linear;
use super::mi;
use super::optim::{FusedAdamW, ParamGroup};
use super::option_selector::OptionSelector;
use super::params::ParamStore;
use super::rng::ModelRng;
use super::skill_decoder::{mean_run_length, DecoderSlots, PadMode, SkillDecoder};
use super::skill_encoder::SkillEncoder;
use super::step::{Losses, SkillStats, StepReport};
use candle_core::{Device, Tensor, Var};
use candle_nn::VarBuilder;

/// What the skill half of a step computed ([`Model::loss_with`]'s first part).
pub(super) struct SkillForward {
    /// The denoiser's condition per step: z_q (B, d), or the scaled text embedding (B, L).
    pub cond: Tensor,
    /// `α L_skill` with its graph (none without skills).
    pub loss: Option<Tensor>,
    /// The reconstruction, commitment and codebook terms (0 where absent).
    pub recon: f32,
    pub commit: f32,
    pub codebook: f32,
    pub stats: SkillStats,
}

fn mse(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    (a - b)?.sqr()?.mean_all()
}

fn scalar(t: &Tensor) -> Result<f32> {
    Ok(t.to_scalar::<f32>()?)
}

/// The policy a model's skills (or instruction) condition.
#[derive(Debug)]
pub enum PolicyHead {
    /// The diffusion policy: `policy.time` and `policy.denoiser`.
    Diffusion {
        time: TimeEmbedding,
        denoiser: Denoiser,
    },
    /// The Decision Transformer: `policy.dt`.
    Dt(DecisionTransformer),
}

/// The LCSD model (any preset): its parts, noise schedule and parameters.
#[derive(Debug)]
pub struct Model {
    pub cfg: ModelConfig,
    /// `skill.encoder` (every skill preset but `lisa` and `lisa-init`).
    pub encoder: Option<SkillEncoder>,
    /// `skill.selector`: LISA's option selector (`lisa`, `lisa-init`).
    pub selector: Option<OptionSelector>,
    /// `skill.codebook`.
    pub codebook: Option<Codebook>,
    /// `skill.decoder`.
    pub decoder: Option<SkillDecoder>,
    /// The diffusion policy or the Decision Transformer (`cfg.method` decides).
    pub head: PolicyHead,
    /// The diffusion policy's noise schedule (unused by the Decision Transformer).
    pub schedule: NoiseSchedule,
    params: Option<ParamStore>,
    /// The fused training step's threads and buffers, made on first use.
    trainer: Option<FusedTrainer>,
    /// Optimizer steps the current run plans (for `reinit.until_fraction`).
    planned_iterations: Option<u64>,
}

impl Model {
    /// Builds the parts `cfg.method` uses from `vb` (fresh variables, or tensors from a
    /// checkpoint). Paths: `skill.encoder.{i}` (`skill.selector.*` for `lisa` and `lisa-init`,
    /// see [`super::option_selector`]), `skill.codebook.embeddings`,
    /// `skill.decoder.mlp.{i}`, `skill.decoder.no_skill`, `policy.time.{0,1}`,
    /// `policy.denoiser.blocks.{j}.{hidden,context}`, `policy.denoiser.out`; for the DT presets
    /// `policy.dt.*` (see [`super::dt`]) in place of the diffusion policy.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let m = cfg.method;
        let skill = vb.pp("skill");
        let selector = if m.uses_option_selector() {
            Some(OptionSelector::new(
                &cfg.dt,
                cfg.state_dim,
                cfg.text_dim,
                cfg.skill_dim,
                skill.pp("selector"),
            )?)
        } else {
            None
        };
        let encoder = if m.uses_skills() && selector.is_none() {
            Some(SkillEncoder::new(
                cfg.state_dim,
                cfg.text_dim,
                &cfg.encoder_hidden,
                cfg.skill_dim,
                skill.pp("encoder"),
            )?)
        } else {
            None
        };
        let codebook = if m.uses_skills() {
            Some(Codebook::new(
                cfg.num_codes,
                cfg.skill_dim,
                cfg.codebook_update,
                skill.pp("codebook"),
            )?)
        } else {
            None
        };
        let decoder = if m.uses_decoder() {
            Some(SkillDecoder::new(
                cfg.skill_dim,
                cfg.recon_options,
                &cfg.decoder_hidden,
                cfg.text_dim,
                cfg.pad,
                cfg.decoder_input,
                skill.pp("decoder"),
            )?)
        } else {
            None
        };
        let pol = vb.pp("policy");
        let head = if m.uses_dt() {
            PolicyHead::Dt(DecisionTransformer::new(
                &cfg.dt,
                cfg.state_dim,
                cfg.cond_dim(),
                cfg.action.dim(),
                pol.pp("dt"),
            )?)
        } else {
            let time = TimeEmbedding::new(cfg.time_dim, cfg.time_hidden, pol.pp("time"))?;
            let ctx = cfg.state_dim + cfg.time_hidden + cfg.cond_dim();
            let denoiser = Denoiser::new(
                cfg.action.dim(),
                ctx,
                &cfg.denoiser_widths,
                cfg.condition_every_block,
                cfg.skips,
                pol.pp("denoiser"),
            )?;
            PolicyHead::Diffusion { time, denoiser }
        };
        Ok(Model {
            cfg: cfg.clone(),
            encoder,
            selector,
            codebook,
            decoder,
            head,
            schedule: NoiseSchedule::new(cfg.beta_schedule, cfg.diffusion_steps),
            params: None,
            trainer: None,
            planned_iterations: None,
        })
    }

    /// A fresh model whose weights are drawn from `seed` (same seed, same weights).
    pub fn init(cfg: &ModelConfig, seed: u64) -> Result<Self> {
        let store = ParamStore::new(seed);
        let mut model = Model::new(cfg, store.var_builder())?;
        model.params = Some(store);
        Ok(model)
    }

    /// Tells the model how many optimizer steps its run plans, so that a reinitialisation
    /// schedule given as a fraction of the run (`reinit.until_fraction`) knows where it ends.
    pub fn set_planned_iterations(&mut self, planned: Option<u64>) {
        self.planned_iterations = planned;
    }

    /// The parameter store, when the model was made by [`Model::init`].
    pub fn params(&self) -> Option<&ParamStore> {
        self.params.as_ref()
    }

    /// Every weight with its checkpoint name, sorted by name.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = Vec::new();
        let mut lin = |p: &str, l: &Linear| {
            out.push((format!("{p}.weight"), l.weight.clone()));
            if let Some(b) = &l.bias {
                out.push((format!("{p}.bias"), b.clone()));
            }
        };
        if let Some(e) = &self.encoder {
            for (i, l) in e.mlp.layers.iter().enumerate() {
                lin(&format!("skill.encoder.{i}"), l);
            }
        }
        if let Some(d) = &self.decoder {
            for (i, l) in d.mlp.layers.iter().enumerate() {
                lin(&format!("skill.decoder.mlp.{i}"), l);
            }
        }
        match &self.head {
            PolicyHead::Diffusion { time, denoiser } => {
                for (i, l) in time.mlp.layers.iter().enumerate() {
                    lin(&format!("policy.time.{i}"), l);
                }
                for (j, b) in denoiser.blocks.iter().enumerate() {
                    lin(&format!("policy.denoiser.blocks.{j}.hidden"), &b.hidden);
                    if let Some(c) = &b.context {
                        lin(&format!("policy.denoiser.blocks.{j}.context"), c);
                    }
                }
                lin("policy.denoiser.out", &denoiser.out);
            }
            PolicyHead::Dt(dt) => out.extend(dt.named_tensors("policy.dt")),
        }
        if let Some(c) = &self.codebook {
            out.push(("skill.codebook.embeddings".into(), c.embeddings.clone()));
        }
        if let Some(s) = &self.selector {
            out.extend(s.named_tensors("skill.selector"));
        }
        if let (Some(d), PadMode::Learned) = (&self.decoder, self.cfg.pad) {
            out.push(("skill.decoder.no_skill".into(), d.no_skill.clone()));
        }
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    /// The trainable variables with their optimizer group (0 = policy, 1 = skill). The codebook
    /// is left out when it is EMA-updated.
    pub fn trainable(&self) -> Result<Vec<(String, Var, usize)>> {
        let ema = matches!(self.cfg.codebook_update, CodebookUpdate::Ema { .. });
        let mut out = Vec::new();
        for (name, t) in self.named_tensors() {
            if ema && name == "skill.codebook.embeddings" {
                continue;
            }
            if !t.is_variable() {
                return Err(ModelError::config(
                    "weights",
                    format!(
                        "{name} is not a trainable variable (model loaded for inference only?)"
                    ),
                ));
            }
            let group = if name.starts_with("skill.") { 1 } else { 0 };
            out.push((name, Var::from_tensor(&t)?, group));
        }
        Ok(out)
    }

    /// The fused AdamW over [`Model::trainable`], groups `policy` and `skill`.
    pub fn optimizer(&self) -> Result<FusedAdamW> {
        let o = &self.cfg.optim;
        let groups = vec![
            ParamGroup {
                name: "policy".into(),
                lr: o.lr_policy,
                weight_decay: o.weight_decay,
            },
            ParamGroup {
                name: "skill".into(),
                lr: o.lr_skill,
                weight_decay: o.weight_decay,
            },
        ];
        FusedAdamW::new(self.trainable()?, groups, o.beta1, o.beta2, o.eps)
    }

    /// Number of scalar weights.
    pub fn num_params(&self) -> usize {
        self.named_tensors()
            .iter()
            .map(|(_, t)| t.elem_count())
            .sum()
    }

    /// What the fused inference kernels read of this model: configuration, noise schedule and
    /// [`Model::named_tensors`] (no trainable list).
    pub fn param_snapshot(&self) -> ParamSnapshot<'_> {
        ParamSnapshot {
            cfg: &self.cfg,
            schedule: &self.schedule,
            tensors: self.named_tensors(),
            trainable: Vec::new(),
        }
    }

    /// [`Model::param_snapshot`] with the trainable weights in the optimizer's order
    /// ([`Model::trainable`]), for the fused training step. Fails as `trainable` does on a model
    /// loaded for inference only.
    pub fn train_snapshot(&self) -> Result<ParamSnapshot<'_>> {
        let trainable = self
            .trainable()?
            .into_iter()
            .map(|(name, v, _)| (name, v.elem_count()))
            .collect();
        Ok(ParamSnapshot {
            trainable,
            ..self.param_snapshot()
        })
    }

    /// Draws the step's noise and computes [`Model::loss_with`]; for the DT presets the loss
    /// `α L_skill + γ L_action` with dropout drawn from `rng`.
    pub fn loss(&self, batch: &Batch, rng: &mut ModelRng) -> Result<Losses> {
        if let PolicyHead::Dt(dt) = &self.head {
            return self.dt_loss(dt, batch, rng);
        }
        let draw = NoiseDraw::draw(rng, batch.len(), batch.action_dim, self.cfg.diffusion_steps);
        self.loss_with(batch, &draw)
    }

    /// The skill half: encoder, quantisation (with LISA's holding), decoder: the per-step
    /// condition, `α L_skill` (if any) and its parts.
    pub(super) fn skill_forward(&self, batch: &Batch) -> Result<SkillForward> {
        let dev = Device::Cpu;
        let (s, l, _) = batch.dims();
        let b = batch.len();
        let (enc, cb) = match (&self.encoder, &self.codebook) {
            (Some(e), Some(c)) => (e, c),
            _ => {
                let idx = Tensor::from_vec(batch.step_trajectory(), b, &dev)?;
                let scale = self.cfg.text_input_scale() as f64;
                let cond = (batch.text.index_select(&idx, 0)? * scale)?; // (B, L)
                return Ok(SkillForward {
                    cond,
                    loss: None,
                    recon: 0.0,
                    commit: 0.0,
                    codebook: 0.0,
                    stats: SkillStats::default(),
                });
            }
        };
        let input = Tensor::from_vec(
            batch.encoder_input(self.cfg.text_input_scale()),
            (b, s + l),
            &dev,
        )?; // (B, S + L)
        let hold = self
            .cfg
            .method
            .holds_skills()
            .then(|| batch.hold_anchors(self.cfg.horizon));
        let input = match &hold {
            Some((anchors, _)) => {
                input.index_select(&Tensor::from_slice(anchors, anchors.len(), &dev)?, 0)?
            }
            None => input,
        };
        let z = enc.forward(&input)?; // (rows, d)
        let vq = cb.quantize(&z)?;
        let (z_q, step_indices) = match &hold {
            Some((_, of_step)) => (
                vq.z_q
                    .index_select(&Tensor::from_slice(of_step, b, &dev)?, 0)?, // (B, d)
                of_step
                    .iter()
                    .map(|&a| vq.indices[a as usize])
                    .collect::<Vec<u32>>(),
            ),
            None => (vq.z_q.clone(), vq.indices.clone()),
        };
        let c = &self.cfg;
        let mut skill = (&vq.commit * c.w_commit)?;
        if c.codebook_update == CodebookUpdate::Loss {
            skill = (skill + (&vq.codebook * c.w_codebook)?)?;
        }
        let mut recon_v = 0.0;
        if let Some(dec) = &self.decoder {
            let slots = DecoderSlots::new(
                &step_indices,
                &batch.offsets,
                c.recon_options,
                c.decoder_input,
            );
            let pred = dec.forward(&z_q, &slots)?; // (N, L)
            let recon = match c.recon_reduction {
                // ‖q(U(z)) − E(l)‖², averaged over the N trajectories
                ReconReduction::Sum => {
                    ((&pred - &batch.text)?.sqr()?.sum_all()? / batch.num_trajectories() as f64)?
                }
                ReconReduction::Mean => mse(&pred, &batch.text)?,
            };
            recon_v = scalar(&recon)?;
            skill = (skill + (recon * c.w_rec)?)?;
        }
        let (commit, codebook) = (scalar(&vq.commit)?, scalar(&vq.codebook)?);
        let stats = SkillStats {
            z: z.flatten_all()?.to_vec1::<f32>()?,
            indices: vq.indices,
            mean_run_length: mean_run_length(&step_indices, &batch.offsets),
            step_indices,
        };
        Ok(SkillForward {
            cond: z_q,
            loss: Some((skill * c.alpha)?),
            recon: recon_v,
            commit,
            codebook,
            stats,
        })
    }

    /// `L = α L_skill + γ L_ddpm` for `batch` with the given noise (candle autograd).
    pub fn loss_with(&self, batch: &Batch, draw: &NoiseDraw) -> Result<Losses> {
        batch.check_fits(&self.cfg)?;
        let (time, denoiser) = match &self.head {
            PolicyHead::Diffusion { time, denoiser } => (time, denoiser),
            PolicyHead::Dt(_) => {
                return Err(ModelError::config(
                    "method",
                    format!(
                        "{} is a Decision-Transformer model: its loss takes no diffusion noise (use Model::loss)",
                        self.cfg.method
                    ),
                ))
            }
        };
        let dev = Device::Cpu;
        let b = batch.len();
        let a = batch.action_dim;
        if draw.t.len() != b || draw.eps.len() != b * a {
            return Err(ModelError::Batch(
                "noise draw does not match the batch".into(),
            ));
        }
        let sk = self.skill_forward(batch)?;
        let cond = &sk.cond;
        let x_t = self
            .schedule
            .add_noise(&batch.actions_host, &draw.eps, &draw.t, a);
        let x_t = Tensor::from_vec(x_t, (b, a), &dev)?; // (B, A)
        let temb = time.forward(&draw.t)?; // (B, Th)
        let ctx = Tensor::cat(&[&batch.obs, &temb, cond], 1)?; // (B, S + Th + C)
        let eps_hat = denoiser.forward(&x_t, &ctx)?; // (B, A)
        let eps = Tensor::from_slice(&draw.eps, (b, a), &dev)?;
        let ddpm = mse(&eps_hat, &eps)?;
        let ddpm_v = scalar(&ddpm)?;
        let mut total = (ddpm * self.cfg.gamma)?;
        if let Some(s) = sk.loss {
            total = (total + s)?;
        }
        Ok(Losses {
            total,
            ddpm: ddpm_v,
            recon: sk.recon,
            commit: sk.commit,
            codebook: sk.codebook,
            action_ce: None,
            stats: sk.stats,
        })
    }

    /// The codebook's bookkeeping after an optimizer step: usage window, EMA update, and the
    /// reinitialisation when due (`iteration` 1-based, `epoch` 0-based).
    pub fn after_step(
        &mut self,
        stats: &SkillStats,
        iteration: u64,
        epoch: u64,
        rng: &mut ModelRng,
    ) -> Result<Vec<ReinitEvent>> {
        let mode = self.cfg.effective_reinit();
        let mut rcfg = self.cfg.reinit.clone();
        rcfg.mode = mode;
        let cb = match &mut self.codebook {
            Some(c) => c,
            None => return Ok(Vec::new()),
        };
        cb.record_usage(&stats.indices);
        cb.ema_update(&stats.z, &stats.indices)?;
        if Codebook::reinit_due(&rcfg, iteration, epoch, self.planned_iterations) {
            return Ok(cb.reinit(&rcfg, &stats.z, rng)?);
        }
        Ok(Vec::new())
    }

    /// `kmeans` mode: initialises the codebook from this batch's encoder outputs (the option
    /// selector's at the option steps), once.
    /// (Also for the methods that always start so, [`Method::kmeans_init`](super::Method::kmeans_init).)
    pub fn maybe_kmeans_init(&mut self, batch: &Batch, rng: &mut ModelRng) -> Result<bool> {
        if self.cfg.effective_reinit() != ReinitMode::Kmeans && !self.cfg.method.kmeans_init() {
            return Ok(false);
        }
        if self.codebook.as_ref().is_none_or(|c| c.kmeans_done) {
            return Ok(false);
        }
        let z = match (&self.selector, &self.encoder) {
            // the selector's outputs at the option steps, without dropout
            (Some(sel), _) => self.selector_options(sel, batch, None)?.z,
            (None, Some(enc)) => {
                let (s, l, _) = batch.dims();
                let input = Tensor::from_vec(
                    batch.encoder_input(self.cfg.text_input_scale()),
                    (batch.len(), s + l),
                    &Device::Cpu,
                )?;
                enc.forward(&input)?
            }
            (None, None) => return Ok(false),
        };
        let z = z.detach().flatten_all()?.to_vec1::<f32>()?;
        let iters = self.cfg.reinit.kmeans_iters;
        match &mut self.codebook {
            Some(cb) => cb.kmeans_init(&z, iters, rng)?,
            None => return Ok(false),
        }
        Ok(true)
    }

    /// One full training step (loss, backward, AdamW, codebook bookkeeping) on the fused CPU
    /// path with [`fused::default_threads`](super::fused::default_threads) threads (or those of
    /// [`Model::set_threads`]); the same computation and random stream as
    /// [`Model::train_step_candle`] (see `fused/tests.rs`). `iteration` is 1-based, `epoch`
    /// 0-based. For the DT presets the transformer is fused and the skill half stays on candle
    /// ([`Model::dt_fused_step`]).
    pub fn train_step(
        &mut self,
        batch: &Batch,
        opt: &mut FusedAdamW,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        let trainer = self.trainer.take().unwrap_or_default();
        let report = if matches!(self.head, PolicyHead::Dt(_)) {
            self.dt_fused_step(&trainer, batch, opt, rng, iteration, epoch)
        } else {
            self.fused_step(&trainer, batch, opt, rng, iteration, epoch)
        };
        self.trainer = Some(trainer);
        report
    }

    /// [`Model::train_step`] with `trainer`'s threads and buffers.
    fn fused_step(
        &mut self,
        trainer: &FusedTrainer,
        batch: &Batch,
        opt: &mut FusedAdamW,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        self.maybe_kmeans_init(batch, rng)?;
        let draw = NoiseDraw::draw(rng, batch.len(), batch.dims().2, self.cfg.diffusion_steps);
        // The batch is checked before the weights (as the fused step itself does).
        batch.check_fits(&self.cfg)?;
        let mut g = trainer.grads(&self.train_snapshot()?, batch, &draw)?;
        trainer.apply(opt, &mut g)?;
        let losses = Losses {
            total: Tensor::new(g.total, &Device::Cpu)?,
            ddpm: g.ddpm,
            recon: g.recon,
            commit: g.commit,
            codebook: g.codebook,
            action_ce: None,
            stats: g.stats,
        };
        self.report(g.total, &losses, iteration, epoch, rng)
    }

    /// Sets the number of threads [`Model::train_step`] uses (default: `RAYON_NUM_THREADS`, else
    /// the available parallelism). The result does not depend on it beyond float rounding.
    pub fn set_threads(&mut self, threads: usize) {
        self.trainer = Some(FusedTrainer::new(threads));
    }

    /// One full training step on the candle autograd path.
    pub fn train_step_candle(
        &mut self,
        batch: &Batch,
        opt: &mut FusedAdamW,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        self.maybe_kmeans_init(batch, rng)?;
        let losses = self.loss(batch, rng)?;
        let total = scalar(&losses.total)?;
        let grads = losses.total.backward()?;
        opt.step(&grads)?;
        self.report(total, &losses, iteration, epoch, rng)
    }

    /// The step's figures from its losses, after the codebook's bookkeeping
    /// ([`Model::after_step`]).
    pub(crate) fn report(
        &mut self,
        total: f32,
        l: &Losses,
        iteration: u64,
        epoch: u64,
        rng: &mut ModelRng,
    ) -> Result<StepReport> {
        let (codes_used, perplexity, mi_bits, mi_relative_bits) = match &self.codebook {
            Some(cb) => {
                let counts = mi::usage_counts(&l.stats.indices, cb.num_codes());
                let codes = cb.codes()?;
                (
                    mi::codes_used(&counts),
                    mi::perplexity(&counts),
                    mi::mutual_information_bits(&l.stats.z, &codes, cb.dim()),
                    mi::mutual_information_bits_relative(
                        &l.stats.z,
                        &codes,
                        cb.dim(),
                        self.cfg.mi_relative_temperature,
                    ),
                )
            }
            None => (0, 0.0, 0.0, 0.0),
        };
        let reinit = self.after_step(&l.stats, iteration, epoch, rng)?;
        Ok(StepReport {
            total,
            ddpm: l.ddpm,
            recon: l.recon,
            commit: l.commit,
            codebook: l.codebook,
            action_ce: l.action_ce,
            codes_used,
            perplexity,
            mi_bits,
            mi_relative_bits,
            mean_run_length: l.stats.mean_run_length,
            reinit,
        })
    }
}
