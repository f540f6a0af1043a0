//! The explorer's state and its one `apply`.

use super::command::{
    help_text, parse, CodeSource, Command, EpisodeTarget, Focus, FrameTarget, SamplerChoice,
};
use super::rollout::{ser_state, Replay, Rollout, StepRecord};
use super::view::{skill_runs, FrameView, SkillRun};
use super::{LogEntry, Outcome, Progress};
use crate::checkpoint::Checkpoint;
use crate::data::Dataset;
use crate::env::babyai::Level;
use crate::env::grid::Action;
use crate::eval::{codebook_stats, count_codes, CodebookStats, MapNorm, SkillWordMap, StopWords};
use crate::eval::{step_batch, Actor, Outcome as EpisodeOutcome};
use crate::model::{SamplerSpec, SkillId};
use crate::text::cosine;
use candle_core::{Device, Tensor};
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::{BTreeSet, VecDeque};
use std::path::Path;
use std::sync::Arc;

/// Log entries kept.
const LOG_CAPACITY: usize = 500;
/// `step N` lists every step up to this many.
const STEP_LINES: usize = 12;
/// Nearest dataset instructions listed by `recon`.
const NEAREST: usize = 5;

/// A failed command's message.
#[derive(Debug)]
pub(crate) struct Fail(pub String);

impl<E: std::fmt::Display> From<E> for Fail {
    fn from(e: E) -> Self {
        Fail(e.to_string())
    }
}

fn fail<T>(msg: impl Into<String>) -> Result<T, Fail> {
    Err(Fail(msg.into()))
}

type R<T> = Result<T, Fail>;

/// What a front end shows about the loaded checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckpointInfo {
    pub path: String,
    pub method: String,
    pub encoder: String,
    pub text_dim: usize,
    pub num_codes: usize,
    pub has_skills: bool,
    pub has_decoder: bool,
    pub iteration: u64,
    pub trained_on: String,
    pub obs: String,
    pub diffusion_steps: usize,
}

/// What a front end shows about the loaded dataset.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DataInfo {
    pub path: String,
    pub level: String,
    pub episodes: usize,
    pub steps: usize,
    pub instructions: usize,
}

/// The dataset episode being browsed.
#[derive(Clone)]
pub struct EpisodeBrowse {
    pub index: usize,
    pub seed: u64,
    pub instruction: String,
    pub success: bool,
    pub actions: Vec<Action>,
    /// The skill in force at each step (`None` without a checkpoint with skills).
    pub skills: Option<Vec<u32>>,
    /// `None` when the dataset's level is not one we can generate.
    pub replay: Option<Replay>,
}

/// `codebook`'s figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CodebookReport {
    pub source: CodeSource,
    pub stats: CodebookStats,
}

/// `recon`'s figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReconReport {
    /// `rollout` or `episode K`.
    pub source: String,
    /// The unique consecutive skill sequence.
    pub sequence: Vec<u32>,
    /// The part the decoder reads (its first K options).
    pub decoded: Vec<u32>,
    /// The text compared against.
    pub target: String,
    pub mse: f64,
    pub cosine: f64,
    /// Dataset instructions nearest to the reconstruction by cosine.
    pub nearest: Vec<(String, f64)>,
    /// Rank of the target among the dataset's instructions (plus the target), 0 = nearest.
    pub rank: Option<usize>,
    pub candidates: usize,
}

/// `map`'s result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MapReport {
    pub map: SkillWordMap,
    pub mi_bits: f64,
    pub episodes: usize,
    pub stop_words: Vec<String>,
}

/// Everything a front end draws, in one cloneable value (see [`Session::view`]).
#[derive(Clone, Debug, Serialize)]
pub struct SessionView {
    pub checkpoint: Option<CheckpointInfo>,
    pub data: Option<DataInfo>,
    pub level: String,
    pub seed: u64,
    /// The level's mission (what success is judged on).
    pub mission: String,
    /// The typed instruction the policy is conditioned on (`None`: the mission).
    pub instruction: Option<String>,
    pub sampler: String,
    pub focus: Focus,
    /// The grid shown.
    pub frame: Option<FrameView>,
    /// Which frame of the focused sequence is shown, of how many.
    pub frame_index: usize,
    pub frame_count: usize,
    /// The action taken from the shown frame (none at the last frame).
    pub frame_action: Option<String>,
    pub frame_skill: Option<u32>,
    /// How the rollout ended; `None` while it runs (serialised by name, `running` then).
    #[serde(serialize_with = "ser_state")]
    pub rollout_outcome: Option<EpisodeOutcome>,
    pub rollout_reward: f64,
    pub rollout_steps: Vec<StepRecord>,
    pub max_steps: u32,
    pub episode: Option<EpisodeSummary>,
    pub codebook: Option<CodebookReport>,
    pub recon: Option<ReconReport>,
    pub map: Option<MapReport>,
    pub log: Vec<LogEntry>,
    pub quit: bool,
}

/// The browsed dataset episode, for display.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeSummary {
    pub index: usize,
    pub of: usize,
    pub seed: u64,
    pub instruction: String,
    pub success: bool,
    pub actions: Vec<&'static str>,
    pub skills: Option<Vec<u32>>,
    pub diverged_at: Option<usize>,
}

/// The explorer's session: what is loaded, the rollout, the browsed episode, the last analyses
/// and the log. Every change goes through [`Session::apply`].
pub struct Session {
    ckpt: Option<Checkpoint>,
    data: Option<Dataset>,
    data_level: Option<Level>,
    level: Level,
    level_explicit: bool,
    seed: u64,
    instruction: Option<String>,
    sampler: Option<SamplerSpec>,
    rollout: Rollout,
    episode: Option<EpisodeBrowse>,
    focus: Focus,
    /// Frame shown; `None` follows the newest rollout step.
    cursor: Option<usize>,
    codebook: Option<CodebookReport>,
    recon: Option<ReconReport>,
    map: Option<MapReport>,
    /// Per-step skills of every dataset episode (checkpoint + data), computed once.
    data_skills: Option<Arc<Vec<Vec<SkillId>>>>,
    log: VecDeque<LogEntry>,
    quit: bool,
}

