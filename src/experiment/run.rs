//! Running cells: the data of a level, training with resume, evaluation per sampler, held-out
//! retrieval, and the row appended when a cell is done; the random floor's rollouts.

use super::cells::{estimate_seconds, pending, CellFilter};
use super::common::{
    file_err, read_cached, write_atomic, Result, DATA_SEED, DT_SLUG, HELDOUT_SEED, RANDOM,
    ROW_FORMAT, ROW_VERSION,
};
use super::protocol::{Cell, Plan};
use super::results::{append_row, read_results, HeldoutFigures, Row, SamplerFigures, TrainFigures};
use crate::checkpoint::{Checkpoint, CheckpointMeta};
use crate::data::{write_bot_dataset, Dataset, GenConfig};
use crate::env::babyai::Level;
use crate::eval::{self, cap_result, EpisodeRecord, EvalOptions, EvalSummary, LisaCap, Outcome};
use crate::train::{train, TrainOptions};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What happens (for progress output).
#[derive(Clone, Debug)]
pub enum Event<'a> {
    /// Before the first cell: the cells still to do, how many of the selection were done
    /// already, and the estimated wall time (seconds; `None` when no row helps guess).
    Plan {
        todo: &'a [Cell],
        done: usize,
        eta_s: Option<f64>,
        unknown: usize,
    },
    /// A stage of cell `index` (0-based) of `of`, with the remaining time guessed.
    Stage {
        index: usize,
        of: usize,
        cell: Cell,
        stage: String,
        eta_s: Option<f64>,
    },
    Train {
        done: u64,
        total: u64,
    },
    Eval {
        sampler: String,
        done: usize,
        total: usize,
    },
    /// A row was appended.
    Row(&'a Row),
    Warning(String),
}

/// How to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The work folder (data and runs).
    pub out: PathBuf,
    /// The results file rows are appended to.
    pub results: PathBuf,
    /// Evaluation threads (0 = all cores).
    pub threads: usize,
    pub filter: CellFilter,
    /// List the cells still to do (the [`Event::Plan`]) and stop.
    pub dry_run: bool,
}

/// What `run` did.
#[derive(Clone, Debug, Default)]
pub struct RunReport {
    /// Cells of the selection that already had a row.
    pub skipped: usize,
    /// The cells still to do when it started.
    pub todo: Vec<Cell>,
    /// Rows appended.
    pub rows: Vec<Row>,
}

