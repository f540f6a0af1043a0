//! The `lcsd` command line: BabyAI tools (replay and write snapshot records), demonstration
//! generation, dataset summaries and benchmarks. Every subcommand prints what it did and exits
//! non-zero on failure with a message naming the file and the problem.

mod cli_babyai;
mod cli_bench;
mod cli_data;
mod cli_train;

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
        cmd: cli_babyai::BabyaiCmd,
    },
    /// Generate expert demonstrations with the BabyAI bot (all cores, deterministic per seed).
    Gen(cli_data::GenArgs),
    /// Datasets: summaries.
    Data {
        #[command(subcommand)]
        cmd: cli_data::DataCmd,
    },
    /// Train a method (lcsd, lang-diffusion, lisa, ...) on a dataset.
    Train(cli_train::TrainArgs),
    /// Benchmarks, printed as JSON.
    Bench {
        #[command(subcommand)]
        cmd: cli_bench::BenchCmd,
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
        Some(Cmd::Babyai { cmd }) => cli_babyai::run(cmd),
        Some(Cmd::Gen(a)) => cli_data::gen(a),
        Some(Cmd::Data { cmd }) => cli_data::run(cmd),
        Some(Cmd::Bench { cmd }) => cli_bench::run(cmd),
        Some(Cmd::Train(a)) => cli_train::run(a),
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

/// `lcsd` with no arguments: the main job on the bundled sample data. For now (the explorer UI is
/// not built yet) it checks the bundled showcase episodes against MiniGrid's recorded ones with
/// our bot and summarises the bundled demonstration dataset.
fn main_job() -> Result<ExitCode> {
    let root = std::path::Path::new("sample_data");
    if !root.join("snapshots").exists() {
        anyhow::bail!(
            "sample_data/ not found in {}: run `lcsd` from the repository root, or see `lcsd --help`",
            std::env::current_dir()?.display()
        );
    }
    let mut snaps: Vec<_> = std::fs::read_dir(root.join("snapshots"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().contains(".jsonl"))
        .collect();
    snaps.sort();
    println!(
        "== lcsd: our BabyAI bot on MiniGrid's recorded showcase episodes (sample_data/snapshots)"
    );
    let code = cli_babyai::replay(&snaps, cli_babyai::Driver::Bot, false)?;
    println!();
    println!("== the bundled demonstration dataset (sample_data/gotoseq-100)");
    cli_data::run(cli_data::DataCmd::Info {
        dir: root.join("gotoseq-100"),
        json: false,
        no_verify: false,
    })?;
    println!();
    println!("next: `lcsd gen --level GoToSeq --episodes 10000 --out data/gotoseq` makes the paper's dataset; `lcsd --help` lists every command");
    Ok(code)
}
