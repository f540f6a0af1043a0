//! The method presets, the model configuration, the [`Model`] with its training loss, and the
//! inference [`Policy`].
//!
//! Total loss (SPEC.md §2, the paper's Algorithm 1): `L = α L_skill + γ L_ddpm` with
//! `L_skill = w_rec ‖q_φ(U(z_q)) − E(l)‖² + w_commit ‖p_θ(s,l) − sg(z_q)‖²
//! (+ w_codebook ‖sg(p_θ(s,l)) − z_q‖² unless the codebook is EMA-updated)` and
//! `L_ddpm = ‖ε − ε_θ(√ᾱ_t a + √(1−ᾱ_t) ε, s, c, t)‖²`, the condition c being the quantised
//! skill z_q (or the text embedding for `lang-diffusion`).

use super::codebook::{Codebook, CodebookUpdate, ReinitConfig, ReinitEvent, ReinitMode};
use super::diffusion::{
    ActionSpec, BetaSchedule, DdimSampler, DdpmSampler, Denoiser, NoiseSchedule, SamplerSpec,
    TimeEmbedding,
};
use super::fused::{FusedPolicy, FusedTrainer};
use super::mi;
use super::obs::{ObsFeatures, ObsSpec};
use super::optim::{FusedAdamW, OptimConfig, ParamGroup};
use super::params::ParamStore;
use super::rng::ModelRng;
use super::skill_decoder::{mean_run_length, DecoderInput, DecoderSlots, PadMode, SkillDecoder};
use super::skill_encoder::SkillEncoder;
use super::{ModelError, Result};
use crate::data::EpisodeView;
use candle_core::{Device, Tensor, Var};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// Index of a code in the skill codebook.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct SkillId(pub u32);

impl std::fmt::Display for SkillId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "skill {}", self.0)
    }
}

/// The methods of the paper's tables, each a preset of the same model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Skill encoder + VQ + decoder + reinitialisation + diffusion policy conditioned on z_q.
    #[default]
    Lcsd,
    /// The diffusion policy conditioned on the text embedding; no skills.
    LangDiffusion,
    /// The paper's "diffusion encoder" / Diffusion-LISA ablation: LISA's skill encoder + VQ (no
    /// decoder, no reinitialisation, a new skill every `horizon` steps) under the diffusion
    /// policy. Not LISA itself, whose policy is a Decision Transformer. Old name: `lisa`.
    #[serde(alias = "lisa")]
    DiffusionLisa,
    /// `diffusion-lisa` with code reinitialisation. Old name: `lisa-init`.
    #[serde(alias = "lisa-init")]
    DiffusionLisaInit,
    /// `lcsd` without reinitialisation.
    LcsdNoReinit,
    /// `lcsd` without the decoder ("Diffusion encoder" + reinitialisation).
    LcsdNoDecoder,
}

impl Method {
    pub const ALL: [Method; 6] = [
        Method::Lcsd,
        Method::LangDiffusion,
        Method::DiffusionLisa,
        Method::DiffusionLisaInit,
        Method::LcsdNoReinit,
        Method::LcsdNoDecoder,
    ];

    /// The preset's name (`"lcsd"`, `"lang-diffusion"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Method::Lcsd => "lcsd",
            Method::LangDiffusion => "lang-diffusion",
            Method::DiffusionLisa => "diffusion-lisa",
            Method::DiffusionLisaInit => "diffusion-lisa-init",
            Method::LcsdNoReinit => "lcsd-no-reinit",
            Method::LcsdNoDecoder => "lcsd-no-decoder",
        }
    }

    /// Skill encoder and codebook present.
    pub fn uses_skills(self) -> bool {
        self != Method::LangDiffusion
    }

    /// Skill decoder (instruction recovery) present.
    pub fn uses_decoder(self) -> bool {
        matches!(self, Method::Lcsd | Method::LcsdNoReinit)
    }

    /// Code reinitialisation enabled.
    pub fn uses_reinit(self) -> bool {
        matches!(
            self,
            Method::Lcsd | Method::DiffusionLisaInit | Method::LcsdNoDecoder
        )
    }

    /// A skill is chosen every `horizon` steps and held in between (LISA).
    pub fn holds_skills(self) -> bool {
        matches!(self, Method::DiffusionLisa | Method::DiffusionLisaInit)
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        // The names before the Diffusion-LISA rename still parse (old scripts and checkpoints).
        let s = match s {
            "lisa" => "diffusion-lisa",
            "lisa-init" => "diffusion-lisa-init",
            other => other,
        };
        Method::ALL
            .iter()
            .copied()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!("unknown method '{s}' (expected one of: lcsd, lang-diffusion, diffusion-lisa, diffusion-lisa-init, lcsd-no-reinit, lcsd-no-decoder)")
            })
    }
}

/// How the reconstruction error `q_φ(U(z)) − E(l)` is reduced to the loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ReconReduction {
    /// The paper's squared L2 norm: summed over the embedding's dimensions, averaged over
    /// trajectories.
    #[default]
    Sum,
    /// Averaged over trajectories and dimensions (PyTorch's `F.mse_loss`; 1/L of `sum`). What
    /// checkpoints written before this option were trained with.
    Mean,
}

/// How the text embedding is scaled where it is a network input (the skill encoder's input,
/// Lang+Diffusion's condition). The decoder's target is always the raw `E(l)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TextInput {
    /// Multiplied by √L: a unit-norm embedding then has entries of root-mean-square 1, the
    /// scale of the (unit-scaled) state features beside it.
    #[default]
    Standardised,
    /// As the encoder gives it (a unit-norm embedding has entries of about 1/√L ≈ 0.05 at
    /// L = 384). What checkpoints written before this option were trained with.
    Raw,
}

/// Every hyper-parameter of the model. Defaults: SPEC.md §3, BabyAI column.
///
/// A configuration written by a user gets the defaults below for every key it leaves out. A
/// configuration stored in a checkpoint goes through [`ModelConfig::from_stored_json`], which
/// gives the options added after the first release their old behaviour when it does not name
/// them, so old checkpoints load as they were trained.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    /// Which preset (decides which parts exist and whether codes are reinitialised).
    pub method: Method,
    /// Observation features. **\[decision\]** BabyAI: LISA's 151-value encoding with each channel
    /// scaled to [0, 1] (`minigrid151-unit`); `minigrid151` is LISA's raw integers.
    pub obs: ObsSpec,
    /// Their dimension; must equal `obs`'s.
    pub state_dim: usize,
    /// Text-embedding dimension (all-MiniLM-L6-v2: 384; CLIP RN50: 1024).
    pub text_dim: usize,
    /// Action space (BabyAI: 7 discrete actions).
    pub action: ActionSpec,
    /// Codebook dimension d (paper: 16).
    pub skill_dim: usize,
    /// Codebook size M (paper: 20 BabyAI/CALVIN, 30 LORel).
    pub num_codes: usize,
    /// Skill-encoder hidden widths. **\[decision\]** the paper says "linear MLP"; 256, 256.
    pub encoder_hidden: Vec<usize>,
    /// Codebook term or EMA updates.
    pub codebook_update: CodebookUpdate,
    /// Code reinitialisation (applies only to methods that use it).
    pub reinit: ReinitConfig,
    /// Decoder hidden widths (3 linear layers in all). **\[decision\]** 256, 256.
    pub decoder_hidden: Vec<usize>,
    /// Reconstruction options K (paper: 3 BabyAI, 4 LORel, 2 CALVIN).
    pub recon_options: usize,
    /// Padding of trajectories with fewer than K runs. **\[decision\]** learned "no skill" vector.
    pub pad: PadMode,
    /// Which runs of a trajectory's skills the decoder reads (the paper: the first K).
    pub decoder_input: DecoderInput,
    /// Reduction of the reconstruction error (the paper: squared L2 norm, `sum`).
    pub recon_reduction: ReconReduction,
    /// Scale of the text embedding as a network input. **\[decision\]** `standardised`.
    pub text_input: TextInput,
    /// `diffusion-lisa`: steps a chosen skill is held (LISA: 10).
    pub horizon: usize,
    /// Sinusoidal timestep features. **\[decision\]** 32.
    pub time_dim: usize,
    /// Width of the timestep MLP (time_dim -> hidden -> hidden). **\[decision\]** 128.
    pub time_hidden: usize,
    /// Denoiser block widths, down then up. **\[decision\]** 512-256-128-256-512.
    pub denoiser_widths: Vec<usize>,
    /// Project state/time/condition into every block (SPEC), or only into the first.
    pub condition_every_block: bool,
    /// U-Net skip connections (block j gets block n−1−j's output for the second half).
    pub skips: bool,
    /// Diffusion timesteps T (paper: 50 BabyAI/CALVIN, 100 LORel).
    pub diffusion_steps: usize,
    /// β schedule. **\[decision\]** squaredcos_cap_v2.
    pub beta_schedule: BetaSchedule,
    /// Clip the predicted x_0 to [−1, 1] while sampling. **\[decision\]** on.
    pub clip_sample: bool,
    /// Default inference sampler (paper: DDIM with 10 steps, or DDPM).
    pub sampler: SamplerSpec,
    /// α, skill loss weight (paper: 2.0 BabyAI/LORel, 5.0 CALVIN).
    pub alpha: f64,
    /// γ, behaviour (diffusion) loss weight (paper: 5.0).
    pub gamma: f64,
    /// Reconstruction weight w_rec (paper: 0.01 BabyAI/LORel, 0.1 CALVIN).
    pub w_rec: f64,
    /// Commitment weight w_commit (paper: 1.0).
    pub w_commit: f64,
    /// Temperature of the logged `mi_relative_bits`, relative to the codebook's mean squared
    /// inter-code distance (`mi_bits` is SPEC.md §6's, temperature 1). Measurement only.
    pub mi_relative_temperature: f64,
    /// Codebook-term weight (VQ-VAE: 1.0), unused with EMA updates.
    pub w_codebook: f64,
    /// Optimizer (per-group learning rates).
    pub optim: OptimConfig,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            method: Method::Lcsd,
            obs: ObsSpec::Minigrid151Unit,
            state_dim: 151,
            text_dim: 384,
            action: ActionSpec::Discrete { n: 7 },
            skill_dim: 16,
            num_codes: 20,
            encoder_hidden: vec![256, 256],
            codebook_update: CodebookUpdate::Loss,
            reinit: ReinitConfig::default(),
            decoder_hidden: vec![256, 256],
            recon_options: 3,
            pad: PadMode::Learned,
            decoder_input: DecoderInput::FirstRuns,
            recon_reduction: ReconReduction::Sum,
            text_input: TextInput::Standardised,
            horizon: 10,
            time_dim: 32,
            time_hidden: 128,
            denoiser_widths: vec![512, 256, 128, 256, 512],
            condition_every_block: true,
            skips: true,
            diffusion_steps: 50,
            beta_schedule: BetaSchedule::SquaredcosCapV2,
            clip_sample: true,
            sampler: SamplerSpec::default(),
            alpha: 2.0,
            gamma: 5.0,
            w_rec: 0.01,
            w_commit: 1.0,
            mi_relative_temperature: 0.1,
            w_codebook: 1.0,
            optim: OptimConfig::default(),
        }
    }
}

