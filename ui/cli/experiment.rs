//! `lcsd experiment`: the paper's BabyAI comparison as a committed protocol and results file.
//! `run` trains and evaluates the cells that have no row yet and appends a row per finished
//! cell; `table` regenerates the Markdown tables (and the README's block) from the rows; `plan`
//! writes the unfinished cells as independent command lines for a scheduler and `collect`
//! merges the rows those lines wrote.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use lcsd::experiment::{
    self, v1, CellFilter, Event, Protocol, RunOptions, DEFAULT_PROTOCOL, DEFAULT_RESULTS,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    cmd: ExperimentCmd,
}

#[derive(Subcommand)]
enum ExperimentCmd {
    /// Run the cells (level, method, training seed) of a protocol that have no row in the
    /// results file yet; append one row per finished cell.
    #[command(
        after_help = "A cell is skipped when the results file has a row with its level, \
method, seed and protocol hash. An interrupted training run resumes from its checkpoint and \
finished evaluations are reused (both live in --out). Rows are appended one line at a time with \
an fsync, so the command can be stopped and rerun at any time."
    )]
    Run(RunArgs),
    /// Regenerate the Markdown tables from a results file (and the README's table block).
    #[command(
        after_help = "Rows whose protocol hash differs from the protocol's are counted in \
a note below the tables, never mixed in. A results file of the first session's format (rows \
without a protocol hash) is shown with that session's table when --protocol names its \
experiment.json. With --readme FILE the text between the lines \
`<!-- experiment-table:begin -->` and `<!-- experiment-table:end -->` is replaced."
    )]
    Table(TableArgs),
    /// Write every unfinished cell as an independent command line (for a Slurm job array, GNU
    /// parallel over ssh, Ray): each line trains and evaluates one cell in its own folder with
    /// its own results file.
    #[command(
        after_help = "Each line runs `lcsd experiment run --only LEVEL:METHOD:SEED` with --out \
WORK/LEVEL-METHOD-sSEED and --results WORK/LEVEL-METHOD-sSEED/results.jsonl, so lines share no \
file and run in any order on any machine that sees the protocol (and the text encoder it names: \
set LCSD_MINILM_DIR there). A stopped line can be started again: training resumes and finished \
evaluations are reused. Each line makes its own demonstrations (fast and deterministic). Then \
`lcsd experiment collect WORK` merges the rows. Lines starting with # are comments."
    )]
    Plan(PlanArgs),
    /// Merge the rows that a plan's lines (or any `experiment run --out DIR`) wrote into the
    /// results file, with their run files.
    #[command(
        after_help = "Each DIR is a cell's folder (holding results.jsonl), a folder whose \
folders are cells' folders (a plan's WORK), or a results file. Every row is checked before \
anything is written: a row of another protocol hash, or a second different row of a cell that \
the results file or another input already holds, is refused naming the file; a row already \
there byte for byte is skipped (collecting twice changes nothing). Each new row's small run \
files (config.toml, metrics.jsonl, heldout.json, SAMPLER.summary.json) are copied to its \
run_dir beside the results file (docs/experiment/runs/...), unless --no-run-files."
    )]
    Collect(CollectArgs),
}

#[derive(Args)]
struct PlanArgs {
    /// The protocol (TOML), as the lines will name it.
    #[arg(long, default_value = DEFAULT_PROTOCOL)]
    protocol: PathBuf,
    /// The results file whose rows say which cells are done.
    #[arg(long, default_value = DEFAULT_RESULTS)]
    results: PathBuf,
    /// The work folder the lines write their cell folders in (shared or per machine).
    #[arg(long, default_value = "out/experiment-plan")]
    work: PathBuf,
    /// The lcsd binary the lines run.
    #[arg(long, default_value = "lcsd")]
    bin: String,
    /// Threads of each line (evaluation threads and RAYON_NUM_THREADS for training).
    #[arg(long, default_value_t = 1, value_parser = lcsd::limits::parse_threads)]
    threads: usize,
    /// `lines` (shell lines with a commented header) or `jsonl` (one JSON object per cell: its
    /// argv, environment, inputs and outputs).
    #[arg(long, default_value = "lines", value_parser = ["lines", "jsonl"])]
    format: String,
    /// Write the plan to this file (atomically) instead of standard output.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    filter: FilterArgs,
}

