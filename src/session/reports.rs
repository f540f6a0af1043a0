//! What the handlers return: one typed report per command, each both `Serialize` (an outcome's
//! `data`) and `Display` (its lines), so that the JSON and the text are written from the same
//! values and cannot drift. Fields marked `#[serde(skip)]` only shape the text. (The reports a
//! front end also keeps, [`super::CodebookReport`], [`super::ReconReport`] and
//! [`super::CodeUsage`], live beside their handlers.)

use super::command::Focus;
use super::state::{abbreviate, CheckpointInfo, DataInfo};
use super::view::{skill_runs, SkillRun};
use crate::eval::MapNorm;
use serde::Serialize;
use std::collections::BTreeSet;
use std::fmt;

/// `step N` lists every step up to this many.
const STEP_LINES: usize = 12;
/// Skill runs `skills` lists.
const RUN_LINES: usize = 40;

/// `level NAME`.
#[derive(Debug, Serialize)]
pub struct LevelReport {
    pub level: &'static str,
    pub mission: String,
}

impl fmt::Display for LevelReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "level {}: {}", self.level, self.mission)
    }
}

/// `seed N`.
#[derive(Debug, Serialize)]
pub struct SeedReport {
    pub seed: u64,
    pub mission: String,
}

impl fmt::Display for SeedReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "seed {}: {}", self.seed, self.mission)
    }
}

/// `reset`.
#[derive(Debug, Serialize)]
pub struct ResetReport {
    pub level: &'static str,
    pub seed: u64,
    pub mission: String,
}

impl fmt::Display for ResetReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "reset {} seed {}: {}",
            self.level, self.seed, self.mission
        )
    }
}

/// `show rollout | episode`.
#[derive(Debug, Serialize)]
pub struct ShowReport {
    pub focus: Focus,
}

impl fmt::Display for ShowReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "showing the {}", self.focus.name())
    }
}

/// `help [COMMAND]`.
#[derive(Debug, Serialize)]
pub struct HelpReport {
    pub topic: Option<String>,
    #[serde(skip)]
    pub lines: Vec<String>,
}

impl fmt::Display for HelpReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.lines.join("\n"))
    }
}

/// `quit` (no data: `null`).
#[derive(Debug, Serialize)]
pub struct QuitReport;

impl fmt::Display for QuitReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("bye")
    }
}

/// `sampler [...]`: the sampler in use.
#[derive(Debug, Serialize)]
pub struct SamplerReport {
    pub sampler: String,
}

impl fmt::Display for SamplerReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "sampler: {}", self.sampler)
    }
}

/// `instr ["TEXT"]`.
#[derive(Debug, Serialize)]
pub struct InstrReport {
    pub instruction: Option<String>,
    pub mission: String,
    /// Words of the instruction not in the dataset's instructions.
    pub unknown_words: Vec<String>,
}

impl fmt::Display for InstrReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.instruction {
            Some(text) => {
                writeln!(f, "instruction: {text}")?;
                write!(f, "level mission (judges success): {}", self.mission)?;
                if !self.unknown_words.is_empty() {
                    write!(
                        f,
                        "\nnote: not in the dataset's instructions: {} (the encoder still embeds them; the policy never saw them)",
                        self.unknown_words.join(", ")
                    )?;
                }
                Ok(())
            }
            None => write!(f, "instruction: the level's mission: {}", self.mission),
        }
    }
}

/// `load checkpoint PATH`.
#[derive(Debug, Serialize)]
pub struct LoadCheckpointReport {
    pub checkpoint: Option<CheckpointInfo>,
    pub level: &'static str,
    /// Why the chosen sampler was dropped, if it was.
    #[serde(skip)]
    pub sampler_note: Option<String>,
    #[serde(skip)]
    pub seed: u64,
    #[serde(skip)]
    pub mission: String,
}

impl fmt::Display for LoadCheckpointReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(c) = &self.checkpoint {
            writeln!(
                f,
                "loaded {} checkpoint {} (iteration {}, {} codes, text encoder {}, trained on {})",
                c.method,
                c.path,
                c.iteration,
                c.num_codes,
                c.encoder,
                c.trained_on.gym_id()
            )?;
        }
        if let Some(n) = &self.sampler_note {
            writeln!(f, "{n}")?;
        }
        write!(
            f,
            "rollout: {} seed {}: {}",
            self.level, self.seed, self.mission
        )
    }
}

/// `load data PATH`.
#[derive(Debug, Serialize)]
pub struct LoadDataReport {
    pub data: Option<DataInfo>,
    pub level: &'static str,
    /// What the explorer cannot do with this dataset, or how it differs from the checkpoint.
    #[serde(skip)]
    pub notes: Vec<String>,
}