impl ModelConfig {
    /// BabyAI defaults with `method`.
    pub fn babyai(method: Method) -> Self {
        ModelConfig {
            method,
            ..Default::default()
        }
    }

    /// LORel (SPEC.md §3): M = 30, K = 4, T = 100; continuous 5-d actions whose range the trainer
    /// fits to the data; 15-d state.
    pub fn lorel(method: Method) -> Self {
        ModelConfig {
            method,
            obs: ObsSpec::State { dim: 15 },
            state_dim: 15,
            action: ActionSpec::Continuous {
                min: vec![-1.0; 5],
                max: vec![1.0; 5],
            },
            num_codes: 30,
            recon_options: 4,
            diffusion_steps: 100,
            ..Default::default()
        }
    }

    /// CALVIN (SPEC.md §3): α = 5, w_rec = 0.1, K = 2; 21-d state, 7-d continuous actions.
    pub fn calvin(method: Method) -> Self {
        ModelConfig {
            method,
            obs: ObsSpec::State { dim: 21 },
            state_dim: 21,
            action: ActionSpec::Continuous {
                min: vec![-1.0; 7],
                max: vec![1.0; 7],
            },
            alpha: 5.0,
            w_rec: 0.1,
            recon_options: 2,
            ..Default::default()
        }
    }

    /// The fixed reference workload (for comparison with the same model in PyTorch):
    /// state 147, text 384; encoder 531→256→256→16 (Mish); codebook 20×16; decoder 4 codes
    /// (64)→256→256→384; time embedding sinusoidal 32→128→128; denoiser input
    /// 7+128+147+16 = 298 → 512 ×5 → 7 with skips (h4 += h2, h5 += h1), conditioned in the
    /// first block only; loss eps-MSE + recon-MSE + codebook + 0.25 commitment; AdamW; T = 50.
    pub fn reference_workload() -> Self {
        let reinit = ReinitConfig {
            mode: ReinitMode::None,
            ..Default::default()
        };
        ModelConfig {
            method: Method::Lcsd,
            obs: ObsSpec::State { dim: 147 },
            state_dim: 147,
            recon_options: 4,
            denoiser_widths: vec![512; 5],
            condition_every_block: false,
            reinit,
            alpha: 1.0,
            gamma: 1.0,
            w_rec: 1.0,
            w_commit: 0.25,
            w_codebook: 1.0,
            // As the PyTorch reference computes it (F.mse_loss, raw embedding).
            recon_reduction: ReconReduction::Mean,
            text_input: TextInput::Raw,
            ..Default::default()
        }
    }

    /// The factor the text embedding is multiplied by where it is a network input.
    pub fn text_input_scale(&self) -> f32 {
        match self.text_input {
            TextInput::Raw => 1.0,
            TextInput::Standardised => (self.text_dim as f32).sqrt(),
        }
    }

    /// The reinitialisation rule in force: the configured one if the method uses it, else none.
    pub fn effective_reinit(&self) -> ReinitMode {
        if self.method.uses_reinit() {
            self.reinit.mode
        } else {
            ReinitMode::None
        }
    }

    /// Dimension of the denoiser's condition: d (skills) or text_dim (`lang-diffusion`).
    pub fn cond_dim(&self) -> usize {
        if self.method.uses_skills() {
            self.skill_dim
        } else {
            self.text_dim
        }
    }

    /// The first field, if any, in which `other` describes a different network (method, sizes,
    /// observation and action spaces, diffusion steps...). Training-only settings (loss weights,
    /// optimizer, reinitialisation schedule, sampler) are not compared.
    pub fn architecture_difference(&self, other: &ModelConfig) -> Option<&'static str> {
        let a = self;
        let b = other;
        let ema = |c: &ModelConfig| matches!(c.codebook_update, CodebookUpdate::Ema { .. });
        let checks: [(&'static str, bool); 21] = [
            ("method", a.method == b.method),
            ("obs", a.obs == b.obs),
            ("state_dim", a.state_dim == b.state_dim),
            ("text_dim", a.text_dim == b.text_dim),
            ("action", a.action == b.action),
            ("skill_dim", a.skill_dim == b.skill_dim),
            ("num_codes", a.num_codes == b.num_codes),
            ("encoder_hidden", a.encoder_hidden == b.encoder_hidden),
            ("codebook_update", ema(a) == ema(b)),
            ("decoder_hidden", a.decoder_hidden == b.decoder_hidden),
            ("recon_options", a.recon_options == b.recon_options),
            ("pad", a.pad == b.pad),
            ("decoder_input", a.decoder_input == b.decoder_input),
            ("text_input", a.text_input == b.text_input),
            ("time_dim", a.time_dim == b.time_dim),
            ("time_hidden", a.time_hidden == b.time_hidden),
            ("denoiser_widths", a.denoiser_widths == b.denoiser_widths),
            (
                "condition_every_block",
                a.condition_every_block == b.condition_every_block,
            ),
            ("skips", a.skips == b.skips),
            ("diffusion_steps", a.diffusion_steps == b.diffusion_steps),
            ("beta_schedule", a.beta_schedule == b.beta_schedule),
        ];
        checks.iter().find(|(_, same)| !same).map(|(f, _)| *f)
    }

    /// Fills in, in a configuration stored by an older version (a JSON object), the values that
    /// version trained with for the options it did not know: `recon_reduction = "mean"`,
    /// `text_input = "raw"`, `obs = minigrid151`, no `reinit.until_fraction`.
    pub fn upgrade_stored(value: &mut serde_json::Value) {
        let Some(obj) = value.as_object_mut() else {
            return;
        };
        for (key, old) in [
            ("recon_reduction", serde_json::json!("mean")),
            ("text_input", serde_json::json!("raw")),
            ("obs", serde_json::json!({"kind": "minigrid151"})),
        ] {
            obj.entry(key).or_insert(old);
        }
        if let Some(r) = obj.get_mut("reinit").and_then(|r| r.as_object_mut()) {
            r.entry("until_fraction").or_insert(serde_json::Value::Null);
        } else {
            obj.insert("reinit".into(), serde_json::json!({"until_fraction": null}));
        }
    }

    /// Parses a configuration stored in a checkpoint (JSON), old versions' included (see
    /// [`ModelConfig::upgrade_stored`]).
    pub fn from_stored_json(text: &str) -> std::result::Result<Self, serde_json::Error> {
        let mut v: serde_json::Value = serde_json::from_str(text)?;
        Self::upgrade_stored(&mut v);
        serde_json::from_value(v)
    }