/// Which cells `run` and `plan` take (all `None`: every cell of the protocol).
#[derive(Args)]
struct FilterArgs {
    /// Only these cells: LEVEL:METHOD:SEED, comma-separated (e.g. BossLevel:lcsd:0).
    #[arg(long, value_delimiter = ',')]
    only: Option<Vec<String>>,
    /// Only these levels (comma-separated).
    #[arg(long, value_delimiter = ',')]
    levels: Option<Vec<String>>,
    /// Only these methods (comma-separated; `random` for the floor).
    #[arg(long, value_delimiter = ',')]
    methods: Option<Vec<String>>,
    /// Only these training seeds (comma-separated).
    #[arg(long, value_delimiter = ',')]
    seeds: Option<Vec<u64>>,
}

impl From<FilterArgs> for CellFilter {
    fn from(a: FilterArgs) -> CellFilter {
        CellFilter {
            only: a.only,
            levels: a.levels,
            methods: a.methods,
            seeds: a.seeds,
        }
    }
}

#[derive(Args)]
struct CollectArgs {
    /// Cell folders, work folders of a plan, or results files.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// The protocol the rows must belong to (its hash).
    #[arg(long, default_value = DEFAULT_PROTOCOL)]
    protocol: PathBuf,
    /// The results file the rows are appended to.
    #[arg(long, default_value = DEFAULT_RESULTS)]
    results: PathBuf,
    /// Append the rows only; do not copy their run files.
    #[arg(long)]
    no_run_files: bool,
}

#[derive(Args)]
struct RunArgs {
    /// The protocol (TOML).
    #[arg(long, default_value = DEFAULT_PROTOCOL)]
    protocol: PathBuf,
    /// The results file rows are appended to.
    #[arg(long, default_value = DEFAULT_RESULTS)]
    results: PathBuf,
    /// Work folder for the demonstrations and the runs (not committed).
    #[arg(long, default_value = "out/experiment")]
    out: PathBuf,
    #[command(flatten)]
    filter: FilterArgs,
    /// Evaluation threads (0 = all cores).
    #[arg(long, default_value_t = 0, value_parser = lcsd::limits::parse_threads)]
    threads: usize,
    /// List the cells still to do, with a time guess from finished rows, and stop.
    #[arg(long)]
    dry_run: bool,
}

#[derive(Args)]
struct TableArgs {
    /// The results file.
    #[arg(long, default_value = DEFAULT_RESULTS)]
    results: PathBuf,
    /// The protocol (TOML; or a first-session experiment.json).
    #[arg(long, default_value = DEFAULT_PROTOCOL)]
    protocol: PathBuf,
    /// Replace the table block of this Markdown file (between the experiment-table markers).
    #[arg(long)]
    readme: Option<PathBuf>,
    /// Also write the tables to this file.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(a: ExperimentArgs) -> Result<ExitCode> {
    match a.cmd {
        ExperimentCmd::Run(r) => run_cells(r),
        ExperimentCmd::Table(t) => table(t),
        ExperimentCmd::Plan(p) => plan(p),
        ExperimentCmd::Collect(c) => collect(c),
    }
}

