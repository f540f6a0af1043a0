//! The codebook usage chart: one bar of selections per code (`z0`..`zM-1`), codes never selected
//! marked with a red × and a red label, a dashed line at the uniform share, and the title block
//! saying codes used, perplexity and the collapse verdict.

use super::render::{
    draw_err, fmt_tick, max_width, nice_ticks, text, text_up, text_width, write_atomic, Align,
    Area, Canvas, DEAD_RED, GREY, INK, LIGHT, PALETTE,
};
use super::{CodebookChart, ReportError};
use plotters::prelude::*;
use std::path::Path;

const MARGIN: i32 = 28;
const TITLE: f64 = 24.0;
const SUBTITLE: f64 = 17.0;
const AXIS: f64 = 19.0;
const TICK: f64 = 16.0;
const PLOT_H: i32 = 380;

/// Renders `c` and writes it to `path` as a PNG (atomically).
pub fn codebook_png(path: &Path, c: &CodebookChart) -> Result<(), ReportError> {
    let bytes = codebook_png_bytes(c)?;
    write_atomic(path, &bytes)
}

/// Renders `c` into PNG bytes (what [`codebook_png`] writes).
pub fn codebook_png_bytes(c: &CodebookChart) -> Result<Vec<u8>, ReportError> {
    codebook_canvas(c)?.to_png()
}

/// Renders `c` onto a canvas of its own size (a figure, or a part of the comparison figure).
pub(crate) fn codebook_canvas(c: &CodebookChart) -> Result<Canvas, ReportError> {
    validate(c)?;
    let l = Layout::new(c);
    let mut canvas = Canvas::new(l.width, l.height)?;
    canvas.draw(|root| draw(root, c, &l))?;
    Ok(canvas)
}

/// The pixel size `codebook_png` gives `c`.
pub fn codebook_dimensions(c: &CodebookChart) -> Result<(u32, u32), ReportError> {
    validate(c)?;
    let l = Layout::new(c);
    Ok((l.width, l.height))
}

fn validate(c: &CodebookChart) -> Result<(), ReportError> {
    if c.counts.is_empty() {
        return Err(ReportError::Invalid(
            "codebook chart: no codes (the counts are empty)".into(),
        ));
    }
    if c.counts.iter().all(|n| *n == 0) {
        return Err(ReportError::Invalid(format!(
            "codebook chart: all {} codes have zero selections (no episodes or no steps were evaluated)",
            c.counts.len()
        )));
    }
    if let Some(p) = c.perplexity {
        if !p.is_finite() {
            return Err(ReportError::Invalid(format!(
                "codebook chart: perplexity is {p} (must be finite)"
            )));
        }
    }
    Ok(())
}

/// `exp(H)` of the normalised counts.
pub(crate) fn perplexity(counts: &[u64]) -> f64 {
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return 0.0;
    }
    let h: f64 = counts
        .iter()
        .filter(|n| **n > 0)
        .map(|n| {
            let p = *n as f64 / total as f64;
            -p * p.ln()
        })
        .sum();
    h.exp()
}

struct Layout {
    width: u32,
    height: u32,
    title_lines: Vec<(String, f64, bool)>,
    slot: i32,
    plot_x: i32,
    plot_y: i32,
    plot_w: i32,
    y_ticks: Vec<(f64, String)>,
    y_max: f64,
    rotate_labels: bool,
    label_h: i32,
    count_font: Option<f64>,
    xlabel_w: i32,
}

const X_LABEL: &str = "skill code";
const X_LABEL_DEAD: &str = "skill code  (red ×: dead, never selected)";

fn code_label(i: usize) -> String {
    format!("z{i}")
}

impl Layout {
    fn new(c: &CodebookChart) -> Self {
        let m = c.counts.len();
        let total: u64 = c.counts.iter().sum();
        let used = c.counts.iter().filter(|n| **n > 0).count();
        let ppl = c.perplexity.unwrap_or_else(|| perplexity(&c.counts));
        let mut sub = format!(
            "{used} of {m} codes used · {} dead · perplexity {ppl:.2} (max {m}) · {total} selections",
            m - used,
        );
        if let Some(v) = &c.verdict {
            sub.push_str(&format!(" · verdict: {v}"));
        }
        let mut title_lines: Vec<(String, f64, bool)> = c
            .title
            .lines()
            .enumerate()
            .map(|(i, s)| (s.to_string(), if i == 0 { TITLE } else { SUBTITLE }, i == 0))
            .collect();
        title_lines.push((sub, SUBTITLE, false));
        let title_h: i32 = title_lines
            .iter()
            .map(|(_, s, _)| (s * 1.45).round() as i32)
            .sum::<i32>()
            + 14;
        let title_w = title_lines
            .iter()
            .map(|(t, s, b)| text_width(t, *s, *b))
            .max()
            .unwrap_or(0) as i32;

        let slot = (1000 / m as i32).clamp(14, 64);
        let max = *c.counts.iter().max().unwrap_or(&1) as f64;
        // Headroom above the tallest bar for its count.
        let (ticks, step) = nice_ticks(0.0, max * 1.08, 5);
        let y_max = *ticks.last().unwrap_or(&1.0);
        let y_ticks: Vec<(f64, String)> = ticks.iter().map(|t| (*t, fmt_tick(*t, step))).collect();
        let tick_w = max_width(y_ticks.iter().map(|(_, s)| s.as_str()), TICK, false) as i32;
        let widest_label = text_width(&code_label(m - 1), TICK, false) as i32;
        let rotate_labels = widest_label + 6 > slot;
        let label_h = if rotate_labels {
            widest_label + 12
        } else {
            (TICK * 1.6) as i32
        };
        let count_font = {
            let f = 12.0;
            let w = max_width(
                c.counts
                    .iter()
                    .map(|n| n.to_string())
                    .collect::<Vec<_>>()
                    .iter()
                    .map(String::as_str),
                f,
                false,
            ) as i32;
            (w + 2 <= slot).then_some(f)
        };
        let axis_h = (AXIS * 1.3).round() as i32;
        let plot_x = MARGIN + axis_h + 8 + tick_w + 10;
        let plot_y = MARGIN + title_h;
        let plot_w = slot * m as i32;
        let xlabel_w = text_width(X_LABEL_DEAD, AXIS, false) as i32;
        let width = (plot_x + plot_w.max(xlabel_w) + MARGIN + 70).max(title_w + 2 * MARGIN);
        let height = plot_y + PLOT_H + label_h + axis_h + MARGIN;
        Layout {
            width: width as u32,
            height: height as u32,
            title_lines,
            slot,
            plot_x,
            plot_y,
            plot_w,
            y_ticks,
            y_max,
            rotate_labels,
            label_h,
            count_font,
            xlabel_w,
        }
    }

