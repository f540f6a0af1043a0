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
//! Kernel-level timings (GEMM shapes, matrix-vector products) stay beside the private kernels
//! they time, as ignored tests in `model/fused/kernels.rs`.

pub mod dt;
pub mod env;
pub mod eval;
pub mod model;

pub use env::{bench_level, EnvBench, EnvBenchConfig, Rate, MINIGRID_REFERENCE};
