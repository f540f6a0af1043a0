//! Statistics of evaluations and datasets (SPEC.md §6): codebook usage and the collapse verdict,
//! LISA's skill-word correlation map with its plug-in mutual information, language-retrieval
//! figures, and the Wilson score interval for success rates.
//!
//! Everything here is plain arithmetic on counts and vectors (no model, no tensors), so the
//! session core, the report writers and the tests can use it on any source of skills.

use super::error::{EvalError, Result};
use crate::env::babyai::Level;
use crate::model::SkillId;
use crate::text::cosine64;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeSet, HashMap};
use std::str::FromStr;

// ---------------------------------------------------------------------------------------------
// Success rates

/// The Wilson score interval of a binomial proportion `successes / n` at normal quantile `z`
/// (1.96 for 95%): `(p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)`, clamped to [0, 1].
/// Unlike the normal approximation it stays inside [0, 1] and is sensible at 0 and n successes.
/// `n == 0` gives the uninformative `(0, 1)`; `successes > n` is treated as `n`.
pub fn wilson(successes: u64, n: u64, z: f64) -> (f64, f64) {
    if n == 0 || !z.is_finite() {
        return (0.0, 1.0);
    }
    let nf = n as f64;
    let p = successes.min(n) as f64 / nf;
    let z2 = z * z;
    let denom = 1.0 + z2 / nf;
    let centre = (p + z2 / (2.0 * nf)) / denom;
    let half = z * (p * (1.0 - p) / nf + z2 / (4.0 * nf * nf)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The normal quantile of a 95% two-sided interval.
pub const Z_95: f64 = 1.959_963_984_540_054;

// ---------------------------------------------------------------------------------------------
// Codebook usage

/// How a codebook was used: per-code selection counts and what they say.
///
/// **Collapse rule** (for codebooks of M ≥ 2 codes with at least one selection): the codebook is
/// *collapsed* ("index collapse": few codes carry almost all selections) when any of
/// * the perplexity `exp(H(z))` (the effective number of codes) is below 2,
/// * the most-used code carries more than 90% of the selections,
/// * M ≥ 8 and at most 2 codes were ever selected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CodebookStats {
    /// Selections of each code (M entries).
    pub counts: Vec<u64>,
    /// All selections.
    pub total: u64,
    /// Codes selected at least once.
    pub used: usize,
    /// `exp(H(z))` of the empirical distribution (= 2^bits), 0 when nothing was selected.
    pub perplexity: f64,
    /// Entropy of the empirical code distribution in bits.
    pub entropy_bits: f64,
    /// Codes never selected.
    pub dead: Vec<u32>,
    /// Share of the selections carried by the most-used code (0 when nothing was selected).
    pub top_share: f64,
    /// The most-used code (the lowest index among ties), if anything was selected.
    pub top_code: Option<u32>,
    /// The collapse rule above.
    pub collapsed: bool,
    /// One line for people: "healthy ...", "under-used ...", "index collapse ..." or
    /// "no selections".
    pub verdict: String,
}

impl CodebookStats {
    /// Codebook size M.
    pub fn num_codes(&self) -> usize {
        self.counts.len()
    }
}

/// Perplexity below which a codebook counts as collapsed.
pub const COLLAPSE_PERPLEXITY: f64 = 2.0;
/// Share of the top code above which a codebook counts as collapsed.
pub const COLLAPSE_TOP_SHARE: f64 = 0.9;

/// Usage statistics and the collapse verdict of per-code selection counts (see
/// [`CodebookStats`] for the rule). Empty input or all-zero counts: verdict "no selections".
pub fn codebook_stats(counts: &[u64]) -> CodebookStats {
    let m = counts.len();
    let total: u64 = counts.iter().sum();
    let used = counts.iter().filter(|&&c| c > 0).count();
    let dead: Vec<u32> = counts
        .iter()
        .enumerate()
        .filter(|(_, &c)| c == 0)
        .map(|(i, _)| i as u32)
        .collect();
    if total == 0 {
        return CodebookStats {
            counts: counts.to_vec(),
            total,
            used,
            perplexity: 0.0,
            entropy_bits: 0.0,
            dead,
            top_share: 0.0,
            top_code: None,
            collapsed: false,
            verdict: "no selections".into(),
        };
    }
    let tf = total as f64;
    let entropy_bits: f64 = counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let p = c as f64 / tf;
            -p * p.log2()
        })
        .sum();
    let perplexity = entropy_bits.exp2();
    // `max_by_key` keeps the last maximum; we want the first.
    let (top, &top_count) = counts
        .iter()
        .enumerate()
        .rev()
        .max_by_key(|(_, &c)| c)
        .expect("total > 0 implies a non-empty slice");
    let top_share = top_count as f64 / tf;
    let mut reasons = Vec::new();
    if m >= 2 {
        if perplexity < COLLAPSE_PERPLEXITY {
            reasons.push(format!(
                "perplexity {perplexity:.2} < {COLLAPSE_PERPLEXITY}"
            ));
        }
        if top_share > COLLAPSE_TOP_SHARE {
            reasons.push(format!(
                "code {top} carries {:.1}% of selections",
                100.0 * top_share
            ));
        }
        if m >= 8 && used <= 2 {
            reasons.push(format!("only {used} of {m} codes used"));
        }
    }
    let collapsed = !reasons.is_empty();
    let verdict = if m < 2 {
        "a codebook of one code: usage says nothing".to_string()
    } else if collapsed {
        format!("index collapse: {}", reasons.join("; "))
    } else if used * 2 < m {
        format!(
            "under-used: {used}/{m} codes used, perplexity {perplexity:.2}, {} dead",
            dead.len()
        )
    } else {
        format!(
            "healthy: {used}/{m} codes used, perplexity {perplexity:.2}, top code {top} {:.1}%",
            100.0 * top_share
        )
    };
    CodebookStats {
        counts: counts.to_vec(),
        total,
        used,
        perplexity,
        entropy_bits,
        dead,
        top_share,
        top_code: Some(top as u32),
        collapsed,
        verdict,
    }
}

