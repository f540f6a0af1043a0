//! The explorer's command language: ONE table of commands ([`COMMANDS`]), ONE parser
//! ([`parse`]), the canonical printed form of a command (`Display`, which parses back to the same
//! command), `help` text and command-line completion, all generated from the table.
//!
//! Lexical rules: words are separated by spaces or tabs; `"..."` quotes a word (with `\"` and
//! `\\` as escapes), `'...'` quotes a word literally. Command names and keywords are
//! case-insensitive; paths and instructions are kept as typed. A script line that is empty or
//! starts with `#` is a comment ([`is_comment`]).

use crate::env::babyai::Level;
use crate::eval::MapNorm;
use crate::suggest::edit_distance;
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
    /// `recon`: the decoder's reconstruction of the rollout's skill sequence.
    Recon,
    /// `map`: the skill-word correlation map on the loaded data.
    Map,
    /// `export heatmap PATH.png [raw|per-code|per-word]`.
    ExportHeatmap { path: PathBuf, norm: MapNorm },
    /// `export codebook PATH.png`.
    ExportCodebook(PathBuf),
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

/// One way to write a command, for `help` and completion.
#[derive(Clone, Copy, Debug)]
pub struct Form {
    /// Literal words in lower case, `UPPER` placeholders, `[a|b]` optional alternatives.
    pub usage: &'static str,
    pub summary: &'static str,
}

/// A command of the table: its name, other accepted names, its forms and a longer description.
#[derive(Clone, Copy, Debug)]
pub struct CommandSpec {
    pub name: &'static str,
    pub aliases: &'static [&'static str],
    pub forms: &'static [Form],
    pub details: &'static str,
}

const fn f(usage: &'static str, summary: &'static str) -> Form {
    Form { usage, summary }
}

