//! The embedding figure: sampled encoder outputs as small dots coloured by their code (the
//! explorer's skill palette), code vectors as large outlined discs with their names, dead codes
//! as hollow crossed rings, equal scales on both axes (distances read true), the explained
//! variance in the axis titles and a legend of the marks and codes on the right.

use super::render::{
    draw_err, fmt_tick, max_width, nice_ticks, rgb, text, text_up, text_width, write_atomic, Align,
    Area, Canvas, DEAD_RED, GREY, INK, LIGHT,
};
use super::{Embedding, ReportError};
use crate::frontend::style::skill_rgb;
use plotters::prelude::*;
use std::path::Path;

const MARGIN: i32 = 28;
const TITLE: f64 = 24.0;
const SUBTITLE: f64 = 17.0;
const AXIS: f64 = 19.0;
const TICK: f64 = 15.0;
const LEGEND: f64 = 15.0;
const ROW: i32 = 22;
const PLOT: i32 = 720;
const DOT: i32 = 3;
const CODE_R: i32 = 9;

/// Renders `e` under `title` (see [`super::FigureTitle`]) and writes it to `path` as a PNG.
pub fn embedding_png(path: &Path, title: &str, e: &Embedding) -> Result<(), ReportError> {
    let bytes = embedding_png_bytes(title, e)?;
    write_atomic(path, &bytes)
}

/// Renders `e` into PNG bytes (what [`embedding_png`] writes).
pub fn embedding_png_bytes(title: &str, e: &Embedding) -> Result<Vec<u8>, ReportError> {
    validate(e)?;
    let l = Layout::new(title, e);
    let mut canvas = Canvas::new(l.width as u32, l.height as u32)?;
    canvas.draw(|root| draw(root, e, &l))?;
    canvas.to_png()
}

fn validate(e: &Embedding) -> Result<(), ReportError> {
    if e.codes.is_empty() {
        return Err(ReportError::Invalid(
            "embedding: no code vectors (a method without a codebook?)".into(),
        ));
    }
    let finite = e.points.iter().all(|p| p.x.is_finite() && p.y.is_finite())
        && e.codes.iter().all(|c| c.x.is_finite() && c.y.is_finite());
    if !finite {
        return Err(ReportError::Invalid(
            "embedding: a projected coordinate is not finite".into(),
        ));
    }
    Ok(())
}

/// One legend row: what is drawn and its text.
enum Mark {
    Dot(RGBColor),
    Code(RGBColor),
    Dead,
}

struct Layout {
    width: i32,
    height: i32,
    title: Vec<(String, f64, bool)>,
    plot_x: i32,
    plot_y: i32,
    /// Data coordinates of the plot's left/bottom corner and data units per pixel.
    x0: f64,
    y0: f64,
    per_px: f64,
    xticks: Vec<(f64, String)>,
    yticks: Vec<(f64, String)>,
    xlabel: String,
    ylabel: String,
    legend_x: i32,
    legend: Vec<(Mark, String)>,
}