    /// Parses a TOML configuration (unknown keys are errors).
    pub fn from_toml(s: &str) -> Result<Self> {
        let cfg: ModelConfig =
            toml::from_str(s).map_err(|e| ModelError::config("toml", e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<()> {
        let pos = |field: &str, v: usize| -> Result<()> {
            if v == 0 {
                Err(ModelError::config(field, "must be at least 1"))
            } else {
                Ok(())
            }
        };
        pos("state_dim", self.state_dim)?;
        pos("text_dim", self.text_dim)?;
        pos("skill_dim", self.skill_dim)?;
        pos("num_codes", self.num_codes)?;
        pos("recon_options", self.recon_options)?;
        pos("horizon", self.horizon)?;
        pos("time_dim", self.time_dim)?;
        pos("time_hidden", self.time_hidden)?;
        pos("diffusion_steps", self.diffusion_steps)?;
        self.check_limits()?;
        if !self.time_dim.is_multiple_of(2) {
            return Err(ModelError::config(
                "time_dim",
                format!("must be even, got {}", self.time_dim),
            ));
        }
        if self.obs.dim() != self.state_dim {
            return Err(ModelError::config(
                "state_dim",
                format!(
                    "{} does not match the observation features {:?} ({} values)",
                    self.state_dim,
                    self.obs,
                    self.obs.dim()
                ),
            ));
        }
        match &self.action {
            ActionSpec::Discrete { n } => pos("action.n", *n)?,
            ActionSpec::Continuous { min, max } => {
                if min.is_empty() || min.len() != max.len() {
                    return Err(ModelError::config(
                        "action",
                        "min and max must be non-empty and of equal length",
                    ));
                }
                if min
                    .iter()
                    .zip(max)
                    .any(|(a, b)| !(a.is_finite() && b.is_finite() && a <= b))
                {
                    return Err(ModelError::config(
                        "action",
                        "each min must be finite and at most its max",
                    ));
                }
            }
        }
        if self.recon_options > self.num_codes {
            return Err(ModelError::config(
                "recon_options",
                format!(
                    "K = {} exceeds the codebook size M = {}",
                    self.recon_options, self.num_codes
                ),
            ));
        }
        for (field, w) in [
            ("encoder_hidden", &self.encoder_hidden),
            ("decoder_hidden", &self.decoder_hidden),
        ] {
            if w.contains(&0) {
                return Err(ModelError::config(field, "widths must be at least 1"));
            }
        }
        if self.decoder_hidden.len() != 2 {
            return Err(ModelError::config(
                "decoder_hidden",
                "the decoder is a 3-layer MLP: give exactly two hidden widths",
            ));
        }
        let w = &self.denoiser_widths;
        if w.is_empty() || w.contains(&0) {
            return Err(ModelError::config(
                "denoiser_widths",
                "need at least one block, widths at least 1",
            ));
        }
        if self.skips {
            let n = w.len();
            for j in 0..n {
                if let Some(src) = Denoiser::skip_source(n, j) {
                    if w[src] != w[j] {
                        return Err(ModelError::config(
                            "denoiser_widths",
                            format!("skip connection from block {src} to block {j} needs equal widths, got {} and {}", w[src], w[j]),
                        ));
                    }
                }
            }
        }
        for (field, v) in [
            ("alpha", self.alpha),
            ("gamma", self.gamma),
            ("w_rec", self.w_rec),
            ("w_commit", self.w_commit),
            ("w_codebook", self.w_codebook),
            ("mi_relative_temperature", self.mi_relative_temperature),
            ("optim.lr_policy", self.optim.lr_policy),
            ("optim.lr_skill", self.optim.lr_skill),
            ("optim.weight_decay", self.optim.weight_decay),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ModelError::config(
                    field,
                    format!("must be finite and non-negative, got {v}"),
                ));
            }
        }
        // AdamW divides by sqrt(v) + eps: 0 divides by zero on a parameter whose gradient is 0.
        if !(self.optim.eps.is_finite() && self.optim.eps > 0.0) {
            return Err(ModelError::config(
                "optim.eps",
                format!("must be finite and positive, got {}", self.optim.eps),
            ));
        }
        for (field, v) in [
            ("optim.beta1", self.optim.beta1),
            ("optim.beta2", self.optim.beta2),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(ModelError::config(
                    field,
                    format!("must be in [0, 1), got {v}"),
                ));
            }
        }
        if let CodebookUpdate::Ema { decay, epsilon } = self.codebook_update {
            if !(decay > 0.0 && decay < 1.0) {
                return Err(ModelError::config(
                    "codebook_update.decay",
                    format!("must be in (0, 1), got {decay}"),
                ));
            }
            if !(epsilon.is_finite() && epsilon > 0.0) {
                return Err(ModelError::config(
                    "codebook_update.epsilon",
                    "must be positive",
                ));
            }
        }
        if matches!(self.reinit.mode, ReinitMode::Lcsd | ReinitMode::Uniform)
            && self.reinit.every == 0
        {
            return Err(ModelError::config("reinit.every", "must be at least 1"));
        }
        self.reinit
            .validate()
            .map_err(|m| ModelError::config("reinit.until_fraction", m))?;
        if let SamplerSpec::Ddim { steps, eta } = self.sampler {
            if steps == 0 || steps > self.diffusion_steps {
                return Err(ModelError::config(
                    "sampler.steps",
                    format!("must be in 1..={} (T), got {steps}", self.diffusion_steps),
                ));
            }
            if !(eta.is_finite() && eta >= 0.0) {
                return Err(ModelError::config(
                    "sampler.eta",
                    "must be finite and non-negative",
                ));
            }
        }
        Ok(())
    }