/// Runs every selected cell that has no row yet and appends a row per finished cell.
pub fn run(
    plan: &Plan,
    opts: &RunOptions,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<RunReport> {
    let existing = read_results(&opts.results)?;
    for w in &existing.warnings {
        on_event(Event::Warning(w.clone()));
    }
    let selected = opts.filter.select(plan)?;
    let todo = pending(plan, &selected, &existing.rows);
    let guesses: Vec<Option<f64>> = todo
        .iter()
        .map(|c| estimate_seconds(c, &existing.rows))
        .collect();
    let eta = |from: usize| -> Option<f64> {
        let known: Vec<f64> = guesses[from..].iter().flatten().copied().collect();
        (!known.is_empty()).then(|| known.iter().sum())
    };
    on_event(Event::Plan {
        todo: &todo,
        done: selected.len() - todo.len(),
        eta_s: eta(0),
        unknown: guesses.iter().filter(|g| g.is_none()).count(),
    });
    let mut report = RunReport {
        skipped: selected.len() - todo.len(),
        todo: todo.clone(),
        rows: Vec::new(),
    };
    if opts.dry_run || todo.is_empty() {
        return Ok(report);
    }
    std::fs::create_dir_all(&opts.out)
        .map_err(|e| file_err(&opts.out, format!("creating: {e}")))?;
    let (commit, dirty) = git_commit();
    let mut levels_ready: BTreeMap<Level, LevelData> = BTreeMap::new();
    for (i, cell) in todo.iter().enumerate() {
        let of = todo.len();
        let stage = |s: String| Event::Stage {
            index: i,
            of,
            cell: *cell,
            stage: s,
            eta_s: eta(i),
        };
        if let std::collections::btree_map::Entry::Vacant(slot) = levels_ready.entry(cell.level) {
            on_event(stage(format!(
                "data: {} demonstrations{}",
                plan.protocol.demos_for(cell.level),
                if plan.protocol.heldout > 0 {
                    format!(" and {} held-out ones", plan.protocol.heldout)
                } else {
                    String::new()
                }
            )));
            slot.insert(LevelData::ensure(plan, cell.level, &opts.out)?);
        }
        let data = &levels_ready[&cell.level];
        let row = run_cell(plan, opts, cell, data, &commit, dirty, &mut |e| match e {
            Event::Stage { stage: s, .. } => on_event(stage(s)),
            e => on_event(e),
        })?;
        for w in append_row(&opts.results, &row)? {
            on_event(Event::Warning(w));
        }
        on_event(Event::Row(&row));
        report.rows.push(row);
    }
    Ok(report)
}

/// A level's datasets, made if needed.
struct LevelData {
    train: PathBuf,
    heldout: Option<PathBuf>,
    lisa_cap: LisaCap,
}

impl LevelData {
    fn ensure(plan: &Plan, level: Level, out: &Path) -> Result<LevelData> {
        let lname = level.short_name();
        let n = plan.protocol.demos_for(level);
        let train = out.join("data").join(format!("{lname}-{n}"));
        ensure_data(&train, level, n, DATA_SEED)?;
        let heldout = if plan.protocol.heldout > 0 {
            let h = out
                .join("data")
                .join(format!("{lname}-heldout-{}", plan.protocol.heldout));
            ensure_data(&h, level, plan.protocol.heldout, HELDOUT_SEED)?;
            Some(h)
        } else {
            None
        };
        let ds = Dataset::open_unverified(&train)?;
        let longest = eval::longest_episode(&ds);
        let lisa_cap = LisaCap {
            steps: longest.saturating_mul(2).max(1),
            longest_demo: Some(longest),
            source: "dataset".into(),
            note: format!(
                "2 x {longest} steps, the longest of the {n} training demonstrations of {lname}"
            ),
        };
        Ok(LevelData {
            train,
            heldout,
            lisa_cap,
        })
    }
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
        if ds.level() == level && ds.manifest().note == want {
            return Ok(());
        }
        return Err(file_err(
            dir,
            format!(
                "holds another dataset ({}, made by {:?}), not `{want}`; remove it or choose another --out",
                ds.level().gym_id(),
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

/// `git rev-parse HEAD` and whether tracked files differ from it; `("unknown", None)` without
/// git or outside a repository.
pub fn git_commit() -> (String, Option<bool>) {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "HEAD"]).filter(|s| !s.is_empty()) {
        Some(c) => {
            let dirty =
                run(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty());
            (c, dirty)
        }
        None => ("unknown".into(), None),
    }
}

/// UTC time of `unix_s` as RFC 3339 (`2026-12-13T08:05:00Z`).
pub fn rfc3339(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

fn now_unix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// What the training of a run ended with (`train_done.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct TrainDone {
    figures: TrainFigures,
    mean_run_length: Option<f64>,
}

const TRAIN_DONE: &str = "train_done.json";

/// What a run's `metrics.jsonl` says: wall time over its sessions (each session's clock starts
/// at 0), transitions, and the last `mean_run_length`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetricsDigest {
    /// Sum over sessions of the last logged `elapsed_s`.
    pub seconds: f64,
    pub sessions: usize,
    /// The last running total (`transitions_total` or `total_transitions`), if logged.
    pub transitions_total: Option<u64>,
    /// Mean logged `transitions` per step.
    pub mean_transitions: Option<f64>,
    pub mean_run_length: Option<f64>,
}

/// Reads `metrics.jsonl` (missing: all empty; unreadable lines are skipped), one line at a
/// time; a line longer than [`crate::limits::MAX_LINE_BYTES`] is an error naming the file, the
/// line and the limit.
pub fn metrics_digest(path: &Path) -> Result<MetricsDigest> {
    use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
    let mut d = MetricsDigest::default();
    let Ok(file) = std::fs::File::open(path) else {
        return Ok(d);
    };
    let mut reader = std::io::BufReader::new(file);
    let mut buf = Vec::new();
    let (mut last_elapsed, mut last_iter) = (None::<f64>, 0u64);
    let (mut sum_t, mut n_t) = (0f64, 0usize);
    for no in 1.. {
        match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES) {
            Ok(LineRead::Line { .. }) => {}
            Ok(LineRead::Eof) | Err(_) => break,
            Ok(LineRead::TooLong) => {
                return Err(file_err(
                    path,
                    format!(
                        "line {no}: {}",
                        crate::limits::line_too_long("a metrics log")
                    ),
                ));
            }
        }
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&buf) else {
            continue;
        };
        let it = v.get("iteration").and_then(|x| x.as_u64()).unwrap_or(0);
        if let Some(e) = v.get("elapsed_s").and_then(|x| x.as_f64()) {
            match last_elapsed {
                Some(prev) if e >= prev && it >= last_iter => {}
                Some(prev) => {
                    d.seconds += prev;
                    d.sessions += 1;
                }
                None => {}
            }
            last_elapsed = Some(e);
        }
        last_iter = it;
        if let Some(t) = v.get("transitions").and_then(|x| x.as_f64()) {
            sum_t += t;
            n_t += 1;
        }
        for k in ["transitions_total", "total_transitions"] {
            if let Some(t) = v.get(k).and_then(|x| x.as_u64()) {
                d.transitions_total = Some(t);
            }
        }
        if let Some(r) = v.get("mean_run_length").and_then(|x| x.as_f64()) {
            d.mean_run_length = Some(r);
        }
    }
    if let Some(prev) = last_elapsed {
        d.seconds += prev;
        d.sessions += 1;
    }
    d.mean_transitions = (n_t > 0).then(|| sum_t / n_t as f64);
    Ok(d)
}

