//! `lcsd report`: PNG figures from runs and evaluations: training curves of one or more run
//! folders, the skill-word heatmap and the codebook usage chart of an evaluation (or of a
//! stand-alone JSON file, formats in `lcsd::report::input`).

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use lcsd::eval::{
    codebook_stats, read_episodes, read_summary, skill_stats, CodebookStats, EvalSummary, MapNorm,
    SkillWordMap, StopWords, SUMMARY_FILE,
};
use lcsd::report::input::{read_counts_json, read_matrix_json};
use lcsd::report::{codebook_png, curves_png, heatmap_png, CodebookChart, Heatmap};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Subcommand)]
pub enum ReportCmd {
    /// Training curves (losses, codes used, perplexity, MI) of run folders, overlaid.
    Curves(CurvesArgs),
    /// The skill-word correlation map of an evaluation as a heatmap (codes by words).
    Heatmap(HeatmapArgs),
    /// Per-code usage of an evaluation as a bar chart, dead codes marked.
    Codebook(CodebookArgs),
    /// Success of runs' evaluated weight snapshots against optimizer steps and training minutes
    /// (`lcsd train --snapshot-every N`, then `lcsd eval` of each RUN/snapshots/iter-N).
    Snapshots(CurvesArgs),
}

#[derive(Args)]
pub struct CurvesArgs {
    /// Run folders (each with metrics.jsonl, from `lcsd train --out`).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Output PNG.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Figure title (default: "Training curves" and the runs' level).
    #[arg(long)]
    pub title: Option<String>,
    /// Only these panels, by metric key, separated by commas (e.g. `mi_bits,mi_relative_bits`
    /// for the MI curves): loss, ddpm, recon, codebook, commit, codes_used, perplexity, mi_bits,
    /// mi_relative_bits. `report curves` only.
    #[arg(long, value_name = "KEYS")]
    pub panels: Option<String>,
}

/// Where the numbers come from: exactly one of these.
#[derive(Args)]
#[group(required = true, multiple = false)]
pub struct Source {
    /// An evaluation's episodes.jsonl (from `lcsd eval --out`); recounted with the stop words,
    /// its summary.json beside it (when present) gives method, level and codebook size.
    #[arg(long)]
    pub episodes: Option<PathBuf>,
    /// An evaluation's summary.json: its stored skill-word map / codebook statistics.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// A stand-alone JSON file. Heatmap: {"cols": [words], "values": [[row][col]], "rows"?,
    /// "title"?, "row_label"?, "col_label"?, "value_label"?}. Codebook: {"counts": [...],
    /// "title"?, "perplexity"?, "verdict"?} or a heatmap matrix (its row sums).
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Args)]
pub struct HeatmapArgs {
    #[command(flatten)]
    pub source: Source,
    /// Output PNG (with --norm all: NAME-raw.png, NAME-per-code.png, NAME-per-word.png).
    #[arg(short, long)]
    pub out: PathBuf,
    /// raw (counts), per-code (P(word | code)), per-word (P(code | word)) or all three.
    #[arg(long, default_value = "raw")]
    pub norm: String,
    /// Stop words for --episodes, separated by commas (default: SPEC.md §6's for the level).
    #[arg(long)]
    pub stop_words: Option<String>,
    /// Codebook size for --episodes without a summary.json beside it (default: the largest
    /// code seen + 1).
    #[arg(long)]
    pub num_codes: Option<usize>,
    /// Keep only the N most frequent words.
    #[arg(long)]
    pub max_words: Option<usize>,
    /// Leave out codes that were never selected (a smaller map for large codebooks).
    #[arg(long)]
    pub used_codes_only: bool,
    /// Figure title (default: method, level and normalisation).
    #[arg(long)]
    pub title: Option<String>,
}

#[derive(Args)]
pub struct CodebookArgs {
    #[command(flatten)]
    pub source: Source,
    /// Output PNG.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Codebook size for --episodes without a summary.json beside it.
    #[arg(long)]
    pub num_codes: Option<usize>,
    /// Figure title (default: method and level).
    #[arg(long)]
    pub title: Option<String>,
}

