//! The skill decoder `q_φ` (instruction semantic recovery, SPEC.md §2; the paper's Eq. `skill`,
//! `L_rec = ‖q_φ(U(z_q(s, l))) − E(l)‖²`).
//!
//! Per trajectory: the per-step code indices → [`unique_consecutive`] codes `U(z)` (runs of the
//! same code collapsed, the first step of each run kept) → the first K of them ("reconstruction
//! options") → the concatenation of their K quantised vectors (the rows of `z_q` at those steps,
//! so the reconstruction gradient reaches the encoder through the straight-through estimator) →
//! a 3-layer Mish MLP → the text-embedding dimension. Trajectories with fewer than K runs are
//! padded: **\[decision\]** the masked slots take a learned "no skill" vector ([`PadMode::Learned`],
//! at `{vb}.no_skill`) or zeros ([`PadMode::Zero`]).

use super::linear::Mlp;
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

/// What fills the reconstruction slots of a trajectory with fewer than K distinct runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum PadMode {
    /// A learned "no skill" vector.
    #[default]
    Learned,
    /// Zeros.
    Zero,
}

/// Which of a trajectory's skill runs the decoder reads (the K "reconstruction options").
///
/// The paper's rule is [`DecoderInput::FirstRuns`]. When skills switch almost every step (mean
/// run length near 1), the first K runs cover only the first K steps of the trajectory; the
/// alternatives exist for that ablation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DecoderInput {
    /// The first code of each of the first K runs of `U(z)` (the paper).
    #[default]
    FirstRuns,
    /// K runs spread evenly over all R runs of the trajectory (run `⌊j·R/K⌋` for slot j), so
    /// the options span the whole trajectory; all runs when R ≤ K.
    EvenRuns,
    /// The K codes that hold the most steps of the trajectory (ties: earlier first use), each
    /// read at its first step, in order of first use.
    MostUsed,
}

/// `U(z)`: the sequence with runs of equal codes collapsed to their first element.
pub fn unique_consecutive(codes: &[u32]) -> Vec<u32> {
    let mut out: Vec<u32> = Vec::new();
    for &c in codes {
        if out.last() != Some(&c) {
            out.push(c);
        }
    }
    out
}

/// Positions (within `codes`) of the first step of each of the first `k` runs; `None` marks a
/// padded (masked) slot.
pub fn run_starts(codes: &[u32], k: usize) -> Vec<Option<usize>> {
    let mut out = Vec::with_capacity(k);
    for (i, &c) in codes.iter().enumerate() {
        if out.len() == k {
            break;
        }
        if i == 0 || codes[i - 1] != c {
            out.push(Some(i));
        }
    }
    out.resize(k, None);
    out
}

/// Positions (within `codes`) that fill the `k` decoder slots under `mode`; `None` marks a padded
/// (masked) slot. [`DecoderInput::FirstRuns`] is [`run_starts`].
pub fn select_positions(codes: &[u32], k: usize, mode: DecoderInput) -> Vec<Option<usize>> {
    match mode {
        DecoderInput::FirstRuns => run_starts(codes, k),
        DecoderInput::EvenRuns => {
            let starts: Vec<usize> = run_starts(codes, codes.len())
                .into_iter()
                .flatten()
                .collect();
            let r = starts.len();
            let mut out: Vec<Option<usize>> = if r <= k {
                starts.into_iter().map(Some).collect()
            } else {
                (0..k).map(|j| Some(starts[j * r / k])).collect()
            };
            out.resize(k, None);
            out
        }
        DecoderInput::MostUsed => {
            // (steps, first position) per distinct code.
            let mut seen: Vec<(u32, usize, usize)> = Vec::new();
            for (i, &c) in codes.iter().enumerate() {
                match seen.iter_mut().find(|e| e.0 == c) {
                    Some(e) => e.1 += 1,
                    None => seen.push((c, 1, i)),
                }
            }
            seen.sort_by(|a, b| b.1.cmp(&a.1).then(a.2.cmp(&b.2)));
            seen.truncate(k);
            seen.sort_by_key(|e| e.2);
            let mut out: Vec<Option<usize>> = seen.into_iter().map(|e| Some(e.2)).collect();
            out.resize(k, None);
            out
        }
    }
}

