//! Checking our port against snapshot records: rebuild the start state, check the record's
//! `level` and `env_class` against that level, compare the description matches, mission,
//! `max_steps` and first observation, then drive the episode (with our bot, or with the recorded
//! actions to test the environment alone) and compare every recorded field per step, and at the
//! end `num_steps` and `outcome` with what the replay did.

use super::env::{BabyAiEnv, StepResult};
use super::levels::Level;
use super::snapshot::{self, carry_to_rec, image_from_rec, CarryRec, Record};
use crate::env::grid::{Action, Image};
use sha2::{Digest, Sha256};
use std::fmt;

/// Where a replay first disagreed with its record.
#[derive(Clone, Debug, PartialEq)]
pub struct Divergence {
    /// 0 = the start state; k = after the k-th step.
    pub step: usize,
    pub field: String,
    pub expected: String,
    pub got: String,
}

impl fmt::Display for Divergence {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "step {}: {}: expected {}, got {}",
            self.step, self.field, self.expected, self.got
        )
    }
}

fn div(step: usize, field: &str, expected: impl fmt::Debug, got: impl fmt::Debug) -> Divergence {
    Divergence {
        step,
        field: field.to_string(),
        expected: format!("{expected:?}"),
        got: format!("{got:?}"),
    }
}

fn div_s(step: usize, field: &str, expected: String, got: String) -> Divergence {
    Divergence {
        step,
        field: field.to_string(),
        expected,
        got,
    }
}

/// Chooses the next action: our expert bot, or the record's own actions.
pub trait ActionSource {
    /// `last` is the action taken on the previous step (None at the start).
    fn next_action(&mut self, env: &BabyAiEnv, last: Option<Action>) -> Result<Action, String>;
    /// Whether `err` (from `next_action`) is the failure a record's `outcome` describes
    /// (`bot_exception:<PythonType>` or `bot_hang`).
    fn failure_matches(&self, _outcome: &str, _err: &str) -> bool {
        true
    }
    /// The subgoal stack after the last `next_action`, in the record's `bot_stack` form, if known.
    fn stack(&self, _env: &BabyAiEnv) -> Option<serde_json::Value> {
        None
    }
}

/// Replays a record's actions (checks the environment, verifier and observations, not the bot).
pub struct RecordedActions<'a> {
    actions: &'a [u8],
    k: usize,
}

impl<'a> RecordedActions<'a> {
    pub fn new(actions: &'a [u8]) -> Self {
        RecordedActions { actions, k: 0 }
    }
}

impl ActionSource for RecordedActions<'_> {
    fn next_action(&mut self, _env: &BabyAiEnv, _last: Option<Action>) -> Result<Action, String> {
        let a = *self
            .actions
            .get(self.k)
            .ok_or("the record has no more actions")?;
        self.k += 1;
        Action::from_index(a).ok_or_else(|| format!("action {a} is not 0..6"))
    }
}

/// Summary of one successful replay.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayOk {
    pub steps: usize,
    pub success: bool,
}

fn image_hasher(img: &Image, h: &mut Sha256) {
    h.update(img);
}

