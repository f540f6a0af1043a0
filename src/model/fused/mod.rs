//! The LCSD training step and inference as hand-fused CPU code over raw f32 buffers.
//!
//! Same mathematics as the candle path in [`Model`](super::Model) (the tests compare
//! losses and every gradient against candle's autograd), without a tape: each layer's forward
//! is one GEMM (the `gemm` crate that candle itself uses) plus one fused pass for bias + Mish
//! that also stores Mish's derivative, so the backward pass is a multiply; the backward is
//! written out layer by layer and computes only the gradients that are needed (none for the data
//! inputs, none for the state columns of the denoiser's context); the time embedding runs once
//! per distinct timestep of the batch, not once per row. Buffers come from a per-thread pool
//! that lives as long as the [`FusedTrainer`], so a step allocates (and page-faults) nothing
//! after the first.
//!
//! Two cores: the batch is split at a trajectory boundary into halves (the decoder needs whole
//! trajectories); each half runs forward and backward on its own thread (a persistent rayon
//! pool) into its own gradient buffer with the global loss normalisation; AdamW then sums the
//! two buffers inside its update (exactly the gradient of the whole batch) with the parameters
//! shared out between the same threads.
//!
//! Inference ([`FusedPolicy`]) works on a snapshot of the weights (owned copies), projects the
//! state and condition into the denoiser once per action and the timestep embedding once per
//! policy, so each denoising step is only the hidden-to-hidden products. On two threads each
//! layer's output features are split between them (each reads half of the weights for all the
//! rows).
//!
//! The kernels never see a [`Model`](super::Model): the model hands them a [`ParamSnapshot`]
//! (its configuration, noise schedule and weights by checkpoint name), and
//! [`Model::train_step`](super::Model::train_step) does the bookkeeping around the step.
//!
//! Files, each using only those before it: `snapshot` ([`ParamSnapshot`]) and `threads`
//! ([`default_threads`], the shared rayon pools) → `kernels` (GEMM on strided views, buffer
//! pool, linear layers, MLP forward/backward) → `flops` (the GEMMs a step makes, counted and
//! replayed alone: how close a step comes to the kernel's speed), `part` (forward and backward of one thread's
//! share of a batch) and `dt` (the Decision Transformer's forward, cross-entropy and backward over
//! one thread's windows) → `dt_infer` ([`FusedDt`], its inference) and `trainer` ([`FusedTrainer`]: the split, the threads, AdamW) and `infer`
//! ([`FusedPolicy`]); `tests` compares them all with the candle path. This file only declares
//! and re-exports.

pub(crate) mod dt;
mod dt_infer;
pub mod flops;
mod infer;
mod kernels;
mod part;
mod snapshot;
mod threads;
mod trainer;

#[cfg(test)]
mod tests;

pub use dt_infer::FusedDt;
pub use infer::FusedPolicy;
pub use kernels::GemmCall;
pub use snapshot::ParamSnapshot;
pub use threads::{default_threads, CandleThreads};
pub use trainer::{FusedGrads, FusedTrainer};