pub fn run(cmd: ReportCmd) -> Result<ExitCode> {
    match cmd {
        ReportCmd::Curves(a) => curves(a),
        ReportCmd::Heatmap(a) => heatmap(a),
        ReportCmd::Codebook(a) => codebook(a),
        ReportCmd::Snapshots(a) => snapshots(a),
    }
}

/// Creates the output file's folder and removes the temporary files a killed report left there.
fn ensure_parent(out: &Path) -> Result<()> {
    if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)
            .with_context(|| format!("creating the folder {}", d.display()))?;
    }
    lcsd::tmpfile::sweep_stale(lcsd::tmpfile::parent(out));
    Ok(())
}

/// A short level name: `BabyAI-GoToSeq-v0` -> `GoToSeq`.
fn short_level(level: &str) -> String {
    level
        .trim_start_matches("BabyAI-")
        .split("-v")
        .next()
        .unwrap_or(level)
        .to_string()
}

fn run_level(dir: &Path) -> Option<String> {
    let s = lcsd::limits::read_json_file_bounded(
        &dir.join(lcsd::checkpoint::layout::CKPT)
            .join(lcsd::checkpoint::layout::META_FILE),
    )
    .ok()?;
    let v: serde_json::Value = serde_json::from_str(&s).ok()?;
    v.get("data")?.get("level")?.as_str().map(short_level)
}

fn curves(a: CurvesArgs) -> Result<ExitCode> {
    let keys: Option<Vec<String>> = a.panels.as_ref().map(|p| {
        p.split(',')
            .map(|k| k.trim().to_string())
            .filter(|k| !k.is_empty())
            .collect()
    });
    let panels = lcsd::report::run_curves_of(&a.runs, keys.as_deref())?;
    let title = a.title.unwrap_or_else(|| {
        let levels: Vec<String> = a.runs.iter().filter_map(|d| run_level(d)).collect();
        match levels.first() {
            Some(l) if levels.len() == a.runs.len() && levels.iter().all(|x| x == l) => {
                format!("Training curves · {l}")
            }
            _ => "Training curves".to_string(),
        }
    });
    ensure_parent(&a.out)?;
    curves_png(&a.out, &title, &panels)?;
    println!(
        "wrote {} ({} panels, {} run{})",
        a.out.display(),
        panels.len(),
        a.runs.len(),
        if a.runs.len() == 1 { "" } else { "s" }
    );
    Ok(ExitCode::SUCCESS)
}

/// An evaluation's figures: its summary (when known) and the map and codebook statistics.
struct Evaluated {
    summary: Option<EvalSummary>,
    map: SkillWordMap,
    codebook: CodebookStats,
    episodes: usize,
    stop: Vec<String>,
}

fn summary_beside(episodes: &Path) -> Result<Option<EvalSummary>> {
    let p = episodes.with_file_name(SUMMARY_FILE);
    if !p.exists() {
        return Ok(None);
    }
    // The episodes are read separately (and may be a different file name).
    let text = lcsd::limits::read_json_file_bounded(&p)
        .with_context(|| format!("reading {}", p.display()))?;
    let s: EvalSummary = serde_json::from_str(&text)
        .with_context(|| format!("{}: not an evaluation summary", p.display()))?;
    Ok(Some(s))
}