fn plan(a: PlanArgs) -> Result<ExitCode> {
    let plan = Protocol::load(&a.protocol)?;
    let selected = CellFilter::from(a.filter).select(&plan)?;
    let res = experiment::read_results(&a.results)?;
    for w in &res.warnings {
        eprintln!("warning: {w}");
    }
    let todo = experiment::pending(&plan, &selected, &res.rows);
    let opts = experiment::PlanOptions {
        protocol: a.protocol.clone(),
        work: a.work.clone(),
        bin: a.bin,
        threads: a.threads,
    };
    let lines = experiment::plan_lines(&plan, &todo, &opts);
    let mut text = String::new();
    if a.format == "jsonl" {
        for l in &lines {
            text.push_str(&serde_json::to_string(l)?);
            text.push('\n');
        }
    } else {
        let hashes: Vec<String> = plan
            .levels
            .iter()
            .map(|&l| format!("{} {}", l.short_name(), &plan.hash(l)[..12]))
            .collect();
        text.push_str(&format!(
            "# lcsd experiment plan: protocol {} ({}; {}), {} of {} selected cells without a row in {}\n",
            plan.protocol.name,
            a.protocol.display(),
            hashes.join(", "),
            todo.len(),
            selected.len(),
            a.results.display()
        ));
        text.push_str(&format!(
            "# one independent line per cell; afterwards: lcsd experiment collect {} --protocol {} --results {}\n",
            experiment::shell_quote(&a.work.display().to_string()),
            experiment::shell_quote(&a.protocol.display().to_string()),
            experiment::shell_quote(&a.results.display().to_string())
        ));
        if plan.protocol.encoder.contains("${") {
            text.push_str(&format!(
                "# the text encoder is {}: set the variables it names where the lines run\n",
                plan.protocol.encoder
            ));
        }
        for l in &lines {
            text.push_str(&l.shell);
            text.push('\n');
        }
    }
    match &a.out {
        Some(path) => {
            write_file(path, &text)?;
            eprintln!(
                "{} cells planned ({} of the selection done already): {}",
                lines.len(),
                selected.len() - todo.len(),
                path.display()
            );
        }
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}

fn collect(a: CollectArgs) -> Result<ExitCode> {
    let plan = Protocol::load(&a.protocol)?;
    let copy_to = if a.no_run_files {
        None
    } else {
        Some(
            a.results
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."))
                .to_path_buf(),
        )
    };
    let r = experiment::collect(&plan, &a.dirs, &a.results, copy_to.as_deref())?;
    for w in &r.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "{} rows appended to {} from {} results files ({} already there); {} run files copied{}",
        r.added.len(),
        a.results.display(),
        r.sources.len(),
        r.already,
        r.files,
        if r.added.is_empty() {
            String::new()
        } else {
            format!(": {}", r.added.join(", "))
        }
    );
    Ok(ExitCode::SUCCESS)
}

