//! Rows and the results file: one JSON row per finished cell, read back tolerating a partial
//! last line and appended with one write and an fsync.

use super::common::{file_err, Result, DT_SLUG, RANDOM, ROW_FORMAT, ROW_VERSION};
use super::protocol::{Cell, Plan};
use super::v1;
use crate::env::babyai::Level;
use crate::eval::{CapResult, LisaCap};
use serde::{Deserialize, Serialize};
use std::io::{Read, Seek, Write};
use std::path::Path;

/// Training figures of a row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainFigures {
    /// Wall time of training, all sessions of a resumed run together.
    pub seconds: f64,
    /// Whether `seconds` is partly estimated from the metrics log (a resumed run).
    #[serde(default)]
    pub seconds_approximate: bool,
    /// Optimizer steps.
    pub iterations: u64,
    /// Transitions seen by the optimizer.
    pub transitions: u64,
    /// Whether `transitions` is estimated (mean logged batch × iterations) because the metrics
    /// log has no running total.
    #[serde(default)]
    pub transitions_estimated: bool,
    /// What ended training (`max_iterations`, `epochs`, `max_minutes`).
    pub stopped_by: String,
}

/// The evaluation figures of one sampler.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SamplerFigures {
    /// `ddpm-50`, `ddim-10`, or `random` for the floor.
    pub sampler: String,
    /// `DDPM-50`, `DDIM-10`, `uniformly random actions`.
    pub name: String,
    pub episodes: usize,
    pub seconds: f64,
    /// Success under the level's step limit, then LISA's cap.
    pub caps: Vec<CapResult>,
    pub mean_steps: f64,
    pub mean_return: f64,
    /// Codebook usage of the skills chosen during the evaluation (`None` without skills).
    pub codes_used: Option<usize>,
    pub perplexity: Option<f64>,
    pub collapsed: Option<bool>,
    /// Plug-in MI(code; instruction word) on the evaluation episodes, bits.
    pub mi_bits: Option<f64>,
}

impl SamplerFigures {
    /// The figures under cap `"level"` or `"lisa"`.
    pub fn cap(&self, cap: &str) -> Option<&CapResult> {
        self.caps.iter().find(|c| c.cap == cap)
    }
}

/// Figures on the held-out demonstrations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeldoutFigures {
    pub episodes: usize,
    /// Distinct instructions: the retrieval candidates.
    pub instructions: usize,
    /// Retrieval of the true instruction from the decoder's reconstruction (`None` without a
    /// decoder).
    pub retrieval_top1: Option<f64>,
    pub retrieval_top5: Option<f64>,
    /// What guessing gives: 1 / instructions and min(5, instructions) / instructions.
    pub chance_top1: f64,
    pub chance_top5: f64,
    pub recon_cosine: Option<f64>,
    /// Plug-in MI(code; instruction word) of the skills the encoder picks on the held-out
    /// demonstrations, bits.
    pub mi_bits: Option<f64>,
    pub codes_used: Option<usize>,
    pub perplexity: Option<f64>,
    pub collapsed: Option<bool>,
}

/// One finished cell: a line of the results file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub format: String,
    pub version: u32,
    /// The level, written as its short name (`GoToSeq`).
    #[serde(with = "crate::env::babyai::levels::level_short")]
    pub level: Level,
    /// Method preset name, or `random` for the floor.
    pub method: String,
    /// Training seed.
    pub seed: u64,
    /// The protocol's name.
    pub protocol: String,
    /// The protocol hash of the cell ([`Plan::hash`]).
    pub protocol_hash: String,
    /// `git rev-parse HEAD` where the cell ran, or `unknown`.
    pub commit: String,
    /// Whether tracked files differed from that commit (`None`: unknown).
    #[serde(default)]
    pub commit_dirty: Option<bool>,
    pub lcsd_version: String,
    /// When the row was written (UTC, RFC 3339) and as Unix seconds.
    pub timestamp: String,
    pub unix_s: u64,
    /// The run folder, relative to the work folder (`None` for the random floor).
    #[serde(default)]
    pub run_dir: Option<String>,
    /// Training (`None` for the random floor).
    pub train: Option<TrainFigures>,
    /// Wall time of the evaluations (all samplers).
    pub eval_seconds: f64,
    /// LISA's step cap of the level.
    pub lisa_cap: LisaCap,
    /// One entry per sampler, in protocol order.
    pub eval: Vec<SamplerFigures>,
    /// Held-out figures (`None`: no held-out set, or the random floor).
    pub heldout: Option<HeldoutFigures>,
    /// Mean run length of the selected skills in training, when the metrics log has
    /// `mean_run_length` (its last value).
    #[serde(default)]
    pub mean_run_length: Option<f64>,
}