/// Every command, in the order `help` lists them.
pub const COMMANDS: &[CommandSpec] = &[
    CommandSpec {
        name: "load",
        aliases: &[],
        forms: &[
            f("load checkpoint PATH", "load a trained checkpoint (a run folder or its ckpt/)"),
            f("load data PATH", "load a dataset (for episodes, codebook, map, nearest instructions)"),
        ],
        details: "The checkpoint's text encoder is loaded too and checked against its fingerprint. A dataset must hold MiniGrid observations when the checkpoint expects them. Loading resets the rollout.",
    },
    CommandSpec {
        name: "level",
        aliases: &[],
        forms: &[f("level NAME", "the BabyAI level of the rollout (e.g. GoToSeq); resets")],
        details: "Short names (GoToSeq) or gym ids (BabyAI-GoToSeq-v0). Without an explicit level, the rollout uses the checkpoint's training level, else the dataset's, else GoToSeq.",
    },
    CommandSpec {
        name: "seed",
        aliases: &[],
        forms: &[f("seed N", "the level seed (also seeds the sampler noise); resets")],
        details: "The same seed, level, instruction and sampler always give the same rollout.",
    },
    CommandSpec {
        name: "instr",
        aliases: &["instruction"],
        forms: &[
            f("instr \"TEXT\"", "condition the policy on TEXT instead of the mission; resets"),
            f("instr", "condition on the level's own mission again; resets"),
        ],
        details: "TEXT is encoded by the checkpoint's text encoder. Success is still judged by the level's verifier on its own mission, so both are shown. Quotes are optional: `instr go to the red ball` works too.",
    },
    CommandSpec {
        name: "reset",
        aliases: &[],
        forms: &[f("reset", "restart the rollout from the level's start state")],
        details: "Regenerates the level from its seed and clears the steps taken.",
    },
    CommandSpec {
        name: "step",
        aliases: &[],
        forms: &[f("step [N]", "let the policy take N actions (default 1)")],
        details: "Stops early when the episode ends (success, failure or the step limit).",
    },
    CommandSpec {
        name: "run",
        aliases: &[],
        forms: &[f("run", "step until the episode ends or reaches its step limit")],
        details: "Runs off the UI thread in the terminal UI; Esc cancels it, keeping the steps taken.",
    },
    CommandSpec {
        name: "sampler",
        aliases: &[],
        forms: &[
            f("sampler ddim N", "DDIM with N denoising steps"),
            f("sampler ddpm", "DDPM over all diffusion steps"),
            f("sampler default", "the checkpoint's own sampler"),
            f("sampler", "show the sampler in use"),
        ],
        details: "Takes effect from the next step; the rollout is not reset.",
    },
    CommandSpec {
        name: "episode",
        aliases: &["ep"],
        forms: &[
            f("episode K", "browse dataset episode K: its frames, actions and per-step skills"),
            f("episode next|prev", "the next or previous dataset episode"),
        ],
        details: "Frames are re-simulated from the episode's level seed and its recorded actions; the skills are the checkpoint's on the recorded observations and instruction.",
    },
    CommandSpec {
        name: "frame",
        aliases: &[],
        forms: &[
            f("frame N", "show frame N of the rollout or episode (0 = start)"),
            f("frame +N|-N", "move N frames forward or back"),
            f("frame first|last", "the start or the latest frame"),
        ],
        details: "`frame last` makes the grid follow new rollout steps again.",
    },
    CommandSpec {
        name: "show",
        aliases: &[],
        forms: &[f("show rollout|episode", "show the rollout or the browsed dataset episode")],
        details: "Stepping or resetting shows the rollout again.",
    },
    CommandSpec {
        name: "codebook",
        aliases: &["cb"],
        forms: &[f("codebook [data|rollout]", "code usage, perplexity, dead codes, collapse verdict")],
        details: "Counts the skill in force at every step of the loaded dataset (default when data is loaded) or of the current rollout.",
    },
    CommandSpec {
        name: "skills",
        aliases: &[],
        forms: &[f("skills", "the skill timeline of the shown rollout or episode")],
        details: "Runs of the same skill with their step ranges.",
    },
    CommandSpec {
        name: "recon",
        aliases: &[],
        forms: &[f("recon", "decode the rollout's skill sequence back to language")],
        details: "MSE and cosine between the decoder's output and the instruction's embedding, and the dataset instructions nearest to it by cosine (needs a checkpoint with a skill decoder).",
    },
    CommandSpec {
        name: "map",
        aliases: &[],
        forms: &[f("map", "the skill-word correlation map on the loaded data")],
        details: "For every step, the words of the episode's instruction (minus stop words) are counted for the code in force; prints each code's top words and the code-word mutual information.",
    },
    CommandSpec {
        name: "export",
        aliases: &[],
        forms: &[
            f("export heatmap PATH.png [raw|per-code|per-word]", "write the skill-word map as a PNG"),
            f("export codebook PATH.png", "write the code usage chart as a PNG"),
        ],
        details: "The heatmap defaults to per-code normalisation; `map` is computed first when needed.",
    },
    CommandSpec {
        name: "save",
        aliases: &[],
        forms: &[f("save snapshot PATH", "write the rollout's level as a snapshot record (.jsonl or .jsonl.gz)")],
        details: "The record holds the level's start state and mission and what our BabyAI bot does from there; `lcsd babyai replay PATH` replays it.",
    },
    CommandSpec {
        name: "status",
        aliases: &[],
        forms: &[f("status", "what is loaded and where the rollout stands")],
        details: "",
    },
    CommandSpec {
        name: "help",
        aliases: &["?"],
        forms: &[f("help [COMMAND]", "list the commands, or describe one")],
        details: "",
    },
    CommandSpec {
        name: "quit",
        aliases: &["exit", "q"],
        forms: &[f("quit", "leave the explorer")],
        details: "",
    },
];

