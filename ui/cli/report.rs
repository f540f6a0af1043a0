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
use lcsd::report::{
    codebook_png, comparable, compare_png, curves_png, embedding_png, heatmap_png, CodebookChart,
    CompareColumn, Embedding, FigureTitle, Heatmap,
};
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
    /// A 2-D projection (PCA) of the codebook vectors and a seeded sample of the skill encoder's
    /// outputs on a dataset, coloured by code, dead codes marked: the picture of index collapse.
    Embeddings(EmbeddingsArgs),
    /// Two checkpoints on one dataset side by side in one PNG: codebook usage, perplexity, MI,
    /// retrieval and the skill-word map (PMI).
    Compare(CompareArgs),
}

#[derive(Args)]
pub struct EmbeddingsArgs {
    /// The checkpoint (a run folder or its ckpt/).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The dataset whose demonstrations are encoded.
    #[arg(long)]
    pub data: PathBuf,
    /// Output PNG.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Encoder outputs to sample (skill-choosing steps, uniformly).
    #[arg(long, default_value_t = 2000)]
    pub sample: usize,
    /// The sample's seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Figure title (default: method, level, checkpoint and data).
    #[arg(long)]
    pub title: Option<String>,
}

#[derive(Args)]
pub struct CompareArgs {
    /// The two checkpoints, in column order: --checkpoint A --checkpoint B.
    #[arg(long, num_args = 1, required = true)]
    pub checkpoint: Vec<PathBuf>,
    /// The dataset both are measured on (the level they were trained on).
    #[arg(long)]
    pub data: PathBuf,
    /// Output PNG.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Figure title (default: level, data and episodes).
    #[arg(long)]
    pub title: Option<String>,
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
    /// Output PNG (with --norm all: NAME-raw.png, NAME-per-code.png, NAME-per-word.png,
    /// NAME-lift.png, NAME-pmi.png).
    #[arg(short, long)]
    pub out: PathBuf,
    /// raw (counts), per-code (P(word | code)), per-word (P(code | word)), lift (P(word | code) /
    /// P(word)), pmi (log2 of the lift in bits: the words that belong to a code, not the frequent
    /// ones; rows and columns under 20 counts at 0, zero counts at -4 bits) or all.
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
        ReportCmd::Embeddings(a) => embeddings(a),
        ReportCmd::Compare(a) => compare(a),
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

fn run_level(dir: &Path) -> Option<String> {
    let s = lcsd::limits::read_json_file_bounded(
        &dir.join(lcsd::checkpoint::layout::CKPT)
            .join(lcsd::checkpoint::layout::META_FILE),
    )
    .ok()?;
    let v: serde_json::Value = serde_json::from_str(&s).ok()?;
    v.get("data")?.get("level")?.as_str().map(str::to_string)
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
        let t = FigureTitle::new("training curves");
        match levels.first() {
            Some(l) if levels.len() == a.runs.len() && levels.iter().all(|x| x == l) => {
                t.level(l.as_str())
            }
            _ => t,
        }
        .text()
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
        (None, Some(s)) => StopWords::for_level(s.level),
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

/// The title scheme's parts an evaluation's summary gives: method, level and checkpoint.
fn titled(what: &str, s: Option<&EvalSummary>) -> FigureTitle {
    let t = FigureTitle::new(what);
    match s {
        Some(s) => t
            .method(s.method.as_str())
            .level(s.level.gym_id())
            .checkpoint(s.checkpoint.as_str(), Some(s.train_iteration)),
        None => t,
    }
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
    // (row labels, column labels, counts matrix, the title's parts, the JSON's value label).
    let (rows, cols, counts, base, given_label) =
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
                let mut t = titled("skill-word map", ev.summary.as_ref())
                    .note(format!("{} evaluation episodes", ev.episodes));
                if let Some(s) = &ev.summary {
                    t = t.note(format!(
                        "{} · seeds {}..{}",
                        s.sampler_name,
                        s.first_seed,
                        s.first_seed + s.episodes as u64
                    ));
                    if let Some(mi) = s.skill_word_mi_bits {
                        t = t.note(format!("MI(code; word) {mi:.3} bits"));
                    }
                }
                if !ev.stop.is_empty() {
                    t = t.note(format!("stop words: {}", ev.stop.join(", ")));
                }
                (rows, ev.map.words.clone(), counts, t, None)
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
                (
                    h.rows,
                    h.cols,
                    h.values,
                    FigureTitle::new(head),
                    Some(h.value_label),
                )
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
    let mut base = base;
    if dropped_rows > 0 {
        base = base.note(format!("{dropped_rows} never-selected codes left out"));
    }
    if keep_cols.len() < cols.len() {
        base = base.note(format!(
            "the {} most frequent of {} words",
            keep_cols.len(),
            cols.len()
        ));
    }
    for norm in &norms {
        // A JSON matrix drawn raw keeps its own value label, so its title names no scale.
        let title = a
            .title
            .clone()
            .unwrap_or_else(|| match (&given_label, norm) {
                (Some(_), MapNorm::Raw) => base.text(),
                _ => base.clone().norm(*norm).text(),
            });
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
            let title = a.title.clone().unwrap_or_else(|| {
                titled("codebook usage", ev.summary.as_ref())
                    .note(format!("{} evaluation episodes", ev.episodes))
                    .text()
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
        .unwrap_or_else(|| FigureTitle::new("success against training length").text());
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

fn embeddings(a: EmbeddingsArgs) -> Result<ExitCode> {
    if a.sample == 0 {
        bail!("--sample must be at least 1");
    }
    let ck = lcsd::checkpoint::Checkpoint::open(&a.checkpoint)?;
    let ds = lcsd::data::Dataset::open(&a.data)?;
    let sample = lcsd::eval::encoder_sample(&ck.policy, &ds, &ck.cache, a.sample, a.seed)
        .with_context(|| format!("{} on {}", a.checkpoint.display(), a.data.display()))?;
    let e = Embedding::project(&sample)?;
    let dead = e.codes.iter().filter(|c| c.dead).count();
    let title = a.title.clone().unwrap_or_else(|| {
        FigureTitle::new("embeddings (PCA)")
            .method(ck.meta.method.as_str())
            .level(ds.level().gym_id())
            .checkpoint(a.checkpoint.display().to_string(), Some(ck.meta.iteration))
            .dataset(a.data.display().to_string())
            .note(format!(
                "{} sampled steps (seed {})",
                e.points.len(),
                a.seed
            ))
            .text()
    });
    ensure_parent(&a.out)?;
    embedding_png(&a.out, &title, &e)?;
    println!(
        "wrote {} ({} points, {} codes, {dead} dead; PC1 {:.1}%, PC2 {:.1}% of variance)",
        a.out.display(),
        e.points.len(),
        e.codes.len(),
        100.0 * e.explained[0],
        100.0 * e.explained[1]
    );
    Ok(ExitCode::SUCCESS)
}

fn compare(a: CompareArgs) -> Result<ExitCode> {
    let [pa, pb] = a.checkpoint.as_slice() else {
        bail!(
            "--checkpoint: give exactly two checkpoints to compare (got {})",
            a.checkpoint.len()
        );
    };
    let (_, ma) = lcsd::checkpoint::CheckpointMeta::load(pa)?;
    let (_, mb) = lcsd::checkpoint::CheckpointMeta::load(pb)?;
    let ds = lcsd::data::Dataset::open(&a.data)?;
    let (na, nb) = (pa.display().to_string(), pb.display().to_string());
    if let Some(why) = comparable((&na, &ma), (&nb, &mb), ds.level()) {
        bail!("cannot compare: {why}");
    }
    let mut columns = Vec::new();
    for p in [pa, pb] {
        let r = lcsd::eval::dataset_report(p, &a.data, None)
            .with_context(|| format!("{} on {}", p.display(), a.data.display()))?;
        columns.push(
            CompareColumn::of_report(&r).map_err(|e| anyhow::anyhow!("cannot compare: {e}"))?,
        );
    }
    let title = a.title.clone().unwrap_or_else(|| {
        FigureTitle::new("two checkpoints compared")
            .level(ds.level().gym_id())
            .dataset(a.data.display().to_string())
            .note(format!(
                "{} episodes, {} steps",
                ds.len_episodes(),
                ds.len_steps()
            ))
            .text()
    });
    ensure_parent(&a.out)?;
    compare_png(&a.out, &title, &columns)?;
    for (p, c) in [pa, pb].iter().zip(&columns) {
        println!("{}: {}", p.display(), c.stats.join(" · "));
    }
    println!("wrote {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
