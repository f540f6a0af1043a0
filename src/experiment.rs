//! The paper's BabyAI comparison (SPEC.md §5, Table 1) on our implementation: for every level,
//! bot demonstrations; for every method and training seed, a training run under a fixed budget;
//! an evaluation on level seeds disjoint from the training seeds; language retrieval on held-out
//! demonstrations; then a Markdown table of success mean ± std over training seeds beside the
//! paper's numbers.
//!
//! Everything lands in one folder and is reused when it is already complete, so an interrupted
//! experiment continues where it stopped (a partial training run resumes from its checkpoint):
//!
//! ```text
//! OUT/experiment.json                    the protocol (this module's ExperimentConfig)
//! OUT/data/LEVEL-N/                      N training demonstrations, level seeds 0..N
//! OUT/data/LEVEL-heldout-H/              H demonstrations on seeds 500,000,000.. (retrieval)
//! OUT/runs/LEVEL/METHOD/seedK/           training run (config.toml, metrics.jsonl, ckpt/)
//! OUT/runs/LEVEL/METHOD/seedK/eval/      summary.json, episodes.jsonl
//! OUT/runs/LEVEL/METHOD/seedK/heldout.json  retrieval and codebook figures on the held-out data
//! OUT/results.jsonl                      one line per run
//! OUT/table.md                           the table
//! ```

use crate::data::{write_bot_dataset, Dataset, GenConfig};
use crate::env::babyai::Level;
use crate::eval::{self, EvalOptions, EvalSummary};
use crate::model::Method;
use crate::train::{train, CheckpointMeta, TrainConfig, TrainOptions};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// First level seed of the held-out retrieval demonstrations: far from the training seeds
/// (`0..N`) and outside the evaluation range `[1e9, 2e9)`.
pub const HELDOUT_SEED: u64 = 500_000_000;

/// Everything that can go wrong in an experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Data(#[from] crate::data::DataError),
    #[error(transparent)]
    Train(#[from] crate::train::TrainError),
    #[error(transparent)]
    Eval(#[from] crate::eval::EvalError),
    #[error("{}: {msg}", .path.display())]
    File { path: PathBuf, msg: String },
    #[error("{0}")]
    Config(String),
}

type Result<T> = std::result::Result<T, ExperimentError>;

fn file_err(path: &Path, msg: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File {
        path: path.to_path_buf(),
        msg: msg.to_string(),
    }
}

/// The protocol: what is trained, for how long, and how it is evaluated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExperimentConfig {
    pub levels: Vec<String>,
    pub methods: Vec<String>,
    /// Training seeds `0..train_seeds` per method.
    pub train_seeds: u64,
    /// Bot demonstrations per level (the paper: 10,000).
    pub demos: u64,
    /// Optimizer steps per training run (the CPU budget).
    pub iterations: u64,
    /// Cap on transitions per training batch.
    pub batch_transitions: usize,
    /// Text encoder spec (`builtin`, `bert:PATH`, ...).
    pub encoder: String,
    /// Evaluation episodes per run (LISA: 100).
    pub eval_episodes: usize,
    /// Evaluation seed S (level seeds `1e9 + S · 1e6 ..`).
    pub eval_seed: u64,
    /// Sampler (`ddim:10`, `ddpm`).
    pub sampler: String,
    /// Held-out demonstrations per level for language retrieval.
    pub heldout: u64,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            levels: vec!["GoToSeq".into()],
            methods: ["lcsd", "lang-diffusion", "lisa", "lisa-init"]
                .map(String::from)
                .to_vec(),
            train_seeds: 3,
            demos: 10_000,
            iterations: 3000,
            batch_transitions: 256,
            encoder: "builtin".into(),
            eval_episodes: 100,
            eval_seed: 0,
            sampler: "ddim:10".into(),
            heldout: 200,
        }
    }
}

