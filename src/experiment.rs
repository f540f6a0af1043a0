//! The paper's BabyAI comparison (SPEC.md §5, Table 1) on our implementation, as an experiment
//! that outlives one sitting.
//!
//! **The protocol** ([`Protocol`], a TOML file such as `docs/experiment/protocol.toml`) says what
//! is trained and how it is evaluated: levels, methods with their number of training seeds (and
//! optionally the levels they run on), bot demonstrations per level, the text encoder, a base
//! training configuration (a [`TrainConfig`], inline as `[train]` or in `train_file`; its
//! `model.method` and `seed` are set per cell), evaluation episodes, samplers and seed, and
//! held-out demonstrations for language retrieval.
//!
//! **A cell** is (level, method, training seed). Its *protocol hash* ([`Plan::hash`]) is the
//! SHA-256 of a canonical JSON of everything that determines the cell's result except the
//! method and the seed: the resolved training configuration (method, seed and the logging
//! cadence blanked), demonstrations, encoder, held-out set and evaluation settings. Renaming
//! the protocol, adding levels, methods or seeds keeps the hash; changing a training field or
//! an evaluation setting changes it.
//!
//! **The results file** (`docs/experiment/results.jsonl` by default, committed) is the source
//! of truth: one [`Row`] per finished cell, appended with one write and an fsync. `run` skips
//! every cell that already has a row with its (level, method, seed, protocol hash), resumes an
//! unfinished training run from its checkpoint, and reuses finished evaluations. A crash can at
//! worst leave a partial last line: the reader ignores it with a warning and the next append
//! removes it. `table` regenerates the Markdown tables from the rows (rows of other protocols
//! are counted in a note, never mixed in) and can replace the block between
//! [`TABLE_BEGIN`] and [`TABLE_END`] in the README.
//!
//! The work folder (`--out`, not committed) holds the data and the runs:
//!
//! ```text
//! OUT/data/LEVEL-N/                           N training demonstrations, level seeds 0..N
//! OUT/data/LEVEL-heldout-H/                   H demonstrations from seed 500,000,000 (retrieval)
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/         training run (config.toml, metrics.jsonl, ckpt/)
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/train_done.json   written when training ended
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/eval/SAMPLER/     summary.json, episodes.jsonl
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/heldout.json      retrieval and skills on held-out data
//! ```
//!
//! **Step caps.** Every evaluation reports success under the level's own step limit and under
//! LISA's cap, twice the longest demonstration of the level's training data (SPEC.md §9).
//!
//! The format of the first session's experiment (one folder, `experiment.json`, rows without a
//! protocol hash) is kept readable in [`v1`].

use crate::data::{write_bot_dataset, Dataset, GenConfig};
use crate::env::babyai::Level;
use crate::eval::{
    self, cap_result, CapResult, EpisodeRecord, EvalOptions, EvalSummary, LisaCap,
    LoadedCheckpoint, Outcome,
};
use crate::model::{Method, SamplerSpec};
use crate::train::{train, CheckpointMeta, TrainConfig, TrainOptions};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// First level seed of the held-out retrieval demonstrations: far from the training seeds
/// (`0..N`) and outside the evaluation range `[1e9, 2e9)`.
pub const HELDOUT_SEED: u64 = 500_000_000;
/// First level seed of the training demonstrations.
pub const DATA_SEED: u64 = 0;
/// `format` of a results row.
pub const ROW_FORMAT: &str = "lcsd-experiment-row";
/// Its version (the first session's rows, without `format`, are version 1: [`v1`]).
pub const ROW_VERSION: u32 = 2;
/// The committed results file.
pub const DEFAULT_RESULTS: &str = "docs/experiment/results.jsonl";
/// The committed protocol.
pub const DEFAULT_PROTOCOL: &str = "docs/experiment/protocol.toml";
/// Marker lines around the generated tables in the README.
pub const TABLE_BEGIN: &str = "<!-- experiment-table:begin -->";
pub const TABLE_END: &str = "<!-- experiment-table:end -->";
/// The method name of the uniformly random floor's cells.
pub const RANDOM: &str = "random";
/// What the canonical protocol JSON is tagged with (part of the hash).
const HASH_FORMAT: &str = "lcsd-experiment-protocol/2";

/// Everything that can go wrong in an experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Data(#[from] crate::data::DataError),
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    #[error("{}: {msg}", .path.display())]
    File { path: PathBuf, msg: String },
    #[error("{0}")]
    Config(String),
}

type Result<T> = std::result::Result<T, ExperimentError>;

fn file_err(path: &Path, msg: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File {
        path: path.to_path_buf(),
        msg: msg.to_string(),
    }
}

fn config_err(msg: impl Into<String>) -> ExperimentError {
    ExperimentError::Config(msg.into())
}

/// A configuration file (the protocol, its `train_file`), read whole through
/// [`crate::limits::MAX_CONFIG_FILE_BYTES`].
fn read_config(path: &Path) -> Result<String> {
    crate::limits::read_to_string_bounded(
        path,
        crate::limits::MAX_CONFIG_FILE_BYTES,
        "MAX_CONFIG_FILE_BYTES",
    )
    .map_err(|e| file_err(path, e))
}

/// A JSON file this module wrote to reuse later (`train_done.json`, `heldout.json`), read
/// through [`crate::limits::MAX_JSON_FILE_BYTES`]: `None` when it is missing, unreadable or
/// does not parse (it is then made again), an error when it is over the limit (something else
/// stands there: a file lcsd never writes, a device).
fn read_cached<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<T>> {
    match crate::limits::read_json_file_bounded(path) {
        Ok(t) => Ok(serde_json::from_str(&t).ok()),
        Err(e) if e.kind() == std::io::ErrorKind::FileTooLarge => Err(file_err(path, e)),
        Err(_) => Ok(None),
    }
}

// ---------------------------------------------------------------------------------------------
// The protocol

/// One `[[methods]]` entry of a protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodPlan {
    /// A method preset (`lcsd`, `lang-diffusion`, `diffusion-lisa`, ...).
    pub method: String,
    /// Training seeds `0..seeds`.
    pub seeds: u64,
    /// The levels it runs on (default: all of the protocol's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub levels: Option<Vec<String>>,
}

/// The protocol file (TOML).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Protocol {
    /// A short name, recorded in every row (not part of the hash).
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// BabyAI levels (short names or gym ids).
    pub levels: Vec<String>,
    pub methods: Vec<MethodPlan>,
    /// Bot demonstrations per level (the paper: 10,000), level seeds `0..demos`.
    pub demos: u64,
    /// Per-level exceptions to `demos`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub level_demos: BTreeMap<String, u64>,
    /// Text encoder spec (`builtin`, `bert:PATH`, `clip:PATH`); replaces `train.text_encoder`.
    pub encoder: String,
    /// Evaluation episodes per run and sampler.
    pub eval_episodes: usize,
    /// Evaluation seed S (level seeds `1e9 + S · 1e6 ..`).
    #[serde(default)]
    pub eval_seed: u64,
    /// Samplers (`ddpm`, `ddim:10`, ...); each run is evaluated with every one.
    pub samplers: Vec<String>,
    /// Held-out demonstrations per level for language retrieval (0 = none).
    #[serde(default)]
    pub heldout: u64,
    /// Also evaluate a uniformly random policy per level (the floor the step caps give).
    #[serde(default)]
    pub random_floor: bool,
    /// The base training configuration in a file (TOML, a `TrainConfig`), relative to the
    /// protocol file. Exclusive with `[train]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_file: Option<String>,
    /// The base training configuration inline (a `TrainConfig` table).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train: Option<toml::Table>,
}

/// A cell of the experiment: a level, a method (`None`: the uniformly random floor) and a
/// training seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Cell {
    pub level: Level,
    pub method: Option<Method>,
    pub seed: u64,
}

impl Cell {
    /// The method's name as rows record it (`random` for the floor).
    pub fn method_name(&self) -> &'static str {
        self.method.map_or(RANDOM, Method::name)
    }

    /// `LEVEL:METHOD:SEED`, as `--only` takes it.
    pub fn key(&self) -> String {
        format!(
            "{}:{}:{}",
            self.level.short_name(),
            self.method_name(),
            self.seed
        )
    }
}

/// A protocol resolved and checked: the base training configuration, the parsed levels and
/// samplers, and every cell.
#[derive(Clone, Debug)]
pub struct Plan {
    pub protocol: Protocol,
    /// Where the protocol came from (for messages and the table).
    pub source: String,
    /// The base training configuration (`text_encoder` set to the protocol's encoder).
    pub base: TrainConfig,
    pub levels: Vec<Level>,
    pub samplers: Vec<SamplerSpec>,
    /// Every cell, level by level, in the protocol's method order.
    pub cells: Vec<Cell>,
    /// Planned training seeds per (level, method name).
    pub planned: BTreeMap<(Level, String), u64>,
}

fn parse_level(s: &str) -> Result<Level> {
    Level::from_name(s).map_err(|e| config_err(e.to_string()))
}

fn parse_method(s: &str) -> Result<Option<Method>> {
    if s == RANDOM {
        return Ok(None);
    }
    s.parse::<Method>()
        .map(Some)
        .map_err(|e| config_err(format!("method {s}: {e}")))
}

impl Protocol {
    /// Reads a protocol file and resolves it ([`Protocol::resolve`]); `train_file` is relative
    /// to the protocol's folder.
    pub fn load(path: &Path) -> Result<Plan> {
        let text = read_config(path)?;
        let p = Protocol::from_toml(&text).map_err(|e| file_err(path, e))?;
        let base = path.parent().unwrap_or(Path::new("."));
        p.resolve(base, &path.display().to_string())
            .map_err(|e| match e {
                ExperimentError::Config(m) => file_err(path, m),
                e => e,
            })
    }

    /// Parses the TOML of a protocol (unknown keys are errors).
    pub fn from_toml(text: &str) -> std::result::Result<Protocol, String> {
        toml::from_str(text).map_err(|e| e.to_string())
    }

    /// Demonstrations for `level`.
    pub fn demos_for(&self, level: Level) -> u64 {
        self.level_demos
            .get(level.short_name())
            .or_else(|| self.level_demos.get(level.gym_id()))
            .copied()
            .unwrap_or(self.demos)
    }

