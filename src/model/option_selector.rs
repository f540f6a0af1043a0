//! LISA's option selector (`lisa`, `lisa-init`; Garg et al. 2022, `OptionTransformer` in
//! `Div99/LISA`): a small causal GPT-2-style transformer over the instruction and the states of
//! an episode from its start, whose output at a state is that step's option before
//! quantisation.
//!
//! The tokens are `x(l) = W_l E(l)` (the instruction, one token) followed by
//! `x(s_t) = W_s s_t + E[t]` for t = 0, 1, ... (E a learned table of episode positions, as the
//! Decision Transformer's). They go through a LayerNorm and dropout, the Decision Transformer's
//! pre-LN blocks ([`Block`]: causal multi-head attention, MLP `H → 4H → H` with ReLU, dropout on
//! the attention weights and both residual branches), a final LayerNorm and the option head, read
//! at the state tokens: the output at `s_t` sees the instruction and `s_0..s_t`, never a later
//! state. The codebook quantises the outputs at the option steps (every `horizon`-th).
//!
//! Where this differs from LISA's code, and why:
//! * LISA reads the instruction as DistilBERT's word tokens (fine-tuned at learning rate 1e-6);
//!   the project's text encoder is frozen and gives one sentence embedding, so the instruction is
//!   one token.
//! * LISA's head maps to `option_dim` (128) and its VQ projects that to `codebook_dim` (16) and
//!   back; two linear maps in a row are one, so the head maps straight to `skill_dim` (16), the
//!   codebook's space, and the Decision Transformer's `16 → H` condition embedding stands for the
//!   VQ's projection out followed by the DT's option embedding.
//! * LISA trains its selector on whole episodes from their start but, at evaluation, gives it
//!   only the states since the last option; here acting reads the episode's states from its start
//!   too (the last `dt.max_timestep` of them), as in training.
//!
//! Sizes: the `[model.dt]` table's (LISA's `option_transformer` has the DT's: width 128, 1 layer,
//! 4 heads, ReLU, dropout 0.1). Weight names (under the model's `skill.selector`): `embed_lang`,
//! `embed_state`, `embed_time.weight` (max_timestep, H), `embed_ln`, `blocks.{i}.{ln1,attn.qkv,
//! attn.proj,ln2,mlp.0,mlp.1}`, `ln_f`, `head`.

use super::dt::{causal_mask, linear3, Block, Dropout, DtConfig, LayerNorm};
use super::linear::Linear;
use super::rng::ModelRng;
use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};

/// What the selector reads: N episodes of T steps from their start (right-padded).
#[derive(Clone, Debug)]
pub struct SelectorInput {
    /// (N, L): each episode's instruction embedding (already scaled as a network input).
    pub text: Tensor,
    /// (N, T, S)
    pub states: Tensor,
    /// N · T episode positions, row-major.
    pub timesteps: Vec<u32>,
}

/// LISA's option selector (see the module documentation).
#[derive(Clone, Debug)]
pub struct OptionSelector {
    pub cfg: DtConfig,
    pub embed_lang: Linear,
    pub embed_state: Linear,
    /// (max_timestep, H)
    pub embed_time: Tensor,
    pub embed_ln: LayerNorm,
    pub blocks: Vec<Block>,
    pub ln_f: LayerNorm,
    /// H → option (skill) dimension.
    pub head: Linear,
}

impl OptionSelector {
    /// Weights under `vb` (names in the module documentation); the timestep table from
    /// N(0, 0.02²), linear layers as PyTorch's `nn.Linear`.
    pub fn new(
        cfg: &DtConfig,
        state_dim: usize,
        text_dim: usize,
        option_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        if let Some((field, msg)) = cfg.invalid() {
            candle_core::bail!("dt.{field}: {msg}");
        }
        let h = cfg.hidden;
        let blocks = (0..cfg.layers)
            .map(|i| Block::new(h, vb.pp("blocks").pp(i.to_string())))
            .collect::<Result<Vec<_>>>()?;
        Ok(OptionSelector {
            cfg: cfg.clone(),
            embed_lang: Linear::new(text_dim, h, vb.pp("embed_lang"))?,
            embed_state: Linear::new(state_dim, h, vb.pp("embed_state"))?,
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
            head: Linear::new(h, option_dim, vb.pp("head"))?,
        })
    }

    /// Scalar weights of a selector of sizes `cfg` over states of `state_dim`, instructions of
    /// `text_dim` and options of `option_dim` (equal to [`OptionSelector::num_params`]).
    pub fn param_count(
        cfg: &DtConfig,
        state_dim: usize,
        text_dim: usize,
        option_dim: usize,
    ) -> u64 {
        let h = cfg.hidden as u64;
        let lin = |i: u64, o: u64| i * o + o;
        let ln = 2 * h;
        let block = ln + lin(h, 3 * h) + lin(h, h) + ln + lin(h, 4 * h) + lin(4 * h, h);
        lin(text_dim as u64, h)
            + lin(state_dim as u64, h)
            + cfg.max_timestep as u64 * h
            + ln
            + cfg.layers as u64 * block
            + ln
            + lin(h, option_dim as u64)
    }

