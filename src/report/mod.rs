//! Report figures as PNG files: skill-word heatmaps, codebook usage charts and training curves
//! (SPEC.md §6), drawn with plotters on a bitmap with an embedded font (DejaVu Sans, so no system
//! fonts are needed and figures look the same everywhere).
//!
//! The inputs are plain data ([`Heatmap`], [`CodebookChart`], [`CurvePanel`]) so the evaluator,
//! the explorer session, the GUI and the `lcsd report` command all draw through the same
//! functions. [`run_curves`] turns run folders' `metrics.jsonl` logs into curve panels, and
//! [`input`] reads the stand-alone JSON matrix and count formats that `lcsd report --json` takes.
//!
//! Files are written atomically (a temporary file beside the target, then a rename). Bad input
//! (NaN, an empty or ragged matrix, an unwritable path) is an error naming what is wrong, never a
//! panic.
//!
//! ```no_run
//! use lcsd::report::{heatmap_png, Heatmap};
//! let h = Heatmap {
//!     title: "LCSD · GoToSeq · P(word | code)".into(),
//!     row_label: "skill code".into(),
//!     col_label: "instruction word".into(),
//!     rows: vec!["z0".into(), "z1".into()],
//!     cols: vec!["red".into(), "ball".into()],
//!     values: vec![vec![0.9, 0.1], vec![0.2, 0.8]],
//!     value_label: "P(word | code)".into(),
//! };
//! heatmap_png(std::path::Path::new("map.png"), &h)?;
//! # Ok::<(), lcsd::report::ReportError>(())
//! ```

mod codebook;
mod compare;
mod curves;
mod embedding;
mod glyphs;
mod heatmap;
pub mod input;
mod metrics;
mod render;
mod scatter;
pub mod snapshots;
mod title;

pub use codebook::{codebook_dimensions, codebook_png, codebook_png_bytes};
pub use compare::{comparable, compare_png, compare_png_bytes, CompareColumn, COMPARE_WORDS};
pub use curves::{curves_dimensions, curves_png, curves_png_bytes};
pub use embedding::{pca, EmbeddedCode, EmbeddedPoint, Embedding, Pca};
pub use heatmap::{heatmap_dimensions, heatmap_png, heatmap_png_bytes};
pub use input::{normalise_matrix, MatrixNorm};
pub use metrics::{curve_keys, run_curves, run_curves_of, run_label};
pub use scatter::{embedding_png, embedding_png_bytes};
pub use title::{short_level, FigureTitle};

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A matrix of values shown as coloured cells: skill codes by instruction words (SPEC.md §6's
/// skill-word correlation map), raw or normalised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heatmap {
    /// The figure's title; say method, level and normalisation. A `\n` starts a smaller subtitle line.
    pub title: String,
    /// What the rows are, e.g. "skill code".
    pub row_label: String,
    /// What the columns are, e.g. "instruction word".
    pub col_label: String,
    /// Row tick labels ("z0", "z1", ...).
    pub rows: Vec<String>,
    /// Column tick labels (the words).
    pub cols: Vec<String>,
    /// `values[row][col]`, finite.
    pub values: Vec<Vec<f64>>,
    /// The colour bar's label: "count", "P(word | code)" or "P(code | word)".
    pub value_label: String,
}

/// Per-code selection counts as a bar chart; codes never selected are marked dead.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CodebookChart {
    pub title: String,
    /// Selections of code `i` (bar `z{i}`).
    pub counts: Vec<u64>,
    /// `exp(H(z))` of the counts; computed from them when absent.
    #[serde(default)]
    pub perplexity: Option<f64>,
    /// The collapse verdict to print under the title, e.g. "healthy" or "collapsed".
    #[serde(default)]
    pub verdict: Option<String>,
}

/// One line: `(x, y)` points in x order (NaN points are skipped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    /// Legend entry; curves with the same name in different panels share a colour.
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// Error bars: `(low, high)` in y units, one per point, drawn as whiskers with the points
    /// marked (e.g. the Wilson 95% interval of an evaluated success rate). Empty: none. Its
    /// length must then equal `points`' (checked when drawing).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub intervals: Vec<(f64, f64)>,
}

/// One chart of a curves figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePanel {
    pub title: String,
    pub y_label: String,
    /// Logarithmic y axis (non-positive points are then skipped).
    pub log_y: bool,
    pub curves: Vec<Curve>,
    /// The x axis's label (default "iteration").
    #[serde(default)]
    pub x_label: Option<String>,
}

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    // The OS error is part of the message, not a separate `source` (a field of that name would
    // be one), so that an error chain printed whole (`{:#}`) says it once.
    #[error("cannot write {}: {err}", path.display())]
    Write { path: PathBuf, err: std::io::Error },
    #[error("cannot read {}: {err}", path.display())]
    Read { path: PathBuf, err: std::io::Error },
    #[error("{}: {msg}", path.display())]
    Parse { path: PathBuf, msg: String },
    /// The data cannot be drawn (NaN, empty, ragged, mismatched labels).
    #[error("{0}")]
    Invalid(String),
    #[error("drawing the figure failed: {0}")]
    Draw(String),
    #[error("encoding the PNG failed: {0}")]
    Encode(String),
}

#[cfg(test)]
mod tests;
