//! The `lcsd` command line: BabyAI tools (replay and write snapshot records), demonstration
//! generation, dataset summaries and benchmarks. Every subcommand prints what it did and exits
//! non-zero on failure with a message naming the file and the problem.

mod cli;
#[cfg(feature = "tui")]
mod tui;

use anyhow::Result;
use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "lcsd",
    version,
    about = "Language-conditioned skill discovery: BabyAI in Rust, demonstrations, training and exploration",
    long_about = None
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// BabyAI tools: replay snapshot records against our port, write records, list levels.
    Babyai {
        #[command(subcommand)]
        cmd: cli::babyai::BabyaiCmd,
    },
    /// Generate expert demonstrations with the BabyAI bot (all cores, deterministic per seed).
    Gen(cli::data::GenArgs),
    /// Datasets: summaries.
    Data {
        #[command(subcommand)]
        cmd: cli::data::DataCmd,
    },
    /// Train a method (lcsd, lang-diffusion, diffusion-lisa, ...) on a dataset.
    Train(cli::train::TrainArgs),
    /// Evaluate a checkpoint: rollouts on held-out level seeds (all cores, deterministic per
    /// seed), success rate with a 95% Wilson interval, codebook usage, the skill-word map and MI.
    Eval(cli::eval::EvalArgs),
    /// Skill statistics and language retrieval of a checkpoint on a dataset (no rollouts), or of
    /// a finished evaluation's episodes.
    Stats(cli::eval::StatsArgs),
    /// The paper's BabyAI table on our implementation: demonstrations, training runs over several
    /// seeds, evaluations, held-out retrieval and a Markdown table beside the paper's numbers.
    Experiment(cli::experiment::ExperimentArgs),
    /// The explorer: a terminal UI on a checkpoint and a dataset, or `--script FILE` to run its
    /// commands headless (`lcsd explore --script - <<< help` lists them).
    Explore(cli::explore::ExploreArgs),
    /// A CI gate on a checkpoint: codebook usage, reconstruction, retrieval and success against
    /// thresholds; one PASS/FAIL line per check, non-zero exit when any fails.
    Check(cli::explore::CheckArgs),
    /// The explorer in a desktop window (egui): the same session and commands as the terminal UI,
    /// with plots, the heatmap and scrubbers. Opens the bundled sample data by default.
    Gui(cli::gui::GuiArgs),
    /// Serve the web explorer (the GUI built for the browser by tools/build_web.sh) and the
    /// sample data on localhost.
    Serve(cli::serve::ServeArgs),
    /// The former main job: our BabyAI bot on MiniGrid's recorded showcase episodes and a summary
    /// of the bundled dataset.
    Showcase,
    /// PNG figures: training curves of runs, an evaluation's skill-word heatmap and codebook
    /// usage chart.
    Report {
        #[command(subcommand)]
        cmd: cli::report::ReportCmd,
    },
    /// Benchmarks, printed as JSON.
    Bench {
        #[command(subcommand)]
        cmd: cli::bench::BenchCmd,
    },
}

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`lcsd ... | head`) like other command-line tools, instead of
    // panicking on the failed write.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let res: Result<ExitCode> = match cli.cmd {
        Some(Cmd::Babyai { cmd }) => cli::babyai::run(cmd),
        Some(Cmd::Gen(a)) => cli::data::gen(a),
        Some(Cmd::Data { cmd }) => cli::data::run(cmd),
        Some(Cmd::Bench { cmd }) => cli::bench::run(cmd),
        Some(Cmd::Report { cmd }) => cli::report::run(cmd),
        Some(Cmd::Train(a)) => cli::train::run(a),
        Some(Cmd::Eval(a)) => cli::eval::eval(a),
        Some(Cmd::Stats(a)) => cli::eval::stats(a),
        Some(Cmd::Experiment(a)) => cli::experiment::run(a),
        Some(Cmd::Explore(a)) => cli::explore::explore(a),
        Some(Cmd::Check(a)) => cli::explore::check(a),
        Some(Cmd::Gui(a)) => cli::gui::run(a),
        Some(Cmd::Serve(a)) => cli::serve::run(a),
        Some(Cmd::Showcase) => showcase(),
        None => main_job(),
    };
    match res {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `lcsd` with no arguments: the explorer's terminal UI on the bundled sample data (checkpoint
/// `sample_data/ckpt-gotoseq`, dataset `sample_data/gotoseq-100`). Without a terminal it says how
/// to use the explorer headless and exits 0.
fn main_job() -> Result<ExitCode> {
    use std::io::IsTerminal;
    let sample = lcsd::sample_data::locate();
    let tty = std::io::stdout().is_terminal() && std::io::stdin().is_terminal();
    if !tty || cfg!(not(feature = "tui")) {
        println!("lcsd: the explorer needs a terminal; without one, use its headless forms.");
        println!("{}", cli::explore::headless_hint());
        if let Ok(lcsd::sample_data::SampleData {
            checkpoint: Some(c),
            dataset: Some(d),
            ..
        }) = &sample
        {
            println!(
                "on the bundled sample: lcsd check --checkpoint {} --data {}",
                c.display(),
                d.display()
            );
        }
        println!("`lcsd --help` lists every command; `lcsd showcase` runs the BabyAI showcase.");
        return Ok(ExitCode::SUCCESS);
    }
    let (pre, notes) = cli::explore::sample_preload(&sample);
    cli::explore::open_tui(pre, notes)
}

/// `lcsd showcase`: our BabyAI bot on MiniGrid's recorded showcase episodes
/// (`sample_data/snapshots`) and a summary of the bundled demonstration dataset.
fn showcase() -> Result<ExitCode> {
    let sample = lcsd::sample_data::locate().map_err(|e| anyhow::anyhow!(e.lines().join("\n")))?;
    let root = sample.dir.as_path();
    if sample.snapshots().is_none() || sample.dataset.is_none() {
        anyhow::bail!(
            "{}: the sample data folder has no snapshots/ or {}/ (set {}=DIR to choose another)",
            root.display(),
            lcsd::sample_data::DATASET,
            lcsd::sample_data::ENV
        );
    }
    let mut snaps: Vec<_> = std::fs::read_dir(root.join("snapshots"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().contains(".jsonl"))
        .collect();
    snaps.sort();
    println!(
        "== lcsd: our BabyAI bot on MiniGrid's recorded showcase episodes ({})",
        root.join("snapshots").display()
    );
    let code = cli::babyai::replay(&snaps, cli::babyai::Driver::Bot, false)?;
    println!();
    let dataset = root.join(lcsd::sample_data::DATASET);
    println!(
        "== the bundled demonstration dataset ({})",
        dataset.display()
    );
    cli::data::run(cli::data::DataCmd::Info {
        dir: dataset,
        json: false,
        no_verify: false,
    })?;
    println!();
    println!("next: `lcsd gen --level GoToSeq --episodes 10000 --out data/gotoseq` makes the paper's dataset; `lcsd --help` lists every command");
    Ok(code)
}