/// Checks one record. `Err(Divergence)` is the first mismatch.
pub fn check_record(rec: &Record, src: &mut dyn ActionSource) -> Result<ReplayOk, Divergence> {
    let mut env = rec
        .build()
        .map_err(|e| div_s(0, "record", "a valid start state".into(), e))?;
    let level = check_level(rec)?;
    // Levels whose constructor fixes the step budget (PutNext, KeyCorridor, ...) do not compute
    // it from the instruction.
    if let Some(m) = level.fixed_max_steps() {
        env.world.max_steps = m;
    }
    // Description matches against the start state, in pre-order (with the walls MiniGrid's
    // matcher also finds, see `ObjDesc::matching_walls`).
    let recorded = snapshot::descs_preorder(&rec.instr);
    for (k, (r, d)) in recorded.iter().zip(&env.instr.descs).enumerate() {
        if let Some(m) = &r.matches {
            let got: Vec<[i32; 2]> = d
                .start_matches(&env.world, &env.layout)
                .iter()
                .map(|(p, _, _)| [p.x, p.y])
                .collect();
            if *m != got {
                return Err(div(0, &format!("instr desc #{k} matches"), m, got));
            }
        }
    }
    if env.mission != rec.mission {
        return Err(div(0, "mission", &rec.mission, &env.mission));
    }
    if env.world.max_steps != rec.max_steps {
        return Err(div(0, "max_steps", rec.max_steps, env.world.max_steps));
    }
    let leaves = env.instr.spec.num_leaves();
    if leaves != rec.num_subgoal_instrs {
        return Err(div(0, "num_subgoal_instrs", rec.num_subgoal_instrs, leaves));
    }
    let obs0 = env.obs();
    if let Some(img) = &rec.init.obs.image {
        let exp = image_from_rec(img).map_err(|e| div(0, "init.obs.image", "7x7x3", e))?;
        if exp != obs0 {
            return Err(image_div(0, "init.obs.image", &exp, &obs0));
        }
    }
    let mut hasher = Sha256::new();
    image_hasher(&obs0, &mut hasher);

    let mut last = None;
    let mut actions = Vec::new();
    let mut rewards_nonzero = Vec::new();
    let mut last_step: Option<StepResult> = None;
    // MiniGrid's bot itself failed on this record (an exception, or a replan that never returned):
    // our source must fail at the same point.
    let reference_failed = rec.outcome.starts_with("bot_exception") || rec.outcome == "bot_hang";
    let max = rec.actions.len() + if reference_failed { 1 } else { 10_000 };
    // How the replayed episode ended, in the record's `outcome` terms.
    let mut ended: Option<String> = None;
    for t in 1..=max {
        if reference_failed && t == rec.actions.len() + 1 {
            match src.next_action(&env, last) {
                Err(e) if src.failure_matches(&rec.outcome, &e) => {
                    ended = Some(rec.outcome.clone());
                    break;
                }
                Err(e) => {
                    return Err(div_s(t, "bot failure", rec.outcome.clone(), e));
                }
                Ok(a) => {
                    return Err(div_s(
                        t,
                        "action",
                        format!("the reference bot failed here ({})", rec.outcome),
                        format!("{} ({})", a.index(), a.name()),
                    ))
                }
            }
        }
        let a = src
            .next_action(&env, last)
            .map_err(|e| div(t, "action", rec.actions.get(t - 1), format!("error: {e}")))?;
        if let Some(&exp) = rec.actions.get(t - 1) {
            if exp != a.index() {
                let got = format!("{} ({})", a.index(), a.name());
                let mut d = div(t, "action", exp, got);
                if let Some(s) = rec.steps.as_ref().and_then(|s| s.get(t - 1)) {
                    if let (Some(es), Some(gs)) = (&s.bot_stack, src.stack(&env)) {
                        d.expected = format!("{} (bot_stack {es})", d.expected);
                        d.got = format!("{} (bot_stack {gs})", d.got);
                    }
                }
                return Err(d);
            }
        } else {
            return Err(div(t, "action", "end of episode", a.index()));
        }
        let before = if rec.steps.is_some() {
            env.world.encode_grid()
        } else {
            Vec::new()
        };
        let r = env.step(a);
        last = Some(a);
        last_step = Some(r);
        actions.push(a.index());
        if r.reward != 0.0 {
            rewards_nonzero.push((t as u32, r.reward));
        }
        let obs = env.obs();
        image_hasher(&obs, &mut hasher);
        if let Some(s) = rec.steps.as_ref().and_then(|s| s.get(t - 1)) {
            check_step(t, s, &env, &r, &obs, &before, &*src)?;
        }
        if r.terminated || r.truncated {
            if reference_failed {
                return Err(div_s(
                    t,
                    "episode",
                    format!("the reference bot failed ({})", rec.outcome),
                    "the episode ended".into(),
                ));
            }
            // MiniGrid's protocol: success needs a reward; a step limit alone is truncation.
            ended = Some(
                if r.terminated && r.reward > 0.0 {
                    "success"
                } else if r.terminated {
                    "terminated_failure"
                } else {
                    "truncated"
                }
                .to_string(),
            );
            break;
        }
        if a == Action::Done && t == rec.actions.len() && !reference_failed {
            // The bot said `done` before the mission was over and the recording stopped there.
            ended = Some("bot_done_early".to_string());
            break;
        }
    }
    let steps = actions.len();
    let Some(outcome) = ended else {
        return Err(div(max, "episode", "termination", "still running"));
    };
    if actions.len() != rec.actions.len() {
        return Err(div(
            steps,
            "actions (length)",
            rec.actions.len(),
            actions.len(),
        ));
    }
    if rec.num_steps != steps {
        return Err(div(steps, "num_steps", rec.num_steps, steps));
    }
    if rec.outcome != outcome {
        return Err(div(steps, "outcome", &rec.outcome, outcome));
    }
    let reward = last_step.map_or(0.0, |r| r.reward);
    if let Some(f) = &rec.final_state {
        let pos = [env.world.agent_pos.x, env.world.agent_pos.y];
        let (term, trunc) = last_step.map_or((false, false), |r| (r.terminated, r.truncated));
        let got = (
            env.world.step_count,
            reward.to_bits(),
            term,
            trunc,
            pos,
            env.world.agent_dir,
        );
        let exp = (
            f.t,
            f.reward.to_bits(),
            f.terminated,
            f.truncated,
            f.agent_pos,
            f.agent_dir,
        );
        if got != exp {
            return Err(div(
                steps,
                "final (t, reward, terminated, truncated, agent_pos, agent_dir)",
                (
                    f.t,
                    f.reward,
                    f.terminated,
                    f.truncated,
                    f.agent_pos,
                    f.agent_dir,
                ),
                (got.0, reward, got.2, got.3, got.4, got.5),
            ));
        }
        if !carry_eq(&f.carrying, &carry_to_rec(&env.world)) {
            return Err(div(
                steps,
                "final.carrying",
                &f.carrying,
                carry_to_rec(&env.world),
            ));
        }
    }
    if let Some(rn) = &rec.rewards_nonzero {
        if *rn != rewards_nonzero {
            return Err(div(steps, "rewards_nonzero", rn, rewards_nonzero));
        }
    }
    if let Some(h) = &rec.obs_images_sha256 {
        let got = hex_lower(&hasher.finalize());
        if *h != got {
            return Err(div(
                steps,
                "obs_images_sha256 (all observation images)",
                h,
                got,
            ));
        }
    }
    Ok(ReplayOk {
        steps,
        success: reward > 0.0,
    })
}