    /// Checks the protocol and resolves the training configuration (`base_dir`: where
    /// `train_file` is looked for; `source`: the protocol's name in messages).
    pub fn resolve(&self, base_dir: &Path, source: &str) -> Result<Plan> {
        if self.name.trim().is_empty() {
            return Err(config_err("`name` must not be empty"));
        }
        let levels = self
            .levels
            .iter()
            .map(|l| parse_level(l))
            .collect::<Result<Vec<_>>>()?;
        if levels.is_empty() {
            return Err(config_err("`levels` must name at least one level"));
        }
        for (i, l) in levels.iter().enumerate() {
            if levels[..i].contains(l) {
                return Err(config_err(format!(
                    "level {} is listed twice",
                    l.short_name()
                )));
            }
        }
        for k in self.level_demos.keys() {
            let l = parse_level(k)?;
            if !levels.contains(&l) {
                return Err(config_err(format!(
                    "`level_demos` names {k}, which is not one of the protocol's levels"
                )));
            }
        }
        for l in &levels {
            let d = self.demos_for(*l);
            if d == 0 || d >= HELDOUT_SEED {
                return Err(config_err(format!(
                    "{} demonstrations for {}: must be in 1..{HELDOUT_SEED} (the held-out seeds start there)",
                    d,
                    l.short_name()
                )));
            }
        }
        if HELDOUT_SEED + self.heldout > crate::eval::EVAL_SEED_BASE {
            return Err(config_err(format!(
                "`heldout` {} would reach the evaluation seeds",
                self.heldout
            )));
        }
        if self.eval_episodes == 0 {
            return Err(config_err("`eval_episodes` must be at least 1"));
        }
        eval::eval_seeds(self.eval_seed, self.eval_episodes, None)?;
        // The base training configuration.
        let mut base = match (&self.train_file, &self.train) {
            (Some(_), Some(_)) => {
                return Err(config_err(
                    "give the training configuration either inline (`[train]`) or in `train_file`, not both",
                ))
            }
            (Some(f), None) => {
                let p = base_dir.join(f);
                let text = read_config(&p)?;
                TrainConfig::from_toml(&text).map_err(|e| file_err(&p, e))?
            }
            (None, Some(t)) => {
                let text = toml::to_string(t)
                    .map_err(|e| config_err(format!("[train]: cannot print: {e}")))?;
                TrainConfig::from_toml(&text).map_err(|e| config_err(format!("[train]: {e}")))?
            }
            (None, None) => TrainConfig::default(),
        };
        base.text_encoder = self.encoder.clone();
        base.validate()
            .map_err(|e| config_err(format!("the training configuration: {e}")))?;
        // Samplers.
        let steps = base.model.diffusion_steps;
        let samplers = self
            .samplers
            .iter()
            .map(|s| eval::parse_sampler(s, steps))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        if samplers.is_empty() {
            return Err(config_err("`samplers` must name at least one sampler"));
        }
        for (i, s) in samplers.iter().enumerate() {
            if samplers[..i].contains(s) {
                return Err(config_err(format!(
                    "sampler {} is listed twice",
                    self.samplers[i]
                )));
            }
        }
        // Cells.
        let mut methods: Vec<(Method, u64, Vec<Level>)> = Vec::new();
        for m in &self.methods {
            let method = parse_method(&m.method)?.ok_or_else(|| {
                config_err("`random` is not a method to train; set `random_floor = true`")
            })?;
            if m.seeds == 0 {
                return Err(config_err(format!(
                    "method {}: `seeds` must be at least 1",
                    m.method
                )));
            }
            if methods.iter().any(|(x, _, _)| *x == method) {
                return Err(config_err(format!(
                    "method {} is listed twice",
                    method.name()
                )));
            }
            let on = match &m.levels {
                None => levels.clone(),
                Some(ls) => {
                    let v = ls
                        .iter()
                        .map(|l| parse_level(l))
                        .collect::<Result<Vec<_>>>()?;
                    if let Some(l) = v.iter().find(|l| !levels.contains(l)) {
                        return Err(config_err(format!(
                            "method {}: level {} is not one of the protocol's levels",
                            m.method,
                            l.short_name()
                        )));
                    }
                    if v.is_empty() {
                        return Err(config_err(format!(
                            "method {}: `levels` is empty",
                            m.method
                        )));
                    }
                    v
                }
            };
            methods.push((method, m.seeds, on));
        }
        if methods.is_empty() {
            return Err(config_err("`methods` must name at least one method"));
        }
        let mut cells = Vec::new();
        let mut planned = BTreeMap::new();
        for &level in &levels {
            for (method, seeds, on) in &methods {
                if !on.contains(&level) {
                    continue;
                }
                planned.insert((level, method.name().to_string()), *seeds);
                for seed in 0..*seeds {
                    cells.push(Cell {
                        level,
                        method: Some(*method),
                        seed,
                    });
                }
            }
            if self.random_floor {
                planned.insert((level, RANDOM.to_string()), 1);
                cells.push(Cell {
                    level,
                    method: None,
                    seed: 0,
                });
            }
        }
        Ok(Plan {
            protocol: self.clone(),
            source: source.to_string(),
            base,
            levels,
            samplers,
            cells,
            planned,
        })
    }
}

/// `value` as JSON text with every object's keys sorted and no blanks: the same text for the
/// same content whatever the serializer's key order.
pub fn canonical_json(value: &serde_json::Value) -> String {
    fn walk(v: &serde_json::Value, out: &mut String) {
        match v {
            serde_json::Value::Object(m) => {
                let mut keys: Vec<&String> = m.keys().collect();
                keys.sort();
                out.push('{');
                for (i, k) in keys.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    out.push_str(&serde_json::Value::String((*k).clone()).to_string());
                    out.push(':');
                    walk(&m[*k], out);
                }
                out.push('}');
            }
            serde_json::Value::Array(a) => {
                out.push('[');
                for (i, x) in a.iter().enumerate() {
                    if i > 0 {
                        out.push(',');
                    }
                    walk(x, out);
                }
                out.push(']');
            }
            other => out.push_str(&other.to_string()),
        }
    }
    let mut s = String::new();
    walk(value, &mut s);
    s
}

impl Plan {
    /// The training configuration of a cell: the base with the cell's method and seed.
    pub fn train_config(&self, method: Method, seed: u64) -> TrainConfig {
        let mut tc = self.base.clone();
        tc.model.method = method;
        tc.seed = seed;
        tc
    }

    /// The canonical description the protocol hash of `level`'s cells is computed from.
    pub fn canonical(&self, level: Level) -> serde_json::Value {
        let mut train = serde_json::to_value(&self.base).unwrap_or(serde_json::Value::Null);
        if let Some(t) = train.as_object_mut() {
            // Set per cell, or not part of the result.
            for k in ["seed", "log_every", "checkpoint_every"] {
                t.insert(k.into(), serde_json::Value::Null);
            }
            if let Some(m) = t.get_mut("model").and_then(|m| m.as_object_mut()) {
                m.insert("method".into(), serde_json::Value::Null);
            }
        }
        let steps = self.base.model.diffusion_steps;
        let mut samplers: Vec<String> = self
            .samplers
            .iter()
            .map(|s| eval::sampler_slug(s, steps))
            .collect();
        samplers.sort();
        serde_json::json!({
            "format": HASH_FORMAT,
            "train": train,
            "text_encoder": self.protocol.encoder,
            "demos": self.protocol.demos_for(level),
            "data_seed": DATA_SEED,
            "heldout": self.protocol.heldout,
            "heldout_seed": HELDOUT_SEED,
            "eval": {
                "episodes": self.protocol.eval_episodes,
                "seed": self.protocol.eval_seed,
                "samplers": samplers,
                "chunk": eval::CHUNK,
                "caps": ["level", "lisa: 2 x the longest training demonstration"],
            },
        })
    }

    /// The protocol hash of `level`'s cells (hex SHA-256 of [`Plan::canonical`]).
    pub fn hash(&self, level: Level) -> String {
        let text = canonical_json(&self.canonical(level));
        let d = Sha256::digest(text.as_bytes());
        d.iter().fold(String::with_capacity(64), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
    }

    /// The planned training seeds of `method` on `level` (0: not planned).
    pub fn planned_seeds(&self, level: Level, method: &str) -> u64 {
        self.planned
            .get(&(level, method.to_string()))
            .copied()
            .unwrap_or(0)
    }

    /// Whether `row` belongs to this protocol (a level of it and that level's hash).
    pub fn owns(&self, row: &Row) -> bool {
        parse_level(&row.level)
            .is_ok_and(|l| self.levels.contains(&l) && row.protocol_hash == self.hash(l))
    }

    /// Sampler display names (`DDPM-50`, `DDIM-10`) in protocol order.
    pub fn sampler_names(&self) -> Vec<String> {
        let steps = self.base.model.diffusion_steps;
        self.samplers
            .iter()
            .map(|s| eval::sampler_name(s, steps))
            .collect()
    }
}

// ---------------------------------------------------------------------------------------------
// Rows and the results file

/// Training figures of a row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainFigures {
    /// Wall time of training, all sessions of a resumed run together.
    pub seconds: f64,
    /// Whether `seconds` is partly estimated from the metrics log (a resumed run).
    #[serde(default)]
    pub seconds_approximate: bool,
    /// Optimizer steps.
    pub iterations: u64,
    /// Transitions seen by the optimizer.
    pub transitions: u64,
    /// Whether `transitions` is estimated (mean logged batch × iterations) because the metrics
    /// log has no running total.
    #[serde(default)]
    pub transitions_estimated: bool,
    /// What ended training (`max_iterations`, `epochs`, `max_minutes`).
    pub stopped_by: String,
}

/// The evaluation figures of one sampler.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SamplerFigures {
    /// `ddpm-50`, `ddim-10`, or `random` for the floor.
    pub sampler: String,
    /// `DDPM-50`, `DDIM-10`, `uniformly random actions`.
    pub name: String,
    pub episodes: usize,
    pub seconds: f64,
    /// Success under the level's step limit, then LISA's cap.
    pub caps: Vec<CapResult>,
    pub mean_steps: f64,
    pub mean_return: f64,
    /// Codebook usage of the skills chosen during the evaluation (`None` without skills).
    pub codes_used: Option<usize>,
    pub perplexity: Option<f64>,
    pub collapsed: Option<bool>,
    /// Plug-in MI(code; instruction word) on the evaluation episodes, bits.
    pub mi_bits: Option<f64>,
}

impl SamplerFigures {
    /// The figures under cap `"level"` or `"lisa"`.
    pub fn cap(&self, cap: &str) -> Option<&CapResult> {
        self.caps.iter().find(|c| c.cap == cap)
    }
}

/// Figures on the held-out demonstrations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeldoutFigures {
    pub episodes: usize,
    /// Distinct instructions: the retrieval candidates.
    pub instructions: usize,
    /// Retrieval of the true instruction from the decoder's reconstruction (`None` without a
    /// decoder).
    pub retrieval_top1: Option<f64>,
    pub retrieval_top5: Option<f64>,
    /// What guessing gives: 1 / instructions and min(5, instructions) / instructions.
    pub chance_top1: f64,
    pub chance_top5: f64,
    pub recon_cosine: Option<f64>,
    /// Plug-in MI(code; instruction word) of the skills the encoder picks on the held-out
    /// demonstrations, bits.
    pub mi_bits: Option<f64>,
    pub codes_used: Option<usize>,
    pub perplexity: Option<f64>,
    pub collapsed: Option<bool>,
}

/// One finished cell: a line of the results file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub format: String,
    pub version: u32,
    /// Short level name (`GoToSeq`).
    pub level: String,
    /// Method preset name, or `random` for the floor.
    pub method: String,
    /// Training seed.
    pub seed: u64,
    /// The protocol's name.
    pub protocol: String,
    /// The protocol hash of the cell ([`Plan::hash`]).
    pub protocol_hash: String,
    /// `git rev-parse HEAD` where the cell ran, or `unknown`.
    pub commit: String,
    /// Whether tracked files differed from that commit (`None`: unknown).
    #[serde(default)]
    pub commit_dirty: Option<bool>,
    pub lcsd_version: String,
    /// When the row was written (UTC, RFC 3339) and as Unix seconds.
    pub timestamp: String,
    pub unix_s: u64,
    /// The run folder, relative to the work folder (`None` for the random floor).
    #[serde(default)]
    pub run_dir: Option<String>,
    /// Training (`None` for the random floor).
    pub train: Option<TrainFigures>,
    /// Wall time of the evaluations (all samplers).
    pub eval_seconds: f64,
    /// LISA's step cap of the level.
    pub lisa_cap: LisaCap,
    /// One entry per sampler, in protocol order.
    pub eval: Vec<SamplerFigures>,
    /// Held-out figures (`None`: no held-out set, or the random floor).
    pub heldout: Option<HeldoutFigures>,
    /// Mean run length of the selected skills in training, when the metrics log has
    /// `mean_run_length` (its last value).
    #[serde(default)]
    pub mean_run_length: Option<f64>,
}

impl Row {
    /// The figures of the sampler with slug `sampler`; the random floor's only entry for any.
    pub fn sampler(&self, sampler: &str) -> Option<&SamplerFigures> {
        if self.method == RANDOM {
            return self.eval.first();
        }
        self.eval.iter().find(|e| e.sampler == sampler)
    }

    fn matches(&self, cell: &Cell, hash: &str) -> bool {
        self.level == cell.level.short_name()
            && self.method == cell.method_name()
            && self.seed == cell.seed
            && self.protocol_hash == hash
    }
}

/// A results file read back.
#[derive(Clone, Debug, Default)]
pub struct Results {
    pub rows: Vec<Row>,
    /// Rows of the first session's format ([`v1::RunResult`]).
    pub legacy: Vec<v1::RunResult>,
    /// Problems that did not stop the reading (a partial last line).
    pub warnings: Vec<String>,
}

enum Parsed {
    Row(Box<Row>),
    Legacy(Box<v1::RunResult>),
}

fn parse_line(line: &str) -> std::result::Result<Parsed, String> {
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    if v.get("format").and_then(|f| f.as_str()) == Some(ROW_FORMAT) {
        let r: Row = serde_json::from_value(v).map_err(|e| format!("not a valid row: {e}"))?;
        if r.version != ROW_VERSION {
            return Err(format!(
                "row version {} (this build reads {ROW_VERSION})",
                r.version
            ));
        }
        Ok(Parsed::Row(Box::new(r)))
    } else {
        serde_json::from_value::<v1::RunResult>(v)
            .map(|r| Parsed::Legacy(Box::new(r)))
            .map_err(|e| format!("neither a row of format {ROW_FORMAT:?} nor a v1 row: {e}"))
    }
}

