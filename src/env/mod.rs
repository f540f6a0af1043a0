//! Environments: the MiniGrid core (`grid`), BabyAI language, levels and expert bot (`babyai`), and a
//! NumPy-compatible random number generator (`rng`) so that level generation follows MiniGrid's draws.

pub mod babyai;
pub mod grid;
pub mod rng;