impl Row {
    /// The figures of the sampler with slug `sampler`; the random floor's only entry for any.
    /// A Decision Transformer's one evaluation ([`DT_SLUG`]) is not any sampler's: see
    /// [`Row::first_sampler`].
    pub fn sampler(&self, sampler: &str) -> Option<&SamplerFigures> {
        if self.method == RANDOM {
            return self.eval.first();
        }
        self.eval.iter().find(|e| e.sampler == sampler)
    }

    /// The figures the table shows in the first sampler's columns (slug `first`): that
    /// sampler's, or the one evaluation of a row without samplers (the random floor, a
    /// Decision Transformer).
    pub fn first_sampler(&self, first: &str) -> Option<&SamplerFigures> {
        self.sampler(first)
            .or_else(|| self.eval.iter().find(|e| e.sampler == DT_SLUG))
    }

    pub(super) fn matches(&self, cell: &Cell, hash: &str) -> bool {
        self.level == cell.level
            && self.method == cell.method_name()
            && self.seed == cell.seed
            && self.protocol_hash == hash
    }
}

/// A results file read back.
#[derive(Clone, Debug, Default)]
pub struct Results {
    pub rows: Vec<Row>,
    /// Rows of the first session's format ([`v1::RunResult`]).
    pub legacy: Vec<v1::RunResult>,
    /// Problems that did not stop the reading (a partial last line).
    pub warnings: Vec<String>,
}

enum Parsed {
    Row(Box<Row>),
    Legacy(Box<v1::RunResult>),
}

fn parse_line(line: &str) -> std::result::Result<Parsed, String> {
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    if v.get("format").and_then(|f| f.as_str()) == Some(ROW_FORMAT) {
        let r: Row = serde_json::from_value(v).map_err(|e| format!("not a valid row: {e}"))?;
        if r.version != ROW_VERSION {
            return Err(format!(
                "row version {} (this build reads {ROW_VERSION})",
                r.version
            ));
        }
        Ok(Parsed::Row(Box::new(r)))
    } else {
        serde_json::from_value::<v1::RunResult>(v)
            .map(|r| Parsed::Legacy(Box::new(r)))
            .map_err(|e| format!("neither a row of format {ROW_FORMAT:?} nor a v1 row: {e}"))
    }
}

