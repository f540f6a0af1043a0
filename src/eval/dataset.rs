//! A checkpoint on a dataset's episodes, without rollouts: which skills the encoder picks for
//! each demonstration (codebook usage, the skill-word map and its MI), and how well the skill
//! decoder recovers the instruction from them (MSE, cosine, top-1/top-5 retrieval of the true
//! instruction among the dataset's distinct instructions).

use super::error::{EvalError, Result};
use super::stats::{
    codebook_stats, count_codes, retrieval, CodebookStats, Retrieval, SkillWordMap, StopWords,
};
use crate::checkpoint::{check_babyai_spaces, Checkpoint};
use crate::data::{Dataset, EpisodeView};
use crate::model::obs::ObsFeatures;
use crate::model::{Policy, SkillId};
use crate::text::EmbeddingCache;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Sequences per decoder call.
const RECON_BATCH: usize = 1024;

pub(crate) fn no_skills(policy: &Policy) -> EvalError {
    EvalError::NotApplicable(format!(
        "{} has no skills (no skill encoder or codebook)",
        policy.cfg.method
    ))
}

pub(crate) fn check_dataset(
    policy: &Policy,
    cache: &EmbeddingCache,
    dataset: &Dataset,
) -> Result<()> {
    if dataset.is_empty() {
        return Err(EvalError::Empty(format!(
            "{}: the dataset has no episodes",
            dataset.dir().display()
        )));
    }
    if cache.dim() != policy.cfg.text_dim {
        return Err(EvalError::Mismatch(format!(
            "the model takes {}-d text embeddings, the text encoder gives {}-d ones",
            policy.cfg.text_dim,
            cache.dim()
        )));
    }
    check_babyai_spaces(&policy.cfg, Path::new("the checkpoint"))?;
    crate::model::obs::check_dataset_observations(dataset).map_err(EvalError::Mismatch)
}

/// The skill in force at every step of every episode of `dataset`, as the skill encoder picks
/// them from the recorded observations and the instruction ([`Policy::episode_skills`], with
/// LISA's holding for the methods that hold). Episodes without steps give empty sequences.
pub fn dataset_skills(
    policy: &Policy,
    dataset: &Dataset,
    cache: &EmbeddingCache,
) -> Result<Vec<Vec<SkillId>>> {
    if !policy.cfg.method.uses_skills() {
        return Err(no_skills(policy));
    }
    check_dataset(policy, cache, dataset)?;
    let features = policy.cfg.obs.build();
    let mut out = Vec::with_capacity(dataset.len_episodes());
    for ep in dataset.iter() {
        out.push(
            match episode_inputs(policy, &*features, dataset, cache, &ep)? {
                Some((obs, text)) => policy.episode_skills(&obs, &text)?,
                None => Vec::new(),
            },
        );
    }
    Ok(out)
}

/// The skill encoder's inputs for one episode of `dataset`: its observations (T, S) and its
/// instruction's embedding at every step (T, L); `None` for an episode without steps. The
/// dataset must have passed [`check_dataset`].
pub(crate) fn episode_inputs(
    policy: &Policy,
    features: &dyn ObsFeatures,
    dataset: &Dataset,
    cache: &EmbeddingCache,
    ep: &EpisodeView<'_>,
) -> Result<Option<(Tensor, Tensor)>> {
    let (s, l) = (policy.cfg.state_dim, policy.cfg.text_dim);
    let t = ep.len();
    if t == 0 {
        return Ok(None);
    }
    let obs = features
        .minigrid_vec(ep.images, ep.directions)
        .map_err(|e| {
            EvalError::Mismatch(format!(
                "{}: episode {}: {e}",
                dataset.dir().display(),
                ep.index
            ))
        })?;
    let emb = cache.get(ep.instruction)?;
    let mut text = Vec::with_capacity(t * l);
    for _ in 0..t {
        text.extend_from_slice(&emb);
    }
    let obs = Tensor::from_vec(obs, (t, s), &Device::Cpu)?; // (T, S)
    let text = Tensor::from_vec(text, (t, l), &Device::Cpu)?; // (T, L)
    Ok(Some((obs, text)))
}

fn skill_stats_of(
    dataset: &Dataset,
    skills: &[Vec<SkillId>],
    num_codes: usize,
    stop: &StopWords,
) -> (CodebookStats, SkillWordMap) {
    let mut counts = vec![0u64; num_codes];
    for s in skills {
        for (c, k) in counts.iter_mut().zip(count_codes(s, num_codes)) {
            *c += k;
        }
    }
    let map = SkillWordMap::build(
        dataset
            .iter()
            .zip(skills)
            .map(|(ep, s)| (ep.instruction, s.as_slice())),
        num_codes,
        stop,
    );
    (codebook_stats(&counts), map)
}

/// Codebook usage and the skill-word map of the skills the encoder picks on `dataset`'s
/// demonstrations. [`EvalError::NotApplicable`] for methods without skills.
pub fn dataset_skill_stats(
    policy: &Policy,
    dataset: &Dataset,
    cache: &EmbeddingCache,
    stop: &StopWords,
) -> Result<(CodebookStats, SkillWordMap)> {
    let skills = dataset_skills(policy, dataset, cache)?;
    Ok(skill_stats_of(dataset, &skills, policy.cfg.num_codes, stop))
}

