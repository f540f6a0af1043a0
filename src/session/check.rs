//! `lcsd check`: a CI gate on one checkpoint. It measures what the explorer shows (codebook
//! usage, reconstruction, retrieval, success on unseen level seeds) and compares each figure
//! with a threshold; a check without a threshold is reported for information.
//!
//! Thresholds are validated before any work against what the checkpoint can reach (a fraction
//! above 1, more codes than the codebook holds, a perplexity above the codebook size): such a
//! gate could never pass, so it is a usage error rather than a failed check. The success check
//! gates on the Wilson lower bound by default ([`SuccessBound`]), so a lucky handful of rollouts
//! does not pass a threshold the policy does not reach. The report carries its overall verdict
//! and the list of failed checks, and renders as text lines, JSON or JUnit XML.

use super::browse::episode_skill_ids;
use crate::checkpoint::Checkpoint;
use crate::data::Dataset;
use crate::env::babyai::Level;
use crate::eval::{codebook_stats, count_codes, retrieval, wilson, CodebookStats, Z_95};
use crate::model::SkillId;
use serde::Serialize;
use std::path::PathBuf;

/// What to check (thresholds are optional).
#[derive(Clone, Debug, Default)]
pub struct CheckOptions {
    pub checkpoint: PathBuf,
    pub data: Option<PathBuf>,
    /// Level of the success rollouts (default: the checkpoint's training level).
    pub level: Option<String>,
    pub episodes: usize,
    pub first_seed: u64,
    pub min_codes_used: Option<usize>,
    pub min_perplexity: Option<f64>,
    pub max_recon_mse: Option<f64>,
    pub min_retrieval_top1: Option<f64>,
    pub min_success: Option<f64>,
    /// Which figure of the success rate must clear `min_success`.
    pub success_bound: SuccessBound,
}

/// The figure of the success rate that the success threshold applies to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SuccessBound {
    /// The lower end of the 95% Wilson interval (the default: a pass means the policy is very
    /// likely at least that good).
    #[default]
    Lower,
    /// The point estimate successes / episodes.
    Point,
}

impl std::str::FromStr for SuccessBound {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lower" => Ok(Self::Lower),
            "point" => Ok(Self::Point),
            _ => Err(format!(
                "unknown success bound {s:?} (expected lower or point)"
            )),
        }
    }
}

/// Why `lcsd check` did not produce a report.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CheckError {
    /// A threshold that can never be met (or is not a number): the command line is wrong.
    Usage(String),
    /// The checkpoint, dataset or rollouts could not be read or run.
    Failed(String),
}

impl std::fmt::Display for CheckError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CheckError::Usage(m) | CheckError::Failed(m) => f.write_str(m),
        }
    }
}

impl std::error::Error for CheckError {}

impl From<String> for CheckError {
    fn from(m: String) -> Self {
        CheckError::Failed(m)
    }
}

impl From<&str> for CheckError {
    fn from(m: &str) -> Self {
        CheckError::Failed(m.to_string())
    }
}

/// Refuses thresholds that cannot be met by a checkpoint with `num_codes` codes (or that are not
/// finite numbers), naming the option and the reachable range.
pub fn validate_thresholds(o: &CheckOptions, num_codes: usize) -> Result<(), CheckError> {
    let usage = |m: String| Err(CheckError::Usage(m));
    for (flag, v) in [
        ("--min-retrieval-top1", o.min_retrieval_top1),
        ("--min-success", o.min_success),
    ] {
        if let Some(v) = v {
            if !(0.0..=1.0).contains(&v) {
                return usage(format!(
                    "{flag} {v} is not a fraction: give a value from 0 to 1 (0.3 means 30%)"
                ));
            }
        }
    }
    if let Some(v) = o.max_recon_mse {
        if !v.is_finite() || v < 0.0 {
            return usage(format!(
                "--max-recon-mse {v} cannot be met: a mean squared error is a finite number >= 0"
            ));
        }
    }
    if let Some(n) = o.min_codes_used {
        if n > num_codes {
            return usage(format!(
                "--min-codes-used {n} cannot be met: the checkpoint's codebook has {num_codes} codes"
            ));
        }
    }
    if let Some(p) = o.min_perplexity {
        if !p.is_finite() || p > num_codes as f64 {
            return usage(format!(
                "--min-perplexity {p} cannot be met: the perplexity exp(H(z)) of {num_codes} codes \
                 is at most {num_codes}"
            ));
        }
    }
    Ok(())
}

/// A check's verdict.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    Pass,
    Fail,
    /// Measured, no threshold given.
    Info,
    /// Not measurable here and not required.
    Skip,
}

/// One check.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckResult {
    pub name: &'static str,
    pub verdict: Verdict,
    pub value: Option<f64>,
    pub threshold: Option<f64>,
    pub detail: String,
}