/// Selections per code of `skills` in a codebook of `num_codes` codes. Skills outside the
/// codebook (`id >= num_codes`, which no model of that size produces) are not counted.
pub fn count_codes(skills: &[SkillId], num_codes: usize) -> Vec<u64> {
    let mut c = vec![0u64; num_codes];
    for s in skills {
        if let Some(v) = c.get_mut(s.0 as usize) {
            *v += 1;
        }
    }
    c
}

// ---------------------------------------------------------------------------------------------
// Stop words and words

/// Words left out of the skill-word map (compared in lower case).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StopWords {
    words: BTreeSet<String>,
}

impl StopWords {
    /// SPEC.md §6 (LISA's choice): "the", "a", "to", and for the GoToSeq levels also "go" (every
    /// GoToSeq instruction is made of "go to" clauses, so "go" says nothing). `level` is a short
    /// name or gym id (`GoToSeq`, `BabyAI-GoToSeqS5R2-v0`, ...), matched case-insensitively.
    pub fn for_level(level: Level) -> Self {
        let mut s = Self::parse("the,a,to");
        if level.short_name().to_lowercase().contains("gotoseq") {
            s.words.insert("go".into());
        }
        s
    }

    /// A list separated by commas and/or whitespace (`"the, a to"`); empty gives no stop words.
    pub fn parse(list: &str) -> Self {
        StopWords {
            words: list
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|w| !w.is_empty())
                .map(str::to_lowercase)
                .collect(),
        }
    }

    /// No stop words.
    pub fn none() -> Self {
        Self::default()
    }

    /// Whether `w` (any case) is a stop word.
    pub fn contains(&self, w: &str) -> bool {
        self.words.contains(&w.to_lowercase())
    }

    /// The stop words, sorted.
    pub fn words(&self) -> impl Iterator<Item = &str> {
        self.words.iter().map(String::as_str)
    }

    /// Number of stop words.
    pub fn len(&self) -> usize {
        self.words.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }
}