/// Reads a results file. A missing file is an empty one. Blank lines are skipped. A last line
/// without its newline that does not parse (an interrupted write) is left out with a warning;
/// any other bad line is an error `FILE:LINE: problem`.
///
/// The file is read one line at a time, each at most [`crate::limits::MAX_LINE_BYTES`]; a
/// longer line (a corrupt file, a device) is refused naming the file, the line and the limit.
pub fn read_results(path: &Path) -> Result<Results> {
    use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Results::default()),
        Err(e) => return Err(file_err(path, format!("reading: {e}"))),
    };
    let mut reader = std::io::BufReader::new(file);
    let mut buf = Vec::new();
    let mut out = Results::default();
    for no in 1.. {
        let newline = match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES)
            .map_err(|e| file_err(path, format!("reading: {e}")))?
        {
            LineRead::Eof => break,
            LineRead::Line { newline } => newline,
            LineRead::TooLong => {
                return Err(file_err(
                    path,
                    format!(
                        "line {no}: {}",
                        crate::limits::line_too_long("a results file")
                    ),
                ));
            }
        };
        let text = String::from_utf8_lossy(&buf);
        let line = text.strip_suffix('\r').unwrap_or(&text);
        if line.trim().is_empty() {
            continue;
        }
        match parse_line(line) {
            Ok(Parsed::Row(r)) => out.rows.push(*r),
            Ok(Parsed::Legacy(r)) => out.legacy.push(*r),
            Err(e) if !newline => out.warnings.push(format!(
                "{}:{no}: incomplete last line ignored (an interrupted write?): {e}; the next row appended removes it",
                path.display()
            )),
            Err(e) => {
                return Err(file_err(path, format!("line {no}: {e}")));
            }
        }
    }
    Ok(out)
}

/// Appends `row` to the results file as one line, with a single write and an fsync. A partial
/// last line left by an interrupted write is cut off first (the returned warnings say so); a
/// complete last line without its newline gets one.
pub fn append_row(path: &Path, row: &Row) -> Result<Vec<String>> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, format!("creating: {e}")))?;
    }
    let mut warnings = Vec::new();
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| file_err(path, format!("opening: {e}")))?;
    // Only the last line is read: its last byte, and when that is not a newline, at most
    // MAX_LINE_BYTES before it.
    let reading = |e: std::io::Error| file_err(path, format!("reading: {e}"));
    let len = f.metadata().map_err(reading)?.len();
    let mut prefix = "";
    let mut last = [0u8];
    if len > 0 {
        f.seek(std::io::SeekFrom::Start(len - 1)).map_err(reading)?;
        f.read_exact(&mut last).map_err(reading)?;
    }
    if len > 0 && last[0] != b'\n' {
        let limit = crate::limits::MAX_LINE_BYTES as u64;
        let start = len.saturating_sub(limit + 1);
        let mut tail = Vec::with_capacity((len - start) as usize);
        f.seek(std::io::SeekFrom::Start(start)).map_err(reading)?;
        (&mut f)
            .take(len - start)
            .read_to_end(&mut tail)
            .map_err(reading)?;
        let cut = match tail.iter().rposition(|&b| b == b'\n') {
            Some(i) => start + i as u64 + 1,
            None if start == 0 => 0,
            None => {
                return Err(file_err(
                    path,
                    format!(
                        "the last line is longer than {limit} bytes (MAX_LINE_BYTES in lcsd::limits): not a results file, or a corrupt one"
                    ),
                ))
            }
        };
        let tail = String::from_utf8_lossy(&tail[(cut - start) as usize..]);
        if parse_line(tail.trim()).is_ok() {
            prefix = "\n";
        } else {
            f.set_len(cut)
                .map_err(|e| file_err(path, format!("cutting a partial last line: {e}")))?;
            warnings.push(format!(
                "{}: removed an incomplete last line of {} bytes (an interrupted write)",
                path.display(),
                len - cut
            ));
        }
    }
    let mut line = String::from(prefix);
    line.push_str(&serde_json::to_string(row).map_err(|e| file_err(path, e))?);
    line.push('\n');
    f.seek(std::io::SeekFrom::End(0))
        .map_err(|e| file_err(path, format!("seeking: {e}")))?;
    f.write_all(line.as_bytes())
        .map_err(|e| file_err(path, format!("appending: {e}")))?;
    f.sync_all()
        .map_err(|e| file_err(path, format!("syncing: {e}")))?;
    Ok(warnings)
}

// ---------------------------------------------------------------------------------------------
// Selecting cells

/// Which cells to run: explicit `LEVEL:METHOD:SEED` keys, or filters (all `None`: every cell).
#[derive(Clone, Debug, Default)]
pub struct CellFilter {
    pub only: Option<Vec<String>>,
    pub levels: Option<Vec<String>>,
    pub methods: Option<Vec<String>>,
    pub seeds: Option<Vec<u64>>,
}

impl CellFilter {
    /// The plan's cells this filter keeps; names that match nothing in the plan are errors.
    pub fn select(&self, plan: &Plan) -> Result<Vec<Cell>> {
        let levels = self
            .levels
            .as_ref()
            .map(|v| v.iter().map(|l| parse_level(l)).collect::<Result<Vec<_>>>())
            .transpose()?;
        let methods = self
            .methods
            .as_ref()
            .map(|v| {
                v.iter()
                    .map(|m| parse_method(m).map(|x| x.map_or(RANDOM, Method::name)))
                    .collect::<Result<Vec<_>>>()
            })
            .transpose()?;
        if let Some(ls) = &levels {
            if let Some(l) = ls.iter().find(|l| !plan.levels.contains(l)) {
                return Err(config_err(format!(
                    "--levels {}: not a level of the protocol",
                    l.short_name()
                )));
            }
        }
        if let Some(ms) = &methods {
            if let Some(m) = ms
                .iter()
                .find(|m| !plan.cells.iter().any(|c| c.method_name() == **m))
            {
                return Err(config_err(format!(
                    "--methods {m}: not a method of the protocol"
                )));
            }
        }
        let only = self
            .only
            .as_ref()
            .map(|keys| {
                keys.iter()
                    .map(|k| {
                        let parts: Vec<&str> = k.split(':').collect();
                        let [l, m, s] = parts.as_slice() else {
                            return Err(config_err(format!(
                                "--only {k}: expected LEVEL:METHOD:SEED"
                            )));
                        };
                        let cell = Cell {
                            level: parse_level(l)?,
                            method: parse_method(m)?,
                            seed: s.parse().map_err(|_| {
                                config_err(format!("--only {k}: '{s}' is not a seed"))
                            })?,
                        };
                        if !plan.cells.contains(&cell) {
                            return Err(config_err(format!(
                                "--only {k}: not a cell of the protocol"
                            )));
                        }
                        Ok(cell)
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .transpose()?;
        Ok(plan
            .cells
            .iter()
            .copied()
            .filter(|c| only.as_ref().is_none_or(|o| o.contains(c)))
            .filter(|c| levels.as_ref().is_none_or(|l| l.contains(&c.level)))
            .filter(|c| {
                methods
                    .as_ref()
                    .is_none_or(|m| m.contains(&c.method_name()))
            })
            .filter(|c| self.seeds.as_ref().is_none_or(|s| s.contains(&c.seed)))
            .collect())
    }
}

/// The cells of `cells` without a row of their (level, method, seed, protocol hash).
pub fn pending(plan: &Plan, cells: &[Cell], rows: &[Row]) -> Vec<Cell> {
    let hashes: BTreeMap<Level, String> = plan.levels.iter().map(|&l| (l, plan.hash(l))).collect();
    cells
        .iter()
        .copied()
        .filter(|c| !rows.iter().any(|r| r.matches(c, &hashes[&c.level])))
        .collect()
}

/// A guess of a cell's wall time from finished rows: the mean over rows of the same level and
/// method, else of the same method, else (for a trained method) of trained methods on the same
/// level, else of any trained method; `None` when no row helps.
pub fn estimate_seconds(cell: &Cell, rows: &[Row]) -> Option<f64> {
    let total = |r: &Row| r.train.as_ref().map_or(0.0, |t| t.seconds) + r.eval_seconds;
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let m = cell.method_name();
    let level = cell.level.short_name();
    let pick = |f: &dyn Fn(&Row) -> bool| mean(rows.iter().filter(|r| f(r)).map(total).collect());
    let trained = cell.method.is_some();
    pick(&|r| r.method == m && r.level == level)
        .or_else(|| pick(&|r| r.method == m))
        .or_else(|| {
            trained
                .then(|| pick(&|r| r.train.is_some() && r.level == level))
                .flatten()
        })
        .or_else(|| trained.then(|| pick(&|r| r.train.is_some())).flatten())
}

// ---------------------------------------------------------------------------------------------
// Running

/// What happens (for progress output).
#[derive(Clone, Debug)]
pub enum Event<'a> {
    /// Before the first cell: the cells still to do, how many of the selection were done
    /// already, and the estimated wall time (seconds; `None` when no row helps guess).
    Plan {
        todo: &'a [Cell],
        done: usize,
        eta_s: Option<f64>,
        unknown: usize,
    },
    /// A stage of cell `index` (0-based) of `of`, with the remaining time guessed.
    Stage {
        index: usize,
        of: usize,
        cell: Cell,
        stage: String,
        eta_s: Option<f64>,
    },
    Train {
        done: u64,
        total: u64,
    },
    Eval {
        sampler: String,
        done: usize,
        total: usize,
    },
    /// A row was appended.
    Row(&'a Row),
    Warning(String),
}

/// How to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The work folder (data and runs).
    pub out: PathBuf,
    /// The results file rows are appended to.
    pub results: PathBuf,
    /// Evaluation threads (0 = all cores).
    pub threads: usize,
    pub filter: CellFilter,
    /// List the cells still to do (the [`Event::Plan`]) and stop.
    pub dry_run: bool,
}

/// What `run` did.
#[derive(Clone, Debug, Default)]
pub struct RunReport {
    /// Cells of the selection that already had a row.
    pub skipped: usize,
    /// The cells still to do when it started.
    pub todo: Vec<Cell>,
    /// Rows appended.
    pub rows: Vec<Row>,
}

/// Runs every selected cell that has no row yet and appends a row per finished cell.
pub fn run(
    plan: &Plan,
    opts: &RunOptions,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<RunReport> {
    let existing = read_results(&opts.results)?;
    for w in &existing.warnings {
        on_event(Event::Warning(w.clone()));
    }
    let selected = opts.filter.select(plan)?;
    let todo = pending(plan, &selected, &existing.rows);
    let guesses: Vec<Option<f64>> = todo
        .iter()
        .map(|c| estimate_seconds(c, &existing.rows))
        .collect();
    let eta = |from: usize| -> Option<f64> {
        let known: Vec<f64> = guesses[from..].iter().flatten().copied().collect();
        (!known.is_empty()).then(|| known.iter().sum())
    };
    on_event(Event::Plan {
        todo: &todo,
        done: selected.len() - todo.len(),
        eta_s: eta(0),
        unknown: guesses.iter().filter(|g| g.is_none()).count(),
    });
    let mut report = RunReport {
        skipped: selected.len() - todo.len(),
        todo: todo.clone(),
        rows: Vec::new(),
    };
    if opts.dry_run || todo.is_empty() {
        return Ok(report);
    }
    std::fs::create_dir_all(&opts.out)
        .map_err(|e| file_err(&opts.out, format!("creating: {e}")))?;
    let (commit, dirty) = git_commit();
    let mut levels_ready: BTreeMap<Level, LevelData> = BTreeMap::new();
    for (i, cell) in todo.iter().enumerate() {
        let of = todo.len();
        let stage = |s: String| Event::Stage {
            index: i,
            of,
            cell: *cell,
            stage: s,
            eta_s: eta(i),
        };
        if let std::collections::btree_map::Entry::Vacant(slot) = levels_ready.entry(cell.level) {
            on_event(stage(format!(
                "data: {} demonstrations{}",
                plan.protocol.demos_for(cell.level),
                if plan.protocol.heldout > 0 {
                    format!(" and {} held-out ones", plan.protocol.heldout)
                } else {
                    String::new()
                }
            )));
            slot.insert(LevelData::ensure(plan, cell.level, &opts.out)?);
        }
        let data = &levels_ready[&cell.level];
        let row = run_cell(plan, opts, cell, data, &commit, dirty, &mut |e| match e {
            Event::Stage { stage: s, .. } => on_event(stage(s)),
            e => on_event(e),
        })?;
        for w in append_row(&opts.results, &row)? {
            on_event(Event::Warning(w));
        }
        on_event(Event::Row(&row));
        report.rows.push(row);
    }
    Ok(report)
}

/// A level's datasets, made if needed.
struct LevelData {
    train: PathBuf,
    heldout: Option<PathBuf>,
    lisa_cap: LisaCap,
}

impl LevelData {
    fn ensure(plan: &Plan, level: Level, out: &Path) -> Result<LevelData> {
        let lname = level.short_name();
        let n = plan.protocol.demos_for(level);
        let train = out.join("data").join(format!("{lname}-{n}"));
        ensure_data(&train, level, n, DATA_SEED)?;
        let heldout = if plan.protocol.heldout > 0 {
            let h = out
                .join("data")
                .join(format!("{lname}-heldout-{}", plan.protocol.heldout));
            ensure_data(&h, level, plan.protocol.heldout, HELDOUT_SEED)?;
            Some(h)
        } else {
            None
        };
        let ds = Dataset::open_unverified(&train)?;
        let longest = eval::longest_episode(&ds);
        let lisa_cap = LisaCap {
            steps: longest.saturating_mul(2).max(1),
            longest_demo: Some(longest),
            source: "dataset".into(),
            note: format!(
                "2 x {longest} steps, the longest of the {n} training demonstrations of {lname}"
            ),
        };
        Ok(LevelData {
            train,
            heldout,
            lisa_cap,
        })
    }
}

/// Generates the demonstrations in `dir` unless a complete dataset of that level and size is
/// already there.
fn ensure_data(dir: &Path, level: Level, episodes: u64, seed: u64) -> Result<()> {
    if dir.join(crate::data::MANIFEST_FILE).exists() {
        let ds = Dataset::open_unverified(dir)?;
        let want = format!(
            "lcsd gen --level {} --episodes {episodes} --seed {seed}",
            level.short_name()
        );
        if ds.level() == level.gym_id() && ds.manifest().note == want {
            return Ok(());
        }
        return Err(file_err(
            dir,
            format!(
                "holds another dataset ({}, made by {:?}), not `{want}`; remove it or choose another --out",
                ds.level(),
                ds.manifest().note
            ),
        ));
    }
    let cfg = GenConfig {
        level,
        episodes,
        seed,
        threads: 0,
    };
    write_bot_dataset(&cfg, dir, false, &|| {})?;
    Ok(())
}

/// `git rev-parse HEAD` and whether tracked files differ from it; `("unknown", None)` without
/// git or outside a repository.
pub fn git_commit() -> (String, Option<bool>) {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "HEAD"]).filter(|s| !s.is_empty()) {
        Some(c) => {
            let dirty =
                run(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty());
            (c, dirty)
        }
        None => ("unknown".into(), None),
    }
}

/// UTC time of `unix_s` as RFC 3339 (`2026-12-13T08:05:00Z`).
pub fn rfc3339(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

fn now_unix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// What the training of a run ended with (`train_done.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct TrainDone {
    figures: TrainFigures,
    mean_run_length: Option<f64>,
}

const TRAIN_DONE: &str = "train_done.json";

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    // The evaluator's: temporary file beside it, fsync, rename.
    Ok(crate::eval::rollout::write_atomic(path, bytes)?)
}

/// What a run's `metrics.jsonl` says: wall time over its sessions (each session's clock starts
/// at 0), transitions, and the last `mean_run_length`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsDigest {
    /// Sum over sessions of the last logged `elapsed_s`.
    pub seconds: f64,
    pub sessions: usize,
    /// The last running total (`transitions_total` or `total_transitions`), if logged.
    pub transitions_total: Option<u64>,
    /// Mean logged `transitions` per step.
    pub mean_transitions: Option<f64>,
    pub mean_run_length: Option<f64>,
}