impl fmt::Display for LoadDataReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(d) = &self.data {
            write!(
                f,
                "loaded dataset {} ({}: {} episodes, {} steps, {} distinct instructions)",
                d.path,
                d.level.gym_id(),
                d.episodes,
                d.steps,
                d.instructions
            )?;
        }
        for n in &self.notes {
            write!(f, "\n{n}")?;
        }
        Ok(())
    }
}

/// `step N` and `run`.
#[derive(Debug, Serialize)]
pub struct StepReport {
    /// Steps taken by this command.
    pub taken: usize,
    /// Steps of the rollout now.
    pub step: usize,
    pub actions: Vec<&'static str>,
    pub skills: Vec<Option<u32>>,
    pub status: &'static str,
    pub success: bool,
    pub reward: f64,
    pub cancelled: bool,
    /// `run` (a summary line) rather than `step N` (a line per step, up to 12).
    #[serde(skip)]
    pub whole: bool,
    /// The rollout's state in words.
    #[serde(skip)]
    pub status_line: String,
}

impl fmt::Display for StepReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let first = self.step - self.taken;
        if self.taken <= STEP_LINES && !self.whole {
            for (i, (a, s)) in self.actions.iter().zip(&self.skills).enumerate() {
                writeln!(
                    f,
                    "step {:>3}: {:<7}{}",
                    first + i + 1,
                    a,
                    s.map(|k| format!("  skill {k}")).unwrap_or_default()
                )?;
            }
        } else {
            let runs = skill_runs(&self.skills);
            let seq: Vec<String> = runs.iter().map(|r| r.skill.to_string()).collect();
            writeln!(
                f,
                "{} {} steps (now at step {}){}",
                if self.whole { "ran" } else { "took" },
                self.taken,
                self.step,
                if seq.is_empty() {
                    String::new()
                } else {
                    format!(": skills {}", abbreviate(&seq, 16, " → "))
                }
            )?;
        }
        if self.cancelled {
            writeln!(f, "stopped early (cancelled)")?;
        }
        f.write_str(&self.status_line)
    }
}

/// `episode K | next | prev`.
#[derive(Debug, Serialize)]
pub struct EpisodeReport {
    pub episode: usize,
    pub seed: u64,
    pub instruction: String,
    pub success: bool,
    pub steps: usize,
    pub actions: Vec<String>,
    pub skills: Option<Vec<u32>>,
    pub diverged_at: Option<usize>,
    /// Episodes in the dataset.
    #[serde(skip)]
    pub of: usize,
    /// Whether the grid can be re-simulated (the dataset's level is generated here).
    #[serde(skip)]
    pub has_grid: bool,
}

impl fmt::Display for EpisodeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "episode {} of {}: seed {}, {} steps, {}: {}",
            self.episode,
            self.of,
            self.seed,
            self.steps,
            if self.success {
                "success"
            } else {
                "not successful"
            },
            self.instruction
        )?;
        write!(f, "\nactions: {}", abbreviate(&self.actions, 24, " "))?;
        if let Some(s) = &self.skills {
            let runs = skill_runs(&s.iter().map(|&k| Some(k)).collect::<Vec<_>>());
            let seq: Vec<String> = runs
                .iter()
                .map(|r| format!("{}×{}", r.skill, r.len))
                .collect();
            write!(f, "\nskills: {}", abbreviate(&seq, 16, " "))?;
        }
        if !self.has_grid {
            write!(f, "\nno grid: the dataset's level cannot be generated here")?;
        } else if let Some(d) = self.diverged_at {
            write!(f, "\nwarning: re-simulating from the seed differs from the recorded observations from step {d} on; later frames are approximate")?;
        }
        Ok(())
    }
}

/// `frame N | +N | -N | first | last`.
#[derive(Debug, Serialize)]
pub struct FrameReport {
    pub focus: Focus,
    pub frame: usize,
    pub last: usize,
    /// The action taken from this frame (none at the last).
    pub action: Option<&'static str>,
    pub skill: Option<u32>,
}

impl fmt::Display for FrameReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} frame {} of {}{}{}",
            self.focus.name(),
            self.frame,
            self.last,
            self.action
                .map(|a| format!(": next action {a}"))
                .unwrap_or_default(),
            self.skill
                .map(|k| format!(", skill {k}"))
                .unwrap_or_default()
        )
    }
}

/// `skills`: the skill timeline of the shown sequence.
#[derive(Debug, Serialize)]
pub struct SkillsReport {
    /// `rollout` or `episode K`.
    pub source: String,
    pub per_step: Vec<Option<u32>>,
    pub runs: Vec<SkillRun>,
}

