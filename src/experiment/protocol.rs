//! The protocol: the TOML file, its resolution into a [`Plan`] of cells, and the protocol hash.

use super::common::{
    config_err, file_err, parse_level, parse_method, read_config, ExperimentError, Result,
    DATA_SEED, HASH_FORMAT, HELDOUT_SEED, RANDOM,
};
use crate::env::babyai::Level;
use crate::eval;
use crate::model::{Method, SamplerSpec};
use crate::train::TrainConfig;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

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
                // The DT sizes came after the first protocols: at LISA's defaults they are left
                // out, so that the hashes (and rows) of protocols written before them stand.
                if self.base.model.dt.is_default() {
                    m.remove("dt");
                }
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

    /// Sampler display names (`DDPM-50`, `DDIM-10`) in protocol order.
    pub fn sampler_names(&self) -> Vec<String> {
        let steps = self.base.model.diffusion_steps;
        self.samplers
            .iter()
            .map(|s| eval::sampler_name(s, steps))
            .collect()
    }
}
