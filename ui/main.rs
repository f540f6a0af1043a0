//! The `lcsd` command line: BabyAI tools (replay and write snapshot records), demonstration
//! generation, dataset summaries and benchmarks. Every subcommand prints what it did and exits
//! non-zero on failure with a message naming the file and the problem.

mod cli_babyai;
mod cli_bench;
mod cli_data;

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
    /// Benchmarks, printed as JSON.
    Bench {
        #[command(subcommand)]
        cmd: cli_bench::BenchCmd,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let res: Result<ExitCode> = match cli.cmd {
        Some(Cmd::Babyai { cmd }) => cli_babyai::run(cmd),
        Some(Cmd::Gen(a)) => cli_data::gen(a),
        Some(Cmd::Data { cmd }) => cli_data::run(cmd),
        Some(Cmd::Bench { cmd }) => cli_bench::run(cmd),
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

/// `lcsd` with no arguments: the main job on the bundled sample data.
fn main_job() -> Result<ExitCode> {
    let root = std::path::Path::new("sample_data");
    if !root.exists() {
        anyhow::bail!(
            "sample_data/ not found in {}: run `lcsd` from the repository root, or see `lcsd --help`",
            std::env::current_dir()?.display()
        );
    }
    let snaps: Vec<_> = std::fs::read_dir(root.join("snapshots"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().contains(".jsonl"))
        .collect();
    println!(
        "lcsd: replaying the bundled snapshot records in sample_data/snapshots ({} files)",
        snaps.len()
    );
    cli_babyai::replay(&snaps, cli_babyai::Driver::Bot, false)
}