/// Reads a results file. A missing file is an empty one. Blank lines are skipped. A last line
/// without its newline that does not parse (an interrupted write) is left out with a warning;
/// any other bad line is an error `FILE:LINE: problem`.
///
/// The file is read one line at a time, each at most [`crate::limits::MAX_LINE_BYTES`]; a
/// longer line (a corrupt file, a device) is refused naming the file, the line and the limit.
pub fn read_results(path: &Path) -> Result<Results> {
    use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Results::default()),
        Err(e) => return Err(file_err(path, format!("reading: {e}"))),
    };
    let mut reader = std::io::BufReader::new(file);
    let mut buf = Vec::new();
    let mut out = Results::default();
    for no in 1.. {
        let newline = match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES)
            .map_err(|e| file_err(path, format!("reading: {e}")))?
        {
            LineRead::Eof => break,
            LineRead::Line { newline } => newline,
            LineRead::TooLong => {
                return Err(file_err(
                    path,
                    format!(
                        "line {no}: {}",
                        crate::limits::line_too_long("a results file")
                    ),
                ));
            }
        };
        let text = String::from_utf8_lossy(&buf);
        let line = text.strip_suffix('\r').unwrap_or(&text);
        if line.trim().is_empty() {
            continue;
        }
        match parse_line(line) {
            Ok(Parsed::Row(r)) => out.rows.push(*r),
            Ok(Parsed::Legacy(r)) => out.legacy.push(*r),
            Err(e) if !newline => out.warnings.push(format!(
                "{}:{no}: incomplete last line ignored (an interrupted write?): {e}; the next row appended removes it",
                path.display()
            )),
            Err(e) => {
                return Err(file_err(path, format!("line {no}: {e}")));
            }
        }
    }
    Ok(out)
}

/// Appends `row` to the results file as one line, with a single write and an fsync. A partial
/// last line left by an interrupted write is cut off first (the returned warnings say so); a
/// complete last line without its newline gets one.
pub fn append_row(path: &Path, row: &Row) -> Result<Vec<String>> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| file_err(dir, format!("creating: {e}")))?;
    }
    let mut warnings = Vec::new();
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| file_err(path, format!("opening: {e}")))?;
    // Only the last line is read: its last byte, and when that is not a newline, at most
    // MAX_LINE_BYTES before it.
    let reading = |e: std::io::Error| file_err(path, format!("reading: {e}"));
    let len = f.metadata().map_err(reading)?.len();
    let mut prefix = "";
    let mut last = [0u8];
    if len > 0 {
        f.seek(std::io::SeekFrom::Start(len - 1)).map_err(reading)?;
        f.read_exact(&mut last).map_err(reading)?;
    }
    if len > 0 && last[0] != b'\n' {
        let limit = crate::limits::MAX_LINE_BYTES as u64;
        let start = len.saturating_sub(limit + 1);
        let mut tail = Vec::with_capacity((len - start) as usize);
        f.seek(std::io::SeekFrom::Start(start)).map_err(reading)?;
        (&mut f)
            .take(len - start)
            .read_to_end(&mut tail)
            .map_err(reading)?;
        let cut = match tail.iter().rposition(|&b| b == b'\n') {
            Some(i) => start + i as u64 + 1,
            None if start == 0 => 0,
            None => {
                return Err(file_err(
                    path,
                    format!(
                        "the last line is longer than {limit} bytes (MAX_LINE_BYTES in lcsd::limits): not a results file, or a corrupt one"
                    ),
                ))
            }
        };
        let tail = String::from_utf8_lossy(&tail[(cut - start) as usize..]);
        if parse_line(tail.trim()).is_ok() {
            prefix = "\n";
        } else {
            f.set_len(cut)
                .map_err(|e| file_err(path, format!("cutting a partial last line: {e}")))?;
            warnings.push(format!(
                "{}: removed an incomplete last line of {} bytes (an interrupted write)",
                path.display(),
                len - cut
            ));
        }
    }
    let mut line = String::from(prefix);
    line.push_str(&serde_json::to_string(row).map_err(|e| file_err(path, e))?);
    line.push('\n');
    f.seek(std::io::SeekFrom::End(0))
        .map_err(|e| file_err(path, format!("seeking: {e}")))?;
    f.write_all(line.as_bytes())
        .map_err(|e| file_err(path, format!("appending: {e}")))?;
    f.sync_all()
        .map_err(|e| file_err(path, format!("syncing: {e}")))?;
    Ok(warnings)
}

impl Plan {
    /// Whether `row` belongs to this protocol (a level of it and that level's hash).
    pub fn owns(&self, row: &Row) -> bool {
        self.levels.contains(&row.level) && row.protocol_hash == self.hash(row.level)
    }
}
