//! The skill encoder's continuous outputs on a dataset's demonstrations (before quantisation), a
//! seeded sample of them, with the codebook's vectors and how often each code is chosen on the
//! whole dataset: what the embedding view projects to 2-D ([`crate::report::Embedding`]). Codes
//! never chosen are dead; a collapsed codebook shows as a few live codes amid the outputs and
//! the rest far away.
//!
//! For the methods that hold a skill for `horizon` steps (LISA's holding) only the steps that
//! choose a skill are sampled: the outputs between them are never quantised.

use super::dataset::{check_dataset, episode_inputs, no_skills};
use super::error::Result;
use crate::data::Dataset;
use crate::model::codebook::nearest_codes;
use crate::model::rng::ModelRng;
use crate::model::{Policy, SkillId};
use crate::text::EmbeddingCache;
use std::collections::BTreeSet;

/// One sampled step: where it is and what the encoder made of it.
#[derive(Clone, Debug, PartialEq)]
pub struct EncodedStep {
    /// Episode index in the dataset.
    pub episode: usize,
    /// Step within the episode.
    pub step: usize,
    pub instruction: String,
    /// The nearest code of `z` (the code the quantiser chose at this step).
    pub code: SkillId,
    /// The encoder's output, `skill_dim` values.
    pub z: Vec<f32>,
}

/// A seeded sample of encoder outputs and the codebook.
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderSample {
    /// `skill_dim`.
    pub dim: usize,
    /// The codebook's vectors, one per code.
    pub codes: Vec<Vec<f32>>,
    /// Selections of each code over every step of the dataset (with holding).
    pub usage: Vec<u64>,
    /// The sampled steps, in dataset order.
    pub points: Vec<EncodedStep>,
    /// How many steps the sample was drawn from.
    pub candidates: usize,
}

impl EncoderSample {
    /// Whether code `k` was never chosen on the dataset.
    pub fn is_dead(&self, k: usize) -> bool {
        self.usage.get(k).is_none_or(|&n| n == 0)
    }
}

/// `n` distinct indices of `0..total`, uniformly, by the seed (Floyd's algorithm), ascending.
fn sample_indices(total: usize, n: usize, seed: u64) -> BTreeSet<usize> {
    let mut rng = ModelRng::new(seed);
    let mut picked = BTreeSet::new();
    for j in total - n.min(total)..total {
        let t = rng.below(j + 1);
        if !picked.insert(t) {
            picked.insert(j);
        }
    }
    picked
}

/// Runs the skill encoder over every step of `dataset` (as [`super::dataset_skills`] does) and
/// keeps `sample` of the skill-choosing steps, drawn uniformly by `seed` (all of them when there
/// are fewer). [`super::EvalError::NotApplicable`] for methods without skills.
pub fn encoder_sample(
    policy: &Policy,
    dataset: &Dataset,
    cache: &EmbeddingCache,
    sample: usize,
    seed: u64,
) -> Result<EncoderSample> {
    if !policy.cfg.method.uses_skills() {
        return Err(no_skills(policy));
    }
    check_dataset(policy, cache, dataset)?;
    let dim = policy.cfg.skill_dim;
    let hold = if policy.cfg.method.holds_skills() {
        policy.cfg.horizon.max(1)
    } else {
        1
    };
    let choosing = |t: usize| t.div_ceil(hold);
    let candidates: usize = dataset.iter().map(|ep| choosing(ep.len())).sum();
    let picked = sample_indices(candidates, sample, seed);
    let flat = policy.code_vectors()?;
    let codes: Vec<Vec<f32>> = flat.chunks_exact(dim).map(<[f32]>::to_vec).collect();
    let mut usage = vec![0u64; codes.len()];
    let mut points = Vec::with_capacity(picked.len());
    let features = policy.cfg.obs.build();
    let mut next = 0usize; // candidate index of the episode's first choosing step
    for ep in dataset.iter() {
        let Some((obs, text)) = episode_inputs(policy, &*features, dataset, cache, &ep)? else {
            continue;
        };
        let z = policy.encode(&obs, &text)?; // (T, dim), flat
        let chosen = nearest_codes(&z, &flat, dim);
        for t in 0..ep.len() {
            if let Some(n) = usage.get_mut(chosen[t - t % hold] as usize) {
                *n += 1;
            }
        }
        let n_choosing = choosing(ep.len());
        for i in picked.range(next..next + n_choosing) {
            let t = (i - next) * hold;
            points.push(EncodedStep {
                episode: ep.index,
                step: t,
                instruction: ep.instruction.to_string(),
                code: SkillId(chosen[t]),
                z: z[t * dim..(t + 1) * dim].to_vec(),
            });
        }
        next += n_choosing;
    }
    Ok(EncoderSample {
        dim,
        codes,
        usage,
        points,
        candidates,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampled_indices_are_distinct_seeded_and_bounded_deliver_embeddings() {
        let a = sample_indices(1000, 50, 7);
        assert_eq!(a.len(), 50);
        assert!(a.iter().all(|&i| i < 1000));
        assert_eq!(a, sample_indices(1000, 50, 7), "the seed fixes the sample");
        assert_ne!(a, sample_indices(1000, 50, 8));
        assert_eq!(sample_indices(5, 50, 1), (0..5).collect());
        assert!(sample_indices(0, 3, 1).is_empty());
    }
}
