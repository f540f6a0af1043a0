//! `manifest.json`: what a dataset holds, where it came from, and the hash of its data file.
//!
//! Seed convention: the manifest's `seeds` records exactly the set of level seeds of the stored
//! episodes (each episode's `episode_seeds` entry), no more and no less; seeds a generator tried
//! and dropped are not in it (mention them in `seeds.note` if they matter). Evaluation must use
//! seeds outside this set: `eval_seed_policy` names the range evaluation draws from, the writer
//! refuses training seeds inside it, and [`seeds_overlap`] checks any other seed list.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::DataError;
use crate::env::babyai::Level;

/// The manifest's `format` value.
pub const FORMAT_NAME: &str = "lcsd-dataset";

/// The on-disk format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// File name of the manifest inside a dataset directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// File name of the tensor file inside a dataset directory.
pub const DATA_FILE: &str = "data.safetensors";

/// Start of the default evaluation seed range: BabyAI's `scripts/evaluate.py` evaluates from seed
/// `int(1e9)`, and demonstrations are generated from small seeds.
pub const DEFAULT_EVAL_SEED_START: u64 = 1_000_000_000;

/// End (exclusive) of the default evaluation seed range.
pub const DEFAULT_EVAL_SEED_END: u64 = 2_000_000_000;

/// The contents of `manifest.json` (format version 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// Always [`FORMAT_VERSION`] for files this build reads.
    pub version: u32,
    /// Level of every episode, stored as its gym id (`"BabyAI-GoToSeq-v0"`); an unknown name is
    /// an error when the manifest is read.
    pub level: Level,
    /// What produced the demonstrations, e.g. `"expert-bot"`.
    pub generator: String,
    /// Number of episodes `E`.
    pub num_episodes: u64,
    /// Number of steps `N` over all episodes.
    pub num_steps: u64,
    /// Number of successful episodes.
    pub num_successes: u64,
    /// Exactly the level seeds of the stored episodes.
    pub seeds: SeedSet,
    /// Where evaluation seeds come from (disjoint from `seeds`).
    pub eval_seed_policy: EvalSeedPolicy,
    /// Name of the tool that wrote the dataset (`"lcsd"`).
    pub tool: String,
    /// Version of that tool (`CARGO_PKG_VERSION`).
    pub tool_version: String,
    /// Creation time, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// Size of `data.safetensors` in bytes.
    pub data_bytes: u64,
    /// Lower-case hex SHA-256 of the whole `data.safetensors` file (the data hash checkpoints
    /// record).
    pub data_sha256: String,
    /// Dtype and shape of each tensor in `data.safetensors`.
    pub tensors: BTreeMap<String, TensorSpec>,
    /// Free-form description.
    #[serde(default)]
    pub note: String,
    /// Free-form JSON (generator settings, ...).
    #[serde(default)]
    pub extra: serde_json::Value,
}

/// Dtype (safetensors spelling, e.g. `"U8"`) and shape of one tensor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorSpec {
    /// Safetensors dtype name.
    pub dtype: String,
    /// Shape.
    pub shape: Vec<u64>,
}

/// A set of level seeds stored compactly: half-open ranges plus an explicit list.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SeedSet {
    /// Number of distinct seeds in the set.
    pub count: u64,
    /// `[start, end_exclusive]` ranges, sorted and disjoint when written by this crate.
    pub ranges: Vec<[u64; 2]>,
    /// Seeds not in a range, sorted.
    #[serde(default)]
    pub explicit: Vec<u64>,
    /// Free-form note on how the seeds were chosen.
    #[serde(default)]
    pub note: String,
}

impl SeedSet {
    /// The set of distinct `seeds`, as maximal runs: runs of two or more consecutive seeds become
    /// ranges, lone seeds go to `explicit`.
    pub fn from_seeds(seeds: impl IntoIterator<Item = u64>, note: impl Into<String>) -> Self {
        let mut v: Vec<u64> = seeds.into_iter().collect();
        v.sort_unstable();
        v.dedup();
        let mut set = SeedSet {
            count: v.len() as u64,
            ranges: Vec::new(),
            explicit: Vec::new(),
            note: note.into(),
        };
        for [lo, hi] in runs(&v) {
            if lo == hi {
                set.explicit.push(lo);
            } else if hi == u64::MAX {
                // `u64::MAX` has no exclusive end: keep it explicit.
                set.ranges.push([lo, hi]);
                set.explicit.push(hi);
            } else {
                set.ranges.push([lo, hi + 1]);
            }
        }
        set
    }

    /// Whether `seed` is in the set.
    pub fn contains(&self, seed: u64) -> bool {
        self.ranges.iter().any(|&[s, e]| s <= seed && seed < e) || self.explicit.contains(&seed)
    }

