//! Writing snapshot records from our own generator and bot (`lcsd babyai snapshot`), so users can
//! save and share scenarios in the same format as the MiniGrid reference records.

use super::bot::Bot;
use super::levels::{generate, Level};
use super::replay::{grid_diff, hex_lower, python_exception, seq_status_json};
use super::snapshot::{
    carry_to_rec, cells_to_rec, grid_to_rec, image_to_rec, instr_to_rec, FinalRec, InitRec, ObsRec,
    Record, StepRec,
};
use super::BabyAiEnv;
use sha2::{Digest, Sha256};

/// Generates `level` with `seed`, runs our bot, and records it (detailed: every step's state;
/// compact: actions, final state and the observation hash).
pub fn record_episode(level: Level, seed: u64, detailed: bool) -> Record {
    let g = generate(level, seed);
    record_env(
        g.env,
        level.gym_id(),
        level.python_class(),
        seed,
        Some(g.rejected),
        detailed,
    )
}

/// Records a bot rollout from the start state `env`.
pub fn record_env(
    mut env: BabyAiEnv,
    level: &str,
    class: &str,
    seed: u64,
    rejected: Option<u32>,
    detailed: bool,
) -> Record {
    let start = env.clone();
    let obs0 = env.obs();
    let mut hasher = Sha256::new();
    hasher.update(obs0);
    let mut steps = Vec::new();
    let mut actions = Vec::new();
    let mut rewards_nonzero = Vec::new();
    let mut last_rec: Option<FinalRec> = None;
    let mut pending_stack = None;
    let mut before = Vec::new();
    // Step by step with the bot, recording after each step.
    let mut bot = Bot::new(&env);
    let mut last = None;
    let outcome: String;
    let mut exception = None;
    loop {
        let a = match bot.replan(&env, last) {
            Ok(a) => a,
            Err(e) => {
                outcome = match python_exception(&e) {
                    "Hang" => "bot_hang".to_string(),
                    t => format!("bot_exception:{t}"),
                };
                exception = Some(e.to_string());
                break;
            }
        };
        if detailed {
            pending_stack = Some(serde_json::Value::Array(
                bot.stack_summary(&env)
                    .iter()
                    .map(|s| s.to_json())
                    .collect(),
            ));
            before = env.world.encode_grid();
        }
        let r = env.step(a);
        last = Some(a);
        actions.push(a.index());
        let obs = env.obs();
        hasher.update(obs);
        if r.reward != 0.0 {
            rewards_nonzero.push((env.world.step_count, r.reward));
        }
        let pos = [env.world.agent_pos.x, env.world.agent_pos.y];
        if detailed {
            steps.push(StepRec {
                t: env.world.step_count,
                action: a.index(),
                reward: r.reward,
                terminated: r.terminated,
                truncated: r.truncated,
                agent_pos: pos,
                agent_dir: env.world.agent_dir,
                carrying: carry_to_rec(&env.world),
                direction: env.world.agent_dir,
                image: image_to_rec(&obs),
                grid_diff: Some(grid_diff(
                    &before,
                    &env.world.encode_grid(),
                    env.world.grid.height,
                )),
                seq_status: env
                    .instr
                    .spec
                    .num_leaves()
                    .gt(&1)
                    .then(|| seq_status_json(&env)),
                bot_stack: pending_stack.take(),
            });
        }
        last_rec = Some(FinalRec {
            t: env.world.step_count,
            reward: r.reward,
            terminated: r.terminated,
            truncated: r.truncated,
            agent_pos: pos,
            agent_dir: env.world.agent_dir,
            carrying: carry_to_rec(&env.world),
        });
        if r.terminated || r.truncated {
            // MiniGrid's protocol (tools/make_fixtures.py), which `replay` checks.
            outcome = if r.terminated && r.reward > 0.0 {
                "success"
            } else if r.terminated {
                "terminated_failure"
            } else {
                "truncated"
            }
            .to_string();
            break;
        }
        if a == crate::env::grid::Action::Done && bot.stack_len() == 0 {
            outcome = "bot_done_early".to_string();
            break;
        }
    }
    let w = &start.world;
    let last_rec = last_rec.or_else(|| {
        Some(FinalRec {
            t: 0,
            reward: 0.0,
            terminated: false,
            truncated: false,
            agent_pos: [w.agent_pos.x, w.agent_pos.y],
            agent_dir: w.agent_dir,
            carrying: carry_to_rec(w),
        })
    });
    Record {
        level: level.to_string(),
        seed,
        subset: Some("lcsd".to_string()),
        env_class: Some(class.to_string()),
        width: w.grid.width,
        height: w.grid.height,
        room_size: start.layout.room_size,
        num_rows: start.layout.num_rows,
        num_cols: start.layout.num_cols,
        agent_view_size: 7,
        max_steps: w.max_steps,
        mission: start.mission.clone(),
        rejected_during_generation: rejected,
        instr: instr_to_rec(&start),
        num_subgoal_instrs: start.instr.spec.num_leaves(),
        init: InitRec {
            agent_pos: [w.agent_pos.x, w.agent_pos.y],
            agent_dir: w.agent_dir,
            carrying: carry_to_rec(w),
            grid_enc: grid_to_rec(w),
            cells: detailed.then(|| cells_to_rec(w)),
            obs: ObsRec {
                image: detailed.then(|| image_to_rec(&obs0)),
                direction: w.agent_dir,
                mission: start.mission.clone(),
            },
        },
        num_steps: actions.len(),
        actions,
        outcome,
        bot_exception_message: exception,
        steps: detailed.then_some(steps),
        final_state: if detailed { None } else { last_rec },
        rewards_nonzero: (!detailed).then_some(rewards_nonzero),
        obs_images_sha256: (!detailed).then(|| hex_lower(&hasher.finalize())),
    }
}