/// All checks of one checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CheckReport {
    pub checkpoint: String,
    pub method: String,
    /// No check failed.
    pub passed: bool,
    /// The names of the failed checks, in order.
    pub failures: Vec<&'static str>,
    pub checks: Vec<CheckResult>,
}

impl CheckReport {
    fn new(checkpoint: String, method: String, checks: Vec<CheckResult>) -> Self {
        let failures: Vec<&'static str> = checks
            .iter()
            .filter(|c| c.verdict == Verdict::Fail)
            .map(|c| c.name)
            .collect();
        CheckReport {
            checkpoint,
            method,
            passed: failures.is_empty(),
            failures,
            checks,
        }
    }

    /// No check failed.
    pub fn passed(&self) -> bool {
        self.passed
    }

    /// The report as a JUnit XML document (one test case per check; informational checks pass
    /// with their figure as output, unmeasurable optional ones are skipped), for CI systems.
    pub fn junit(&self) -> String {
        let esc = |s: &str| {
            s.replace('&', "&amp;")
                .replace('<', "&lt;")
                .replace('>', "&gt;")
                .replace('"', "&quot;")
        };
        let skipped = self
            .checks
            .iter()
            .filter(|c| c.verdict == Verdict::Skip)
            .count();
        let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
        x.push_str(&format!(
            "<testsuites name=\"lcsd check\" tests=\"{n}\" failures=\"{f}\" skipped=\"{skipped}\">\n\
             <testsuite name=\"{name}\" tests=\"{n}\" failures=\"{f}\" skipped=\"{skipped}\">\n",
            n = self.checks.len(),
            f = self.failures.len(),
            name = esc(&format!("lcsd check {} {}", self.method, self.checkpoint)),
        ));
        for c in &self.checks {
            x.push_str(&format!(
                "  <testcase classname=\"lcsd.check\" name=\"{}\">",
                esc(c.name)
            ));
            match c.verdict {
                Verdict::Fail => x.push_str(&format!(
                    "<failure message=\"{m}\">{m}</failure>",
                    m = esc(&c.detail)
                )),
                Verdict::Skip => x.push_str(&format!("<skipped message=\"{}\"/>", esc(&c.detail))),
                Verdict::Pass | Verdict::Info => {
                    x.push_str(&format!("<system-out>{}</system-out>", esc(&c.detail)))
                }
            }
            x.push_str("</testcase>\n");
        }
        x.push_str("</testsuite>\n</testsuites>\n");
        x
    }

    /// One line per check, then the overall verdict.
    pub fn lines(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .checks
            .iter()
            .map(|c| {
                let tag = match c.verdict {
                    Verdict::Pass => "PASS",
                    Verdict::Fail => "FAIL",
                    Verdict::Info => "INFO",
                    Verdict::Skip => "SKIP",
                };
                format!("{tag} {:<15} {}", c.name, c.detail)
            })
            .collect();
        let failed = &self.failures;
        out.push(if failed.is_empty() {
            format!("check: PASS ({} {})", self.method, self.checkpoint)
        } else {
            format!(
                "check: FAIL ({}): {} {}",
                failed.join(", "),
                self.method,
                self.checkpoint
            )
        });
        out
    }
}

fn at_least(
    name: &'static str,
    value: f64,
    min: Option<f64>,
    shown: String,
    fmt: impl Fn(f64) -> String,
) -> CheckResult {
    let verdict = match min {
        None => Verdict::Info,
        Some(m) if value >= m => Verdict::Pass,
        Some(_) => Verdict::Fail,
    };
    let detail = match min {
        None => shown,
        Some(m) if value >= m => format!("{shown} (>= {} required)", fmt(m)),
        Some(m) => format!("{shown}, below the required {}", fmt(m)),
    };
    CheckResult {
        name,
        verdict,
        value: Some(value),
        threshold: min,
        detail,
    }
}

fn unmeasured(name: &'static str, threshold: Option<f64>, why: String) -> CheckResult {
    CheckResult {
        name,
        verdict: if threshold.is_some() {
            Verdict::Fail
        } else {
            Verdict::Skip
        },
        value: None,
        threshold,
        detail: if threshold.is_some() {
            format!("required but not measurable: {why}")
        } else {
            why
        },
    }
}

/// What the success rollouts gave.
struct Rollouts {
    successes: u64,
    n: u64,
    skills: Vec<SkillId>,
    level: Level,
}

