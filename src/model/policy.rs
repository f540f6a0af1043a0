//! The inference side of a [`Model`]: [`Model::policy`] takes a [`Policy`] on a snapshot of
//! the weights, which chooses skills (with LISA's holding for the methods that hold), decodes
//! skill sequences back to text embeddings, and samples actions with DDPM or DDIM, on the fused
//! kernels ([`Policy::act`]) or in candle ops ([`Policy::act_candle`], the reference). A
//! Decision-Transformer policy acts in candle ops on the context window each environment's
//! [`SkillTracker`] keeps (the last K steps), taking the most likely action as LISA does.
//! `lisa` and `lisa-init` choose each option with LISA's option selector over the instruction
//! and the episode's states so far (kept in the tracker's `history`).

use super::act::{Act, ContextStep, SkillTracker};
use super::codebook::{nearest_codes, Codebook, SkillId};
use super::config::ModelConfig;
use super::diffusion::{
    ActionSpec, DdimSampler, DdpmSampler, Denoiser, NoiseSchedule, SamplerSpec, TimeEmbedding,
};
use super::dt::{DecisionTransformer, DtInput};
use super::error::{ModelError, Result};
use super::fused::{FusedDt, FusedPolicy};
use super::lcsd::{Model, PolicyHead};
use super::option_selector::{OptionSelector, SelectorInput};
use super::rng::ModelRng;
use super::skill_decoder::SkillDecoder;
use super::skill_encoder::SkillEncoder;
use candle_core::{Device, Tensor};

