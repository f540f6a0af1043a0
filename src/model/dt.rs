//! The Decision-Transformer policy (Chen et al. 2021, as LISA uses it): a causal GPT-2 style
//! transformer over the last K steps of an episode, two tokens per step, predicting each step's
//! action from everything up to and including that step's state.
//!
//! Step t contributes the tokens `s_t` and `a_t` (in that order):
//! `x(s_t) = W_s s_t + W_c c_t + E[t]`, `x(a_t) = W_a a_t + E[t]`, where `c_t` is the step's
//! condition (the language embedding for `lang-dt`, the skill code z_q for `lisa`, `lisa-init` and
//! `lcsd-dt`), `a_t` the one-hot action and `E` a learned table of episode timesteps. The tokens go
//! through a LayerNorm and dropout, `layers` pre-LN blocks (`x += Attn(LN(x))`, `x += MLP(LN(x))`,
//! causal multi-head attention, MLP `H → 4H → H` with ReLU, dropout on the attention weights and
//! on both residual branches, as GPT-2's `attn_pdrop` / `resid_pdrop`), a final LayerNorm and the
//! action head, read at the state tokens: `logits(a_t | s_≤t, c_≤t, a_<t)`. The loss is the
//! cross-entropy of the taken action, averaged over the steps.
//!
//! Windows are right-padded to a common length: a causal token never sees the padding after
//! it, so a window of T real steps gives the same logits as that window alone.
//!
//! Weight names (under the model's `policy.dt`): `embed_state`, `embed_cond`, `embed_action`,
//! `embed_time.weight` (max_timestep, H), `embed_ln`, `blocks.{i}.{ln1,attn.qkv,attn.proj,ln2,
//! mlp.0,mlp.1}`, `ln_f`, `head`.

use super::linear::Linear;
use super::rng::ModelRng;
use candle_core::{DType, Device, Result, Tensor, D};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

/// The sizes of the Decision Transformer. Defaults: LISA's public configuration for BabyAI
/// (`dt`: hidden 128, 1 layer, 4 heads, ReLU, dropout 0.1; `model.K` 10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DtConfig {
    /// Context K: the steps the transformer sees (LISA: 10).
    pub context: usize,
    /// Embedding width H (LISA: 128).
    pub hidden: usize,
    /// Transformer blocks (LISA: 1).
    pub layers: usize,
    /// Attention heads; must divide `hidden` (LISA: 4).
    pub heads: usize,
    /// Dropout on embeddings, attention weights and residual branches, training only (LISA: 0.1).
    pub dropout: f64,
    /// Rows of the learned timestep table: episode positions 0..max_timestep. Training data
    /// beyond it is an error; at inference later steps use the last row.
    pub max_timestep: usize,
}

impl Default for DtConfig {
    fn default() -> Self {
        DtConfig {
            context: 10,
            hidden: 128,
            layers: 1,
            heads: 4,
            dropout: 0.1,
            max_timestep: 1024,
        }
    }
}

impl DtConfig {
    /// LISA's sizes ([`DtConfig::default`]).
    pub fn is_default(&self) -> bool {
        *self == DtConfig::default()
    }

    /// The first invalid field and why (`dt.` prefixed by the caller).
    pub fn invalid(&self) -> Option<(&'static str, String)> {
        for (field, v) in [
            ("context", self.context),
            ("hidden", self.hidden),
            ("layers", self.layers),
            ("heads", self.heads),
            ("max_timestep", self.max_timestep),
        ] {
            if v == 0 {
                return Some((field, "must be at least 1".into()));
            }
        }
        if !self.hidden.is_multiple_of(self.heads) {
            return Some((
                "heads",
                format!(
                    "{} heads do not divide the width hidden = {}",
                    self.heads, self.hidden
                ),
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Some((
                "dropout",
                format!("must be in [0, 1), got {}", self.dropout),
            ));
        }
        None
    }

    /// Scalar weights of a DT over states of `state_dim`, conditions of `cond_dim` and
    /// `action_dim` actions (equal to [`DecisionTransformer::num_params`]).
    pub fn param_count(&self, state_dim: usize, cond_dim: usize, action_dim: usize) -> u64 {
        let h = self.hidden as u64;
        let lin = |i: u64, o: u64| i * o + o;
        let ln = 2 * h;
        let embed = lin(state_dim as u64, h)
            + lin(cond_dim as u64, h)
            + lin(action_dim as u64, h)
            + self.max_timestep as u64 * h
            + ln;
        let block = ln + lin(h, 3 * h) + lin(h, h) + ln + lin(h, 4 * h) + lin(4 * h, h);
        embed + self.layers as u64 * block + ln + lin(h, action_dim as u64)
    }
}

/// `y = (x − mean) / √(var + 1e-5) · weight + bias` over the last dimension, in basic ops so
/// that autograd sees through it.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl LayerNorm {
    /// Weights at `{vb}.weight` (ones) and `{vb}.bias` (zeros).
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(LayerNorm {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
        })
    }

