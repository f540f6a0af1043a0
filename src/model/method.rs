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