/// The evaluator's rollouts (all cores, deterministic, refusing training seeds).
fn rollouts(
    c: &Checkpoint,
    o: &CheckOptions,
    level: Level,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Rollouts, String> {
    let opts = crate::eval::EvalOptions {
        level: Some(level),
        first_seed: Some(o.first_seed),
        ..crate::eval::EvalOptions::new(&o.checkpoint, o.episodes, 0)
    };
    let s = crate::eval::evaluate_loaded(c, &opts, progress).map_err(|e| e.to_string())?;
    Ok(Rollouts {
        successes: s.successes as u64,
        n: s.episodes as u64,
        skills: s
            .records
            .iter()
            .flat_map(|r| r.skills.iter().copied())
            .collect(),
        level,
    })
}

fn codebook_check(
    stats: &CodebookStats,
    source: &str,
    o: &CheckOptions,
    m: usize,
) -> Vec<CheckResult> {
    vec![
        at_least(
            "codes-used",
            stats.used as f64,
            o.min_codes_used.map(|v| v as f64),
            format!("{} of {m} codes used ({source})", stats.used),
            |v| format!("{v:.0}"),
        ),
        at_least(
            "perplexity",
            stats.perplexity,
            o.min_perplexity,
            format!("{:.2} ({source}); {}", stats.perplexity, stats.verdict),
            |v| format!("{v:.2}"),
        ),
    ]
}

/// Runs every check.
pub fn run(o: &CheckOptions) -> Result<CheckReport, CheckError> {
    run_with_progress(o, &mut |_, _| {})
}

/// [`run`], calling `progress(done, total)` as the success rollouts finish episodes.
pub fn run_with_progress(
    o: &CheckOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CheckReport, CheckError> {
    let c = Checkpoint::open(&o.checkpoint).map_err(|e| CheckError::Failed(e.to_string()))?;
    let cfg = c.policy.cfg.clone();
    let m = cfg.num_codes;
    validate_thresholds(o, m)?;
    let mut checks = Vec::new();
    let ds = match &o.data {
        Some(p) => {
            let ds = Dataset::open(p).map_err(|e| e.to_string())?;
            if ds.is_empty() {
                return Err(format!("{}: the dataset has no episodes", p.display()).into());
            }
            Some(ds)
        }
        None => None,
    };
    let level = match &o.level {
        Some(l) => Level::from_name(l).map_err(|e| e.to_string())?,
        None => c.meta.data.level,
    };
    // Rollouts: for the success check, and for the codebook when there is no dataset.
    let need_rollouts = o.min_success.is_some() || (ds.is_none() && cfg.method.uses_skills());
    let ro = if need_rollouts && o.episodes > 0 {
        Some(rollouts(&c, o, level, progress)?)
    } else {
        None
    };

    // Per-step skills of the dataset (codebook, reconstruction, retrieval).
    let mut data_skills: Option<Vec<Vec<SkillId>>> = None;
    if let (Some(ds), true) = (&ds, cfg.method.uses_skills()) {
        let instrs: Vec<&str> = ds.iter().map(|e| e.instruction).collect();
        let idx = c.cache.intern(&instrs).map_err(|e| e.to_string())?;
        let mut all = Vec::with_capacity(ds.len_episodes());
        for (i, ep) in ds.iter().enumerate() {
            let emb = c
                .cache
                .embedding(idx[i])
                .ok_or("embedding cache lost an entry")?;
            all.push(
                episode_skill_ids(&c, &ep, &emb)
                    .map_err(|e| format!("{}: episode {i}: {e}", ds.dir().display()))?,
            );
        }
        data_skills = Some(all);
    }

    // Codebook.
    if !cfg.method.uses_skills() {
        let why = format!("a {} checkpoint has no codebook", cfg.method);
        checks.push(unmeasured(
            "codes-used",
            o.min_codes_used.map(|v| v as f64),
            why.clone(),
        ));
        checks.push(unmeasured("perplexity", o.min_perplexity, why));
    } else if let Some(all) = &data_skills {
        let mut counts = vec![0u64; m];
        for ep in all {
            for (a, b) in counts.iter_mut().zip(count_codes(ep, m)) {
                *a += b;
            }
        }
        let stats = codebook_stats(&counts);
        checks.extend(codebook_check(
            &stats,
            &format!("{} dataset steps", stats.total),
            o,
            m,
        ));
    } else if let Some(r) = &ro {
        let stats = codebook_stats(&count_codes(&r.skills, m));
        checks.extend(codebook_check(
            &stats,
            &format!("{} rollout steps", stats.total),
            o,
            m,
        ));
    } else {
        let why = "no dataset and no rollouts (give --data or --episodes > 0)".to_string();
        checks.push(unmeasured(
            "codes-used",
            o.min_codes_used.map(|v| v as f64),
            why.clone(),
        ));
        checks.push(unmeasured("perplexity", o.min_perplexity, why));
    }

    // Reconstruction and retrieval over the dataset's episodes.
    match (&ds, &data_skills) {
        _ if !cfg.method.uses_decoder() => {
            let why = format!("a {} checkpoint has no skill decoder", cfg.method);
            checks.push(unmeasured("recon-mse", o.max_recon_mse, why.clone()));
            checks.push(unmeasured("retrieval-top1", o.min_retrieval_top1, why));
        }
        (Some(ds), Some(all)) => {
            let distinct: Vec<String> = ds
                .instructions()
                .iter()
                .map(|(s, _)| s.to_string())
                .collect();
            let refs: Vec<&str> = distinct.iter().map(String::as_str).collect();
            let cidx = c.cache.intern(&refs).map_err(|e| e.to_string())?;
            let candidates: Vec<Vec<f32>> = cidx
                .iter()
                .map(|&i| c.cache.embedding(i).map(|e| e.to_vec()).unwrap_or_default())
                .collect();
            let (mut recon, mut truth) = (Vec::new(), Vec::new());
            let seqs: Vec<(usize, &Vec<SkillId>)> = all
                .iter()
                .enumerate()
                .filter(|(_, s)| !s.is_empty())
                .collect();
            for chunk in seqs.chunks(256) {
                let batch: Vec<Vec<SkillId>> = chunk.iter().map(|(_, s)| (*s).clone()).collect();
                let t = c.policy.reconstruct(&batch).map_err(|e| e.to_string())?;
                let rows = t.to_vec2::<f32>().map_err(|e| e.to_string())?;
                for ((i, _), row) in chunk.iter().zip(rows) {
                    let instr = ds.instruction(*i).unwrap_or_default();
                    truth.push(distinct.iter().position(|d| d == instr).unwrap_or(0));
                    recon.push(row);
                }
            }
            let r = retrieval(&recon, &truth, &candidates).map_err(|e| e.to_string())?;
            let mse_check = match o.max_recon_mse {
                None => CheckResult {
                    name: "recon-mse",
                    verdict: Verdict::Info,
                    value: Some(r.mse),
                    threshold: None,
                    detail: format!(
                        "{:.5} (cosine {:.3}) over {} episodes",
                        r.mse, r.cosine, r.n
                    ),
                },
                Some(max) => CheckResult {
                    name: "recon-mse",
                    verdict: if r.mse <= max {
                        Verdict::Pass
                    } else {
                        Verdict::Fail
                    },
                    value: Some(r.mse),
                    threshold: Some(max),
                    detail: if r.mse <= max {
                        format!("{:.5} over {} episodes (<= {max} required)", r.mse, r.n)
                    } else {
                        format!(
                            "{:.5} over {} episodes, above the allowed {max}",
                            r.mse, r.n
                        )
                    },
                },
            };
            checks.push(mse_check);
            checks.push(at_least(
                "retrieval-top1",
                r.top1,
                o.min_retrieval_top1,
                format!(
                    "{:.1}% top-1, {:.1}% top-5 among {} instructions",
                    r.top1 * 100.0,
                    r.top5 * 100.0,
                    candidates.len()
                ),
                |v| format!("{:.1}%", v * 100.0),
            ));
        }
        _ => {
            let why = "needs a dataset (--data)".to_string();
            checks.push(unmeasured("recon-mse", o.max_recon_mse, why.clone()));
            checks.push(unmeasured("retrieval-top1", o.min_retrieval_top1, why));
        }
    }

    // Success.
    match &ro {
        Some(r) if o.min_success.is_some() || r.n > 0 => {
            let rate = r.successes as f64 / r.n.max(1) as f64;
            let (lo, hi) = wilson(r.successes, r.n, Z_95);
            let (gated, which) = match o.success_bound {
                SuccessBound::Lower => (lo, "the 95% lower bound"),
                SuccessBound::Point => (rate, "the success rate"),
            };
            let shown = format!(
                "{}/{} = {:.1}% on {} seeds {}.. (95% CI {:.1}-{:.1}%)",
                r.successes,
                r.n,
                rate * 100.0,
                r.level,
                o.first_seed,
                lo * 100.0,
                hi * 100.0
            );
            let mut res = at_least(
                "success",
                gated,
                o.min_success,
                if o.min_success.is_some() {
                    format!("{shown}; {which} {:.1}%", gated * 100.0)
                } else {
                    shown
                },
                |v| format!("{:.1}%", v * 100.0),
            );
            // The value stays the success rate; the gated figure is in the detail.
            res.value = Some(rate);
            checks.push(res);
        }
        _ => checks.push(unmeasured(
            "success",
            o.min_success,
            if o.episodes == 0 {
                "no rollouts (--episodes 0)".into()
            } else {
                "not measured (give --min-success to run rollouts)".into()
            },
        )),
    }
    Ok(CheckReport::new(
        c.dir.display().to_string(),
        cfg.method.to_string(),
        checks,
    ))
}
