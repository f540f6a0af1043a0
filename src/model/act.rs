//! The types of one inference step: the per-environment skill state a rollout carries
//! ([`SkillTracker`]) and the actions and skills a step returns ([`Act`]). Shared by the candle
//! [`Policy`](super::Policy) and the fused kernels ([`fused`](super::fused)).

use super::codebook::SkillId;

/// Per-environment skill state during a rollout: the step count and the skill in force.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SkillTracker {
    /// Steps taken in the episode.
    pub step: usize,
    /// The skill chosen most recently.
    pub skill: Option<SkillId>,
}

impl SkillTracker {
    pub fn new() -> Self {
        Self::default()
    }
}

/// One inference step's result for a batch of environments.
#[derive(Clone, Debug, PartialEq)]
pub struct Act {
    /// The action per row: `[index]` for discrete spaces, the denormalised vector otherwise.
    pub actions: Vec<Vec<f32>>,
    /// Discrete spaces: the argmax per row.
    pub discrete: Option<Vec<usize>>,
    /// The skill in force per row (`None` for `lang-diffusion`).
    pub skills: Vec<Option<SkillId>>,
    /// The denoised vectors in [−1, 1]: (B · A).
    pub raw: Vec<f32>,
}
