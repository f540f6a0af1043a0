//! `lcsd explore` (the terminal explorer, or a headless command script) and `lcsd check` (a CI
//! gate on a checkpoint's codebook, reconstruction, retrieval and success).

use anyhow::{Context, Result};
use clap::Args;
use lcsd::session::{check, quote, Session};
use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ExploreArgs {
    /// Run the commands of FILE (`-` for standard input) without a UI, one per line (`#` starts a
    /// comment line), printing each outcome; exits non-zero at the first failing command.
    #[arg(long, value_name = "FILE")]
    pub script: Option<String>,
    /// With --script: print one JSON object per command instead of text.
    #[arg(long, requires = "script")]
    pub json: bool,
    /// Load this checkpoint first (a run folder or its ckpt/).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Load this dataset first.
    #[arg(long)]
    pub data: Option<PathBuf>,
}

/// The commands that pre-load what the options name.
pub fn preload_lines(checkpoint: Option<&PathBuf>, data: Option<&PathBuf>) -> Vec<String> {
    let mut lines = Vec::new();
    if let Some(c) = checkpoint {
        lines.push(format!("load checkpoint {}", quote(&c.to_string_lossy())));
    }
    if let Some(d) = data {
        lines.push(format!("load data {}", quote(&d.to_string_lossy())));
    }
    lines
}

pub fn explore(a: ExploreArgs) -> Result<ExitCode> {
    let pre = preload_lines(a.checkpoint.as_ref(), a.data.as_ref());
    match &a.script {
        Some(script) => run_script(script, &pre, a.json),
        None => {
            if !std::io::stdout().is_terminal() || !std::io::stdin().is_terminal() {
                eprintln!("lcsd explore: no terminal for the explorer UI.");
                eprintln!("{}", headless_hint());
                return Ok(ExitCode::from(2));
            }
            open_tui(pre, Vec::new())
        }
    }
}

/// The commands that load the bundled sample data where [`lcsd::sample_data::locate`] found it,
/// and, when it found nothing (or only part), the lines the explorer shows in its log: where it
/// looked and how to load.
pub fn sample_preload(
    found: &Result<lcsd::sample_data::SampleData, lcsd::sample_data::NotFound>,
) -> (Vec<String>, Vec<String>) {
    match found {
        Ok(s) => {
            let pre = preload_lines(s.checkpoint.as_ref(), s.dataset.as_ref());
            let mut notes = Vec::new();
            if s.checkpoint.is_none() || s.dataset.is_none() {
                notes.push(format!(
                    "the sample data at {} is incomplete (no {}); `load checkpoint PATH` / `load data PATH`",
                    s.dir.display(),
                    if s.checkpoint.is_none() {
                        lcsd::sample_data::CHECKPOINT
                    } else {
                        lcsd::sample_data::DATASET
                    }
                ));
            }
            (pre, notes)
        }
        Err(nf) => (Vec::new(), nf.lines()),
    }
}

#[cfg(feature = "tui")]
pub fn open_tui(pre: Vec<String>, notes: Vec<String>) -> Result<ExitCode> {
    crate::tui::run(pre, notes)
}

#[cfg(not(feature = "tui"))]
pub fn open_tui(_pre: Vec<String>, _notes: Vec<String>) -> Result<ExitCode> {
    anyhow::bail!(
        "this lcsd was built without the terminal UI (feature `tui`); {}",
        headless_hint()
    )
}

/// How to use the explorer without a terminal.
pub fn headless_hint() -> String {
    [
        "Without a terminal, run the explorer's commands from a script:",
        "  lcsd explore --script FILE [--json] [--checkpoint C] [--data D]   (FILE `-` reads stdin)",
        "  e.g.  printf 'load checkpoint C\\nload data D\\nrun\\ncodebook\\nrecon\\n' | lcsd explore --script - --json",
        "or gate a checkpoint in CI:",
        "  lcsd check --checkpoint C [--data D] [--level L --episodes N] [--min-codes-used N] [--min-perplexity X] [--max-recon-mse X] [--min-retrieval-top1 X] [--min-success X]",
        "`lcsd explore --script - <<< help` lists the commands.",
    ]
    .join("\n")
}

