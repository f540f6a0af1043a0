//! `lcsd gen` (expert demonstrations) and `lcsd data info` (dataset summaries).

use anyhow::Result;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use lcsd::data::{write_bot_dataset, Dataset, DatasetInfo, GenConfig};
use lcsd::env::babyai::Level;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct GenArgs {
    /// Level name (`GoToSeq` or `BabyAI-GoToSeq-v0`; see `lcsd babyai levels`).
    #[arg(long, value_parser = super::level_arg)]
    pub level: Level,
    /// Number of level seeds to run: seeds SEED .. SEED+EPISODES.
    #[arg(long, default_value_t = 1000, value_parser = lcsd::limits::parse_episodes)]
    pub episodes: u64,
    /// First level seed (training seeds must lie outside the evaluation range [1e9, 2e9)).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output dataset directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (0 = all cores). The dataset is the same for any thread count.
    #[arg(long, default_value_t = 0, value_parser = lcsd::limits::parse_threads)]
    pub threads: usize,
    /// Replace an existing dataset in OUT.
    #[arg(long)]
    pub overwrite: bool,
}

#[derive(Subcommand)]
pub enum DataCmd {
    /// Summarise a dataset: episodes, steps, lengths, instruction templates, actions.
    Info {
        /// Dataset directory.
        dir: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Skip the SHA-256 check of the data file.
        #[arg(long)]
        no_verify: bool,
    },
}

pub fn gen(a: GenArgs) -> Result<ExitCode> {
    let level = a.level;
    if a.out.join(lcsd::data::MANIFEST_FILE).exists() && !a.overwrite {
        anyhow::bail!(
            "{} already holds a dataset; pass --overwrite to replace it",
            a.out.display()
        );
    }
    let cfg = GenConfig {
        level,
        episodes: a.episodes,
        seed: a.seed,
        threads: a.threads,
    };
    // Refused before anything is generated: --seed + --episodes past u64::MAX.
    let end = cfg.seed_end()?;
    let threads = if a.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        a.threads
    };
    eprintln!(
        "generating {} bot demonstrations of {} (seeds {}..{}) on {threads} thread(s)",
        a.episodes,
        level.gym_id(),
        a.seed,
        end
    );
    let pb = ProgressBar::new(a.episodes);
    pb.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} demos  {rate}  elapsed {elapsed_precise}  ETA {eta_precise}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .with_key(
            "rate",
            |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.0} demos/s", s.per_sec());
            },
        ),
    );
    let out = write_bot_dataset(&cfg, &a.out, a.overwrite, &|| pb.inc(1))?;
    pb.finish_and_clear();
    let gen_s = out.generation_seconds;
    println!(
        "wrote {} episodes ({} steps) to {} in {:.1} s + {:.1} s writing: {:.1} demos/s, {:.0} env steps/s",
        out.episodes,
        out.steps,
        out.written.dir.display(),
        gen_s,
        out.writing_seconds,
        out.episodes as f64 / gen_s,
        out.steps as f64 / gen_s
    );
    if !out.failed.is_empty() {
        eprintln!(
            "{} seed(s) failed and were left out (see manifest extra.failed_seeds); first: seed {}: {}",
            out.failed.len(),
            out.failed[0].seed,
            out.failed[0].reason
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run(cmd: DataCmd) -> Result<ExitCode> {
    match cmd {
        DataCmd::Info {
            dir,
            json,
            no_verify,
        } => {
            let ds = Dataset::open_with(&dir, !no_verify)?;
            let info = DatasetInfo::compute(&ds);
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{info}");
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
