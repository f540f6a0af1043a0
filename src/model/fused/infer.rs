//! Inference on owned copies of the weights ([`FusedPolicy`]): skills, and actions by DDPM or
//! DDIM without candle tensors in the loop. The state and condition are projected into the
//! denoiser once per action and the timestep embedding once per policy, so each denoising step
//! is only the hidden-to-hidden products.

use super::kernels::{add_bias, add_into, gemm_into, mlp_forward, Lin, Mat, Pool};
use super::snapshot::ParamSnapshot;
use super::threads::{default_threads, make_pool};
use crate::model::act::{Act, SkillTracker};
use crate::model::codebook::{nearest_codes, SkillId};
use crate::model::config::ModelConfig;
use crate::model::diffusion::{
    sinusoidal_embedding, ActionSpec, DdimSampler, DdpmSampler, Denoiser, NoiseSchedule,
    SamplerSpec,
};
use crate::model::error::{ModelError, Result};
use crate::model::ops::mish_forward;
use crate::model::rng::ModelRng;
use std::ops::Range;
use std::sync::Arc;

/// An owned linear layer.
#[derive(Clone, Debug)]
struct OwnedLin {
    w: Vec<f32>,
    b: Option<Vec<f32>>,
    inp: usize,
    out: usize,
}

impl OwnedLin {
    fn view(&self) -> Lin<'_> {
        Lin {
            w: &self.w,
            b: self.b.as_deref(),
            inp: self.inp,
            out: self.out,
            gw: None,
            gb: None,
        }
    }
}

/// The layer `{prefix}` of `snap` (weight `{prefix}.weight` (out, in), optional bias).
fn owned_lin(snap: &ParamSnapshot, prefix: &str) -> Result<OwnedLin> {
    let w = snap.require(&format!("{prefix}.weight"))?;
    Ok(OwnedLin {
        w: w.flatten_all()?.to_vec1::<f32>()?,
        b: match snap.tensor(&format!("{prefix}.bias")) {
            Some(b) => Some(b.to_vec1::<f32>()?),
            None => None,
        },
        inp: w.dims()[1],
        out: w.dims()[0],
    })
}

/// The MLP `{prefix}.0`, `{prefix}.1`, ... of `snap`.
fn owned_mlp(snap: &ParamSnapshot, prefix: &str) -> Result<Vec<OwnedLin>> {
    (0..snap.layers(prefix))
        .map(|i| owned_lin(snap, &format!("{prefix}.{i}")))
        .collect()
}

fn mlp_infer(layers: &[OwnedLin], x: &[f32], m: usize) -> Vec<f32> {
    let views: Vec<Lin> = layers.iter().map(OwnedLin::view).collect();
    mlp_forward(&views, x, m, &mut Pool::default()).out
}

/// The inference side of a model on its own copy of the weights: skills, actions by DDPM or
/// DDIM, without candle tensors in the loop.
#[derive(Clone)]
pub struct FusedPolicy {
    pub cfg: ModelConfig,
    enc: Vec<OwnedLin>,
    codes: Vec<f32>,
    hidden: Vec<OwnedLin>,
    context: Vec<Option<OwnedLin>>,
    out: OwnedLin,
    /// Per block with context: the timestep embedding's projection for every timestep (T, w_j).
    time_proj: Vec<Option<Vec<f32>>>,
    schedule: NoiseSchedule,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for FusedPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedPolicy")
            .field("method", &self.cfg.method)
            .field(
                "threads",
                &self
                    .pool
                    .as_ref()
                    .map(|p| p.current_num_threads())
                    .unwrap_or(1),
            )
            .finish()
    }
}

impl FusedPolicy {
    /// Owned copies of the weights in `snap` (its `trainable` list is not read).
    pub fn new(snap: &ParamSnapshot) -> Result<Self> {
        let cfg = snap.cfg.clone();
        let enc = owned_mlp(snap, "skill.encoder")?;
        let codes = match snap.tensor("skill.codebook.embeddings") {
            Some(c) => c.flatten_all()?.to_vec1::<f32>()?,
            None => Vec::new(),
        };
        let time = owned_mlp(snap, "policy.time")?;
        let blocks = snap.blocks()?;
        let hidden: Vec<OwnedLin> = (0..blocks.len())
            .map(|j| owned_lin(snap, &format!("policy.denoiser.blocks.{j}.hidden")))
            .collect::<Result<_>>()?;
        let context: Vec<Option<OwnedLin>> = blocks
            .iter()
            .enumerate()
            .map(|(j, &has)| {
                has.then(|| owned_lin(snap, &format!("policy.denoiser.blocks.{j}.context")))
                    .transpose()
            })
            .collect::<Result<_>>()?;
        let out = owned_lin(snap, "policy.denoiser.out")?;
        let t_all: Vec<usize> = (0..cfg.diffusion_steps).collect();
        let temb = mlp_infer(
            &time,
            &sinusoidal_embedding(&t_all, cfg.time_dim),
            t_all.len(),
        ); // (T, Th)
        let (s, th) = (cfg.state_dim, cfg.time_hidden);
        let time_proj = context
            .iter()
            .map(|c| {
                c.as_ref().map(|c| {
                    let mut y = vec![0f32; t_all.len() * c.out];
                    gemm_into(
                        &mut y,
                        Mat::new(&temb, t_all.len(), th),
                        c.view().wmat().cols(s, s + th).t(),
                        false,
                    );
                    y
                })
            })
            .collect();
        Ok(FusedPolicy {
            cfg,
            enc,
            codes,
            hidden,
            context,
            out,
            time_proj,
            schedule: snap.schedule.clone(),
            pool: make_pool(default_threads()),
        })
    }