/// Reads `metrics.jsonl` (missing: all empty; unreadable lines are skipped), one line at a
/// time; a line longer than [`crate::limits::MAX_LINE_BYTES`] is an error naming the file, the
/// line and the limit.
pub fn metrics_digest(path: &Path) -> Result<MetricsDigest> {
    use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
    let mut d = MetricsDigest::default();
    let Ok(file) = std::fs::File::open(path) else {
        return Ok(d);
    };
    let mut reader = std::io::BufReader::new(file);
    let mut buf = Vec::new();
    let (mut last_elapsed, mut last_iter) = (None::<f64>, 0u64);
    let (mut sum_t, mut n_t) = (0f64, 0usize);
    for no in 1.. {
        match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES) {
            Ok(LineRead::Line { .. }) => {}
            Ok(LineRead::Eof) | Err(_) => break,
            Ok(LineRead::TooLong) => {
                return Err(file_err(
                    path,
                    format!(
                        "line {no}: {}",
                        crate::limits::line_too_long("a metrics log")
                    ),
                ));
            }
        }
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&buf) else {
            continue;
        };
        let it = v.get("iteration").and_then(|x| x.as_u64()).unwrap_or(0);
        if let Some(e) = v.get("elapsed_s").and_then(|x| x.as_f64()) {
            match last_elapsed {
                Some(prev) if e >= prev && it >= last_iter => {}
                Some(prev) => {
                    d.seconds += prev;
                    d.sessions += 1;
                }
                None => {}
            }
            last_elapsed = Some(e);
        }
        last_iter = it;
        if let Some(t) = v.get("transitions").and_then(|x| x.as_f64()) {
            sum_t += t;
            n_t += 1;
        }
        for k in ["transitions_total", "total_transitions"] {
            if let Some(t) = v.get(k).and_then(|x| x.as_u64()) {
                d.transitions_total = Some(t);
            }
        }
        if let Some(r) = v.get("mean_run_length").and_then(|x| x.as_f64()) {
            d.mean_run_length = Some(r);
        }
    }
    if let Some(prev) = last_elapsed {
        d.seconds += prev;
        d.sessions += 1;
    }
    d.mean_transitions = (n_t > 0).then(|| sum_t / n_t as f64);
    Ok(d)
}

