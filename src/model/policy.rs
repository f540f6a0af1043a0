//! The inference side of a [`Model`]: [`Model::policy`] takes a [`Policy`] on a snapshot of
//! the weights, which chooses skills (with LISA's holding for the methods that hold), decodes
//! skill sequences back to text embeddings, and samples actions with DDPM or DDIM, on the fused
//! kernels ([`Policy::act`]) or in candle ops ([`Policy::act_candle`], the reference).

use super::act::{Act, SkillTracker};
use super::codebook::{nearest_codes, Codebook, SkillId};
use super::config::ModelConfig;
use super::diffusion::{
    ActionSpec, DdimSampler, DdpmSampler, Denoiser, NoiseSchedule, SamplerSpec, TimeEmbedding,
};
use super::error::{ModelError, Result};
use super::fused::FusedPolicy;
use super::lcsd::Model;
use super::rng::ModelRng;
use super::skill_decoder::SkillDecoder;
use super::skill_encoder::SkillEncoder;
use candle_core::{Device, Tensor};

impl Model {
    /// An inference policy on a snapshot of the weights (detached copies: no autograd graph
    /// ever builds up, and later training does not change it; take a new one after training).
    pub fn policy(&self) -> Result<Policy> {
        Ok(Policy {
            cfg: self.cfg.clone(),
            encoder: self
                .encoder
                .as_ref()
                .map(SkillEncoder::snapshot)
                .transpose()?,
            codebook: self.codebook.as_ref().map(Codebook::snapshot).transpose()?,
            decoder: self
                .decoder
                .as_ref()
                .map(SkillDecoder::snapshot)
                .transpose()?,
            time: self.time.snapshot()?,
            denoiser: self.denoiser.snapshot()?,
            schedule: self.schedule.clone(),
            fused: FusedPolicy::new(&self.param_snapshot())?,
        })
    }
}

/// The inference side of a [`Model`], on a snapshot of its weights. [`Policy::act`] runs the
/// fused CPU kernels; [`Policy::act_candle`] is the same computation in candle ops (the
/// reference the tests compare against).
#[derive(Clone, Debug)]
pub struct Policy {
    pub cfg: ModelConfig,
    encoder: Option<SkillEncoder>,
    codebook: Option<Tensor>,
    decoder: Option<SkillDecoder>,
    time: TimeEmbedding,
    denoiser: Denoiser,
    schedule: NoiseSchedule,
    fused: FusedPolicy,
}

impl Policy {
    fn encoder_and_codebook(&self) -> Result<(&SkillEncoder, &Tensor)> {
        match (&self.encoder, &self.codebook) {
            (Some(e), Some(c)) => Ok((e, c)),
            _ => Err(ModelError::config(
                "method",
                format!("{} has no skills", self.cfg.method),
            )),
        }
    }

    /// The skill encoder's continuous outputs before quantisation: `obs` (B, S), `text` (B, L)
    /// -> B rows of `skill_dim` values, flat (row-major).
    pub fn encode(&self, obs: &Tensor, text: &Tensor) -> Result<Vec<f32>> {
        let (enc, _) = self.encoder_and_codebook()?;
        let text = (text * self.cfg.text_input_scale() as f64)?;
        Ok(enc
            .forward_parts(obs, &text)? // (B, skill_dim)
            .flatten_all()?
            .to_vec1::<f32>()?)
    }