    /// Every weight with its name under `prefix` (`{prefix}.head.weight`, ...).
    pub fn named_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut lins: Vec<(String, &Linear)> = vec![
            ("embed_lang".into(), &self.embed_lang),
            ("embed_state".into(), &self.embed_state),
            ("head".into(), &self.head),
        ];
        let mut lns: Vec<(String, &LayerNorm)> = vec![
            ("embed_ln".into(), &self.embed_ln),
            ("ln_f".into(), &self.ln_f),
        ];
        for (i, b) in self.blocks.iter().enumerate() {
            let (l, n) = b.parts(&format!("blocks.{i}"));
            lins.extend(l);
            lns.extend(n);
        }
        let mut out = Vec::new();
        for (p, l) in lins {
            out.push((format!("{prefix}.{p}.weight"), l.weight.clone()));
            if let Some(b) = &l.bias {
                out.push((format!("{prefix}.{p}.bias"), b.clone()));
            }
        }
        for (p, l) in lns {
            out.push((format!("{prefix}.{p}.weight"), l.weight.clone()));
            out.push((format!("{prefix}.{p}.bias"), l.bias.clone()));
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
        Ok(OptionSelector {
            cfg: self.cfg.clone(),
            embed_lang: self.embed_lang.snapshot()?,
            embed_state: self.embed_state.snapshot()?,
            embed_time: self.embed_time.copy()?.detach(),
            embed_ln: self.embed_ln.snapshot()?,
            blocks: self
                .blocks
                .iter()
                .map(Block::snapshot)
                .collect::<Result<Vec<_>>>()?,
            ln_f: self.ln_f.snapshot()?,
            head: self.head.snapshot()?,
        })
    }

    /// The option before quantisation at one state per episode: row `i` of the result
    /// (N, option_dim) is [`OptionSelector::forward`]'s output at step `at[i]` of episode `i`
    /// (inference, no dropout). All blocks but the last run over every token; the last only at
    /// the one position ([`Block::forward_at`]), so choosing an option after T steps costs O(T)
    /// in the last block rather than O(T²).
    pub fn forward_at(&self, x: &SelectorInput, at: &[usize]) -> Result<Tensor> {
        let (n, t, _) = x.states.dims3()?;
        if at.len() != n || at.iter().any(|&a| a >= t) {
            candle_core::bail!("option selector: steps {at:?} for {n} episodes of {t} steps");
        }
        let mut hs = self.tokens(x, &mut Dropout::new(0.0, None))?; // (N, 1 + T, H)
        let Some((last, rest)) = self.blocks.split_last() else {
            candle_core::bail!("option selector: no transformer block");
        };
        let mask = causal_mask(t + 1, self.head.weight.dtype(), x.states.device())?;
        for b in rest {
            hs = b.forward(&hs, self.cfg.heads, &mask, &mut Dropout::new(0.0, None))?;
        }
        // the instruction is token 0: step s is token s + 1
        let pos: Vec<usize> = at.iter().map(|&a| a + 1).collect();
        let y = last.forward_at(&hs, self.cfg.heads, &pos)?; // (N, H)
        self.head.forward(&self.ln_f.forward(&y)?) // (N, option_dim)
    }

    /// The embedded tokens, instruction first: (N, 1 + T, H), after the LayerNorm and dropout.
    fn tokens(&self, x: &SelectorInput, drop: &mut Dropout<'_>) -> Result<Tensor> {
        let (n, t, _) = x.states.dims3()?;
        let h = self.cfg.hidden;
        let dev = x.states.device().clone();
        let last = self.cfg.max_timestep as u32 - 1;
        let ts: Vec<u32> = x.timesteps.iter().map(|&s| s.min(last)).collect();
        if ts.len() != n * t {
            candle_core::bail!(
                "option selector: {} timesteps for {n} episodes of {t} steps",
                ts.len()
            );
        }
        let time = self
            .embed_time
            .index_select(&Tensor::from_vec(ts, n * t, &dev)?, 0)?
            .reshape((n, t, h))?; // (N, T, H)
        let s_tok = (linear3(&self.embed_state, &x.states)? + time)?; // (N, T, H)
        let l_tok = self.embed_lang.forward(&x.text)?.reshape((n, 1, h))?; // (N, 1, H)
        let tokens = Tensor::cat(&[&l_tok, &s_tok], 1)?; // (N, 1 + T, H)
        drop.apply(&self.embed_ln.forward(&tokens)?)
    }

    /// The option before quantisation at every state: (N, T, option_dim), the output at step t
    /// reading the instruction and the states up to t. `dropout_rng`: training (dropout masks
    /// drawn from it), or `None` for inference. Positions past the timestep table use its last
    /// row.
    pub fn forward(&self, x: &SelectorInput, dropout_rng: Option<&mut ModelRng>) -> Result<Tensor> {
        let (_, t, _) = x.states.dims3()?;
        let mut drop = Dropout::new(self.cfg.dropout, dropout_rng);
        let mut hs = self.tokens(x, &mut drop)?;
        let mask = causal_mask(t + 1, self.head.weight.dtype(), x.states.device())?;
        for b in &self.blocks {
            hs = b.forward(&hs, self.cfg.heads, &mask, &mut drop)?;
        }
        let states = self.ln_f.forward(&hs)?.narrow(1, 1, t)?.contiguous()?; // (N, T, H)
        linear3(&self.head, &states) // (N, T, option_dim)
    }
}