/// Runs the script one line at a time: each command is read, run and printed before the next
/// line is read, so commands piped in from a program (`--script -`) run as they arrive. A line
/// longer than [`lcsd::limits::MAX_SCRIPT_LINE_BYTES`] is an error naming the line.
fn run_script(script: &str, pre: &[String], json: bool) -> Result<ExitCode> {
    let reader: Box<dyn BufRead> = if script == "-" {
        Box::new(std::io::stdin().lock())
    } else {
        let f =
            std::fs::File::open(script).with_context(|| format!("reading the script {script}"))?;
        Box::new(std::io::BufReader::new(f))
    };
    let lines = lcsd::limits::BoundedLines::new(
        reader,
        lcsd::limits::MAX_SCRIPT_LINE_BYTES,
        "MAX_SCRIPT_LINE_BYTES",
    );
    let mut session = Session::new();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let all = pre
        .iter()
        .map(|l| Ok((0usize, l.clone())))
        .chain(lines.map(|l| l.map(|l| (l.number, l.text.trim_end_matches('\r').to_string()))));
    for item in all {
        let (lineno, line) = match item {
            Ok(l) => l,
            Err(e) => {
                if json {
                    let v = serde_json::json!({
                        "command": null,
                        "ok": false,
                        "lines": [e.kind.to_string()],
                        "data": null,
                        "at": format!("{script}:{}", e.line),
                        "line": e.line,
                    });
                    writeln!(out, "{v}")?;
                }
                eprintln!("error: {script}:{}: {}", e.line, e.kind);
                return Ok(ExitCode::from(1));
            }
        };
        let line = line.as_str();
        if lcsd::session::is_comment(line) {
            continue;
        }
        let o = session.apply_line(line);
        // Where a failing command came from: its script line (0 = a pre-load option).
        let at = if lineno == 0 {
            "option".to_string()
        } else {
            format!("{script}:{lineno}")
        };
        if json {
            let mut v = o.to_json();
            if !o.is_ok() {
                if let Some(m) = v.as_object_mut() {
                    m.insert("at".into(), at.clone().into());
                    m.insert("line".into(), lineno.into());
                }
            }
            writeln!(out, "{v}")?;
        } else if o.is_ok() {
            writeln!(out, "> {}", o.command)?;
            for l in &o.lines {
                writeln!(out, "{l}")?;
            }
        } else {
            writeln!(out, "> {}", o.command)?;
        }
        out.flush()?;
        if !o.is_ok() {
            eprintln!("error: {at}: {}", o.lines.join("; "));
            return Ok(ExitCode::from(1));
        }
        if session.quit_requested() {
            break;
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct CheckArgs {
    /// The checkpoint to check (a run folder or its ckpt/).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// A dataset for the codebook, reconstruction and retrieval checks (default: the rollouts'
    /// skills for the codebook; reconstruction and retrieval are then skipped).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Level of the success rollouts (default: the checkpoint's training level).
    #[arg(long)]
    pub level: Option<String>,
    /// Rollouts for the success check (on level seeds outside the training seeds).
    #[arg(long, default_value_t = 20, value_parser = lcsd::limits::parse_episodes_usize)]
    pub episodes: usize,
    /// First level seed of the rollouts.
    #[arg(long, default_value_t = lcsd::data::DEFAULT_EVAL_SEED_START)]
    pub first_seed: u64,
    /// Fail unless at least N codes are used.
    #[arg(long, value_name = "N")]
    pub min_codes_used: Option<usize>,
    /// Fail unless the code perplexity exp(H(z)) is at least X.
    #[arg(long, value_name = "X")]
    pub min_perplexity: Option<f64>,
    /// Fail if the reconstruction MSE to the instruction embeddings exceeds X.
    #[arg(long, value_name = "X")]
    pub max_recon_mse: Option<f64>,
    /// Fail unless the top-1 retrieval accuracy of reconstructions is at least X (0..1).
    #[arg(long, value_name = "X", value_parser = parse_fraction)]
    pub min_retrieval_top1: Option<f64>,
    /// Fail unless the success rate of the rollouts is at least X (0..1); see --success-bound.
    #[arg(long, value_name = "X", value_parser = parse_fraction)]
    pub min_success: Option<f64>,
    /// Which figure must clear --min-success: `lower`, the 95% Wilson lower bound (a pass means
    /// the policy is very likely that good), or `point`, the success rate itself.
    #[arg(long, value_name = "lower|point", default_value = "lower")]
    pub success_bound: check::SuccessBound,
    /// Print one JSON object (with `passed` and `failures`) instead of text lines.
    #[arg(long)]
    pub json: bool,
    /// Also write the checks as a JUnit XML report to FILE (for CI systems).
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
}

/// A fraction from 0 to 1 (a usage error otherwise, before any work).
fn parse_fraction(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{v} is not a fraction: give a value from 0 to 1 (0.3 means 30%)"
        ))
    }
}

/// Rollout progress on stderr: a bar on a terminal, otherwise a line per tenth (CI logs).
fn check_progress() -> impl FnMut(usize, usize) {
    let tty = std::io::stderr().is_terminal();
    let mut last_tenth = usize::MAX;
    move |done: usize, total: usize| {
        if total == 0 {
            return;
        }
        if tty {
            eprint!("\rcheck: rollouts {done}/{total} episodes");
            if done == total {
                eprint!("\r\x1b[K");
            }
        } else {
            let tenth = done * 10 / total;
            if tenth != last_tenth {
                last_tenth = tenth;
                eprintln!("check: rollouts {done}/{total} episodes");
            }
        }
        let _ = std::io::stderr().flush();
    }
}

pub fn check(a: CheckArgs) -> Result<ExitCode> {
    let opts = check::CheckOptions {
        checkpoint: a.checkpoint,
        data: a.data,
        level: a.level,
        episodes: a.episodes,
        first_seed: a.first_seed,
        min_codes_used: a.min_codes_used,
        min_perplexity: a.min_perplexity,
        max_recon_mse: a.max_recon_mse,
        min_retrieval_top1: a.min_retrieval_top1,
        min_success: a.min_success,
        success_bound: a.success_bound,
    };
    if let Some(j) = &a.junit {
        lcsd::tmpfile::check_writable_file(j).map_err(|e| anyhow::anyhow!("--junit: {e}"))?;
    }
    let report = check::run_with_progress(&opts, &mut check_progress()).map_err(|e| match e {
        check::CheckError::Usage(m) => anyhow::anyhow!("{m} (see `lcsd check --help`)"),
        check::CheckError::Failed(m) => anyhow::anyhow!(m),
    })?;
    if let Some(j) = &a.junit {
        lcsd::tmpfile::write_atomic(j, report.junit().as_bytes())
            .map_err(|e| anyhow::anyhow!("--junit: {e}"))?;
    }
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        for line in report.lines() {
            println!("{line}");
        }
    }
    Ok(if report.passed() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
