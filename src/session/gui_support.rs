//! Read-only questions the GUI asks the session beside its commands: which dataset instructions
//! and steps use a skill code (clicking a code in the codebook chart). Nothing here changes the
//! session; the GUI asks between commands, on the session's thread.

use super::state::episode_skill_ids;
use super::{Progress, Session};
use crate::data::Dataset;
use serde::Serialize;

/// Instructions listed by [`code_usage`].
const MAX_INSTRUCTIONS: usize = 40;
/// Step runs listed by [`code_usage`].
const MAX_RUNS: usize = 60;

/// A run of consecutive dataset steps in which one code is in force.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct CodeRun {
    pub episode: usize,
    /// First step of the run within the episode.
    pub start: usize,
    pub len: usize,
}

/// Where the loaded dataset uses one skill code.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CodeUsage {
    pub code: u32,
    /// Dataset steps with this code in force, of `total_steps`.
    pub steps: u64,
    pub total_steps: u64,
    /// Episodes that use it at least once.
    pub episodes: usize,
    /// Instructions whose episodes use it, with the steps they spend in it, most first.
    pub instructions: Vec<(String, u64)>,
    /// How many distinct instructions use it (`instructions` lists at most 40).
    pub distinct_instructions: usize,
    /// Its runs in dataset order (at most 60 listed).
    pub runs: Vec<CodeRun>,
    pub total_runs: usize,
}

impl Session {
    /// The skill in force at every step of every dataset episode, as `codebook` and `map` count
    /// them (a checkpoint with skills and a dataset must be loaded). `on_progress` returning false
    /// stops early.
    pub fn dataset_skill_ids(
        &self,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<Vec<Vec<u32>>, String> {
        let Some(c) = self.checkpoint() else {
            return Err("no checkpoint loaded: `load checkpoint PATH` first".into());
        };
        if !c.policy.cfg.method.uses_skills() {
            return Err(format!(
                "a {} checkpoint has no skill codes",
                c.policy.cfg.method
            ));
        }
        let Some(ds) = self.dataset() else {
            return Err("no dataset loaded: `load data PATH` first".into());
        };
        let n = ds.len_episodes();
        let mut out = Vec::with_capacity(n);
        for (i, ep) in ds.iter().enumerate() {
            let emb = c.cache.get(ep.instruction).map_err(|e| e.to_string())?;
            let ids = episode_skill_ids(c, &ep, &emb).map_err(|e| e.0)?;
            out.push(ids.into_iter().map(|s| s.0).collect());
            if (i % 16 == 15 || i + 1 == n)
                && !on_progress(&Progress::new(
                    "skills of the dataset's episodes",
                    i as u64 + 1,
                    n as u64,
                ))
            {
                return Err("cancelled".into());
            }
        }
        Ok(out)
    }
}

/// Where `code` is used in `ds`, given every episode's per-step skills
/// ([`Session::dataset_skill_ids`]).
pub fn code_usage(ds: &Dataset, skills: &[Vec<u32>], code: u32) -> CodeUsage {
    let mut per_instr: std::collections::HashMap<&str, u64> = Default::default();
    let mut runs = Vec::new();
    let (mut steps, mut total_steps, mut episodes) = (0u64, 0u64, 0usize);
    for (e, (ep, ks)) in ds.iter().zip(skills).enumerate() {
        total_steps += ks.len() as u64;
        let n = ks.iter().filter(|&&k| k == code).count() as u64;
        if n == 0 {
            continue;
        }
        steps += n;
        episodes += 1;
        *per_instr.entry(ep.instruction).or_default() += n;
        let mut i = 0;
        while i < ks.len() {
            if ks[i] != code {
                i += 1;
                continue;
            }
            let start = i;
            while i < ks.len() && ks[i] == code {
                i += 1;
            }
            runs.push(CodeRun {
                episode: e,
                start,
                len: i - start,
            });
        }
    }
    let mut instructions: Vec<(String, u64)> = per_instr
        .into_iter()
        .map(|(s, n)| (s.to_string(), n))
        .collect();
    instructions.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    let distinct_instructions = instructions.len();
    instructions.truncate(MAX_INSTRUCTIONS);
    let total_runs = runs.len();
    runs.truncate(MAX_RUNS);
    CodeUsage {
        code,
        steps,
        total_steps,
        episodes,
        instructions,
        distinct_instructions,
        runs,
        total_runs,
    }
}