/// The record's `level` must name a level this build knows whose room layout is the record's,
/// and its `env_class` (when given) must be that level's Python class.
fn check_level(rec: &Record) -> Result<Level, Divergence> {
    let level = Level::from_name(&rec.level).map_err(|_| {
        div_s(
            0,
            "level",
            "a BabyAI gym id (see `lcsd babyai levels`)".into(),
            format!("{:?}", rec.level),
        )
    })?;
    let lay = level.layout();
    let want = (lay.room_size, lay.num_cols, lay.num_rows);
    let got = (rec.room_size, rec.num_cols, rec.num_rows);
    if want != got {
        let rooms =
            |(size, cols, rows): (i32, i32, i32)| format!("{cols}x{rows} rooms of size {size}");
        return Err(div_s(
            0,
            "level",
            format!("{} ({})", level.gym_id(), rooms(want)),
            format!(
                "{:?} with {} (room_size, num_cols, num_rows)",
                rec.level,
                rooms(got)
            ),
        ));
    }
    if let Some(class) = &rec.env_class {
        if class != level.python_class() {
            return Err(div_s(
                0,
                "env_class",
                format!(
                    "{:?} (the class of {})",
                    level.python_class(),
                    level.gym_id()
                ),
                format!("{class:?}"),
            ));
        }
    }
    Ok(level)
}

/// Compares one detailed step record with our state after that step.
fn check_step(
    t: usize,
    s: &super::snapshot::StepRec,
    env: &BabyAiEnv,
    r: &StepResult,
    obs: &Image,
    before: &[u8],
    src: &dyn ActionSource,
) -> Result<(), Divergence> {
    if s.t != env.world.step_count {
        return Err(div(t, "t", s.t, env.world.step_count));
    }
    if s.reward.to_bits() != r.reward.to_bits() {
        return Err(div(t, "reward", s.reward, r.reward));
    }
    if s.terminated != r.terminated {
        return Err(div(t, "terminated", s.terminated, r.terminated));
    }
    if s.truncated != r.truncated {
        return Err(div(t, "truncated", s.truncated, r.truncated));
    }
    let pos = [env.world.agent_pos.x, env.world.agent_pos.y];
    if s.agent_pos != pos {
        return Err(div(t, "agent_pos", s.agent_pos, pos));
    }
    if s.agent_dir != env.world.agent_dir {
        return Err(div(t, "agent_dir", s.agent_dir, env.world.agent_dir));
    }
    if !carry_eq(&s.carrying, &carry_to_rec(&env.world)) {
        return Err(div(t, "carrying", &s.carrying, carry_to_rec(&env.world)));
    }
    if let Some(es) = &s.seq_status {
        let got = seq_status_json(env);
        if *es != got {
            return Err(div_s(t, "seq_status", es.to_string(), got.to_string()));
        }
    }
    if let (Some(es), Some(gs)) = (&s.bot_stack, src.stack(env)) {
        if *es != gs {
            return Err(div_s(t, "bot_stack", es.to_string(), gs.to_string()));
        }
    }
    if let Some(gd) = &s.grid_diff {
        let got = grid_diff(before, &env.world.encode_grid(), env.world.grid.height);
        if *gd != got {
            return Err(div(t, "grid_diff", gd, got));
        }
    }
    let exp = image_from_rec(&s.image).map_err(|e| div(t, "image", "7x7x3", e))?;
    if exp != *obs {
        return Err(image_div(t, "image", &exp, obs));
    }
    Ok(())
}