    /// `x`: (..., H) -> (..., H).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let y = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
        y.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }

    pub(super) fn snapshot(&self) -> Result<Self> {
        Ok(LayerNorm {
            weight: self.weight.copy()?.detach(),
            bias: self.bias.copy()?.detach(),
        })
    }
}

/// One pre-LN transformer block.
#[derive(Clone, Debug)]
pub struct Block {
    pub ln1: LayerNorm,
    /// (3H, H): queries, keys, values.
    pub qkv: Linear,
    pub proj: Linear,
    pub ln2: LayerNorm,
    pub fc: Linear,
    pub out: Linear,
}

/// A [`Block`]'s linear layers and LayerNorms, each with its name ([`Block::parts`]).
pub(super) type BlockParts<'a> = (Vec<(String, &'a Linear)>, Vec<(String, &'a LayerNorm)>);

impl Block {
    /// A block of width `h`, weights at `{vb}.{ln1,attn.qkv,attn.proj,ln2,mlp.0,mlp.1}`.
    pub(super) fn new(h: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Block {
            ln1: LayerNorm::new(h, vb.pp("ln1"))?,
            qkv: Linear::new(h, 3 * h, vb.pp("attn").pp("qkv"))?,
            proj: Linear::new(h, h, vb.pp("attn").pp("proj"))?,
            ln2: LayerNorm::new(h, vb.pp("ln2"))?,
            fc: Linear::new(h, 4 * h, vb.pp("mlp").pp("0"))?,
            out: Linear::new(4 * h, h, vb.pp("mlp").pp("1"))?,
        })
    }

    /// Its linear layers and LayerNorms with their names under `p` (`{p}.attn.qkv`, ...).
    pub(super) fn parts(&self, p: &str) -> BlockParts<'_> {
        (
            vec![
                (format!("{p}.attn.qkv"), &self.qkv),
                (format!("{p}.attn.proj"), &self.proj),
                (format!("{p}.mlp.0"), &self.fc),
                (format!("{p}.mlp.1"), &self.out),
            ],
            vec![
                (format!("{p}.ln1"), &self.ln1),
                (format!("{p}.ln2"), &self.ln2),
            ],
        )
    }

    /// A copy on detached tensors.
    pub(super) fn snapshot(&self) -> Result<Self> {
        Ok(Block {
            ln1: self.ln1.snapshot()?,
            qkv: self.qkv.snapshot()?,
            proj: self.proj.snapshot()?,
            ln2: self.ln2.snapshot()?,
            fc: self.fc.snapshot()?,
            out: self.out.snapshot()?,
        })
    }

    /// `x += Attn(LN1(x))`, `x += MLP(LN2(x))` over `x` (W, N, H) with `heads` heads, `mask`
    /// (N, N) added to the attention scores, dropout on the attention weights and both residual
    /// branches.
    pub(super) fn forward(
        &self,
        x: &Tensor,
        heads: usize,
        mask: &Tensor,
        drop: &mut Dropout<'_>,
    ) -> Result<Tensor> {
        let a = self.attention(&self.ln1.forward(x)?, heads, mask, drop)?;
        let x = (x + drop.apply(&a)?)?;
        let m = linear3(&self.fc, &self.ln2.forward(&x)?)?.relu()?;
        &x + drop.apply(&linear3(&self.out, &m)?)?
    }

    /// Causal multi-head self-attention over `x` (W, N, H).
    fn attention(
        &self,
        x: &Tensor,
        heads: usize,
        mask: &Tensor,
        drop: &mut Dropout<'_>,
    ) -> Result<Tensor> {
        let (w, n, h) = x.dims3()?;
        let hd = h / heads;
        let qkv = linear3(&self.qkv, x)?.reshape((w, n, 3, heads, hd))?;
        let (q, k, v) = (heads_of(&qkv, 0)?, heads_of(&qkv, 1)?, heads_of(&qkv, 2)?);
        let scores = (q.matmul(&k.t()?.contiguous()?)? / (hd as f64).sqrt())?; // (W, nh, N, N)
        let p = drop.apply(&softmax_last(&scores.broadcast_add(mask)?)?)?;
        let y = p
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((w, n, h))?; // (W, N, H)
        linear3(&self.proj, &y)
    }

    /// [`Block::forward`] at inference (no dropout), read at one position per row: the output
    /// at `pos[i]` of row `i` of `x` (W, N, H), as a causal `forward` over the whole window
    /// would give it there: (W, H). The keys and values are those of every position (a causal
    /// token sees all before it); the query, the attention, the projection and the MLP are
    /// computed at the one position only, so a row of N tokens costs O(N) instead of O(N²)
    /// (LISA's option selector, whose window is the episode so far, acts through this).
    pub(super) fn forward_at(&self, x: &Tensor, heads: usize, pos: &[usize]) -> Result<Tensor> {
        let (w, n, h) = x.dims3()?;
        if pos.len() != w || pos.iter().any(|&p| p >= n) {
            candle_core::bail!("forward_at: positions {pos:?} for {w} rows of {n} tokens");
        }
        let hd = h / heads;
        let dev = x.device();
        let qkv = linear3(&self.qkv, &self.ln1.forward(x)?)?.reshape((w, n, 3, heads, hd))?;
        let (k, v) = (heads_of(&qkv, 1)?, heads_of(&qkv, 2)?);
        let rows = Tensor::from_vec(
            pos.iter()
                .enumerate()
                .map(|(i, &p)| (i * n + p) as u32)
                .collect::<Vec<_>>(),
            w,
            dev,
        )?;
        let q = qkv
            .narrow(2, 0, 1)?
            .reshape((w * n, h))?
            .index_select(&rows, 0)?
            .reshape((w, 1, heads, hd))?
            .transpose(1, 2)?
            .contiguous()?; // (W, nh, 1, hd)
        let scores = (q.matmul(&k.t()?.contiguous()?)? / (hd as f64).sqrt())?; // (W, nh, 1, N)
        let mask: Vec<f32> = (0..w * n)
            .map(|i| if i % n > pos[i / n] { -1e9 } else { 0.0 })
            .collect();
        let mask = Tensor::from_vec(mask, (w, 1, 1, n), dev)?.to_dtype(x.dtype())?;
        let p = softmax_last(&scores.broadcast_add(&mask)?)?;
        let y = p.matmul(&v)?.transpose(1, 2)?.reshape((w, h))?; // (W, H)
        let x_at = x.reshape((w * n, h))?.index_select(&rows, 0)?; // (W, H)
        let x1 = (x_at + self.proj.forward(&y)?)?;
        let m = self.fc.forward(&self.ln2.forward(&x1)?)?.relu()?;
        &x1 + self.out.forward(&m)?
    }
}