fn retrieval_of(
    policy: &Policy,
    cache: &EmbeddingCache,
    dataset: &Dataset,
    skills: &[Vec<SkillId>],
) -> Result<Retrieval> {
    // Candidates: the distinct instructions, in the dataset's order (most frequent first).
    let distinct: Vec<&str> = dataset.instructions().into_iter().map(|(s, _)| s).collect();
    let index: HashMap<&str, usize> = distinct.iter().enumerate().map(|(i, &s)| (s, i)).collect();
    let mut candidates = Vec::with_capacity(distinct.len());
    for s in &distinct {
        candidates.push(cache.get(s)?.to_vec());
    }
    let mut seqs = Vec::new();
    let mut truth = Vec::new();
    for (ep, s) in dataset.iter().zip(skills) {
        if s.is_empty() {
            continue;
        }
        seqs.push(s.clone());
        truth.push(index[ep.instruction]);
    }
    let mut recon: Vec<Vec<f32>> = Vec::with_capacity(seqs.len());
    for batch in seqs.chunks(RECON_BATCH) {
        recon.extend(policy.reconstruct(batch)?.to_vec2::<f32>()?);
    }
    retrieval(&recon, &truth, &candidates)
}

/// Language reconstruction on `dataset`: for each episode, the skill sequence the encoder picks,
/// the decoder's reconstruction of it, against the instruction's embedding: MSE, cosine, and
/// top-1/top-5 retrieval of the true instruction among the dataset's distinct instructions by
/// cosine. [`EvalError::NotApplicable`] for methods without a skill decoder.
pub fn language_report(
    policy: &Policy,
    cache: &EmbeddingCache,
    dataset: &Dataset,
) -> Result<Retrieval> {
    if !policy.cfg.method.uses_decoder() {
        return Err(EvalError::NotApplicable(format!(
            "{} has no skill decoder: no language reconstruction",
            policy.cfg.method
        )));
    }
    let skills = dataset_skills(policy, dataset, cache)?;
    retrieval_of(policy, cache, dataset, &skills)
}

/// A checkpoint's statistics on a dataset (`lcsd stats`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetReport {
    pub checkpoint: String,
    pub method: String,
    pub train_iteration: u64,
    pub data: String,
    pub level: String,
    pub episodes: usize,
    pub steps: usize,
    /// Distinct instructions (the retrieval candidates).
    pub instructions: usize,
    /// The dataset is the one the checkpoint was trained on (same data hash): the figures are
    /// training-set figures.
    pub training_data: bool,
    /// Codebook usage on the dataset (`None`: not applicable).
    pub codebook: Option<CodebookStats>,
    pub skill_word_mi_bits: Option<f64>,
    pub skill_word_map: Option<SkillWordMap>,
    pub stop_words: Vec<String>,
    /// Language reconstruction (`None`: not applicable).
    pub retrieval: Option<Retrieval>,
    /// Why some figures are absent.
    pub not_applicable: Vec<String>,
}

/// Loads a checkpoint and a dataset and computes everything [`DatasetReport`] holds; figures the
/// method cannot have are `None` with the reason in `not_applicable`. `stop` defaults to
/// [`StopWords::for_level`] of the dataset's level.
pub fn dataset_report(
    checkpoint: &Path,
    data: &Path,
    stop: Option<StopWords>,
) -> Result<DatasetReport> {
    let ck = Checkpoint::open(checkpoint)?;
    let ds = Dataset::open(data)?;
    dataset_report_of(&ck, &ds, data, stop)
}

/// [`dataset_report`] of a checkpoint and a dataset already open (`data` is the dataset's path
/// as the report names it).
pub fn dataset_report_of(
    ck: &Checkpoint,
    ds: &Dataset,
    data: &Path,
    stop: Option<StopWords>,
) -> Result<DatasetReport> {
    let policy = &ck.policy;
    let stop = stop.unwrap_or_else(|| StopWords::for_level(ds.level()));
    check_dataset(policy, &ck.cache, ds)?;
    let mut not_applicable = Vec::new();
    let (mut codebook, mut mi, mut map, mut retr) = (None, None, None, None);
    match dataset_skills(policy, ds, &ck.cache) {
        Ok(skills) => {
            let (cs, m) = skill_stats_of(ds, &skills, policy.cfg.num_codes, &stop);
            mi = Some(m.mutual_information_bits());
            codebook = Some(cs);
            map = Some(m);
            if policy.cfg.method.uses_decoder() {
                retr = Some(retrieval_of(policy, &ck.cache, ds, &skills)?);
            } else {
                not_applicable.push(format!(
                    "{} has no skill decoder: no language reconstruction",
                    policy.cfg.method
                ));
            }
        }
        Err(e) if e.is_not_applicable() => {
            not_applicable.push(format!(
                "{} has no skills: no codebook statistics, skill-word map or language reconstruction",
                policy.cfg.method
            ));
        }
        Err(e) => return Err(e),
    }
    Ok(DatasetReport {
        checkpoint: ck.dir.display().to_string(),
        method: policy.cfg.method.name().into(),
        train_iteration: ck.meta.iteration,
        data: data.display().to_string(),
        level: ds.level().to_string(),
        episodes: ds.len_episodes(),
        steps: ds.len_steps(),
        instructions: ds.instructions().len(),
        training_data: ds.data_sha256() == ck.meta.data.sha256,
        codebook,
        skill_word_mi_bits: mi,
        skill_word_map: map,
        stop_words: stop.words().map(String::from).collect(),
        retrieval: retr,
        not_applicable,
    })
}
