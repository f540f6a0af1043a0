//! The explorer's state ([`Session`]), what front ends read of it, and its one `apply`, which
//! dispatches each [`Command`] to its handler: loading in `load.rs`, stepping the rollout in
//! `play.rs`, browsing in `browse.rs`, the analyses in `analysis.rs`, files and `status` in
//! `export.rs`.

use super::code::CodeUsage;
use super::command::{CodeSource, Command, Focus};
use super::compare::CompareReport;
use super::embedding::EmbeddingReport;
use super::error::{Result as R, SessionError};
use super::parse::Input;
use super::recon::ReconReport;
use super::reports::{HelpReport, LevelReport, QuitReport, ResetReport, SeedReport, ShowReport};
use super::rollout::{ser_state, Replay, Rollout, StepRecord};
use super::spec::help_text;
use super::view::{skill_runs, FrameView, SkillRun};
use super::{LogEntry, Outcome, Progress};
use crate::checkpoint::Checkpoint;
use crate::data::Dataset;
use crate::env::babyai::Level;
use crate::env::grid::Action;
use crate::eval::{CodebookStats, Outcome as EpisodeOutcome, SkillWordMap};
use crate::model::{SamplerSpec, SkillId};
use serde::Serialize;
use serde_json::Value;
use std::collections::VecDeque;
use std::sync::Arc;

/// Log entries kept.
const LOG_CAPACITY: usize = 500;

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
    /// Written as the gym id.
    pub trained_on: Level,
    pub obs: String,
    pub diffusion_steps: usize,
}

/// What a front end shows about the loaded dataset.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DataInfo {
    pub path: String,
    /// Written as the gym id.
    pub level: Level,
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
    /// The agent's cell at every frame of the focused sequence (the GUI lights a code's cells);
    /// not serialised, so transcripts are unchanged.
    #[serde(skip)]
    pub trail: Vec<(i32, i32)>,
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
    /// The last `code N` report (until the next `load`).
    pub code: Option<CodeUsage>,
    /// The last `embedding` (until the next `load`); not serialised, so transcripts are
    /// unchanged.
    #[serde(skip)]
    pub embedding: Option<EmbeddingReport>,
    /// The last `compare PATH` (until the next `load`); not serialised.
    #[serde(skip)]
    pub compare: Option<CompareReport>,
    /// A Decision Transformer's context window at the shown frame (`None` for the diffusion
    /// presets); not serialised, so transcripts are unchanged.
    #[serde(skip)]
    pub context: Option<super::context::ContextReport>,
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
    pub(super) ckpt: Option<Checkpoint>,
    pub(super) data: Option<Dataset>,
    pub(super) data_level: Option<Level>,
    pub(super) level: Level,
    pub(super) level_explicit: bool,
    pub(super) seed: u64,
    pub(super) instruction: Option<String>,
    pub(super) sampler: Option<SamplerSpec>,
    pub(super) rollout: Rollout,
    pub(super) episode: Option<EpisodeBrowse>,
    pub(super) focus: Focus,
    /// Frame shown; `None` follows the newest rollout step.
    pub(super) cursor: Option<usize>,
    pub(super) codebook: Option<CodebookReport>,
    pub(super) recon: Option<ReconReport>,
    pub(super) map: Option<MapReport>,
    /// The last `code N` report.
    pub(super) code: Option<CodeUsage>,
    /// Per-step skills of every dataset episode (checkpoint + data), computed once.
    pub(super) data_skills: Option<Arc<Vec<Vec<SkillId>>>>,
    /// The last `embedding`.
    pub(super) embedding: Option<EmbeddingReport>,
    /// The last `compare PATH`.
    pub(super) compare: Option<CompareReport>,
    pub(super) log: VecDeque<LogEntry>,
    pub(super) quit: bool,
}

