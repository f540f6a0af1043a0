//! `lcsd experiment`: the paper's BabyAI comparison on our implementation (data, training runs,
//! evaluations, held-out retrieval, the Markdown table), resumable in one folder.

use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lcsd::experiment::{self, Event, ExperimentConfig};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct ExperimentArgs {
    /// Levels (comma-separated).
    #[arg(long, default_value = "GoToSeq", value_delimiter = ',')]
    levels: Vec<String>,
    /// Methods (comma-separated presets).
    #[arg(
        long,
        default_value = "lcsd,lang-diffusion,lisa,lisa-init",
        value_delimiter = ','
    )]
    methods: Vec<String>,
    /// Training seeds per method (0..N).
    #[arg(long, default_value_t = 3)]
    train_seeds: u64,
    /// Bot demonstrations per level (level seeds 0..N).
    #[arg(long, default_value_t = 10_000)]
    demos: u64,
    /// Optimizer steps per training run (the compute budget).
    #[arg(long, default_value_t = 3000)]
    iterations: u64,
    /// Cap on transitions per training batch.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Text encoder: builtin, bert:PATH, clip:PATH.
    #[arg(long, default_value = "builtin")]
    encoder: String,
    /// Evaluation episodes per run.
    #[arg(long, default_value_t = 100)]
    eval_episodes: usize,
    /// Evaluation seed S (level seeds 1e9 + S * 1e6 ..).
    #[arg(long, default_value_t = 0)]
    eval_seed: u64,
    /// Sampler for the evaluation: ddim:N or ddpm.
    #[arg(long, default_value = "ddim:10")]
    sampler: String,
    /// Held-out demonstrations per level for language retrieval (0 = none).
    #[arg(long, default_value_t = 200)]
    heldout: u64,
    /// Output folder (reused: finished parts are not redone).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: ExperimentArgs) -> Result<ExitCode> {
    let cfg = ExperimentConfig {
        levels: a.levels,
        methods: a.methods,
        train_seeds: a.train_seeds,
        demos: a.demos,
        iterations: a.iterations,
        batch_transitions: a.batch,
        encoder: a.encoder,
        eval_episodes: a.eval_episodes,
        eval_seed: a.eval_seed,
        sampler: a.sampler,
        heldout: a.heldout,
    };
    let pb = ProgressBar::new(1);
    pb.set_style(
        ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} {per_sec} ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let t0 = std::time::Instant::now();
    let results = experiment::run(&cfg, &a.out, &mut |e| match e {
        Event::Stage(s) => {
            pb.suspend(|| eprintln!("[{:>6.0} s] {s}", t0.elapsed().as_secs_f64()));
            pb.set_position(0);
        }
        Event::Train { done, total } => {
            pb.set_message("train");
            pb.set_length(total);
            pb.set_position(done);
        }
        Event::Eval { done, total } => {
            pb.set_message("eval");
            pb.set_length(total as u64);
            pb.set_position(done as u64);
        }
        Event::Done(r) => pb.suspend(|| {
            eprintln!(
                "[{:>6.0} s] {} {} seed {}: success {:.1} % [{:.1}, {:.1}]{}{}",
                t0.elapsed().as_secs_f64(),
                r.level,
                r.method,
                r.train_seed,
                100.0 * r.success_rate,
                100.0 * r.ci95[0],
                100.0 * r.ci95[1],
                r.codes_used
                    .map_or(String::new(), |c| format!(", {c} codes used")),
                r.retrieval_top1.map_or(String::new(), |t| format!(
                    ", retrieval top-1 {:.1} %",
                    100.0 * t
                ))
            )
        }),
    })?;
    pb.finish_and_clear();
    let table = std::fs::read_to_string(a.out.join("table.md"))?;
    println!("{table}");
    println!(
        "{} runs; results {}; table {}",
        results.len(),
        a.out.join("results.jsonl").display(),
        a.out.join("table.md").display()
    );
    Ok(ExitCode::SUCCESS)
}
