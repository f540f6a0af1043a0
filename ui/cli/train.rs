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
    /// Method preset: lcsd, lang-diffusion, diffusion-lisa, diffusion-lisa-init, lcsd-no-reinit, lcsd-no-decoder.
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
    /// Discard the run in --out (its checkpoints, snapshots and metrics log) and start afresh.
    /// Without it, training into a folder that holds a run is refused.
    #[arg(long, conflicts_with = "resume")]
    pub overwrite: bool,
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
    /// Cap on transitions per batch (whole trajectories; a longer one goes alone).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Batches of this many whole trajectories instead of a transition cap (the paper: 256).
    #[arg(long)]
    pub batch_trajectories: Option<usize>,
    /// Keep a copy of the weights every N iterations in OUT/snapshots/ (for success curves).
    #[arg(long)]
    pub snapshot_every: Option<u64>,
    /// Set any configuration key, as in the TOML file: `--set model.w_rec=0.5`,
    /// `--set model.decoder_input='"even-runs"'` (the value is TOML; a bare word is a string).
    /// Applied after --config, before the other options. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Applies `KEY=VALUE` overrides (dotted keys into the TOML tables) to a configuration.
pub fn apply_overrides(cfg: TrainConfig, sets: &[String]) -> Result<TrainConfig> {
    if sets.is_empty() {
        return Ok(cfg);
    }
    let mut doc: toml::Table =
        toml::from_str(&cfg.to_toml()).context("printing the configuration")?;
    for s in sets {
        let (key, value) = s
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("--set {s}: expected KEY=VALUE"))?;
        let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
            Ok(mut t) => t.remove("v").expect("parsed key"),
            Err(_) => toml::Value::String(value.to_string()),
        };
        let parts: Vec<&str> = key.trim().split('.').collect();
        let mut table = &mut doc;
        for p in &parts[..parts.len() - 1] {
            table = table
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(Default::default()))
                .as_table_mut()
                .ok_or_else(|| anyhow::anyhow!("--set {s}: `{p}` is not a table"))?;
        }
        table.insert(parts[parts.len() - 1].to_string(), value);
    }
    let text = toml::to_string(&doc).context("printing the configuration")?;
    TrainConfig::from_toml(&text).map_err(|e| anyhow::anyhow!("--set: {e}"))
}

pub fn run(a: TrainArgs) -> Result<ExitCode> {
    let method: Method = a
        .method
        .parse()
        .map_err(|e| anyhow::anyhow!("--method: {e}"))?;
    let cfg = match &a.config {
        Some(p) => {
            let text = lcsd::limits::read_to_string_bounded(
                p,
                lcsd::limits::MAX_CONFIG_FILE_BYTES,
                "MAX_CONFIG_FILE_BYTES",
            )
            .with_context(|| format!("reading {}", p.display()))?;
            let mut c = TrainConfig::from_toml(&text)
                .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
            c.model.method = method;
            c
        }
        None => TrainConfig::babyai(method),
    };
    let mut cfg = apply_overrides(cfg, &a.set)?;
    cfg.model.method = method;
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
    if a.batch_trajectories.is_some() {
        cfg.batch_trajectories = a.batch_trajectories;
    }
    if a.snapshot_every.is_some() {
        cfg.snapshot_every = a.snapshot_every;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("configuration: {e}"))?;
    let unit = match cfg.batch_limit() {
        lcsd::train::BatchLimit::Transitions(n) => format!("batch <= {n} transitions"),
        lcsd::train::BatchLimit::Trajectories(n) => format!("batch = {n} trajectories"),
    };
    eprintln!(
        "training {} on {} into {} (seed {}, {unit}, text encoder {})",
        cfg.model.method.name(),
        a.data.display(),
        a.out.display(),
        cfg.seed,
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
        overwrite: a.overwrite,
    };
    if a.overwrite && lcsd::train::rundir::newest_complete(&a.out).is_some() {
        eprintln!(
            "--overwrite: discarding the run in {} (checkpoints, snapshots, metrics log)",
            a.out.display()
        );
    }
    let summary = train(&opts, &mut |p| {
        if pb.length() != Some(p.total_iterations) {
            pb.set_length(p.total_iterations);
        }
        pb.set_position(p.iteration);
        let (behaviour, b) = behaviour_loss(&p.report);
        pb.set_message(format!(
            "ep {} loss {:.4} {behaviour} {b:.4} recon {:.4} codes {} run {:.2}",
            p.epoch, p.report.total, p.report.recon, p.report.codes_used, p.report.mean_run_length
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
        let (behaviour, b) = behaviour_loss(l);
        println!(
            "last step: loss {:.4}  {behaviour} {b:.4}  recon {:.4}  commit {:.4}  codes used {}  perplexity {:.2}  MI {:.3} bits (relative temperature: {:.3} bits)",
            l.total, l.recon, l.commit, l.codes_used, l.perplexity, l.mi_bits, l.mi_relative_bits
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The policy's loss and its name: the diffusion loss, or a Decision Transformer's action
/// cross-entropy.
fn behaviour_loss(r: &lcsd::model::StepReport) -> (&'static str, f32) {
    match r.action_ce {
        Some(ce) => ("action", ce),
        None => ("ddpm", r.ddpm),
    }
}