impl fmt::Display for SkillsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let source = &self.source;
        if self.per_step.is_empty() {
            return write!(f, "the {source} has no steps yet");
        }
        if self.runs.is_empty() {
            return write!(
                f,
                "the {source} has no skills (no checkpoint, or a method without skills)"
            );
        }
        write!(
            f,
            "{source}: {} steps, {} skill runs, {} distinct skills",
            self.per_step.len(),
            self.runs.len(),
            self.runs
                .iter()
                .map(|r| r.skill)
                .collect::<BTreeSet<_>>()
                .len()
        )?;
        for r in self.runs.iter().take(RUN_LINES) {
            write!(
                f,
                "\n  skill {:>3}  steps {:>4}..{:<4} ({} steps)",
                r.skill,
                r.start,
                r.start + r.len - 1,
                r.len
            )?;
        }
        if self.runs.len() > RUN_LINES {
            write!(f, "\n  ... {} more runs", self.runs.len() - RUN_LINES)?;
        }
        Ok(())
    }
}

/// `export heatmap PATH.png [NORM]`.
#[derive(Debug, Serialize)]
pub struct HeatmapExport {
    pub path: String,
    pub norm: MapNorm,
    pub codes: usize,
    pub words: usize,
}

impl fmt::Display for HeatmapExport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "wrote {} ({} codes × {} words, {})",
            self.path,
            self.codes,
            self.words,
            self.norm.name()
        )
    }
}

/// `save snapshot PATH`.
#[derive(Debug, Serialize)]
pub struct SnapshotReport {
    pub path: String,
    /// The level's gym id.
    pub level: &'static str,
    pub seed: u64,
    pub mission: String,
    /// How the bundled bot did on the level.
    pub bot_outcome: String,
    #[serde(skip)]
    pub short_level: &'static str,
    #[serde(skip)]
    pub bot_steps: usize,
}

impl fmt::Display for SnapshotReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "wrote {}: {} seed {} ({}; our bot: {} in {} steps)",
            self.path, self.short_level, self.seed, self.mission, self.bot_outcome, self.bot_steps
        )
    }
}

/// `status`.
#[derive(Debug, Serialize)]
pub struct StatusReport {
    pub checkpoint: Option<CheckpointInfo>,
    pub data: Option<DataInfo>,
    pub level: &'static str,
    pub seed: u64,
    pub sampler: String,
    pub mission: String,
    pub instruction: Option<String>,
    pub steps: usize,
    pub status: &'static str,
    pub reward: f64,
    /// The rollout's state in words.
    #[serde(skip)]
    pub status_line: String,
}

impl fmt::Display for StatusReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.checkpoint {
            Some(c) => writeln!(
                f,
                "checkpoint: {} ({}, iteration {}, {} codes, encoder {})",
                c.path, c.method, c.iteration, c.num_codes, c.encoder
            )?,
            None => writeln!(f, "checkpoint: none (`load checkpoint PATH`)")?,
        }
        match &self.data {
            Some(d) => writeln!(
                f,
                "data: {} ({}, {} episodes)",
                d.path,
                d.level.gym_id(),
                d.episodes
            )?,
            None => writeln!(f, "data: none (`load data PATH`)")?,
        }
        writeln!(
            f,
            "level {} seed {} · sampler {}",
            self.level, self.seed, self.sampler
        )?;
        writeln!(f, "mission: {}", self.mission)?;
        writeln!(
            f,
            "instruction: {}",
            self.instruction.as_deref().unwrap_or("(the mission)")
        )?;
        f.write_str(&self.status_line)
    }
}

/// `export codebook PATH.png`.
#[derive(Debug, Serialize)]
pub struct CodebookExport {
    pub path: String,
    pub source: super::CodeSource,
    pub used: usize,
    #[serde(skip)]
    pub codes: usize,
}

impl fmt::Display for CodebookExport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "wrote {} ({} codes, {} used)",
            self.path, self.codes, self.used
        )
    }
}

/// One code of `map`'s summary: how often it is selected and its top words.
#[derive(Debug, Serialize)]
pub struct CodeWords {
    pub code: usize,
    pub count: u64,
    pub top: Vec<(String, f64)>,
}

/// `map`: the skill-word map in brief (the whole map is [`super::MapReport`]).
#[derive(Debug, Serialize)]
pub struct MapSummary {
    pub episodes: usize,
    pub mi_bits: f64,
    pub words: Vec<String>,
    /// The codes with any word.
    pub codes: Vec<CodeWords>,
    #[serde(skip)]
    pub num_codes: usize,
    #[serde(skip)]
    pub stop_words: Vec<String>,
}

impl fmt::Display for MapSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "skill-word map over {} episodes: {} codes × {} words, MI(code; word) = {:.3} bits (stop words: {})",
            self.episodes,
            self.num_codes,
            self.words.len(),
            self.mi_bits,
            self.stop_words.join(", ")
        )?;
        for c in &self.codes {
            write!(
                f,
                "\n  z{:<3} {}",
                c.code,
                c.top
                    .iter()
                    .map(|(w, p)| format!("{w} {:.0}%", p * 100.0))
                    .collect::<Vec<_>>()
                    .join(", ")
            )?;
        }
        Ok(())
    }
}