impl Default for Session {
    fn default() -> Self {
        Self::new()
    }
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
            code: None,
            data_skills: None,
            embedding: None,
            compare: None,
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
        match &self.ckpt {
            Some(c) => crate::eval::sampler::action_choice_name(&c.policy.cfg, &self.sampler()),
            None => crate::eval::sampler_name(&self.sampler(), 50),
        }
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
                trained_on: c.meta.data.level,
                obs: c.features.name(),
                diffusion_steps: cfg.diffusion_steps,
            }
        })
    }

    pub fn data_info(&self) -> Option<DataInfo> {
        self.data.as_ref().map(|d| DataInfo {
            path: d.dir().display().to_string(),
            level: d.level(),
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

    /// The agent's cell at every frame of the focused sequence (empty for an episode whose
    /// level cannot be generated here).
    pub fn trail(&self) -> Vec<(i32, i32)> {
        let (start, actions): (_, Vec<_>) = match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => match &e.replay {
                Some(r) => (r.start.clone(), r.actions.clone()),
                None => return Vec::new(),
            },
            _ => (
                self.rollout.start.clone(),
                self.rollout.steps.iter().map(|s| s.action).collect(),
            ),
        };
        let mut env = start;
        let at = |w: &crate::env::grid::MiniGrid| (w.agent_pos.x, w.agent_pos.y);
        let mut out = vec![at(&env.world)];
        for a in actions {
            env.step(a);
            out.push(at(&env.world));
        }
        out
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
            trail: self.trail(),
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
            code: self.code.clone(),
            embedding: self.embedding.clone(),
            compare: self.compare.clone(),
            context: self.context_window(),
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
        self.apply_input_with(Input::read(line), on_progress)
    }

    /// Applies a line parsed at the edge ([`Input::read`]): a command as [`Session::apply`]
    /// does, a comment as an empty ok outcome (not logged), a line that did not parse as an
    /// error outcome (logged).
    pub fn apply_input(&mut self, input: Input) -> Outcome {
        self.apply_input_with(input, &mut |_| true)
    }

    /// As [`Session::apply_input`], with progress reports (see [`Session::apply_line_with`]).
    pub fn apply_input_with(
        &mut self,
        input: Input,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Outcome {
        match input {
            Input::Command(cmd) => self.apply_with(cmd, on_progress),
            Input::Comment(line) => Outcome::ok(&line, Vec::new(), Value::Null),
            Input::Invalid { line, error } => {
                let o = Outcome::error(&line, error.to_string());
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
            Err(e) => Outcome::error(&line, e.to_string()),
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
        // A kept `recon` follows the frame, episode or rollout shown (see `recon.rs`).
        let moves = matches!(
            cmd,
            Command::Step(_)
                | Command::Run
                | Command::Episode(_)
                | Command::Frame(_)
                | Command::Show(_)
        );
        let follow = self.recon.as_ref().filter(|_| moves).map(|r| r.scope);
        let out = self.dispatch_command(cmd, on_progress);
        self.follow_recon(follow);
        out
    }

    fn dispatch_command(
        &mut self,
        cmd: Command,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<(Vec<String>, Value)> {
        match cmd {
            Command::LoadCheckpoint(p) => report(&self.load_checkpoint(&p)?),
            Command::LoadData(p) => report(&self.load_data(&p, on_progress)?),
            Command::Level(l) => {
                let r = Rollout::new(l, self.seed).map_err(SessionError::Level)?;
                self.level = l;
                self.level_explicit = true;
                self.install_rollout(r);
                report(&LevelReport {
                    level: l.short_name(),
                    mission: self.rollout.mission().to_string(),
                })
            }
            Command::Seed(s) => {
                let r = Rollout::new(self.level, s).map_err(SessionError::Level)?;
                self.seed = s;
                self.install_rollout(r);
                report(&SeedReport {
                    seed: s,
                    mission: self.rollout.mission().to_string(),
                })
            }
            Command::Instr(t) => report(&self.set_instruction(t)?),
            Command::Reset => {
                let r = Rollout::new(self.level, self.seed).map_err(SessionError::Level)?;
                self.install_rollout(r);
                report(&ResetReport {
                    level: self.level.short_name(),
                    seed: self.seed,
                    mission: self.rollout.mission().to_string(),
                })
            }
            Command::Step(n) => report(&self.step(n, false, on_progress)?),
            Command::Run => report(&self.step(usize::MAX, true, on_progress)?),
            Command::Sampler(c) => report(&self.set_sampler(c)?),
            Command::Episode(t) => report(&self.browse_episode(t)?),
            Command::Frame(t) => report(&self.move_frame(t)?),
            Command::Show(f) => {
                if f == Focus::Episode && self.episode.is_none() {
                    return Err(SessionError::NoEpisode);
                }
                self.focus = f;
                self.cursor = None;
                report(&ShowReport { focus: f })
            }
            Command::Codebook(src) => report(&self.codebook(src, on_progress)?),
            Command::Skills => report(&self.skills()),
            Command::Recon(scope) => report(&self.recon(scope)?),
            Command::Map => report(&self.map(on_progress)?),
            Command::Code(n) => report(&self.code(n, on_progress)?),
            Command::ExportHeatmap { path, norm } => {
                report(&self.export_heatmap(&path, norm, on_progress)?)
            }
            Command::ExportCodebook(p) => report(&self.export_codebook(&p, on_progress)?),
            Command::Embedding(n) => report(&self.embedding(n)?),
            Command::Context => report(&self.context()?),
            Command::ExportEmbedding(p) => report(&self.export_embedding(&p)?),
            Command::Compare(p) => report(&self.compare(&p)?),
            Command::ExportCompare(p) => report(&self.export_compare(&p)?),
            Command::SaveSnapshot(p) => report(&self.save_snapshot(&p)?),
            Command::Status => report(&self.status()),
            Command::Help(t) => report(&HelpReport {
                lines: help_text(t.as_deref()),
                topic: t,
            }),
            Command::Quit => {
                self.quit = true;
                report(&QuitReport)
            }
        }
    }

    pub(super) fn install_rollout(&mut self, r: Rollout) {
        self.rollout = r;
        self.focus = Focus::Rollout;
        self.cursor = None;
        self.recon = None;
    }

    pub(super) fn fresh_rollout(&mut self) -> R<()> {
        let r = Rollout::new(self.level, self.seed).map_err(SessionError::Level)?;
        self.install_rollout(r);
        Ok(())
    }

    /// The level used when none was chosen: the checkpoint's training level, else the dataset's.
    pub(super) fn default_level(&self) -> Option<Level> {
        self.ckpt
            .as_ref()
            .map(|c| c.meta.data.level)
            .or(self.data_level)
    }
}

/// A typed report's outcome: its lines from `Display`, its data from `Serialize`, so that the
/// two cannot drift.
pub(super) fn report<T: Serialize + std::fmt::Display>(r: &T) -> R<(Vec<String>, Value)> {
    let lines = r.to_string().lines().map(str::to_string).collect();
    Ok((lines, serde_json::to_value(r)?))
}

/// `a b c ... z` with at most `max` items shown.
pub(super) fn abbreviate(items: &[String], max: usize, sep: &str) -> String {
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