impl ExperimentConfig {
    fn check(&self) -> Result<(Vec<Level>, Vec<Method>)> {
        let levels = self
            .levels
            .iter()
            .map(|l| Level::from_name(l).map_err(|e| ExperimentError::Config(e.to_string())))
            .collect::<Result<Vec<_>>>()?;
        let methods = self
            .methods
            .iter()
            .map(|m| {
                m.parse::<Method>()
                    .map_err(|e| ExperimentError::Config(format!("--methods {m}: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        if levels.is_empty() || methods.is_empty() {
            return Err(ExperimentError::Config(
                "at least one level and one method are needed".into(),
            ));
        }
        for (what, v) in [
            ("--train-seeds", self.train_seeds),
            ("--demos", self.demos),
            ("--iterations", self.iterations),
            ("--eval-episodes", self.eval_episodes as u64),
        ] {
            if v == 0 {
                return Err(ExperimentError::Config(format!(
                    "{what} must be at least 1"
                )));
            }
        }
        if self.demos >= HELDOUT_SEED {
            return Err(ExperimentError::Config(format!(
                "--demos {} would reach the held-out seeds at {HELDOUT_SEED}",
                self.demos
            )));
        }
        Ok((levels, methods))
    }
}

/// One training run's figures (a line of `results.jsonl`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub level: String,
    pub method: String,
    pub train_seed: u64,
    /// The run folder, relative to the experiment folder.
    pub run_dir: String,
    pub iterations: u64,
    pub train_seconds: Option<f64>,
    pub eval_episodes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
    pub mean_steps: f64,
    /// Codes used during evaluation (`None` without skills).
    pub codes_used: Option<usize>,
    pub perplexity: Option<f64>,
    pub collapsed: Option<bool>,
    /// Retrieval on the held-out demonstrations (`None` without a decoder).
    pub retrieval_top1: Option<f64>,
    pub retrieval_top5: Option<f64>,
    pub recon_cosine: Option<f64>,
    pub skill_word_mi_bits: Option<f64>,
}

/// A uniformly random policy's success on the evaluation seeds: the floor that tells how much
/// of a success rate the step limit alone gives (BabyAI's limits are generous: GoToSeq allows
/// over 1,000 steps).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RandomBaseline {
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub ci95: [f64; 2],
}

/// Runs `episodes` episodes of `level` from `first_seed` with actions drawn uniformly from the
/// 7 MiniGrid actions (noise seeded by `seed`), in parallel, deterministic.
pub fn random_baseline(
    level: Level,
    first_seed: u64,
    episodes: usize,
    seed: u64,
) -> RandomBaseline {
    use crate::env::grid::Action;
    use rayon::prelude::*;
    let successes = (0..episodes as u64)
        .into_par_iter()
        .filter(|&i| {
            let mut env = crate::env::babyai::generate(level, first_seed + i).env;
            let mut rng = crate::model::ModelRng::new(
                seed ^ (first_seed + i).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            loop {
                let a = Action::from_index(rng.below(7) as u8).unwrap_or(Action::Forward);
                let r = env.step(a);
                if r.reward > 0.0 {
                    return true;
                }
                if r.terminated || r.truncated {
                    return false;
                }
            }
        })
        .count();
    let (lo, hi) = eval::wilson(successes as u64, episodes as u64, eval::Z_95);
    RandomBaseline {
        episodes,
        successes,
        success_rate: successes as f64 / episodes.max(1) as f64,
        ci95: [lo, hi],
    }
}

/// What happened at each stage (for progress output).
#[derive(Clone, Debug)]
pub enum Event<'a> {
    Stage(String),
    Train { done: u64, total: u64 },
    Eval { done: usize, total: usize },
    Done(&'a RunResult),
}

/// The paper's success rates (SPEC.md §5, Table 1) for a level and method, as printed.
pub fn paper_success(level: &str, method: &str) -> Option<&'static str> {
    let row: [&str; 4] = match level {
        "GoToSeq" => ["67.8 ± 8.2", "65.2", "65.4", "-"],
        "SynthSeq" => ["57.6 ± 2.2", "55.1", "53.3", "-"],
        "BossLevel" => ["60.5 ± 7.4", "55.0", "58.0", "-"],
        _ => return None,
    };
    let i = match method {
        "lcsd" => 0,
        "lang-diffusion" => 1,
        "lisa" => 2,
        "lisa-init" => 3,
        _ => return None,
    };
    Some(row[i])
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| file_err(&tmp, format!("writing: {e}")))?;
    std::fs::rename(&tmp, path).map_err(|e| file_err(path, format!("renaming into place: {e}")))
}

/// Generates the demonstrations in `dir` unless a complete dataset of that level and size is
/// already there.
fn ensure_data(dir: &Path, level: Level, episodes: u64, seed: u64) -> Result<()> {
    if dir.join(crate::data::MANIFEST_FILE).exists() {
        let ds = Dataset::open_unverified(dir)?;
        let want = format!(
            "lcsd gen --level {} --episodes {episodes} --seed {seed}",
            level.short_name()
        );
        if ds.level() == level.gym_id() && ds.manifest().note == want {
            return Ok(());
        }
        return Err(file_err(
            dir,
            format!(
                "holds another dataset ({}, made by {:?}), not `{want}`; remove it or choose another --out",
                ds.level(),
                ds.manifest().note
            ),
        ));
    }
    let cfg = GenConfig {
        level,
        episodes,
        seed,
        threads: 0,
    };
    write_bot_dataset(&cfg, dir, false, &|| {})?;
    Ok(())
}

/// Runs (or continues) the whole experiment in `out`.
pub fn run(
    cfg: &ExperimentConfig,
    out: &Path,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Vec<RunResult>> {
    let (levels, methods) = cfg.check()?;
    std::fs::create_dir_all(out).map_err(|e| file_err(out, format!("creating: {e}")))?;
    let proto = out.join("experiment.json");
    if proto.exists() {
        let text = std::fs::read_to_string(&proto)
            .map_err(|e| file_err(&proto, format!("reading: {e}")))?;
        let old: ExperimentConfig = serde_json::from_str(&text)
            .map_err(|e| file_err(&proto, format!("not an experiment description: {e}")))?;
        let comparable = ExperimentConfig {
            levels: cfg.levels.clone(),
            methods: cfg.methods.clone(),
            train_seeds: cfg.train_seeds,
            ..old.clone()
        };
        if &comparable != cfg {
            return Err(file_err(
                &proto,
                "this folder holds an experiment with another protocol (demos, iterations, batch, encoder, evaluation); use another --out",
            ));
        }
    }
    let json = serde_json::to_vec_pretty(cfg).map_err(|e| file_err(&proto, e))?;
    write_atomic(&proto, &json)?;

    let mut results = Vec::new();
    let mut floors: Vec<(String, RandomBaseline)> = Vec::new();
    for &level in &levels {
        let lname = level.short_name();
        let data = out.join("data").join(format!("{lname}-{}", cfg.demos));
        on_event(Event::Stage(format!(
            "{lname}: {} bot demonstrations in {}",
            cfg.demos,
            data.display()
        )));
        ensure_data(&data, level, cfg.demos, 0)?;
        let heldout = out
            .join("data")
            .join(format!("{lname}-heldout-{}", cfg.heldout));
        if cfg.heldout > 0 {
            ensure_data(&heldout, level, cfg.heldout, HELDOUT_SEED)?;
        }
        let first = eval::eval_seeds(cfg.eval_seed, cfg.eval_episodes, None)?.start;
        floors.push((
            lname.to_string(),
            random_baseline(level, first, cfg.eval_episodes, cfg.eval_seed),
        ));
        for &method in &methods {
            for seed in 0..cfg.train_seeds {
                let r = run_one(cfg, level, method, seed, &data, &heldout, out, on_event)?;
                on_event(Event::Done(&r));
                results.push(r);
                // Written after every run, so an interrupted experiment leaves a table of what
                // is finished.
                write_results(cfg, out, &results, &floors)?;
            }
        }
    }
    write_results(cfg, out, &results, &floors)?;
    Ok(results)
}

fn write_results(
    cfg: &ExperimentConfig,
    out: &Path,
    results: &[RunResult],
    floors: &[(String, RandomBaseline)],
) -> Result<()> {
    let mut lines = String::new();
    for r in results {
        lines.push_str(&serde_json::to_string(r).map_err(|e| file_err(out, e))?);
        lines.push('\n');
    }
    write_atomic(&out.join("results.jsonl"), lines.as_bytes())?;
    write_atomic(
        &out.join("table.md"),
        table(cfg, results, floors).as_bytes(),
    )
}

#[allow(clippy::too_many_arguments)]
fn run_one(
    cfg: &ExperimentConfig,
    level: Level,
    method: Method,
    seed: u64,
    data: &Path,
    heldout: &Path,
    out: &Path,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<RunResult> {
    let lname = level.short_name();
    let run_dir = out
        .join("runs")
        .join(lname)
        .join(method.name())
        .join(format!("seed{seed}"));
    // Train (or resume, or reuse a finished run).
    let done_iters = CheckpointMeta::load(&run_dir)
        .map(|(_, m)| m.iteration)
        .ok();
    let mut train_seconds = None;
    if done_iters != Some(cfg.iterations) {
        if let Some(it) = done_iters {
            if it > cfg.iterations {
                return Err(file_err(
                    &run_dir,
                    format!(
                        "holds a run of {it} iterations, more than --iterations {}",
                        cfg.iterations
                    ),
                ));
            }
        }
        on_event(Event::Stage(format!(
            "{lname} {} seed {seed}: training {} iterations{}",
            method.name(),
            cfg.iterations,
            done_iters.map_or(String::new(), |i| format!(" (resuming at {i})"))
        )));
        let mut tc = TrainConfig::babyai(method);
        tc.seed = seed;
        tc.max_iterations = Some(cfg.iterations);
        tc.epochs = u64::MAX / 2;
        tc.batch_transitions = cfg.batch_transitions;
        tc.text_encoder = cfg.encoder.clone();
        tc.log_every = 10;
        tc.checkpoint_every = 500;
        let total = cfg.iterations;
        let summary = train(
            &TrainOptions {
                data: data.to_path_buf(),
                out: run_dir.clone(),
                config: tc,
                resume: done_iters.is_some(),
            },
            &mut |p| {
                if p.iteration % 50 == 0 || p.iteration == total {
                    on_event(Event::Train {
                        done: p.iteration,
                        total,
                    })
                }
            },
        )?;
        train_seconds = Some(summary.elapsed_s);
    }
    // Evaluate (or reuse a matching evaluation).
    let eval_dir = run_dir.join("eval");
    let sampler = cfg.sampler.clone();
    let reuse = eval::read_summary(&eval_dir.join(eval::SUMMARY_FILE))
        .ok()
        .filter(|s| {
            s.episodes == cfg.eval_episodes
                && s.seed == cfg.eval_seed
                && s.train_iteration == cfg.iterations
                && s.sampler_name
                    .eq_ignore_ascii_case(&sampler_label(&cfg.sampler))
        });
    let summary: EvalSummary = match reuse {
        Some(s) => s,
        None => {
            on_event(Event::Stage(format!(
                "{lname} {} seed {seed}: evaluating {} episodes ({})",
                method.name(),
                cfg.eval_episodes,
                cfg.sampler
            )));
            let mut o = EvalOptions::new(&run_dir, cfg.eval_episodes, cfg.eval_seed);
            o.level = Some(level);
            let steps = crate::model::ModelConfig::babyai(method).diffusion_steps;
            o.sampler = Some(eval::parse_sampler(&sampler, steps)?);
            o.out = Some(eval_dir.clone());
            eval::evaluate(&o, &mut |done, total| on_event(Event::Eval { done, total }))?
        }
    };
    // Held-out language retrieval.
    let held = if cfg.heldout > 0 {
        let path = run_dir.join("heldout.json");
        let cached = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<eval::DatasetReport>(&t).ok())
            .filter(|r| r.train_iteration == cfg.iterations);
        Some(match cached {
            Some(r) => r,
            None => {
                let r = eval::dataset_report(&run_dir, heldout, None)?;
                let json = serde_json::to_vec_pretty(&r).map_err(|e| file_err(&path, e))?;
                write_atomic(&path, &json)?;
                r
            }
        })
    } else {
        None
    };
    let retrieval = held.as_ref().and_then(|h| h.retrieval);
    Ok(RunResult {
        level: lname.to_string(),
        method: method.name().to_string(),
        train_seed: seed,
        // Relative to the experiment folder, so results.jsonl can be moved with it.
        run_dir: run_dir
            .strip_prefix(out)
            .unwrap_or(&run_dir)
            .display()
            .to_string(),
        iterations: cfg.iterations,
        train_seconds,
        eval_episodes: summary.episodes,
        success_rate: summary.success_rate,
        ci95: summary.ci95,
        mean_steps: summary.mean_steps,
        codes_used: summary.codebook.as_ref().map(|c| c.used),
        perplexity: summary.codebook.as_ref().map(|c| c.perplexity),
        collapsed: summary.codebook.as_ref().map(|c| c.collapsed),
        retrieval_top1: retrieval.as_ref().map(|r| r.top1),
        retrieval_top5: retrieval.as_ref().map(|r| r.top5),
        recon_cosine: retrieval.as_ref().map(|r| r.cosine),
        skill_word_mi_bits: summary.skill_word_mi_bits,
    })
}

fn sampler_label(s: &str) -> String {
    let s = s.to_ascii_lowercase();
    if let Some(n) = s.strip_prefix("ddim:") {
        format!("DDIM-{}", n.split(':').next().unwrap_or(n))
    } else if s == "ddim" {
        "DDIM-10".into()
    } else if s == "ddpm" {
        "DDPM-50".into()
    } else {
        s
    }
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// The Markdown table: success % (mean ± sample std over training seeds) per level and method,
/// the paper's figure beside ours, then codes used, perplexity and held-out retrieval top-1.
pub fn table(
    cfg: &ExperimentConfig,
    results: &[RunResult],
    floors: &[(String, RandomBaseline)],
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Protocol: {} bot demonstrations per level, {} optimizer steps per run at ≤ {} transitions per batch, text encoder `{}`, {} evaluation episodes per run ({}, level seeds disjoint from training), {} training seeds; success % as mean ± std over training seeds.\n",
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
        let _ = write!(s, "| {m} |");
        for l in &cfg.levels {
            let v: Vec<f64> = results
                .iter()
                .filter(|r| &r.level == l && &r.method == m)
                .map(|r| 100.0 * r.success_rate)
                .collect();
            let ours = if v.is_empty() {
                "-".to_string()
            } else {
                let (mu, sd) = mean_std(&v);
                format!("{mu:.1} ± {sd:.1} (n={})", v.len())
            };
            let _ = write!(s, " {ours} | {} |", paper_success(l, m).unwrap_or("-"));
        }
        s.push('\n');
    }
    if !floors.is_empty() {
        let _ = write!(s, "| uniformly random actions (floor) |");
        for l in &cfg.levels {
            let lname = Level::from_name(l)
                .map(|x| x.short_name().to_string())
                .unwrap_or_default();
            match floors.iter().find(|(n, _)| *n == lname) {
                Some((_, f)) => {
                    let _ = write!(
                        s,
                        " {:.1} [{:.1}, {:.1}] ({} episodes) | - |",
                        100.0 * f.success_rate,
                        100.0 * f.ci95[0],
                        100.0 * f.ci95[1],
                        f.episodes
                    );
                }
                None => {
                    let _ = write!(s, " - | - |");
                }
            }
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "\nSkills (means over training seeds; codes used and perplexity of the codes chosen during evaluation, of {} codes; retrieval top-1 of the true instruction among the held-out demonstrations' distinct instructions from the decoder's reconstruction):\n",
        crate::model::ModelConfig::babyai(Method::Lcsd).num_codes
    );
    let _ = write!(s, "| method |");
    for l in &cfg.levels {
        let _ = write!(
            s,
            " {l} codes used | {l} perplexity | {l} retrieval top-1 |"
        );
    }
    let _ = write!(s, "\n|---|");
    for _ in &cfg.levels {
        let _ = write!(s, "---|---|---|");
    }
    s.push('\n');
    let fmt = |v: Vec<f64>, prec: usize| -> String {
        if v.is_empty() {
            "n/a".into()
        } else {
            let (mu, sd) = mean_std(&v);
            format!("{mu:.prec$} ± {sd:.prec$}")
        }
    };
    for m in &cfg.methods {
        let _ = write!(s, "| {m} |");
        for l in &cfg.levels {
            let rs: Vec<&RunResult> = results
                .iter()
                .filter(|r| &r.level == l && &r.method == m)
                .collect();
            let codes = rs
                .iter()
                .filter_map(|r| r.codes_used.map(|c| c as f64))
                .collect();
            let ppl = rs.iter().filter_map(|r| r.perplexity).collect();
            let top1 = rs
                .iter()
                .filter_map(|r| r.retrieval_top1.map(|t| 100.0 * t))
                .collect::<Vec<_>>();
            let top1 = if top1.is_empty() {
                "n/a".to_string()
            } else {
                format!("{} %", fmt(top1, 1))
            };
            let _ = write!(s, " {} | {} | {} |", fmt(codes, 1), fmt(ppl, 2), top1);
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(level: &str, method: &str, seed: u64, success: f64) -> RunResult {
        RunResult {
            level: level.into(),
            method: method.into(),
            train_seed: seed,
            run_dir: String::new(),
            iterations: 10,
            train_seconds: None,
            eval_episodes: 100,
            success_rate: success,
            ci95: [0.0, 1.0],
            mean_steps: 10.0,
            codes_used: (method != "lang-diffusion").then_some(5),
            perplexity: (method != "lang-diffusion").then_some(4.0),
            collapsed: None,
            retrieval_top1: (method == "lcsd").then_some(0.5),
            retrieval_top5: None,
            recon_cosine: None,
            skill_word_mi_bits: None,
        }
    }

    #[test]
    fn table_has_mean_std_over_seeds_and_paper_numbers() {
        let cfg = ExperimentConfig {
            methods: vec!["lcsd".into(), "lang-diffusion".into()],
            ..Default::default()
        };
        let res = vec![
            r("GoToSeq", "lcsd", 0, 0.2),
            r("GoToSeq", "lcsd", 1, 0.4),
            r("GoToSeq", "lang-diffusion", 0, 0.1),
        ];
        let floor = RandomBaseline {
            episodes: 100,
            successes: 12,
            success_rate: 0.12,
            ci95: [0.07, 0.2],
        };
        let t = table(&cfg, &res, &[("GoToSeq".into(), floor)]);
        assert!(
            t.contains(
                "| uniformly random actions (floor) | 12.0 [7.0, 20.0] (100 episodes) | - |"
            ),
            "{t}"
        );
        // mean 30.0, sample std of (20, 40) = 14.1
        assert!(
            t.contains("| lcsd | 30.0 ± 14.1 (n=2) | 67.8 ± 8.2 |"),
            "{t}"
        );
        assert!(
            t.contains("| lang-diffusion | 10.0 ± 0.0 (n=1) | 65.2 |"),
            "{t}"
        );
        assert!(t.contains("50.0 ± 0.0 %"), "{t}");
        assert!(t.contains("n/a"), "{t}");
        assert!(t.contains("3000 optimizer steps"), "{t}");
    }

    #[test]
    fn bad_protocols_are_refused() {
        let bad = [
            ExperimentConfig {
                levels: vec!["NoSuchLevel".into()],
                ..Default::default()
            },
            ExperimentConfig {
                methods: vec!["dt".into()],
                ..Default::default()
            },
            ExperimentConfig {
                train_seeds: 0,
                ..Default::default()
            },
        ];
        for c in bad {
            assert!(c.check().is_err(), "{c:?}");
        }
        assert_eq!(paper_success("SynthSeq", "lisa"), Some("53.3"));
        assert_eq!(sampler_label("ddim:10"), "DDIM-10");
    }

    #[test]
    fn random_floor_is_deterministic_and_plausible() {
        let l = Level::from_name("GoToLocal").unwrap();
        let a = random_baseline(l, 1_000_000_000, 40, 0);
        assert_eq!(a, random_baseline(l, 1_000_000_000, 40, 0));
        assert_eq!(a.episodes, 40);
        assert!(a.success_rate < 0.9, "{a:?}");
        assert!(a.ci95[0] <= a.success_rate && a.success_rate <= a.ci95[1]);
    }
}
