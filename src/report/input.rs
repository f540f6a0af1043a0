//! Stand-alone inputs for `lcsd report heatmap --json` and `lcsd report codebook --json`, so the
//! figures can be made from any tool's numbers, and the normalisations of a count matrix.
//!
//! A **matrix file** (heatmap input) is one JSON object:
//! ```json
//! {
//!   "title": "LISA · GoToSeq",            // optional
//!   "rows": ["z0", "z1"],                 // optional: "z0".."z{R-1}"
//!   "cols": ["red", "ball"],              // required: one label per column
//!   "values": [[3, 0], [1, 5]],           // required: values[row][col], finite
//!   "row_label": "skill code",            // optional (this default)
//!   "col_label": "instruction word",      // optional (this default)
//!   "value_label": "count"                // optional (this default)
//! }
//! ```
//! A **counts file** (codebook input) is `{"counts": [12, 0, 40], "title": "...", "perplexity":
//! 1.9, "verdict": "collapsed"}` with all but `counts` optional; a matrix file is accepted too,
//! its row sums being the per-code counts.

use super::{CodebookChart, Heatmap, ReportError};
use serde::Deserialize;
use std::path::Path;

/// How a count matrix (rows = codes, columns = words) is normalised for display.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MatrixNorm {
    /// The counts themselves.
    Raw,
    /// Each row divided by its sum: P(word | code).
    PerRow,
    /// Each column divided by its sum: P(code | word).
    PerCol,
    /// P(col | row) / P(col), [`crate::eval::pmi::lift`].
    Lift,
    /// log₂ of the lift in bits, [`crate::eval::pmi::pmi_bits`].
    Pmi,
}

impl MatrixNorm {
    /// The colour-bar label for a code-by-word matrix in this normalisation.
    pub fn value_label(self) -> &'static str {
        match self {
            MatrixNorm::Raw => "count",
            MatrixNorm::PerRow => "P(word | code)",
            MatrixNorm::PerCol => "P(code | word)",
            MatrixNorm::Lift => "lift = P(word | code) / P(word)",
            MatrixNorm::Pmi => "PMI(code; word), bits",
        }
    }

    /// A phrase for titles.
    pub fn describe(self) -> &'static str {
        match self {
            MatrixNorm::Raw => "raw counts",
            MatrixNorm::PerRow => "normalised per code",
            MatrixNorm::PerCol => "normalised per word",
            MatrixNorm::Lift => "lift over the word's overall frequency",
            MatrixNorm::Pmi => "pointwise mutual information",
        }
    }
}

