//! Benchmarks' one home: the workloads and timing harnesses behind `lcsd bench` (which prints
//! JSON) and the criterion benchmarks in `benches/` (`cargo bench --bench env`, `--bench model`),
//! which time the same workloads.
//!
//! - [`env`](mod@env): BabyAI throughput per level (resets, random steps, bot demonstrations), as rates
//!   summed over threads, beside MiniGrid 3.2.0's figures (`lcsd bench env`).
//! - [`model`]: ms per fused training step and per action (DDIM/DDPM) for the default BabyAI
//!   model and the issue-3 reference workload (`lcsd bench train`).
//! - [`dt`]: ms per training step and per action of the Decision-Transformer policy
//!   (`lcsd bench train --workload dt`).
//! - [`eval`](mod@eval): seconds per episode of real rollouts of a checkpoint at a chosen batch
//!   and thread count (`lcsd bench eval`).
//!
//! Every report carries `/proc/loadavg` before and after its timings; [`busy_note`] turns a busy
//! machine into a warning (`lcsd bench train|eval` print it, and refuse with `--require-quiet`).
//!
//! Kernel-level timings (GEMM shapes, matrix-vector products) stay beside the private kernels
//! they time, as ignored tests in `model/fused/kernels.rs`.

pub mod dt;
pub mod env;
pub mod eval;
pub mod model;

pub use env::{bench_level, EnvBench, EnvBenchConfig, Rate, MINIGRID_REFERENCE};

/// The 1-, 5- and 15-minute load averages (Linux; `None` elsewhere).
pub fn load_average() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = s.split_whitespace().map(|x| x.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// Whether the 1-minute load average `load1` says that other work shares the `cores`: more than
/// a quarter of them busy on average (at least 0.5), measured before the timings start (the
/// benchmark's own threads raise it afterwards). A busy machine's timings are not fit to compare
/// with a reference measured elsewhere or at another time: machines of this project's kind
/// already differ 2-3x per core when quiet.
pub fn is_busy(load1: f64, cores: usize) -> bool {
    load1 > (0.25 * cores as f64).max(0.5)
}

/// The warning `lcsd bench` prints (and `--require-quiet` refuses with) when the load average
/// before the timings says the machine is busy ([`is_busy`]); `None` when it is quiet or the
/// load average cannot be read (not Linux).
pub fn busy_note(before: Option<[f64; 3]>, cores: usize) -> Option<String> {
    let [l1, l5, _] = before?;
    is_busy(l1, cores).then(|| {
        format!(
            "the machine is busy: load average {l1:.2} (5 min: {l5:.2}) on {cores} cores before the timings; \
             these figures are not fit to compare with a reference run at another time \
             (stop the other work, or rerun alternating with the reference in one sitting)"
        )
    })
}

#[cfg(test)]
mod load_tests {
    use super::*;

    /// Issue 14 item 4: a quiet machine passes, one with other work is called busy, with the
    /// figures in the note; an unreadable load average gives no verdict.
    #[test]
    fn a_busy_machine_is_named_item4() {
        assert!(!is_busy(0.1, 2) && !is_busy(0.5, 2) && is_busy(0.6, 2));
        assert!(!is_busy(3.9, 16) && is_busy(4.1, 16));
        assert!(busy_note(Some([0.05, 0.2, 0.3]), 2).is_none());
        let n = busy_note(Some([4.31, 5.62, 5.0]), 2).expect("busy");
        assert!(
            n.contains("4.31") && n.contains("5.62") && n.contains("2 cores"),
            "{n}"
        );
        assert!(busy_note(None, 2).is_none());
    }
}
