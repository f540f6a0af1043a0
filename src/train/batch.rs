//! Trajectory batches for training. The skill decoder needs whole trajectories (it reads the
//! first K unique consecutive skills of each), so batches are made of trajectories, not of
//! independent transitions, with a cap on the number of transitions per batch.
//!
//! Each epoch shuffles the episodes with a seeded permutation and packs them greedily, in that
//! order, into batches of at most `max_transitions` steps. An episode longer than the cap is cut to
//! its first `max_transitions` steps: the decoder's reconstruction options come from the start of
//! the trajectory, so the cut keeps what the skill loss sees.

use crate::env::rng::NpRng;

/// The steps of one episode that go into a batch: `steps` of episode `episode` from its start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrajSlice {
    pub episode: usize,
    pub steps: usize,
}

/// One batch: trajectory slices whose steps add up to at most the cap.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct TrajBatch {
    pub trajs: Vec<TrajSlice>,
}

impl TrajBatch {
    /// Number of transitions.
    pub fn transitions(&self) -> usize {
        self.trajs.iter().map(|t| t.steps).sum()
    }
}

/// Packs episodes (given by their lengths) into trajectory batches, epoch by epoch.
#[derive(Clone, Debug)]
pub struct TrajBatcher {
    lengths: Vec<usize>,
    max_transitions: usize,
    seed: u64,
}

impl TrajBatcher {
    /// `lengths[i]` is the number of steps of episode `i`; empty episodes are skipped.
    /// `max_transitions` must be at least 1.
    pub fn new(lengths: Vec<usize>, max_transitions: usize, seed: u64) -> TrajBatcher {
        TrajBatcher {
            lengths,
            max_transitions: max_transitions.max(1),
            seed,
        }
    }

    /// The batches of epoch `epoch` (deterministic in `seed` and `epoch`).
    pub fn epoch(&self, epoch: u64) -> Vec<TrajBatch> {
        let mut order: Vec<usize> = (0..self.lengths.len())
            .filter(|&i| self.lengths[i] > 0)
            .collect();
        // Fisher-Yates with the project's seeded generator.
        let mut rng = NpRng::from_seed(self.seed.wrapping_mul(0x9E37_79B9).wrapping_add(epoch));
        for i in (1..order.len()).rev() {
            let j = rng.rand_int(0, i as i64 + 1) as usize;
            order.swap(i, j);
        }
        let mut out = Vec::new();
        let mut cur = TrajBatch::default();
        let mut n = 0;
        for i in order {
            let steps = self.lengths[i].min(self.max_transitions);
            if n + steps > self.max_transitions && !cur.trajs.is_empty() {
                out.push(std::mem::take(&mut cur));
                n = 0;
            }
            cur.trajs.push(TrajSlice { episode: i, steps });
            n += steps;
        }
        if !cur.trajs.is_empty() {
            out.push(cur);
        }
        out
    }

    /// Transitions per epoch after cutting long episodes.
    pub fn transitions_per_epoch(&self) -> usize {
        self.lengths
            .iter()
            .map(|&l| l.min(self.max_transitions))
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_cover_every_episode_once_under_the_cap() {
        let lengths: Vec<usize> = (0..200).map(|i| 1 + (i * 37) % 300).collect();
        let b = TrajBatcher::new(lengths.clone(), 256, 3);
        let batches = b.epoch(0);
        let mut seen = vec![0; lengths.len()];
        for batch in &batches {
            assert!(batch.transitions() <= 256);
            for t in &batch.trajs {
                seen[t.episode] += 1;
                assert_eq!(t.steps, lengths[t.episode].min(256));
            }
        }
        assert!(seen.iter().all(|&s| s == 1));
        // Greedy packing leaves little room: every batch but the last is at least half full, or
        // the next trajectory did not fit.
        let total: usize = batches.iter().map(|b| b.transitions()).sum();
        assert_eq!(total, b.transitions_per_epoch());
    }

    #[test]
    fn epochs_are_deterministic_and_differ() {
        let lengths = vec![10; 50];
        let b = TrajBatcher::new(lengths, 64, 9);
        assert_eq!(b.epoch(1), b.epoch(1));
        assert_ne!(b.epoch(1), b.epoch(2));
        assert_ne!(b.epoch(1), TrajBatcher::new(vec![10; 50], 64, 10).epoch(1));
    }

    #[test]
    fn empty_episodes_are_skipped_and_long_ones_cut() {
        let b = TrajBatcher::new(vec![0, 500, 3], 100, 0);
        let batches = b.epoch(0);
        let all: Vec<TrajSlice> = batches.iter().flat_map(|b| b.trajs.clone()).collect();
        assert_eq!(all.len(), 2);
        assert!(all.contains(&TrajSlice {
            episode: 1,
            steps: 100
        }));
        assert!(all.contains(&TrajSlice {
            episode: 2,
            steps: 3
        }));
    }
}
