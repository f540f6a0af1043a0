//! The types of one inference step: the per-environment skill state a rollout carries
//! ([`SkillTracker`], with a Decision Transformer's context window) and the actions and skills a step returns ([`Act`]). Shared by the candle
//! [`Policy`](super::Policy) and the fused kernels ([`fused`](super::fused)).

use super::codebook::SkillId;

/// Per-environment skill state during a rollout: the step count, the skill in force and, for
/// the Decision-Transformer policies, the context window.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkillTracker {
    /// Steps taken in the episode.
    pub step: usize,
    /// The skill chosen most recently.
    pub skill: Option<SkillId>,
    /// DT policies: the episode's last K − 1 steps, oldest first (the next step's own state
    /// makes the K-th); empty for the diffusion policy.
    pub context: Vec<ContextStep>,
    /// `lisa`, `lisa-init`: the episode's states so far, oldest first, at most
    /// `dt.max_timestep − 1` of them (LISA's option selector reads them with the current state);
    /// empty for the other presets.
    pub history: Vec<Vec<f32>>,
}

/// One step of a Decision Transformer's context window.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContextStep {
    /// Observation features (S).
    pub obs: Vec<f32>,
    /// The condition the step had (z_q, or the scaled text embedding).
    pub cond: Vec<f32>,
    /// The action taken.
    pub action: u32,
    /// Its position in the episode.
    pub t: usize,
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
