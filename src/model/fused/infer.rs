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

    /// The column blocks a block's output features are held in: two halves, one per thread, when
    /// `split` (and the layer is wide enough to pay for the hand-over), else one.
    fn feature_blocks(w: usize, split: bool) -> Vec<Range<usize>> {
        if split && w >= 64 {
            vec![0..w / 2, w / 2..w]
        } else {
            std::iter::once(0..w).collect()
        }
    }

    /// Per denoiser block and output-feature block, the constant part of the pre-activations for
    /// these rows: `b_h + W_ctx[state] s + W_ctx[cond] c` (rows × features of the block),
    /// computed at the block's full width and then cut into its column blocks.
    fn base(&self, obs: &[f32], cond: &[f32], st: &RowState, cdim: usize) -> Vec<Vec<Vec<f32>>> {
        let (s, th, rows) = (self.cfg.state_dim, self.cfg.time_hidden, st.rows);
        self.hidden
            .iter()
            .zip(&self.context)
            .zip(&st.blocks)
            .map(|((h, c), blocks)| {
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
                if blocks.len() == 1 {
                    return vec![y];
                }
                blocks
                    .iter()
                    .map(|f| {
                        y.chunks_exact(h.out)
                            .flat_map(|row| &row[f.clone()])
                            .copied()
                            .collect()
                    })
                    .collect()
            })
            .collect()
    }

    /// An input held in column blocks, as [`FusedPolicy::denoise`] reads it: the blocks
    /// themselves, or for a single row (where the blocks laid end to end are the row) one
    /// contiguous copy, so that a single row's products read the whole input at once (a cheap
    /// copy of one row; the explorer's batch-1 transcript is byte-identical to before the split).
    fn input_blocks<'v>(
        ys: &'v [Vec<f32>],
        blocks: &[Range<usize>],
        rows: usize,
        joined: &'v mut Vec<f32>,
    ) -> Vec<(&'v [f32], Range<usize>)> {
        if rows == 1 && ys.len() > 1 {
            joined.clear();
            ys.iter().for_each(|y| joined.extend_from_slice(y));
            let w = joined.len();
            vec![(&joined[..], 0..w)]
        } else {
            ys.iter()
                .map(Vec::as_slice)
                .zip(blocks.iter().cloned())
                .collect()
        }
    }

    /// ε̂ for the rows of `st` at timestep t: `x` (rows · A) -> `e` (rows · A). Each block's
    /// output features are computed in the column blocks of `st.blocks`, two of them on two
    /// threads at once: each thread then reads half of the weights for all rows, where splitting
    /// the rows would have both threads stream all the weights (GEMMs at these sizes are bound
    /// by moving the weights: batch 64 at 2 threads measured slower than at 1 that way).
    fn denoise(&self, st: &mut RowState, x: &[f32], t: usize, e: &mut [f32]) {
        let nb = self.hidden.len();
        let rows = st.rows;
        let a = self.out.out;
        for j in 0..nb {
            let h = self.hidden[j].view();
            let (done, rest) = st.ys.split_at_mut(j);
            // The input in its column blocks: (values, its features).
            let input: Vec<(&[f32], Range<usize>)> = if j == 0 {
                vec![(x, 0..a)]
            } else {
                Self::input_blocks(&done[j - 1], &st.blocks[j - 1], rows, &mut st.joined)
            };
            let tp = self.time_proj[j]
                .as_ref()
                .map(|tp| &tp[t * h.out..(t + 1) * h.out]);
            let skip = if self.cfg.skips {
                Denoiser::skip_source(nb, j).map(|s| &done[s])
            } else {
                None
            };
            let (base, blocks) = (&st.base[j], &st.blocks[j]);
            let block = |bi: usize, p: &mut Vec<f32>, y: &mut Vec<f32>| {
                let f = &blocks[bi];
                let w = Mat::new(&h.w[f.start * h.inp..f.end * h.inp], f.len(), h.inp);
                p.copy_from_slice(&base[bi]);
                for (xb, xf) in &input {
                    gemm_into(
                        p,
                        Mat::new(xb, rows, xf.len()),
                        w.cols(xf.start, xf.end).t(),
                        true,
                    );
                }
                if let Some(tp) = tp {
                    add_bias(p, &tp[f.clone()]);
                }
                mish_forward(p, y);
                if let Some(sk) = skip {
                    // The source block has this block's width, so the same column blocks.
                    add_into(y, &sk[bi]);
                }
            };
            let (pre, ys) = (&mut st.pre[j], &mut rest[0]);
            if blocks.len() == 2 {
                let (p0, p1) = pre.split_at_mut(1);
                let (y0, y1) = ys.split_at_mut(1);
                rayon::join(
                    || block(0, &mut p0[0], &mut y0[0]),
                    || block(1, &mut p1[0], &mut y1[0]),
                );
            } else {
                block(0, &mut pre[0], &mut ys[0]);
            }
        }
        let out = self.out.view();
        let last = Self::input_blocks(&st.ys[nb - 1], &st.blocks[nb - 1], rows, &mut st.joined);
        for (i, (yb, f)) in last.into_iter().enumerate() {
            gemm_into(
                e,
                Mat::new(yb, rows, f.len()),
                out.wmat().cols(f.start, f.end).t(),
                i > 0,
            );
        }
        add_bias(e, self.out.b.as_ref().unwrap());
    }

    /// One action per row (see [`Policy::act`](crate::model::Policy::act)); `obs` (B · S), `text` (B · L). With a
    /// thread pool, each layer's output features are split between two threads (see
    /// [`FusedPolicy::denoise`]); the result does not depend on it beyond float rounding.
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
        let split = self.pool.is_some();
        let blocks: Vec<Vec<Range<usize>>> = self
            .hidden
            .iter()
            .map(|h| Self::feature_blocks(h.out, split))
            .collect();
        let zeros = |blocks: &[Vec<Range<usize>>]| -> Vec<Vec<Vec<f32>>> {
            blocks
                .iter()
                .map(|bs| bs.iter().map(|f| vec![0f32; b * f.len()]).collect())
                .collect()
        };
        let mut state = RowState {
            rows: b,
            base: Vec::new(),
            pre: zeros(&blocks),
            ys: zeros(&blocks),
            blocks,
            joined: Vec::new(),
        };
        state.base = self.base(obs, &cond, &state, cdim);
        let eps = |x: &[f32], t: usize| -> candle_core::Result<Vec<f32>> {
            let mut e = vec![0f32; b * a];
            self.denoise(&mut state, x, t, &mut e);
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

/// The rows during sampling: per denoiser block, its output features' column blocks, and in
/// those blocks the constant pre-activation parts and the work buffers.
struct RowState {
    rows: usize,
    blocks: Vec<Vec<Range<usize>>>,
    base: Vec<Vec<Vec<f32>>>,
    pre: Vec<Vec<Vec<f32>>>,
    ys: Vec<Vec<Vec<f32>>>,
    /// A single row's input blocks laid end to end (see [`FusedPolicy::input_blocks`]).
    joined: Vec<f32>,
}