/// The words of an instruction in lower case: runs of letters and digits (so "ball, then"
/// gives "ball" and "then"), every occurrence kept.
pub fn instruction_words(instruction: &str) -> impl Iterator<Item = String> + '_ {
    instruction
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
}

// ---------------------------------------------------------------------------------------------
// Skill-word map

/// How to normalise a skill-word map for display.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum MapNorm {
    /// The counts.
    #[default]
    Raw,
    /// Each code's row sums to 1: the word frequencies of a code.
    PerCode,
    /// Each word's column sums to 1: how a word spreads over the codes.
    PerWord,
    /// P(word | code) / P(word): how much more often a word occurs under a code than overall
    /// ([`super::pmi::lift`]).
    Lift,
    /// log₂ of the lift in bits, floored, with a minimum count ([`super::pmi::pmi_bits`]): the
    /// words that belong to a code, not the frequent ones.
    Pmi,
}

impl MapNorm {
    pub const ALL: [MapNorm; 5] = [
        MapNorm::Raw,
        MapNorm::PerCode,
        MapNorm::PerWord,
        MapNorm::Lift,
        MapNorm::Pmi,
    ];

    /// `"raw"`, `"per-code"`, `"per-word"`, `"lift"` or `"pmi"`.
    pub fn name(self) -> &'static str {
        match self {
            MapNorm::Raw => "raw",
            MapNorm::PerCode => "per-code",
            MapNorm::PerWord => "per-word",
            MapNorm::Lift => "lift",
            MapNorm::Pmi => "pmi",
        }
    }
}

impl std::fmt::Display for MapNorm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MapNorm {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        MapNorm::ALL
            .into_iter()
            .find(|n| n.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = MapNorm::ALL.iter().map(|n| n.name()).collect();
                format!(
                    "unknown normalisation '{s}' (expected {})",
                    names.join(", ")
                )
            })
    }
}

/// LISA's skill-word correlation map: `counts[code][word]` is the number of times `word`
/// occurred in the instruction of an episode while `code` was the selected skill, summed over
/// the steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkillWordMap {
    /// Codebook size M (rows).
    pub num_codes: usize,
    /// The words (columns), by total count, most frequent first, ties alphabetical.
    pub words: Vec<String>,
    /// `[code][word]` counts: M rows of `words.len()` values.
    pub counts: Vec<Vec<u64>>,
    /// Selections whose code was outside the codebook (not counted; 0 for any real model).
    #[serde(default)]
    pub skipped: u64,
}

