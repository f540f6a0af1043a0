//! Stepping the policy's rollout: `step N` and `run`, one [`crate::eval::step_batch`] on a batch
//! of one per step.

use super::command::Focus;
use super::error::{Result as R, SessionError};
use super::reports::StepReport;
use super::rollout::{Rollout, StepRecord};
use super::state::Session;
use super::view::FrameView;
use super::Progress;
use crate::checkpoint::Checkpoint;
use crate::eval::{step_batch, Actor, Outcome as EpisodeOutcome};
use crate::model::SamplerSpec;

impl Session {
    // ---- rollout ---------------------------------------------------------------------------

    pub(super) fn step(
        &mut self,
        n: usize,
        whole: bool,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<StepReport> {
        let Some(ck) = &self.ckpt else {
            return Err(SessionError::NoCheckpoint);
        };
        if let Some(o) = self.rollout.outcome {
            return Err(SessionError::EpisodeEnded {
                outcome: o.name(),
                steps: self.rollout.steps.len(),
            });
        }
        if self.rollout.text.is_none() {
            let text = self.conditioning_text().to_string();
            let v = ck.cache.get(&text)?;
            if v.len() != ck.policy.cfg.text_dim {
                return Err(SessionError::Mismatch(format!(
                    "the text encoder gave {} values, the model takes {}",
                    v.len(),
                    ck.policy.cfg.text_dim
                )));
            }
            self.rollout.text = Some(v);
        }
        self.focus = Focus::Rollout;
        self.cursor = None;
        self.recon = None;
        let sampler = self.sampler();
        let first = self.rollout.steps.len();
        let limit = self.rollout.env.world.max_steps as usize;
        let total = if whole {
            limit.saturating_sub(first).max(1)
        } else {
            n
        };
        let mut stopped = false;
        let mut error = None;
        for k in 0..n {
            if self.rollout.outcome.is_some() {
                break;
            }
            match step_once(ck, &mut self.rollout, &sampler) {
                Ok(_) => {}
                Err(e) => {
                    error = Some(e);
                    break;
                }
            }
            if (whole || n > 1)
                && !on_progress(&Progress {
                    task: "stepping".into(),
                    done: (k + 1) as u64,
                    total: total as u64,
                    frame: Some(FrameView::from_world(&self.rollout.env.world)),
                })
            {
                stopped = true;
                break;
            }
        }
        if let Some(e) = error {
            return Err(SessionError::Step {
                step: self.rollout.steps.len() + 1,
                kept: self.rollout.steps.len() - first,
                err: Box::new(e),
            });
        }
        let taken = &self.rollout.steps[first..];
        let outcome = self.rollout.outcome;
        Ok(StepReport {
            taken: taken.len(),
            step: self.rollout.steps.len(),
            actions: taken.iter().map(|s| s.action.name()).collect(),
            skills: taken.iter().map(|s| s.skill).collect(),
            status: EpisodeOutcome::name_of(outcome),
            success: outcome == Some(EpisodeOutcome::Success),
            reward: self.rollout.reward,
            cancelled: stopped,
            whole,
            status_line: self.status_line(),
        })
    }

    pub(super) fn status_line(&self) -> String {
        let r = &self.rollout;
        match r.outcome {
            None => format!(
                "running: step {} of at most {}",
                r.steps.len(),
                r.env.world.max_steps
            ),
            Some(EpisodeOutcome::Success) => format!(
                "SUCCESS after {} steps, reward {:.3} (mission: {})",
                r.steps.len(),
                r.reward,
                r.mission()
            ),
            Some(EpisodeOutcome::Failure) => format!(
                "FAILURE after {} steps: the verifier rejected the mission ({})",
                r.steps.len(),
                r.mission()
            ),
            Some(EpisodeOutcome::Truncated) => format!(
                "TRUNCATED: the step limit {} was reached without completing the mission",
                r.env.world.max_steps
            ),
        }
    }
}

/// One policy step of a rollout: [`crate::eval::step_batch`] on a batch of one, with the
/// rollout's own noise generator.
pub(crate) fn step_once(c: &Checkpoint, r: &mut Rollout, sampler: &SamplerSpec) -> R<StepRecord> {
    let text = r
        .text
        .clone()
        .ok_or(SessionError::Internal("no instruction embedding"))?;
    let mut batch = [Actor {
        env: &mut r.env,
        text: &text,
        tracker: &mut r.tracker,
    }];
    let steps = step_batch(
        &c.policy,
        c.features.as_ref(),
        &mut batch,
        sampler,
        &mut r.rng,
    )?;
    let step = steps
        .first()
        .ok_or(SessionError::Internal("the policy stepped no episode"))?;
    Ok(r.record(step))
}