#[allow(clippy::too_many_arguments)]
fn run_cell(
    plan: &Plan,
    opts: &RunOptions,
    cell: &Cell,
    data: &LevelData,
    commit: &str,
    dirty: Option<bool>,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Row> {
    let hash = plan.hash(cell.level);
    let lname = cell.level.short_name();
    let first = eval::eval_seeds(plan.protocol.eval_seed, plan.protocol.eval_episodes, None)?.start;
    let Some(method) = cell.method else {
        on_event(Event::Stage {
            index: 0,
            of: 0,
            cell: *cell,
            stage: format!(
                "uniformly random actions on {} episodes",
                plan.protocol.eval_episodes
            ),
            eta_s: None,
        });
        let t0 = Instant::now();
        let recs = random_rollouts(
            cell.level,
            first,
            plan.protocol.eval_episodes,
            plan.protocol.eval_seed,
        );
        let secs = t0.elapsed().as_secs_f64();
        let n = recs.len() as f64;
        let fig = SamplerFigures {
            sampler: RANDOM.into(),
            name: "uniformly random actions".into(),
            episodes: recs.len(),
            seconds: secs,
            caps: vec![
                cap_result(&recs, None),
                cap_result(&recs, Some(data.lisa_cap.steps)),
            ],
            mean_steps: recs.iter().map(|r| r.steps as f64).sum::<f64>() / n,
            mean_return: recs.iter().map(|r| r.ret).sum::<f64>() / n,
            codes_used: None,
            perplexity: None,
            collapsed: None,
            mi_bits: None,
        };
        let unix_s = now_unix();
        return Ok(Row {
            format: ROW_FORMAT.into(),
            version: ROW_VERSION,
            level: lname.into(),
            method: RANDOM.into(),
            seed: cell.seed,
            protocol: plan.protocol.name.clone(),
            protocol_hash: hash,
            commit: commit.into(),
            commit_dirty: dirty,
            lcsd_version: env!("CARGO_PKG_VERSION").into(),
            timestamp: rfc3339(unix_s),
            unix_s,
            run_dir: None,
            train: None,
            eval_seconds: secs,
            lisa_cap: data.lisa_cap.clone(),
            eval: vec![fig],
            heldout: None,
            mean_run_length: None,
        });
    };
    let rel = PathBuf::from("runs")
        .join(&hash[..12])
        .join(lname)
        .join(method.name())
        .join(format!("seed{}", cell.seed));
    let run_dir = opts.out.join(&rel);
    let stage = |s: String| Event::Stage {
        index: 0,
        of: 0,
        cell: *cell,
        stage: s,
        eta_s: None,
    };

    // Train, resume, or reuse a finished training.
    let done_path = run_dir.join(TRAIN_DONE);
    let done: Option<TrainDone> = read_cached(&done_path)?;
    let done = match done {
        Some(d) => d,
        None => {
            // An interrupted checkpoint swap is brought back to its stable state first, so a
            // run killed while saving resumes from its newest complete checkpoint.
            if run_dir.is_dir() {
                crate::train::rundir::recover(&run_dir)?;
            }
            let resume_at = CheckpointMeta::load(&run_dir)
                .map(|(_, m)| m.iteration)
                .ok();
            let metrics = run_dir.join("metrics.jsonl");
            let before = metrics_digest(&metrics)?;
            on_event(stage(match resume_at {
                Some(i) => format!("training (resuming at iteration {i})"),
                None => "training".into(),
            }));
            let summary = train(
                &TrainOptions {
                    data: data.train.clone(),
                    out: run_dir.clone(),
                    config: plan.train_config(method, cell.seed),
                    resume: resume_at.is_some(),
                    overwrite: false,
                },
                &mut |p| {
                    if p.iteration % 10 == 0 || p.iteration == p.total_iterations {
                        on_event(Event::Train {
                            done: p.iteration,
                            total: p.total_iterations,
                        })
                    }
                },
            )?;
            let after = metrics_digest(&metrics)?;
            let (transitions, estimated) = match after.transitions_total {
                Some(t) => (t, false),
                None => (
                    (after.mean_transitions.unwrap_or(0.0) * summary.iterations as f64).round()
                        as u64,
                    true,
                ),
            };
            let d = TrainDone {
                figures: TrainFigures {
                    seconds: before.seconds + summary.elapsed_s,
                    seconds_approximate: resume_at.is_some(),
                    iterations: summary.iterations,
                    transitions,
                    transitions_estimated: estimated,
                    stopped_by: summary.stopped_by.to_string(),
                },
                mean_run_length: after.mean_run_length,
            };
            let json = serde_json::to_vec_pretty(&d).map_err(|e| file_err(&done_path, e))?;
            write_atomic(&done_path, &json)?;
            d
        }
    };

    // Evaluate with every sampler (or reuse a matching evaluation).
    let ck = LoadedCheckpoint::load(&run_dir)?;
    let steps = ck.config().diffusion_steps;
    let mut figures = Vec::new();
    let mut eval_seconds = 0.0;
    for s in &plan.samplers {
        let slug = eval::sampler_slug(s, steps);
        let dir = run_dir.join("eval").join(&slug);
        let reuse = eval::read_summary(&dir.join(eval::SUMMARY_FILE))
            .ok()
            .filter(|x| {
                x.episodes == plan.protocol.eval_episodes
                    && x.seed == plan.protocol.eval_seed
                    && x.first_seed == first
                    && x.train_iteration == ck.meta.iteration
                    && x.sampler == *s
                    && x.level == cell.level.gym_id()
                    && x.rephrase.is_none()
                    && x.lisa_cap.as_ref().map(|c| c.steps) == Some(data.lisa_cap.steps)
            });
        let summary: EvalSummary = match reuse {
            Some(x) => x,
            None => {
                on_event(stage(format!(
                    "evaluating {} episodes ({})",
                    plan.protocol.eval_episodes,
                    eval::sampler_name(s, steps)
                )));
                let mut o = EvalOptions::new(
                    &run_dir,
                    plan.protocol.eval_episodes,
                    plan.protocol.eval_seed,
                );
                o.level = Some(cell.level);
                o.sampler = Some(*s);
                o.threads = opts.threads;
                o.lisa_cap = Some(data.lisa_cap.steps);
                o.out = Some(dir.clone());
                let name = eval::sampler_name(s, steps);
                eval::evaluate_loaded(&ck, &o, &mut |done, total| {
                    on_event(Event::Eval {
                        sampler: name.clone(),
                        done,
                        total,
                    })
                })?
            }
        };
        eval_seconds += summary.elapsed_s;
        figures.push(SamplerFigures {
            sampler: slug,
            name: summary.sampler_name.clone(),
            episodes: summary.episodes,
            seconds: summary.elapsed_s,
            caps: summary.caps.clone(),
            mean_steps: summary.mean_steps,
            mean_return: summary.mean_return,
            codes_used: summary.codebook.as_ref().map(|c| c.used),
            perplexity: summary.codebook.as_ref().map(|c| c.perplexity),
            collapsed: summary.codebook.as_ref().map(|c| c.collapsed),
            mi_bits: summary.skill_word_mi_bits,
        });
    }
    drop(ck);

    // Held-out figures.
    let heldout = match &data.heldout {
        None => None,
        Some(h) => {
            let path = run_dir.join("heldout.json");
            let iteration = done.figures.iterations;
            let cached = read_cached::<eval::DatasetReport>(&path)?
                .filter(|r| r.train_iteration == iteration);
            let r = match cached {
                Some(r) => r,
                None => {
                    on_event(stage(format!("held-out statistics on {}", h.display())));
                    let r = eval::dataset_report(&run_dir, h, None)?;
                    let json = serde_json::to_vec_pretty(&r).map_err(|e| file_err(&path, e))?;
                    write_atomic(&path, &json)?;
                    r
                }
            };
            let n = r.instructions.max(1) as f64;
            Some(HeldoutFigures {
                episodes: r.episodes,
                instructions: r.instructions,
                retrieval_top1: r.retrieval.map(|q| q.top1),
                retrieval_top5: r.retrieval.map(|q| q.top5),
                chance_top1: 1.0 / n,
                chance_top5: (r.instructions.min(5) as f64) / n,
                recon_cosine: r.retrieval.map(|q| q.cosine),
                mi_bits: r.skill_word_mi_bits,
                codes_used: r.codebook.as_ref().map(|c| c.used),
                perplexity: r.codebook.as_ref().map(|c| c.perplexity),
                collapsed: r.codebook.as_ref().map(|c| c.collapsed),
            })
        }
    };
    let unix_s = now_unix();
    Ok(Row {
        format: ROW_FORMAT.into(),
        version: ROW_VERSION,
        level: lname.into(),
        method: method.name().into(),
        seed: cell.seed,
        protocol: plan.protocol.name.clone(),
        protocol_hash: hash,
        commit: commit.into(),
        commit_dirty: dirty,
        lcsd_version: env!("CARGO_PKG_VERSION").into(),
        timestamp: rfc3339(unix_s),
        unix_s,
        run_dir: Some(rel.display().to_string()),
        train: Some(done.figures),
        eval_seconds,
        lisa_cap: data.lisa_cap.clone(),
        eval: figures,
        heldout,
        mean_run_length: done.mean_run_length,
    })
}

/// `episodes` episodes of `level` from level seed `first_seed` with actions drawn uniformly from
/// the 7 MiniGrid actions (noise seeded by `seed` and the level seed), in parallel,
/// deterministic: the floor that tells how much of a success rate the step limit alone gives.
pub fn random_rollouts(
    level: Level,
    first_seed: u64,
    episodes: usize,
    seed: u64,
) -> Vec<EpisodeRecord> {
    use crate::env::grid::Action;
    use rayon::prelude::*;
    (0..episodes as u64)
        .into_par_iter()
        .map(|i| {
            let s = first_seed + i;
            let mut env = crate::env::babyai::generate(level, s).env;
            let mut rng = crate::model::ModelRng::new(seed ^ s.wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let mut actions = Vec::new();
            let mut ret = 0.0;
            let outcome = loop {
                let a = Action::from_index(rng.below(7) as u8).unwrap_or(Action::Forward);
                actions.push(a.index());
                let r = env.step(a);
                ret += r.reward;
                if r.reward > 0.0 {
                    break Outcome::Success;
                }
                if r.terminated {
                    break Outcome::Failure;
                }
                if r.truncated {
                    break Outcome::Truncated;
                }
            };
            EpisodeRecord {
                index: i as usize,
                seed: s,
                instruction: env.mission.clone(),
                rephrased: None,
                success: outcome == Outcome::Success,
                outcome,
                steps: actions.len(),
                ret,
                max_steps: env.world.max_steps,
                skills: Vec::new(),
                actions,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The tables

/// The paper's success rate (SPEC.md §5, Table 1) of a level and method, as printed. Only LCSD
/// and Lang+Diffusion have numbers comparable to ours: LISA and Lang+DT are Decision-Transformer
/// methods, and the paper's "diffusion encoder" / Diffusion-LISA ablation has no BabyAI success
/// numbers.
pub fn paper_success(level: &str, method: &str) -> Option<&'static str> {
    let row: [&str; 2] = match level {
        "GoToSeq" => ["67.8 ± 8.2", "65.2"],
        "SynthSeq" => ["57.6 ± 2.2", "55.1"],
        "BossLevel" => ["60.5 ± 7.4", "55.0"],
        _ => return None,
    };
    match method {
        "lcsd" => Some(row[0]),
        "lang-diffusion" => Some(row[1]),
        _ => None,
    }
}

/// The paper-style name of a method (`LCSD`, `Lang+Diffusion`, `Diffusion-LISA`, ...).
pub fn method_label(method: &str) -> &str {
    match method {
        "lcsd" => "LCSD",
        "lang-diffusion" => "Lang+Diffusion",
        "diffusion-lisa" | "lisa" => "Diffusion-LISA",
        "diffusion-lisa-init" | "lisa-init" => "Diffusion-LISA+init",
        "lcsd-no-reinit" => "LCSD w/o reinit",
        "lcsd-no-decoder" => "LCSD w/o decoder",
        RANDOM => "uniformly random actions (floor)",
        m => m,
    }
}

/// Mean and sample standard deviation (0 for one value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// `mean ± std` of `v` at `prec` decimals; one value without the std; `-` for none.
fn fmt_ms(v: &[f64], prec: usize) -> String {
    match v.len() {
        0 => "-".into(),
        1 => format!("{:.prec$}", v[0]),
        _ => {
            let (m, s) = mean_std(v);
            format!("{m:.prec$} ± {s:.prec$}")
        }
    }
}

/// Flattened `a.b.c = value` differences between two JSON values.
fn json_diff(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                let null = serde_json::Value::Null;
                json_diff(
                    &p,
                    x.get(k).unwrap_or(&null),
                    y.get(k).unwrap_or(&null),
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("`{prefix} = {a}`")),
        _ => {}
    }
}

/// The training configuration's differences from `TrainConfig::default()` (method, seed and
/// text encoder left out), e.g. "`max_iterations = 3000`".
pub fn train_differences(plan: &Plan) -> Vec<String> {
    let blank = |tc: &TrainConfig| {
        let mut v = serde_json::to_value(tc).unwrap_or(serde_json::Value::Null);
        if let Some(t) = v.as_object_mut() {
            t.remove("seed");
            t.remove("text_encoder");
            if let Some(m) = t.get_mut("model").and_then(|m| m.as_object_mut()) {
                m.remove("method");
            }
        }
        v
    };
    let mut out = Vec::new();
    json_diff(
        "",
        &blank(&plan.base),
        &blank(&TrainConfig::default()),
        &mut out,
    );
    out
}

/// The Markdown tables of `plan` from `rows`: success per level and method (mean ± std over
/// training seeds, per sampler and step cap, seeds done / planned, the paper's number), then
/// the skills table. Rows of other protocols are counted in a note, never mixed in.
pub fn table(plan: &Plan, rows: &[Row], legacy_rows: usize) -> String {
    let mine: Vec<&Row> = rows.iter().filter(|r| plan.owns(r)).collect();
    let hashes: BTreeMap<Level, String> = plan.levels.iter().map(|&l| (l, plan.hash(l))).collect();
    let steps = plan.base.model.diffusion_steps;
    let slugs: Vec<String> = plan
        .samplers
        .iter()
        .map(|s| eval::sampler_slug(s, steps))
        .collect();
    let names = plan.sampler_names();
    let p = &plan.protocol;
    let mut s = String::new();

    // The protocol.
    let mut hash_list: Vec<&String> = hashes.values().collect();
    hash_list.sort();
    hash_list.dedup();
    let demos = if p.level_demos.is_empty() {
        format!(
            "{} bot demonstrations per level (level seeds 0..{})",
            p.demos,
            p.demos - 1
        )
    } else {
        let per: Vec<String> = plan
            .levels
            .iter()
            .map(|&l| format!("{} {}", l.short_name(), p.demos_for(l)))
            .collect();
        format!("bot demonstrations per level: {}", per.join(", "))
    };
    let diffs = train_differences(plan);
    let caps: Vec<String> = plan
        .levels
        .iter()
        .filter_map(|&l| {
            mine.iter()
                .find(|r| r.level == l.short_name())
                .map(|r| format!("{} {}", l.short_name(), r.lisa_cap.steps))
        })
        .collect();
    let _ = writeln!(
        s,
        "Protocol `{}` ({}; hash {}): {demos}; text encoder `{}`; training: `TrainConfig` defaults{}; {} evaluation episodes per run and sampler on level seeds {} + {} · 10⁶ + i (disjoint from training); samplers {}; success under the level's own step limit and under LISA's cap (2 × the longest training demonstration{}); {} held-out demonstrations per level for retrieval. Success % is the mean ± sample std over training seeds.",
        p.name,
        plan.source,
        hash_list
            .iter()
            .map(|h| format!("`{}`", &h[..12]))
            .collect::<Vec<_>>()
            .join(", "),
        p.encoder,
        if diffs.is_empty() {
            String::new()
        } else {
            format!(" except {}", diffs.join(", "))
        },
        p.eval_episodes,
        eval::EVAL_SEED_BASE,
        p.eval_seed,
        names.join(" and "),
        if caps.is_empty() {
            String::new()
        } else {
            format!(": {} steps", caps.join(", "))
        },
        p.heldout
    );
    let planned_cells = plan.cells.len();
    let done_cells = plan
        .cells
        .iter()
        .filter(|c| mine.iter().any(|r| r.matches(c, &hashes[&c.level])))
        .count();
    s.push('\n');
    if done_cells < planned_cells {
        let _ = writeln!(
            s,
            "**Partial: {done_cells} of {planned_cells} cells done.** Rows marked *partial* have fewer training seeds than planned.\n"
        );
    } else {
        let _ = writeln!(s, "All {planned_cells} cells done.\n");
    }

    // Success.
    let _ = write!(s, "| level | method | paper |");
    for n in &names {
        let _ = write!(s, " {n}, level limit | {n}, LISA cap |");
    }
    let _ = writeln!(s, " seeds | episodes per run |");
    let _ = write!(s, "|---|---|---|");
    for _ in &names {
        let _ = write!(s, "---|---|");
    }
    let _ = writeln!(s, "---|---|");
    let mut methods: Vec<String> = Vec::new();
    for c in &plan.cells {
        let m = c.method_name().to_string();
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    // The floor last.
    methods.sort_by_key(|m| m == RANDOM);
    let rows_of = |l: Level, m: &str| -> Vec<&Row> {
        let mut v: Vec<&Row> = mine
            .iter()
            .copied()
            .filter(|r| r.level == l.short_name() && r.method == m)
            .collect();
        v.sort_by_key(|r| r.seed);
        v.dedup_by_key(|r| r.seed);
        v
    };
    for &l in &plan.levels {
        for m in &methods {
            let planned = plan.planned_seeds(l, m);
            if planned == 0 {
                continue;
            }
            let rs = rows_of(l, m);
            let _ = write!(
                s,
                "| {} | {} | {} |",
                l.short_name(),
                method_label(m),
                paper_success(l.short_name(), m).unwrap_or("-")
            );
            for slug in &slugs {
                for cap in ["level", "lisa"] {
                    let v: Vec<f64> = rs
                        .iter()
                        .filter_map(|r| r.sampler(slug).and_then(|f| f.cap(cap)))
                        .map(|c| 100.0 * c.success_rate)
                        .collect();
                    let _ = write!(s, " {} |", fmt_ms(&v, 1));
                }
            }
            let mut eps: Vec<usize> = rs
                .iter()
                .flat_map(|r| r.eval.iter().map(|e| e.episodes))
                .collect();
            eps.sort_unstable();
            eps.dedup();
            let eps = if eps.is_empty() {
                "-".to_string()
            } else {
                eps.iter()
                    .map(|e| e.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let seeds = if m == RANDOM {
                if rs.is_empty() { "0/1" } else { "1/1" }.to_string()
            } else if (rs.len() as u64) < planned {
                format!("{}/{planned} (partial)", rs.len())
            } else {
                format!("{}/{planned}", rs.len())
            };
            let _ = writeln!(s, " {seeds} | {eps} |");
        }
    }

    // Skills.
    let first_name = names.first().cloned().unwrap_or_default();
    let first_slug = slugs.first().cloned().unwrap_or_default();
    let _ = writeln!(
        s,
        "\nSkills (mean ± std over training seeds): codes used and perplexity of the codes chosen during the {first_name} evaluation (of {} codes); on the held-out demonstrations, retrieval of the true instruction from the decoder's reconstruction among their distinct instructions (top-1 / top-5, with chance), the reconstruction's cosine to the instruction embedding, and the plug-in MI(code; instruction word) of the skills the encoder picks; MI on the {first_name} evaluation episodes; mean skill run length in training (when logged).\n",
        plan.base.model.num_codes
    );
    let _ = writeln!(
        s,
        "| level | method | codes used | perplexity | held-out top-1 / top-5 (chance) | recon cosine | MI held-out (bits) | MI eval (bits) | run length |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for &l in &plan.levels {
        for m in &methods {
            if m == RANDOM || plan.planned_seeds(l, m) == 0 {
                continue;
            }
            let rs = rows_of(l, m);
            let ev = |f: &dyn Fn(&SamplerFigures) -> Option<f64>| -> Vec<f64> {
                rs.iter()
                    .filter_map(|r| r.sampler(&first_slug).and_then(f))
                    .collect()
            };
            let ho = |f: &dyn Fn(&HeldoutFigures) -> Option<f64>| -> Vec<f64> {
                rs.iter()
                    .filter_map(|r| r.heldout.as_ref().and_then(f))
                    .collect()
            };
            let na = |v: Vec<f64>, prec: usize| {
                if v.is_empty() && !rs.is_empty() {
                    "n/a".to_string()
                } else {
                    fmt_ms(&v, prec)
                }
            };
            let top1 = ho(&|h| h.retrieval_top1.map(|x| 100.0 * x));
            let top5 = ho(&|h| h.retrieval_top5.map(|x| 100.0 * x));
            let chance1 = ho(&|h| Some(100.0 * h.chance_top1));
            let chance5 = ho(&|h| Some(100.0 * h.chance_top5));
            let retr = if top1.is_empty() {
                na(Vec::new(), 1)
            } else {
                format!(
                    "{} / {} % ({:.1} / {:.1} %)",
                    fmt_ms(&top1, 1),
                    fmt_ms(&top5, 1),
                    mean_std(&chance1).0,
                    mean_std(&chance5).0
                )
            };
            // Methods without skills have no run length, whatever the log says.
            let skills = parse_method(m)
                .ok()
                .flatten()
                .is_some_and(Method::uses_skills);
            let run_len: Vec<f64> = rs
                .iter()
                .filter(|_| skills)
                .filter_map(|r| r.mean_run_length)
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                l.short_name(),
                method_label(m),
                na(ev(&|f| f.codes_used.map(|c| c as f64)), 1),
                na(ev(&|f| f.perplexity), 2),
                retr,
                na(ho(&|h| h.recon_cosine), 3),
                na(ho(&|h| h.mi_bits), 3),
                na(ev(&|f| f.mi_bits), 3),
                if !skills && !rs.is_empty() {
                    "n/a".to_string()
                } else if run_len.is_empty() {
                    "-".to_string()
                } else {
                    fmt_ms(&run_len, 2)
                },
            );
        }
    }

    // What is not in the table.
    let mut others: BTreeMap<(String, String), usize> = BTreeMap::new();
    for r in rows.iter().filter(|r| !plan.owns(r)) {
        *others
            .entry((
                r.protocol.clone(),
                r.protocol_hash.chars().take(12).collect(),
            ))
            .or_default() += 1;
    }
    if !others.is_empty() || legacy_rows > 0 {
        s.push('\n');
        let mut parts: Vec<String> = others
            .iter()
            .map(|((name, h), n)| format!("{n} of protocol `{name}` (hash `{h}`)"))
            .collect();
        if legacy_rows > 0 {
            parts.push(format!(
                "{legacy_rows} in the first session's format (no protocol hash)"
            ));
        }
        let _ = writeln!(
            s,
            "Not in these tables: rows of other protocols or levels: {}.",
            parts.join("; ")
        );
    }
    s
}

/// `text` with the lines strictly between the [`TABLE_BEGIN`] and [`TABLE_END`] marker lines
/// replaced by `block`. Errors when a marker is missing, repeated or out of order.
pub fn replace_between_markers(text: &str, block: &str) -> std::result::Result<String, String> {
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let find = |m: &str| -> Vec<usize> {
        lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.trim() == m)
            .map(|(i, _)| i)
            .collect()
    };
    let (b, e) = (find(TABLE_BEGIN), find(TABLE_END));
    match (b.as_slice(), e.as_slice()) {
        ([b], [e]) if b < e => {
            let mut out: String = lines[..=*b].concat();
            if !out.ends_with('\n') {
                out.push('\n');
            }
            out.push_str(block);
            if !block.ends_with('\n') {
                out.push('\n');
            }
            out.push_str(&lines[*e..].concat());
            Ok(out)
        }
        ([], _) | (_, []) => Err(format!(
            "the marker lines `{TABLE_BEGIN}` and `{TABLE_END}` are not both there; add them where the table goes"
        )),
        ([_], [_]) => Err(format!("`{TABLE_END}` comes before `{TABLE_BEGIN}`")),
        _ => Err("the marker lines appear more than once".into()),
    }
}

/// Replaces the table block of the file at `path` ([`replace_between_markers`]), writing a
/// temporary file and renaming it into place.
pub fn update_readme(path: &Path, block: &str) -> Result<()> {
    let text = crate::limits::read_to_string_bounded(
        path,
        crate::limits::MAX_README_BYTES,
        "MAX_README_BYTES",
    )
    .map_err(|e| file_err(path, format!("reading: {e}")))?;
    let new = replace_between_markers(&text, block).map_err(|e| file_err(path, e))?;
    write_atomic(path, new.as_bytes())
}

// ---------------------------------------------------------------------------------------------
// The first session's format

/// The first session's experiment (`docs/experiment/v1/`): one folder, its protocol in
/// `experiment.json` and rows without a protocol hash. Kept so that those files stay readable.
pub mod v1 {
    use super::{fmt_ms, method_label, paper_success};
    use serde::{Deserialize, Serialize};
    use std::fmt::Write as _;

    /// `experiment.json`.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    pub struct ExperimentConfig {
        pub levels: Vec<String>,
        pub methods: Vec<String>,
        pub train_seeds: u64,
        pub demos: u64,
        pub iterations: u64,
        pub batch_transitions: usize,
        pub encoder: String,
        pub eval_episodes: usize,
        pub eval_seed: u64,
        pub sampler: String,
        pub heldout: u64,
    }

    /// A line of the first session's `results.jsonl`.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct RunResult {
        pub level: String,
        pub method: String,
        pub train_seed: u64,
        pub run_dir: String,
        pub iterations: u64,
        pub train_seconds: Option<f64>,
        pub eval_episodes: usize,
        pub success_rate: f64,
        pub ci95: [f64; 2],
        pub mean_steps: f64,
        pub codes_used: Option<usize>,
        pub perplexity: Option<f64>,
        pub collapsed: Option<bool>,
        pub retrieval_top1: Option<f64>,
        pub retrieval_top5: Option<f64>,
        pub recon_cosine: Option<f64>,
        pub skill_word_mi_bits: Option<f64>,
    }

    /// The first session's table from its rows (method names of the time: `lisa` is today's
    /// `diffusion-lisa`), with the paper's numbers only where they are comparable.
    pub fn table(cfg: &ExperimentConfig, results: &[RunResult]) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Protocol (v1): {} bot demonstrations per level, {} optimizer steps per run at ≤ {} transitions per batch, text encoder `{}`, {} evaluation episodes per run ({}, level's step limit, level seeds disjoint from training), {} training seeds; success % as mean ± std over training seeds.\n",
            cfg.demos, cfg.iterations, cfg.batch_transitions, cfg.encoder, cfg.eval_episodes, cfg.sampler, cfg.train_seeds
        );
        let _ = write!(s, "| method |");
        for l in &cfg.levels {
            let _ = write!(s, " {l} (ours) | {l} (paper) |");
        }
        let _ = write!(s, "\n|---|");
        for _ in &cfg.levels {
            let _ = write!(s, "---|---|");
        }
        s.push('\n');
        for m in &cfg.methods {
            let _ = write!(s, "| {} |", method_label(m));
            for l in &cfg.levels {
                let v: Vec<f64> = results
                    .iter()
                    .filter(|r| &r.level == l && &r.method == m)
                    .map(|r| 100.0 * r.success_rate)
                    .collect();
                let ours = if v.is_empty() {
                    "-".to_string()
                } else {
                    format!("{} (n={})", fmt_ms(&v, 1), v.len())
                };
                let _ = write!(s, " {ours} | {} |", paper_success(l, m).unwrap_or("-"));
            }
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PROTO: &str = r#"
name = "test-proto"
levels = ["GoToSeq", "BossLevel"]
demos = 100
encoder = "builtin"
eval_episodes = 50
samplers = ["ddpm", "ddim:10"]
heldout = 20
random_floor = true

[[methods]]
method = "lcsd"
seeds = 5

[[methods]]
method = "lang-diffusion"
seeds = 3

[[methods]]
method = "lcsd-no-decoder"
seeds = 3
levels = ["BossLevel"]

[train]
max_iterations = 300
log_every = 10
"#;

    fn plan(text: &str) -> Plan {
        Protocol::from_toml(text)
            .unwrap()
            .resolve(Path::new("."), "test.toml")
            .unwrap()
    }

    fn l(s: &str) -> Level {
        Level::from_name(s).unwrap()
    }

    fn cap(cap: &str, k: usize, n: usize) -> CapResult {
        let (lo, hi) = eval::wilson(k as u64, n as u64, eval::Z_95);
        CapResult {
            cap: cap.into(),
            steps: (cap == "lisa").then_some(100),
            successes: k,
            episodes: n,
            success_rate: k as f64 / n as f64,
            ci95: [lo, hi],
            mean_steps_success: Some(20.0),
        }
    }

    fn row(
        plan: &Plan,
        level: &str,
        method: &str,
        seed: u64,
        k_level: usize,
        k_lisa: usize,
    ) -> Row {
        let lv = l(level);
        let fig = |sampler: &str, name: &str| SamplerFigures {
            sampler: sampler.into(),
            name: name.into(),
            episodes: 100,
            seconds: 10.0,
            caps: vec![cap("level", k_level, 100), cap("lisa", k_lisa, 100)],
            mean_steps: 30.0,
            mean_return: 0.4,
            codes_used: (method != "lang-diffusion").then_some(12),
            perplexity: (method != "lang-diffusion").then_some(8.0),
            collapsed: None,
            mi_bits: (method != "lang-diffusion").then_some(0.1),
        };
        Row {
            format: ROW_FORMAT.into(),
            version: ROW_VERSION,
            level: lv.short_name().into(),
            method: method.into(),
            seed,
            protocol: plan.protocol.name.clone(),
            protocol_hash: plan.hash(lv),
            commit: "abc".into(),
            commit_dirty: Some(false),
            lcsd_version: "0".into(),
            timestamp: rfc3339(0),
            unix_s: 0,
            run_dir: None,
            train: Some(TrainFigures {
                seconds: 100.0,
                seconds_approximate: false,
                iterations: 300,
                transitions: 76_800,
                transitions_estimated: false,
                stopped_by: "max_iterations".into(),
            }),
            eval_seconds: 20.0,
            lisa_cap: LisaCap {
                steps: 100,
                longest_demo: Some(50),
                source: "dataset".into(),
                note: String::new(),
            },
            eval: vec![fig("ddpm-50", "DDPM-50"), fig("ddim-10", "DDIM-10")],
            heldout: (method == "lcsd").then(|| HeldoutFigures {
                episodes: 20,
                instructions: 18,
                retrieval_top1: Some(0.1),
                retrieval_top5: Some(0.3),
                chance_top1: 1.0 / 18.0,
                chance_top5: 5.0 / 18.0,
                recon_cosine: Some(0.8),
                mi_bits: Some(0.2),
                codes_used: Some(12),
                perplexity: Some(8.0),
                collapsed: Some(false),
            }),
            mean_run_length: Some(2.5),
        }
    }

    #[test]
    fn protocol_resolves_into_cells() {
        let p = plan(PROTO);
        // GoToSeq: 5 + 3 + random; BossLevel: 5 + 3 + 3 + random.
        assert_eq!(p.cells.len(), 9 + 12);
        assert_eq!(p.planned_seeds(l("BossLevel"), "lcsd-no-decoder"), 3);
        assert_eq!(p.planned_seeds(l("GoToSeq"), "lcsd-no-decoder"), 0);
        assert_eq!(p.base.max_iterations, Some(300));
        assert_eq!(p.samplers, vec![SamplerSpec::Ddpm, SamplerSpec::default()]);
        let tc = p.train_config(Method::LangDiffusion, 2);
        assert_eq!((tc.model.method, tc.seed), (Method::LangDiffusion, 2));
        assert_eq!(p.cells[0].key(), "GoToSeq:lcsd:0",);
        assert!(p.cells.iter().any(|c| c.key() == "BossLevel:random:0"));
        // Old method names are aliases.
        let q = plan(&PROTO.replace("\"lcsd-no-decoder\"", "\"lisa\""));
        assert_eq!(q.planned_seeds(l("BossLevel"), "diffusion-lisa"), 3);
    }

    #[test]
    fn bad_protocols_are_refused() {
        let cases = [
            (
                PROTO.replace("\"GoToSeq\", ", "\"NoSuchLevel\", "),
                "NoSuchLevel",
            ),
            (PROTO.replace("\"lang-diffusion\"", "\"dt\""), "dt"),
            (
                PROTO.replace(
                    "seeds = 3\n\n[[methods]]\nmethod = \"lcsd-no",
                    "seeds = 0\n\n[[methods]]\nmethod = \"lcsd-no",
                ),
                "at least 1",
            ),
            (
                PROTO.replace("levels = [\"BossLevel\"]", "levels = [\"SynthSeq\"]"),
                "not one of the protocol's levels",
            ),
            (PROTO.replace("\"ddim:10\"", "\"ddim:99\""), "DDIM steps"),
            (PROTO.replace("\"ddim:10\"", "\"ddpm\""), "twice"),
            (
                PROTO.replace("max_iterations = 300", "batch_size = 3"),
                "batch_size",
            ),
            (
                PROTO.replace("eval_episodes = 50", "eval_episodes = 0"),
                "eval_episodes",
            ),
            (
                PROTO.replace("name = \"test-proto\"", "name = \"x\"\ncolour = 3"),
                "colour",
            ),
            (format!("{PROTO}\n"), ""),
        ];
        for (text, want) in cases {
            let r = Protocol::from_toml(&text)
                .map_err(ExperimentError::Config)
                .and_then(|p| p.resolve(Path::new("."), "t"));
            if want.is_empty() {
                assert!(r.is_ok());
                continue;
            }
            let e = r.expect_err(want).to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
        // Both [train] and train_file.
        let e = Protocol::from_toml(&PROTO.replace(
            "random_floor = true",
            "random_floor = true\ntrain_file = \"t.toml\"",
        ))
        .unwrap()
        .resolve(Path::new("."), "t")
        .unwrap_err()
        .to_string();
        assert!(e.contains("not both"), "{e}");
    }

    #[test]
    fn train_file_is_relative_to_the_protocol() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("train.toml"),
            "max_iterations = 300\nlog_every = 10\n",
        )
        .unwrap();
        let text = PROTO.split("[train]").next().unwrap().replace(
            "random_floor = true",
            "random_floor = true\ntrain_file = \"train.toml\"",
        );
        let path = dir.path().join("p.toml");
        std::fs::write(&path, text).unwrap();
        let p = Protocol::load(&path).unwrap();
        assert_eq!(p.base.max_iterations, Some(300));
        // Same resolved training configuration as the inline one: same hash.
        assert_eq!(p.hash(l("GoToSeq")), plan(PROTO).hash(l("GoToSeq")));
    }

    #[test]
    fn hash_is_stable_and_tracks_what_matters() {
        let a = plan(PROTO);
        let h = a.hash(l("GoToSeq"));
        assert_eq!(h.len(), 64);
        assert_eq!(h, plan(PROTO).hash(l("GoToSeq")));
        // Formatting, name, description, seeds, methods, levels, the logging cadence and the
        // sampler order do not change it.
        let same = [
            PROTO.replace(
                "max_iterations = 300\n",
                "max_iterations    =    300 # budget\n",
            ),
            PROTO.replace(
                "name = \"test-proto\"",
                "name = \"renamed\"\ndescription = \"x\"",
            ),
            PROTO.replace("seeds = 5", "seeds = 7"),
            PROTO.replace(
                "\"GoToSeq\", \"BossLevel\"",
                "\"GoToSeq\", \"BossLevel\", \"SynthSeq\"",
            ),
            PROTO.replace("log_every = 10", "log_every = 1\ncheckpoint_every = 7"),
            PROTO.replace("[\"ddpm\", \"ddim:10\"]", "[\"ddim:10\", \"ddpm\"]"),
            PROTO.replace("random_floor = true", "random_floor = false"),
            PROTO.replace("max_iterations = 300", "max_iterations = 300\nseed = 9"),
        ];
        for t in &same {
            assert_eq!(plan(t).hash(l("GoToSeq")), h, "{t}");
        }
        // A training field, the data, the encoder or an evaluation setting changes it.
        let differ = [
            PROTO.replace("max_iterations = 300", "max_iterations = 301"),
            PROTO.replace(
                "max_iterations = 300",
                "max_iterations = 300\nbatch_transitions = 128",
            ),
            format!("{PROTO}[train.model]\nw_rec = 0.5\n"),
            PROTO.replace("demos = 100", "demos = 101"),
            PROTO.replace("encoder = \"builtin\"", "encoder = \"builtin:64\""),
            PROTO.replace("eval_episodes = 50", "eval_episodes = 51"),
            PROTO.replace("heldout = 20", "heldout = 21"),
            PROTO.replace(
                "samplers = [\"ddpm\", \"ddim:10\"]",
                "samplers = [\"ddpm\"]",
            ),
            PROTO.replace("random_floor = true", "random_floor = true\neval_seed = 1"),
        ];
        for t in &differ {
            assert_ne!(plan(t).hash(l("GoToSeq")), h, "{t}");
        }
        // Per-level demos change that level's hash only.
        let p = plan(&PROTO.replace(
            "random_floor = true",
            "random_floor = true\n[level_demos]\nBossLevel = 7",
        ));
        assert_eq!(p.hash(l("GoToSeq")), h);
        assert_ne!(p.hash(l("BossLevel")), a.hash(l("BossLevel")));
        // The canonical text sorts keys.
        let v = serde_json::json!({"b": 1, "a": {"d": [1, {"z": 0, "y": null}], "c": "x"}});
        assert_eq!(
            canonical_json(&v),
            r#"{"a":{"c":"x","d":[1,{"y":null,"z":0}]},"b":1}"#
        );
    }

    #[test]
    fn finished_cells_are_skipped_and_filters_select() {
        let p = plan(PROTO);
        let all = CellFilter::default().select(&p).unwrap();
        assert_eq!(all.len(), p.cells.len());
        let mut rows = vec![
            row(&p, "GoToSeq", "lcsd", 0, 50, 40),
            row(&p, "BossLevel", "random", 0, 5, 1),
        ];
        // A row of another protocol hash does not count.
        let mut other = row(&p, "GoToSeq", "lcsd", 1, 50, 40);
        other.protocol_hash = "0".repeat(64);
        rows.push(other);
        let todo = pending(&p, &all, &rows);
        assert_eq!(todo.len(), p.cells.len() - 2);
        assert!(!todo.iter().any(|c| c.key() == "GoToSeq:lcsd:0"));
        assert!(todo.iter().any(|c| c.key() == "GoToSeq:lcsd:1"));
        assert!(!todo.iter().any(|c| c.key() == "BossLevel:random:0"));
        // Filters.
        let f = CellFilter {
            levels: Some(vec!["BossLevel".into()]),
            methods: Some(vec!["lcsd".into(), "lcsd-no-decoder".into()]),
            seeds: Some(vec![0, 1]),
            ..Default::default()
        };
        let keys: Vec<String> = f.select(&p).unwrap().iter().map(Cell::key).collect();
        assert_eq!(
            keys,
            [
                "BossLevel:lcsd:0",
                "BossLevel:lcsd:1",
                "BossLevel:lcsd-no-decoder:0",
                "BossLevel:lcsd-no-decoder:1"
            ]
        );
        let only = CellFilter {
            only: Some(vec![
                "GoToSeq:lcsd:0".into(),
                "BabyAI-BossLevel-v0:lisa:2".into(),
            ]),
            ..Default::default()
        };
        assert!(only
            .select(&p)
            .unwrap_err()
            .to_string()
            .contains("not a cell"));
        let only = CellFilter {
            only: Some(vec![
                "GoToSeq:lcsd:0".into(),
                "BabyAI-BossLevel-v0:lcsd-no-decoder:2".into(),
            ]),
            ..Default::default()
        };
        let sel = only.select(&p).unwrap();
        assert_eq!(sel.len(), 2);
        assert_eq!(pending(&p, &sel, &rows).len(), 1);
        for bad in [
            "GoToSeq:lcsd",
            "GoToSeq:lcsd:x",
            "Nope:lcsd:0",
            "GoToSeq:dt:0",
        ] {
            let f = CellFilter {
                only: Some(vec![bad.into()]),
                ..Default::default()
            };
            assert!(f.select(&p).is_err(), "{bad}");
        }
        let f = CellFilter {
            levels: Some(vec!["SynthSeq".into()]),
            ..Default::default()
        };
        assert!(f.select(&p).is_err());
        // Time guesses from rows of the same level and method.
        assert_eq!(estimate_seconds(&todo[0], &rows), Some(120.0));
        let c = Cell {
            level: l("BossLevel"),
            method: Some(Method::LangDiffusion),
            seed: 0,
        };
        // No lang-diffusion row, no trained row on BossLevel: any trained row.
        assert_eq!(estimate_seconds(&c, &rows), Some(120.0));
        let floor = Cell {
            level: l("GoToSeq"),
            method: None,
            seed: 0,
        };
        assert_eq!(estimate_seconds(&floor, &rows), Some(120.0));
        assert_eq!(estimate_seconds(&floor, &rows[..1]), None);
    }

    #[test]
    fn table_from_rows() {
        let p = plan(PROTO);
        let mut rows = vec![
            row(&p, "GoToSeq", "lcsd", 0, 20, 10),
            row(&p, "GoToSeq", "lcsd", 1, 40, 30),
            row(&p, "GoToSeq", "lang-diffusion", 0, 10, 5),
            row(&p, "BossLevel", "random", 0, 4, 1),
        ];
        let mut other = row(&p, "GoToSeq", "lcsd", 2, 99, 99);
        other.protocol_hash = "f".repeat(64);
        other.protocol = "old".into();
        rows.push(other);
        let t = table(&p, &rows, 36);
        // mean 30.0, sample std of (20, 40) = 14.1; LISA cap: (10, 30) -> 20.0 ± 14.1.
        assert!(
            t.contains("| GoToSeq | LCSD | 67.8 ± 8.2 | 30.0 ± 14.1 | 20.0 ± 14.1 | 30.0 ± 14.1 | 20.0 ± 14.1 | 2/5 (partial) | 100 |"),
            "{t}"
        );
        assert!(t.contains("| GoToSeq | Lang+Diffusion | 65.2 | 10.0 | 5.0 | 10.0 | 5.0 | 1/3 (partial) | 100 |"), "{t}");
        assert!(
            t.contains("| BossLevel | LCSD w/o decoder | - | - | - | - | - | 0/3 (partial) | - |"),
            "{t}"
        );
        assert!(t.contains("| BossLevel | uniformly random actions (floor) | - | 4.0 | 1.0 | 4.0 | 1.0 | 1/1 | 100 |"), "{t}");
        assert!(t.contains("**Partial: 4 of 21 cells done.**"), "{t}");
        assert!(
            t.contains("DDPM-50, level limit | DDPM-50, LISA cap | DDIM-10, level limit"),
            "{t}"
        );
        assert!(t.contains("`max_iterations = 300`"), "{t}");
        assert!(t.contains("GoToSeq 100"), "{t}");
        // Other protocols are noted, not mixed in (99 % would show).
        assert!(!t.contains("99.0"), "{t}");
        assert!(
            t.contains("1 of protocol `old` (hash `ffffffffffff`)"),
            "{t}"
        );
        assert!(t.contains("36 in the first session's format"), "{t}");
        // Skills: retrieval with chance, n/a for methods without a decoder.
        assert!(t.contains("| GoToSeq | LCSD | 12.0 ± 0.0 | 8.00 ± 0.00 | 10.0 ± 0.0 / 30.0 ± 0.0 % (5.6 / 27.8 %) | 0.800 ± 0.000 | 0.200 ± 0.000 | 0.100 ± 0.000 | 2.50 ± 0.00 |"), "{t}");
        assert!(
            t.contains("| GoToSeq | Lang+Diffusion | n/a | n/a | n/a | n/a | n/a | n/a | n/a |"),
            "{t}"
        );
        // No Diffusion-LISA row is set against LISA's numbers.
        assert_eq!(paper_success("SynthSeq", "diffusion-lisa"), None);
        assert_eq!(paper_success("SynthSeq", "lang-diffusion"), Some("55.1"));
        // Complete.
        let mut full = Vec::new();
        for c in &p.cells {
            full.push(row(
                &p,
                c.level.short_name(),
                c.method_name(),
                c.seed,
                50,
                40,
            ));
        }
        let t = table(&p, &full, 0);
        assert!(t.contains("All 21 cells done."), "{t}");
        assert!(t.contains("| 5/5 | 100 |"), "{t}");
        assert!(!t.contains("partial"), "{t}");
        assert!(!t.contains("Not in these tables"), "{t}");
    }

    #[test]
    fn results_file_appends_and_survives_a_torn_line() {
        let p = plan(PROTO);
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("sub/results.jsonl");
        assert!(read_results(&f).unwrap().rows.is_empty());
        let (a, b, c) = (
            row(&p, "GoToSeq", "lcsd", 0, 1, 1),
            row(&p, "GoToSeq", "lcsd", 1, 2, 2),
            row(&p, "GoToSeq", "lcsd", 2, 3, 3),
        );
        assert!(append_row(&f, &a).unwrap().is_empty());
        assert!(append_row(&f, &b).unwrap().is_empty());
        let back = read_results(&f).unwrap();
        assert_eq!(back.rows, vec![a.clone(), b.clone()]);
        assert!(back.warnings.is_empty());
        // A crash in the middle of the third line.
        let full = std::fs::read_to_string(&f).unwrap();
        let third = serde_json::to_string(&c).unwrap();
        std::fs::write(&f, format!("{full}{}", &third[..third.len() / 2])).unwrap();
        let back = read_results(&f).unwrap();
        assert_eq!(back.rows.len(), 2);
        assert_eq!(back.warnings.len(), 1);
        assert!(
            back.warnings[0].contains("results.jsonl:3: incomplete last line"),
            "{:?}",
            back.warnings
        );
        // The next append removes the torn line.
        let w = append_row(&f, &c).unwrap();
        assert!(w[0].contains("removed an incomplete last line"), "{w:?}");
        let back = read_results(&f).unwrap();
        assert_eq!(back.rows, vec![a.clone(), b.clone(), c.clone()]);
        assert!(back.warnings.is_empty());
        // A complete last line without its newline gets one.
        let text = std::fs::read_to_string(&f).unwrap();
        std::fs::write(&f, text.trim_end()).unwrap();
        assert!(append_row(&f, &a).unwrap().is_empty());
        assert_eq!(read_results(&f).unwrap().rows.len(), 4);
        // A bad line in the middle is an error naming the line.
        let text = std::fs::read_to_string(&f).unwrap();
        let mut lines: Vec<&str> = text.lines().collect();
        lines[1] = "{oops";
        std::fs::write(&f, lines.join("\n") + "\n").unwrap();
        let e = read_results(&f).unwrap_err().to_string();
        assert!(e.contains("results.jsonl: line 2"), "{e}");
    }

    #[test]
    fn first_session_rows_stay_readable() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/experiment/v1");
        let r = read_results(&dir.join("results.jsonl")).unwrap();
        assert_eq!((r.rows.len(), r.legacy.len()), (0, 36));
        let cfg: v1::ExperimentConfig =
            serde_json::from_str(&std::fs::read_to_string(dir.join("experiment.json")).unwrap())
                .unwrap();
        let t = v1::table(&cfg, &r.legacy);
        assert!(
            t.contains("| LCSD | 63.0 ± 2.6 (n=3) | 67.8 ± 8.2 |"),
            "{t}"
        );
        // Its `lisa` rows are Diffusion-LISA, without LISA's numbers beside them.
        assert!(
            t.contains("| Diffusion-LISA | 61.7 ± 3.1 (n=3) | - |"),
            "{t}"
        );
        // The committed protocol resolves, with the planned cells of issue 9.
        let p =
            Protocol::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_PROTOCOL)).unwrap();
        assert_eq!(p.planned_seeds(l("GoToSeq"), "lcsd"), 5);
        assert_eq!(p.planned_seeds(l("SynthSeq"), "diffusion-lisa-init"), 3);
        assert_eq!(p.planned_seeds(l("BossLevel"), "lcsd-no-reinit"), 3);
        assert_eq!(p.planned_seeds(l("GoToSeq"), "lcsd-no-reinit"), 0);
        assert_eq!(p.protocol.eval_episodes, 500);
    }

    #[test]
    fn readme_block_is_replaced_between_markers() {
        let text =
            format!("# T\n\nbefore\n{TABLE_BEGIN}\nold table\nold line\n{TABLE_END}\nafter\n");
        let new = replace_between_markers(&text, "| new |\n").unwrap();
        assert_eq!(
            new,
            format!("# T\n\nbefore\n{TABLE_BEGIN}\n| new |\n{TABLE_END}\nafter\n")
        );
        // Idempotent, and a block without its newline gets one.
        assert_eq!(replace_between_markers(&new, "| new |").unwrap(), new);
        assert!(replace_between_markers("no markers\n", "x")
            .unwrap_err()
            .contains("not both"));
        let swapped = format!("{TABLE_END}\n{TABLE_BEGIN}\n");
        assert!(replace_between_markers(&swapped, "x")
            .unwrap_err()
            .contains("before"));
        let twice = format!("{TABLE_BEGIN}\n{TABLE_END}\n{TABLE_BEGIN}\n{TABLE_END}\n");
        assert!(replace_between_markers(&twice, "x")
            .unwrap_err()
            .contains("more than once"));
        // On a file: replaced in place; a file without markers is left alone.
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("README.md");
        std::fs::write(&f, &text).unwrap();
        update_readme(&f, "| new |\n").unwrap();
        assert_eq!(std::fs::read_to_string(&f).unwrap(), new);
        std::fs::write(&f, "plain\n").unwrap();
        assert!(update_readme(&f, "x").is_err());
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "plain\n");
        assert!(!dir.path().join("README.md.tmp").exists());
    }

    #[test]
    fn metrics_digest_sums_sessions() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("metrics.jsonl");
        std::fs::write(
            &f,
            concat!(
                "{\"iteration\":1,\"elapsed_s\":0.5,\"transitions\":200}\n",
                "{\"iteration\":10,\"elapsed_s\":5.0,\"transitions\":300}\n",
                "{\"iteration\":11,\"elapsed_s\":0.2,\"transitions\":250,\"mean_run_length\":3.5}\n",
                "{\"iteration\":20,\"elapsed_s\":4.0,\"transitions\":250}\n",
                "not json\n",
            ),
        )
        .unwrap();
        let d = metrics_digest(&f).unwrap();
        assert_eq!(d.sessions, 2);
        assert!((d.seconds - 9.0).abs() < 1e-12);
        assert_eq!(d.mean_transitions, Some(250.0));
        assert_eq!(d.transitions_total, None);
        assert_eq!(d.mean_run_length, Some(3.5));
        assert_eq!(
            metrics_digest(&dir.path().join("none")).unwrap(),
            MetricsDigest::default()
        );
    }

    /// Issue 10 item 9: the experiment's files are read through bounds. `results.jsonl` and a
    /// run's `metrics.jsonl` one line at a time (a line over `MAX_LINE_BYTES` or a symlink to
    /// `/dev/zero` refused quickly, naming the file, the line and the constant); appending
    /// reads only the last line; the protocol, cached JSON and the README are read whole
    /// through their limits.
    #[test]
    fn experiment_files_are_read_through_bounds_item9() {
        use crate::limits::MAX_LINE_BYTES;
        let quick = |f: &dyn Fn() -> String| {
            let t0 = std::time::Instant::now();
            let e = f();
            assert!(t0.elapsed().as_secs() < 10, "{:?}: {e}", t0.elapsed());
            e
        };
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("zero");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = quick(&|| read_results(&zero).unwrap_err().to_string());
        assert!(
            e.contains(
                "zero: line 1: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"
            ),
            "{e}"
        );
        let e = quick(&|| metrics_digest(&zero).unwrap_err().to_string());
        assert!(e.contains("zero: line 1: line longer than"), "{e}");
        let e = quick(&|| Protocol::load(&zero).err().unwrap().to_string());
        assert!(
            e.contains("zero") && e.contains("MAX_CONFIG_FILE_BYTES"),
            "{e}"
        );
        let e = quick(&|| update_readme(&zero, "x").unwrap_err().to_string());
        assert!(e.contains("zero") && e.contains("MAX_README_BYTES"), "{e}");
        let e = quick(&|| read_cached::<TrainDone>(&zero).unwrap_err().to_string());
        assert!(e.contains("MAX_JSON_FILE_BYTES"), "{e}");
        assert!(read_cached::<TrainDone>(&dir.path().join("none"))
            .unwrap()
            .is_none());

        // A results file whose second line is over the limit.
        let p = plan(PROTO);
        let a = row(&p, "GoToSeq", "lcsd", 0, 1, 1);
        let f = dir.path().join("results.jsonl");
        append_row(&f, &a).unwrap();
        let good = std::fs::read(&f).unwrap();
        let mut bytes = good.clone();
        bytes.extend(std::iter::repeat_n(b' ', MAX_LINE_BYTES + 1));
        bytes.push(b'\n');
        std::fs::write(&f, &bytes).unwrap();
        let e = read_results(&f).unwrap_err().to_string();
        assert!(
            e.contains("results.jsonl: line 2: line longer than") && e.contains("MAX_LINE_BYTES"),
            "{e}"
        );
        // Appending after a last line over the limit without its newline is refused, and
        // the file is left alone; one within the limit is cut off as before.
        bytes.pop();
        std::fs::write(&f, &bytes).unwrap();
        let e = append_row(&f, &a).unwrap_err().to_string();
        assert!(
            e.contains("the last line is longer than 16777216 bytes"),
            "{e}"
        );
        assert_eq!(std::fs::read(&f).unwrap(), bytes);
        let mut torn = good.clone();
        torn.extend(std::iter::repeat_n(b'x', MAX_LINE_BYTES));
        std::fs::write(&f, &torn).unwrap();
        let w = append_row(&f, &a).unwrap();
        assert!(
            w[0].contains(&format!("incomplete last line of {MAX_LINE_BYTES} bytes")),
            "{w:?}"
        );
        assert_eq!(read_results(&f).unwrap().rows, vec![a.clone(), a.clone()]);
        // A torn first line (no newline in the file at all).
        std::fs::write(&f, "{\"form").unwrap();
        let w = append_row(&f, &a).unwrap();
        assert!(w[0].contains("incomplete last line of 6 bytes"), "{w:?}");
        assert_eq!(read_results(&f).unwrap().rows, vec![a]);
    }

    #[test]
    fn dates() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_700_000_000), "2023-11-14T22:13:20Z");
    }

    #[test]
    fn random_floor_is_deterministic_and_plausible() {
        let lv = l("GoToLocal");
        let a = random_rollouts(lv, 1_000_000_000, 40, 0);
        assert_eq!(a, random_rollouts(lv, 1_000_000_000, 40, 0));
        assert_eq!(a.len(), 40);
        let c = cap_result(&a, None);
        assert!(c.success_rate < 0.9, "{c:?}");
        assert!(c.ci95[0] <= c.success_rate && c.success_rate <= c.ci95[1]);
        assert!(cap_result(&a, Some(5)).successes <= c.successes);
        for r in &a {
            assert_eq!(r.actions.len(), r.steps);
            assert!(r.steps <= r.max_steps as usize);
        }
    }
}