    /// The sizes of [`crate::limits`]: every width, layer count, codebook size and step count,
    /// then the parameter count, before anything is built from this configuration.
    fn check_limits(&self) -> Result<()> {
        use crate::limits::{self, check_count};
        let over = |e: limits::LimitError| ModelError::config(&e.key, e.message());
        let count = |key: &str, v: usize, max: usize, constant: &'static str| {
            check_count(key, v as u64, max as u64, constant).map_err(over)
        };
        let width = |key: &str, v: usize| count(key, v, limits::MAX_WIDTH, "MAX_WIDTH");
        width("state_dim", self.state_dim)?;
        width("text_dim", self.text_dim)?;
        width("skill_dim", self.skill_dim)?;
        width("time_dim", self.time_dim)?;
        width("time_hidden", self.time_hidden)?;
        width(
            match self.action {
                ActionSpec::Discrete { .. } => "action.n",
                ActionSpec::Continuous { .. } => "action.min",
            },
            self.action.dim(),
        )?;
        count(
            "num_codes",
            self.num_codes,
            limits::MAX_NUM_CODES,
            "MAX_NUM_CODES",
        )?;
        // K <= M is checked with its own message below; bounded here so that K·d cannot overflow.
        count(
            "recon_options",
            self.recon_options,
            limits::MAX_NUM_CODES,
            "MAX_NUM_CODES",
        )?;
        count(
            "diffusion_steps",
            self.diffusion_steps,
            limits::MAX_DIFFUSION_STEPS,
            "MAX_DIFFUSION_STEPS",
        )?;
        for (key, widths) in [
            ("encoder_hidden", &self.encoder_hidden),
            ("decoder_hidden", &self.decoder_hidden),
            ("denoiser_widths", &self.denoiser_widths),
        ] {
            count(
                &format!("{key} (layers)"),
                widths.len(),
                limits::MAX_LAYERS,
                "MAX_LAYERS",
            )?;
            for (i, &w) in widths.iter().enumerate() {
                width(&format!("{key}[{i}]"), w)?;
            }
        }
        let parts = self.param_counts();
        let total: u64 = parts.iter().map(|p| p.params).sum();
        if total > limits::MAX_PARAMS {
            let big = parts
                .iter()
                .max_by_key(|p| p.params)
                .expect("the denoiser always exists");
            return Err(ModelError::config(
                big.key,
                format!(
                    "the model would have {total} parameters ({} of them in the {}), over the limit of {} (MAX_PARAMS in lcsd::limits)",
                    big.params,
                    big.part,
                    limits::MAX_PARAMS
                ),
            ));
        }
        Ok(())
    }

    /// The scalar weights of each part this configuration builds, counted from its shapes alone
    /// (nothing is allocated; equal to [`Model::num_params`] of the built model). Each part
    /// names the key that sizes it. Call on a configuration whose widths are within
    /// [`crate::limits::MAX_WIDTH`] (as [`ModelConfig::validate`] does), so no count overflows.
    pub fn param_counts(&self) -> Vec<ParamCount> {
        fn mlp(widths: &[usize]) -> u64 {
            widths
                .windows(2)
                .map(|w| (w[0] as u64) * (w[1] as u64) + w[1] as u64)
                .sum()
        }
        let with = |first: usize, hidden: &[usize], last: usize| {
            let mut w = vec![first];
            w.extend_from_slice(hidden);
            w.push(last);
            w
        };
        let (s, l, d, a) = (
            self.state_dim,
            self.text_dim,
            self.skill_dim,
            self.action.dim(),
        );
        let mut out = Vec::new();
        if self.method.uses_skills() {
            out.push(ParamCount {
                key: "encoder_hidden",
                part: "skill encoder",
                params: mlp(&with(s + l, &self.encoder_hidden, d)),
            });
            out.push(ParamCount {
                key: "num_codes",
                part: "codebook",
                params: self.num_codes as u64 * d as u64,
            });
        }
        if self.method.uses_decoder() {
            let pad = if self.pad == PadMode::Learned { d } else { 0 };
            out.push(ParamCount {
                key: "decoder_hidden",
                part: "skill decoder",
                params: mlp(&with(self.recon_options * d, &self.decoder_hidden, l)) + pad as u64,
            });
        }
        out.push(ParamCount {
            key: "time_hidden",
            part: "timestep embedding",
            params: mlp(&[self.time_dim, self.time_hidden, self.time_hidden]),
        });
        let ctx = (s + self.time_hidden + self.cond_dim()) as u64;
        let mut prev = a as u64;
        let mut den = 0u64;
        for (j, &w) in self.denoiser_widths.iter().enumerate() {
            let w = w as u64;
            den += prev * w + w;
            if j == 0 || self.condition_every_block {
                den += ctx * w;
            }
            prev = w;
        }
        den += prev * a as u64 + a as u64;
        out.push(ParamCount {
            key: "denoiser_widths",
            part: "denoiser",
            params: den,
        });
        out
    }

    /// The memory training this configuration needs, estimated from its shapes before anything
    /// is allocated: f32 weights, the two Adam moments, one gradient buffer per training thread
    /// (the fused step gives each thread its own), the codebook's statistics, the noise schedule,
    /// and the activations of a batch of `batch_rows` transitions (inputs, and each layer's
    /// output, derivative and gradient, for every layer that runs per step).
    pub fn memory_estimate(&self, batch_rows: u64, threads: usize) -> MemoryEstimate {
        let params: u64 = self.param_counts().iter().map(|p| p.params).sum();
        let f32s = |n: u64| n.saturating_mul(4);
        let codebook = if self.method.uses_skills() {
            // usage counts, EMA counts and sums (f64)
            (self.num_codes as u64).saturating_mul(8 * (self.skill_dim as u64 + 2))
        } else {
            0
        };
        let schedule = 3 * 8 * self.diffusion_steps as u64;
        let (s, l, a) = (
            self.state_dim as u64,
            self.text_dim as u64,
            self.action.dim() as u64,
        );
        let ctx = s + self.time_hidden as u64 + self.cond_dim() as u64;
        let sum = |w: &[usize]| w.iter().map(|&x| x as u64).sum::<u64>();
        let mut layers = 2 * self.time_hidden as u64 + sum(&self.denoiser_widths) + a;
        if self.method.uses_skills() {
            layers += sum(&self.encoder_hidden) + self.skill_dim as u64;
        }
        if self.method.uses_decoder() {
            // per trajectory, bounded here by one per step
            layers += sum(&self.decoder_hidden) + l + (self.recon_options * self.skill_dim) as u64;
        }
        let per_row = s + l + a + ctx + 3 * layers;
        MemoryEstimate {
            params,
            weights_bytes: f32s(params),
            adam_bytes: f32s(params).saturating_mul(2),
            gradient_bytes: f32s(params).saturating_mul(threads.max(1) as u64),
            threads: threads.max(1),
            other_bytes: codebook + schedule,
            batch_rows,
            activation_bytes: f32s(per_row).saturating_mul(batch_rows),
        }
    }
}

/// The scalar weights of one part of a model (see [`ModelConfig::param_counts`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamCount {
    /// The configuration key that sizes the part (`encoder_hidden`).
    pub key: &'static str,
    /// The part, in words (`skill encoder`).
    pub part: &'static str,
    pub params: u64,
}

/// What training a configuration needs in memory (see [`ModelConfig::memory_estimate`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MemoryEstimate {
    pub params: u64,
    pub weights_bytes: u64,
    /// The two Adam moments.
    pub adam_bytes: u64,
    /// One gradient buffer per thread.
    pub gradient_bytes: u64,
    pub threads: usize,
    /// Codebook statistics and the noise schedule.
    pub other_bytes: u64,
    /// Transitions in the largest batch.
    pub batch_rows: u64,
    pub activation_bytes: u64,
}

impl MemoryEstimate {
    pub fn total_bytes(&self) -> u64 {
        self.weights_bytes
            .saturating_add(self.adam_bytes)
            .saturating_add(self.gradient_bytes)
            .saturating_add(self.other_bytes)
            .saturating_add(self.activation_bytes)
    }

    /// `about 20.5 GiB (weights 1 GiB, Adam moments 2 GiB, gradients 2 GiB for 2 threads,
    /// activations 15.5 GiB for a batch of 1048576 transitions)`.
    pub fn describe(&self) -> String {
        use crate::limits::format_bytes as b;
        format!(
            "about {} (weights {}, Adam moments {}, gradients {} for {} thread(s), activations {} for a batch of {} transitions)",
            b(self.total_bytes()),
            b(self.weights_bytes),
            b(self.adam_bytes),
            b(self.gradient_bytes),
            self.threads,
            b(self.activation_bytes),
            self.batch_rows
        )
    }
}

/// A training batch of whole trajectories (or windows of them), steps flattened.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Observation features: (B, S).
    pub obs: Tensor,
    /// Text embedding of each trajectory's instruction: (N, L).
    pub text: Tensor,
    /// Actions normalised to [−1, 1] (one-hot {−1, 1} for discrete): (B, A).
    pub actions: Tensor,
    /// Trajectory n holds steps `offsets[n]..offsets[n+1]` (N + 1 entries, from 0 to B).
    pub offsets: Vec<usize>,
    /// Position of each step in its episode (LISA's holding counts from the episode start).
    pub episode_steps: Vec<usize>,
    pub(crate) obs_host: Vec<f32>,
    pub(crate) text_host: Vec<f32>,
    pub(crate) actions_host: Vec<f32>,
    pub(crate) state_dim: usize,
    pub(crate) text_dim: usize,
    pub(crate) action_dim: usize,
}

fn check_finite(what: &str, v: &[f32]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(ModelError::Batch(format!(
            "non-finite value in {what} at position {i}"
        ))),
        None => Ok(()),
    }
}

impl Batch {
    /// A batch from row-major buffers: `obs` (B · state_dim), `text` (N · text_dim), `actions`
    /// (B · action_dim, already normalised), `offsets` (N + 1). Episode positions default to the
    /// step's position in its trajectory.
    pub fn new(
        state_dim: usize,
        obs: Vec<f32>,
        text_dim: usize,
        text: Vec<f32>,
        action_dim: usize,
        actions: Vec<f32>,
        offsets: Vec<usize>,
    ) -> Result<Batch> {
        if state_dim == 0 || text_dim == 0 || action_dim == 0 {
            return Err(ModelError::Batch("zero feature dimension".into()));
        }
        if !obs.len().is_multiple_of(state_dim) {
            return Err(ModelError::Batch(format!(
                "{} observation values are not rows of {state_dim}",
                obs.len()
            )));
        }
        let b = obs.len() / state_dim;
        if b == 0 {
            return Err(ModelError::Batch("empty batch (no steps)".into()));
        }
        if actions.len() != b * action_dim {
            return Err(ModelError::Batch(format!(
                "{} action values for {b} steps of dimension {action_dim}",
                actions.len()
            )));
        }
        if offsets.len() < 2 || offsets[0] != 0 || *offsets.last().unwrap() != b {
            return Err(ModelError::Batch(format!(
                "trajectory offsets must run from 0 to {b} (the step count), got {:?}",
                offsets
            )));
        }
        if offsets.windows(2).any(|w| w[1] <= w[0]) {
            return Err(ModelError::Batch(
                "every trajectory must hold at least one step (offsets strictly increasing)".into(),
            ));
        }
        let n = offsets.len() - 1;
        if text.len() != n * text_dim {
            return Err(ModelError::Batch(format!(
                "{} text values for {n} trajectories of dimension {text_dim}",
                text.len()
            )));
        }
        check_finite("observations", &obs)?;
        check_finite("text embeddings", &text)?;
        check_finite("actions", &actions)?;
        let mut episode_steps = vec![0; b];
        for w in offsets.windows(2) {
            for (i, s) in (w[0]..w[1]).enumerate() {
                episode_steps[s] = i;
            }
        }
        let dev = Device::Cpu;
        Ok(Batch {
            obs: Tensor::from_slice(&obs, (b, state_dim), &dev)?,
            text: Tensor::from_slice(&text, (n, text_dim), &dev)?,
            actions: Tensor::from_slice(&actions, (b, action_dim), &dev)?,
            offsets,
            episode_steps,
            obs_host: obs,
            text_host: text,
            actions_host: actions,
            state_dim,
            text_dim,
            action_dim,
        })
    }

