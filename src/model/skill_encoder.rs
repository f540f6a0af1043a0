//! The skill encoder `p_θ(s, E(l)) → R^d`: an MLP (Mish) over the state features concatenated with
//! the frozen text embedding, one output per time step (SPEC.md §2; the paper's Eq. `L_skill`,
//! whose commitment term pulls these outputs towards their codes).

use super::linear::Mlp;
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

/// `z_e = MLP([s; E(l)])`, widths `state + text -> hidden... -> skill_dim`.
#[derive(Clone, Debug)]
pub struct SkillEncoder {
    pub mlp: Mlp,
}

impl SkillEncoder {
    /// Weights at `{vb}.0`, `{vb}.1`, ... (one per linear layer).
    pub fn new(
        state_dim: usize,
        text_dim: usize,
        hidden: &[usize],
        skill_dim: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let mut widths = vec![state_dim + text_dim];
        widths.extend_from_slice(hidden);
        widths.push(skill_dim);
        Ok(SkillEncoder {
            mlp: Mlp::new(&widths, vb)?,
        })
    }

    /// `input`: (B, state + text), the concatenation already made -> (B, skill_dim).
    pub fn forward(&self, input: &Tensor) -> Result<Tensor> {
        self.mlp.forward(input)
    }

    /// `state`: (B, S), `text`: (B, L) (one row per step) -> (B, skill_dim).
    pub fn forward_parts(&self, state: &Tensor, text: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[state, text], 1)?; // (B, S + L)
        self.mlp.forward(&x)
    }

    /// A detached copy (see [`Linear::snapshot`](super::linear::Linear::snapshot)).
    pub fn snapshot(&self) -> Result<Self> {
        Ok(SkillEncoder {
            mlp: self.mlp.snapshot()?,
        })
    }
}