/// Why a line is not a command, with the usage of the command meant (when known).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParseError {
    pub message: String,
    /// The closest valid word, if a word was misspelt.
    pub suggestion: Option<String>,
    /// The name of the command the line starts with, when that was recognised.
    pub command: Option<&'static str>,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)?;
        if let Some(s) = &self.suggestion {
            write!(f, "; did you mean '{s}'?")?;
        }
        match self.command.and_then(spec) {
            Some(c) => {
                let usages: Vec<&str> = c.forms.iter().map(|f| f.usage).collect();
                write!(f, " (usage: {})", usages.join(" | "))
            }
            None => f.write_str(" (type `help` for the list of commands)"),
        }
    }
}

impl std::error::Error for ParseError {}

fn err(message: impl Into<String>, command: Option<&'static str>) -> ParseError {
    ParseError {
        message: message.into(),
        suggestion: None,
        command,
    }
}

/// Whether a script line is blank or a `#` comment.
pub fn is_comment(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

/// The table entry of a command name or alias (case-insensitive).
pub fn spec(name: &str) -> Option<&'static CommandSpec> {
    let lower = name.to_lowercase();
    COMMANDS
        .iter()
        .find(|c| c.name == lower || c.aliases.contains(&lower.as_str()))
}

/// Splits a line into words (see the module doc for quoting).
pub fn tokenize(line: &str) -> Result<Vec<String>, ParseError> {
    let mut words = Vec::new();
    let mut chars = line.chars().peekable();
    loop {
        while chars.peek().is_some_and(|c| *c == ' ' || *c == '\t') {
            chars.next();
        }
        let Some(&c) = chars.peek() else { break };
        let mut word = String::new();
        if c == '"' {
            chars.next();
            let mut closed = false;
            while let Some(c) = chars.next() {
                match c {
                    '"' => {
                        closed = true;
                        break;
                    }
                    '\\' => match chars.next() {
                        Some(n) => word.push(n),
                        None => break,
                    },
                    c => word.push(c),
                }
            }
            if !closed {
                return Err(err(
                    "unterminated \"quoted\" text: add the closing \"",
                    None,
                ));
            }
        } else if c == '\'' {
            chars.next();
            let mut closed = false;
            for c in chars.by_ref() {
                if c == '\'' {
                    closed = true;
                    break;
                }
                word.push(c);
            }
            if !closed {
                return Err(err("unterminated 'quoted' text: add the closing '", None));
            }
        } else {
            while let Some(&c) = chars.peek() {
                if c == ' ' || c == '\t' {
                    break;
                }
                word.push(c);
                chars.next();
            }
        }
        words.push(word);
        // A quoted word must be followed by a separator or the end.
        if chars.peek().is_some_and(|c| *c != ' ' && *c != '\t') {
            let rest: String = chars.collect();
            return Err(err(
                format!("unexpected text {rest:?} right after a quoted word (add a space)"),
                None,
            ));
        }
    }
    Ok(words)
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

/// The candidate closest to `word`, when it is close enough to be a plausible typo (or `word` is
/// a prefix of exactly one candidate).
pub(crate) fn closest<'a>(word: &str, candidates: &[&'a str]) -> Option<&'a str> {
    let w = word.to_lowercase();
    let prefixed: Vec<&&str> = candidates.iter().filter(|c| c.starts_with(&w)).collect();
    if !w.is_empty() && prefixed.len() == 1 {
        return Some(prefixed[0]);
    }
    candidates
        .iter()
        .map(|c| (edit_distance(&w, c), *c))
        .filter(|&(d, c)| d <= (c.chars().count() / 2).max(1) && d < w.chars().count().max(1) + 1)
        .min_by_key(|&(d, _)| d)
        .map(|(_, c)| c)
}

fn all_names() -> Vec<&'static str> {
    let mut v = Vec::new();
    for c in COMMANDS {
        v.push(c.name);
        v.extend(c.aliases.iter().copied().filter(|a| a.len() > 1));
    }
    v
}