#[allow(clippy::too_many_arguments)]
fn run_cell(
    plan: &Plan,
    opts: &RunOptions,
    cell: &Cell,
    data: &LevelData,
    commit: &str,
    dirty: Option<bool>,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Row> {
    let hash = plan.hash(cell.level);
    let lname = cell.level.short_name();
    let first = eval::eval_seeds(plan.protocol.eval_seed, plan.protocol.eval_episodes, None)?.start;
    let Some(method) = cell.method else {
        on_event(Event::Stage {
            index: 0,
            of: 0,
            cell: *cell,
            stage: format!(
                "uniformly random actions on {} episodes",
                plan.protocol.eval_episodes
            ),
            eta_s: None,
        });
        let t0 = Instant::now();
        let recs = random_rollouts(
            cell.level,
            first,
            plan.protocol.eval_episodes,
            plan.protocol.eval_seed,
        );
        let secs = t0.elapsed().as_secs_f64();
        let n = recs.len() as f64;
        let fig = SamplerFigures {
            sampler: RANDOM.into(),
            name: "uniformly random actions".into(),
            episodes: recs.len(),
            seconds: secs,
            caps: vec![
                cap_result(&recs, None),
                cap_result(&recs, Some(data.lisa_cap.steps)),
            ],
            mean_steps: recs.iter().map(|r| r.steps as f64).sum::<f64>() / n,
            mean_return: recs.iter().map(|r| r.ret).sum::<f64>() / n,
            codes_used: None,
            perplexity: None,
            collapsed: None,
            mi_bits: None,
        };
        let unix_s = now_unix();
        return Ok(Row {
            format: ROW_FORMAT.into(),
            version: ROW_VERSION,
            level: cell.level,
            method: RANDOM.into(),
            seed: cell.seed,
            protocol: plan.protocol.name.clone(),
            protocol_hash: hash,
            commit: commit.into(),
            commit_dirty: dirty,
            lcsd_version: env!("CARGO_PKG_VERSION").into(),
            timestamp: rfc3339(unix_s),
            unix_s,
            run_dir: None,
            train: None,
            eval_seconds: secs,
            lisa_cap: data.lisa_cap.clone(),
            eval: vec![fig],
            heldout: None,
            mean_run_length: None,
        });
    };
    let rel = PathBuf::from("runs")
        .join(&hash[..12])
        .join(lname)
        .join(method.name())
        .join(format!("seed{}", cell.seed));
    let run_dir = opts.out.join(&rel);
    let stage = |s: String| Event::Stage {
        index: 0,
        of: 0,
        cell: *cell,
        stage: s,
        eta_s: None,
    };

    // Train, resume, or reuse a finished training.
    let done_path = run_dir.join(TRAIN_DONE);
    let done: Option<TrainDone> = read_cached(&done_path)?;
    let done = match done {
        Some(d) => d,
        None => {
            // An interrupted checkpoint swap is brought back to its stable state first, so a
            // run killed while saving resumes from its newest complete checkpoint.
            if run_dir.is_dir() {
                crate::train::rundir::recover(&run_dir)?;
            }
            let resume_at = CheckpointMeta::load(&run_dir)
                .map(|(_, m)| m.iteration)
                .ok();
            let metrics = run_dir.join("metrics.jsonl");
            let before = metrics_digest(&metrics)?;
            on_event(stage(match resume_at {
                Some(i) => format!("training (resuming at iteration {i})"),
                None => "training".into(),
            }));
            let summary = train(
                &TrainOptions {
                    data: data.train.clone(),
                    out: run_dir.clone(),
                    config: plan.train_config(method, cell.seed),
                    resume: resume_at.is_some(),
                    overwrite: false,
                },
                &mut |p| {
                    if p.iteration % 10 == 0 || p.iteration == p.total_iterations {
                        on_event(Event::Train {
                            done: p.iteration,
                            total: p.total_iterations,
                        })
                    }
                },
            )?;
            let after = metrics_digest(&metrics)?;
            let (transitions, estimated) = match after.transitions_total {
                Some(t) => (t, false),
                None => (
                    (after.mean_transitions.unwrap_or(0.0) * summary.iterations as f64).round()
                        as u64,
                    true,
                ),
            };
            let d = TrainDone {
                figures: TrainFigures {
                    seconds: before.seconds + summary.elapsed_s,
                    seconds_approximate: resume_at.is_some(),
                    iterations: summary.iterations,
                    transitions,
                    transitions_estimated: estimated,
                    stopped_by: summary.stopped_by.to_string(),
                },
                mean_run_length: after.mean_run_length,
            };
            let json = serde_json::to_vec_pretty(&d).map_err(|e| file_err(&done_path, e))?;
            write_atomic(&done_path, &json)?;
            d
        }
    };

    // Evaluate with every sampler (or reuse a matching evaluation). A Decision Transformer
    // has no sampler (it acts by argmax): it is evaluated once, recorded under the slug
    // `DT_SLUG`, with the protocol's first sampler passed along (and ignored).
    let ck = Checkpoint::open(&run_dir).map_err(eval::EvalError::from)?;
    let steps = ck.config().diffusion_steps;
    let dt = ck.config().method.uses_dt();
    let samplers = if dt {
        &plan.samplers[..plan.samplers.len().min(1)]
    } else {
        &plan.samplers[..]
    };
    let mut figures = Vec::new();
    let mut eval_seconds = 0.0;
    for s in samplers {
        let slug = if dt {
            DT_SLUG.to_string()
        } else {
            eval::sampler_slug(s, steps)
        };
        let dir = run_dir.join("eval").join(&slug);
        let reuse = eval::read_summary(&dir.join(eval::SUMMARY_FILE))
            .ok()
            .filter(|x| {
                x.episodes == plan.protocol.eval_episodes
                    && x.seed == plan.protocol.eval_seed
                    && x.first_seed == first
                    && x.train_iteration == ck.meta.iteration
                    && x.sampler == *s
                    && x.level == cell.level
                    && x.rephrase.is_none()
                    && x.lisa_cap.as_ref().map(|c| c.steps) == Some(data.lisa_cap.steps)
            });
        let summary: EvalSummary = match reuse {
            Some(x) => x,
            None => {
                let name = eval::sampler::action_choice_name(ck.config(), s);
                on_event(stage(format!(
                    "evaluating {} episodes ({name})",
                    plan.protocol.eval_episodes
                )));
                let mut o = EvalOptions::new(
                    &run_dir,
                    plan.protocol.eval_episodes,
                    plan.protocol.eval_seed,
                );
                o.level = Some(cell.level);
                o.sampler = Some(*s);
                o.threads = opts.threads;
                o.lisa_cap = Some(data.lisa_cap.steps);
                o.out = Some(dir.clone());
                eval::evaluate_loaded(&ck, &o, &mut |done, total| {
                    on_event(Event::Eval {
                        sampler: name.clone(),
                        done,
                        total,
                    })
                })?
            }
        };
        eval_seconds += summary.elapsed_s;
        figures.push(SamplerFigures {
            sampler: slug,
            name: summary.sampler_name.clone(),
            episodes: summary.episodes,
            seconds: summary.elapsed_s,
            caps: summary.caps.clone(),
            mean_steps: summary.mean_steps,
            mean_return: summary.mean_return,
            codes_used: summary.codebook.as_ref().map(|c| c.used),
            perplexity: summary.codebook.as_ref().map(|c| c.perplexity),
            collapsed: summary.codebook.as_ref().map(|c| c.collapsed),
            mi_bits: summary.skill_word_mi_bits,
        });
    }
    drop(ck);

    // Held-out figures.
    let heldout = match &data.heldout {
        None => None,
        Some(h) => {
            let path = run_dir.join("heldout.json");
            let iteration = done.figures.iterations;
            let cached = read_cached::<eval::DatasetReport>(&path)?
                .filter(|r| r.train_iteration == iteration);
            let r = match cached {
                Some(r) => r,
                None => {
                    on_event(stage(format!("held-out statistics on {}", h.display())));
                    let r = eval::dataset_report(&run_dir, h, None)?;
                    let json = serde_json::to_vec_pretty(&r).map_err(|e| file_err(&path, e))?;
                    write_atomic(&path, &json)?;
                    r
                }
            };
            let n = r.instructions.max(1) as f64;
            Some(HeldoutFigures {
                episodes: r.episodes,
                instructions: r.instructions,
                retrieval_top1: r.retrieval.map(|q| q.top1),
                retrieval_top5: r.retrieval.map(|q| q.top5),
                chance_top1: 1.0 / n,
                chance_top5: (r.instructions.min(5) as f64) / n,
                recon_cosine: r.retrieval.map(|q| q.cosine),
                mi_bits: r.skill_word_mi_bits,
                codes_used: r.codebook.as_ref().map(|c| c.used),
                perplexity: r.codebook.as_ref().map(|c| c.perplexity),
                collapsed: r.codebook.as_ref().map(|c| c.collapsed),
            })
        }
    };
    let unix_s = now_unix();
    Ok(Row {
        format: ROW_FORMAT.into(),
        version: ROW_VERSION,
        level: cell.level,
        method: method.name().into(),
        seed: cell.seed,
        protocol: plan.protocol.name.clone(),
        protocol_hash: hash,
        commit: commit.into(),
        commit_dirty: dirty,
        lcsd_version: env!("CARGO_PKG_VERSION").into(),
        timestamp: rfc3339(unix_s),
        unix_s,
        run_dir: Some(rel.display().to_string()),
        train: Some(done.figures),
        eval_seconds,
        lisa_cap: data.lisa_cap.clone(),
        eval: figures,
        heldout,
        mean_run_length: done.mean_run_length,
    })
}

/// `episodes` episodes of `level` from level seed `first_seed` with actions drawn uniformly from
/// the 7 MiniGrid actions (noise seeded by `seed` and the level seed), in parallel,
/// deterministic: the floor that tells how much of a success rate the step limit alone gives.
pub fn random_rollouts(
    level: Level,
    first_seed: u64,
    episodes: usize,
    seed: u64,
) -> Vec<EpisodeRecord> {
    use crate::env::grid::Action;
    use rayon::prelude::*;
    (0..episodes as u64)
        .into_par_iter()
        .map(|i| {
            let s = first_seed + i;
            let mut env = crate::env::babyai::generate(level, s).env;
            let mut rng = crate::model::ModelRng::new(seed ^ s.wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let mut actions = Vec::new();
            let mut ret = 0.0;
            let outcome = loop {
                let a = Action::from_index(rng.below(7) as u8).unwrap_or(Action::Forward);
                actions.push(a.index());
                let r = env.step(a);
                ret += r.reward;
                if r.reward > 0.0 {
                    break Outcome::Success;
                }
                if r.terminated {
                    break Outcome::Failure;
                }
                if r.truncated {
                    break Outcome::Truncated;
                }
            };
            EpisodeRecord {
                index: i as usize,
                seed: s,
                instruction: env.mission.clone(),
                rephrased: None,
                success: outcome == Outcome::Success,
                outcome,
                steps: actions.len(),
                ret,
                max_steps: env.world.max_steps,
                skills: Vec::new(),
                actions,
            }
        })
        .collect()
}
