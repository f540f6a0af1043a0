//! `lcsd train`: train a method on a dataset into a run folder.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lcsd::model::Method;
use lcsd::train::{train, TrainConfig, TrainOptions};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Args)]
pub struct TrainArgs {
    /// Dataset directory (from `lcsd gen`).
    #[arg(long)]
    pub data: PathBuf,
    /// Method preset: lcsd, lang-diffusion, lisa, lisa-init, lcsd-no-reinit, lcsd-no-decoder.
    #[arg(long, default_value = "lcsd")]
    pub method: String,
    /// TOML configuration (keys of `TrainConfig`; `[model]` for the model's). Command-line
    /// options override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run folder (config.toml, metrics.jsonl, ckpt/).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Seed of every random choice.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Epochs over the dataset.
    #[arg(long)]
    pub epochs: Option<u64>,
    /// Stop after this many optimizer steps.
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Stop after this many minutes.
    #[arg(long)]
    pub minutes: Option<f64>,
    /// Text encoder: builtin, builtin:DIM, bert:PATH, clip:PATH.
    #[arg(long)]
    pub encoder: Option<String>,
    /// Cap on transitions per batch.
    #[arg(long)]
    pub batch: Option<usize>,
}

pub fn run(a: TrainArgs) -> Result<ExitCode> {
    let method: Method = a
        .method
        .parse()
        .map_err(|e| anyhow::anyhow!("--method: {e}"))?;
    let mut cfg = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let mut c = TrainConfig::from_toml(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            c.model.method = method;
            c
        }
        None => TrainConfig::babyai(method),
    };
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(e) = a.epochs {
        cfg.epochs = e;
    }
    if a.iterations.is_some() {
        cfg.max_iterations = a.iterations;
    }
    if a.minutes.is_some() {
        cfg.max_minutes = a.minutes;
    }
    if let Some(e) = a.encoder {
        cfg.text_encoder = e;
    }
    if let Some(b) = a.batch {
        cfg.batch_transitions = b;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    eprintln!(
        "training {} on {} into {} (seed {}, batch <= {} transitions, text encoder {})",
        cfg.model.method.name(),
        a.data.display(),
        a.out.display(),
        cfg.seed,
        cfg.batch_transitions,
        cfg.text_encoder
    );
    let pb = ProgressBar::new(0);
    pb.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} it  {per_sec}  ETA {eta}  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let opts = TrainOptions {
        data: a.data,
        out: a.out.clone(),
        config: cfg,
        resume: a.resume,
    };
    let summary = train(&opts, &mut |p| {
        if pb.length() != Some(p.total_iterations) {
            pb.set_length(p.total_iterations);
        }
        pb.set_position(p.iteration);
        pb.set_message(format!(
            "ep {} loss {:.4} ddpm {:.4} recon {:.4} codes {}",
            p.epoch, p.report.total, p.report.ddpm, p.report.recon, p.report.codes_used
        ));
    })?;
    pb.finish_and_clear();
    println!(
        "trained {} iterations ({} epochs, stopped by {}) in {:.1} s; checkpoint {}; metrics {}",
        summary.iterations,
        summary.epochs_done,
        summary.stopped_by,
        summary.elapsed_s,
        summary.checkpoint.display(),
        a.out.join("metrics.jsonl").display()
    );
    if let Some(l) = &summary.last {
        println!(
            "last step: loss {:.4}  ddpm {:.4}  recon {:.4}  commit {:.4}  codes used {}  perplexity {:.2}  MI {:.3} bits (relative temperature: {:.3} bits)",
            l.total, l.ddpm, l.recon, l.commit, l.codes_used, l.perplexity, l.mi_bits, l.mi_relative_bits
        );
    }
    Ok(ExitCode::SUCCESS)
}
