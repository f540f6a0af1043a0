//! The one table of commands ([`COMMANDS`]): every command's name, aliases, forms and details,
//! and what is generated from it: `help` text and command-line completion.

use super::command::quote;
use super::parse::tokenize;
use crate::env::babyai::Level;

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
        forms: &[
            f("recon [frame]", "decode the skills up to the shown frame back to language"),
            f("recon all", "decode every skill of the shown rollout or episode"),
        ],
        details: "The skill runs are read in groups of K (the decoder's reconstruction options); the reconstruction is the mean of the groups' decodings. Shows the rank of the instruction among the dataset's instructions beside the chance rank, the five nearest with their cosine deltas, and whether the reconstruction identifies the instruction. A `recon` follows the frame as it is scrubbed (needs a checkpoint with a skill decoder).",
    },
    CommandSpec {
        name: "map",
        aliases: &[],
        forms: &[f("map", "the skill-word correlation map on the loaded data")],
        details: "For every step, the words of the episode's instruction (minus stop words) are counted for the code in force; prints each code's top words and the code-word mutual information.",
    },
    CommandSpec {
        name: "code",
        aliases: &[],
        forms: &[f("code N", "where the loaded dataset uses skill code N")],
        details: "The dataset steps with code N in force (as `codebook data` counts them), the episodes and instructions that use it, most steps first, and its runs of consecutive steps (needs a checkpoint with skills and a dataset).",
    },
    CommandSpec {
        name: "context",
        aliases: &[],
        forms: &[f("context", "the steps a Decision Transformer reads at the shown frame")],
        details: "A DT policy (lang-dt, lisa, lisa-init, lcsd-dt) chooses each action from its episode's last K steps: their states, the actions taken and each step's condition (the instruction's embedding, or the skill code in force). Lists that window at the shown frame of the rollout or episode, oldest first, with the action chosen at the newest step; it follows the frame as it is scrubbed. Needs a DT checkpoint.",
    },
    CommandSpec {
        name: "embedding",
        aliases: &["emb"],
        forms: &[f("embedding [N]", "2-D PCA of the codebook and N sampled encoder outputs (default 1000)")],
        details: "Runs the skill encoder over every step of the loaded dataset, keeps a seeded sample (seed 0) of N skill-choosing steps and projects their outputs and the code vectors onto the first two principal axes; reports the variance explained and the codes used and dead (never chosen on the dataset). Needs a checkpoint with skills and a dataset.",
    },
    CommandSpec {
        name: "compare",
        aliases: &[],
        forms: &[f("compare PATH", "a second checkpoint beside the loaded one, on the loaded data")],
        details: "Both checkpoints are measured on the loaded dataset: codes used, perplexity, the words that mark each code (highest lift) and the reconstruction's retrieval against chance. Checkpoints trained on another level than each other or the data, or reading instructions through other text encoders, are refused.",
    },
    CommandSpec {
        name: "export",
        aliases: &[],
        forms: &[
            f("export heatmap PATH.png [raw|per-code|per-word]", "write the skill-word map as a PNG"),
            f("export codebook PATH.png", "write the code usage chart as a PNG"),
            f("export embedding PATH.png", "write the embedding view as a PNG"),
            f("export compare PATH.png", "write the comparison as a PNG"),
        ],
        details: "The heatmap defaults to per-code normalisation; `map` (or `embedding`) is computed first when needed; `export compare` needs a `compare PATH` first.",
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

/// The table entry of a command name or alias (case-insensitive).
pub fn spec(name: &str) -> Option<&'static CommandSpec> {
    let lower = name.to_lowercase();
    COMMANDS
        .iter()
        .find(|c| c.name == lower || c.aliases.contains(&lower.as_str()))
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