impl SkillWordMap {
    /// LISA's counting: for each step of each episode, every non-stop word occurrence of that
    /// episode's instruction is added to the counts of the code selected at that step.
    /// `episodes` yields `(instruction, skill at each step)`.
    pub fn build<'a>(
        episodes: impl IntoIterator<Item = (&'a str, &'a [SkillId])>,
        num_codes: usize,
        stop: &StopWords,
    ) -> Self {
        // Per word: count per code; words indexed in order of first appearance, sorted at the end.
        let mut index: HashMap<String, usize> = HashMap::new();
        let mut cols: Vec<(String, Vec<u64>)> = Vec::new();
        let mut skipped = 0u64;
        for (instruction, skills) in episodes {
            let mut per_episode: HashMap<usize, u64> = HashMap::new();
            for w in instruction_words(instruction).filter(|w| !stop.contains(w)) {
                let next = cols.len();
                let j = *index.entry(w.clone()).or_insert(next);
                if j == next {
                    cols.push((w, vec![0; num_codes]));
                }
                *per_episode.entry(j).or_default() += 1;
            }
            let code_counts = count_codes(skills, num_codes);
            skipped += skills.len() as u64 - code_counts.iter().sum::<u64>();
            for (&j, &occ) in &per_episode {
                for (k, &c) in code_counts.iter().enumerate() {
                    cols[j].1[k] += c * occ;
                }
            }
        }
        cols.sort_by(|a, b| {
            let ta: u64 = a.1.iter().sum();
            let tb: u64 = b.1.iter().sum();
            tb.cmp(&ta).then_with(|| a.0.cmp(&b.0))
        });
        let mut counts = vec![vec![0u64; cols.len()]; num_codes];
        for (j, (_, col)) in cols.iter().enumerate() {
            for (k, &c) in col.iter().enumerate() {
                counts[k][j] = c;
            }
        }
        SkillWordMap {
            num_codes,
            words: cols.into_iter().map(|(w, _)| w).collect(),
            counts,
            skipped,
        }
    }

    /// Sum of all counts.
    pub fn total(&self) -> u64 {
        self.counts.iter().flatten().sum()
    }

    /// Whether the map holds no count (no episodes, no selections or only stop words).
    pub fn is_empty(&self) -> bool {
        self.total() == 0
    }

    /// The count of (`code`, `word`), 0 for an unknown word or code.
    pub fn count(&self, code: usize, word: &str) -> u64 {
        match self.words.iter().position(|w| w == word) {
            Some(j) => self.counts.get(code).map_or(0, |r| r[j]),
            None => 0,
        }
    }

    /// The map as f64 values, `[code][word]`: raw counts, or each code row summing to 1
    /// (`PerCode`), or each word column summing to 1 (`PerWord`), or lift / PMI against the
    /// words' overall frequency ([`super::pmi`]). Rows or columns with no count stay all zero
    /// (at chance for lift and PMI).
    pub fn normalised(&self, norm: MapNorm) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = self
            .counts
            .iter()
            .map(|r| r.iter().map(|&c| c as f64).collect())
            .collect();
        match norm {
            MapNorm::Raw => {}
            MapNorm::PerCode => {
                for row in &mut out {
                    let s: f64 = row.iter().sum();
                    if s > 0.0 {
                        row.iter_mut().for_each(|v| *v /= s);
                    }
                }
            }
            MapNorm::PerWord => {
                for j in 0..self.words.len() {
                    let s: f64 = out.iter().map(|r| r[j]).sum();
                    if s > 0.0 {
                        out.iter_mut().for_each(|r| r[j] /= s);
                    }
                }
            }
            MapNorm::Lift => out = super::pmi::lift(&out),
            MapNorm::Pmi => out = super::pmi::pmi_bits(&out),
        }
        out
    }

    /// Plug-in mutual information between the selected code and a word, in bits, from the joint
    /// counts: `Σ p(c, w) log₂ (p(c, w) / (p(c) p(w)))`. 0 for an empty map. Bounded by the
    /// entropies of both marginals.
    pub fn mutual_information_bits(&self) -> f64 {
        let total = self.total();
        if total == 0 {
            return 0.0;
        }
        let t = total as f64;
        let row: Vec<f64> = self
            .counts
            .iter()
            .map(|r| r.iter().sum::<u64>() as f64)
            .collect();
        let col: Vec<f64> = (0..self.words.len())
            .map(|j| self.counts.iter().map(|r| r[j]).sum::<u64>() as f64)
            .collect();
        let mut mi = 0.0;
        for (k, r) in self.counts.iter().enumerate() {
            for (j, &c) in r.iter().enumerate() {
                if c > 0 {
                    let c = c as f64;
                    // p(c,w) / (p(c) p(w)) = c * t / (row * col)
                    mi += c / t * (c * t / (row[k] * col[j])).log2();
                }
            }
        }
        mi.max(0.0)
    }

    /// The `n` words with the highest per-code frequency for `code` (ties alphabetical), with
    /// that frequency; empty for an unused code.
    pub fn top_words(&self, code: usize, n: usize) -> Vec<(&str, f64)> {
        let Some(row) = self.counts.get(code) else {
            return Vec::new();
        };
        let s: u64 = row.iter().sum();
        if s == 0 {
            return Vec::new();
        }
        let mut v: Vec<(&str, u64)> = self
            .words
            .iter()
            .map(String::as_str)
            .zip(row.iter().copied())
            .filter(|&(_, c)| c > 0)
            .collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(b.0)));
        v.into_iter()
            .take(n)
            .map(|(w, c)| (w, c as f64 / s as f64))
            .collect()
    }
}

