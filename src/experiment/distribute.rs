//! An experiment spread over many machines: a *plan* of independent command lines, one per
//! unfinished cell, for an existing scheduler (a Slurm job array, GNU parallel over ssh, Ray),
//! and *collect*, which merges the rows those lines wrote into the results file.
//!
//! **A planned cell** runs `lcsd experiment run --only LEVEL:METHOD:SEED` with its own work
//! folder `WORK/LEVEL-METHOD-sSEED/` (demonstrations, run, evaluations) and its own results file
//! `WORK/LEVEL-METHOD-sSEED/results.jsonl`, so no two lines share a file: they can run in any
//! order, on any machine that sees the protocol, and a line that is stopped can be started again
//! (training resumes from its checkpoint, finished evaluations are reused). Each line makes its
//! level's demonstrations itself (bot demonstrations are fast and deterministic: the same level
//! seeds give the same files everywhere), at the price of one copy of the data per cell.
//!
//! **Collect** reads the results file of every cell folder it is given (or of a work folder
//! holding cell folders), checks every row before writing anything, and then copies each row's
//! small run files (`config.toml`, `metrics.jsonl`, `heldout.json` and each evaluation's
//! `summary.json`, as `SAMPLER.summary.json`) to the row's `run_dir` beside the results file
//! (`docs/experiment/runs/HASH12/LEVEL/METHOD/seedK/`, the committed layout) and appends the
//! rows. It refuses a row of another protocol hash (naming the file and the row), a row of a
//! cell that the results file (or another input) already holds with different contents, and a
//! row whose run files are missing. A row that is already there byte for byte is skipped, so
//! collecting the same folders twice changes nothing.

use super::common::{file_err, Result};
use super::protocol::{Cell, Plan};
use super::results::{append_row, read_results, Row};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The file every cell folder's rows go to.
pub const CELL_RESULTS: &str = "results.jsonl";

/// The small files of a run folder that collect copies (beside each evaluation's summary).
pub const RUN_FILES: [&str; 3] = ["config.toml", "metrics.jsonl", "heldout.json"];

/// How the plan's lines call lcsd.
#[derive(Clone, Debug)]
pub struct PlanOptions {
    /// The protocol file, as the lines name it.
    pub protocol: PathBuf,
    /// The folder that holds one folder per cell.
    pub work: PathBuf,
    /// The lcsd binary the lines run (`lcsd`: found on `PATH`).
    pub bin: String,
    /// Evaluation threads of each line (`--threads`); the line also sets `RAYON_NUM_THREADS` to
    /// it, so that training uses as many.
    pub threads: usize,
}

/// One line of a plan: a cell and the command that runs it.
#[derive(Clone, Debug, Serialize)]
pub struct PlannedCell {
    /// `LEVEL:METHOD:SEED`.
    pub cell: String,
    /// The environment the command needs beside the caller's (`RAYON_NUM_THREADS`).
    pub env: BTreeMap<String, String>,
    /// The command, one argument per entry.
    pub argv: Vec<String>,
    /// The same as one shell line (`env` first).
    pub shell: String,
    /// What it reads: the protocol file (and the text encoder the protocol names).
    pub inputs: Vec<String>,
    /// The cell's folder and its results file.
    pub out: String,
    pub results: String,
}

/// The folder name of a cell in a plan's work folder: `GoToSeq-lcsd-s2`.
pub fn cell_folder(cell: &Cell) -> String {
    format!(
        "{}-{}-s{}",
        cell.level.short_name(),
        cell.method_name(),
        cell.seed
    )
}

