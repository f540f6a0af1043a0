//! A policy rollout on one BabyAI level: the start state, the live environment, what was done at
//! every step, and the per-rollout randomness (so the same seed, level, instruction and sampler
//! always give the same rollout).

use crate::env::babyai::{generate, BabyAiEnv, Level, Status};
use crate::env::grid::{Action, MiniGrid};
use crate::model::{ModelRng, SkillId, SkillTracker};
use serde::Serialize;
use std::sync::Arc;

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepRecord {
    #[serde(serialize_with = "ser_action")]
    pub action: Action,
    /// The skill in force (`None` for methods without skills).
    pub skill: Option<u32>,
    pub reward: f64,
}

fn ser_action<S: serde::Serializer>(a: &Action, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(a.name())
}

/// Where a rollout stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum RolloutStatus {
    /// Not ended yet.
    Running,
    /// The level's verifier accepted the mission.
    Success,
    /// The verifier rejected it (e.g. the wrong object picked up).
    Failure,
    /// The step limit was reached.
    Truncated,
}

impl RolloutStatus {
    pub fn name(self) -> &'static str {
        match self {
            RolloutStatus::Running => "running",
            RolloutStatus::Success => "success",
            RolloutStatus::Failure => "failure",
            RolloutStatus::Truncated => "truncated",
        }
    }

    pub fn is_done(self) -> bool {
        self != RolloutStatus::Running
    }
}

/// A rollout: the level generated from its seed, then the policy's steps.
#[derive(Clone)]
pub struct Rollout {
    pub level: Level,
    pub seed: u64,
    /// Rejected generation attempts before the start state (as MiniGrid counts them).
    pub rejected: u32,
    pub start: BabyAiEnv,
    pub env: BabyAiEnv,
    pub steps: Vec<StepRecord>,
    pub status: RolloutStatus,
    pub reward: f64,
    pub(crate) tracker: SkillTracker,
    pub(crate) rng: ModelRng,
    /// The embedding of the conditioning text, computed at the first step.
    pub(crate) text: Option<Arc<[f32]>>,
}

/// Noise seed of a rollout: its own stream, different from the level generator's.
fn noise_seed(seed: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x6C63_7364_726F_6C6C // "lcsdroll"
}

impl Rollout {
    /// `env.reset(seed)` of `level`. Level generation is MiniGrid's rejection sampling; a
    /// generator that gives up is reported, not a panic.
    pub fn new(level: Level, seed: u64) -> Result<Rollout, String> {
        let g = std::panic::catch_unwind(|| generate(level, seed)).map_err(|_| {
            format!("generating level {level} with seed {seed} failed (the generator gave up); try another seed")
        })?;
        Ok(Rollout {
            level,
            seed,
            rejected: g.rejected,
            start: g.env.clone(),
            env: g.env,
            steps: Vec::new(),
            status: RolloutStatus::Running,
            reward: 0.0,
            tracker: SkillTracker::new(),
            rng: ModelRng::new(noise_seed(seed)),
            text: None,
        })
    }

    /// The level's own mission (what the verifier checks).
    pub fn mission(&self) -> &str {
        &self.env.mission
    }

    /// Frames: the start state plus one per step.
    pub fn num_frames(&self) -> usize {
        self.steps.len() + 1
    }

    /// The world after `frame` steps (clamped to the last frame).
    pub fn world_at(&self, frame: usize) -> MiniGrid {
        if frame >= self.steps.len() {
            return self.env.world.clone();
        }
        let mut env = self.start.clone();
        for s in &self.steps[..frame] {
            env.step(s.action);
        }
        env.world
    }

    /// Applies one action chosen by the policy and records it.
    pub(crate) fn apply(&mut self, action: Action, skill: Option<SkillId>) -> StepRecord {
        let r = self.env.step(action);
        let rec = StepRecord {
            action,
            skill: skill.map(|k| k.0),
            reward: r.reward,
        };
        self.reward += r.reward;
        self.steps.push(rec);
        self.status = match r.status {
            Status::Success => RolloutStatus::Success,
            Status::Failure => RolloutStatus::Failure,
            _ if r.truncated => RolloutStatus::Truncated,
            _ => RolloutStatus::Running,
        };
        rec
    }

    /// The skill in force at each step.
    pub fn skills(&self) -> Vec<Option<u32>> {
        self.steps.iter().map(|s| s.skill).collect()
    }
}

/// A dataset episode re-simulated for display: its level regenerated from the seed, then the
/// recorded actions.
#[derive(Clone)]
pub struct Replay {
    pub start: BabyAiEnv,
    pub actions: Vec<Action>,
    /// The first step whose recorded observation differs from the re-simulated one (frames from
    /// there on are not what the demonstrator saw).
    pub diverged_at: Option<usize>,
}

impl Replay {
    /// The world after `frame` recorded actions (clamped).
    pub fn world_at(&self, frame: usize) -> MiniGrid {
        let mut env = self.start.clone();
        for &a in self.actions.iter().take(frame) {
            env.step(a);
        }
        env.world
    }
}