/// Queries (`i` = 0), keys (1) or values (2) of `qkv` (W, N, 3, nh, hd), one matrix per head:
/// (W, nh, N, hd).
fn heads_of(qkv: &Tensor, i: usize) -> Result<Tensor> {
    qkv.narrow(2, i, 1)?
        .squeeze(2)?
        .transpose(1, 2)?
        .contiguous()
}

/// `x` (W, N, in) through `l` -> (W, N, out).
pub(super) fn linear3(l: &Linear, x: &Tensor) -> Result<Tensor> {
    let (w, n, i) = x.dims3()?;
    l.forward(&x.reshape((w * n, i))?)?
        .reshape((w, n, l.out_dim()))
}

/// What the transformer reads: W windows of T steps (right-padded).
#[derive(Clone, Debug)]
pub struct DtInput {
    /// (W, T, S)
    pub states: Tensor,
    /// (W, T, C): the condition of each step.
    pub cond: Tensor,
    /// (W, T, A): one-hot actions (the action of step t is only seen by later tokens).
    pub actions: Tensor,
    /// W · T episode positions, row-major.
    pub timesteps: Vec<u32>,
}

/// Dropout masks are drawn from this generator; `None` is inference (no dropout).
pub(super) struct Dropout<'a> {
    p: f64,
    rng: Option<&'a mut ModelRng>,
}

impl<'a> Dropout<'a> {
    /// Dropout with probability `p`, masks drawn from `rng` (`None`: inference, no dropout).
    pub(super) fn new(p: f64, rng: Option<&'a mut ModelRng>) -> Self {
        Dropout { p, rng }
    }

