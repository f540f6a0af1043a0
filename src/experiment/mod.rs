//! The paper's BabyAI comparison (SPEC.md §5, Table 1) on our implementation, as an experiment
//! that outlives one sitting.
//!
//! **The protocol** ([`Protocol`], a TOML file such as `docs/experiment/protocol.toml`) says what
//! is trained and how it is evaluated: levels, methods with their number of training seeds (and
//! optionally the levels they run on), bot demonstrations per level, the text encoder, a base
//! training configuration (a [`TrainConfig`](crate::train::TrainConfig), inline as `[train]`
//! or in `train_file`; its `model.method` and `seed` are set per cell), evaluation episodes,
//! samplers and seed, and held-out demonstrations for language retrieval.
//!
//! **A cell** is (level, method, training seed). Its *protocol hash* ([`Plan::hash`]) is the
//! SHA-256 of a canonical JSON of everything that determines the cell's result except the
//! method and the seed: the resolved training configuration (method, seed and the logging
//! cadence blanked), demonstrations, encoder, held-out set and evaluation settings. Renaming
//! the protocol, adding levels, methods or seeds keeps the hash; changing a training field or
//! an evaluation setting changes it.
//!
//! **The results file** (`docs/experiment/results.jsonl` by default, committed) is the source
//! of truth: one [`Row`] per finished cell, appended with one write and an fsync. `run` skips
//! every cell that already has a row with its (level, method, seed, protocol hash), resumes an
//! unfinished training run from its checkpoint, and reuses finished evaluations. A crash can at
//! worst leave a partial last line: the reader ignores it with a warning and the next append
//! removes it. `table` regenerates the Markdown tables from the rows (rows of other protocols
//! are counted in a note, never mixed in) and can replace the block between
//! [`TABLE_BEGIN`] and [`TABLE_END`] in the README.
//!
//! The work folder (`--out`, not committed) holds the data and the runs:
//!
//! ```text
//! OUT/data/LEVEL-N/                           N training demonstrations, level seeds 0..N
//! OUT/data/LEVEL-heldout-H/                   H demonstrations from seed 500,000,000 (retrieval)
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/         training run (config.toml, metrics.jsonl, ckpt/)
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/train_done.json   written when training ended
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/eval/SAMPLER/     summary.json, episodes.jsonl
//! OUT/runs/HASH12/LEVEL/METHOD/seedK/heldout.json      retrieval and skills on held-out data
//! ```
//!
//! **Step caps.** Every evaluation reports success under the level's own step limit and under
//! LISA's cap, twice the longest demonstration of the level's training data (SPEC.md §9).
//!
//! The format of the first session's experiment (one folder, `experiment.json`, rows without a
//! protocol hash) is kept readable in [`v1`].
//!
//! The files, each importing only those listed before it: `common` (the fixed seeds and names,
//! [`ExperimentError`], bounded reads and atomic writes), `labels` (the paper's numbers, method
//! names), `protocol` ([`Protocol`], [`Plan`], [`Cell`], the hash), [`v1`], `results` ([`Row`],
//! the results file), `cells` ([`CellFilter`], [`pending`]), `table` (the Markdown tables) and
//! `run` ([`run()`]: data, training, evaluation and retrieval of each cell); `distribute`
//! ([`plan_lines`], [`collect`]: the cells as independent command lines for a scheduler over
//! many machines, and the merge of the rows they wrote).

mod cells;
mod common;
mod distribute;
mod labels;
mod protocol;
mod results;
mod run;
mod table;
#[cfg(test)]
mod tests;
pub mod v1;

pub use cells::{estimate_seconds, pending, CellFilter};
pub use common::{
    ExperimentError, DATA_SEED, DEFAULT_PROTOCOL, DEFAULT_RESULTS, DT_SLUG, HELDOUT_SEED, RANDOM,
    ROW_FORMAT, ROW_VERSION, TABLE_BEGIN, TABLE_END,
};
pub use distribute::{
    cell_folder, collect, plan_lines, shell_quote, CollectReport, PlanOptions, PlannedCell,
    CELL_RESULTS, RUN_FILES,
};
pub use labels::{mean_std, method_label, paper_success};
pub use protocol::{canonical_json, Cell, MethodPlan, Plan, Protocol};
pub use results::{
    append_row, read_results, HeldoutFigures, Results, Row, SamplerFigures, TrainFigures,
};
pub use run::{
    git_commit, metrics_digest, random_rollouts, rfc3339, run, Event, MetricsDigest, RunOptions,
    RunReport,
};
pub use table::{replace_between_markers, table, train_differences, update_readme};
