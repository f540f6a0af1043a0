//! The explorer's command language: the [`Command`] values a typed line, a key, a GUI button or a
//! script line produce, and their canonical printed form (`Display`, which [`super::parse`] reads
//! back to the same command). The one table of commands ([`super::COMMANDS`]) with `help` and
//! completion lives in `spec.rs`, the parser in `parse.rs`.
//!
//! Lexical rules: words are separated by spaces or tabs; `"..."` quotes a word (with `\"` and
//! `\\` as escapes), `'...'` quotes a word literally. Command names and keywords are
//! case-insensitive; paths and instructions are kept as typed. A script line that is empty or
//! starts with `#` is a comment ([`super::is_comment`]).

use crate::env::babyai::Level;
use crate::eval::MapNorm;
use std::fmt;
use std::path::{Path, PathBuf};

/// Largest `step N`.
pub const MAX_STEP_COUNT: usize = 1_000_000;
/// Largest `sampler ddim N`.
pub const MAX_DDIM_STEPS: usize = 10_000;

/// One explorer command: what a typed line, a key, a GUI button or a script line asks for.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// `load checkpoint PATH`: a run folder or its `ckpt/` folder.
    LoadCheckpoint(PathBuf),
    /// `load data PATH`: a dataset folder.
    LoadData(PathBuf),
    /// `level NAME`: the BabyAI level of the rollout.
    Level(Level),
    /// `seed N`: the level seed of the rollout (also seeds the sampler's noise).
    Seed(u64),
    /// `instr "TEXT"` (or bare `instr`: back to the level's mission).
    Instr(Option<String>),
    /// `reset`: the rollout back to its start state.
    Reset,
    /// `step [N]`.
    Step(usize),
    /// `run`: until the episode ends or hits its step limit.
    Run,
    /// `sampler ddim N | ddpm | default` (`None`: show the sampler in use).
    Sampler(Option<SamplerChoice>),
    /// `episode K | next | prev`: browse a dataset episode.
    Episode(EpisodeTarget),
    /// `frame N | +N | -N | first | last`: which frame of the shown sequence the grid shows.
    Frame(FrameTarget),
    /// `show rollout | episode`: what the grid shows.
    Show(Focus),
    /// `codebook [data|rollout]`.
    Codebook(Option<CodeSource>),
    /// `skills`: the skill timeline of the shown sequence.
    Skills,
    /// `recon [all]`: the decoder's reconstruction of the shown sequence's skill groups up to
    /// the shown frame, or of all of them.
    Recon(ReconScope),
    /// `map`: the skill-word correlation map on the loaded data.
    Map,
    /// `code N`: where the loaded dataset uses skill code N (its episodes, steps, instructions).
    Code(u32),
    /// `export heatmap PATH.png [raw|per-code|per-word]`.
    ExportHeatmap { path: PathBuf, norm: MapNorm },
    /// `export codebook PATH.png`.
    ExportCodebook(PathBuf),
    /// `embedding [N]`: PCA of the codebook and N sampled encoder outputs on the loaded data.
    Embedding(usize),
    /// `context`: the steps a Decision-Transformer policy reads at the shown frame.
    Context,
    /// `export embedding PATH.png`.
    ExportEmbedding(PathBuf),
    /// `compare PATH`: a second checkpoint beside the loaded one on the loaded data.
    Compare(PathBuf),
    /// `export compare PATH.png`.
    ExportCompare(PathBuf),
    /// `save snapshot PATH`: the rollout's level as a snapshot record (JSON Lines).
    SaveSnapshot(PathBuf),
    /// `status`.
    Status,
    /// `help [COMMAND]`.
    Help(Option<String>),
    /// `quit`.
    Quit,
}

/// The diffusion sampler chosen with `sampler`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SamplerChoice {
    /// DDIM with this many steps (deterministic after the initial noise).
    Ddim(usize),
    /// DDPM ancestral sampling over all diffusion steps.
    Ddpm,
    /// The checkpoint's own default.
    Default,
}

/// Which dataset episode `episode` shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EpisodeTarget {
    Index(usize),
    Next,
    Prev,
}

/// Which frame `frame` shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameTarget {
    /// Frame N: the state after N actions (0 = the start state).
    At(usize),
    /// Relative to the frame shown now.
    By(i64),
    First,
    /// The latest frame (a rollout's grid then follows new steps).
    Last,
}

/// What the grid and the skill timeline show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Focus {
    /// The policy's rollout.
    #[default]
    Rollout,
    /// The dataset episode chosen with `episode`.
    Episode,
}

/// Which steps of the shown rollout or episode `recon` decodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReconScope {
    /// The steps up to the shown frame (scrubbing the frames changes the answer).
    #[default]
    Frame,
    /// Every step of the sequence.
    All,
}