impl Model {
    /// An inference policy on a snapshot of the weights (detached copies: no autograd graph
    /// ever builds up, and later training does not change it; take a new one after training).
    pub fn policy(&self) -> Result<Policy> {
        let head = match &self.head {
            PolicyHead::Diffusion { time, denoiser } => Head::Diffusion {
                time: time.snapshot()?,
                denoiser: denoiser.snapshot()?,
                schedule: self.schedule.clone(),
                fused: Box::new(FusedPolicy::new(&self.param_snapshot())?),
            },
            PolicyHead::Dt(dt) => Head::Dt(dt.snapshot()?, Box::new(FusedDt::new(dt)?)),
        };
        Ok(Policy {
            cfg: self.cfg.clone(),
            encoder: self
                .encoder
                .as_ref()
                .map(SkillEncoder::snapshot)
                .transpose()?,
            selector: self
                .selector
                .as_ref()
                .map(OptionSelector::snapshot)
                .transpose()?,
            codebook: self.codebook.as_ref().map(Codebook::snapshot).transpose()?,
            decoder: self
                .decoder
                .as_ref()
                .map(SkillDecoder::snapshot)
                .transpose()?,
            head,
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
    selector: Option<OptionSelector>,
    codebook: Option<Tensor>,
    decoder: Option<SkillDecoder>,
    head: Head,
}

/// The policy half of a [`Policy`].
#[derive(Clone, Debug)]
enum Head {
    Diffusion {
        time: TimeEmbedding,
        denoiser: Denoiser,
        schedule: NoiseSchedule,
        /// Boxed: the kernels' copy of the weights and configuration is large.
        fused: Box<FusedPolicy>,
    },
    /// The candle transformer (the reference) and its fused inference kernels.
    Dt(DecisionTransformer, Box<FusedDt>),
}

impl Policy {
    fn codebook(&self) -> Result<&Tensor> {
        self.codebook.as_ref().ok_or_else(|| {
            ModelError::config("method", format!("{} has no skills", self.cfg.method))
        })
    }

    /// The skill encoder's continuous outputs before quantisation: `obs` (B, S), `text` (B, L)
    /// -> B rows of `skill_dim` values, flat (row-major). For `lisa` and `lisa-init` the rows are
    /// one episode's steps from its start (`text` its instruction, repeated) and row t is the
    /// option selector's output at step t, read from the instruction and the states up to t.
    pub fn encode(&self, obs: &Tensor, text: &Tensor) -> Result<Vec<f32>> {
        self.codebook()?;
        let b = obs.dims()[0];
        if text.dims()[0] != b {
            return Err(ModelError::Batch(format!(
                "{b} observations but {} text rows",
                text.dims()[0]
            )));
        }
        let scaled = (text * self.cfg.text_input_scale() as f64)?;
        let z = match (&self.selector, &self.encoder) {
            (Some(_), _) if b == 0 => return Ok(Vec::new()),
            (Some(sel), _) => {
                let x = SelectorInput {
                    text: scaled.narrow(0, 0, 1)?,
                    states: obs.reshape((1, b, self.cfg.state_dim))?,
                    timesteps: (0..b).map(|t| t.min(u32::MAX as usize) as u32).collect(),
                };
                sel.forward(&x, None)? // (1, B, skill_dim)
            }
            (None, Some(enc)) => enc.forward_parts(obs, &scaled)?, // (B, skill_dim)
            (None, None) => {
                return Err(ModelError::config(
                    "method",
                    format!("{} has no skill encoder", self.cfg.method),
                ))
            }
        };
        Ok(z.flatten_all()?.to_vec1::<f32>()?)
    }

    /// The codebook's vectors: `num_codes` rows of `skill_dim` values, flat (row-major).
    pub fn code_vectors(&self) -> Result<Vec<f32>> {
        Ok(self.codebook()?.flatten_all()?.to_vec1::<f32>()?)
    }

    /// Nearest code of each row of [`Policy::encode`]: `obs` (B, S), `text` (B, L) -> B skills
    /// (no holding).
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
        if let Some(sel) = &self.selector {
            let fresh = self.select_options(sel, obs, text, trackers, &need)?;
            for (&i, k) in need.iter().zip(fresh) {
                trackers[i].skill = Some(k);
            }
            let s = self.cfg.state_dim;
            let obs_v = obs.flatten_all()?.to_vec1::<f32>()?;
            let keep = sel.cfg.max_timestep.saturating_sub(1);
            for (i, tr) in trackers.iter_mut().enumerate() {
                tr.history.push(obs_v[i * s..(i + 1) * s].to_vec());
                let extra = tr.history.len().saturating_sub(keep);
                tr.history.drain(..extra);
            }
        } else if !need.is_empty() {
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

    /// The option selector's choice for rows `need`: over the instruction, the tracker's history
    /// (the episode's earlier states, at most `dt.max_timestep − 1`) and this step's state, the
    /// nearest code of its output at this step.
    fn select_options(
        &self,
        sel: &OptionSelector,
        obs: &Tensor,
        text: &Tensor,
        trackers: &[SkillTracker],
        need: &[usize],
    ) -> Result<Vec<SkillId>> {
        if need.is_empty() {
            return Ok(Vec::new());
        }
        let s = self.cfg.state_dim;
        let keep = |tr: &SkillTracker| tr.history.len().min(sel.cfg.max_timestep - 1);
        let width = need
            .iter()
            .map(|&i| keep(&trackers[i]) + 1)
            .max()
            .unwrap_or(1);
        let r = need.len();
        let obs_v = obs.flatten_all()?.to_vec1::<f32>()?;
        let (mut st, mut ts) = (vec![0f32; r * width * s], vec![0u32; r * width]);
        for (row, &i) in need.iter().enumerate() {
            let tr = &trackers[i];
            let past = &tr.history[tr.history.len() - keep(tr)..];
            let first = tr.step.saturating_sub(past.len());
            let now = &obs_v[i * s..(i + 1) * s];
            for (j, state) in past.iter().map(Vec::as_slice).chain([now]).enumerate() {
                let slot = row * width + j;
                if state.len() != s {
                    return Err(ModelError::Batch(format!(
                        "tracker {i}: a state of {} features in its history, the model expects {s}",
                        state.len()
                    )));
                }
                st[slot * s..(slot + 1) * s].copy_from_slice(state);
                ts[slot] = (first + j).min(u32::MAX as usize) as u32;
            }
        }
        let dev = Device::Cpu;
        let idx = Tensor::from_vec(need.iter().map(|&i| i as u32).collect(), r, &dev)?;
        let x = SelectorInput {
            text: (text.index_select(&idx, 0)? * self.cfg.text_input_scale() as f64)?,
            states: Tensor::from_vec(st, (r, width, s), &dev)?,
            timesteps: ts,
        };
        // each row's output at its current step (the last of its history)
        let at: Vec<usize> = need.iter().map(|&i| keep(&trackers[i])).collect();
        let z = sel.forward_at(&x, &at)?.flatten_all()?.to_vec1::<f32>()?; // (R · d)
        Ok(nearest_codes(&z, &self.code_vectors()?, self.cfg.skill_dim)
            .into_iter()
            .map(SkillId)
            .collect())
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
        match &self.head {
            Head::Diffusion { fused, .. } => {
                let o = obs.flatten_all()?.to_vec1::<f32>()?;
                let t = text.flatten_all()?.to_vec1::<f32>()?;
                fused.act(&o, &t, trackers, sampler, rng)
            }
            Head::Dt(dt, fused) => self.act_dt(dt, Some(fused), obs, text, trackers),
        }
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
        match &self.head {
            Head::Diffusion { fused, .. } => fused.act(obs, text, trackers, sampler, rng),
            Head::Dt(dt, fused) => {
                let (s, l) = (self.cfg.state_dim, self.cfg.text_dim);
                let b = trackers.len();
                if obs.len() != b * s || text.len() != b * l {
                    return Err(ModelError::Batch(format!(
                        "{b} trackers but {} observation and {} text values",
                        obs.len(),
                        text.len()
                    )));
                }
                let o = Tensor::from_slice(obs, (b, s), &Device::Cpu)?;
                let t = Tensor::from_slice(text, (b, l), &Device::Cpu)?;
                self.act_dt(dt, Some(fused), &o, &t, trackers)
            }
        }
    }

    /// Uses `threads` threads for [`Policy::act`] (default: `RAYON_NUM_THREADS`, else the
    /// available parallelism), for the diffusion model's kernels and the Decision Transformer's.
    /// (A `lisa` policy's option selector still runs on candle's threads.)
    pub fn with_fused_threads(mut self, threads: usize) -> Self {
        match &mut self.head {
            Head::Diffusion { fused, .. } => **fused = (**fused).clone().with_threads(threads),
            Head::Dt(_, fused) => **fused = (**fused).clone().with_threads(threads),
        }
        self
    }

    /// The fused inference kernels this policy runs (none for a Decision Transformer).
    pub fn fused(&self) -> Option<&FusedPolicy> {
        match &self.head {
            Head::Diffusion { fused, .. } => Some(fused.as_ref()),
            Head::Dt(..) => None,
        }
    }

    /// The policy is a Decision Transformer (else the diffusion model).
    pub fn is_dt(&self) -> bool {
        matches!(self.head, Head::Dt(..))
    }

    /// One Decision-Transformer step per row: the condition (with LISA's holding), the window
    /// of the tracker's context and this state, the most likely action; the step joins the
    /// context (trimmed to K − 1 steps). The logits come from the fused kernels when given,
    /// else from the candle forward.
    fn act_dt(
        &self,
        dt: &DecisionTransformer,
        fused: Option<&FusedDt>,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
    ) -> Result<Act> {
        let b = batch_size(obs, text, trackers)?;
        let (cond, skills) = self.condition(obs, text, trackers)?;
        let (s, a) = (self.cfg.state_dim, self.cfg.action.dim());
        let c = cond.dims()[1];
        let k = dt.cfg.context.max(1);
        let obs_v = obs.flatten_all()?.to_vec1::<f32>()?;
        let cond_v = cond.flatten_all()?.to_vec1::<f32>()?;
        let keep = |tr: &SkillTracker| tr.context.len().min(k - 1);
        let width = trackers.iter().map(|tr| keep(tr) + 1).max().unwrap_or(1);
        let (mut st, mut co, mut ac) = (
            vec![0f32; b * width * s],
            vec![0f32; b * width * c],
            vec![0f32; b * width * a],
        );
        let mut ts = vec![0u32; b * width];
        for (r, tr) in trackers.iter().enumerate() {
            let past = &tr.context[tr.context.len() - keep(tr)..];
            let now = ContextStep {
                obs: obs_v[r * s..(r + 1) * s].to_vec(),
                cond: cond_v[r * c..(r + 1) * c].to_vec(),
                action: 0,
                t: tr.step,
            };
            for (j, step) in past.iter().chain(std::iter::once(&now)).enumerate() {
                let slot = r * width + j;
                st[slot * s..(slot + 1) * s].copy_from_slice(&step.obs);
                co[slot * c..(slot + 1) * c].copy_from_slice(&step.cond);
                // The current step's action is never read: its token comes after the logits.
                if j < past.len() {
                    ac[slot * a + step.action as usize] = 1.0;
                }
                ts[slot] = step.t.min(u32::MAX as usize) as u32;
            }
        }
        let read: Vec<usize> = trackers.iter().map(keep).collect();
        let logits: Vec<f32> = match fused {
            Some(f) => f.logits(width, &st, &co, &ac, &ts, &read), // (B, A)
            None => {
                let dev = Device::Cpu;
                let x = DtInput {
                    states: Tensor::from_vec(st, (b, width, s), &dev)?,
                    cond: Tensor::from_vec(co, (b, width, c), &dev)?,
                    actions: Tensor::from_vec(ac, (b, width, a), &dev)?,
                    timesteps: ts,
                };
                let all = dt.forward(&x, None)?.to_vec3::<f32>()?; // (B, width, A)
                all.iter()
                    .zip(&read)
                    .flat_map(|(rows, &k)| rows[k].clone())
                    .collect()
            }
        };
        let mut actions = Vec::with_capacity(b);
        let mut raw = vec![-1f32; b * a];
        for (r, tr) in trackers.iter_mut().enumerate() {
            let row = &logits[r * a..(r + 1) * a];
            let best = (0..a)
                .max_by(|&x, &y| row[x].total_cmp(&row[y]).then(y.cmp(&x)))
                .unwrap_or(0);
            raw[r * a + best] = 1.0;
            actions.push(best);
            tr.context.push(ContextStep {
                obs: obs_v[r * s..(r + 1) * s].to_vec(),
                cond: cond_v[r * c..(r + 1) * c].to_vec(),
                action: best as u32,
                t: tr.step,
            });
            let extra = tr.context.len().saturating_sub(k - 1);
            tr.context.drain(..extra);
            tr.step += 1;
        }
        Ok(Act {
            actions: actions.iter().map(|&i| vec![i as f32]).collect(),
            discrete: Some(actions),
            skills,
            raw,
        })
    }

    /// Whether any weight of the candle side would record an autograd graph (never: the
    /// weights are detached copies).
    pub fn tracks_gradients(&self) -> bool {
        let mut ts: Vec<&Tensor> = Vec::new();
        if let Some(e) = &self.encoder {
            ts.extend(e.mlp.layers.iter().map(|l| &l.weight));
        }
        if let Some(sel) = &self.selector {
            ts.push(&sel.embed_state.weight);
            ts.extend(sel.blocks.iter().map(|b| &b.qkv.weight));
        }
        match &self.head {
            Head::Diffusion { time, denoiser, .. } => {
                ts.extend(denoiser.blocks.iter().map(|b| &b.hidden.weight));
                ts.extend(time.mlp.layers.iter().map(|l| &l.weight));
            }
            Head::Dt(dt, _) => ts.extend(dt.blocks.iter().map(|b| &b.qkv.weight)),
        }
        ts.extend(self.codebook.iter());
        ts.iter().any(|t| t.track_op())
    }

    /// [`Policy::act`] computed with candle ops (a Decision Transformer always is).
    pub fn act_candle(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let (time, denoiser, schedule) = match &self.head {
            Head::Diffusion {
                time,
                denoiser,
                schedule,
                ..
            } => (time, denoiser, schedule),
            Head::Dt(dt, _) => return self.act_dt(dt, None, obs, text, trackers),
        };
        let b = batch_size(obs, text, trackers)?;
        let (cond, skills) = self.condition(obs, text, trackers)?;
        let a = self.cfg.action.dim();
        let th = self.cfg.time_hidden;
        let eps = |x: &[f32], t: usize| -> candle_core::Result<Vec<f32>> {
            let x = Tensor::from_slice(x, (b, a), &Device::Cpu)?;
            let temb = time.forward(&[t])?.broadcast_as((b, th))?; // (B, Th)
            let ctx = Tensor::cat(&[obs, &temb, &cond], 1)?;
            denoiser.forward(&x, &ctx)?.flatten_all()?.to_vec1::<f32>()
        };
        let raw = match *sampler {
            SamplerSpec::Ddpm => DdpmSampler {
                clip_sample: self.cfg.clip_sample,
            }
            .sample(schedule, b, a, rng, eps)?,
            SamplerSpec::Ddim { steps, eta } => DdimSampler {
                steps,
                eta,
                clip_sample: self.cfg.clip_sample,
            }
            .sample(schedule, b, a, rng, eps)?,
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

/// The batch size of one `act` call: observations, text rows and trackers must agree.
fn batch_size(obs: &Tensor, text: &Tensor, trackers: &[SkillTracker]) -> Result<usize> {
    let b = obs.dims()[0];
    if trackers.len() != b || text.dims()[0] != b {
        return Err(ModelError::Batch(format!(
            "{b} observations, {} text rows, {} trackers",
            text.dims()[0],
            trackers.len()
        )));
    }
    Ok(b)
}