    /// The set as sorted, disjoint, non-adjacent inclusive intervals (a canonical form:
    /// two sets are equal iff their intervals are).
    pub fn intervals(&self) -> Vec<[u64; 2]> {
        let mut iv: Vec<[u64; 2]> = self
            .ranges
            .iter()
            .filter(|r| r[0] < r[1])
            .map(|&[s, e]| [s, e - 1])
            .chain(self.explicit.iter().map(|&x| [x, x]))
            .collect();
        iv.sort_unstable();
        let mut out: Vec<[u64; 2]> = Vec::with_capacity(iv.len());
        for [s, e] in iv {
            match out.last_mut() {
                Some(last) if s <= last[1].saturating_add(1) => last[1] = last[1].max(e),
                _ => out.push([s, e]),
            }
        }
        out
    }

    /// Number of distinct seeds, computed from the ranges and the explicit list.
    pub fn distinct_count(&self) -> u128 {
        self.intervals()
            .iter()
            .map(|&[s, e]| u128::from(e - s) + 1)
            .sum()
    }

    /// The smallest seed of the set that lies in `start..end`, if any.
    pub fn first_in_range(&self, start: u64, end: u64) -> Option<u64> {
        self.intervals()
            .into_iter()
            .filter_map(|[s, e]| {
                let lo = s.max(start);
                (lo <= e && lo < end).then_some(lo)
            })
            .min()
    }

    /// Iterates over the distinct seeds in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = u64> {
        self.intervals().into_iter().flat_map(|[s, e]| s..=e)
    }
}

/// Maximal runs of consecutive values of a sorted, deduplicated slice, as inclusive intervals.
fn runs(sorted: &[u64]) -> Vec<[u64; 2]> {
    let mut out: Vec<[u64; 2]> = Vec::new();
    for &x in sorted {
        match out.last_mut() {
            Some(last) if last[1].checked_add(1) == Some(x) => last[1] = x,
            _ => out.push([x, x]),
        }
    }
    out
}

/// Where evaluation seeds come from. Evaluations draw the seeds `start, start + 1, ...` below
/// `end`; the dataset's training seeds must all lie outside `start..end`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvalSeedPolicy {
    /// First evaluation seed.
    pub start: u64,
    /// End (exclusive) of the evaluation seed range.
    pub end: u64,
    /// Free-form note.
    #[serde(default)]
    pub note: String,
}

impl Default for EvalSeedPolicy {
    fn default() -> Self {
        EvalSeedPolicy {
            start: DEFAULT_EVAL_SEED_START,
            end: DEFAULT_EVAL_SEED_END,
            note: "evaluate on seeds start, start+1, ... (BabyAI evaluates from seed 1e9); \
                   training seeds lie outside [start, end)"
                .to_string(),
        }
    }
}

impl EvalSeedPolicy {
    /// The first `n` evaluation seeds, or `None` if the range holds fewer than `n`.
    pub fn seeds(&self, n: u64) -> Option<std::ops::Range<u64>> {
        let end = self.start.checked_add(n)?;
        (end <= self.end).then_some(self.start..end)
    }

    /// Whether `seed` is an evaluation seed.
    pub fn contains(&self, seed: u64) -> bool {
        self.start <= seed && seed < self.end
    }
}

/// The first seed of `seeds` that the dataset of `manifest` was trained on (that is in
/// `manifest.seeds`), or `None` if they are disjoint. Evaluators call this with their seed list.
pub fn seeds_overlap(manifest: &Manifest, mut seeds: impl Iterator<Item = u64>) -> Option<u64> {
    let iv = manifest.seeds.intervals();
    seeds.find(|&x| in_intervals(&iv, x))
}

/// Whether `x` lies in `iv`, sorted disjoint inclusive intervals (as [`SeedSet::intervals`]).
pub(crate) fn in_intervals(iv: &[[u64; 2]], x: u64) -> bool {
    // The candidate is the last interval starting at or below x.
    let i = iv.partition_point(|r| r[0] <= x);
    i > 0 && iv.get(i - 1).is_some_and(|r| x <= r[1])
}