    /// Sets each step's position in its episode (for windows that do not start at step 0).
    pub fn with_episode_steps(mut self, steps: Vec<usize>) -> Result<Batch> {
        if steps.len() != self.len() {
            return Err(ModelError::Batch(format!(
                "{} episode positions for {} steps",
                steps.len(),
                self.len()
            )));
        }
        self.episode_steps = steps;
        Ok(self)
    }

    /// A batch from dataset episodes: `parts[n] = (episode, step range, text embedding)`.
    pub fn from_episode_ranges(
        parts: &[(EpisodeView<'_>, Range<usize>, &[f32])],
        features: &dyn ObsFeatures,
        action: &ActionSpec,
    ) -> Result<Batch> {
        if parts.is_empty() {
            return Err(ModelError::Batch("empty batch (no trajectories)".into()));
        }
        let text_dim = parts[0].2.len();
        let (mut obs, mut text, mut acts, mut offsets, mut pos) =
            (Vec::new(), Vec::new(), Vec::new(), vec![0], Vec::new());
        for (n, (ep, range, emb)) in parts.iter().enumerate() {
            if range.end > ep.len() || range.is_empty() {
                return Err(ModelError::Batch(format!("trajectory {n} (episode {}): step range {range:?} is empty or beyond its {} steps", ep.index, ep.len())));
            }
            if emb.len() != text_dim {
                return Err(ModelError::Batch(format!(
                    "trajectory {n}: text embedding of length {}, expected {text_dim}",
                    emb.len()
                )));
            }
            obs.extend(
                features.minigrid_vec(&ep.images[range.clone()], &ep.directions[range.clone()])?,
            );
            let a = action
                .encode_discrete(&ep.actions[range.clone()])
                .map_err(|e| {
                    ModelError::Batch(format!("trajectory {n} (episode {}): {e}", ep.index))
                })?;
            acts.extend(a);
            text.extend_from_slice(emb);
            pos.extend(range.clone());
            offsets.push(offsets.last().unwrap() + range.len());
        }
        Batch::new(
            features.dim(),
            obs,
            text_dim,
            text,
            action.dim(),
            acts,
            offsets,
        )?
        .with_episode_steps(pos)
    }

    /// A batch of whole episodes, `texts[n]` the embedding of episode n's instruction.
    pub fn from_episodes(
        episodes: &[EpisodeView<'_>],
        texts: &[&[f32]],
        features: &dyn ObsFeatures,
        action: &ActionSpec,
    ) -> Result<Batch> {
        if episodes.len() != texts.len() {
            return Err(ModelError::Batch(format!(
                "{} episodes but {} text embeddings",
                episodes.len(),
                texts.len()
            )));
        }
        let parts: Vec<_> = episodes
            .iter()
            .zip(texts)
            .map(|(e, t)| (*e, 0..e.len(), *t))
            .collect();
        Self::from_episode_ranges(&parts, features, action)
    }

    /// Steps B.
    pub fn len(&self) -> usize {
        self.obs_host.len() / self.state_dim
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Trajectories N.
    pub fn num_trajectories(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Trajectory index of each step.
    pub fn step_trajectory(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.len());
        for (n, w) in self.offsets.windows(2).enumerate() {
            out.extend(std::iter::repeat_n(n as u32, w[1] - w[0]));
        }
        out
    }

    /// Row-major `[obs; text_scale · text]` per step: (B · (S + L)), the skill encoder's input
    /// (`text_scale`: [`ModelConfig::text_input_scale`]).
    pub fn encoder_input(&self, text_scale: f32) -> Vec<f32> {
        let (s, l) = (self.state_dim, self.text_dim);
        let mut out = Vec::with_capacity(self.len() * (s + l));
        for (n, w) in self.offsets.windows(2).enumerate() {
            let t = &self.text_host[n * l..(n + 1) * l];
            for i in w[0]..w[1] {
                out.extend_from_slice(&self.obs_host[i * s..(i + 1) * s]);
                out.extend(t.iter().map(|v| v * text_scale));
            }
        }
        out
    }

    /// For LISA's holding: the steps whose encoder output picks a skill (the first step of each
    /// trajectory and every step at an episode position divisible by `horizon`), and for every
    /// step the index (into that list) of the anchor it takes its skill from.
    pub fn hold_anchors(&self, horizon: usize) -> (Vec<u32>, Vec<u32>) {
        let mut anchors = Vec::new();
        let mut of_step = Vec::with_capacity(self.len());
        for w in self.offsets.windows(2) {
            for i in w[0]..w[1] {
                if i == w[0] || self.episode_steps[i].is_multiple_of(horizon) {
                    anchors.push(i as u32);
                }
                of_step.push((anchors.len() - 1) as u32);
            }
        }
        (anchors, of_step)
    }

    /// The host copies: observations, text, actions (row-major).
    pub fn host(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.obs_host, &self.text_host, &self.actions_host)
    }

    /// (state_dim, text_dim, action_dim).
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.state_dim, self.text_dim, self.action_dim)
    }
}

/// The random part of one training step: a timestep and a noise vector per step.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseDraw {
    /// t ~ U{0, …, T−1} per step.
    pub t: Vec<usize>,
    /// ε ~ N(0, I): (B · A).
    pub eps: Vec<f32>,
}

impl NoiseDraw {
    /// Timesteps first, then the noise, so the stream is fixed by (seed, B, A, T).
    pub fn draw(
        rng: &mut ModelRng,
        steps: usize,
        action_dim: usize,
        diffusion_steps: usize,
    ) -> Self {
        let t = (0..steps).map(|_| rng.below(diffusion_steps)).collect();
        let mut eps = vec![0f32; steps * action_dim];
        rng.fill_normal(&mut eps);
        NoiseDraw { t, eps }
    }
}

/// What the skill half of a step produced, for the codebook's bookkeeping and the metrics.
#[derive(Clone, Debug, Default)]
pub struct SkillStats {
    /// Encoder outputs, row-major (rows · d): one row per step, or per anchor for `diffusion-lisa`.
    pub z: Vec<f32>,
    /// The code chosen for each encoder row.
    pub indices: Vec<u32>,
    /// The code in force at each step.
    pub step_indices: Vec<u32>,
    /// [`mean_run_length`] of `step_indices` over the batch's trajectories.
    pub mean_run_length: f64,
}

/// The loss of one batch.
#[derive(Clone, Debug)]
pub struct Losses {
    /// `α L_skill + γ L_ddpm` (scalar, with its autograd graph).
    pub total: Tensor,
    /// ε-prediction MSE.
    pub ddpm: f32,
    /// Reconstruction loss under [`ModelConfig::recon_reduction`] (0 without a decoder).
    pub recon: f32,
    /// Commitment MSE (0 without skills).
    pub commit: f32,
    /// Codebook MSE (reported also with EMA updates, where it is not trained on).
    pub codebook: f32,
    pub stats: SkillStats,
}

/// One training step's figures, for the metrics log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    pub total: f32,
    pub ddpm: f32,
    pub recon: f32,
    pub commit: f32,
    pub codebook: f32,
    /// Distinct codes selected in the batch.
    pub codes_used: usize,
    /// exp(H) of the batch's code distribution.
    pub perplexity: f64,
    /// SPEC.md §6 MI of the batch's encoder outputs, bits.
    pub mi_bits: f64,
    /// The same with the temperature relative to the codebook's spread
    /// ([`ModelConfig::mi_relative_temperature`]), bits.
    pub mi_relative_bits: f64,
    /// Mean length of the runs of equal consecutive skills within the batch's trajectories (1:
    /// the skill switches every step). 0 without skills.
    #[serde(default)]
    pub mean_run_length: f64,
    /// Codes reset after this step.
    pub reinit: Vec<ReinitEvent>,
}

fn mse(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    (a - b)?.sqr()?.mean_all()
}

fn scalar(t: &Tensor) -> Result<f32> {
    Ok(t.to_scalar::<f32>()?)
}

/// The LCSD model (any preset): its parts, noise schedule and parameters.
#[derive(Debug)]
pub struct Model {
    pub cfg: ModelConfig,
    /// `skill.encoder`.
    pub encoder: Option<SkillEncoder>,
    /// `skill.codebook`.
    pub codebook: Option<Codebook>,
    /// `skill.decoder`.
    pub decoder: Option<SkillDecoder>,
    /// `policy.time`.
    pub time: TimeEmbedding,
    /// `policy.denoiser`.
    pub denoiser: Denoiser,
    pub schedule: NoiseSchedule,
    params: Option<ParamStore>,
    /// The fused training step's threads and buffers, made on first use.
    trainer: Option<FusedTrainer>,
    /// Optimizer steps the current run plans (for `reinit.until_fraction`).
    planned_iterations: Option<u64>,
}

