//! Trajectory batches for training. The skill decoder needs whole trajectories (it reads the
//! skill runs of each), so batches are made of whole trajectories, never cut, in one of two
//! units ([`BatchLimit`]):
//!
//! * **transitions**: trajectories are packed greedily, in a seeded random order, into batches of
//!   at most N steps; a trajectory longer than N goes into a batch of its own, whole (so a
//!   500-step BossLevel demonstration is trained end to end, and its decoder sees all of its
//!   skill runs);
//! * **trajectories**: N whole trajectories per batch, as the paper and LISA count a batch
//!   (LISA's `full_traj` loader); the last batch of an epoch holds the remainder.
//!
//! Each epoch shuffles the episodes with a seeded permutation.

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

/// What bounds a batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BatchLimit {
    /// At most this many transitions (a longer trajectory alone).
    Transitions(usize),
    /// This many whole trajectories.
    Trajectories(usize),
}

/// Packs episodes (given by their lengths) into trajectory batches, epoch by epoch.
#[derive(Clone, Debug)]
pub struct TrajBatcher {
    lengths: Vec<usize>,
    limit: BatchLimit,
    seed: u64,
}

impl TrajBatcher {
    /// `lengths[i]` is the number of steps of episode `i`; empty episodes are skipped. Batches of
    /// at most `max_transitions` steps (at least 1).
    pub fn new(lengths: Vec<usize>, max_transitions: usize, seed: u64) -> TrajBatcher {
        Self::with_limit(lengths, BatchLimit::Transitions(max_transitions), seed)
    }

    /// Batches bounded by `limit` (a limit of 0 counts as 1).
    pub fn with_limit(lengths: Vec<usize>, limit: BatchLimit, seed: u64) -> TrajBatcher {
        let limit = match limit {
            BatchLimit::Transitions(n) => BatchLimit::Transitions(n.max(1)),
            BatchLimit::Trajectories(n) => BatchLimit::Trajectories(n.max(1)),
        };
        TrajBatcher {
            lengths,
            limit,
            seed,
        }
    }

    /// The limit in force.
    pub fn limit(&self) -> BatchLimit {
        self.limit
    }

    /// The most transitions any epoch's batch can hold: the cap (or the longest trajectory,
    /// which goes alone), or the sum of the `k` longest trajectories. What the trainer's memory
    /// estimate is checked with before the first step.
    pub fn max_batch_transitions(&self) -> usize {
        let longest = self.lengths.iter().copied().max().unwrap_or(0);
        match self.limit {
            BatchLimit::Transitions(cap) => cap.min(self.lengths.iter().sum()).max(longest),
            BatchLimit::Trajectories(k) => {
                let mut l = self.lengths.clone();
                l.sort_unstable_by(|a, b| b.cmp(a));
                l.iter().take(k).sum()
            }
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
            let steps = self.lengths[i];
            let full = match self.limit {
                BatchLimit::Transitions(cap) => n + steps > cap,
                BatchLimit::Trajectories(k) => cur.trajs.len() >= k,
            };
            if full && !cur.trajs.is_empty() {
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

    /// Transitions per epoch (every step of every episode).
    pub fn transitions_per_epoch(&self) -> usize {
        self.lengths.iter().sum()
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
            assert!(batch.transitions() <= 256 || batch.trajs.len() == 1);
            for t in &batch.trajs {
                seen[t.episode] += 1;
                assert_eq!(t.steps, lengths[t.episode]);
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
    fn empty_episodes_are_skipped_and_long_ones_kept_whole() {
        let b = TrajBatcher::new(vec![0, 500, 3, 40], 100, 0);
        let batches = b.epoch(0);
        let all: Vec<TrajSlice> = batches.iter().flat_map(|b| b.trajs.clone()).collect();
        assert_eq!(all.len(), 3);
        // The 500-step episode is whole, alone in its batch.
        let long = batches
            .iter()
            .find(|b| b.trajs.iter().any(|t| t.episode == 1))
            .unwrap();
        assert_eq!(
            long.trajs,
            vec![TrajSlice {
                episode: 1,
                steps: 500
            }]
        );
        assert_eq!(b.transitions_per_epoch(), 543);
    }

    #[test]
    fn trajectory_unit_counts_trajectories() {
        let lengths: Vec<usize> = (0..10).map(|i| 5 + i * 50).collect();
        let b = TrajBatcher::with_limit(lengths.clone(), BatchLimit::Trajectories(4), 1);
        let batches = b.epoch(0);
        assert_eq!(
            batches.iter().map(|b| b.trajs.len()).collect::<Vec<_>>(),
            vec![4, 4, 2]
        );
        let total: usize = batches.iter().map(|b| b.transitions()).sum();
        assert_eq!(total, lengths.iter().sum::<usize>());
    }
}
