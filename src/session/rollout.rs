//! A policy rollout on one BabyAI level: the start state, the live environment, what was done at
//! every step, and the per-rollout randomness (so the same seed, level, instruction and sampler
//! always give the same rollout).

use crate::env::babyai::{generate, BabyAiEnv, Level};
use crate::env::grid::{Action, MiniGrid};
use crate::eval::{Outcome, Step};
use crate::model::{ModelRng, SkillTracker};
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

/// Serialises a rollout's state by name: its [`Outcome`]'s, or `running` while it has none.
pub(crate) fn ser_state<S: serde::Serializer>(
    o: &Option<Outcome>,
    s: S,
) -> Result<S::Ok, S::Error> {
    s.serialize_str(Outcome::name_of(*o))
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
    /// How the episode ended; `None` while it runs.
    pub outcome: Option<Outcome>,
    pub reward: f64,
    pub(crate) tracker: SkillTracker,
    pub(crate) rng: ModelRng,
    /// The embedding of the conditioning text, computed at the first step.
    pub(crate) text: Option<Arc<[f32]>>,
}

/// Noise seed of a rollout: its own stream, different from the level generator's.
pub(crate) fn noise_seed(seed: u64) -> u64 {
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
            outcome: None,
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

    /// Records a step the policy took ([`crate::eval::step_batch`] stepped the environment).
    pub(crate) fn record(&mut self, step: &Step) -> StepRecord {
        let rec = StepRecord {
            action: step.action,
            skill: step.skill.map(|k| k.0),
            reward: step.reward,
        };
        self.reward += step.reward;
        self.steps.push(rec);
        self.outcome = step.outcome;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 11 item 2: the evaluator and the explorer take the same step. An evaluation chunk
    /// of one episode, given the explorer's noise stream for its seed, takes the explorer's
    /// actions and skills, gets the same return and ends with the same outcome, on whole
    /// episodes of four seeds.
    #[test]
    fn evaluator_and_explorer_roll_out_alike_item2() {
        use crate::checkpoint::Checkpoint;
        use crate::model::SkillId;
        use crate::session::{Command, Session};
        use std::sync::mpsc;
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_data/ckpt-gotoseq");
        let ck = Checkpoint::open(&path).unwrap();
        let level = Level::GoToSeq;
        let sampler = ck.policy.cfg.sampler;
        let mut s = Session::new();
        let o = s.apply(Command::LoadCheckpoint(path.clone()));
        assert!(o.is_ok(), "{:?}", o.lines);
        assert_eq!(s.level(), level);
        for seed in 1_000_000_000..1_000_000_004u64 {
            let (tx, _rx) = mpsc::channel();
            let rec = crate::eval::rollout::run_chunk(
                &ck.policy,
                ck.features.as_ref(),
                &ck.cache,
                level,
                &[seed],
                0,
                &sampler,
                None,
                noise_seed(seed),
                &tx,
            )
            .unwrap()
            .remove(0);
            assert!(s.apply(Command::Seed(seed)).is_ok());
            let o = s.apply(Command::Run);
            assert!(o.is_ok(), "{:?}", o.lines);
            let r = s.rollout();
            let actions: Vec<u8> = r.steps.iter().map(|t| t.action.index()).collect();
            let skills: Vec<SkillId> = r
                .steps
                .iter()
                .filter_map(|t| t.skill.map(SkillId))
                .collect();
            assert!(!actions.is_empty());
            assert_eq!(rec.actions, actions, "seed {seed}");
            assert_eq!(rec.skills, skills, "seed {seed}");
            assert_eq!(Some(rec.outcome), r.outcome, "seed {seed}");
            assert_eq!(rec.ret, r.reward, "seed {seed}");
        }
    }
}