impl ReconScope {
    pub fn name(self) -> &'static str {
        match self {
            ReconScope::Frame => "frame",
            ReconScope::All => "all",
        }
    }
}

/// Where `codebook` counts code selections.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CodeSource {
    /// Every step of the loaded dataset (the skill in force per step, with its instruction).
    Data,
    /// The steps of the current rollout.
    Rollout,
}

impl Focus {
    pub fn name(self) -> &'static str {
        match self {
            Focus::Rollout => "rollout",
            Focus::Episode => "episode",
        }
    }
}

impl CodeSource {
    pub fn name(self) -> &'static str {
        match self {
            CodeSource::Data => "data",
            CodeSource::Rollout => "rollout",
        }
    }
}

/// Quotes a word so that [`tokenize`] gives it back unchanged.
pub fn quote(word: &str) -> String {
    let plain = !word.is_empty()
        && !word.starts_with(['"', '\'', '#'])
        && !word.chars().any(|c| c == ' ' || c == '\t');
    if plain {
        word.to_string()
    } else {
        quote_always(word)
    }
}

/// `word` in double quotes, with `"` and `\\` escaped.
pub fn quote_always(word: &str) -> String {
    let mut out = String::with_capacity(word.len() + 2);
    out.push('"');
    for c in word.chars() {
        if c == '"' || c == '\\' {
            out.push('\\');
        }
        out.push(c);
    }
    out.push('"');
    out
}

fn path_arg(p: &Path) -> String {
    quote(&p.to_string_lossy())
}

impl fmt::Display for Command {
    /// The canonical line: [`parse`] gives the same command back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Command::LoadCheckpoint(p) => write!(f, "load checkpoint {}", path_arg(p)),
            Command::LoadData(p) => write!(f, "load data {}", path_arg(p)),
            Command::Level(l) => write!(f, "level {}", l.short_name()),
            Command::Seed(s) => write!(f, "seed {s}"),
            Command::Instr(None) => f.write_str("instr"),
            // Always quoted so the text reads as one argument, runs of spaces included.
            Command::Instr(Some(t)) => write!(f, "instr {}", quote_always(t)),
            Command::Reset => f.write_str("reset"),
            Command::Step(n) => write!(f, "step {n}"),
            Command::Run => f.write_str("run"),
            Command::Sampler(None) => f.write_str("sampler"),
            Command::Sampler(Some(SamplerChoice::Ddim(n))) => write!(f, "sampler ddim {n}"),
            Command::Sampler(Some(SamplerChoice::Ddpm)) => f.write_str("sampler ddpm"),
            Command::Sampler(Some(SamplerChoice::Default)) => f.write_str("sampler default"),
            Command::Episode(EpisodeTarget::Index(k)) => write!(f, "episode {k}"),
            Command::Episode(EpisodeTarget::Next) => f.write_str("episode next"),
            Command::Episode(EpisodeTarget::Prev) => f.write_str("episode prev"),
            Command::Frame(FrameTarget::At(n)) => write!(f, "frame {n}"),
            Command::Frame(FrameTarget::By(d)) if *d >= 0 => write!(f, "frame +{d}"),
            Command::Frame(FrameTarget::By(d)) => write!(f, "frame -{}", d.unsigned_abs()),
            Command::Frame(FrameTarget::First) => f.write_str("frame first"),
            Command::Frame(FrameTarget::Last) => f.write_str("frame last"),
            Command::Show(x) => write!(f, "show {}", x.name()),
            Command::Codebook(None) => f.write_str("codebook"),
            Command::Codebook(Some(s)) => write!(f, "codebook {}", s.name()),
            Command::Skills => f.write_str("skills"),
            Command::Recon(ReconScope::Frame) => f.write_str("recon"),
            Command::Recon(ReconScope::All) => f.write_str("recon all"),
            Command::Map => f.write_str("map"),
            Command::Code(n) => write!(f, "code {n}"),
            Command::ExportHeatmap { path, norm } => {
                write!(f, "export heatmap {} {}", path_arg(path), norm.name())
            }
            Command::ExportCodebook(p) => write!(f, "export codebook {}", path_arg(p)),
            Command::Embedding(n) => write!(f, "embedding {n}"),
            Command::Context => write!(f, "context"),
            Command::ExportEmbedding(p) => write!(f, "export embedding {}", path_arg(p)),
            Command::Compare(p) => write!(f, "compare {}", path_arg(p)),
            Command::ExportCompare(p) => write!(f, "export compare {}", path_arg(p)),
            Command::SaveSnapshot(p) => write!(f, "save snapshot {}", path_arg(p)),
            Command::Status => f.write_str("status"),
            Command::Help(None) => f.write_str("help"),
            Command::Help(Some(t)) => write!(f, "help {t}"),
            Command::Quit => f.write_str("quit"),
        }
    }
}