/// `s` quoted for a POSIX shell when it needs to be (`'...'`, with `'` written `'\''`).
pub fn shell_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_./:=,+@%".contains(&b));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// The lines that run `cells` of `plan` independently (see the module documentation).
pub fn plan_lines(plan: &Plan, cells: &[Cell], opts: &PlanOptions) -> Vec<PlannedCell> {
    let threads = opts.threads.max(1).to_string();
    cells
        .iter()
        .map(|c| {
            let dir = opts.work.join(cell_folder(c));
            let results = dir.join(CELL_RESULTS);
            let argv: Vec<String> = [
                opts.bin.as_str(),
                "experiment",
                "run",
                "--protocol",
                &opts.protocol.display().to_string(),
                "--only",
                &c.key(),
                "--out",
                &dir.display().to_string(),
                "--results",
                &results.display().to_string(),
                "--threads",
                &threads,
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            let env = BTreeMap::from([("RAYON_NUM_THREADS".to_string(), threads.clone())]);
            let mut shell: Vec<String> = env
                .iter()
                .map(|(k, v)| format!("{k}={}", shell_quote(v)))
                .collect();
            shell.extend(argv.iter().map(|a| shell_quote(a)));
            PlannedCell {
                cell: c.key(),
                env,
                shell: shell.join(" "),
                argv,
                inputs: vec![
                    opts.protocol.display().to_string(),
                    plan.protocol.encoder.clone(),
                ],
                out: dir.display().to_string(),
                results: results.display().to_string(),
            }
        })
        .collect()
}

/// What [`collect`] did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CollectReport {
    /// The results files read.
    pub sources: Vec<String>,
    /// The cells whose rows were appended (`LEVEL:METHOD:SEED`).
    pub added: Vec<String>,
    /// Rows already in the results file byte for byte (or repeated among the inputs).
    pub already: usize,
    /// Run files copied.
    pub files: usize,
    /// Problems that did not stop the merge (a partial last line in an input).
    pub warnings: Vec<String>,
}

/// The results files under `input`: the file itself, `input/results.jsonl`, or the
/// `results.jsonl` of each folder directly inside it (a plan's work folder), sorted.
fn results_files(input: &Path) -> Result<Vec<PathBuf>> {
    if input.is_file() {
        return Ok(vec![input.to_path_buf()]);
    }
    let own = input.join(CELL_RESULTS);
    if own.is_file() {
        return Ok(vec![own]);
    }
    let rd = std::fs::read_dir(input).map_err(|e| file_err(input, format!("reading: {e}")))?;
    let mut out = Vec::new();
    for e in rd {
        let e = e.map_err(|e| file_err(input, format!("reading: {e}")))?;
        let f = e.path().join(CELL_RESULTS);
        if f.is_file() {
            out.push(f);
        }
    }
    out.sort();
    if out.is_empty() {
        return Err(file_err(
            input,
            format!("no {CELL_RESULTS} in it or in a folder directly inside it (nothing to collect: did the plan's lines run?)"),
        ));
    }
    Ok(out)
}

/// The identity of a row's cell, for duplicates.
fn cell_id(r: &Row) -> (String, String, u64, String) {
    (
        r.level.short_name().to_string(),
        r.method.clone(),
        r.seed,
        r.protocol_hash.clone(),
    )
}

fn key(r: &Row) -> String {
    format!("{}:{}:{}", r.level.short_name(), r.method, r.seed)
}

/// A run folder's files to copy: (source, name under the destination).
fn run_files(run: &Path) -> Vec<(PathBuf, String)> {
    let mut out: Vec<(PathBuf, String)> = RUN_FILES
        .iter()
        .map(|f| (run.join(f), f.to_string()))
        .filter(|(p, _)| p.is_file())
        .collect();
    let eval = run.join("eval");
    if let Ok(rd) = std::fs::read_dir(&eval) {
        let mut evals: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        evals.sort();
        for d in evals {
            let s = d.join(crate::eval::SUMMARY_FILE);
            if let (true, Some(slug)) = (s.is_file(), d.file_name().and_then(|n| n.to_str())) {
                out.push((s, format!("{slug}.summary.json")));
            }
        }
    }
    out
}