impl Model {
    /// Builds the parts `cfg.method` uses from `vb` (fresh variables, or tensors from a
    /// checkpoint). Paths: `skill.encoder.{i}`, `skill.codebook.embeddings`,
    /// `skill.decoder.mlp.{i}`, `skill.decoder.no_skill`, `policy.time.{0,1}`,
    /// `policy.denoiser.blocks.{j}.{hidden,context}`, `policy.denoiser.out`.
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let m = cfg.method;
        let skill = vb.pp("skill");
        let (encoder, codebook) = if m.uses_skills() {
            (
                Some(SkillEncoder::new(
                    cfg.state_dim,
                    cfg.text_dim,
                    &cfg.encoder_hidden,
                    cfg.skill_dim,
                    skill.pp("encoder"),
                )?),
                Some(Codebook::new(
                    cfg.num_codes,
                    cfg.skill_dim,
                    cfg.codebook_update,
                    skill.pp("codebook"),
                )?),
            )
        } else {
            (None, None)
        };
        let decoder = if m.uses_decoder() {
            Some(SkillDecoder::new(
                cfg.skill_dim,
                cfg.recon_options,
                &cfg.decoder_hidden,
                cfg.text_dim,
                cfg.pad,
                cfg.decoder_input,
                skill.pp("decoder"),
            )?)
        } else {
            None
        };
        let pol = vb.pp("policy");
        let time = TimeEmbedding::new(cfg.time_dim, cfg.time_hidden, pol.pp("time"))?;
        let ctx = cfg.state_dim + cfg.time_hidden + cfg.cond_dim();
        let denoiser = Denoiser::new(
            cfg.action.dim(),
            ctx,
            &cfg.denoiser_widths,
            cfg.condition_every_block,
            cfg.skips,
            pol.pp("denoiser"),
        )?;
        Ok(Model {
            cfg: cfg.clone(),
            encoder,
            codebook,
            decoder,
            time,
            denoiser,
            schedule: NoiseSchedule::new(cfg.beta_schedule, cfg.diffusion_steps),
            params: None,
            trainer: None,
            planned_iterations: None,
        })
    }

    /// A fresh model whose weights are drawn from `seed` (same seed, same weights).
    pub fn init(cfg: &ModelConfig, seed: u64) -> Result<Self> {
        let store = ParamStore::new(seed);
        let mut model = Model::new(cfg, store.var_builder())?;
        model.params = Some(store);
        Ok(model)
    }

    /// Tells the model how many optimizer steps its run plans, so that a reinitialisation
    /// schedule given as a fraction of the run (`reinit.until_fraction`) knows where it ends.
    pub fn set_planned_iterations(&mut self, planned: Option<u64>) {
        self.planned_iterations = planned;
    }

    /// The parameter store, when the model was made by [`Model::init`].
    pub fn params(&self) -> Option<&ParamStore> {
        self.params.as_ref()
    }

    /// Every weight with its checkpoint name, sorted by name.
    pub fn named_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out: Vec<(String, Tensor)> = Vec::new();
        let mut lin = |p: &str, l: &super::linear::Linear| {
            out.push((format!("{p}.weight"), l.weight.clone()));
            if let Some(b) = &l.bias {
                out.push((format!("{p}.bias"), b.clone()));
            }
        };
        if let Some(e) = &self.encoder {
            for (i, l) in e.mlp.layers.iter().enumerate() {
                lin(&format!("skill.encoder.{i}"), l);
            }
        }
        if let Some(d) = &self.decoder {
            for (i, l) in d.mlp.layers.iter().enumerate() {
                lin(&format!("skill.decoder.mlp.{i}"), l);
            }
        }
        for (i, l) in self.time.mlp.layers.iter().enumerate() {
            lin(&format!("policy.time.{i}"), l);
        }
        for (j, b) in self.denoiser.blocks.iter().enumerate() {
            lin(&format!("policy.denoiser.blocks.{j}.hidden"), &b.hidden);
            if let Some(c) = &b.context {
                lin(&format!("policy.denoiser.blocks.{j}.context"), c);
            }
        }
        lin("policy.denoiser.out", &self.denoiser.out);
        if let Some(c) = &self.codebook {
            out.push(("skill.codebook.embeddings".into(), c.embeddings.clone()));
        }
        if let (Some(d), PadMode::Learned) = (&self.decoder, self.cfg.pad) {
            out.push(("skill.decoder.no_skill".into(), d.no_skill.clone()));
        }
        out.sort_by(|a, b| a.0.cmp(&b.0));
        out
    }

    /// The trainable variables with their optimizer group (0 = policy, 1 = skill). The codebook
    /// is left out when it is EMA-updated.
    pub fn trainable(&self) -> Result<Vec<(String, Var, usize)>> {
        let ema = matches!(self.cfg.codebook_update, CodebookUpdate::Ema { .. });
        let mut out = Vec::new();
        for (name, t) in self.named_tensors() {
            if ema && name == "skill.codebook.embeddings" {
                continue;
            }
            if !t.is_variable() {
                return Err(ModelError::config(
                    "weights",
                    format!(
                        "{name} is not a trainable variable (model loaded for inference only?)"
                    ),
                ));
            }
            let group = if name.starts_with("skill.") { 1 } else { 0 };
            out.push((name, Var::from_tensor(&t)?, group));
        }
        Ok(out)
    }

    /// The fused AdamW over [`Model::trainable`], groups `policy` and `skill`.
    pub fn optimizer(&self) -> Result<FusedAdamW> {
        let o = &self.cfg.optim;
        let groups = vec![
            ParamGroup {
                name: "policy".into(),
                lr: o.lr_policy,
                weight_decay: o.weight_decay,
            },
            ParamGroup {
                name: "skill".into(),
                lr: o.lr_skill,
                weight_decay: o.weight_decay,
            },
        ];
        FusedAdamW::new(self.trainable()?, groups, o.beta1, o.beta2, o.eps)
    }

    /// Number of scalar weights.
    pub fn num_params(&self) -> usize {
        self.named_tensors()
            .iter()
            .map(|(_, t)| t.elem_count())
            .sum()
    }

    pub(crate) fn check_batch(&self, batch: &Batch) -> Result<()> {
        let (s, l, a) = batch.dims();
        let c = &self.cfg;
        if s != c.state_dim {
            return Err(ModelError::Batch(format!(
                "observation features of dimension {s}, the model expects {} ({:?})",
                c.state_dim, c.obs
            )));
        }
        if l != c.text_dim {
            return Err(ModelError::Batch(format!(
                "text embeddings of dimension {l}, the model expects {}",
                c.text_dim
            )));
        }
        if a != c.action.dim() {
            return Err(ModelError::Batch(format!(
                "actions of dimension {a}, the model expects {}",
                c.action.dim()
            )));
        }
        Ok(())
    }

    /// Draws the step's noise and computes [`Model::loss_with`].
    pub fn loss(&self, batch: &Batch, rng: &mut ModelRng) -> Result<Losses> {
        let draw = NoiseDraw::draw(rng, batch.len(), batch.action_dim, self.cfg.diffusion_steps);
        self.loss_with(batch, &draw)
    }

    /// The skill half: encoder, quantisation (with LISA's holding), decoder. Returns the
    /// per-step condition, `α L_skill` (if any) and the parts.
    fn skill_forward(
        &self,
        batch: &Batch,
    ) -> Result<(Tensor, Option<Tensor>, [f32; 3], SkillStats)> {
        let dev = Device::Cpu;
        let (s, l, _) = batch.dims();
        let b = batch.len();
        let (enc, cb) = match (&self.encoder, &self.codebook) {
            (Some(e), Some(c)) => (e, c),
            _ => {
                let idx = Tensor::from_vec(batch.step_trajectory(), b, &dev)?;
                let scale = self.cfg.text_input_scale() as f64;
                let cond = (batch.text.index_select(&idx, 0)? * scale)?; // (B, L)
                return Ok((cond, None, [0.0; 3], SkillStats::default()));
            }
        };
        let input = Tensor::from_vec(
            batch.encoder_input(self.cfg.text_input_scale()),
            (b, s + l),
            &dev,
        )?; // (B, S + L)
        let hold = self
            .cfg
            .method
            .holds_skills()
            .then(|| batch.hold_anchors(self.cfg.horizon));
        let input = match &hold {
            Some((anchors, _)) => {
                input.index_select(&Tensor::from_slice(anchors, anchors.len(), &dev)?, 0)?
            }
            None => input,
        };
        let z = enc.forward(&input)?; // (rows, d)
        let vq = cb.quantize(&z)?;
        let (z_q, step_indices) = match &hold {
            Some((_, of_step)) => (
                vq.z_q
                    .index_select(&Tensor::from_slice(of_step, b, &dev)?, 0)?, // (B, d)
                of_step
                    .iter()
                    .map(|&a| vq.indices[a as usize])
                    .collect::<Vec<u32>>(),
            ),
            None => (vq.z_q.clone(), vq.indices.clone()),
        };
        let c = &self.cfg;
        let mut skill = (&vq.commit * c.w_commit)?;
        if c.codebook_update == CodebookUpdate::Loss {
            skill = (skill + (&vq.codebook * c.w_codebook)?)?;
        }
        let mut recon_v = 0.0;
        if let Some(dec) = &self.decoder {
            let slots = DecoderSlots::new(
                &step_indices,
                &batch.offsets,
                c.recon_options,
                c.decoder_input,
            );
            let pred = dec.forward(&z_q, &slots)?; // (N, L)
            let recon = match c.recon_reduction {
                // ‖q(U(z)) − E(l)‖², averaged over the N trajectories
                ReconReduction::Sum => {
                    ((&pred - &batch.text)?.sqr()?.sum_all()? / batch.num_trajectories() as f64)?
                }
                ReconReduction::Mean => mse(&pred, &batch.text)?,
            };
            recon_v = scalar(&recon)?;
            skill = (skill + (recon * c.w_rec)?)?;
        }
        let parts = [recon_v, scalar(&vq.commit)?, scalar(&vq.codebook)?];
        let stats = SkillStats {
            z: z.flatten_all()?.to_vec1::<f32>()?,
            indices: vq.indices,
            mean_run_length: mean_run_length(&step_indices, &batch.offsets),
            step_indices,
        };
        Ok((z_q, Some((skill * c.alpha)?), parts, stats))
    }

    /// `L = α L_skill + γ L_ddpm` for `batch` with the given noise (candle autograd).
    pub fn loss_with(&self, batch: &Batch, draw: &NoiseDraw) -> Result<Losses> {
        self.check_batch(batch)?;
        let dev = Device::Cpu;
        let b = batch.len();
        let a = batch.action_dim;
        if draw.t.len() != b || draw.eps.len() != b * a {
            return Err(ModelError::Batch(
                "noise draw does not match the batch".into(),
            ));
        }
        let (cond, skill, parts, stats) = self.skill_forward(batch)?;
        let x_t = self
            .schedule
            .add_noise(&batch.actions_host, &draw.eps, &draw.t, a);
        let x_t = Tensor::from_vec(x_t, (b, a), &dev)?; // (B, A)
        let temb = self.time.forward(&draw.t)?; // (B, Th)
        let ctx = Tensor::cat(&[&batch.obs, &temb, &cond], 1)?; // (B, S + Th + C)
        let eps_hat = self.denoiser.forward(&x_t, &ctx)?; // (B, A)
        let eps = Tensor::from_slice(&draw.eps, (b, a), &dev)?;
        let ddpm = mse(&eps_hat, &eps)?;
        let ddpm_v = scalar(&ddpm)?;
        let mut total = (ddpm * self.cfg.gamma)?;
        if let Some(s) = skill {
            total = (total + s)?;
        }
        Ok(Losses {
            total,
            ddpm: ddpm_v,
            recon: parts[0],
            commit: parts[1],
            codebook: parts[2],
            stats,
        })
    }

    /// The codebook's bookkeeping after an optimizer step: usage window, EMA update, and the
    /// reinitialisation when due (`iteration` 1-based, `epoch` 0-based).
    pub fn after_step(
        &mut self,
        stats: &SkillStats,
        iteration: u64,
        epoch: u64,
        rng: &mut ModelRng,
    ) -> Result<Vec<ReinitEvent>> {
        let mode = self.cfg.effective_reinit();
        let mut rcfg = self.cfg.reinit.clone();
        rcfg.mode = mode;
        let cb = match &mut self.codebook {
            Some(c) => c,
            None => return Ok(Vec::new()),
        };
        cb.record_usage(&stats.indices);
        cb.ema_update(&stats.z, &stats.indices)?;
        if Codebook::reinit_due(&rcfg, iteration, epoch, self.planned_iterations) {
            return Ok(cb.reinit(&rcfg, &stats.z, rng)?);
        }
        Ok(Vec::new())
    }

    /// `kmeans` mode: initialises the codebook from this batch's encoder outputs, once.
    pub fn maybe_kmeans_init(&mut self, batch: &Batch, rng: &mut ModelRng) -> Result<bool> {
        if self.cfg.effective_reinit() != ReinitMode::Kmeans {
            return Ok(false);
        }
        let (enc, cb) = match (&self.encoder, &mut self.codebook) {
            (Some(e), Some(c)) if !c.kmeans_done => (e, c),
            _ => return Ok(false),
        };
        let (s, l, _) = batch.dims();
        let input = Tensor::from_vec(
            batch.encoder_input(self.cfg.text_input_scale()),
            (batch.len(), s + l),
            &Device::Cpu,
        )?;
        let z = enc
            .forward(&input)?
            .detach()
            .flatten_all()?
            .to_vec1::<f32>()?;
        cb.kmeans_init(&z, self.cfg.reinit.kmeans_iters, rng)?;
        Ok(true)
    }

    /// One full training step (loss, backward, AdamW, codebook bookkeeping) on the fused CPU
    /// path with [`fused::default_threads`](super::fused::default_threads) threads; the same
    /// computation as [`Model::train_step_candle`] (see `fused.rs`'s tests).
    /// `iteration` is 1-based, `epoch` 0-based.
    pub fn train_step(
        &mut self,
        batch: &Batch,
        opt: &mut FusedAdamW,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        let trainer = self.trainer.take().unwrap_or_default();
        let report = trainer.step(self, opt, batch, rng, iteration, epoch);
        self.trainer = Some(trainer);
        report
    }

    /// Sets the number of threads [`Model::train_step`] uses (default: `RAYON_NUM_THREADS`, else
    /// the available parallelism). The result does not depend on it beyond float rounding.
    pub fn set_threads(&mut self, threads: usize) {
        self.trainer = Some(FusedTrainer::new(threads));
    }

    /// One full training step on the candle autograd path.
    pub fn train_step_candle(
        &mut self,
        batch: &Batch,
        opt: &mut FusedAdamW,
        rng: &mut ModelRng,
        iteration: u64,
        epoch: u64,
    ) -> Result<StepReport> {
        self.maybe_kmeans_init(batch, rng)?;
        let losses = self.loss(batch, rng)?;
        let total = scalar(&losses.total)?;
        let grads = losses.total.backward()?;
        opt.step(&grads)?;
        self.report(total, &losses, iteration, epoch, rng)
    }

    pub(crate) fn report(
        &mut self,
        total: f32,
        l: &Losses,
        iteration: u64,
        epoch: u64,
        rng: &mut ModelRng,
    ) -> Result<StepReport> {
        let (codes_used, perplexity, mi_bits, mi_relative_bits) = match &self.codebook {
            Some(cb) => {
                let counts = mi::usage_counts(&l.stats.indices, cb.num_codes());
                let codes = cb.codes()?;
                (
                    mi::codes_used(&counts),
                    mi::perplexity(&counts),
                    mi::mutual_information_bits(&l.stats.z, &codes, cb.dim()),
                    mi::mutual_information_bits_relative(
                        &l.stats.z,
                        &codes,
                        cb.dim(),
                        self.cfg.mi_relative_temperature,
                    ),
                )
            }
            None => (0, 0.0, 0.0, 0.0),
        };
        let reinit = self.after_step(&l.stats, iteration, epoch, rng)?;
        Ok(StepReport {
            total,
            ddpm: l.ddpm,
            recon: l.recon,
            commit: l.commit,
            codebook: l.codebook,
            codes_used,
            perplexity,
            mi_bits,
            mi_relative_bits,
            mean_run_length: l.stats.mean_run_length,
            reinit,
        })
    }

    /// An inference policy on a snapshot of the weights (detached copies: no autograd graph
    /// ever builds up, and later training does not change it; take a new one after training).
    pub fn policy(&self) -> Result<Policy> {
        Ok(Policy {
            cfg: self.cfg.clone(),
            encoder: self
                .encoder
                .as_ref()
                .map(SkillEncoder::snapshot)
                .transpose()?,
            codebook: self.codebook.as_ref().map(Codebook::snapshot).transpose()?,
            decoder: self
                .decoder
                .as_ref()
                .map(SkillDecoder::snapshot)
                .transpose()?,
            time: self.time.snapshot()?,
            denoiser: self.denoiser.snapshot()?,
            schedule: self.schedule.clone(),
            fused: FusedPolicy::new(self)?,
        })
    }
}

