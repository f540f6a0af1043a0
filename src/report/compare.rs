//! Two (or more) checkpoints on one dataset, side by side in one PNG: per checkpoint a column
//! with its codebook usage bars, its figures (codes used, perplexity, MI, language retrieval
//! against chance) and its skill-word map in PMI. [`comparable`] refuses pairs whose comparison
//! would mean nothing (different levels or text encoders), saying which.

use super::codebook::codebook_canvas;
use super::heatmap::heatmap_canvas;
use super::render::{text, text_width, Align, Canvas, INK};
use super::{CodebookChart, FigureTitle, Heatmap, ReportError};
use crate::checkpoint::CheckpointMeta;
use crate::env::babyai::Level;
use crate::eval::{DatasetReport, MapNorm};
use std::path::Path;

const MARGIN: i32 = 28;
const GAP: i32 = 36;
const TITLE: f64 = 26.0;
const SUBTITLE: f64 = 17.0;
const STATS: f64 = 17.0;
/// Words of the map in each column (the most frequent).
pub const COMPARE_WORDS: usize = 25;

/// One checkpoint's column.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareColumn {
    pub codebook: CodebookChart,
    /// The figures printed between the bars and the map, one line each.
    pub stats: Vec<String>,
    pub map: Heatmap,
}

impl CompareColumn {
    /// The column of a checkpoint's statistics on a dataset ([`crate::eval::dataset_report`]):
    /// usage bars, figures, and the PMI map of its used codes and the [`COMPARE_WORDS`] most
    /// frequent words. An error for a method without skills.
    pub fn of_report(r: &DatasetReport) -> Result<CompareColumn, ReportError> {
        let (Some(cb), Some(map)) = (&r.codebook, &r.skill_word_map) else {
            return Err(ReportError::Invalid(format!(
                "{}: {} has no skills (no codebook or skill-word map): nothing to compare",
                r.checkpoint, r.method
            )));
        };
        let head = |what: &str| {
            FigureTitle::new(what)
                .method(r.method.as_str())
                .checkpoint(r.checkpoint.as_str(), Some(r.train_iteration))
        };
        let verdict = cb
            .verdict
            .split(':')
            .next()
            .unwrap_or("")
            .trim()
            .to_string();
        let codebook = CodebookChart {
            title: head("codebook usage").text(),
            counts: cb.counts.clone(),
            perplexity: Some(cb.perplexity),
            verdict: Some(verdict),
        };
        let mut stats = vec![
            format!(
                "codes used {} of {} · perplexity {:.2} · largest share {:.0}%",
                cb.used,
                cb.num_codes(),
                cb.perplexity,
                100.0 * cb.top_share
            ),
            format!(
                "MI(code; word) {:.3} bits",
                r.skill_word_mi_bits.unwrap_or(0.0)
            ),
        ];
        match &r.retrieval {
            Some(q) => stats.push(format!(
                "retrieval of the instruction: top-1 {:.1}%, top-5 {:.1}% (chance {:.1}%, {:.1}%) · cosine {:.3}",
                100.0 * q.top1,
                100.0 * q.top5,
                100.0 / r.instructions.max(1) as f64,
                100.0 * 5f64.min(r.instructions as f64) / r.instructions.max(1) as f64,
                q.cosine
            )),
            None => stats.push("retrieval: no skill decoder".into()),
        }
        let used: Vec<usize> = (0..map.num_codes)
            .filter(|&k| cb.counts.get(k).is_some_and(|&n| n > 0))
            .collect();
        let words: Vec<usize> = (0..map.words.len().min(COMPARE_WORDS)).collect();
        let mut title = head("skill-word map").norm(MapNorm::Pmi);
        title.checkpoint = None;
        if used.len() < map.num_codes {
            title = title.note(format!(
                "{} never-chosen codes left out",
                map.num_codes - used.len()
            ));
        }
        if words.len() < map.words.len() {
            title = title.note(format!(
                "the {} most frequent of {} words",
                words.len(),
                map.words.len()
            ));
        }
        let map = Heatmap::of_map(title.text(), map, MapNorm::Pmi).select(&used, &words);
        Ok(CompareColumn {
            codebook,
            stats,
            map,
        })
    }
}

