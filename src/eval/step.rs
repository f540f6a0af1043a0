//! One batched rollout step: the policy acts for every episode of a batch in one call, each
//! environment takes its action, and each episode learns whether it ended ([`Outcome`]). The
//! evaluator steps chunks of [`super::CHUNK`] episodes in lockstep with it; the explorer's
//! rollout is a batch of one.
//!
//! What a step does is fixed here once: the observation features of each environment and the
//! conditioning text go to [`Policy::act_slices`] with the episodes' skill trackers and the
//! caller's noise generator; each chosen action is stepped, and [`Outcome::of`] reads the
//! verifier's answer. So an episode's actions depend only on its level seed, its text, the
//! sampler and the noise stream, whichever front end runs it.

use super::error::{EvalError, Result};
use crate::env::babyai::{BabyAiEnv, Status, StepResult};
use crate::env::grid::Action;
use crate::model::{ModelRng, ObsFeatures, Policy, SamplerSpec, SkillId, SkillTracker};
use serde::{Deserialize, Serialize};

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Mission completed (the verifier accepted it; reward > 0).
    Success,
    /// The verifier declared the mission failed (e.g. the wrong object picked up).
    Failure,
    /// The step limit was reached.
    Truncated,
}

impl Outcome {
    /// How the environment step `r` ended its episode, if it did: the verifier's success or
    /// failure, else truncation at the step limit; `None` while the episode goes on.
    pub fn of(r: &StepResult) -> Option<Outcome> {
        match r.status {
            Status::Success => Some(Outcome::Success),
            Status::Failure => Some(Outcome::Failure),
            _ if r.truncated => Some(Outcome::Truncated),
            _ => None,
        }
    }

    /// `success`, `failure`, `truncated` (as serialised).
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Failure => "failure",
            Outcome::Truncated => "truncated",
        }
    }

    /// The name of an episode's state: its outcome's, or `running` while it has none.
    pub fn name_of(o: Option<Outcome>) -> &'static str {
        o.map_or("running", Outcome::name)
    }
}

/// An episode of a batch, as one step reads and advances it.
pub struct Actor<'a> {
    pub env: &'a mut BabyAiEnv,
    /// The embedding of the text the policy is conditioned on.
    pub text: &'a [f32],
    pub tracker: &'a mut SkillTracker,
}

/// What one step did to one episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub action: Action,
    /// The skill in force (`None` for methods without skills).
    pub skill: Option<SkillId>,
    pub reward: f64,
    /// How the episode ended at this step; `None`: it goes on.
    pub outcome: Option<Outcome>,
}

/// Steps every episode of `batch` once: one policy call for the whole batch (noise from `rng`),
/// then each environment's step. The result has one [`Step`] per episode, in order.
pub fn step_batch(
    policy: &Policy,
    features: &dyn ObsFeatures,
    batch: &mut [Actor<'_>],
    sampler: &SamplerSpec,
    rng: &mut ModelRng,
) -> Result<Vec<Step>> {
    let mut images = Vec::with_capacity(batch.len());
    let mut dirs = Vec::with_capacity(batch.len());
    let mut text = Vec::with_capacity(batch.len() * policy.cfg.text_dim);
    let mut trackers = Vec::with_capacity(batch.len());
    for a in batch.iter() {
        images.push(a.env.obs());
        dirs.push(a.env.world.agent_dir);
        text.extend_from_slice(a.text);
        trackers.push(a.tracker.clone());
    }
    let obs = features
        .minigrid_vec(&images, &dirs)
        .map_err(crate::model::ModelError::from)?;
    debug_assert_eq!(obs.len(), batch.len() * policy.cfg.state_dim);
    let act = policy.act_slices(&obs, &text, &mut trackers, sampler, rng)?;
    let discrete = act.discrete.as_ref().ok_or_else(|| {
        EvalError::ObsMismatch("the policy did not return discrete actions".into())
    })?;
    let mut steps = Vec::with_capacity(batch.len());
    for (row, a) in batch.iter_mut().enumerate() {
        *a.tracker = std::mem::take(&mut trackers[row]);
        let chosen = discrete[row];
        let action = u8::try_from(chosen)
            .ok()
            .and_then(Action::from_index)
            .ok_or_else(|| {
                EvalError::ObsMismatch(format!(
                    "the policy chose action {chosen} (BabyAI has {})",
                    Action::COUNT
                ))
            })?;
        let r = a.env.step(action);
        steps.push(Step {
            action,
            skill: act.skills[row],
            reward: r.reward,
            outcome: Outcome::of(&r),
        });
    }
    Ok(steps)
}