fn from_episodes(
    path: &Path,
    num_codes: Option<usize>,
    stop_words: Option<&str>,
) -> Result<Evaluated> {
    let records = read_episodes(path)?;
    let summary = summary_beside(path)?;
    let (num_codes, key) = match (
        num_codes,
        summary.as_ref().and_then(|s| s.codebook.as_ref()),
    ) {
        (Some(m), _) => (m, "--num-codes".to_string()),
        (None, Some(cb)) => (
            cb.num_codes(),
            format!(
                "{}: codebook.counts (entries)",
                path.with_file_name(SUMMARY_FILE).display()
            ),
        ),
        (None, None) => (
            records
                .iter()
                .flat_map(|r| r.skills.iter().map(|s| s.0 as usize + 1))
                .max()
                .unwrap_or(0),
            format!("{}: the largest skill id + 1", path.display()),
        ),
    };
    // The skill-word map holds a row per code: bounded before it is allocated.
    check_num_codes(&key, num_codes)?;
    if records.iter().all(|r| r.skills.is_empty()) {
        bail!(
            "{}: the episodes have no skills (a method without a codebook, e.g. lang-diffusion): no skill map or codebook chart to draw",
            path.display()
        );
    }
    if num_codes == 0 {
        bail!("{}: no skill codes were selected", path.display());
    }
    let stop = match (stop_words, &summary) {
        (Some(l), _) => StopWords::parse(l),
        (None, Some(s)) => StopWords::for_level(&s.level),
        (None, None) => StopWords::parse("the,a,to"),
    };
    let (codebook, map) =
        skill_stats(&records, num_codes, &stop).with_context(|| path.display().to_string())?;
    Ok(Evaluated {
        summary,
        map,
        codebook,
        episodes: records.len(),
        stop: stop.words().map(str::to_string).collect(),
    })
}

fn from_summary(path: &Path) -> Result<Evaluated> {
    let s = read_summary(path)?;
    let why = s
        .not_applicable
        .clone()
        .unwrap_or_else(|| "not recorded".into());
    let (Some(map), Some(codebook)) = (s.skill_word_map.clone(), s.codebook.clone()) else {
        bail!(
            "{}: the evaluation has no skill statistics ({why})",
            path.display()
        );
    };
    check_num_codes(
        &format!("{}: skill_word_map.num_codes", path.display()),
        map.num_codes,
    )?;
    check_summary_map(path, &map, &codebook)?;
    Ok(Evaluated {
        episodes: s.episodes,
        stop: s.stop_words.clone(),
        summary: Some(s),
        map,
        codebook,
    })
}

/// A codebook size read from `key` (a flag or a file's field): at most
/// [`lcsd::limits::MAX_NUM_CODES`].
fn check_num_codes(key: &str, num_codes: usize) -> Result<()> {
    lcsd::limits::check_count(
        key,
        num_codes as u64,
        lcsd::limits::MAX_NUM_CODES as u64,
        "MAX_NUM_CODES",
    )?;
    Ok(())
}

/// A summary's skill-word map must be `num_codes` rows of one count per word, and its codebook
/// `num_codes` counts: a hand-edited or truncated `summary.json` is refused naming the field.
fn check_summary_map(path: &Path, map: &SkillWordMap, codebook: &CodebookStats) -> Result<()> {
    let p = path.display();
    if map.counts.len() != map.num_codes {
        bail!(
            "{p}: skill_word_map.counts has {} rows but skill_word_map.num_codes is {}",
            map.counts.len(),
            map.num_codes
        );
    }
    if let Some((i, r)) = map
        .counts
        .iter()
        .enumerate()
        .find(|(_, r)| r.len() != map.words.len())
    {
        bail!(
            "{p}: skill_word_map.counts[{i}] has {} counts for {} words (skill_word_map.words)",
            r.len(),
            map.words.len()
        );
    }
    if codebook.counts.len() != map.num_codes {
        bail!(
            "{p}: codebook.counts has {} entries but skill_word_map.num_codes is {}",
            codebook.counts.len(),
            map.num_codes
        );
    }
    Ok(())
}

fn load_evaluated(
    src: &Source,
    num_codes: Option<usize>,
    stop: Option<&str>,
) -> Result<Option<Evaluated>> {
    Ok(match (&src.episodes, &src.summary) {
        (Some(p), _) => Some(from_episodes(p, num_codes, stop)?),
        (None, Some(p)) => Some(from_summary(p)?),
        _ => None,
    })
}

/// The paper's name of a method preset, for titles (the experiment table's names; checkpoints
/// from before the Diffusion-LISA rename say `lisa`).
fn display_method(m: &str) -> String {
    lcsd::experiment::method_label(m).to_string()
}