    /// Nearest code per row for `obs` (B · S) and per-row `text` (B · L).
    pub fn skills(&self, obs: &[f32], text: &[f32]) -> Result<Vec<SkillId>> {
        let (s, l) = (self.cfg.state_dim, self.cfg.text_dim);
        if self.enc.is_empty() {
            return Err(ModelError::config(
                "method",
                format!("{} has no skills", self.cfg.method),
            ));
        }
        let b = obs.len() / s;
        if obs.len() != b * s || text.len() != b * l {
            return Err(ModelError::Batch(format!(
                "{} observation values and {} text values for rows of {s} and {l}",
                obs.len(),
                text.len()
            )));
        }
        let scale = self.cfg.text_input_scale();
        let mut x = Vec::with_capacity(b * (s + l));
        for i in 0..b {
            x.extend_from_slice(&obs[i * s..(i + 1) * s]);
            x.extend(text[i * l..(i + 1) * l].iter().map(|v| v * scale));
        }
        let z = mlp_infer(&self.enc, &x, b);
        Ok(nearest_codes(&z, &self.codes, self.cfg.skill_dim)
            .into_iter()
            .map(SkillId)
            .collect())
    }

    /// Per-block constant part of the pre-activations for these rows: `b_h + W_ctx[state] s +
    /// W_ctx[cond] c` (rows · w_j each).
    fn base(&self, obs: &[f32], cond: &[f32], rows: usize, cdim: usize) -> Vec<Vec<f32>> {
        let (s, th) = (self.cfg.state_dim, self.cfg.time_hidden);
        self.hidden
            .iter()
            .zip(&self.context)
            .map(|(h, c)| {
                let mut y = vec![0f32; rows * h.out];
                if let Some(c) = c {
                    let w = c.view().wmat();
                    gemm_into(&mut y, Mat::new(obs, rows, s), w.cols(0, s).t(), false);
                    gemm_into(
                        &mut y,
                        Mat::new(cond, rows, cdim),
                        w.cols(s + th, s + th + cdim).t(),
                        true,
                    );
                }
                add_bias(&mut y, h.b.as_ref().unwrap());
                y
            })
            .collect()
    }

    /// ε̂ for `rows` rows at timestep t: `x` (rows · A) -> `e` (rows · A). `split` shares each
    /// layer's output features between two threads (batch 1, where a step is a chain of
    /// matrix-vector products bound by memory bandwidth).
    fn denoise(&self, st: &mut RowState, x: &[f32], t: usize, e: &mut [f32], split: bool) {
        let nb = self.hidden.len();
        let rows = st.rows;
        for j in 0..nb {
            let h = self.hidden[j].view();
            let (done, rest) = st.ys.split_at_mut(j);
            let input: &[f32] = if j == 0 { x } else { &done[j - 1] };
            let p = &mut st.pre[j];
            let y = &mut rest[0];
            let tp = self.time_proj[j]
                .as_ref()
                .map(|tp| &tp[t * h.out..(t + 1) * h.out]);
            let skip = if self.cfg.skips {
                Denoiser::skip_source(nb, j).map(|s| &done[s][..])
            } else {
                None
            };
            let base = &st.base[j];
            let half = |lo: usize, hi: usize, p: &mut [f32], y: &mut [f32]| {
                // output features lo..hi of the single row
                let hl = Lin {
                    w: &h.w[lo * h.inp..hi * h.inp],
                    b: None,
                    inp: h.inp,
                    out: hi - lo,
                    gw: None,
                    gb: None,
                };
                p.copy_from_slice(&base[lo..hi]);
                hl.fwd(Mat::new(input, 1, h.inp), p, true);
                if let Some(tp) = tp {
                    add_into(p, &tp[lo..hi]);
                }
                mish_forward(p, y);
                if let Some(sk) = skip {
                    add_into(y, &sk[lo..hi]);
                }
            };
            if split && rows == 1 && h.out >= 64 {
                let mid = h.out / 2;
                let (p0, p1) = p.split_at_mut(mid);
                let (y0, y1) = y.split_at_mut(mid);
                rayon::join(|| half(0, mid, p0, y0), || half(mid, h.out, p1, y1));
            } else if rows == 1 {
                half(0, h.out, p, y);
            } else {
                p.copy_from_slice(base);
                h.fwd(Mat::new(input, rows, h.inp), p, true);
                if let Some(tp) = tp {
                    add_bias(p, tp);
                }
                mish_forward(p, y);
                if let Some(sk) = skip {
                    add_into(y, sk);
                }
            }
        }
        self.out
            .view()
            .fwd(Mat::new(&st.ys[nb - 1], rows, self.out.inp), e, false);
        add_bias(e, self.out.b.as_ref().unwrap());
    }