fn keyword<'a>(
    word: &str,
    allowed: &[&'a str],
    what: &str,
    command: &'static str,
) -> Result<&'a str, ParseError> {
    let lower = word.to_lowercase();
    if let Some(k) = allowed.iter().find(|k| **k == lower) {
        return Ok(k);
    }
    Err(ParseError {
        message: format!(
            "'{word}' is not {what} (expected {})",
            allowed
                .iter()
                .map(|k| format!("'{k}'"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        suggestion: closest(word, allowed).map(str::to_string),
        command: Some(command),
    })
}

fn number<T: std::str::FromStr>(
    word: &str,
    what: &str,
    command: &'static str,
) -> Result<T, ParseError> {
    word.parse().map_err(|_| {
        err(
            format!("{what} must be a non-negative whole number, got '{word}'"),
            Some(command),
        )
    })
}

fn no_more(words: &[String], from: usize, command: &'static str) -> Result<(), ParseError> {
    match words.get(from) {
        None => Ok(()),
        Some(w) => Err(err(format!("unexpected argument '{w}'"), Some(command))),
    }
}

fn need<'w>(
    words: &'w [String],
    i: usize,
    what: &str,
    command: &'static str,
) -> Result<&'w str, ParseError> {
    words
        .get(i)
        .map(String::as_str)
        .ok_or_else(|| err(format!("missing {what}"), Some(command)))
}