    /// Zeroes each entry with probability p and scales the rest by 1/(1 − p).
    pub(super) fn apply(&mut self, x: &Tensor) -> Result<Tensor> {
        let rng = match &mut self.rng {
            Some(r) if self.p > 0.0 => r,
            _ => return Ok(x.clone()),
        };
        let mask = dropout_mask(rng, self.p, x.elem_count());
        let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
        x * mask
    }
}

/// `n` dropout multipliers drawn from `rng`: 0 with probability `p`, else 1/(1 − p) (the
/// candle forward and the fused step draw their masks through this, in the same order).
pub(crate) fn dropout_mask(rng: &mut ModelRng, p: f64, n: usize) -> Vec<f32> {
    let keep = (1.0 / (1.0 - p)) as f32;
    (0..n)
        .map(|_| if rng.uniform() < p { 0.0 } else { keep })
        .collect()
}

/// The Decision Transformer (see the module documentation).
#[derive(Clone, Debug)]
pub struct DecisionTransformer {
    pub cfg: DtConfig,
    pub embed_state: Linear,
    pub embed_cond: Linear,
    pub embed_action: Linear,
    /// (max_timestep, H)
    pub embed_time: Tensor,
    pub embed_ln: LayerNorm,
    pub blocks: Vec<Block>,
    pub ln_f: LayerNorm,
    pub head: Linear,
}

impl DecisionTransformer {
    /// Weights under `vb` (see the module documentation for the names). The timestep table is
    /// drawn from N(0, 0.02²) as GPT-2's embeddings; linear layers as PyTorch's `nn.Linear`.
    pub fn new(
        cfg: &DtConfig,
        state_dim: usize,
        cond_dim: usize,
        action_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        if let Some((field, msg)) = cfg.invalid() {
            candle_core::bail!("dt.{field}: {msg}");
        }
        let h = cfg.hidden;
        let blocks = (0..cfg.layers)
            .map(|i| Block::new(h, vb.pp("blocks").pp(i.to_string())))
            .collect::<Result<Vec<_>>>()?;
        Ok(DecisionTransformer {
            cfg: cfg.clone(),
            embed_state: Linear::new(state_dim, h, vb.pp("embed_state"))?,
            embed_cond: Linear::new(cond_dim, h, vb.pp("embed_cond"))?,
            embed_action: Linear::new(action_dim, h, vb.pp("embed_action"))?,
            embed_time: vb.pp("embed_time").get_with_hints(
                (cfg.max_timestep, h),
                "weight",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            embed_ln: LayerNorm::new(h, vb.pp("embed_ln"))?,
            blocks,
            ln_f: LayerNorm::new(h, vb.pp("ln_f"))?,
            head: Linear::new(h, action_dim, vb.pp("head"))?,
        })
    }

    /// Every weight with its name under `prefix` (`{prefix}.head.weight`, ...).
    pub fn named_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        let mut lin = |p: String, l: &Linear| {
            out.push((format!("{prefix}.{p}.weight"), l.weight.clone()));
            if let Some(b) = &l.bias {
                out.push((format!("{prefix}.{p}.bias"), b.clone()));
            }
        };
        lin("embed_state".into(), &self.embed_state);
        lin("embed_cond".into(), &self.embed_cond);
        lin("embed_action".into(), &self.embed_action);
        lin("head".into(), &self.head);
        for (i, b) in self.blocks.iter().enumerate() {
            lin(format!("blocks.{i}.attn.qkv"), &b.qkv);
            lin(format!("blocks.{i}.attn.proj"), &b.proj);
            lin(format!("blocks.{i}.mlp.0"), &b.fc);
            lin(format!("blocks.{i}.mlp.1"), &b.out);
        }
        let mut ln = |p: String, l: &LayerNorm| {
            out.push((format!("{prefix}.{p}.weight"), l.weight.clone()));
            out.push((format!("{prefix}.{p}.bias"), l.bias.clone()));
        };
        ln("embed_ln".into(), &self.embed_ln);
        ln("ln_f".into(), &self.ln_f);
        for (i, b) in self.blocks.iter().enumerate() {
            ln(format!("blocks.{i}.ln1"), &b.ln1);
            ln(format!("blocks.{i}.ln2"), &b.ln2);
        }
        out.push((
            format!("{prefix}.embed_time.weight"),
            self.embed_time.clone(),
        ));
        out
    }

    /// Number of scalar weights.
    pub fn num_params(&self) -> usize {
        self.named_tensors("")
            .iter()
            .map(|(_, t)| t.elem_count())
            .sum()
    }