impl Layout {
    fn new(title: &str, e: &Embedding) -> Layout {
        let title: Vec<(String, f64, bool)> = title
            .lines()
            .enumerate()
            .map(|(i, s)| (s.to_string(), if i == 0 { TITLE } else { SUBTITLE }, i == 0))
            .collect();
        let title_h: i32 = title
            .iter()
            .map(|(_, s, _)| (s * 1.45).round() as i32)
            .sum::<i32>()
            + 14;
        let title_w = title
            .iter()
            .map(|(t, s, b)| text_width(t, *s, *b) as i32)
            .max()
            .unwrap_or(0);

        // Equal scales: one square range covering every point and code, with a margin.
        let xs = e
            .points
            .iter()
            .map(|p| p.x)
            .chain(e.codes.iter().map(|c| c.x));
        let ys = e
            .points
            .iter()
            .map(|p| p.y)
            .chain(e.codes.iter().map(|c| c.y));
        let (xmin, xmax) = xs.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
        let (ymin, ymax) = ys.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
        let span = (xmax - xmin).max(ymax - ymin).max(1e-9) * 1.1;
        let (xc, yc) = ((xmin + xmax) / 2.0, (ymin + ymax) / 2.0);
        let (x0, y0) = (xc - span / 2.0, yc - span / 2.0);
        let per_px = span / PLOT as f64;
        let ticks = |lo: f64| -> Vec<(f64, String)> {
            let (t, step) = nice_ticks(lo, lo + span, 5);
            t.into_iter()
                .filter(|v| *v >= lo && *v <= lo + span)
                .map(|v| (v, fmt_tick(v, step)))
                .collect()
        };
        let (xticks, yticks) = (ticks(x0), ticks(y0));
        let pc = |i: usize| format!("PC{} ({:.1}% of variance)", i + 1, 100.0 * e.explained[i]);
        let (xlabel, ylabel) = (pc(0), pc(1));

        let used = e.codes.iter().filter(|c| !c.dead).count();
        let mut legend: Vec<(Mark, String)> = vec![
            (
                Mark::Dot(GREY),
                format!(
                    "encoder output ({} of {} steps)",
                    e.points.len(),
                    e.candidates
                ),
            ),
            (Mark::Code(LIGHT), format!("code vector ({used} used)")),
            (
                Mark::Dead,
                format!("dead code ({} never chosen)", e.codes.len() - used),
            ),
        ];
        for c in &e.codes {
            let col = rgb(skill_rgb(c.code));
            legend.push(if c.dead {
                (Mark::Dead, format!("z{}  dead", c.code))
            } else {
                (Mark::Code(col), format!("z{}  {} steps", c.code, c.uses))
            });
        }
        let legend_w = max_width(legend.iter().map(|(_, s)| s.as_str()), LEGEND, false) as i32
            + 2 * CODE_R
            + 10;

        let ytick_w = max_width(yticks.iter().map(|(_, s)| s.as_str()), TICK, false) as i32;
        let axis_h = (AXIS * 1.3).round() as i32;
        let plot_x = MARGIN + axis_h + 8 + ytick_w + 8;
        let plot_y = MARGIN + title_h;
        let legend_x = plot_x + PLOT + 30;
        let width = (legend_x + legend_w + MARGIN).max(title_w + 2 * MARGIN);
        let height = (plot_y + PLOT + 8 + (TICK * 1.4) as i32 + 8 + axis_h + MARGIN)
            .max(plot_y + legend.len() as i32 * ROW + MARGIN);
        Layout {
            width,
            height,
            title,
            plot_x,
            plot_y,
            x0,
            y0,
            per_px,
            xticks,
            yticks,
            xlabel,
            ylabel,
            legend_x,
            legend,
        }
    }

    fn px(&self, x: f64, y: f64) -> (i32, i32) {
        (
            self.plot_x + ((x - self.x0) / self.per_px).round() as i32,
            self.plot_y + PLOT - ((y - self.y0) / self.per_px).round() as i32,
        )
    }
}

fn mark(root: &Area<'_>, m: &Mark, (x, y): (i32, i32), r: i32) -> Result<(), ReportError> {
    match m {
        Mark::Dot(c) => root
            .draw(&Circle::new((x, y), DOT, c.filled()))
            .map_err(draw_err),
        Mark::Code(c) => {
            root.draw(&Circle::new((x, y), r, c.filled()))
                .map_err(draw_err)?;
            root.draw(&Circle::new((x, y), r, INK.stroke_width(2)))
                .map_err(draw_err)
        }
        Mark::Dead => {
            root.draw(&Circle::new((x, y), r, DEAD_RED.stroke_width(2)))
                .map_err(draw_err)?;
            let d = (r as f64 * 0.7) as i32;
            for (a, b) in [
                ((x - d, y - d), (x + d, y + d)),
                ((x - d, y + d), (x + d, y - d)),
            ] {
                root.draw(&PathElement::new(vec![a, b], DEAD_RED.stroke_width(2)))
                    .map_err(draw_err)?;
            }
            Ok(())
        }
    }
}