impl Manifest {
    /// Reads and checks `path` (a `manifest.json`): format name, version, then the fields.
    pub fn load(path: &Path) -> Result<Manifest, DataError> {
        let text = match crate::limits::read_json_file_bounded(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(DataError::MissingFile {
                    path: path.to_path_buf(),
                    what: "dataset manifest (not a dataset directory, or an interrupted write: \
                           the manifest is written last)",
                })
            }
            Err(e) => return Err(DataError::io(path, "reading", e)),
        };
        Self::parse(&text, path)
    }

    /// Parses manifest JSON `text` (read from `path`, for messages) and checks it.
    pub fn parse(text: &str, path: &Path) -> Result<Manifest, DataError> {
        let json_err = |err| DataError::ManifestJson {
            path: path.to_path_buf(),
            err,
        };
        // Check format and version before the fields, so that a newer version's manifest is
        // reported as such and not as a missing field.
        let value: serde_json::Value = serde_json::from_str(text).map_err(json_err)?;
        let format = value.get("format");
        if format.and_then(|f| f.as_str()) != Some(FORMAT_NAME) {
            return Err(DataError::WrongFormat {
                path: path.to_path_buf(),
                found: format.map_or("missing".to_string(), |f| f.to_string()),
                expected: FORMAT_NAME,
            });
        }
        let version = value.get("version");
        if version.and_then(|v| v.as_u64()) != Some(u64::from(FORMAT_VERSION)) {
            return Err(DataError::UnsupportedVersion {
                path: path.to_path_buf(),
                found: version.map_or("missing".to_string(), |v| v.to_string()),
                supported: FORMAT_VERSION,
            });
        }
        let manifest: Manifest = serde_json::from_value(value).map_err(json_err)?;
        manifest.check(path)?;
        Ok(manifest)
    }

    /// Internal consistency: seed count, seed ranges, eval policy, hash spelling.
    pub(crate) fn check(&self, path: &Path) -> Result<(), DataError> {
        let invalid = |reason: String| DataError::InvalidManifest {
            path: path.to_path_buf(),
            reason,
        };
        if let Some(r) = self.seeds.ranges.iter().find(|r| r[0] >= r[1]) {
            return Err(invalid(format!(
                "seeds.ranges holds the empty range [{}, {}] (ranges are [start, end_exclusive])",
                r[0], r[1]
            )));
        }
        let distinct = self.seeds.distinct_count();
        if distinct != u128::from(self.seeds.count) {
            return Err(invalid(format!(
                "seeds.count is {} but seeds.ranges and seeds.explicit hold {distinct} distinct seeds",
                self.seeds.count
            )));
        }
        let p = &self.eval_seed_policy;
        if p.start > p.end {
            return Err(invalid(format!(
                "eval_seed_policy.start {} is after eval_seed_policy.end {}",
                p.start, p.end
            )));
        }
        if let Some(seed) = self.seeds.first_in_range(p.start, p.end) {
            return Err(DataError::SeedOverlap {
                path: path.to_path_buf(),
                seed,
                start: p.start,
                end: p.end,
            });
        }
        if self.data_sha256.len() != 64
            || !self
                .data_sha256
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        {
            return Err(invalid(format!(
                "data_sha256 {:?} is not 64 lower-case hex digits",
                self.data_sha256
            )));
        }
        if self.num_successes > self.num_episodes {
            return Err(invalid(format!(
                "num_successes {} exceeds num_episodes {}",
                self.num_successes, self.num_episodes
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_set_compacts_runs() {
        let s = SeedSet::from_seeds([5, 3, 4, 10, 0, 1, 2, 4, 20, 21], "n");
        assert_eq!(s.count, 9);
        assert_eq!(s.ranges, vec![[0, 6], [20, 22]]);
        assert_eq!(s.explicit, vec![10]);
        assert!(s.contains(0) && s.contains(5) && s.contains(10) && s.contains(21));
        assert!(!s.contains(6) && !s.contains(22) && !s.contains(9));
        assert_eq!(
            s.iter().collect::<Vec<_>>(),
            vec![0, 1, 2, 3, 4, 5, 10, 20, 21]
        );
        // 0..=5, 10, 20, 21.
        assert_eq!(s.distinct_count(), 9);
        assert_eq!(s.note, "n");
        assert_eq!(s.first_in_range(7, 100), Some(10));
        assert_eq!(s.first_in_range(3, 4), Some(3));
        assert_eq!(s.first_in_range(6, 10), None);
    }

    #[test]
    fn seed_set_edge_values() {
        let s = SeedSet::from_seeds([u64::MAX, u64::MAX - 1, 0], "");
        assert_eq!(s.count, 3);
        assert!(s.contains(u64::MAX) && s.contains(u64::MAX - 1) && s.contains(0));
        assert_eq!(s.distinct_count(), 3);
        assert_eq!(s.intervals(), vec![[0, 0], [u64::MAX - 1, u64::MAX]]);
        let empty = SeedSet::from_seeds([], "");
        assert_eq!(empty.count, 0);
        assert!(empty.intervals().is_empty());
    }

    #[test]
    fn intervals_are_canonical() {
        let a = SeedSet {
            count: 4,
            ranges: vec![[2, 4]],
            explicit: vec![1, 4],
            note: String::new(),
        };
        let b = SeedSet::from_seeds([1, 2, 3, 4], "");
        assert_eq!(a.intervals(), b.intervals());
        assert_eq!(a.distinct_count(), 4);
    }

    #[test]
    fn eval_policy_seeds() {
        let p = EvalSeedPolicy::default();
        assert_eq!(p.seeds(3), Some(1_000_000_000..1_000_000_003));
        assert!(p.seeds(2_000_000_000).is_none());
        assert!(p.contains(1_500_000_000) && !p.contains(5));
    }
}