/// Mean length of the runs of equal consecutive codes, over trajectories `offsets[n]..
/// offsets[n+1]` of `indices` (a run never continues across a boundary): steps / runs. 0 for
/// no steps.
pub fn mean_run_length(indices: &[u32], offsets: &[usize]) -> f64 {
    let mut runs = 0usize;
    for w in offsets.windows(2) {
        let seq = &indices[w[0]..w[1]];
        runs += seq
            .iter()
            .enumerate()
            .filter(|&(i, &c)| i == 0 || seq[i - 1] != c)
            .count();
    }
    let steps = offsets.last().copied().unwrap_or(0) - offsets.first().copied().unwrap_or(0);
    if runs == 0 {
        0.0
    } else {
        steps as f64 / runs as f64
    }
}

/// The decoder's input layout for a batch: for each trajectory and slot, the row of `z_q` it
/// reads (`pad_row` for a masked slot), and the mask itself.
#[derive(Clone, Debug, PartialEq)]
pub struct DecoderSlots {
    /// (N · K) rows into `[z_q; no_skill]`.
    pub rows: Vec<u32>,
    /// (N · K): true where the slot holds a real code.
    pub mask: Vec<bool>,
}

impl DecoderSlots {
    /// Slots for trajectories `offsets[n]..offsets[n+1]` of the per-step `indices` (B rows),
    /// chosen by `mode`.
    pub fn new(indices: &[u32], offsets: &[usize], k: usize, mode: DecoderInput) -> Self {
        let pad_row = indices.len() as u32;
        let n = offsets.len().saturating_sub(1);
        let mut rows = Vec::with_capacity(n * k);
        let mut mask = Vec::with_capacity(n * k);
        for w in offsets.windows(2) {
            for s in select_positions(&indices[w[0]..w[1]], k, mode) {
                match s {
                    Some(i) => {
                        rows.push((w[0] + i) as u32);
                        mask.push(true);
                    }
                    None => {
                        rows.push(pad_row);
                        mask.push(false);
                    }
                }
            }
        }
        DecoderSlots { rows, mask }
    }
}

/// `q_φ`: K code vectors (concatenated, K·d) -> MLP -> text dimension.
#[derive(Clone, Debug)]
pub struct SkillDecoder {
    pub mlp: Mlp,
    /// The padding vector (d); zeros in [`PadMode::Zero`].
    pub no_skill: Tensor,
    pub options: usize,
    pub skill_dim: usize,
    /// Which runs fill the slots.
    pub input: DecoderInput,
}

impl SkillDecoder {
    /// `hidden` are the two hidden widths of the 3-layer MLP; weights at `{vb}.mlp.{0,1,2}`.
    pub fn new(
        skill_dim: usize,
        options: usize,
        hidden: &[usize],
        text_dim: usize,
        pad: PadMode,
        input: DecoderInput,
        vb: VarBuilder,
    ) -> Result<Self> {
        let mut widths = vec![options * skill_dim];
        widths.extend_from_slice(hidden);
        widths.push(text_dim);
        let mlp = Mlp::new(&widths, vb.pp("mlp"))?;
        let no_skill = match pad {
            PadMode::Learned => vb.get_with_hints(
                skill_dim,
                "no_skill",
                Init::Uniform {
                    lo: -1.0 / options as f64,
                    up: 1.0 / options as f64,
                },
            )?,
            PadMode::Zero => Tensor::zeros(skill_dim, DType::F32, &Device::Cpu)?,
        };
        Ok(SkillDecoder {
            mlp,
            no_skill,
            options,
            skill_dim,
            input,
        })
    }

    /// Reconstructions for a batch. `z_q`: (B, d) per-step quantised skills; `slots` from
    /// [`DecoderSlots::new`] -> (N, text_dim).
    pub fn forward(&self, z_q: &Tensor, slots: &DecoderSlots) -> Result<Tensor> {
        let table = Tensor::cat(&[z_q, &self.no_skill.unsqueeze(0)?], 0)?; // (B + 1, d)
        self.decode_rows(&table, &slots.rows)
    }

    fn decode_rows(&self, table: &Tensor, rows: &[u32]) -> Result<Tensor> {
        let n = rows.len() / self.options.max(1);
        let idx = Tensor::from_slice(rows, rows.len(), &Device::Cpu)?;
        let x = table
            .index_select(&idx, 0)? // (N·K, d)
            .reshape((n, self.options * self.skill_dim))?; // (N, K·d)
        self.mlp.forward(&x)
    }