impl Default for Session {
    fn default() -> Self {
        Self::new()
    }
}

fn is_finite_vec(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Session {
    /// An empty session: level GoToSeq, seed 0, nothing loaded.
    pub fn new() -> Session {
        let level = Level::GoToSeq;
        let rollout = Rollout::new(level, 0).expect("GoToSeq seed 0 generates");
        Session {
            ckpt: None,
            data: None,
            data_level: None,
            level,
            level_explicit: false,
            seed: 0,
            instruction: None,
            sampler: None,
            rollout,
            episode: None,
            focus: Focus::Rollout,
            cursor: None,
            codebook: None,
            recon: None,
            map: None,
            data_skills: None,
            log: VecDeque::new(),
            quit: false,
        }
    }

    // ----------------------------------------------------------------------------------------
    // Reading the state (front ends)

    pub fn checkpoint(&self) -> Option<&Checkpoint> {
        self.ckpt.as_ref()
    }

    pub fn dataset(&self) -> Option<&Dataset> {
        self.data.as_ref()
    }

    pub fn level(&self) -> Level {
        self.level
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The typed instruction, if any.
    pub fn instruction(&self) -> Option<&str> {
        self.instruction.as_deref()
    }

    /// What the policy is conditioned on: the typed instruction, else the level's mission.
    pub fn conditioning_text(&self) -> &str {
        self.instruction
            .as_deref()
            .unwrap_or_else(|| self.rollout.mission())
    }

    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }

    pub fn episode(&self) -> Option<&EpisodeBrowse> {
        self.episode.as_ref()
    }

    pub fn focus(&self) -> Focus {
        self.focus
    }

    pub fn codebook_report(&self) -> Option<&CodebookReport> {
        self.codebook.as_ref()
    }

    pub fn recon_report(&self) -> Option<&ReconReport> {
        self.recon.as_ref()
    }

    pub fn map_report(&self) -> Option<&MapReport> {
        self.map.as_ref()
    }

    /// Every command's outcome so far (the newest last; the oldest are dropped after 500).
    pub fn log(&self) -> impl ExactSizeIterator<Item = &LogEntry> {
        self.log.iter()
    }

    /// Whether `quit` was applied.
    pub fn quit_requested(&self) -> bool {
        self.quit
    }

    /// The sampler the next step uses.
    pub fn sampler(&self) -> SamplerSpec {
        self.sampler
            .or_else(|| self.ckpt.as_ref().map(|c| c.policy.cfg.sampler))
            .unwrap_or_default()
    }

    /// The sampler as text (`DDIM-10`, `DDPM-50`).
    pub fn sampler_name(&self) -> String {
        let t = self
            .ckpt
            .as_ref()
            .map_or(50, |c| c.policy.cfg.diffusion_steps);
        crate::eval::sampler_name(&self.sampler(), t)
    }

    pub fn checkpoint_info(&self) -> Option<CheckpointInfo> {
        self.ckpt.as_ref().map(|c| {
            let cfg = &c.policy.cfg;
            CheckpointInfo {
                path: c.dir.display().to_string(),
                method: cfg.method.name().to_string(),
                encoder: c.meta.text_encoder.name.clone(),
                text_dim: cfg.text_dim,
                num_codes: cfg.num_codes,
                has_skills: cfg.method.uses_skills(),
                has_decoder: cfg.method.uses_decoder(),
                iteration: c.meta.iteration,
                trained_on: c.meta.data.level.clone(),
                obs: c.features.name(),
                diffusion_steps: cfg.diffusion_steps,
            }
        })
    }

    pub fn data_info(&self) -> Option<DataInfo> {
        self.data.as_ref().map(|d| DataInfo {
            path: d.dir().display().to_string(),
            level: d.level().to_string(),
            episodes: d.len_episodes(),
            steps: d.len_steps(),
            instructions: d.instructions().len(),
        })
    }

    /// Number of frames of the focused sequence.
    pub fn frame_count(&self) -> usize {
        match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => e.actions.len() + 1,
            _ => self.rollout.num_frames(),
        }
    }

    /// The frame shown (of the focused sequence).
    pub fn frame_index(&self) -> usize {
        let last = self.frame_count() - 1;
        self.cursor.map_or(last, |c| c.min(last))
    }

    /// The grid shown.
    pub fn frame(&self) -> Option<FrameView> {
        let i = self.frame_index();
        match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => e
                .replay
                .as_ref()
                .map(|r| FrameView::from_world(&r.world_at(i))),
            _ => Some(FrameView::from_world(&self.rollout.world_at(i))),
        }
    }

    /// The skill in force at each step of the focused sequence.
    pub fn focused_skills(&self) -> Vec<Option<u32>> {
        match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => match &e.skills {
                Some(s) => s.iter().map(|&k| Some(k)).collect(),
                None => vec![None; e.actions.len()],
            },
            _ => self.rollout.skills(),
        }
    }

    /// The skill runs of the focused sequence.
    pub fn skill_timeline(&self) -> Vec<SkillRun> {
        skill_runs(&self.focused_skills())
    }

    /// Everything a front end draws.
    pub fn view(&self) -> SessionView {
        let i = self.frame_index();
        let (frame_action, frame_skill) = match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => (
                e.actions.get(i).map(|a| a.name().to_string()),
                e.skills.as_ref().and_then(|s| s.get(i).copied()),
            ),
            _ => (
                self.rollout
                    .steps
                    .get(i)
                    .map(|s| s.action.name().to_string()),
                self.rollout.steps.get(i).and_then(|s| s.skill),
            ),
        };
        SessionView {
            checkpoint: self.checkpoint_info(),
            data: self.data_info(),
            level: self.level.short_name().to_string(),
            seed: self.seed,
            mission: self.rollout.mission().to_string(),
            instruction: self.instruction.clone(),
            sampler: self.sampler_name(),
            focus: self.focus,
            frame: self.frame(),
            frame_index: i,
            frame_count: self.frame_count(),
            frame_action,
            frame_skill,
            rollout_outcome: self.rollout.outcome,
            rollout_reward: self.rollout.reward,
            rollout_steps: self.rollout.steps.clone(),
            max_steps: self.rollout.env.world.max_steps,
            episode: self.episode.as_ref().map(|e| EpisodeSummary {
                index: e.index,
                of: self.data.as_ref().map_or(0, |d| d.len_episodes()),
                seed: e.seed,
                instruction: e.instruction.clone(),
                success: e.success,
                actions: e.actions.iter().map(|a| a.name()).collect(),
                skills: e.skills.clone(),
                diverged_at: e.replay.as_ref().and_then(|r| r.diverged_at),
            }),
            codebook: self.codebook.clone(),
            recon: self.recon.clone(),
            map: self.map.clone(),
            log: self.log.iter().cloned().collect(),
            quit: self.quit,
        }
    }

    // ----------------------------------------------------------------------------------------
    // Applying commands

    /// Parses and applies one line (a parse error is an error outcome), and logs the outcome.
    /// Blank lines and `#` comments are no-ops with an empty ok outcome (not logged).
    pub fn apply_line(&mut self, line: &str) -> Outcome {
        self.apply_line_with(line, &mut |_| true)
    }

    /// As [`Session::apply_line`], reporting progress of slow work; `on_progress` returning
    /// false asks the work to stop early (a `run` keeps the steps taken).
    pub fn apply_line_with(
        &mut self,
        line: &str,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Outcome {
        if super::command::is_comment(line) {
            return Outcome::ok(line.trim(), Vec::new(), Value::Null);
        }
        match parse(line) {
            Ok(cmd) => self.apply_with(cmd, on_progress),
            Err(e) => {
                let o = Outcome::error(line.trim(), e.to_string());
                self.push_log(&o);
                o
            }
        }
    }

    /// Applies a command and logs its outcome. Errors leave the session as it was (or in a
    /// consistent state: a `run` stopped by an error keeps the steps taken before it).
    pub fn apply(&mut self, cmd: Command) -> Outcome {
        self.apply_with(cmd, &mut |_| true)
    }

    /// As [`Session::apply`], with progress reports (see [`Session::apply_line_with`]).
    pub fn apply_with(
        &mut self,
        cmd: Command,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Outcome {
        let line = cmd.to_string();
        let o = match self.dispatch(cmd, on_progress) {
            Ok((lines, data)) => Outcome::ok(&line, lines, data),
            Err(Fail(msg)) => Outcome::error(&line, msg),
        };
        self.push_log(&o);
        o
    }

    /// Adds a note to the log that no command produced (for example what a front end found,
    /// or did not find, when it started), so that it is read in the explorer's own window.
    pub fn note(&mut self, title: &str, lines: Vec<String>) {
        self.push_log(&Outcome::ok(title, lines, Value::Null));
    }

    fn push_log(&mut self, o: &Outcome) {
        if self.log.len() == LOG_CAPACITY {
            self.log.pop_front();
        }
        self.log.push_back(LogEntry::from(o));
    }

    fn dispatch(
        &mut self,
        cmd: Command,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        match cmd {
            Command::LoadCheckpoint(p) => self.load_checkpoint(&p),
            Command::LoadData(p) => self.load_data(&p, on_progress),
            Command::Level(l) => {
                let r = Rollout::new(l, self.seed).map_err(Fail)?;
                self.level = l;
                self.level_explicit = true;
                self.install_rollout(r);
                Ok((
                    vec![format!("level {l}: {}", self.rollout.mission())],
                    json!({"level": l.short_name(), "mission": self.rollout.mission()}),
                ))
            }
            Command::Seed(s) => {
                let r = Rollout::new(self.level, s).map_err(Fail)?;
                self.seed = s;
                self.install_rollout(r);
                Ok((
                    vec![format!("seed {s}: {}", self.rollout.mission())],
                    json!({"seed": s, "mission": self.rollout.mission()}),
                ))
            }
            Command::Instr(t) => self.set_instruction(t),
            Command::Reset => {
                let r = Rollout::new(self.level, self.seed).map_err(Fail)?;
                self.install_rollout(r);
                Ok((
                    vec![format!(
                        "reset {} seed {}: {}",
                        self.level,
                        self.seed,
                        self.rollout.mission()
                    )],
                    json!({"level": self.level.short_name(), "seed": self.seed, "mission": self.rollout.mission()}),
                ))
            }
            Command::Step(n) => self.step(n, false, on_progress),
            Command::Run => self.step(usize::MAX, true, on_progress),
            Command::Sampler(c) => self.set_sampler(c),
            Command::Episode(t) => self.browse_episode(t),
            Command::Frame(t) => self.move_frame(t),
            Command::Show(f) => {
                if f == Focus::Episode && self.episode.is_none() {
                    return fail("no dataset episode is being browsed: `episode K` picks one");
                }
                self.focus = f;
                self.cursor = None;
                Ok((
                    vec![format!("showing the {}", f.name())],
                    json!({"focus": f}),
                ))
            }
            Command::Codebook(src) => self.codebook(src, on_progress),
            Command::Skills => Ok(self.skills()),
            Command::Recon => self.recon(),
            Command::Map => self.map(on_progress),
            Command::ExportHeatmap { path, norm } => self.export_heatmap(&path, norm, on_progress),
            Command::ExportCodebook(p) => self.export_codebook(&p, on_progress),
            Command::SaveSnapshot(p) => self.save_snapshot(&p),
            Command::Status => Ok(self.status()),
            Command::Help(t) => Ok((help_text(t.as_deref()), json!({"topic": t}))),
            Command::Quit => {
                self.quit = true;
                Ok((vec!["bye".into()], Value::Null))
            }
        }
    }

    fn install_rollout(&mut self, r: Rollout) {
        self.rollout = r;
        self.focus = Focus::Rollout;
        self.cursor = None;
        self.recon = None;
    }

    fn fresh_rollout(&mut self) -> R<()> {
        let r = Rollout::new(self.level, self.seed).map_err(Fail)?;
        self.install_rollout(r);
        Ok(())
    }

    /// The level used when none was chosen: the checkpoint's training level, else the dataset's.
    fn default_level(&self) -> Option<Level> {
        self.ckpt
            .as_ref()
            .and_then(|c| Level::from_name(&c.meta.data.level).ok())
            .or(self.data_level)
    }

    // ---- load ------------------------------------------------------------------------------

    fn load_checkpoint(&mut self, path: &Path) -> R<(Vec<String>, Value)> {
        let c = Checkpoint::open(path)?;
        if let Some(ds) = &self.data {
            c.check_dataset(ds)?;
        }
        let mut lines = vec![format!(
            "loaded {} checkpoint {} (iteration {}, {} codes, text encoder {}, trained on {})",
            c.policy.cfg.method,
            c.dir.display(),
            c.meta.iteration,
            c.policy.cfg.num_codes,
            c.meta.text_encoder.name,
            c.meta.data.level
        )];
        if let Some(SamplerSpec::Ddim { steps, .. }) = self.sampler {
            if steps > c.policy.cfg.diffusion_steps {
                lines.push(format!(
                    "note: DDIM-{steps} exceeds this model's {} diffusion steps; back to its default sampler",
                    c.policy.cfg.diffusion_steps
                ));
                self.sampler = None;
            }
        }
        self.ckpt = Some(c);
        self.invalidate_analyses();
        if !self.level_explicit {
            if let Some(l) = self.default_level() {
                self.level = l;
            }
        }
        self.fresh_rollout()?;
        self.refresh_episode_skills();
        lines.push(format!(
            "rollout: {} seed {}: {}",
            self.level,
            self.seed,
            self.rollout.mission()
        ));
        let info = self.checkpoint_info();
        Ok((
            lines,
            json!({"checkpoint": info, "level": self.level.short_name()}),
        ))
    }

    fn load_data(
        &mut self,
        path: &Path,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        on_progress(&Progress::new(format!("opening {}", path.display()), 0, 1));
        let ds = Dataset::open(path)?;
        if ds.is_empty() {
            return fail(format!("{}: the dataset has no episodes", path.display()));
        }
        // Corrupt observations are refused here, as `train` and `stats` refuse them.
        crate::model::obs::check_dataset_observations(&ds).map_err(Fail)?;
        if let Some(c) = &self.ckpt {
            c.check_dataset(&ds)?;
        }
        let level = Level::from_name(ds.level()).ok();
        let mut lines = vec![format!(
            "loaded dataset {} ({}: {} episodes, {} steps, {} distinct instructions)",
            ds.dir().display(),
            ds.level(),
            ds.len_episodes(),
            ds.len_steps(),
            ds.instructions().len()
        )];
        if level.is_none() {
            lines.push(format!(
                "note: the level {} is not one this build generates: episodes show actions and skills but no grid",
                ds.level()
            ));
        }
        if let (Some(c), Some(l)) = (&self.ckpt, level) {
            if Level::from_name(&c.meta.data.level).ok() != Some(l) {
                lines.push(format!(
                    "note: the checkpoint was trained on {}, the dataset is {}",
                    c.meta.data.level,
                    l.gym_id()
                ));
            }
        }
        self.data = Some(ds);
        self.data_level = level;
        self.episode = None;
        self.invalidate_analyses();
        if !self.level_explicit && self.ckpt.is_none() {
            if let Some(l) = level {
                self.level = l;
            }
        }
        self.fresh_rollout()?;
        let info = self.data_info();
        Ok((
            lines,
            json!({"data": info, "level": self.level.short_name()}),
        ))
    }

    fn invalidate_analyses(&mut self) {
        self.codebook = None;
        self.recon = None;
        self.map = None;
        self.data_skills = None;
    }

    // ---- instruction, sampler ----------------------------------------------------------------

    fn set_instruction(&mut self, t: Option<String>) -> R<(Vec<String>, Value)> {
        let mut lines = Vec::new();
        let mut unknown: Vec<String> = Vec::new();
        if let Some(text) = &t {
            if let Some(c) = &self.ckpt {
                let v = c.cache.get(text).map_err(|e| {
                    Fail(format!(
                        "the checkpoint's text encoder {} cannot encode {text:?}: {e}",
                        c.meta.text_encoder.name
                    ))
                })?;
                if !is_finite_vec(&v) {
                    return fail(format!(
                        "the text encoder gave a non-finite embedding for {text:?}"
                    ));
                }
            }
            if let Some(ds) = &self.data {
                let vocab: BTreeSet<String> = ds
                    .instructions()
                    .iter()
                    .flat_map(|(s, _)| crate::eval::instruction_words(s).collect::<Vec<_>>())
                    .collect();
                let mut seen = BTreeSet::new();
                for w in crate::eval::instruction_words(text) {
                    if !vocab.contains(&w) && seen.insert(w.clone()) {
                        unknown.push(w);
                    }
                }
            }
        }
        self.instruction = t.clone();
        self.fresh_rollout()?;
        match &t {
            Some(text) => {
                lines.push(format!("instruction: {text}"));
                lines.push(format!(
                    "level mission (judges success): {}",
                    self.rollout.mission()
                ));
                if !unknown.is_empty() {
                    lines.push(format!(
                        "note: not in the dataset's instructions: {} (the encoder still embeds them; the policy never saw them)",
                        unknown.join(", ")
                    ));
                }
            }
            None => lines.push(format!(
                "instruction: the level's mission: {}",
                self.rollout.mission()
            )),
        }
        Ok((
            lines,
            json!({"instruction": t, "mission": self.rollout.mission(), "unknown_words": unknown}),
        ))
    }

    fn set_sampler(&mut self, c: Option<SamplerChoice>) -> R<(Vec<String>, Value)> {
        if let Some(c) = c {
            self.sampler = match c {
                SamplerChoice::Default => None,
                SamplerChoice::Ddpm => Some(SamplerSpec::Ddpm),
                SamplerChoice::Ddim(n) => {
                    if let Some(ck) = &self.ckpt {
                        let t = ck.policy.cfg.diffusion_steps;
                        if n > t {
                            return fail(format!(
                                "DDIM with {n} steps: the model has only {t} diffusion steps (choose 1..={t})"
                            ));
                        }
                    }
                    Some(SamplerSpec::Ddim { steps: n, eta: 0.0 })
                }
            };
        }
        let name = self.sampler_name();
        Ok((vec![format!("sampler: {name}")], json!({"sampler": name})))
    }

    // ---- rollout ---------------------------------------------------------------------------

    fn step(
        &mut self,
        n: usize,
        whole: bool,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        let Some(ck) = &self.ckpt else {
            return fail("no checkpoint loaded: `load checkpoint PATH` first");
        };
        if let Some(o) = self.rollout.outcome {
            return fail(format!(
                "the episode has ended ({} after {} steps): `reset` starts it again",
                o.name(),
                self.rollout.steps.len()
            ));
        }
        if self.rollout.text.is_none() {
            let text = self.conditioning_text().to_string();
            let v = ck.cache.get(&text)?;
            if v.len() != ck.policy.cfg.text_dim {
                return fail(format!(
                    "the text encoder gave {} values, the model takes {}",
                    v.len(),
                    ck.policy.cfg.text_dim
                ));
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
                Err(Fail(e)) => {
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
            return fail(format!(
                "step {}: {e} (the {} steps before it are kept)",
                self.rollout.steps.len() + 1,
                self.rollout.steps.len() - first
            ));
        }
        let taken = &self.rollout.steps[first..];
        let mut lines = Vec::new();
        if taken.len() <= STEP_LINES && !whole {
            for (i, s) in taken.iter().enumerate() {
                lines.push(format!(
                    "step {:>3}: {:<7}{}",
                    first + i + 1,
                    s.action.name(),
                    s.skill.map(|k| format!("  skill {k}")).unwrap_or_default()
                ));
            }
        } else {
            let runs = skill_runs(&taken.iter().map(|s| s.skill).collect::<Vec<_>>());
            let seq: Vec<String> = runs.iter().map(|r| r.skill.to_string()).collect();
            lines.push(format!(
                "{} {} steps (now at step {}){}",
                if whole { "ran" } else { "took" },
                taken.len(),
                self.rollout.steps.len(),
                if seq.is_empty() {
                    String::new()
                } else {
                    format!(": skills {}", abbreviate(&seq, 16, " → "))
                }
            ));
        }
        if stopped {
            lines.push("stopped early (cancelled)".into());
        }
        lines.push(self.status_line());
        let outcome = self.rollout.outcome;
        Ok((
            lines,
            json!({
                "taken": taken.len(),
                "step": self.rollout.steps.len(),
                "actions": taken.iter().map(|s| s.action.name()).collect::<Vec<_>>(),
                "skills": taken.iter().map(|s| s.skill).collect::<Vec<_>>(),
                "status": EpisodeOutcome::name_of(outcome),
                "success": outcome == Some(EpisodeOutcome::Success),
                "reward": self.rollout.reward,
                "cancelled": stopped,
            }),
        ))
    }

    fn status_line(&self) -> String {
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

    // ---- episodes and frames -----------------------------------------------------------------

    fn browse_episode(&mut self, t: EpisodeTarget) -> R<(Vec<String>, Value)> {
        let Some(ds) = &self.data else {
            return fail("no dataset loaded: `load data PATH` first");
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
            return fail(format!(
                "episode {k} is out of range: the dataset has {n} episodes (0..={})",
                n - 1
            ));
        };
        let mut actions = Vec::with_capacity(ep.len());
        for (i, &a) in ep.actions.iter().enumerate() {
            actions.push(Action::from_index(a).ok_or_else(|| {
                Fail(format!(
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
        let mut lines = vec![format!(
            "episode {k} of {n}: seed {}, {} steps, {}: {}",
            b.seed,
            b.actions.len(),
            if b.success {
                "success"
            } else {
                "not successful"
            },
            b.instruction
        )];
        let names: Vec<String> = b.actions.iter().map(|a| a.name().to_string()).collect();
        lines.push(format!("actions: {}", abbreviate(&names, 24, " ")));
        if let Some(s) = &b.skills {
            let runs = skill_runs(&s.iter().map(|&k| Some(k)).collect::<Vec<_>>());
            let seq: Vec<String> = runs
                .iter()
                .map(|r| format!("{}×{}", r.skill, r.len))
                .collect();
            lines.push(format!("skills: {}", abbreviate(&seq, 16, " ")));
        }
        match &b.replay {
            None => lines.push("no grid: the dataset's level cannot be generated here".into()),
            Some(r) => {
                if let Some(d) = r.diverged_at {
                    lines.push(format!("warning: re-simulating from the seed differs from the recorded observations from step {d} on; later frames are approximate"));
                }
            }
        }
        let data = json!({
            "episode": k,
            "seed": b.seed,
            "instruction": b.instruction,
            "success": b.success,
            "steps": b.actions.len(),
            "actions": names,
            "skills": b.skills,
            "diverged_at": b.replay.as_ref().and_then(|r| r.diverged_at),
        });
        self.episode = Some(b);
        self.focus = Focus::Episode;
        self.cursor = Some(0);
        Ok((lines, data))
    }

    /// Recomputes the browsed episode's skills after a checkpoint change.
    fn refresh_episode_skills(&mut self) {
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

    fn move_frame(&mut self, t: FrameTarget) -> R<(Vec<String>, Value)> {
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
                return fail(format!(
                    "frame {n} does not exist: the {} has frames 0..={last}",
                    self.focus.name()
                ));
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
        Ok((
            vec![format!(
                "{} frame {i} of {last}{}{}",
                self.focus.name(),
                action
                    .map(|a| format!(": next action {a}"))
                    .unwrap_or_default(),
                skill.map(|k| format!(", skill {k}")).unwrap_or_default()
            )],
            json!({"focus": self.focus, "frame": i, "last": last, "action": action, "skill": skill}),
        ))
    }

    fn skills(&self) -> (Vec<String>, Value) {
        let per_step = self.focused_skills();
        let runs = skill_runs(&per_step);
        let source = self.source_name();
        let mut lines = Vec::new();
        if per_step.is_empty() {
            lines.push(format!("the {source} has no steps yet"));
        } else if runs.is_empty() {
            lines.push(format!(
                "the {source} has no skills (no checkpoint, or a method without skills)"
            ));
        } else {
            lines.push(format!(
                "{source}: {} steps, {} skill runs, {} distinct skills",
                per_step.len(),
                runs.len(),
                runs.iter().map(|r| r.skill).collect::<BTreeSet<_>>().len()
            ));
            for r in runs.iter().take(40) {
                lines.push(format!(
                    "  skill {:>3}  steps {:>4}..{:<4} ({} steps)",
                    r.skill,
                    r.start,
                    r.start + r.len - 1,
                    r.len
                ));
            }
            if runs.len() > 40 {
                lines.push(format!("  ... {} more runs", runs.len() - 40));
            }
        }
        (
            lines,
            json!({"source": source, "per_step": per_step, "runs": runs}),
        )
    }

    fn source_name(&self) -> String {
        match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => format!("episode {}", e.index),
            _ => "rollout".to_string(),
        }
    }

    // ---- analyses --------------------------------------------------------------------------

    fn skill_checkpoint(&self, what: &str) -> R<&Checkpoint> {
        let Some(c) = &self.ckpt else {
            return fail(format!(
                "{what} needs a checkpoint: `load checkpoint PATH` first"
            ));
        };
        if !c.policy.cfg.method.uses_skills() {
            return fail(format!(
                "{what} needs skills, but a {} checkpoint has none",
                c.policy.cfg.method
            ));
        }
        Ok(c)
    }

    /// The skill in force at every step of every dataset episode (cached).
    fn dataset_skills(
        &mut self,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<Arc<Vec<Vec<SkillId>>>> {
        if let Some(s) = &self.data_skills {
            return Ok(s.clone());
        }
        let c = self.skill_checkpoint("counting the dataset's skills")?;
        let Some(ds) = &self.data else {
            return fail("no dataset loaded: `load data PATH` first");
        };
        let instrs: Vec<&str> = ds.iter().map(|e| e.instruction).collect();
        let idx = c.cache.intern(&instrs)?;
        let n = ds.len_episodes();
        let mut out = Vec::with_capacity(n);
        for (i, ep) in ds.iter().enumerate() {
            let emb = c
                .cache
                .embedding(idx[i])
                .ok_or_else(|| Fail("embedding cache lost an entry".into()))?;
            out.push(episode_skill_ids(c, &ep, &emb)?);
            if (i % 16 == 15 || i + 1 == n)
                && !on_progress(&Progress::new(
                    "skills of the dataset's episodes",
                    i as u64 + 1,
                    n as u64,
                ))
            {
                return fail("cancelled");
            }
        }
        let out = Arc::new(out);
        self.data_skills = Some(out.clone());
        Ok(out)
    }

    fn codebook(
        &mut self,
        src: Option<CodeSource>,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        let src = src.unwrap_or(if self.data.is_some() {
            CodeSource::Data
        } else {
            CodeSource::Rollout
        });
        let m = self.skill_checkpoint("codebook")?.policy.cfg.num_codes;
        let counts = match src {
            CodeSource::Data => {
                let all = self.dataset_skills(on_progress)?;
                let mut c = vec![0u64; m];
                for ep in all.iter() {
                    for (a, b) in c.iter_mut().zip(count_codes(ep, m)) {
                        *a += b;
                    }
                }
                c
            }
            CodeSource::Rollout => {
                let s: Vec<SkillId> = self
                    .rollout
                    .steps
                    .iter()
                    .filter_map(|s| s.skill.map(SkillId))
                    .collect();
                if s.is_empty() {
                    return fail("the rollout has no steps yet: `step` or `run` first (or `codebook data` with a dataset loaded)");
                }
                count_codes(&s, m)
            }
        };
        let stats = codebook_stats(&counts);
        let mut lines = vec![format!(
            "codebook ({}): {} of {} codes used, perplexity {:.2}, top code {} carries {:.0}%",
            match src {
                CodeSource::Data => format!("{} dataset steps", stats.total),
                CodeSource::Rollout => format!("{} rollout steps", stats.total),
            },
            stats.used,
            m,
            stats.perplexity,
            stats.top_code.map_or("-".into(), |c| c.to_string()),
            stats.top_share * 100.0
        )];
        if !stats.dead.is_empty() {
            let dead: Vec<String> = stats.dead.iter().map(|d| d.to_string()).collect();
            lines.push(format!("dead codes: {}", abbreviate(&dead, 30, " ")));
        }
        lines.push(format!(
            "verdict: {}{}",
            if stats.collapsed { "COLLAPSED: " } else { "" },
            stats.verdict
        ));
        let data = json!({"source": src, "stats": stats});
        self.codebook = Some(CodebookReport { source: src, stats });
        Ok((lines, data))
    }

    fn recon(&mut self) -> R<(Vec<String>, Value)> {
        let c = self.skill_checkpoint("recon")?;
        if !c.policy.cfg.method.uses_decoder() {
            return fail(format!(
                "recon needs a skill decoder, but a {} checkpoint has none",
                c.policy.cfg.method
            ));
        }
        let (source, per_step, target) = match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => (
                format!("episode {}", e.index),
                e.skills.clone().unwrap_or_default(),
                e.instruction.clone(),
            ),
            _ => (
                "rollout".to_string(),
                self.rollout.steps.iter().filter_map(|s| s.skill).collect(),
                self.conditioning_text().to_string(),
            ),
        };
        if per_step.is_empty() {
            return fail(format!(
                "the {source} has no skills yet: `step` or `run` first"
            ));
        }
        let sequence: Vec<u32> = skill_runs(&per_step.iter().map(|&k| Some(k)).collect::<Vec<_>>())
            .iter()
            .map(|r| r.skill)
            .collect();
        let k = c.policy.cfg.recon_options;
        let decoded: Vec<u32> = sequence.iter().take(k).copied().collect();
        let ids: Vec<SkillId> = sequence.iter().map(|&s| SkillId(s)).collect();
        let rec = c.policy.reconstruct(&[ids])?;
        let rec: Vec<f32> = rec.flatten_all()?.to_vec1::<f32>()?;
        let emb = c.cache.get(&target)?;
        if rec.len() != emb.len() {
            return fail(format!(
                "the decoder gives {} values but the text encoder {}",
                rec.len(),
                emb.len()
            ));
        }
        let mse = rec
            .iter()
            .zip(emb.iter())
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / rec.len().max(1) as f64;
        let cos = cosine(&rec, &emb) as f64;
        let mut nearest = Vec::new();
        let mut rank = None;
        let mut candidates = 0;
        if let Some(ds) = &self.data {
            let mut texts: Vec<String> = ds
                .instructions()
                .iter()
                .map(|(s, _)| s.to_string())
                .collect();
            if !texts.contains(&target) {
                texts.push(target.clone());
            }
            let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
            let idx = c.cache.intern(&refs)?;
            let mut scored: Vec<(String, f64)> = texts
                .iter()
                .zip(&idx)
                .filter_map(|(t, &i)| {
                    c.cache
                        .embedding(i)
                        .map(|e| (t.clone(), cosine(&rec, &e) as f64))
                })
                .collect();
            scored.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
            candidates = scored.len();
            let own = scored.iter().find(|(t, _)| *t == target).map(|(_, s)| *s);
            rank = own.map(|s| scored.iter().filter(|(_, x)| *x > s).count());
            nearest = scored.into_iter().take(NEAREST).collect();
        }
        let mut lines = vec![
            format!(
                "recon of the {source}'s skills {} (decoder reads the first {k}: {})",
                abbreviate(
                    &sequence.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
                    12,
                    " → "
                ),
                decoded
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(" → ")
            ),
            format!("vs {target:?}: MSE {mse:.5}, cosine {cos:.3}"),
        ];
        if let Some(r) = rank {
            lines.push(format!(
                "rank of the instruction: {} of {candidates} (1 = nearest)",
                r + 1
            ));
        }
        if !nearest.is_empty() {
            lines.push("nearest dataset instructions:".into());
            for (t, s) in &nearest {
                lines.push(format!(
                    "  {s:.3}  {t}{}",
                    if *t == target { "  ◀" } else { "" }
                ));
            }
        } else {
            lines.push("(load data to list the nearest dataset instructions)".into());
        }
        let report = ReconReport {
            source,
            sequence,
            decoded,
            target,
            mse,
            cosine: cos,
            nearest,
            rank,
            candidates,
        };
        let data = serde_json::to_value(&report)?;
        self.recon = Some(report);
        Ok((lines, data))
    }

    fn ensure_map(&mut self, on_progress: &mut dyn FnMut(&Progress) -> bool) -> R<()> {
        if self.map.is_some() {
            return Ok(());
        }
        let m = self.skill_checkpoint("map")?.policy.cfg.num_codes;
        if self.data.is_none() {
            return fail("map needs a dataset: `load data PATH` first");
        }
        let skills = self.dataset_skills(on_progress)?;
        let ds = self.data.as_ref().expect("checked");
        let stop = StopWords::for_level(ds.level());
        let map = SkillWordMap::build(
            ds.iter()
                .zip(skills.iter())
                .map(|(e, s)| (e.instruction, s.as_slice())),
            m,
            &stop,
        );
        let mi_bits = map.mutual_information_bits();
        self.map = Some(MapReport {
            map,
            mi_bits,
            episodes: ds.len_episodes(),
            stop_words: stop.words().map(str::to_string).collect(),
        });
        Ok(())
    }

    fn map(&mut self, on_progress: &mut dyn FnMut(&Progress) -> bool) -> R<(Vec<String>, Value)> {
        self.ensure_map(on_progress)?;
        let r = self.map.as_ref().expect("just built");
        let mut lines = vec![format!(
            "skill-word map over {} episodes: {} codes × {} words, MI(code; word) = {:.3} bits (stop words: {})",
            r.episodes,
            r.map.num_codes,
            r.map.words.len(),
            r.mi_bits,
            r.stop_words.join(", ")
        )];
        let mut tops = Vec::new();
        for code in 0..r.map.num_codes {
            let top = r.map.top_words(code, 4);
            if top.is_empty() {
                continue;
            }
            let sel: u64 = r.map.counts[code].iter().sum();
            lines.push(format!(
                "  z{code:<3} {}",
                top.iter()
                    .map(|(w, p)| format!("{w} {:.0}%", p * 100.0))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
            tops.push(json!({"code": code, "count": sel, "top": top}));
        }
        Ok((
            lines,
            json!({"episodes": r.episodes, "mi_bits": r.mi_bits, "words": r.map.words, "codes": tops}),
        ))
    }

    fn export_heatmap(
        &mut self,
        path: &Path,
        norm: MapNorm,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        check_png_path(path)?;
        self.ensure_map(on_progress)?;
        let r = self.map.as_ref().expect("just built");
        if r.map.words.is_empty() {
            return fail("the skill-word map is empty (no words outside the stop words)");
        }
        let method = self
            .ckpt
            .as_ref()
            .map_or("?".into(), |c| c.policy.cfg.method.to_string());
        let level = self
            .data
            .as_ref()
            .map_or("?".into(), |d| d.level().to_string());
        let title = format!(
            "{method} · {level} · skill-word map ({})\nMI {:.3} bits over {} episodes",
            norm.name(),
            r.mi_bits,
            r.episodes
        );
        let h = crate::report::Heatmap::of_map(title, &r.map, norm);
        crate::report::heatmap_png(path, &h)?;
        Ok((
            vec![format!(
                "wrote {} ({} codes × {} words, {})",
                path.display(),
                h.rows.len(),
                h.cols.len(),
                norm.name()
            )],
            json!({"path": path.display().to_string(), "norm": norm, "codes": h.rows.len(), "words": h.cols.len()}),
        ))
    }

    fn export_codebook(
        &mut self,
        path: &Path,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        check_png_path(path)?;
        if self.codebook.is_none() {
            self.codebook(None, on_progress)?;
        }
        let r = self.codebook.as_ref().expect("just computed");
        let method = self
            .ckpt
            .as_ref()
            .map_or("?".into(), |c| c.policy.cfg.method.to_string());
        let chart = crate::report::CodebookChart {
            title: format!("{method} · codebook usage ({})", r.source.name()),
            counts: r.stats.counts.clone(),
            perplexity: Some(r.stats.perplexity),
            verdict: Some(r.stats.verdict.clone()),
        };
        crate::report::codebook_png(path, &chart)?;
        Ok((
            vec![format!(
                "wrote {} ({} codes, {} used)",
                path.display(),
                r.stats.counts.len(),
                r.stats.used
            )],
            json!({"path": path.display().to_string(), "source": r.source, "used": r.stats.used}),
        ))
    }

    fn save_snapshot(&mut self, path: &Path) -> R<(Vec<String>, Value)> {
        let name = path.to_string_lossy();
        if !(name.ends_with(".jsonl") || name.ends_with(".jsonl.gz")) {
            return fail(format!(
                "{}: a snapshot file name must end in .jsonl or .jsonl.gz",
                path.display()
            ));
        }
        let r = &self.rollout;
        let rec = crate::env::babyai::record::record_env(
            r.start.clone(),
            r.level.gym_id(),
            r.level.python_class(),
            r.seed,
            Some(r.rejected),
            false,
        );
        crate::env::babyai::snapshot::write_records(path, std::slice::from_ref(&rec))
            .map_err(|e| Fail(format!("cannot write {}: {e}", path.display())))?;
        Ok((
            vec![format!(
                "wrote {}: {} seed {} ({}; our bot: {} in {} steps)",
                path.display(),
                r.level,
                r.seed,
                rec.mission,
                rec.outcome,
                rec.num_steps
            )],
            json!({"path": path.display().to_string(), "level": r.level.gym_id(), "seed": r.seed, "mission": rec.mission, "bot_outcome": rec.outcome}),
        ))
    }

    fn status(&self) -> (Vec<String>, Value) {
        let mut lines = Vec::new();
        match self.checkpoint_info() {
            Some(c) => lines.push(format!(
                "checkpoint: {} ({}, iteration {}, {} codes, encoder {})",
                c.path, c.method, c.iteration, c.num_codes, c.encoder
            )),
            None => lines.push("checkpoint: none (`load checkpoint PATH`)".into()),
        }
        match self.data_info() {
            Some(d) => lines.push(format!(
                "data: {} ({}, {} episodes)",
                d.path, d.level, d.episodes
            )),
            None => lines.push("data: none (`load data PATH`)".into()),
        }
        lines.push(format!(
            "level {} seed {} · sampler {}",
            self.level,
            self.seed,
            self.sampler_name()
        ));
        lines.push(format!("mission: {}", self.rollout.mission()));
        lines.push(format!(
            "instruction: {}",
            self.instruction.as_deref().unwrap_or("(the mission)")
        ));
        lines.push(self.status_line());
        (
            lines,
            json!({
                "checkpoint": self.checkpoint_info(),
                "data": self.data_info(),
                "level": self.level.short_name(),
                "seed": self.seed,
                "sampler": self.sampler_name(),
                "mission": self.rollout.mission(),
                "instruction": self.instruction,
                "steps": self.rollout.steps.len(),
                "status": EpisodeOutcome::name_of(self.rollout.outcome),
                "reward": self.rollout.reward,
            }),
        )
    }
}

/// `a b c ... z` with at most `max` items shown.
fn abbreviate(items: &[String], max: usize, sep: &str) -> String {
    if items.len() <= max {
        return items.join(sep);
    }
    let head = &items[..max / 2];
    let tail = &items[items.len() - max / 2..];
    format!(
        "{}{sep}…({} more)…{sep}{}",
        head.join(sep),
        items.len() - head.len() - tail.len(),
        tail.join(sep)
    )
}

fn check_png_path(path: &Path) -> R<()> {
    let ok = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !ok {
        return fail(format!(
            "{}: the file name must end in .png",
            path.display()
        ));
    }
    Ok(())
}

/// One policy step of a rollout: [`crate::eval::step_batch`] on a batch of one, with the
/// rollout's own noise generator.
pub(crate) fn step_once(c: &Checkpoint, r: &mut Rollout, sampler: &SamplerSpec) -> R<StepRecord> {
    let text = r
        .text
        .clone()
        .ok_or_else(|| Fail("no instruction embedding".into()))?;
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
        .ok_or_else(|| Fail("the policy stepped no episode".into()))?;
    Ok(r.record(step))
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