/// Why checkpoints `a` and `b` (named `name_a`, `name_b`) cannot be compared on a dataset of
/// level `data_level`: trained on another level than each other or than the data, or reading
/// instructions through different text encoders. `None` when they can.
pub fn comparable(
    (name_a, a): (&str, &CheckpointMeta),
    (name_b, b): (&str, &CheckpointMeta),
    data_level: Level,
) -> Option<String> {
    if a.data.level != b.data.level {
        return Some(format!(
            "{name_a} was trained on {} but {name_b} on {}: skills of different tasks do not compare",
            a.data.level.gym_id(),
            b.data.level.gym_id()
        ));
    }
    if a.data.level != data_level {
        return Some(format!(
            "both checkpoints were trained on {} but the data is {}: compare them on {} data",
            a.data.level.gym_id(),
            data_level.gym_id(),
            a.data.level.gym_id()
        ));
    }
    let (ea, eb) = (&a.text_encoder, &b.text_encoder);
    if ea.fingerprint != eb.fingerprint || ea.dim != eb.dim {
        return Some(format!(
            "{name_a} reads instructions with the text encoder {} ({}-d) but {name_b} with {} ({}-d): their skills and retrieval figures are not comparable",
            ea.name, ea.dim, eb.name, eb.dim
        ));
    }
    None
}

/// Renders the comparison (columns left to right under `title`) and writes it to `path`.
pub fn compare_png(path: &Path, title: &str, columns: &[CompareColumn]) -> Result<(), ReportError> {
    let bytes = compare_png_bytes(title, columns)?;
    super::render::write_atomic(path, &bytes)
}

/// Renders the comparison into PNG bytes (what [`compare_png`] writes).
pub fn compare_png_bytes(title: &str, columns: &[CompareColumn]) -> Result<Vec<u8>, ReportError> {
    if columns.is_empty() {
        return Err(ReportError::Invalid("comparison: no checkpoints".into()));
    }
    let parts: Vec<(Canvas, Canvas)> = columns
        .iter()
        .map(|c| Ok((codebook_canvas(&c.codebook)?, heatmap_canvas(&c.map)?)))
        .collect::<Result<_, ReportError>>()?;
    let line = |size: f64| (size * 1.45).round() as i32;
    let title_lines: Vec<(&str, f64, bool)> = title
        .lines()
        .enumerate()
        .map(|(i, s)| (s, if i == 0 { TITLE } else { SUBTITLE }, i == 0))
        .collect();
    let title_h: i32 = title_lines.iter().map(|(_, s, _)| line(*s)).sum::<i32>() + 12;
    let stats_h = |c: &CompareColumn| c.stats.len() as i32 * line(STATS) + 16;
    let col_w: Vec<i32> = columns
        .iter()
        .zip(&parts)
        .map(|(c, (cb, hm))| {
            let stats_w = c
                .stats
                .iter()
                .map(|s| text_width(s, STATS, false) as i32)
                .max();
            (cb.w as i32)
                .max(hm.w as i32)
                .max(stats_w.unwrap_or(0) + 2 * MARGIN)
        })
        .collect();
    let col_h: Vec<i32> = columns
        .iter()
        .zip(&parts)
        .map(|(c, (cb, hm))| cb.h as i32 + stats_h(c) + hm.h as i32)
        .collect();
    let title_w = title_lines
        .iter()
        .map(|(t, s, b)| text_width(t, *s, *b) as i32)
        .max()
        .unwrap_or(0);
    let width =
        (col_w.iter().sum::<i32>() + GAP * (columns.len() as i32 - 1)).max(title_w + 2 * MARGIN);
    let height = MARGIN + title_h + col_h.iter().max().copied().unwrap_or(0);
    let mut canvas = Canvas::new(width as u32, height as u32)?;
    // Text first (titles, figures), then the parts copied into their places.
    let mut x = 0;
    let mut places = Vec::new();
    for ((c, (cb, _)), w) in columns.iter().zip(&parts).zip(&col_w) {
        let y = MARGIN + title_h;
        places.push((
            x + (w - cb.w as i32) / 2,
            y,
            x,
            y + cb.h as i32 + stats_h(c),
        ));
        x += w + GAP;
    }
    canvas.draw(|root| {
        let mut y = MARGIN;
        for (s, size, bold) in &title_lines {
            text(
                root,
                s,
                (width / 2, y + line(*size) / 2),
                *size,
                *bold,
                INK,
                Align::Center,
            )?;
            y += line(*size);
        }
        for ((c, (cb, _)), &(_, y0, cx, _)) in columns.iter().zip(&parts).zip(&places) {
            let mut y = y0 + cb.h as i32 + 4;
            for s in &c.stats {
                text(
                    root,
                    s,
                    (cx + MARGIN, y + line(STATS) / 2),
                    STATS,
                    false,
                    INK,
                    Align::Left,
                )?;
                y += line(STATS);
            }
        }
        Ok(())
    })?;
    for (((cb, hm), &(cbx, cby, cx, hy)), w) in parts.iter().zip(&places).zip(&col_w) {
        canvas.blit(cb, cbx as u32, cby as u32);
        canvas.blit(hm, (cx + (w - hm.w as i32) / 2) as u32, hy as u32);
    }
    canvas.to_png()
}