/// Per-environment skill state during a rollout: the step count and the skill in force.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SkillTracker {
    /// Steps taken in the episode.
    pub step: usize,
    /// The skill chosen most recently.
    pub skill: Option<SkillId>,
}

impl SkillTracker {
    pub fn new() -> Self {
        Self::default()
    }
}

/// One inference step's result for a batch of environments.
#[derive(Clone, Debug, PartialEq)]
pub struct Act {
    /// The action per row: `[index]` for discrete spaces, the denormalised vector otherwise.
    pub actions: Vec<Vec<f32>>,
    /// Discrete spaces: the argmax per row.
    pub discrete: Option<Vec<usize>>,
    /// The skill in force per row (`None` for `lang-diffusion`).
    pub skills: Vec<Option<SkillId>>,
    /// The denoised vectors in [−1, 1]: (B · A).
    pub raw: Vec<f32>,
}

/// The inference side of a [`Model`], on a snapshot of its weights. [`Policy::act`] runs the
/// fused CPU kernels; [`Policy::act_candle`] is the same computation in candle ops (the
/// reference the tests compare against).
#[derive(Clone, Debug)]
pub struct Policy {
    pub cfg: ModelConfig,
    encoder: Option<SkillEncoder>,
    codebook: Option<Tensor>,
    decoder: Option<SkillDecoder>,
    time: TimeEmbedding,
    denoiser: Denoiser,
    schedule: NoiseSchedule,
    fused: FusedPolicy,
}