/// Parses one line into a [`Command`].
pub fn parse(line: &str) -> Result<Command, ParseError> {
    let words = tokenize(line)?;
    let Some(first) = words.first() else {
        return Err(err("empty command", None));
    };
    let Some(cmd_spec) = spec(first) else {
        return Err(ParseError {
            message: format!("unknown command '{first}'"),
            suggestion: closest(first, &all_names()).map(str::to_string),
            command: None,
        });
    };
    let name = cmd_spec.name;
    let w = &words;
    let cmd = match name {
        "load" => {
            let what = keyword(
                need(w, 1, "what to load ('checkpoint' or 'data')", name)?,
                &["checkpoint", "data"],
                "something to load",
                name,
            )?;
            let path = PathBuf::from(need(w, 2, "PATH", name)?);
            no_more(w, 3, name)?;
            if what == "checkpoint" {
                Command::LoadCheckpoint(path)
            } else {
                Command::LoadData(path)
            }
        }
        "level" => {
            let n = need(w, 1, "level NAME", name)?;
            no_more(w, 2, name)?;
            let level = Level::from_name(n).map_err(|e| ParseError {
                message: format!("unknown BabyAI level '{n}'"),
                suggestion: e.suggestion.map(str::to_string),
                command: Some(name),
            })?;
            Command::Level(level)
        }
        "seed" => {
            let n = number(need(w, 1, "seed N", name)?, "the seed", name)?;
            no_more(w, 2, name)?;
            Command::Seed(n)
        }
        "instr" => {
            if w.len() == 1 {
                Command::Instr(None)
            } else {
                let text = w[1..].join(" ");
                if text.trim().is_empty() {
                    return Err(err(
                        "the instruction is empty (bare `instr` goes back to the mission)",
                        Some(name),
                    ));
                }
                Command::Instr(Some(text))
            }
        }
        "reset" => {
            no_more(w, 1, name)?;
            Command::Reset
        }
        "step" => {
            let n = match w.get(1) {
                None => 1,
                Some(s) => {
                    let n: usize = number(s, "the number of steps", name)?;
                    if n == 0 || n > MAX_STEP_COUNT {
                        return Err(err(format!("the number of steps must be between 1 and {MAX_STEP_COUNT}, got {n}"), Some(name)));
                    }
                    n
                }
            };
            no_more(w, 2, name)?;
            Command::Step(n)
        }
        "run" => {
            no_more(w, 1, name)?;
            Command::Run
        }
        "sampler" => match w.get(1) {
            None => Command::Sampler(None),
            Some(k) => match keyword(k, &["ddim", "ddpm", "default"], "a sampler", name)? {
                "ddim" => {
                    let n: usize = number(
                        need(w, 2, "the DDIM step count N", name)?,
                        "the DDIM step count",
                        name,
                    )?;
                    if n == 0 || n > MAX_DDIM_STEPS {
                        return Err(err(format!("the DDIM step count must be between 1 and {MAX_DDIM_STEPS}, got {n}"), Some(name)));
                    }
                    no_more(w, 3, name)?;
                    Command::Sampler(Some(SamplerChoice::Ddim(n)))
                }
                "ddpm" => {
                    no_more(w, 2, name)?;
                    Command::Sampler(Some(SamplerChoice::Ddpm))
                }
                _ => {
                    no_more(w, 2, name)?;
                    Command::Sampler(Some(SamplerChoice::Default))
                }
            },
        },
        "episode" => {
            let a = need(w, 1, "the episode number K (or 'next', 'prev')", name)?;
            no_more(w, 2, name)?;
            match a.to_lowercase().as_str() {
                "next" | "+" => Command::Episode(EpisodeTarget::Next),
                "prev" | "previous" | "-" => Command::Episode(EpisodeTarget::Prev),
                _ if a.chars().all(|c| c.is_ascii_digit()) => {
                    Command::Episode(EpisodeTarget::Index(number(a, "the episode number", name)?))
                }
                _ => {
                    return Err(ParseError {
                        message: format!("'{a}' is not an episode number, 'next' or 'prev'"),
                        suggestion: closest(a, &["next", "prev"]).map(str::to_string),
                        command: Some(name),
                    })
                }
            }
        }
        "frame" => {
            let a = need(w, 1, "the frame (N, +N, -N, 'first' or 'last')", name)?;
            no_more(w, 2, name)?;
            let lower = a.to_lowercase();
            if lower == "first" {
                Command::Frame(FrameTarget::First)
            } else if lower == "last" || lower == "end" {
                Command::Frame(FrameTarget::Last)
            } else if let Some(r) = a.strip_prefix('+') {
                Command::Frame(FrameTarget::By(
                    number::<u32>(r, "the frame offset", name)? as i64
                ))
            } else if let Some(r) = a.strip_prefix('-') {
                Command::Frame(FrameTarget::By(
                    -(number::<u32>(r, "the frame offset", name)? as i64),
                ))
            } else if a.chars().all(|c| c.is_ascii_digit()) {
                Command::Frame(FrameTarget::At(number(a, "the frame number", name)?))
            } else {
                return Err(ParseError {
                    message: format!("'{a}' is not a frame (N, +N, -N, 'first' or 'last')"),
                    suggestion: closest(a, &["first", "last"]).map(str::to_string),
                    command: Some(name),
                });
            }
        }
        "show" => {
            let k = keyword(
                need(w, 1, "what to show ('rollout' or 'episode')", name)?,
                &["rollout", "episode"],
                "something to show",
                name,
            )?;
            no_more(w, 2, name)?;
            Command::Show(if k == "rollout" {
                Focus::Rollout
            } else {
                Focus::Episode
            })
        }
        "codebook" => {
            let src = match w.get(1) {
                None => None,
                Some(k) => Some(
                    match keyword(k, &["data", "rollout"], "a source of code counts", name)? {
                        "data" => CodeSource::Data,
                        _ => CodeSource::Rollout,
                    },
                ),
            };
            no_more(w, 2, name)?;
            Command::Codebook(src)
        }
        "skills" => {
            no_more(w, 1, name)?;
            Command::Skills
        }
        "recon" => {
            no_more(w, 1, name)?;
            Command::Recon
        }
        "map" => {
            no_more(w, 1, name)?;
            Command::Map
        }
        "export" => {
            let what = keyword(
                need(w, 1, "what to export ('heatmap' or 'codebook')", name)?,
                &["heatmap", "codebook"],
                "something to export",
                name,
            )?;
            let path = PathBuf::from(need(w, 2, "PATH.png", name)?);
            if what == "heatmap" {
                let norm = match w.get(3) {
                    // Per-code frequencies read best; raw counts are one word away.
                    None => MapNorm::PerCode,
                    Some(k) => {
                        let names: Vec<&str> = MapNorm::ALL.iter().map(|n| n.name()).collect();
                        let k = keyword(k, &names, "a heatmap normalisation", name)?;
                        MapNorm::ALL
                            .into_iter()
                            .find(|n| n.name() == k)
                            .unwrap_or(MapNorm::PerCode)
                    }
                };
                no_more(w, 4, name)?;
                Command::ExportHeatmap { path, norm }
            } else {
                no_more(w, 3, name)?;
                Command::ExportCodebook(path)
            }
        }
        "save" => {
            keyword(
                need(w, 1, "what to save ('snapshot')", name)?,
                &["snapshot"],
                "something to save",
                name,
            )?;
            let path = PathBuf::from(need(w, 2, "PATH", name)?);
            no_more(w, 3, name)?;
            Command::SaveSnapshot(path)
        }
        "status" => {
            no_more(w, 1, name)?;
            Command::Status
        }
        "help" => {
            let topic = match w.get(1) {
                None => None,
                Some(t) => {
                    let Some(s) = spec(t) else {
                        return Err(ParseError {
                            message: format!("no command '{t}' to describe"),
                            suggestion: closest(t, &all_names()).map(str::to_string),
                            command: Some(name),
                        });
                    };
                    Some(s.name.to_string())
                }
            };
            no_more(w, 2, name)?;
            Command::Help(topic)
        }
        "quit" => {
            no_more(w, 1, name)?;
            Command::Quit
        }
        _ => unreachable!("every command of the table is parsed"),
    };
    Ok(cmd)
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
            Command::Recon => f.write_str("recon"),
            Command::Map => f.write_str("map"),
            Command::ExportHeatmap { path, norm } => {
                write!(f, "export heatmap {} {}", path_arg(path), norm.name())
            }
            Command::ExportCodebook(p) => write!(f, "export codebook {}", path_arg(p)),
            Command::SaveSnapshot(p) => write!(f, "save snapshot {}", path_arg(p)),
            Command::Status => f.write_str("status"),
            Command::Help(None) => f.write_str("help"),
            Command::Help(Some(t)) => write!(f, "help {t}"),
            Command::Quit => f.write_str("quit"),
        }
    }
}

