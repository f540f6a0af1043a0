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
        // A run writes its configuration to config.toml (and `--resume` writes a stored one
        // back), so it must be printable: TOML integers stop at i64::MAX.
        if let Err(e) = toml::to_string(self) {
            return Err(format!(
                "the configuration cannot be written as TOML: {e} (TOML integers stop at {})",
                i64::MAX
            ));
        }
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
        let batch = |key: &str, v: usize| {
            crate::limits::check_count(key, v as u64, crate::limits::MAX_BATCH as u64, "MAX_BATCH")
                .map_err(|e| e.to_string())
        };
        batch("batch_transitions", self.batch_transitions)?;
        if let Some(n) = self.batch_trajectories {
            batch("batch_trajectories", n)?;
        }
        self.model.validate().map_err(|e| e.to_string())?;
        // Before the data is read, a batch of whole trajectories is known to hold at least one
        // step per trajectory; the trainer checks again with the longest batch of the data.
        self.check_memory(match self.batch_trajectories {
            Some(n) => n as u64,
            None => self.batch_transitions as u64,
        })
    }

    /// Refuses a configuration whose training would need more than
    /// [`crate::limits::MAX_TRAIN_MEMORY_BYTES`] with batches of at most `batch_rows`
    /// transitions on the trainer's threads, naming the key that weighs most.
    pub fn check_memory(&self, batch_rows: u64) -> Result<(), String> {
        let threads = crate::model::fused::default_threads();
        let est = self.model.memory_estimate(batch_rows, threads);
        let limit = crate::limits::MAX_TRAIN_MEMORY_BYTES;
        if est.total_bytes() <= limit {
            return Ok(());
        }
        let key = if est.activation_bytes >= est.total_bytes() / 2 {
            if self.batch_trajectories.is_some() {
                "batch_trajectories"
            } else {
                "batch_transitions"
            }
        } else {
            let parts = self.model.param_counts();
            let big = parts
                .iter()
                .max_by_key(|p| p.params)
                .map_or("model", |p| p.key);
            return Err(format!(
                "`model.{big}`: training would need {}, over the limit of {} (MAX_TRAIN_MEMORY_BYTES in lcsd::limits); make the model smaller",
                est.describe(),
                crate::limits::format_bytes(limit)
            ));
        };
        Err(format!(
            "`{key}`: training would need {}, over the limit of {} (MAX_TRAIN_MEMORY_BYTES in lcsd::limits); use smaller batches",
            est.describe(),
            crate::limits::format_bytes(limit)
        ))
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

    #[test]
    fn toml_sizes_over_the_limits_are_errors_item8() {
        for (toml, needle) in [
            ("[model]\nnum_codes = 100000000\n", "`num_codes`: 100000000 exceeds the limit 65536"),
            ("[model]\nencoder_hidden = [100000000, 100000000]\n", "`encoder_hidden[0]`: 100000000 exceeds the limit 65536"),
            ("[model]\ndenoiser_widths = [1000000]\n", "`denoiser_widths[0]`: 1000000 exceeds the limit 65536"),
            ("[model]\ndiffusion_steps = 1000000000\n", "`diffusion_steps`: 1000000000 exceeds the limit 10000"),
            ("[model]\nskill_dim = 50000000\n", "`skill_dim`: 50000000 exceeds the limit 65536"),
            ("batch_transitions = 100000000\n", "`batch_transitions` = 100000000 exceeds the limit 1048576"),
            ("batch_trajectories = 100000000\n", "`batch_trajectories` = 100000000 exceeds the limit 1048576"),
            // Within the count limit, but the activations of a million steps are not.
            ("batch_transitions = 1048576\n", "`batch_transitions`: training would need about"),
            // Every width allowed, the whole too big for the budget.
            ("[model]\nencoder_hidden = [16384, 16384]\ndecoder_hidden = [16384, 16384]\ndenoiser_widths = [16384, 16384, 16384]\n", "MAX_"),
        ] {
            let e = TrainConfig::from_toml(toml).unwrap_err();
            assert!(e.contains(needle) && e.contains("lcsd::limits"), "{toml}: {e}");
        }
        let e = TrainConfig::from_toml("batch_transitions = 1048576\n").unwrap_err();
        assert!(
            e.contains("MAX_TRAIN_MEMORY_BYTES") && e.contains("16 GiB"),
            "{e}"
        );
        // A batch of trajectories is checked against the data's longest trajectories.
        let cfg = TrainConfig {
            batch_trajectories: Some(1000),
            ..Default::default()
        };
        cfg.validate().unwrap();
        let e = cfg.check_memory(1_000_000).unwrap_err();
        assert!(e.starts_with("`batch_trajectories`"), "{e}");
    }
}
