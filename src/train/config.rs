//! The training configuration: the model's hyper-parameters ([`ModelConfig`], SPEC.md §3
//! defaults) plus what the training run needs. Loadable from TOML (unknown keys are an error),
//! printed into every run folder and stored in every checkpoint.

use crate::model::{Method, ModelConfig};
use serde::{Deserialize, Serialize};

/// Everything `lcsd train` needs besides the dataset and the output folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The model (method preset, sizes, loss weights, learning rates, reinitialisation).
    pub model: ModelConfig,
    /// Text encoder: `builtin`, `builtin:DIM`, `bert:PATH` or `clip:PATH` (see `lcsd::text`).
    pub text_encoder: String,
    /// Cap on transitions per batch; batches hold whole trajectories (a longer one goes alone).
    /// Used unless `batch_trajectories` is set.
    pub batch_transitions: usize,
    /// Batches of this many whole trajectories instead (the paper's and LISA's unit: 256).
    #[serde(default)]
    pub batch_trajectories: Option<usize>,
    /// Epochs over the dataset (the paper reinitialises codes during the first 200).
    pub epochs: u64,
    /// Stop after this many optimizer steps (None: run all epochs).
    pub max_iterations: Option<u64>,
    /// Stop after this many minutes of wall time (None: no limit).
    pub max_minutes: Option<f64>,
    /// Seed of every random choice (initialisation, batch order, noise, reinitialisation).
    pub seed: u64,
    /// Write a metrics line every this many iterations.
    pub log_every: u64,
    /// Write a checkpoint every this many iterations (and always at the end).
    pub checkpoint_every: u64,
    /// Also keep a copy of the weights every this many iterations in
    /// `RUN/snapshots/iter-NNNNNNNN/` (for learning curves of success); None: none.
    #[serde(default)]
    pub snapshot_every: Option<u64>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            model: ModelConfig::babyai(Method::Lcsd),
            text_encoder: "builtin".to_string(),
            batch_transitions: 256,
            batch_trajectories: None,
            epochs: 200,
            max_iterations: None,
            max_minutes: None,
            seed: 0,
            log_every: 10,
            checkpoint_every: 500,
            snapshot_every: None,
        }
    }
}

impl TrainConfig {
    /// The batch limit in force.
    pub fn batch_limit(&self) -> super::BatchLimit {
        match self.batch_trajectories {
            Some(n) => super::BatchLimit::Trajectories(n),
            None => super::BatchLimit::Transitions(self.batch_transitions),
        }
    }

    /// Defaults for `method` on BabyAI.
    pub fn babyai(method: Method) -> TrainConfig {
        TrainConfig {
            model: ModelConfig::babyai(method),
            ..Default::default()
        }
    }

    /// Parses TOML; unknown keys and impossible values are errors naming the field.
    pub fn from_toml(text: &str) -> Result<TrainConfig, String> {
        let cfg: TrainConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration as TOML (what `config.toml` in a run folder holds).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot print: {e}\n"))
    }

    /// Checks values that would make training impossible.
    pub fn validate(&self) -> Result<(), String> {
        if self.batch_transitions == 0 {
            return Err("`batch_transitions` must be at least 1".into());
        }
        if self.batch_trajectories == Some(0) {
            return Err("`batch_trajectories` must be at least 1 when given".into());
        }
        if self.snapshot_every == Some(0) {
            return Err("`snapshot_every` must be at least 1 when given".into());
        }
        if self.epochs == 0 {
            return Err("`epochs` must be at least 1".into());
        }
        if self.max_iterations == Some(0) {
            return Err("`max_iterations` must be at least 1 when given".into());
        }
        if let Some(m) = self.max_minutes {
            if !(m.is_finite() && m > 0.0) {
                return Err(format!("`max_minutes` must be a positive number, got {m}"));
            }
        }
        if self.log_every == 0 || self.checkpoint_every == 0 {
            return Err("`log_every` and `checkpoint_every` must be at least 1".into());
        }
        self.model.validate().map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_unknown_keys() {
        let cfg = TrainConfig::babyai(Method::DiffusionLisa);
        let back = TrainConfig::from_toml(&cfg.to_toml()).unwrap();
        assert_eq!(back, cfg);
        let e = TrainConfig::from_toml("batch_size = 3\n").unwrap_err();
        assert!(e.contains("batch_size"), "{e}");
        let e = TrainConfig::from_toml("batch_transitions = 0\n").unwrap_err();
        assert!(e.contains("batch_transitions"), "{e}");
        let e = TrainConfig::from_toml("[model]\nnum_codes = 2\nrecon_options = 3\n").unwrap_err();
        assert!(
            e.contains("recon_options") || e.contains("num_codes"),
            "{e}"
        );
    }
}