    /// The codebook's vectors: `num_codes` rows of `skill_dim` values, flat (row-major).
    pub fn code_vectors(&self) -> Result<Vec<f32>> {
        let (_, cb) = self.encoder_and_codebook()?;
        Ok(cb.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Nearest code of each row: `obs` (B, S), `text` (B, L) -> B skills (no holding).
    pub fn skills(&self, obs: &Tensor, text: &Tensor) -> Result<Vec<SkillId>> {
        let z = self.encode(obs, text)?;
        let codes = self.code_vectors()?;
        Ok(nearest_codes(&z, &codes, self.cfg.skill_dim)
            .into_iter()
            .map(SkillId)
            .collect())
    }

    /// The skill in force at each step of one episode (`obs` (T, S), `text` (T, L)), with LISA's
    /// holding for the methods that hold.
    pub fn episode_skills(&self, obs: &Tensor, text: &Tensor) -> Result<Vec<SkillId>> {
        let s = self.skills(obs, text)?;
        if !self.cfg.method.holds_skills() {
            return Ok(s);
        }
        let h = self.cfg.horizon;
        Ok((0..s.len()).map(|i| s[i - i % h]).collect())
    }

    /// The decoder's reconstruction of each skill sequence: (N, text_dim).
    pub fn reconstruct(&self, sequences: &[Vec<SkillId>]) -> Result<Tensor> {
        let (dec, cb) = match (&self.decoder, &self.codebook) {
            (Some(d), Some(c)) => (d, c),
            _ => {
                return Err(ModelError::config(
                    "method",
                    format!("{} has no skill decoder", self.cfg.method),
                ))
            }
        };
        let seqs: Vec<Vec<u32>> = sequences
            .iter()
            .map(|s| s.iter().map(|k| k.0).collect())
            .collect();
        Ok(dec.reconstruct(cb, &seqs)?)
    }

    /// The condition rows for this step, updating the trackers.
    fn condition(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
    ) -> Result<(Tensor, Vec<Option<SkillId>>)> {
        let b = obs.dims()[0];
        let cb = match &self.codebook {
            Some(c) => c,
            None => {
                let scale = self.cfg.text_input_scale() as f64;
                return Ok(((text * scale)?, vec![None; b]));
            }
        };
        let hold = self.cfg.method.holds_skills();
        let need: Vec<usize> = (0..b)
            .filter(|&i| {
                !hold
                    || trackers[i].skill.is_none()
                    || trackers[i].step.is_multiple_of(self.cfg.horizon)
            })
            .collect();
        if !need.is_empty() {
            let fresh = if need.len() == b {
                self.skills(obs, text)?
            } else {
                let idx = Tensor::from_vec(
                    need.iter().map(|&i| i as u32).collect::<Vec<_>>(),
                    need.len(),
                    &Device::Cpu,
                )?;
                self.skills(&obs.index_select(&idx, 0)?, &text.index_select(&idx, 0)?)?
            };
            for (&i, k) in need.iter().zip(fresh) {
                trackers[i].skill = Some(k);
            }
        }
        let ids: Vec<u32> = trackers
            .iter()
            .map(|t| t.skill.map(|k| k.0).unwrap_or(0))
            .collect();
        let cond = cb.index_select(&Tensor::from_vec(ids, b, &Device::Cpu)?, 0)?; // (B, d)
        Ok((cond, trackers.iter().map(|t| t.skill).collect()))
    }

    /// One action per row: `obs` (B, S), `text` (B, L) (the instruction embedding repeated per
    /// row), one tracker per row (advanced by one step), the sampler and the noise generator.
    /// Returns the actions and the skill in force per row.
    pub fn act(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let o = obs.flatten_all()?.to_vec1::<f32>()?;
        let t = text.flatten_all()?.to_vec1::<f32>()?;
        self.fused.act(&o, &t, trackers, sampler, rng)
    }

    /// As [`Policy::act`] on row-major buffers: `obs` (B · S), `text` (B · L).
    pub fn act_slices(
        &self,
        obs: &[f32],
        text: &[f32],
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        self.fused.act(obs, text, trackers, sampler, rng)
    }

    /// Uses `threads` threads for [`Policy::act`] (default: `RAYON_NUM_THREADS`, else the
    /// available parallelism).
    pub fn with_fused_threads(mut self, threads: usize) -> Self {
        self.fused = self.fused.with_threads(threads);
        self
    }

    /// The fused inference kernels this policy runs.
    pub fn fused(&self) -> &FusedPolicy {
        &self.fused
    }

    /// Whether any weight of the candle side would record an autograd graph (never: the
    /// weights are detached copies).
    pub fn tracks_gradients(&self) -> bool {
        let mut ts: Vec<&Tensor> = Vec::new();
        if let Some(e) = &self.encoder {
            ts.extend(e.mlp.layers.iter().map(|l| &l.weight));
        }
        ts.extend(self.denoiser.blocks.iter().map(|b| &b.hidden.weight));
        ts.extend(self.time.mlp.layers.iter().map(|l| &l.weight));
        ts.extend(self.codebook.iter());
        ts.iter().any(|t| t.track_op())
    }

    /// [`Policy::act`] computed with candle ops.
    pub fn act_candle(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let b = obs.dims()[0];
        if trackers.len() != b || text.dims()[0] != b {
            return Err(ModelError::Batch(format!(
                "{b} observations, {} text rows, {} trackers",
                text.dims()[0],
                trackers.len()
            )));
        }
        let (cond, skills) = self.condition(obs, text, trackers)?;
        let a = self.cfg.action.dim();
        let th = self.cfg.time_hidden;
        let eps = |x: &[f32], t: usize| -> candle_core::Result<Vec<f32>> {
            let x = Tensor::from_slice(x, (b, a), &Device::Cpu)?;
            let temb = self.time.forward(&[t])?.broadcast_as((b, th))?; // (B, Th)
            let ctx = Tensor::cat(&[obs, &temb, &cond], 1)?;
            self.denoiser
                .forward(&x, &ctx)?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        let raw = match *sampler {
            SamplerSpec::Ddpm => DdpmSampler {
                clip_sample: self.cfg.clip_sample,
            }
            .sample(&self.schedule, b, a, rng, eps)?,
            SamplerSpec::Ddim { steps, eta } => DdimSampler {
                steps,
                eta,
                clip_sample: self.cfg.clip_sample,
            }
            .sample(&self.schedule, b, a, rng, eps)?,
        };
        for t in trackers.iter_mut() {
            t.step += 1;
        }
        let actions: Vec<Vec<f32>> = raw
            .chunks_exact(a)
            .map(|r| self.cfg.action.decode(r))
            .collect();
        let discrete = matches!(self.cfg.action, ActionSpec::Discrete { .. })
            .then(|| actions.iter().map(|v| v[0] as usize).collect());
        Ok(Act {
            actions,
            discrete,
            skills,
            raw,
        })
    }
}