/// `help` (every form with its summary, aligned) or `help COMMAND` (its forms and details).
pub fn help_text(topic: Option<&str>) -> Vec<String> {
    match topic.and_then(spec) {
        Some(c) => {
            let mut out = Vec::new();
            let width = c.forms.iter().map(|f| f.usage.len()).max().unwrap_or(0);
            for form in c.forms {
                out.push(format!("{:width$}  {}", form.usage, form.summary));
            }
            if !c.aliases.is_empty() {
                out.push(format!("also: {}", c.aliases.join(", ")));
            }
            if !c.details.is_empty() {
                out.push(c.details.to_string());
            }
            out
        }
        None => {
            let width = COMMANDS
                .iter()
                .flat_map(|c| c.forms.iter())
                .map(|f| f.usage.len())
                .max()
                .unwrap_or(0);
            let mut out = vec!["commands (`help COMMAND` for details):".to_string()];
            for c in COMMANDS {
                for form in c.forms {
                    out.push(format!("  {:width$}  {}", form.usage, form.summary));
                }
            }
            out
        }
    }
}

/// One slot of a usage string.
#[derive(Debug, PartialEq)]
enum Slot<'a> {
    Literal(&'a str),
    Choice(Vec<&'a str>),
    Placeholder(&'a str),
}

fn slots(usage: &str) -> Vec<Slot<'_>> {
    usage
        .split(' ')
        .skip(1)
        .map(|w| {
            let inner = w.trim_start_matches('[').trim_end_matches(']');
            if inner.contains('|') && inner.chars().all(|c| !c.is_ascii_uppercase()) {
                Slot::Choice(inner.split('|').collect())
            } else if inner.chars().any(|c| c.is_ascii_uppercase()) {
                Slot::Placeholder(inner)
            } else {
                Slot::Literal(inner)
            }
        })
        .collect()
}

/// Completions of a partly typed line: whole lines that extend it (the last word completed),
/// sorted and without duplicates. Paths complete from the file system.
pub fn complete(line: &str) -> Vec<String> {
    // Words typed so far; the last one is being completed (empty after a trailing space).
    let Ok(mut words) = tokenize(line) else {
        return Vec::new();
    };
    if line.is_empty() || line.ends_with([' ', '\t']) {
        words.push(String::new());
    }
    let current = words.pop().unwrap_or_default();
    let head: Vec<String> = words.iter().map(|w| quote(w)).collect();
    let prefix = if head.is_empty() {
        String::new()
    } else {
        format!("{} ", head.join(" "))
    };
    let lower = current.to_lowercase();
    let mut out: Vec<String> = Vec::new();
    let mut push = |cand: &str| {
        let line = format!("{prefix}{}", quote(cand));
        if !out.contains(&line) {
            out.push(line);
        }
    };
    if words.is_empty() {
        for c in COMMANDS {
            if c.name.starts_with(&lower) {
                push(c.name);
            }
        }
        out.sort();
        return out;
    }
    let Some(c) = spec(&words[0]) else {
        return Vec::new();
    };
    let pos = words.len() - 1; // index of the current word among the arguments
    for form in c.forms {
        let sl = slots(form.usage);
        // Earlier arguments must match this form's literals.
        let fits = words[1..].iter().zip(&sl).all(|(w, s)| match s {
            Slot::Literal(l) => l.eq_ignore_ascii_case(w),
            Slot::Choice(ch) => ch.iter().any(|c| c.eq_ignore_ascii_case(w)),
            Slot::Placeholder(_) => true,
        });
        if !fits {
            continue;
        }
        match sl.get(pos) {
            Some(Slot::Literal(l)) if l.starts_with(&lower) => push(l),
            Some(Slot::Choice(ch)) => {
                for c in ch {
                    if c.starts_with(&lower) && !c.starts_with(['+', '-']) {
                        push(c);
                    }
                }
            }
            Some(Slot::Placeholder(p)) => match *p {
                "NAME" if c.name == "level" => {
                    for l in Level::ALL {
                        if l.short_name().to_lowercase().starts_with(&lower) {
                            push(l.short_name());
                        }
                    }
                }
                "COMMAND" => {
                    for c in COMMANDS {
                        if c.name.starts_with(&lower) {
                            push(c.name);
                        }
                    }
                }
                p if p.starts_with("PATH") => {
                    for cand in complete_path(&current) {
                        push(&cand);
                    }
                }
                _ => {}
            },
            _ => {}
        }
    }
    out.sort();
    out
}

/// File-system completions of a partly typed path (folders end in `/`); hidden entries only when
/// the typed name starts with a dot.
fn complete_path(partial: &str) -> Vec<String> {
    let (dir, stem) = match partial.rfind('/') {
        Some(i) => (&partial[..=i], &partial[i + 1..]),
        None => ("", partial),
    };
    let read_from = if dir.is_empty() { "." } else { dir };
    let Ok(entries) = std::fs::read_dir(read_from) else {
        return Vec::new();
    };
    let mut out: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            if !name.starts_with(stem) || (name.starts_with('.') && !stem.starts_with('.')) {
                return None;
            }
            let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false) || e.path().is_dir();
            Some(format!("{dir}{name}{}", if is_dir { "/" } else { "" }))
        })
        .collect();
    out.sort();
    out.truncate(200);
    out
}
