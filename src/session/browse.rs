//! Browsing: dataset episodes (`episode`), frames (`frame`) and the skill timeline (`skills`).

use super::command::{EpisodeTarget, Focus, FrameTarget};
use super::error::{Result as R, SessionError};
use super::reports::{EpisodeReport, FrameReport, SkillsReport};
use super::rollout::Replay;
use super::state::{EpisodeBrowse, Session};
use super::view::skill_runs;
use crate::checkpoint::Checkpoint;
use crate::env::grid::Action;
use crate::model::SkillId;
use candle_core::{Device, Tensor};

impl Session {
    // ---- episodes and frames -----------------------------------------------------------------

    pub(super) fn browse_episode(&mut self, t: EpisodeTarget) -> R<EpisodeReport> {
        let Some(ds) = &self.data else {
            return Err(SessionError::NoData);
        };
        let n = ds.len_episodes();
        let k = match (t, &self.episode) {
            (EpisodeTarget::Index(k), _) => k,
            (EpisodeTarget::Next, Some(e)) => (e.index + 1).min(n - 1),
            (EpisodeTarget::Next, None) => 0,
            (EpisodeTarget::Prev, Some(e)) => e.index.saturating_sub(1),
            (EpisodeTarget::Prev, None) => 0,
        };
        let Some(ep) = ds.get(k) else {
            return Err(SessionError::InvalidArgument(format!(
                "episode {k} is out of range: the dataset has {n} episodes (0..={})",
                n - 1
            )));
        };
        let mut actions = Vec::with_capacity(ep.len());
        for (i, &a) in ep.actions.iter().enumerate() {
            actions.push(Action::from_index(a).ok_or_else(|| {
                SessionError::CorruptData(format!(
                    "episode {k} step {i}: action {a} is not a BabyAI action"
                ))
            })?);
        }
        let replay = self.data_level.map(|level| {
            let start = crate::env::babyai::generate(level, ep.seed).env;
            let mut env = start.clone();
            let mut diverged_at = None;
            for (i, &a) in actions.iter().enumerate() {
                if diverged_at.is_none()
                    && (env.obs() != ep.images[i] || env.world.agent_dir != ep.directions[i])
                {
                    diverged_at = Some(i);
                }
                env.step(a);
            }
            Replay {
                start,
                actions: actions.clone(),
                diverged_at,
            }
        });
        let skills = match &self.ckpt {
            Some(c) if c.policy.cfg.method.uses_skills() => {
                let emb = c.cache.get(ep.instruction)?;
                Some(
                    episode_skill_ids(c, &ep, &emb)?
                        .into_iter()
                        .map(|s| s.0)
                        .collect::<Vec<u32>>(),
                )
            }
            _ => None,
        };
        let b = EpisodeBrowse {
            index: k,
            seed: ep.seed,
            instruction: ep.instruction.to_string(),
            success: ep.success,
            actions,
            skills,
            replay,
        };
        let r = EpisodeReport {
            episode: k,
            seed: b.seed,
            instruction: b.instruction.clone(),
            success: b.success,
            steps: b.actions.len(),
            actions: b.actions.iter().map(|a| a.name().to_string()).collect(),
            skills: b.skills.clone(),
            diverged_at: b.replay.as_ref().and_then(|r| r.diverged_at),
            of: n,
            has_grid: b.replay.is_some(),
        };
        self.episode = Some(b);
        self.focus = Focus::Episode;
        self.cursor = Some(0);
        Ok(r)
    }

    /// Recomputes the browsed episode's skills after a checkpoint change.
    pub(super) fn refresh_episode_skills(&mut self) {
        let (Some(e), Some(ds), Some(c)) = (&mut self.episode, &self.data, &self.ckpt) else {
            if let Some(e) = &mut self.episode {
                e.skills = None;
            }
            return;
        };
        e.skills = None;
        if !c.policy.cfg.method.uses_skills() {
            return;
        }
        if let Some(ep) = ds.get(e.index) {
            if let Ok(emb) = c.cache.get(ep.instruction) {
                e.skills = episode_skill_ids(c, &ep, &emb)
                    .ok()
                    .map(|v| v.into_iter().map(|s| s.0).collect());
            }
        }
    }

    pub(super) fn move_frame(&mut self, t: FrameTarget) -> R<FrameReport> {
        let last = self.frame_count() - 1;
        let now = self.frame_index();
        let want: i64 = match t {
            FrameTarget::At(n) => n as i64,
            FrameTarget::By(d) => now as i64 + d,
            FrameTarget::First => 0,
            FrameTarget::Last => last as i64,
        };
        if let FrameTarget::At(n) = t {
            if n > last {
                return Err(SessionError::InvalidArgument(format!(
                    "frame {n} does not exist: the {} has frames 0..={last}",
                    self.focus.name()
                )));
            }
        }
        let i = want.clamp(0, last as i64) as usize;
        self.cursor = if i == last && self.focus == Focus::Rollout {
            None
        } else {
            Some(i)
        };
        let skills = self.focused_skills();
        let action = match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => e.actions.get(i).map(|a| a.name()),
            _ => self.rollout.steps.get(i).map(|s| s.action.name()),
        };
        let skill = skills.get(i).copied().flatten();
        Ok(FrameReport {
            focus: self.focus,
            frame: i,
            last,
            action,
            skill,
        })
    }

    pub(super) fn skills(&self) -> SkillsReport {
        let per_step = self.focused_skills();
        SkillsReport {
            source: self.source_name(),
            runs: skill_runs(&per_step),
            per_step,
        }
    }

    pub(super) fn source_name(&self) -> String {
        match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => format!("episode {}", e.index),
            _ => "rollout".to_string(),
        }
    }
}

/// The skill in force at each step of a dataset episode (with LISA's holding for the methods
/// that hold).
pub(crate) fn episode_skill_ids(
    c: &Checkpoint,
    ep: &crate::data::EpisodeView<'_>,
    emb: &[f32],
) -> R<Vec<SkillId>> {
    if ep.is_empty() {
        return Ok(Vec::new());
    }
    let t = ep.len();
    let obs = c.features.minigrid_batch(ep.images, ep.directions)?;
    let mut text = Vec::with_capacity(t * emb.len());
    for _ in 0..t {
        text.extend_from_slice(emb);
    }
    let text = Tensor::from_vec(text, (t, emb.len()), &Device::Cpu)?;
    Ok(c.policy.episode_skills(&obs, &text)?)
}
