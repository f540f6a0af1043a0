//! The one parser of the command language: [`tokenize`] splits a line into words (see
//! `command.rs` for the quoting rules), [`parse`] turns the words into a [`Command`], and a
//! [`ParseError`] names what is wrong, with the closest valid word and the command's usage.

use super::command::*;
use super::embedding::{EMBEDDING_SAMPLE, MAX_EMBEDDING_SAMPLE};
use super::spec::{spec, COMMANDS};
use crate::env::babyai::Level;
use crate::eval::MapNorm;
use crate::suggest::edit_distance;
use std::fmt;
use std::path::PathBuf;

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

/// A line a front end read, parsed once, at the edge (the TUI's or the GUI's command line, a
/// script line): what [`crate::session::Worker`] and [`crate::session::Session::apply_input`]
/// take, so that nothing behind the edge parses text again.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// A command.
    Command(Command),
    /// A blank or `#` comment line (trimmed): an empty ok outcome, not logged.
    Comment(String),
    /// A line that is not a command (trimmed): an error outcome, logged like any other.
    Invalid { line: String, error: ParseError },
}

impl Input {
    /// Parses `line` ([`is_comment`], then [`parse`]).
    pub fn read(line: &str) -> Input {
        if is_comment(line) {
            return Input::Comment(line.trim().to_string());
        }
        match parse(line) {
            Ok(cmd) => Input::Command(cmd),
            Err(error) => Input::Invalid {
                line: line.trim().to_string(),
                error,
            },
        }
    }

    /// The line as a front end shows it while it runs (a command in its canonical form).
    pub fn line(&self) -> String {
        match self {
            Input::Command(c) => c.to_string(),
            Input::Comment(l) | Input::Invalid { line: l, .. } => l.clone(),
        }
    }
}

impl From<Command> for Input {
    fn from(c: Command) -> Self {
        Input::Command(c)
    }
}

/// Whether a script line is blank or a `#` comment.
pub fn is_comment(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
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
            let scope = match w.get(1) {
                None => ReconScope::Frame,
                Some(k) => match keyword(k, &["frame", "all"], "a part to decode", name)? {
                    "all" => ReconScope::All,
                    _ => ReconScope::Frame,
                },
            };
            no_more(w, 2, name)?;
            Command::Recon(scope)
        }
        "map" => {
            no_more(w, 1, name)?;
            Command::Map
        }
        "context" => {
            no_more(w, 1, name)?;
            Command::Context
        }
        "code" => {
            let n = number(need(w, 1, "code N", name)?, "the code", name)?;
            no_more(w, 2, name)?;
            Command::Code(n)
        }
        "embedding" => {
            let n = match w.get(1) {
                None => EMBEDDING_SAMPLE,
                Some(s) => {
                    let n: usize = number(s, "the number of sampled encoder outputs", name)?;
                    if n == 0 || n > MAX_EMBEDDING_SAMPLE {
                        return Err(err(format!("the number of sampled encoder outputs must be between 1 and {MAX_EMBEDDING_SAMPLE}, got {n}"), Some(name)));
                    }
                    n
                }
            };
            no_more(w, 2, name)?;
            Command::Embedding(n)
        }
        "compare" => {
            let path = PathBuf::from(need(w, 1, "the checkpoint PATH to compare with", name)?);
            no_more(w, 2, name)?;
            Command::Compare(path)
        }
        "export" => {
            let what = keyword(
                need(
                    w,
                    1,
                    "what to export ('heatmap', 'codebook', 'embedding' or 'compare')",
                    name,
                )?,
                &["heatmap", "codebook", "embedding", "compare"],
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
                match what {
                    "embedding" => Command::ExportEmbedding(path),
                    "compare" => Command::ExportCompare(path),
                    _ => Command::ExportCodebook(path),
                }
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