    /// One action per row (see [`Policy::act`](crate::model::Policy::act)); `obs` (B · S), `text` (B · L). With a
    /// thread pool, the rows are split between two threads (batch ≥ 2) or each layer's outputs
    /// are (batch 1); the result does not depend on it beyond float rounding.
    pub fn act(
        &self,
        obs: &[f32],
        text: &[f32],
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let cfg = &self.cfg;
        let (s, l, a) = (cfg.state_dim, cfg.text_dim, cfg.action.dim());
        let b = trackers.len();
        if obs.len() != b * s || text.len() != b * l {
            return Err(ModelError::Batch(format!(
                "{b} trackers but {} observation and {} text values",
                obs.len(),
                text.len()
            )));
        }
        // the condition
        let (cond, cdim, skills) = if cfg.method.uses_skills() {
            let hold = cfg.method.holds_skills();
            let need: Vec<usize> = (0..b)
                .filter(|&i| {
                    !hold
                        || trackers[i].skill.is_none()
                        || trackers[i].step.is_multiple_of(cfg.horizon)
                })
                .collect();
            if !need.is_empty() {
                let mut o = Vec::with_capacity(need.len() * s);
                let mut t = Vec::with_capacity(need.len() * l);
                for &i in &need {
                    o.extend_from_slice(&obs[i * s..(i + 1) * s]);
                    t.extend_from_slice(&text[i * l..(i + 1) * l]);
                }
                for (&i, k) in need.iter().zip(self.skills(&o, &t)?) {
                    trackers[i].skill = Some(k);
                }
            }
            let d = cfg.skill_dim;
            let mut c = Vec::with_capacity(b * d);
            for tr in trackers.iter() {
                let k = tr.skill.map(|k| k.0 as usize).unwrap_or(0);
                c.extend_from_slice(&self.codes[k * d..(k + 1) * d]);
            }
            (c, d, trackers.iter().map(|t| t.skill).collect())
        } else {
            let scale = cfg.text_input_scale();
            (text.iter().map(|v| v * scale).collect(), l, vec![None; b])
        };
        let parallel = self.pool.is_some();
        let parts: Vec<Range<usize>> = if parallel && b >= 2 {
            vec![0..b / 2, b / 2..b]
        } else {
            std::iter::once(0..b).collect()
        };
        let mut states: Vec<RowState> = parts
            .iter()
            .map(|r| {
                let rows = r.len();
                RowState {
                    rows,
                    base: self.base(
                        &obs[r.start * s..r.end * s],
                        &cond[r.start * cdim..r.end * cdim],
                        rows,
                        cdim,
                    ),
                    pre: self
                        .hidden
                        .iter()
                        .map(|h| vec![0f32; rows * h.out])
                        .collect(),
                    ys: self
                        .hidden
                        .iter()
                        .map(|h| vec![0f32; rows * h.out])
                        .collect(),
                }
            })
            .collect();
        let split = parallel && b == 1;
        let eps = |x: &[f32], t: usize| -> candle_core::Result<Vec<f32>> {
            let mut e = vec![0f32; b * a];
            if states.len() == 2 {
                let h = parts[0].len() * a;
                let (x0, x1) = x.split_at(h);
                let (e0, e1) = e.split_at_mut(h);
                let (s0, s1) = states.split_at_mut(1);
                rayon::join(
                    || self.denoise(&mut s0[0], x0, t, e0, false),
                    || self.denoise(&mut s1[0], x1, t, e1, false),
                );
            } else {
                self.denoise(&mut states[0], x, t, &mut e, split);
            }
            Ok(e)
        };
        let sample = || -> candle_core::Result<Vec<f32>> {
            match *sampler {
                SamplerSpec::Ddpm => DdpmSampler {
                    clip_sample: cfg.clip_sample,
                }
                .sample(&self.schedule, b, a, rng, eps),
                SamplerSpec::Ddim { steps, eta } => DdimSampler {
                    steps,
                    eta,
                    clip_sample: cfg.clip_sample,
                }
                .sample(&self.schedule, b, a, rng, eps),
            }
        };
        let raw = match &self.pool {
            Some(pool) => pool.install(sample)?,
            None => sample()?,
        };
        for t in trackers.iter_mut() {
            t.step += 1;
        }
        let actions: Vec<Vec<f32>> = raw.chunks_exact(a).map(|r| cfg.action.decode(r)).collect();
        let discrete = matches!(cfg.action, ActionSpec::Discrete { .. })
            .then(|| actions.iter().map(|v| v[0] as usize).collect());
        Ok(Act {
            actions,
            discrete,
            skills,
            raw,
        })
    }

    /// Uses `threads` threads for [`FusedPolicy::act`] (1: the calling thread only).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.pool = make_pool(threads);
        self
    }
}

/// One thread's rows during sampling: the constant pre-activation parts and work buffers.
struct RowState {
    rows: usize,
    base: Vec<Vec<f32>>,
    pre: Vec<Vec<f32>>,
    ys: Vec<Vec<f32>>,
}