// ---------------------------------------------------------------------------------------------
// Language retrieval

/// How well reconstructions recover the instruction embeddings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Retrieval {
    /// Number of reconstructions scored.
    pub n: usize,
    /// Mean over rows of the mean squared difference to the true embedding.
    pub mse: f64,
    /// Mean cosine similarity to the true embedding.
    pub cosine: f64,
    /// Share of rows whose true instruction is the most similar candidate.
    pub top1: f64,
    /// Share of rows whose true instruction is among the 5 most similar candidates.
    pub top5: f64,
}

fn check_rows(what: &'static str, rows: &[Vec<f32>], dim: usize) -> Result<()> {
    for (i, r) in rows.iter().enumerate() {
        if r.len() != dim {
            return Err(EvalError::Mismatch(format!(
                "{what} row {i} has {} values, expected {dim}",
                r.len()
            )));
        }
        if let Some(position) = r.iter().position(|v| !v.is_finite()) {
            return Err(EvalError::NonFinite {
                what,
                row: i,
                position,
            });
        }
    }
    Ok(())
}

/// Scores reconstructions `recon[i]` against `candidates[truth[i]]`: MSE, cosine, and the rank of
/// the true candidate among all `candidates` by cosine similarity (rank = the number of
/// candidates strictly more similar than the true one; top-1 means rank 0, top-5 rank < 5).
/// Errors on empty input, mismatched lengths or dimensions, an out-of-range truth index and
/// non-finite values.
pub fn retrieval(
    recon: &[Vec<f32>],
    truth: &[usize],
    candidates: &[Vec<f32>],
) -> Result<Retrieval> {
    if recon.is_empty() {
        return Err(EvalError::Empty(
            "retrieval: no reconstructions to score".into(),
        ));
    }
    if candidates.is_empty() {
        return Err(EvalError::Empty(
            "retrieval: no candidate instructions".into(),
        ));
    }
    if recon.len() != truth.len() {
        return Err(EvalError::Mismatch(format!(
            "retrieval: {} reconstructions but {} true indices",
            recon.len(),
            truth.len()
        )));
    }
    let dim = candidates[0].len();
    if dim == 0 {
        return Err(EvalError::Mismatch(
            "retrieval: candidate embeddings have no values".into(),
        ));
    }
    check_rows("candidate", candidates, dim)?;
    check_rows("reconstruction", recon, dim)?;
    if let Some((i, &t)) = truth
        .iter()
        .enumerate()
        .find(|(_, &t)| t >= candidates.len())
    {
        return Err(EvalError::Mismatch(format!(
            "retrieval: true index {t} of row {i} is beyond the {} candidates",
            candidates.len()
        )));
    }
    let (mut mse, mut cos, mut top1, mut top5) = (0f64, 0f64, 0usize, 0usize);
    for (r, &t) in recon.iter().zip(truth) {
        let target = &candidates[t];
        mse += r
            .iter()
            .zip(target)
            .map(|(&a, &b)| {
                let d = a as f64 - b as f64;
                d * d
            })
            .sum::<f64>()
            / dim as f64;
        let sims: Vec<f64> = candidates.iter().map(|c| cosine64(r, c)).collect();
        let s_true = sims[t];
        cos += s_true;
        let rank = sims.iter().filter(|&&s| s > s_true).count();
        top1 += usize::from(rank == 0);
        top5 += usize::from(rank < 5);
    }
    let n = recon.len() as f64;
    Ok(Retrieval {
        n: recon.len(),
        mse: mse / n,
        cosine: cos / n,
        top1: top1 as f64 / n,
        top5: top5 as f64 / n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn wilson_known_values() {
        let (lo, hi) = wilson(50, 100, 1.96);
        assert!(
            close(lo, 0.4038, 5e-5) && close(hi, 0.5962, 5e-5),
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 10, 1.96);
        assert!(
            close(lo, 0.0, 1e-12) && close(hi, 0.2775, 5e-5),
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(10, 10, 1.96);
        assert!(
            close(lo, 0.7225, 5e-5) && close(hi, 1.0, 1e-12),
            "{lo} {hi}"
        );
        // A textbook value: 81/263 at 95% -> [0.2553, 0.3662].
        let (lo, hi) = wilson(81, 263, Z_95);
        assert!(
            close(lo, 0.2553, 5e-5) && close(hi, 0.3662, 5e-5),
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 0, 1.96), (0.0, 1.0));
        assert_eq!(wilson(12, 10, 1.96), wilson(10, 10, 1.96));
    }

    #[test]
    fn codebook_stats_uniform_and_collapsed() {
        let s = codebook_stats(&[5; 20]);
        assert!(close(s.perplexity, 20.0, 1e-9));
        assert_eq!((s.used, s.total, s.dead.len()), (20, 100, 0));
        assert!(!s.collapsed);
        assert!(s.verdict.starts_with("healthy"), "{}", s.verdict);

        let mut c = vec![0u64; 20];
        c[3] = 95;
        c[7] = 5;
        let s = codebook_stats(&c);
        assert!(s.collapsed);
        assert_eq!(s.top_code, Some(3));
        assert!(close(s.top_share, 0.95, 1e-12));
        assert_eq!(s.dead.len(), 18);
        assert!(s.verdict.starts_with("index collapse"), "{}", s.verdict);

        // Two codes evenly: perplexity 2, but only 2 of 20 used.
        let mut c = vec![0u64; 20];
        c[0] = 50;
        c[1] = 50;
        let s = codebook_stats(&c);
        assert!(close(s.perplexity, 2.0, 1e-9));
        assert!(
            s.collapsed && s.verdict.contains("only 2 of 20"),
            "{}",
            s.verdict
        );

        // 6 of 20 codes evenly: not collapsed, under-used.
        let c: Vec<u64> = (0..20).map(|i| if i < 6 { 10 } else { 0 }).collect();
        let s = codebook_stats(&c);
        assert!(
            !s.collapsed && s.verdict.starts_with("under-used"),
            "{}",
            s.verdict
        );

        // Ties: the first maximum is the top code.
        assert_eq!(codebook_stats(&[0, 4, 4]).top_code, Some(1));
    }

    #[test]
    fn codebook_stats_empty() {
        for counts in [&[][..], &[0, 0, 0][..]] {
            let s = codebook_stats(counts);
            assert_eq!(s.total, 0);
            assert!(s.counts.iter().all(|&c| c == 0));
            assert_eq!(s.verdict, "no selections");
            assert!(!s.collapsed);
            assert_eq!(s.perplexity, 0.0);
        }
        assert_eq!(codebook_stats(&[0, 0, 0]).dead, vec![0, 1, 2]);
    }

    #[test]
    fn counting_codes() {
        let s = [SkillId(0), SkillId(2), SkillId(2), SkillId(9)];
        assert_eq!(count_codes(&s, 3), vec![1, 0, 2]);
        assert_eq!(count_codes(&[], 2), vec![0, 0]);
    }

    #[test]
    fn stop_words() {
        let s = StopWords::for_level(Level::GoToSeq);
        for w in ["the", "a", "to", "go", "The", "GO"] {
            assert!(s.contains(w), "{w}");
        }
        assert!(!s.contains("ball"));
        assert!(StopWords::for_level(Level::GoToSeqS5R2).contains("go"));
        assert!(!StopWords::for_level(Level::SynthSeq).contains("go"));
        assert!(StopWords::for_level(Level::SynthSeq).contains("the"));
        let p = StopWords::parse(" then, and  after,,");
        assert_eq!(p.words().collect::<Vec<_>>(), vec!["after", "and", "then"]);
        assert!(StopWords::parse("").is_empty());
    }

    #[test]
    fn skill_word_map_counts_exactly() {
        let stop = StopWords::parse("the,a,to,go");
        let e1 = [SkillId(0), SkillId(0), SkillId(1)];
        let e2 = [SkillId(1), SkillId(2)];
        let e3 = [SkillId(2), SkillId(5)]; // code 5 is outside a 3-code book
        let map = SkillWordMap::build(
            [
                ("go to the red ball", &e1[..]),
                ("go to a red key, then go to the red ball", &e2[..]),
                ("open the door", &e3[..]),
            ],
            3,
            &stop,
        );
        // Episode 1: red, ball; code 0 for 2 steps, code 1 for 1.
        // Episode 2: red x2, key, then, ball; code 1 for 1 step, code 2 for 1.
        // Episode 3: open, door; code 2 for 1 step (code 5 skipped).
        assert_eq!(map.count(0, "red"), 2);
        assert_eq!(map.count(0, "ball"), 2);
        assert_eq!(map.count(1, "red"), 1 + 2);
        assert_eq!(map.count(1, "ball"), 1 + 1);
        assert_eq!(map.count(1, "key"), 1);
        assert_eq!(map.count(2, "red"), 2);
        assert_eq!(map.count(2, "then"), 1);
        assert_eq!(map.count(2, "open"), 1);
        assert_eq!(map.count(0, "door"), 0);
        assert_eq!(map.count(0, "the"), 0);
        assert_eq!(map.count(9, "red"), 0);
        assert_eq!(map.skipped, 1);
        // Sorted by total desc (red 7, ball 5, key 2, then 2, door 1, open 1), ties alphabetical.
        assert_eq!(
            map.words,
            vec!["red", "ball", "key", "then", "door", "open"]
        );
        assert_eq!(map.counts[0], vec![2, 2, 0, 0, 0, 0]);
        assert_eq!(map.counts[1], vec![3, 2, 1, 1, 0, 0]);
        assert_eq!(map.counts[2], vec![2, 1, 1, 1, 1, 1]);
        assert_eq!(map.total(), 4 + 7 + 7);

        let pc = map.normalised(MapNorm::PerCode);
        for row in &pc {
            assert!(close(row.iter().sum(), 1.0, 1e-12));
        }
        assert!(close(pc[0][0], 0.5, 1e-12));
        let pw = map.normalised(MapNorm::PerWord);
        for j in 0..map.words.len() {
            assert!(close(pw.iter().map(|r| r[j]).sum(), 1.0, 1e-12));
        }
        assert!(close(pw[1][0], 3.0 / 7.0, 1e-12));
        assert_eq!(map.normalised(MapNorm::Raw)[2][0], 2.0);
        assert_eq!(map.top_words(0, 1), vec![("ball", 0.5)]);
    }

    #[test]
    fn empty_skill_word_map() {
        let map = SkillWordMap::build(std::iter::empty(), 4, &StopWords::none());
        assert!(map.is_empty());
        assert_eq!(map.counts.len(), 4);
        assert_eq!(map.mutual_information_bits(), 0.0);
        assert!(map
            .normalised(MapNorm::PerWord)
            .iter()
            .all(|r| r.is_empty()));
        // Only stop words.
        let s = [SkillId(0)];
        let map = SkillWordMap::build([("the a", &s[..])], 2, &StopWords::parse("the a"));
        assert!(map.is_empty() && map.words.is_empty());
    }

    #[test]
    fn mutual_information_identical_and_independent() {
        // Identical: code k always with word k, 4 equiprobable values -> H = 2 bits.
        let words = ["alpha", "beta", "gamma", "delta"];
        let skills: Vec<[SkillId; 1]> = (0..4).map(|k| [SkillId(k)]).collect();
        let map = SkillWordMap::build(
            (0..4).map(|k| (words[k], &skills[k][..])),
            4,
            &StopWords::none(),
        );
        assert!(close(map.mutual_information_bits(), 2.0, 1e-12));

        // Independent: every instruction holds every word once and every episode uses every
        // code equally -> the joint is the product of its marginals.
        let all = [SkillId(0), SkillId(1), SkillId(2), SkillId(3)];
        let map = SkillWordMap::build(
            (0..10).map(|_| ("alpha beta gamma delta", &all[..])),
            4,
            &StopWords::none(),
        );
        assert!(map.mutual_information_bits().abs() < 1e-12);
    }

    #[test]
    fn map_norm_parses() {
        for n in MapNorm::ALL {
            assert_eq!(n.name().parse::<MapNorm>().unwrap(), n);
        }
        assert!("columns".parse::<MapNorm>().is_err());
    }

    #[test]
    fn retrieval_toy_set() {
        let cands = vec![
            vec![1.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ];
        // Exact reconstructions: perfect scores.
        let r = retrieval(&cands, &[0, 1, 2], &cands).unwrap();
        assert_eq!((r.n, r.top1, r.top5), (3, 1.0, 1.0));
        assert!(close(r.mse, 0.0, 1e-12) && close(r.cosine, 1.0, 1e-12));
        // Row 0 closer to candidate 1 than to its truth 0: rank 1, top-1 miss, top-5 hit.
        let recon = vec![vec![0.6, 0.8, 0.0], vec![0.0, 1.0, 0.0]];
        let r = retrieval(&recon, &[0, 1], &cands).unwrap();
        assert!(close(r.top1, 0.5, 1e-12) && close(r.top5, 1.0, 1e-12));
        assert!(close(r.cosine, (0.6 + 1.0) / 2.0, 1e-6));
        assert!(close(r.mse, ((0.16 + 0.64) / 3.0) / 2.0, 1e-6));
        // Top-5 with more than five candidates: truth ranked 6th.
        let many: Vec<Vec<f32>> = (0..7).map(|i| vec![1.0, i as f32]).collect();
        let r = retrieval(&[vec![1.0, 6.0]], &[0], &many).unwrap();
        assert_eq!((r.top1, r.top5), (0.0, 0.0));
        let r = retrieval(&[vec![1.0, 6.0]], &[4], &many).unwrap();
        assert_eq!((r.top1, r.top5), (0.0, 1.0));
    }

    #[test]
    fn retrieval_bad_input() {
        let c = vec![vec![1.0, 0.0]];
        assert!(matches!(retrieval(&[], &[], &c), Err(EvalError::Empty(_))));
        assert!(matches!(
            retrieval(&[vec![1.0, 0.0]], &[0], &[]),
            Err(EvalError::Empty(_))
        ));
        assert!(matches!(
            retrieval(&[vec![1.0, 0.0]], &[0, 0], &c),
            Err(EvalError::Mismatch(_))
        ));
        assert!(matches!(
            retrieval(&[vec![1.0]], &[0], &c),
            Err(EvalError::Mismatch(_))
        ));
        assert!(matches!(
            retrieval(&[vec![1.0, 0.0]], &[3], &c),
            Err(EvalError::Mismatch(_))
        ));
        assert!(matches!(
            retrieval(&[vec![f32::NAN, 0.0]], &[0], &c),
            Err(EvalError::NonFinite {
                row: 0,
                position: 0,
                ..
            })
        ));
    }
}