/// `values` normalised as `norm` says; a row or column summing to zero stays zero (at chance
/// for lift and PMI).
pub fn normalise_matrix(values: &[Vec<f64>], norm: MatrixNorm) -> Vec<Vec<f64>> {
    match norm {
        MatrixNorm::Raw => values.to_vec(),
        MatrixNorm::Lift => crate::eval::pmi::lift(values),
        MatrixNorm::Pmi => crate::eval::pmi::pmi_bits(values),
        MatrixNorm::PerRow => values
            .iter()
            .map(|r| {
                let s: f64 = r.iter().sum();
                r.iter()
                    .map(|v| if s > 0.0 { v / s } else { 0.0 })
                    .collect()
            })
            .collect(),
        MatrixNorm::PerCol => {
            let nc = values.iter().map(Vec::len).max().unwrap_or(0);
            let sums: Vec<f64> = (0..nc)
                .map(|j| values.iter().filter_map(|r| r.get(j)).sum())
                .collect();
            values
                .iter()
                .map(|r| {
                    r.iter()
                        .enumerate()
                        .map(|(j, v)| if sums[j] > 0.0 { v / sums[j] } else { 0.0 })
                        .collect()
                })
                .collect()
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MatrixFile {
    #[serde(default)]
    title: Option<String>,
    #[serde(default)]
    rows: Option<Vec<String>>,
    cols: Vec<String>,
    values: Vec<Vec<f64>>,
    #[serde(default)]
    row_label: Option<String>,
    #[serde(default)]
    col_label: Option<String>,
    #[serde(default)]
    value_label: Option<String>,
}

fn read(path: &Path) -> Result<String, ReportError> {
    crate::limits::read_json_file_bounded(path).map_err(|err| ReportError::Read {
        path: path.to_path_buf(),
        err,
    })
}

fn parse_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Parse {
        path: path.to_path_buf(),
        msg: format!("{e} (see `lcsd report heatmap --help` for the JSON formats)"),
    }
}

/// Reads a matrix file as a [`Heatmap`] of its values as given (not yet normalised).
pub fn read_matrix_json(path: &Path) -> Result<Heatmap, ReportError> {
    let m: MatrixFile = serde_json::from_str(&read(path)?).map_err(|e| parse_err(path, e))?;
    let rows = m
        .rows
        .unwrap_or_else(|| (0..m.values.len()).map(|i| format!("z{i}")).collect());
    check_matrix_shape(path, "rows", &rows, &m.cols, &m.values)?;
    Ok(Heatmap {
        title: m.title.unwrap_or_default(),
        row_label: m.row_label.unwrap_or_else(|| "skill code".into()),
        col_label: m.col_label.unwrap_or_else(|| "instruction word".into()),
        rows,
        cols: m.cols,
        values: m.values,
        value_label: m.value_label.unwrap_or_else(|| "count".into()),
    })
}

/// Checks that `values` is a `rows.len()` by `cols.len()` matrix of finite numbers; `what` names
/// the row labels' field in the message.
fn check_matrix_shape(
    path: &Path,
    what: &str,
    rows: &[String],
    cols: &[String],
    values: &[Vec<f64>],
) -> Result<(), ReportError> {
    if rows.len() != values.len() {
        return Err(parse_err(
            path,
            format!(
                "\"{what}\" has {} labels but \"values\" has {} rows",
                rows.len(),
                values.len()
            ),
        ));
    }
    for (i, r) in values.iter().enumerate() {
        if r.len() != cols.len() {
            return Err(parse_err(
                path,
                format!(
                    "\"values\" row {i} has {} values for {} column labels (\"cols\")",
                    r.len(),
                    cols.len()
                ),
            ));
        }
        if let Some(j) = r.iter().position(|v| !v.is_finite()) {
            return Err(parse_err(
                path,
                format!("\"values\"[{i}][{j}] is not a finite number"),
            ));
        }
    }
    Ok(())
}

#[derive(Deserialize)]
struct CountsFile {
    #[serde(default)]
    title: Option<String>,
    counts: Vec<u64>,
    #[serde(default)]
    perplexity: Option<f64>,
    #[serde(default)]
    verdict: Option<String>,
}

/// Reads a counts file (or a matrix file, summing its rows) as a [`CodebookChart`].
pub fn read_counts_json(path: &Path) -> Result<CodebookChart, ReportError> {
    let s = read(path)?;
    let v: serde_json::Value = serde_json::from_str(&s).map_err(|e| parse_err(path, e))?;
    if v.get("counts").is_some() {
        let c: CountsFile = serde_json::from_value(v).map_err(|e| parse_err(path, e))?;
        return Ok(CodebookChart {
            title: c.title.unwrap_or_default(),
            counts: c.counts,
            perplexity: c.perplexity,
            verdict: c.verdict,
        });
    }
    if v.get("values").is_some() {
        let m = read_matrix_json(path)?;
        let mut counts = vec![];
        for (i, r) in m.values.iter().enumerate() {
            let s: f64 = r.iter().sum();
            if !s.is_finite() || s < 0.0 || s.fract() != 0.0 {
                return Err(parse_err(
                    path,
                    format!("row {i} sums to {s}, not a whole number of selections"),
                ));
            }
            counts.push(s as u64);
        }
        return Ok(CodebookChart {
            title: m.title,
            counts,
            perplexity: None,
            verdict: None,
        });
    }
    Err(parse_err(
        path,
        "expected an object with \"counts\" (or a matrix with \"values\")",
    ))
}
