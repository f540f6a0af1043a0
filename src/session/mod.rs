//! The explorer's core: its state ([`Session`]), ONE command language ([`Command`], [`parse`])
//! and ONE [`Session::apply`]. The terminal UI's command line and keys, the GUI's buttons and the
//! headless script runner (`lcsd explore --script`) all produce [`Command`]s and draw
//! [`SessionView`]s, so a line typed in the TUI does exactly what it does in a script.
//!
//! ```no_run
//! use lcsd::session::Session;
//! let mut s = Session::new();
//! for line in [
//!     "load checkpoint runs/lcsd/ckpt",
//!     "load data sample_data/gotoseq-100",
//!     "instr \"go to the red ball\"",
//!     "run",
//!     "recon",
//! ] {
//!     let out = s.apply_line(line);
//!     println!("{}", out.text());
//! }
//! ```
//!
//! Slow work (loading, `run`, `map` over a large dataset) reports [`Progress`] through a
//! callback; [`Worker`] runs a session on its own thread so a UI stays responsive.
//! Nothing here depends on a UI library.

mod analysis;
mod browse;
pub mod check;
mod code;
mod command;
mod compare;
mod context;
mod embedding;
mod error;
mod export;
mod load;
mod parse;
mod play;
mod recon;
mod reports;
mod rollout;
mod spec;
mod state;
mod view;
mod worker;

#[cfg(test)]
mod tests;

pub use code::{code_usage, CodeRun, CodeUsage};
pub use command::{
    quote, CodeSource, Command, EpisodeTarget, Focus, FrameTarget, ReconScope, SamplerChoice,
    MAX_DDIM_STEPS, MAX_STEP_COUNT,
};
pub use compare::{CodeMark, CompareExport, CompareReport, CompareSide};
pub use context::{ContextReport, ContextRow};
pub use embedding::{
    EmbeddingExport, EmbeddingReport, EMBEDDING_SAMPLE, EMBEDDING_SEED, MAX_EMBEDDING_SAMPLE,
};
pub use error::SessionError;
pub use parse::{is_comment, parse, tokenize, Input, ParseError};
pub use recon::{collapsed, Chance, Nearest, Ranking, ReconGroup, ReconReport, Verdict};
pub use reports::{
    CodeWords, CodebookExport, EpisodeReport, FrameReport, HeatmapExport, HelpReport, InstrReport,
    LevelReport, LoadCheckpointReport, LoadDataReport, MapSummary, QuitReport, ResetReport,
    SamplerReport, SeedReport, ShowReport, SkillsReport, SnapshotReport, StatusReport, StepReport,
};
pub use rollout::{Replay, Rollout, StepRecord};
pub use spec::{complete, help_text, CommandSpec, Form, COMMANDS};
pub use state::{
    CheckpointInfo, CodebookReport, DataInfo, EpisodeBrowse, EpisodeSummary, MapReport, Session,
    SessionView,
};
pub use view::{heading_arrow, skill_runs, CellView, FrameView, SkillRun};
pub use worker::{Worker, WorkerEvent};

use serde::Serialize;
use serde_json::{json, Value};

/// Whether a command succeeded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OutcomeKind {
    Ok,
    Error,
}

/// What applying one command gave: lines for people, a JSON value for programs.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The command in its canonical form (the line as typed when it did not parse).
    pub command: String,
    pub kind: OutcomeKind,
    /// Human-readable lines (an error's message is its one line).
    pub lines: Vec<String>,
    /// Structured result (`{"error": MESSAGE}` for errors).
    pub data: Value,
}

impl Outcome {
    pub fn ok(command: &str, lines: Vec<String>, data: Value) -> Outcome {
        Outcome {
            command: command.to_string(),
            kind: OutcomeKind::Ok,
            lines,
            data,
        }
    }

    pub fn error(command: &str, message: impl Into<String>) -> Outcome {
        let message = message.into();
        Outcome {
            command: command.to_string(),
            kind: OutcomeKind::Error,
            data: json!({ "error": message }),
            lines: vec![message],
        }
    }

    pub fn is_ok(&self) -> bool {
        self.kind == OutcomeKind::Ok
    }

    /// The lines joined with newlines (errors prefixed with `error: `).
    pub fn text(&self) -> String {
        match self.kind {
            OutcomeKind::Ok => self.lines.join("\n"),
            OutcomeKind::Error => format!("error: {}", self.lines.join("\n")),
        }
    }

    /// `{"command", "ok", "lines", "data"}`: one line of `explore --json`.
    pub fn to_json(&self) -> Value {
        json!({
            "command": self.command,
            "ok": self.is_ok(),
            "lines": self.lines,
            "data": self.data,
        })
    }
}

/// One entry of the session's log.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LogEntry {
    pub command: String,
    pub ok: bool,
    pub lines: Vec<String>,
}

impl From<&Outcome> for LogEntry {
    fn from(o: &Outcome) -> Self {
        LogEntry {
            command: o.command.clone(),
            ok: o.is_ok(),
            lines: o.lines.clone(),
        }
    }
}

/// Progress of slow work, for a progress bar.
#[derive(Clone, Debug, PartialEq)]
pub struct Progress {
    pub task: String,
    pub done: u64,
    /// 0 when unknown.
    pub total: u64,
    /// The rollout's grid after the latest step (while stepping).
    pub frame: Option<FrameView>,
}

impl Progress {
    pub fn new(task: impl Into<String>, done: u64, total: u64) -> Progress {
        Progress {
            task: task.into(),
            done,
            total,
            frame: None,
        }
    }

    /// `done / total` in [0, 1] (0 when the total is unknown).
    pub fn fraction(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            (self.done as f64 / self.total as f64).clamp(0.0, 1.0)
        }
    }
}