/// `seq_status` of the record format: pre-order `[a_done, b_done]`, `false` when never evaluated.
pub fn seq_status_json(env: &BabyAiEnv) -> serde_json::Value {
    use super::instr::Status;
    let st = |s: Status| match s {
        Status::NotRun => serde_json::Value::Bool(false),
        s => serde_json::Value::String(s.name().to_string()),
    };
    serde_json::Value::Array(
        env.instr
            .seq_status()
            .into_iter()
            .map(|[a, b]| serde_json::Value::Array(vec![st(a), st(b)]))
            .collect(),
    )
}

/// Cells whose encoding changed between two `encode_grid` byte arrays, as `[x, y, t, c, s]`.
pub fn grid_diff(before: &[u8], after: &[u8], height: i32) -> Vec<[i32; 5]> {
    let mut out = Vec::new();
    for (k, (a, b)) in before
        .chunks_exact(3)
        .zip(after.chunks_exact(3))
        .enumerate()
    {
        if a != b {
            let (x, y) = (k as i32 / height, k as i32 % height);
            out.push([x, y, b[0] as i32, b[1] as i32, b[2] as i32]);
        }
    }
    out
}

fn carry_eq(a: &Option<CarryRec>, b: &Option<CarryRec>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(x), Some(y)) => x.typ == y.typ && x.color == y.color,
        _ => false,
    }
}

fn image_div(step: usize, field: &str, exp: &Image, got: &Image) -> Divergence {
    let k = (0..147).find(|&k| exp[k] != got[k]).unwrap_or(0) / 3;
    let (vx, vy) = (k / 7, k % 7);
    div(
        step,
        &format!("{field}[{vx}][{vy}]"),
        &exp[k * 3..k * 3 + 3],
        &got[k * 3..k * 3 + 3],
    )
}

/// Lower-case hex.
pub fn hex_lower(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The Python exception MiniGrid's bot raises where ours returns this error (`Hang` where the
/// Python bot loops forever inside `replan`).
pub fn python_exception(e: &super::bot::BotError) -> &'static str {
    use super::bot::BotError;
    match e {
        BotError::Assertion { .. } | BotError::NothingToExplore { .. } => "AssertionError",
        BotError::DisappearedBox { .. } => "DisappearedBoxError",
        BotError::NoTarget { .. } => "TypeError",
        BotError::NoPreviousState { .. } => "AttributeError",
        BotError::ReplanLoop { .. } => "Hang",
    }
}

/// Our expert bot as an action source (created on the first call, from the start state).
#[derive(Default)]
pub struct BotSource {
    bot: Option<super::bot::Bot>,
}

impl ActionSource for BotSource {
    fn next_action(&mut self, env: &BabyAiEnv, last: Option<Action>) -> Result<Action, String> {
        let bot = self.bot.get_or_insert_with(|| super::bot::Bot::new(env));
        bot.replan(env, last)
            .map_err(|e| format!("{}: {e}", python_exception(&e)))
    }

    fn failure_matches(&self, outcome: &str, err: &str) -> bool {
        let kind = err.split(':').next().unwrap_or("");
        match outcome.strip_prefix("bot_exception:") {
            Some(t) => t == kind,
            None => outcome == "bot_hang" && kind == "Hang",
        }
    }

    fn stack(&self, env: &BabyAiEnv) -> Option<serde_json::Value> {
        self.bot.as_ref().map(|b| {
            serde_json::Value::Array(b.stack_summary(env).iter().map(|s| s.to_json()).collect())
        })
    }
}
