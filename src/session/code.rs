//! `code N`: where the loaded dataset uses one skill code (the GUI's click on a code in the
//! codebook chart is this command): the steps with the code in force, as `codebook data` counts
//! them, the episodes and instructions that use it and its runs of consecutive steps.

use super::error::{Result as R, SessionError};
use super::state::abbreviate;
use super::{Progress, Session};
use crate::data::Dataset;
use serde::Serialize;
use std::fmt;

/// Instructions listed by [`code_usage`].
const MAX_INSTRUCTIONS: usize = 40;
/// Step runs listed by [`code_usage`].
const MAX_RUNS: usize = 60;
/// Instructions and runs `code N` prints (its JSON has all that [`code_usage`] lists).
const SHOWN: usize = 10;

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
    /// `code N`.
    pub(super) fn code(
        &mut self,
        code: u32,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<CodeUsage> {
        let m = self.skill_checkpoint("code")?.policy.cfg.num_codes;
        if self.data.is_none() {
            return Err(SessionError::NeedsData { what: "code" });
        }
        if code as usize >= m {
            return Err(SessionError::InvalidArgument(format!(
                "code {code} does not exist: the checkpoint has {m} codes (0..={})",
                m.saturating_sub(1)
            )));
        }
        let skills = self.dataset_skills(on_progress)?;
        let ids: Vec<Vec<u32>> = skills
            .iter()
            .map(|ep| ep.iter().map(|s| s.0).collect())
            .collect();
        let ds = self.data.as_ref().ok_or(SessionError::NoData)?;
        let usage = code_usage(ds, &ids, code);
        self.code = Some(usage.clone());
        Ok(usage)
    }

    /// The skill in force at every step of every dataset episode, as `codebook` and `map` count
    /// them (a checkpoint with skills and a dataset must be loaded). `on_progress` returning false
    /// stops early.
    pub fn dataset_skill_ids(
        &self,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<Vec<Vec<u32>>> {
        let skills = self.compute_dataset_skills(on_progress)?;
        Ok(skills
            .into_iter()
            .map(|ep| ep.into_iter().map(|s| s.0).collect())
            .collect())
    }
}

/// `code N`'s lines: the totals, the instructions that use it most and its first runs.
impl fmt::Display for CodeUsage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let z = self.code;
        if self.steps == 0 {
            return write!(
                f,
                "code {z}: a dead code: none of the {} dataset steps uses it",
                self.total_steps
            );
        }
        writeln!(
            f,
            "code {z}: {} of {} dataset steps ({:.1}%) in {} episodes, {} runs, {} distinct instructions",
            self.steps,
            self.total_steps,
            100.0 * self.steps as f64 / self.total_steps.max(1) as f64,
            self.episodes,
            self.total_runs,
            self.distinct_instructions
        )?;
        writeln!(f, "instructions (steps in code {z}):")?;
        for (text, n) in self.instructions.iter().take(SHOWN) {
            writeln!(f, "  {n:>5}  {text}")?;
        }
        if self.distinct_instructions > SHOWN {
            writeln!(f, "  ... {} more", self.distinct_instructions - SHOWN)?;
        }
        let runs: Vec<String> = self
            .runs
            .iter()
            .map(|r| format!("{}:{}..{}", r.episode, r.start, r.start + r.len - 1))
            .collect();
        write!(f, "runs (episode:steps): {}", abbreviate(&runs, SHOWN, " "))?;
        if self.total_runs > self.runs.len() {
            write!(f, " (first {} of {})", self.runs.len(), self.total_runs)?;
        }
        Ok(())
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
