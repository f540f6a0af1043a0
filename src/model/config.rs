//! Every hyper-parameter of the model ([`ModelConfig`], defaults from SPEC.md §3), the dataset
//! presets, validation against [`crate::limits`], and what a configuration costs before it is
//! built: its parameter count per part ([`ParamCount`]) and its training memory
//! ([`MemoryEstimate`]).

use super::codebook::{CodebookUpdate, ReinitConfig, ReinitMode};
use super::diffusion::{ActionSpec, BetaSchedule, Denoiser, SamplerSpec};
use super::dt::DtConfig;
use super::error::{ModelError, Result};
use super::method::Method;
use super::obs::ObsSpec;
use super::optim::OptimConfig;
use super::option_selector::OptionSelector;
use super::skill_decoder::{DecoderInput, PadMode};
use serde::{Deserialize, Serialize};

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
    /// The Decision-Transformer policy's sizes (`lang-dt`, `lisa`, `lisa-init`, `lcsd-dt`; LISA's
    /// configuration: K 10, width 128, 1 layer, 4 heads, dropout 0.1). Unused by the others.
    pub dt: DtConfig,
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
            dt: DtConfig::default(),
        }
    }
}

impl ModelConfig {
    /// BabyAI defaults with `method`. The DT presets take LISA's optimizer (AdamW, learning
    /// rate 1e-4, weight decay 1e-4); `lisa` and `lisa-init` also its VQ (EMA codebook, decay
    /// 0.99; commitment weight 20 as its BabyAI level files; the loss `L_action + 20 L_commit`).
    pub fn babyai(method: Method) -> Self {
        let mut cfg = ModelConfig {
            method,
            ..Default::default()
        };
        if method.uses_dt() {
            cfg.optim.lr_policy = 1e-4;
            cfg.optim.lr_skill = 1e-4;
            cfg.optim.weight_decay = 1e-4;
        }
        if matches!(method, Method::Lisa | Method::LisaInit) {
            cfg.codebook_update = CodebookUpdate::Ema {
                decay: 0.99,
                epsilon: 1e-5,
            };
            cfg.w_commit = 20.0;
            cfg.alpha = 1.0;
            cfg.gamma = 1.0;
        }
        cfg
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
        let dt = |c: &ModelConfig| DtConfig {
            dropout: 0.0,
            ..c.dt.clone()
        };
        let checks: [(&'static str, bool); 22] = [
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
            ("dt", !a.method.uses_dt() || dt(a) == dt(b)),
        ];
        checks.iter().find(|(_, same)| !same).map(|(f, _)| *f)
    }

    /// Fills in, in a configuration stored by an older version (a JSON object), the values that
    /// version trained with for the options it did not know: `recon_reduction = "mean"`,
    /// `text_input = "raw"`, `obs = minigrid151`, no `reinit.until_fraction`.
    ///
    /// Before the Decision-Transformer presets, `lisa` and `lisa-init` named the diffusion
    /// presets now called `diffusion-lisa` and `diffusion-lisa-init`; those configurations have
    /// no `dt` section (every configuration written since has one), so a stored `lisa` without
    /// it is the diffusion model and is read as `diffusion-lisa`, never as the DT LISA.
    pub fn upgrade_stored(value: &mut serde_json::Value) {
        let Some(obj) = value.as_object_mut() else {
            return;
        };
        if !obj.contains_key("dt") {
            let renamed = Method::DIFFUSION.iter().find(|m| {
                m.old_name().is_some() && obj.get("method").and_then(|v| v.as_str()) == m.old_name()
            });
            if let Some(m) = renamed {
                obj.insert("method".into(), serde_json::json!(m.name()));
            }
        }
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
        if self.method.uses_dt() {
            if let Some((field, message)) = self.dt.invalid() {
                return Err(ModelError::config(&format!("dt.{field}"), message));
            }
            if !matches!(self.action, ActionSpec::Discrete { .. }) {
                return Err(ModelError::config(
                    "action",
                    format!(
                        "{} predicts discrete actions with a cross-entropy; this action space is continuous (use a diffusion method)",
                        self.method
                    ),
                ));
            }
        }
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
        if self.method.uses_dt() {
            width("dt.hidden", self.dt.hidden)?;
            width("dt.context", self.dt.context)?;
            width("dt.max_timestep", self.dt.max_timestep)?;
            count(
                "dt.layers",
                self.dt.layers,
                limits::MAX_LAYERS,
                "MAX_LAYERS",
            )?;
        }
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
                .expect("a policy part always exists");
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
    /// (nothing is allocated; equal to [`Model::num_params`](super::Model::num_params) of the built model). Each part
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
        if self.method.uses_option_selector() {
            out.push(ParamCount {
                key: "dt.hidden",
                part: "option selector",
                params: OptionSelector::param_count(&self.dt, s, l, d),
            });
        } else if self.method.uses_skills() {
            out.push(ParamCount {
                key: "encoder_hidden",
                part: "skill encoder",
                params: mlp(&with(s + l, &self.encoder_hidden, d)),
            });
        }
        if self.method.uses_skills() {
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
        if self.method.uses_dt() {
            out.push(ParamCount {
                key: "dt.hidden",
                part: "decision transformer",
                params: self.dt.param_count(s, self.cond_dim(), a),
            });
            return out;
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
        let mut layers = if self.method.uses_dt() {
            // two tokens per step; per token and block: LayerNorms, q/k/v, projection, the
            // 4H-wide MLP, the attention weights over the window; then embeddings and head
            let (h, k) = (self.dt.hidden as u64, self.dt.context as u64);
            let heads = self.dt.heads as u64;
            2 * (self.dt.layers as u64 * (14 * h + 2 * heads * k) + 4 * h) + a
        } else {
            2 * self.time_hidden as u64 + sum(&self.denoiser_widths) + a
        };
        if self.method.uses_option_selector() {
            // one token per step, attending over its trajectory: bounded by the timestep table
            let (h, heads) = (self.dt.hidden as u64, self.dt.heads as u64);
            let width = batch_rows.clamp(1, self.dt.max_timestep as u64);
            layers +=
                self.dt.layers as u64 * (14 * h + heads * width) + 4 * h + self.skill_dim as u64;
        } else if self.method.uses_skills() {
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