fn draw(root: &Area<'_>, e: &Embedding, l: &Layout) -> Result<(), ReportError> {
    root.fill(&WHITE).map_err(draw_err)?;
    let mut y = MARGIN;
    for (s, size, bold) in &l.title {
        let h = (size * 1.45).round() as i32;
        text(
            root,
            s,
            (l.width / 2, y + h / 2),
            *size,
            *bold,
            INK,
            Align::Center,
        )?;
        y += h;
    }

    // Frame, grid lines and ticks.
    let (px0, py0, px1, py1) = (l.plot_x, l.plot_y, l.plot_x + PLOT, l.plot_y + PLOT);
    for (v, s) in &l.xticks {
        let (x, _) = l.px(*v, l.y0);
        root.draw(&PathElement::new(
            vec![(x, py0), (x, py1)],
            LIGHT.stroke_width(1),
        ))
        .map_err(draw_err)?;
        text(
            root,
            s,
            (x, py1 + 8 + (TICK * 0.7) as i32),
            TICK,
            false,
            INK,
            Align::Center,
        )?;
    }
    for (v, s) in &l.yticks {
        let (_, y) = l.px(l.x0, *v);
        root.draw(&PathElement::new(
            vec![(px0, y), (px1, y)],
            LIGHT.stroke_width(1),
        ))
        .map_err(draw_err)?;
        text(root, s, (px0 - 8, y), TICK, false, INK, Align::Right)?;
    }
    root.draw(&Rectangle::new(
        [(px0, py0), (px1, py1)],
        GREY.stroke_width(1),
    ))
    .map_err(draw_err)?;
    let axis_h = (AXIS * 1.3).round() as i32;
    text(
        root,
        &l.xlabel,
        (px0 + PLOT / 2, py1 + 16 + (TICK * 1.4) as i32 + axis_h / 2),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;
    text_up(
        root,
        &l.ylabel,
        (MARGIN + axis_h / 2, py0 + PLOT / 2),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;

    // Outputs first, then live codes over them, then dead codes on top (the view's point).
    for p in &e.points {
        let c = rgb(skill_rgb(p.code));
        mark(root, &Mark::Dot(c), l.px(p.x, p.y), DOT)?;
    }
    for dead in [false, true] {
        for c in e.codes.iter().filter(|c| c.dead == dead) {
            let at = l.px(c.x, c.y);
            let m = if dead {
                Mark::Dead
            } else {
                Mark::Code(rgb(skill_rgb(c.code)))
            };
            mark(root, &m, at, CODE_R)?;
            text(
                root,
                &format!("z{}", c.code),
                (at.0 + CODE_R + 3, at.1 - CODE_R),
                13.0,
                true,
                if dead { DEAD_RED } else { INK },
                Align::Left,
            )?;
        }
    }

    // Legend.
    for (i, (m, s)) in l.legend.iter().enumerate() {
        let y = l.plot_y + i as i32 * ROW + ROW / 2;
        mark(root, m, (l.legend_x + CODE_R, y), CODE_R - 2)?;
        text(
            root,
            s,
            (l.legend_x + 2 * CODE_R + 10, y),
            LEGEND,
            i < 3,
            INK,
            Align::Left,
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{EmbeddedCode, EmbeddedPoint};

    fn embedding(codes: usize) -> Embedding {
        Embedding {
            points: (0..40)
                .map(|i| EmbeddedPoint {
                    x: (i % 7) as f64,
                    y: (i / 7) as f64 * 0.5,
                    code: (i % 3) as u32,
                    episode: i,
                    step: 0,
                    instruction: "go to the red ball".into(),
                })
                .collect(),
            codes: (0..codes)
                .map(|k| EmbeddedCode {
                    x: k as f64,
                    y: -1.0,
                    code: k as u32,
                    uses: if k < 3 { 10 } else { 0 },
                    dead: k >= 3,
                })
                .collect(),
            explained: [0.6, 0.3],
            candidates: 400,
        }
    }

    #[test]
    fn the_embedding_png_draws_codes_dead_marks_and_a_legend_deliver_embeddings() {
        let e = embedding(5);
        let bytes = embedding_png_bytes("LCSD · GoToSeq · embeddings", &e).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(&bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert!(info.width > PLOT as u32 && info.height > PLOT as u32);
        let has = |c: RGBColor| buf.chunks_exact(3).any(|p| p == [c.0, c.1, c.2]);
        assert!(
            has(rgb(skill_rgb(0))) && has(rgb(skill_rgb(2))),
            "codes coloured"
        );
        assert!(has(DEAD_RED), "dead codes marked");
        // More codes: a taller legend, so a taller figure.
        let l5 = Layout::new("t", &e);
        let l60 = Layout::new("t", &embedding(60));
        assert!(l60.height > l5.height);
        assert_eq!(l5.legend.len(), 3 + 5);
        assert!(
            l5.xlabel.starts_with("PC1 (60.0% of variance)"),
            "{}",
            l5.xlabel
        );
        let mut bad = embedding(2);
        bad.points[0].x = f64::NAN;
        assert!(embedding_png_bytes("t", &bad).is_err());
        bad.codes.clear();
        assert!(embedding_png_bytes("t", &bad).is_err());
    }
}