fn hms(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s / 60 % 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

fn run_cells(a: RunArgs) -> Result<ExitCode> {
    let plan = Protocol::load(&a.protocol)?;
    let opts = RunOptions {
        out: a.out.clone(),
        results: a.results.clone(),
        threads: a.threads,
        filter: a.filter.into(),
        dry_run: a.dry_run,
    };
    let pb = ProgressBar::new(1);
    pb.set_style(
        ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} {per_sec} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let t0 = std::time::Instant::now();
    let dry = a.dry_run;
    let report = experiment::run(&plan, &opts, &mut |e| match e {
        Event::Plan {
            todo,
            done,
            eta_s,
            unknown,
        } => pb.suspend(|| {
            eprintln!(
                "protocol {} ({}): {} cells selected, {done} done, {} to do{}",
                plan.protocol.name,
                a.protocol.display(),
                done + todo.len(),
                todo.len(),
                match (eta_s, unknown) {
                    (Some(s), 0) => format!(", about {} by finished rows", hms(s)),
                    (Some(s), u) => format!(
                        ", about {} by finished rows plus {u} cells with no guess",
                        hms(s)
                    ),
                    (None, _) if todo.is_empty() => String::new(),
                    (None, _) => ", no time guess yet (no finished row of these methods)".into(),
                }
            );
            if dry {
                let rows = experiment::read_results(&opts.results)
                    .map(|r| r.rows)
                    .unwrap_or_default();
                for c in todo {
                    let g = experiment::estimate_seconds(c, &rows);
                    println!(
                        "{}\t{}",
                        c.key(),
                        g.map_or("?".to_string(), |s| format!("~{}", hms(s)))
                    );
                }
            }
        }),
        Event::Stage {
            index,
            of,
            cell,
            stage,
            eta_s,
        } => {
            pb.suspend(|| {
                eprintln!(
                    "[{:>7}] cell {}/{of} {}: {stage}{}",
                    hms(t0.elapsed().as_secs_f64()),
                    index + 1,
                    cell.key(),
                    eta_s.map_or(String::new(), |s| format!(" (ETA of the rest ~{})", hms(s)))
                )
            });
            pb.set_position(0);
        }
        Event::Train { done, total } => {
            pb.set_message("train");
            pb.set_length(total);
            pb.set_position(done);
        }
        Event::Eval {
            sampler,
            done,
            total,
        } => {
            pb.set_message(format!("eval {sampler}"));
            pb.set_length(total as u64);
            pb.set_position(done as u64);
        }
        Event::Row(r) => pb.suspend(|| {
            let caps: Vec<String> = r
                .eval
                .iter()
                .map(|f| {
                    let c: Vec<String> = f
                        .caps
                        .iter()
                        .map(|c| {
                            format!(
                                "{} {:.1} % [{:.1}, {:.1}]",
                                c.cap,
                                100.0 * c.success_rate,
                                100.0 * c.ci95[0],
                                100.0 * c.ci95[1]
                            )
                        })
                        .collect();
                    format!("{}: {}", f.name, c.join(", "))
                })
                .collect();
            eprintln!(
                "[{:>7}] {}:{}:{} done ({} training, {} evaluation): {}",
                hms(t0.elapsed().as_secs_f64()),
                r.level,
                r.method,
                r.seed,
                r.train.as_ref().map_or("no".into(), |t| hms(t.seconds)),
                hms(r.eval_seconds),
                caps.join("; ")
            )
        }),
        Event::Warning(w) => pb.suspend(|| eprintln!("warning: {w}")),
    })?;
    pb.finish_and_clear();
    if !dry {
        println!(
            "{} rows appended to {} ({} cells of the selection were done already)",
            report.rows.len(),
            a.results.display(),
            report.skipped
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    // A temporary file beside it, removed again if the write fails.
    lcsd::tmpfile::write_atomic(path, text.as_bytes())?;
    Ok(())
}

fn table(a: TableArgs) -> Result<ExitCode> {
    let res = experiment::read_results(&a.results)?;
    for w in &res.warnings {
        eprintln!("warning: {w}");
    }
    let is_v1 = a.protocol.extension().is_some_and(|e| e == "json");
    let text = if is_v1 {
        let cfg: v1::ExperimentConfig = serde_json::from_str(
            &lcsd::limits::read_json_file_bounded(&a.protocol)
                .with_context(|| format!("reading {}", a.protocol.display()))?,
        )
        .with_context(|| {
            format!(
                "{}: not a first-session experiment.json",
                a.protocol.display()
            )
        })?;
        if !res.rows.is_empty() {
            eprintln!(
                "note: {} rows of the current format are not part of a first-session table",
                res.rows.len()
            );
        }
        v1::table(&cfg, &res.legacy)
    } else {
        let plan = Protocol::load(&a.protocol)?;
        experiment::table(&plan, &res.rows, res.legacy.len())
    };
    if res.rows.is_empty() && res.legacy.is_empty() && !a.results.exists() {
        eprintln!("note: {} does not exist yet: no rows", a.results.display());
    }
    print!("{text}");
    if let Some(out) = &a.out {
        write_file(out, &text)?;
        eprintln!("wrote {}", out.display());
    }
    if let Some(readme) = &a.readme {
        if is_v1 {
            bail!("--readme takes the table of a current protocol, not a first-session one");
        }
        experiment::update_readme(readme, &text)?;
        eprintln!("replaced the table block of {}", readme.display());
    }
    Ok(ExitCode::SUCCESS)
}
