//! Samplers as the command line names them: `ddpm`, `ddim`, `ddim:STEPS`, `ddim:STEPS:ETA`,
//! and their display names (`DDIM-10`, `DDPM-50`); a Decision Transformer's action choice is
//! named [`DT_ACTION_CHOICE`] instead ([`action_choice_name`]).

use super::error::{EvalError, Result};
use crate::model::{ModelConfig, SamplerSpec};

/// How a Decision-Transformer policy chooses its action: the most likely one under its logits
/// (LISA's `argmax`), with no sampler and no noise.
pub const DT_ACTION_CHOICE: &str = "argmax (DT)";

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

/// How a policy of `cfg` chooses actions under `s`: the sampler's name ([`sampler_name`]) for
/// the diffusion presets, [`DT_ACTION_CHOICE`] for the Decision-Transformer presets (which
/// ignore the sampler).
pub fn action_choice_name(cfg: &ModelConfig, s: &SamplerSpec) -> String {
    if cfg.method.uses_dt() {
        DT_ACTION_CHOICE.to_string()
    } else {
        sampler_name(s, cfg.diffusion_steps)
    }
}

/// The folder name of a sampler's outputs when one evaluation covers several samplers:
/// `ddpm-50`, `ddim-10`, `ddim-10-eta0.5`.
pub fn sampler_slug(s: &SamplerSpec, diffusion_steps: usize) -> String {
    match *s {
        SamplerSpec::Ddpm => format!("ddpm-{diffusion_steps}"),
        SamplerSpec::Ddim { steps, eta } => {
            if eta == 0.0 {
                format!("ddim-{steps}")
            } else {
                format!("ddim-{steps}-eta{eta}")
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

    /// Issue 13 item 1: a DT preset is named by its action choice, whatever the sampler; a
    /// diffusion preset by the sampler.
    #[test]
    fn a_dt_policy_is_named_by_its_action_choice_item1() {
        use crate::model::Method;
        for m in Method::DT {
            let cfg = ModelConfig::babyai(m);
            for s in [SamplerSpec::Ddpm, SamplerSpec::default()] {
                assert_eq!(action_choice_name(&cfg, &s), DT_ACTION_CHOICE, "{m}");
            }
        }
        let cfg = ModelConfig::babyai(Method::Lcsd);
        assert_eq!(action_choice_name(&cfg, &SamplerSpec::Ddpm), "DDPM-50");
        assert_eq!(action_choice_name(&cfg, &SamplerSpec::default()), "DDIM-10");
    }

    #[test]
    fn slugs() {
        assert_eq!(sampler_slug(&SamplerSpec::Ddpm, 50), "ddpm-50");
        assert_eq!(sampler_slug(&SamplerSpec::default(), 50), "ddim-10");
        assert_eq!(
            sampler_slug(&SamplerSpec::Ddim { steps: 5, eta: 0.5 }, 50),
            "ddim-5-eta0.5"
        );
    }
}
