//! The first session's experiment (`docs/experiment/v1/`): one folder, its protocol in
//! `experiment.json` and rows without a protocol hash. Kept so that those files stay readable.

use super::labels::{fmt_ms, method_label, paper_success};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// `experiment.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExperimentConfig {
    pub levels: Vec<String>,
    pub methods: Vec<String>,
    pub train_seeds: u64,
    pub demos: u64,
    pub iterations: u64,
    pub batch_transitions: usize,
    pub encoder: String,
    pub eval_episodes: usize,
    pub eval_seed: u64,
    pub sampler: String,
    pub heldout: u64,
}

/// A line of the first session's `results.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunResult {
    pub level: String,
    pub method: String,
    pub train_seed: u64,
    pub run_dir: String,
    pub iterations: u64,
    pub train_seconds: Option<f64>,
    pub eval_episodes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub mean_steps: f64,
    pub codes_used: Option<usize>,
    pub perplexity: Option<f64>,
    pub collapsed: Option<bool>,
    pub retrieval_top1: Option<f64>,
    pub retrieval_top5: Option<f64>,
    pub recon_cosine: Option<f64>,
    pub skill_word_mi_bits: Option<f64>,
}

/// The first session's table from its rows (method names of the time: `lisa` is today's
/// `diffusion-lisa`), with the paper's numbers only where they are comparable.
pub fn table(cfg: &ExperimentConfig, results: &[RunResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
            s,
            "Protocol (v1): {} bot demonstrations per level, {} optimizer steps per run at ≤ {} transitions per batch, text encoder `{}`, {} evaluation episodes per run ({}, level's step limit, level seeds disjoint from training), {} training seeds; success % as mean ± std over training seeds.\n",
            cfg.demos, cfg.iterations, cfg.batch_transitions, cfg.encoder, cfg.eval_episodes, cfg.sampler, cfg.train_seeds
        );
    let _ = write!(s, "| method |");
    for l in &cfg.levels {
        let _ = write!(s, " {l} (ours) | {l} (paper) |");
    }
    let _ = write!(s, "\n|---|");
    for _ in &cfg.levels {
        let _ = write!(s, "---|---|");
    }
    s.push('\n');
    for m in &cfg.methods {
        // The first session's `lisa` / `lisa-init` were today's diffusion-lisa presets.
        let today = match m.as_str() {
            "lisa" => "diffusion-lisa",
            "lisa-init" => "diffusion-lisa-init",
            other => other,
        };
        let _ = write!(s, "| {} |", method_label(today));
        for l in &cfg.levels {
            let v: Vec<f64> = results
                .iter()
                .filter(|r| &r.level == l && &r.method == m)
                .map(|r| 100.0 * r.success_rate)
                .collect();
            let ours = if v.is_empty() {
                "-".to_string()
            } else {
                format!("{} (n={})", fmt_ms(&v, 1), v.len())
            };
            let _ = write!(s, " {ours} | {} |", paper_success(l, today).unwrap_or("-"));
        }
        s.push('\n');
    }
    s
}