/// "LCSD · GoToSeq" from a summary.
fn who(s: Option<&EvalSummary>) -> Option<String> {
    s.map(|s| format!("{} · {}", display_method(&s.method), short_level(&s.level)))
}

fn parse_norms(s: &str) -> Result<Vec<MapNorm>> {
    if s == "all" {
        return Ok(MapNorm::ALL.to_vec());
    }
    Ok(vec![s
        .parse::<MapNorm>()
        .map_err(|e| anyhow::anyhow!("--norm: {e} (or all)"))?])
}

/// `map.png` -> `map-per-code.png` when several normalisations are written.
fn out_for(out: &Path, norm: MapNorm, several: bool) -> PathBuf {
    if !several {
        return out.to_path_buf();
    }
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = out
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "png".into());
    out.with_file_name(format!("{stem}-{}.{ext}", norm.name()))
}

fn heatmap(a: HeatmapArgs) -> Result<ExitCode> {
    let norms = parse_norms(&a.norm)?;
    if a.source.json.is_some() && a.stop_words.is_some() {
        bail!("--stop-words applies to --episodes only (a --json matrix is drawn as given)");
    }
    // (row labels, column labels, counts matrix, default title, subtitle).
    let (rows, cols, counts, head, sub, given_label) =
        match load_evaluated(&a.source, a.num_codes, a.stop_words.as_deref())? {
            Some(ev) => {
                if ev.map.is_empty() {
                    bail!(
                    "the skill-word map is empty ({} episodes, no word counted): nothing to draw",
                    ev.episodes
                );
                }
                let rows: Vec<String> = (0..ev.map.num_codes).map(|i| format!("z{i}")).collect();
                let counts: Vec<Vec<f64>> = ev
                    .map
                    .counts
                    .iter()
                    .map(|r| r.iter().map(|&c| c as f64).collect())
                    .collect();
                let mut sub = format!("{} evaluation episodes", ev.episodes);
                if let Some(s) = &ev.summary {
                    sub.push_str(&format!(
                        " · {} · seeds {}..{}",
                        s.sampler_name,
                        s.first_seed,
                        s.first_seed + s.episodes as u64
                    ));
                    if let Some(mi) = s.skill_word_mi_bits {
                        sub.push_str(&format!(" · MI(code; word) {mi:.3} bits"));
                    }
                }
                if !ev.stop.is_empty() {
                    sub.push_str(&format!(" · stop words: {}", ev.stop.join(", ")));
                }
                let head = who(ev.summary.as_ref()).unwrap_or_else(|| "skill-word map".into());
                (rows, ev.map.words.clone(), counts, head, Some(sub), None)
            }
            None => {
                let p = a.source.json.as_ref().expect("clap requires one source");
                let h = read_matrix_json(p)?;
                let head = if h.title.is_empty() {
                    p.file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_default()
                } else {
                    h.title.clone()
                };
                (h.rows, h.cols, h.values, head, None, Some(h.value_label))
            }
        };
    // Selections: the most frequent words, the codes ever selected.
    let mut keep_cols: Vec<usize> = (0..cols.len()).collect();
    if let Some(n) = a.max_words {
        let mut by_total: Vec<(usize, f64)> = keep_cols
            .iter()
            .map(|&j| {
                (
                    j,
                    counts
                        .iter()
                        .map(|r| r.get(j).copied().unwrap_or(0.0))
                        .sum(),
                )
            })
            .collect();
        by_total.sort_by(|x, y| y.1.total_cmp(&x.1).then(x.0.cmp(&y.0)));
        keep_cols = by_total
            .into_iter()
            .take(n.max(1))
            .map(|(j, _)| j)
            .collect();
        keep_cols.sort_unstable();
    }
    let keep_rows: Vec<usize> = (0..rows.len())
        .filter(|&i| !a.used_codes_only || counts[i].iter().any(|v| *v != 0.0))
        .collect();
    let dropped_rows = rows.len() - keep_rows.len();

    ensure_parent(&a.out)?;
    for norm in &norms {
        let what = match norm {
            MapNorm::Raw => "skill-word counts",
            MapNorm::PerCode => "P(word | code), normalised per code",
            MapNorm::PerWord => "P(code | word), normalised per word",
        };
        let mut title = a
            .title
            .clone()
            .unwrap_or_else(|| format!("{head} · {what}"));
        let mut notes: Vec<String> = sub.iter().cloned().collect();
        if dropped_rows > 0 {
            notes.push(format!("{dropped_rows} never-selected codes left out"));
        }
        if keep_cols.len() < cols.len() {
            notes.push(format!(
                "the {} most frequent of {} words",
                keep_cols.len(),
                cols.len()
            ));
        }
        if !notes.is_empty() && a.title.is_none() {
            title.push('\n');
            title.push_str(&notes.join(" · "));
        }
        // Normalise over the whole map, then select, so P(code | word) still sums over all codes.
        let mut h =
            Heatmap::skill_words(title, rows.clone(), cols.clone(), &counts, (*norm).into())
                .select(&keep_rows, &keep_cols);
        if let (Some(l), MapNorm::Raw) = (&given_label, norm) {
            h.value_label = l.clone();
        }
        let out = out_for(&a.out, *norm, norms.len() > 1);
        heatmap_png(&out, &h)?;
        println!(
            "wrote {} ({} codes x {} words, {})",
            out.display(),
            h.rows.len(),
            h.cols.len(),
            norm.name()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The evaluator's verdict without the figures the chart's subtitle already shows ("healthy",
/// "under-used"); a collapse keeps its reasons (which code carries how much).
fn verdict_head(v: &str) -> String {
    if v.starts_with("index collapse") {
        return v.to_string();
    }
    v.split(':').next().unwrap_or(v).trim().to_string()
}

fn codebook(a: CodebookArgs) -> Result<ExitCode> {
    let chart = match load_evaluated(&a.source, a.num_codes, None)? {
        Some(ev) => {
            let head = who(ev.summary.as_ref()).unwrap_or_else(|| "evaluation".into());
            let title = a.title.clone().unwrap_or_else(|| {
                format!(
                    "{head} · codebook usage\n{} evaluation episodes",
                    ev.episodes
                )
            });
            CodebookChart {
                title,
                counts: ev.codebook.counts.clone(),
                perplexity: Some(ev.codebook.perplexity),
                // The verdict's head ("healthy", "index collapse"); the chart's own subtitle
                // already gives the figures the rest of it repeats.
                verdict: Some(verdict_head(&ev.codebook.verdict)),
            }
        }
        None => {
            let p = a.source.json.as_ref().expect("clap requires one source");
            let mut c = read_counts_json(p)?;
            if let Some(t) = &a.title {
                c.title = t.clone();
            } else if c.title.is_empty() {
                c.title = "codebook usage".into();
            }
            if c.verdict.is_none() && c.counts.iter().any(|n| *n > 0) {
                c.verdict = Some(verdict_head(&codebook_stats(&c.counts).verdict));
            }
            c
        }
    };
    ensure_parent(&a.out)?;
    codebook_png(&a.out, &chart)?;
    let used = chart.counts.iter().filter(|n| **n > 0).count();
    println!(
        "wrote {} ({} codes, {used} used)",
        a.out.display(),
        chart.counts.len()
    );
    Ok(ExitCode::SUCCESS)
}

fn snapshots(a: CurvesArgs) -> Result<ExitCode> {
    if a.panels.is_some() {
        anyhow::bail!("--panels applies to `lcsd report curves`, not to `report snapshots`");
    }
    let panels = lcsd::report::snapshots::snapshot_curves(&a.runs)?;
    let title = a
        .title
        .unwrap_or_else(|| "Success against training length".to_string());
    ensure_parent(&a.out)?;
    curves_png(&a.out, &title, &panels)?;
    for (run, c) in a.runs.iter().zip(&panels[0].curves) {
        let pts: Vec<String> = c
            .points
            .iter()
            .map(|(x, y)| format!("{x:.0}: {y:.1}%"))
            .collect();
        println!("{}: {}", run.display(), pts.join(", "));
    }
    println!("wrote {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
