//! A checkpoint ready to act: its description, the inference policy and the text encoder it was
//! trained with, checked against the observation and action spaces of BabyAI.

use super::error::{EvalError, Result};
use crate::env::grid::Action;
use crate::model::{ActionSpec, Model, ModelConfig, ObsSpec, Policy, SamplerSpec};
use crate::text::EmbeddingCache;
use crate::train::trainer::load_checkpoint_encoder;
use crate::train::CheckpointMeta;
use std::path::{Path, PathBuf};

/// A loaded checkpoint: `checkpoint.json`, the policy (single-threaded fused inference: the
/// evaluator parallelises over environments instead) and the embedding cache of its encoder.
pub struct LoadedCheckpoint {
    /// The checkpoint folder (`RUN/ckpt`).
    pub dir: PathBuf,
    pub meta: CheckpointMeta,
    pub policy: Policy,
    pub cache: EmbeddingCache,
}

impl LoadedCheckpoint {
    /// Loads `path` (a run folder or its `ckpt/` folder): description, weights, text encoder
    /// (its fingerprint must match the one the checkpoint records).
    pub fn load(path: &Path) -> Result<LoadedCheckpoint> {
        let (dir, meta) = CheckpointMeta::load(path)?;
        meta.verify_weight_file(&dir, "model.safetensors")?;
        let model = Model::load(dir.join("model.safetensors"))?;
        let cache = load_checkpoint_encoder(&meta)?;
        let policy = model.policy()?.with_fused_threads(1);
        if cache.dim() != policy.cfg.text_dim {
            return Err(EvalError::Mismatch(format!(
                "{}: the model takes {}-d text embeddings but its text encoder {} gives {}-d ones",
                dir.display(),
                policy.cfg.text_dim,
                meta.text_encoder.name,
                cache.dim()
            )));
        }
        Ok(LoadedCheckpoint {
            dir,
            meta,
            policy,
            cache,
        })
    }

    /// The model configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.policy.cfg
    }
}

/// Checks that a model reads BabyAI's observations (a MiniGrid 7×7×3 view and the direction)
/// and emits its 7 discrete actions; `what` names the checkpoint and `level` the level, for the
/// message.
pub fn check_babyai_spaces(cfg: &ModelConfig, what: &Path, level: &str) -> Result<()> {
    let obs_ok = cfg.obs.is_minigrid();
    if !obs_ok || cfg.state_dim != cfg.obs.dim() {
        let had = match cfg.obs {
            ObsSpec::State { dim } => {
                format!("a {dim}-d continuous state (a LORel/CALVIN-style observation)")
            }
            o => format!("{o:?} features of dimension {}", cfg.state_dim),
        };
        return Err(EvalError::ObsMismatch(format!(
            "{}: the checkpoint was trained on {had}, but {level} gives MiniGrid observations (a 7x7x3 view and the agent direction, features minigrid151 or minigrid-onehot); evaluate it on the environment it was trained for",
            what.display()
        )));
    }
    match &cfg.action {
        ActionSpec::Discrete { n } if *n == Action::COUNT => Ok(()),
        a => Err(EvalError::ObsMismatch(format!(
            "{}: the checkpoint's action space is {a:?}, but {level} takes {} discrete actions",
            what.display(),
            Action::COUNT
        ))),
    }
}

/// Parses a sampler: `ddpm`, `ddim` (10 steps), `ddim:STEPS` or `ddim:STEPS:ETA`; DDIM steps must
/// lie in `1..=diffusion_steps`.
pub fn parse_sampler(s: &str, diffusion_steps: usize) -> Result<SamplerSpec> {
    let bad = |why: String| {
        EvalError::Invalid(format!(
            "sampler '{s}': {why} (expected ddpm, ddim, ddim:STEPS or ddim:STEPS:ETA)"
        ))
    };
    let parts: Vec<&str> = s.trim().split(':').collect();
    let spec = match parts.as_slice() {
        ["ddpm"] => SamplerSpec::Ddpm,
        ["ddim"] => SamplerSpec::default(),
        ["ddim", steps] | ["ddim", steps, _] => {
            let steps: usize = steps
                .parse()
                .map_err(|_| bad(format!("'{steps}' is not a number of steps")))?;
            let eta = match parts.get(2) {
                Some(e) => e
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite() && *v >= 0.0)
                    .ok_or_else(|| bad(format!("eta '{e}' is not a non-negative number")))?,
                None => 0.0,
            };
            SamplerSpec::Ddim { steps, eta }
        }
        _ => return Err(bad("unknown sampler".into())),
    };
    if let SamplerSpec::Ddim { steps, .. } = spec {
        if steps == 0 || steps > diffusion_steps {
            return Err(bad(format!(
                "DDIM steps must be in 1..={diffusion_steps} (the model's diffusion steps)"
            )));
        }
    }
    Ok(spec)
}

/// `DDIM-10`, `DDIM-10 (eta 0.5)`, `DDPM-50`.
pub fn sampler_name(s: &SamplerSpec, diffusion_steps: usize) -> String {
    match *s {
        SamplerSpec::Ddpm => format!("DDPM-{diffusion_steps}"),
        SamplerSpec::Ddim { steps, eta } => {
            if eta == 0.0 {
                format!("DDIM-{steps}")
            } else {
                format!("DDIM-{steps} (eta {eta})")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samplers_parse() {
        assert_eq!(parse_sampler("ddpm", 50).unwrap(), SamplerSpec::Ddpm);
        assert_eq!(parse_sampler("ddim", 50).unwrap(), SamplerSpec::default());
        assert_eq!(
            parse_sampler("ddim:5:0.5", 50).unwrap(),
            SamplerSpec::Ddim { steps: 5, eta: 0.5 }
        );
        for bad in [
            "ddim:0",
            "ddim:51",
            "ddim:x",
            "ddim:5:-1",
            "ddim:5:nan",
            "euler",
            "",
        ] {
            assert!(parse_sampler(bad, 50).is_err(), "{bad}");
        }
        assert_eq!(sampler_name(&SamplerSpec::default(), 50), "DDIM-10");
        assert_eq!(sampler_name(&SamplerSpec::Ddpm, 50), "DDPM-50");
    }

    #[test]
    fn spaces_are_checked() {
        let p = Path::new("ck");
        assert!(check_babyai_spaces(&ModelConfig::default(), p, "GoToSeq").is_ok());
        let e = check_babyai_spaces(
            &ModelConfig::lorel(crate::model::Method::Lcsd),
            p,
            "GoToSeq",
        )
        .unwrap_err();
        assert!(matches!(e, EvalError::ObsMismatch(_)));
        assert!(e.to_string().contains("15-d continuous state"), "{e}");
        let c = ModelConfig {
            action: ActionSpec::Discrete { n: 3 },
            ..Default::default()
        };
        assert!(check_babyai_spaces(&c, p, "GoToSeq").is_err());
    }
}