    /// The decoder's reconstruction for skill sequences given as code indices (one sequence per
    /// row of the result): the slots of [`select_positions`] (the paper: `U`, first K), code
    /// vectors from `codebook` (M, d) -> (N, text_dim).
    pub fn reconstruct(&self, codebook: &Tensor, sequences: &[Vec<u32>]) -> Result<Tensor> {
        let m = codebook.dims()[0] as u32;
        let table = Tensor::cat(&[codebook, &self.no_skill.unsqueeze(0)?], 0)?; // (M + 1, d)
        let mut rows = Vec::with_capacity(sequences.len() * self.options);
        for seq in sequences {
            if let Some(&bad) = seq.iter().find(|&&c| c >= m) {
                candle_core::bail!("skill index {bad} out of range (codebook has {m} codes)");
            }
            for p in select_positions(seq, self.options, self.input) {
                rows.push(p.map_or(m, |i| seq[i]));
            }
        }
        self.decode_rows(&table, &rows)
    }

    /// A detached copy (see [`Linear::snapshot`](super::linear::Linear::snapshot)).
    pub fn snapshot(&self) -> Result<Self> {
        Ok(SkillDecoder {
            mlp: self.mlp.snapshot()?,
            no_skill: self.no_skill.copy()?.detach(),
            options: self.options,
            skill_dim: self.skill_dim,
            input: self.input,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unique_consecutive_collapses_runs() {
        assert_eq!(unique_consecutive(&[]), Vec::<u32>::new());
        assert_eq!(unique_consecutive(&[3, 3, 3]), vec![3]);
        assert_eq!(
            unique_consecutive(&[1, 1, 2, 2, 1, 3, 3, 3, 2]),
            vec![1, 2, 1, 3, 2]
        );
        assert_eq!(
            run_starts(&[1, 1, 2, 2, 1, 3], 3),
            vec![Some(0), Some(2), Some(4)]
        );
        assert_eq!(run_starts(&[5, 5], 3), vec![Some(0), None, None]);
        assert_eq!(run_starts(&[], 2), vec![None, None]);
    }

    #[test]
    fn slots_follow_trajectories() {
        // two trajectories: [4 4 7] and [7 7 7 2 2 9 1]
        let idx = [4, 4, 7, 7, 7, 7, 2, 2, 9, 1];
        let s = DecoderSlots::new(&idx, &[0, 3, 10], 3, DecoderInput::FirstRuns);
        // a run does not continue across the trajectory boundary: traj 1 starts fresh at row 3
        assert_eq!(s.rows, vec![0, 2, 10, 3, 6, 8]);
        assert_eq!(s.mask, vec![true, true, false, true, true, true]);
    }

    #[test]
    fn alternative_slot_rules() {
        // runs: 1 1 | 2 | 3 3 3 3 | 1 | 4 4 | 5   (6 runs, starts 0 2 3 7 8 10)
        let seq = [1, 1, 2, 3, 3, 3, 3, 1, 4, 4, 5];
        let even = select_positions(&seq, 3, DecoderInput::EvenRuns);
        // runs 0, 2, 4 of 6
        assert_eq!(even, vec![Some(0), Some(3), Some(8)]);
        assert_eq!(
            select_positions(&[7, 7, 8], 3, DecoderInput::EvenRuns),
            vec![Some(0), Some(2), None]
        );
        // most used: 3 (4 steps), 1 (3 steps), then 4 (2 steps); in order of first use
        let most = select_positions(&seq, 3, DecoderInput::MostUsed);
        assert_eq!(most, vec![Some(0), Some(3), Some(8)]);
        assert_eq!(
            select_positions(&seq, 3, DecoderInput::FirstRuns),
            vec![Some(0), Some(2), Some(3)]
        );
        assert_eq!(
            select_positions(&[], 2, DecoderInput::MostUsed),
            vec![None, None]
        );
    }

    #[test]
    fn run_length_counts_per_trajectory() {
        // [4 4 7] has 2 runs; [7 7 7 2 2 9 1] has 4: 10 steps / 6 runs
        let idx = [4, 4, 7, 7, 7, 7, 2, 2, 9, 1];
        assert!((mean_run_length(&idx, &[0, 3, 10]) - 10.0 / 6.0).abs() < 1e-12);
        assert_eq!(mean_run_length(&[], &[0]), 0.0);
    }
}