impl Policy {
    /// Nearest code of each row: `obs` (B, S), `text` (B, L) -> B skills (no holding).
    pub fn skills(&self, obs: &Tensor, text: &Tensor) -> Result<Vec<SkillId>> {
        let (enc, cb) = match (&self.encoder, &self.codebook) {
            (Some(e), Some(c)) => (e, c),
            _ => {
                return Err(ModelError::config(
                    "method",
                    format!("{} has no skills", self.cfg.method),
                ))
            }
        };
        let text = (text * self.cfg.text_input_scale() as f64)?;
        let z = enc
            .forward_parts(obs, &text)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let codes = cb.flatten_all()?.to_vec1::<f32>()?;
        Ok(
            super::codebook::nearest_codes(&z, &codes, self.cfg.skill_dim)
                .into_iter()
                .map(SkillId)
                .collect(),
        )
    }

    /// The skill in force at each step of one episode (`obs` (T, S), `text` (T, L)), with LISA's
    /// holding for the methods that hold.
    pub fn episode_skills(&self, obs: &Tensor, text: &Tensor) -> Result<Vec<SkillId>> {
        let s = self.skills(obs, text)?;
        if !self.cfg.method.holds_skills() {
            return Ok(s);
        }
        let h = self.cfg.horizon;
        Ok((0..s.len()).map(|i| s[i - i % h]).collect())
    }

    /// The decoder's reconstruction of each skill sequence: (N, text_dim).
    pub fn reconstruct(&self, sequences: &[Vec<SkillId>]) -> Result<Tensor> {
        let (dec, cb) = match (&self.decoder, &self.codebook) {
            (Some(d), Some(c)) => (d, c),
            _ => {
                return Err(ModelError::config(
                    "method",
                    format!("{} has no skill decoder", self.cfg.method),
                ))
            }
        };
        let seqs: Vec<Vec<u32>> = sequences
            .iter()
            .map(|s| s.iter().map(|k| k.0).collect())
            .collect();
        Ok(dec.reconstruct(cb, &seqs)?)
    }

    /// The condition rows for this step, updating the trackers.
    fn condition(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
    ) -> Result<(Tensor, Vec<Option<SkillId>>)> {
        let b = obs.dims()[0];
        let cb = match &self.codebook {
            Some(c) => c,
            None => {
                let scale = self.cfg.text_input_scale() as f64;
                return Ok(((text * scale)?, vec![None; b]));
            }
        };
        let hold = self.cfg.method.holds_skills();
        let need: Vec<usize> = (0..b)
            .filter(|&i| {
                !hold
                    || trackers[i].skill.is_none()
                    || trackers[i].step.is_multiple_of(self.cfg.horizon)
            })
            .collect();
        if !need.is_empty() {
            let fresh = if need.len() == b {
                self.skills(obs, text)?
            } else {
                let idx = Tensor::from_vec(
                    need.iter().map(|&i| i as u32).collect::<Vec<_>>(),
                    need.len(),
                    &Device::Cpu,
                )?;
                self.skills(&obs.index_select(&idx, 0)?, &text.index_select(&idx, 0)?)?
            };
            for (&i, k) in need.iter().zip(fresh) {
                trackers[i].skill = Some(k);
            }
        }
        let ids: Vec<u32> = trackers
            .iter()
            .map(|t| t.skill.map(|k| k.0).unwrap_or(0))
            .collect();
        let cond = cb.index_select(&Tensor::from_vec(ids, b, &Device::Cpu)?, 0)?; // (B, d)
        Ok((cond, trackers.iter().map(|t| t.skill).collect()))
    }

    /// One action per row: `obs` (B, S), `text` (B, L) (the instruction embedding repeated per
    /// row), one tracker per row (advanced by one step), the sampler and the noise generator.
    /// Returns the actions and the skill in force per row.
    pub fn act(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let o = obs.flatten_all()?.to_vec1::<f32>()?;
        let t = text.flatten_all()?.to_vec1::<f32>()?;
        self.fused.act(&o, &t, trackers, sampler, rng)
    }

    /// As [`Policy::act`] on row-major buffers: `obs` (B · S), `text` (B · L).
    pub fn act_slices(
        &self,
        obs: &[f32],
        text: &[f32],
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        self.fused.act(obs, text, trackers, sampler, rng)
    }

    /// Uses `threads` threads for [`Policy::act`] (default: `RAYON_NUM_THREADS`, else the
    /// available parallelism).
    pub fn with_fused_threads(mut self, threads: usize) -> Self {
        self.fused = self.fused.with_threads(threads);
        self
    }

    /// The fused inference kernels this policy runs.
    pub fn fused(&self) -> &FusedPolicy {
        &self.fused
    }

    /// Whether any weight of the candle side would record an autograd graph (never: the
    /// weights are detached copies).
    pub fn tracks_gradients(&self) -> bool {
        let mut ts: Vec<&Tensor> = Vec::new();
        if let Some(e) = &self.encoder {
            ts.extend(e.mlp.layers.iter().map(|l| &l.weight));
        }
        ts.extend(self.denoiser.blocks.iter().map(|b| &b.hidden.weight));
        ts.extend(self.time.mlp.layers.iter().map(|l| &l.weight));
        ts.extend(self.codebook.iter());
        ts.iter().any(|t| t.track_op())
    }

    /// [`Policy::act`] computed with candle ops.
    pub fn act_candle(
        &self,
        obs: &Tensor,
        text: &Tensor,
        trackers: &mut [SkillTracker],
        sampler: &SamplerSpec,
        rng: &mut ModelRng,
    ) -> Result<Act> {
        let b = obs.dims()[0];
        if trackers.len() != b || text.dims()[0] != b {
            return Err(ModelError::Batch(format!(
                "{b} observations, {} text rows, {} trackers",
                text.dims()[0],
                trackers.len()
            )));
        }
        let (cond, skills) = self.condition(obs, text, trackers)?;
        let a = self.cfg.action.dim();
        let th = self.cfg.time_hidden;
        let eps = |x: &[f32], t: usize| -> candle_core::Result<Vec<f32>> {
            let x = Tensor::from_slice(x, (b, a), &Device::Cpu)?;
            let temb = self.time.forward(&[t])?.broadcast_as((b, th))?; // (B, Th)
            let ctx = Tensor::cat(&[obs, &temb, &cond], 1)?;
            self.denoiser
                .forward(&x, &ctx)?
                .flatten_all()?
                .to_vec1::<f32>()
        };
        let raw = match *sampler {
            SamplerSpec::Ddpm => DdpmSampler {
                clip_sample: self.cfg.clip_sample,
            }
            .sample(&self.schedule, b, a, rng, eps)?,
            SamplerSpec::Ddim { steps, eta } => DdimSampler {
                steps,
                eta,
                clip_sample: self.cfg.clip_sample,
            }
            .sample(&self.schedule, b, a, rng, eps)?,
        };
        for t in trackers.iter_mut() {
            t.step += 1;
        }
        let actions: Vec<Vec<f32>> = raw
            .chunks_exact(a)
            .map(|r| self.cfg.action.decode(r))
            .collect();
        let discrete = matches!(self.cfg.action, ActionSpec::Discrete { .. })
            .then(|| actions.iter().map(|v| v[0] as usize).collect());
        Ok(Act {
            actions,
            discrete,
            skills,
            raw,
        })
    }
}
