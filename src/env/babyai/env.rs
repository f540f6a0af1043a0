//! A BabyAI episode (`RoomGridLevel`): the MiniGrid world, the room layout, the instruction and
//! its verifier. `step` is `RoomGridLevel.step`: the base step, `update_objs_poss` after a drop, then
//! verification (success terminates with reward `1 - 0.9 * step_count / max_steps`).

use super::instr::{Instr, InstrSpec, Status};
use super::layout::RoomLayout;
use crate::env::grid::{Action, Cell, Image, MiniGrid, ObjId, Pos};

/// What one `step` returned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepResult {
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    /// The verifier's answer for this step.
    pub status: Status,
}

#[derive(Clone, Debug)]
pub struct BabyAiEnv {
    pub world: MiniGrid,
    pub layout: RoomLayout,
    pub instr: Instr,
    pub mission: String,
    /// The observation `reset()` returned, where it is not the observation of the current state:
    /// set by [`BabyAiEnv::start_carrying`], cleared by the first [`BabyAiEnv::step`].
    pub reset_obs: Option<Image>,
}

impl BabyAiEnv {
    /// Starts an episode from a generated or recorded start state: computes the mission string,
    /// resets the verifier and sets `max_steps = num_navs * room_size^2 * rows * cols` (unless
    /// `max_steps` is given). `step_count` is set to 0.
    pub fn start(
        mut world: MiniGrid,
        layout: RoomLayout,
        spec: InstrSpec,
        max_steps: Option<u32>,
    ) -> BabyAiEnv {
        let mut instr = Instr::new(spec);
        let mission = instr.surface(&world, &layout);
        instr.reset_verifier(&world, &layout);
        world.step_count = 0;
        world.max_steps = max_steps.unwrap_or_else(|| instr.num_navs() * layout.nav_time());
        BabyAiEnv {
            world,
            layout,
            instr,
            mission,
            reset_obs: None,
        }
    }

    /// PutNext's `start_carrying`, run after the reset: `grid.set(*obj_a.init_pos, None)`,
    /// `carrying = obj_a`. The object is taken from its cell `at` into the agent's hands after
    /// the verifier was reset, so the descriptions still track it (and its old cell, until a drop
    /// re-scans the positions), and its `cur_pos` is left as it was. MiniGrid's `reset()` returns
    /// the observation it computed before: the object still on the floor, the hands empty; [`obs`]
    /// returns that observation until the first step.
    ///
    /// [`obs`]: BabyAiEnv::obs
    pub fn start_carrying(&mut self, id: ObjId, at: Pos) {
        self.reset_obs = Some(self.world.gen_obs());
        self.world.grid.set(at, Cell::Empty);
        self.world.carrying = Some(id);
    }

    /// The current observation image (before the first step: the one `reset()` returned).
    pub fn obs(&self) -> Image {
        match self.reset_obs {
            Some(img) => img,
            None => self.world.gen_obs(),
        }
    }

    /// `RoomGridLevel.step`.
    pub fn step(&mut self, action: Action) -> StepResult {
        self.reset_obs = None;
        let base = self.world.step_base(action);
        if action == Action::Drop {
            self.instr.update_objs_poss(&self.world, &self.layout);
        }
        let status = self.instr.verify(&self.world, action);
        let (reward, terminated) = match status {
            Status::Success => (self.success_reward(), true),
            Status::Failure => (0.0, true),
            _ => (0.0, false),
        };
        StepResult {
            reward,
            terminated,
            truncated: base.truncated,
            status,
        }
    }

    /// `MiniGridEnv._reward`, bit-identical to Python's float64 arithmetic.
    pub fn success_reward(&self) -> f64 {
        1.0 - 0.9 * (self.world.step_count as f64 / self.world.max_steps as f64)
    }
}