    /// A copy on detached tensors (see [`Linear::snapshot`]).
    pub fn snapshot(&self) -> Result<Self> {
        let blocks = self
            .blocks
            .iter()
            .map(Block::snapshot)
            .collect::<Result<Vec<_>>>()?;
        Ok(DecisionTransformer {
            cfg: self.cfg.clone(),
            embed_state: self.embed_state.snapshot()?,
            embed_cond: self.embed_cond.snapshot()?,
            embed_action: self.embed_action.snapshot()?,
            embed_time: self.embed_time.copy()?.detach(),
            embed_ln: self.embed_ln.snapshot()?,
            blocks,
            ln_f: self.ln_f.snapshot()?,
            head: self.head.snapshot()?,
        })
    }

    /// The logits of each step's action, read at its state token: (W, T, A). `dropout_rng`:
    /// training (dropout masks drawn from it), or `None` for inference.
    pub fn forward(&self, x: &DtInput, dropout_rng: Option<&mut ModelRng>) -> Result<Tensor> {
        let (w, t, _) = x.states.dims3()?;
        let h = self.cfg.hidden;
        let dtype = self.head.weight.dtype();
        let dev = x.states.device().clone();
        let mut drop = Dropout::new(self.cfg.dropout, dropout_rng);
        let last = self.cfg.max_timestep as u32 - 1;
        let ts: Vec<u32> = x.timesteps.iter().map(|&s| s.min(last)).collect();
        let time = self
            .embed_time
            .index_select(&Tensor::from_vec(ts, w * t, &dev)?, 0)?
            .reshape((w, t, h))?; // (W, T, H)
        let s_tok =
            (linear3(&self.embed_state, &x.states)? + linear3(&self.embed_cond, &x.cond)? + &time)?; // (W, T, H)
        let a_tok = (linear3(&self.embed_action, &x.actions)? + &time)?; // (W, T, H)
                                                                         // Interleave: s_0, a_0, s_1, a_1, ...
        let tokens = Tensor::stack(&[&s_tok, &a_tok], 2)?.reshape((w, 2 * t, h))?; // (W, 2T, H)
        let mut hs = drop.apply(&self.embed_ln.forward(&tokens)?)?;
        let mask = causal_mask(2 * t, dtype, &dev)?; // (2T, 2T)
        for b in &self.blocks {
            hs = b.forward(&hs, self.cfg.heads, &mask, &mut drop)?;
        }
        let hs = self.ln_f.forward(&hs)?.reshape((w, t, 2, h))?;
        let states = hs.narrow(2, 0, 1)?.squeeze(2)?.contiguous()?; // (W, T, H)
        linear3(&self.head, &states) // (W, T, A)
    }
}

/// 0 on and below the diagonal, −1e9 above it: (n, n).
pub(super) fn causal_mask(n: usize, dtype: DType, dev: &Device) -> Result<Tensor> {
    let m: Vec<f32> = (0..n * n)
        .map(|i| if i % n > i / n { -1e9 } else { 0.0 })
        .collect();
    Tensor::from_vec(m, (n, n), dev)?.to_dtype(dtype)
}

/// Softmax over the last dimension, in basic ops (autograd sees through it).
pub(super) fn softmax_last(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// `log softmax` over the last dimension.
fn log_softmax_last(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let xc = x.broadcast_sub(&max)?;
    xc.broadcast_sub(&xc.exp()?.sum_keepdim(D::Minus1)?.log()?)
}

/// The mean cross-entropy `−log p(target)` of `logits` (N, A) against `targets` (N action
/// indices), counting only the rows whose `weight` is 1 (the others are padding).
pub fn cross_entropy(logits: &Tensor, targets: &[u32], weight: &[f32]) -> Result<Tensor> {
    let (n, a) = logits.dims2()?;
    if targets.len() != n || weight.len() != n {
        candle_core::bail!(
            "cross_entropy: {n} rows, {} targets, {} weights",
            targets.len(),
            weight.len()
        );
    }
    let mut pick = vec![0f32; n * a];
    for (r, (&k, &wt)) in targets.iter().zip(weight).enumerate() {
        if k as usize >= a {
            candle_core::bail!("cross_entropy: target {k} of row {r} is not below {a}");
        }
        pick[r * a + k as usize] = wt;
    }
    let count: f32 = weight.iter().sum();
    if count <= 0.0 {
        candle_core::bail!("cross_entropy: no row to average over");
    }
    let pick = Tensor::from_vec(pick, (n, a), logits.device())?.to_dtype(logits.dtype())?;
    (log_softmax_last(logits)? * pick)?.sum_all()? * (-1.0 / count as f64)
}