    fn y(&self, v: f64) -> i32 {
        self.plot_y + PLOT_H - (v / self.y_max * PLOT_H as f64).round() as i32
    }
}

fn draw(root: &Area<'_>, c: &CodebookChart, l: &Layout) -> Result<(), ReportError> {
    root.fill(&WHITE).map_err(draw_err)?;
    let mut y = MARGIN;
    for (s, size, bold) in &l.title_lines {
        let line_h = (size * 1.45).round() as i32;
        text(
            root,
            s,
            (l.width as i32 / 2, y + line_h / 2),
            *size,
            *bold,
            INK,
            Align::Center,
        )?;
        y += line_h;
    }

    let (x0, x1) = (l.plot_x, l.plot_x + l.plot_w);
    let base = l.plot_y + PLOT_H;
    // Horizontal grid lines and y ticks.
    for (v, s) in &l.y_ticks {
        let ty = l.y(*v);
        root.draw(&PathElement::new(
            vec![(x0, ty), (x1, ty)],
            LIGHT.stroke_width(1),
        ))
        .map_err(draw_err)?;
        root.draw(&PathElement::new(
            vec![(x0 - 5, ty), (x0, ty)],
            GREY.stroke_width(1),
        ))
        .map_err(draw_err)?;
        text(root, s, (x0 - 9, ty), TICK, false, INK, Align::Right)?;
    }

    let bar = PALETTE[0];
    let s = l.slot;
    let bw = ((s as f64 * 0.72).round() as i32).max(s - 8).max(4);
    for (i, n) in c.counts.iter().enumerate() {
        let xs = x0 + i as i32 * s;
        let xc = xs + s / 2;
        let dead = *n == 0;
        if dead {
            // A faint red band down the slot and a red × on the baseline.
            root.draw(&Rectangle::new(
                [(xs + 1, l.plot_y), (xs + s - 2, base - 1)],
                DEAD_RED.mix(0.07).filled(),
            ))
            .map_err(draw_err)?;
            let r = (s / 4).clamp(4, 9);
            let cy = base - r - 3;
            for (a, b) in [((-r, -r), (r, r)), ((-r, r), (r, -r))] {
                root.draw(&PathElement::new(
                    vec![(xc + a.0, cy + a.1), (xc + b.0, cy + b.1)],
                    DEAD_RED.stroke_width(2),
                ))
                .map_err(draw_err)?;
            }
        } else {
            let top = l.y(*n as f64).min(base - 1);
            root.draw(&Rectangle::new(
                [(xc - bw / 2, top), (xc - bw / 2 + bw - 1, base - 1)],
                bar.filled(),
            ))
            .map_err(draw_err)?;
            if let Some(f) = l.count_font {
                text(
                    root,
                    &n.to_string(),
                    (xc, top - 9),
                    f,
                    false,
                    GREY,
                    Align::Center,
                )?;
            }
        }
        let color = if dead { DEAD_RED } else { INK };
        let label = code_label(i);
        if l.rotate_labels {
            text_up(
                root,
                &label,
                (xc, base + 8),
                TICK,
                false,
                color,
                Align::Right,
            )?;
        } else {
            text(
                root,
                &label,
                (xc, base + l.label_h / 2 + 2),
                TICK,
                false,
                color,
                Align::Center,
            )?;
        }
    }

    // Uniform share: what every code would get if usage were even.
    let total: u64 = c.counts.iter().sum();
    let uni = total as f64 / c.counts.len() as f64;
    let uy = l.y(uni);
    let mut xs = x0;
    while xs < x1 {
        let xe = (xs + 8).min(x1);
        root.draw(&PathElement::new(
            vec![(xs, uy), (xe, uy)],
            RGBColor(60, 60, 60).stroke_width(1),
        ))
        .map_err(draw_err)?;
        xs += 14;
    }
    text(
        root,
        "uniform",
        (x1 + 6, uy),
        14.0,
        false,
        GREY,
        Align::Left,
    )?;

    // Axes.
    root.draw(&PathElement::new(
        vec![(x0, l.plot_y), (x0, base), (x1, base)],
        INK.stroke_width(1),
    ))
    .map_err(draw_err)?;
    let axis_h = (AXIS * 1.3).round() as i32;
    text_up(
        root,
        "selections",
        (MARGIN + axis_h / 2, l.plot_y + PLOT_H / 2),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;
    let dead = c.counts.iter().filter(|n| **n == 0).count();
    text(
        root,
        if dead > 0 { X_LABEL_DEAD } else { X_LABEL },
        (
            x0 + l.plot_w.max(l.xlabel_w) / 2,
            base + l.label_h + axis_h / 2 + 4,
        ),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;
    Ok(())
}
