//! The method presets of the paper's tables: which parts of the model exist and how skills are
//! chosen. Each [`Method`] is a preset of the same [`ModelConfig`](super::ModelConfig).

use serde::{Deserialize, Serialize};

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
    /// policy. Not LISA itself, whose policy is a Decision Transformer (`lisa`). Checkpoints
    /// written before the rename say `lisa`; [`ModelConfig::upgrade_stored`] tells them apart.
    ///
    /// [`ModelConfig::upgrade_stored`]: super::ModelConfig::upgrade_stored
    DiffusionLisa,
    /// `diffusion-lisa` with code reinitialisation (old name `lisa-init`, as above).
    DiffusionLisaInit,
    /// `lcsd` without reinitialisation.
    LcsdNoReinit,
    /// `lcsd` without the decoder ("Diffusion encoder" + reinitialisation).
    LcsdNoDecoder,
    /// The paper's Lang+DT: the Decision-Transformer policy conditioned on the text embedding.
    LangDt,
    /// LISA as published: its option selector (a causal transformer over the instruction and
    /// the episode's states) and VQ (k-means initialisation, no decoder, no reinitialisation, a
    /// new option every `horizon` steps) under the DT policy.
    Lisa,
    /// `lisa` with LCSD's code reinitialisation (the paper's LISA+init).
    LisaInit,
    /// LCSD's skill encoder, decoder and reinitialisation under the DT policy (LCSD+DT).
    LcsdDt,
}

impl Method {
    pub const ALL: [Method; 10] = [
        Method::Lcsd,
        Method::LangDiffusion,
        Method::DiffusionLisa,
        Method::DiffusionLisaInit,
        Method::LcsdNoReinit,
        Method::LcsdNoDecoder,
        Method::LangDt,
        Method::Lisa,
        Method::LisaInit,
        Method::LcsdDt,
    ];

    /// The presets whose policy is the diffusion model.
    pub const DIFFUSION: [Method; 6] = [
        Method::Lcsd,
        Method::LangDiffusion,
        Method::DiffusionLisa,
        Method::DiffusionLisaInit,
        Method::LcsdNoReinit,
        Method::LcsdNoDecoder,
    ];

    /// The presets whose policy is the Decision Transformer.
    pub const DT: [Method; 4] = [
        Method::LangDt,
        Method::Lisa,
        Method::LisaInit,
        Method::LcsdDt,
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
            Method::LangDt => "lang-dt",
            Method::Lisa => "lisa",
            Method::LisaInit => "lisa-init",
            Method::LcsdDt => "lcsd-dt",
        }
    }

    /// The name checkpoints written before the Diffusion-LISA rename gave this method, if it
    /// had another one (`diffusion-lisa` was `lisa`).
    pub fn old_name(self) -> Option<&'static str> {
        match self {
            Method::DiffusionLisa => Some("lisa"),
            Method::DiffusionLisaInit => Some("lisa-init"),
            _ => None,
        }
    }

    /// The policy is the Decision Transformer (else the diffusion model).
    pub fn uses_dt(self) -> bool {
        Method::DT.contains(&self)
    }

    /// Skills present: a codebook and the skill encoder (or, for `lisa` and `lisa-init`, the
    /// option selector).
    pub fn uses_skills(self) -> bool {
        !matches!(self, Method::LangDiffusion | Method::LangDt)
    }

    /// Skill decoder (instruction recovery) present.
    pub fn uses_decoder(self) -> bool {
        matches!(self, Method::Lcsd | Method::LcsdNoReinit | Method::LcsdDt)
    }

    /// Code reinitialisation enabled.
    pub fn uses_reinit(self) -> bool {
        matches!(
            self,
            Method::Lcsd
                | Method::DiffusionLisaInit
                | Method::LcsdNoDecoder
                | Method::LisaInit
                | Method::LcsdDt
        )
    }

    /// A skill is chosen every `horizon` steps and held in between (LISA).
    pub fn holds_skills(self) -> bool {
        matches!(
            self,
            Method::DiffusionLisa | Method::DiffusionLisaInit | Method::Lisa | Method::LisaInit
        )
    }

    /// Options are chosen by LISA's option selector (a causal transformer over the instruction
    /// and the episode's states, [`super::option_selector`]) instead of the MLP skill encoder.
    pub fn uses_option_selector(self) -> bool {
        matches!(self, Method::Lisa | Method::LisaInit)
    }

    /// The codebook starts from k-means of the first batch's encoder outputs whatever the
    /// reinitialisation rule (LISA's `kmeans_init=True`).
    pub fn kmeans_init(self) -> bool {
        matches!(self, Method::Lisa | Method::LisaInit)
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
        Method::ALL
            .iter()
            .copied()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
                format!(
                    "unknown method '{s}' (expected one of: {})",
                    names.join(", ")
                )
            })
    }
}