/// Merges the rows under `inputs` into `results` (see the module documentation). With
/// `copy_to`, each row's run files are first copied to `copy_to/RUN_DIR` (the row's `run_dir`,
/// `runs/HASH12/LEVEL/METHOD/seedK`: with the results file's folder as `copy_to` that is the
/// committed layout, `docs/experiment/runs/...`). Nothing is written unless every row passes.
pub fn collect(
    plan: &Plan,
    inputs: &[PathBuf],
    results: &Path,
    copy_to: Option<&Path>,
) -> Result<CollectReport> {
    let mut report = CollectReport::default();
    if inputs.is_empty() {
        return Err(super::common::config_err(
            "collect: name at least one folder (a cell's folder or a plan's work folder)",
        ));
    }
    let existing = read_results(results)?;
    report.warnings.extend(existing.warnings);
    let mut held: BTreeMap<_, (String, Row)> = existing
        .rows
        .into_iter()
        .map(|r| (cell_id(&r), (results.display().to_string(), r)))
        .collect();
    // (row, folder its run_dir is relative to)
    let mut new: Vec<(Row, PathBuf)> = Vec::new();
    for input in inputs {
        for file in results_files(input)? {
            let res = read_results(&file)?;
            report.warnings.extend(res.warnings);
            if !res.legacy.is_empty() {
                return Err(file_err(
                    &file,
                    "holds rows of the first session's format (no protocol hash): they cannot be merged into a protocol's results",
                ));
            }
            let base = file.parent().unwrap_or(Path::new(".")).to_path_buf();
            for r in res.rows {
                if !plan.owns(&r) {
                    let want = if plan.levels.contains(&r.level) {
                        format!("this protocol's is {}", &plan.hash(r.level)[..12])
                    } else {
                        format!("{} is not a level of this protocol", r.level.short_name())
                    };
                    return Err(file_err(
                        &file,
                        format!(
                            "row {} has protocol hash {} ({}); {want} ({}): it was run under another protocol and is not merged",
                            key(&r),
                            &r.protocol_hash[..r.protocol_hash.len().min(12)],
                            r.protocol,
                            plan.source
                        ),
                    ));
                }
                match held.get(&cell_id(&r)) {
                    Some((_, old)) if *old == r => {
                        report.already += 1;
                        continue;
                    }
                    Some((src, _)) => {
                        return Err(file_err(
                            &file,
                            format!(
                                "row {} duplicates a different row of the same cell in {src}: remove one of them (rerunning a cell gives a new row)",
                                key(&r)
                            ),
                        ));
                    }
                    None => {}
                }
                if copy_to.is_some() {
                    if let Some(rd) = &r.run_dir {
                        let run = base.join(rd);
                        if !run.join(RUN_FILES[0]).is_file() {
                            return Err(file_err(
                                &run,
                                format!(
                                    "the run folder of row {} (from {}) has no {}: copy the whole cell folder, or collect without its run files",
                                    key(&r),
                                    file.display(),
                                    RUN_FILES[0]
                                ),
                            ));
                        }
                    }
                }
                held.insert(cell_id(&r), (file.display().to_string(), r.clone()));
                new.push((r, base.clone()));
            }
            report.sources.push(file.display().to_string());
        }
    }
    if let Some(root) = copy_to {
        for (r, base) in &new {
            let Some(rd) = &r.run_dir else { continue };
            let dest = root.join(rd);
            std::fs::create_dir_all(&dest)
                .map_err(|e| file_err(&dest, format!("creating: {e}")))?;
            for (src, name) in run_files(&base.join(rd)) {
                let bytes =
                    std::fs::read(&src).map_err(|e| file_err(&src, format!("reading: {e}")))?;
                crate::tmpfile::write_atomic(&dest.join(&name), &bytes)
                    .map_err(|e| file_err(&dest.join(&name), e))?;
                report.files += 1;
            }
        }
    }
    for (r, _) in &new {
        report.warnings.extend(append_row(results, r)?);
        report.added.push(key(r));
    }
    Ok(report)
}
