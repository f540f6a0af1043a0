//! `context`: the window of steps a Decision-Transformer policy reads when it chooses the action
//! of the shown frame (issue 13). The DT sees the last K steps of its episode — each step's
//! state, the action taken from it and its condition (the instruction's embedding, or the skill
//! code in force) — and predicts the action of the newest one. The window is read from the
//! shown rollout or dataset episode, so it follows the frame as it is scrubbed.

use super::command::Focus;
use super::error::{Result as R, SessionError};
use super::state::Session;
use crate::model::Method;
use serde::Serialize;
use std::fmt;

/// One step of the window.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ContextRow {
    /// Position in the episode (the DT's timestep embedding).
    pub t: usize,
    /// The action taken from this step (for the newest step: the one the policy chose here,
    /// `None` when it has not been taken yet).
    pub action: Option<&'static str>,
    /// The skill code in force (`None` for `lang-dt`, whose condition is the instruction).
    pub skill: Option<u32>,
    /// The newest step: the one whose action the DT predicts.
    pub current: bool,
}

/// `context`'s result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ContextReport {
    pub method: Method,
    /// The DT's context length K.
    pub k: usize,
    pub focus: Focus,
    /// The shown frame (the newest step of the window).
    pub frame: usize,
    /// What each step is conditioned on.
    pub condition: &'static str,
    /// Oldest first; at most K, fewer near the start of the episode.
    pub rows: Vec<ContextRow>,
}

impl ContextReport {
    /// The window of a DT with context `k` at `frame` of a sequence whose steps took
    /// `actions` with `skills` in force (both indexed by step; shorter at a live rollout's end).
    pub fn window(
        method: Method,
        k: usize,
        focus: Focus,
        frame: usize,
        actions: &[&'static str],
        skills: &[Option<u32>],
    ) -> ContextReport {
        let first = (frame + 1).saturating_sub(k.max(1));
        let rows = (first..=frame)
            .map(|t| ContextRow {
                t,
                action: actions.get(t).copied(),
                skill: skills.get(t).copied().flatten(),
                current: t == frame,
            })
            .collect();
        ContextReport {
            method,
            k,
            focus,
            frame,
            condition: if method.uses_skills() {
                "the skill code in force"
            } else {
                "the instruction's embedding"
            },
            rows,
        }
    }
}

impl fmt::Display for ContextReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let of = match self.focus {
            Focus::Rollout => "rollout",
            Focus::Episode => "episode",
        };
        write!(
            f,
            "{} context at frame {} of the {of}: the last {} of K = {} steps (state, action, {}); it predicts the newest step's action",
            self.method,
            self.frame,
            self.rows.len(),
            self.k,
            self.condition
        )?;
        write!(f, "\n     t  action    skill")?;
        for r in &self.rows {
            let action = match (r.action, r.current) {
                (Some(a), true) => format!("-> {a}"),
                (None, true) => "-> (next)".to_string(),
                (Some(a), false) => a.to_string(),
                (None, false) => "-".to_string(),
            };
            let skill = r.skill.map_or("-".to_string(), |k| k.to_string());
            write!(
                f,
                "\n  {}{:>4}  {action:<9} {skill}",
                if r.current { '>' } else { ' ' },
                r.t
            )?;
        }
        Ok(())
    }
}

impl Session {
    /// The DT context window at the shown frame (`None` without a DT checkpoint).
    pub fn context_window(&self) -> Option<ContextReport> {
        let c = self.ckpt.as_ref()?;
        let cfg = &c.policy.cfg;
        if !cfg.method.uses_dt() {
            return None;
        }
        let frame = self.frame_index();
        let (actions, skills): (Vec<&'static str>, Vec<Option<u32>>) =
            match (self.focus, &self.episode) {
                (Focus::Episode, Some(e)) => (
                    e.actions.iter().map(|a| a.name()).collect(),
                    e.skills.as_ref().map_or_else(
                        || vec![None; e.actions.len()],
                        |s| s.iter().map(|&k| Some(k)).collect(),
                    ),
                ),
                _ => (
                    self.rollout.steps.iter().map(|s| s.action.name()).collect(),
                    self.rollout.skills(),
                ),
            };
        Some(ContextReport::window(
            cfg.method,
            cfg.dt.context,
            self.focus,
            frame,
            &actions,
            &skills,
        ))
    }

    /// `context`.
    pub(super) fn context(&self) -> R<ContextReport> {
        let c = self
            .ckpt
            .as_ref()
            .ok_or(SessionError::NeedsCheckpoint { what: "context" })?;
        let method = c.policy.cfg.method;
        self.context_window().ok_or(SessionError::NotDt { method })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 13 item 1: the window holds the last K steps up to the shown frame, oldest first,
    /// fewer at the start of the episode; the newest is the one predicted.
    #[test]
    fn the_window_is_the_last_k_steps_up_to_the_frame_item1() {
        let actions = ["left", "forward", "forward", "right", "pickup"];
        let skills = [Some(3), Some(3), Some(7), Some(7), Some(1)];
        let w = ContextReport::window(Method::LcsdDt, 3, Focus::Rollout, 4, &actions, &skills);
        let ts: Vec<usize> = w.rows.iter().map(|r| r.t).collect();
        assert_eq!(ts, [2, 3, 4]);
        assert_eq!(w.rows[2].action, Some("pickup"));
        assert!(w.rows[2].current && !w.rows[1].current);
        assert_eq!(w.rows[0].skill, Some(7));
        assert_eq!(w.condition, "the skill code in force");
        // Near the start: fewer than K.
        let w = ContextReport::window(Method::LangDt, 10, Focus::Rollout, 1, &actions, &[]);
        assert_eq!(w.rows.len(), 2);
        assert_eq!(w.rows[1].skill, None);
        assert_eq!(w.condition, "the instruction's embedding");
        // At a live rollout's end the newest action is not taken yet.
        let w = ContextReport::window(Method::LangDt, 10, Focus::Rollout, 5, &actions, &[]);
        assert_eq!(w.rows.len(), 6);
        assert_eq!(w.rows[5].action, None);
        let text = w.to_string();
        assert!(text.contains("the last 6 of K = 10 steps"), "{text}");
        assert!(text.contains(">   5  -> (next)"), "{text}");
        assert!(text.contains("     4  pickup"), "{text}");
    }
}
