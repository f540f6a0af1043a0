//! Training curves: a grid of panels (losses, codes used, perplexity, MI) with one line per run
//! and one legend for the figure (the panels of run folders' logs come from [`super::metrics`]).
//!
//! Panels are drawn by hand rather than with plotters' chart builder so that log axes get ticks
//! inside narrow ranges (plotters' log axis only ticks at whole decades) and text sits exactly on
//! its ticks. The figure is drawn at twice its size and box-filtered down, which anti-aliases
//! the lines.

use super::render::{
    draw_err, fmt_tick, fmt_value, max_width, nice_ticks, text, text_up, text_width, write_atomic,
    Align, Area, Canvas, GREY, INK, LIGHT, PALETTE,
};
use super::{CurvePanel, ReportError};
use plotters::prelude::*;
use std::collections::HashMap;
use std::path::Path;

/// Supersampling factor.
const SS: i32 = 2;
const MARGIN: i32 = 24;
const TITLE: f64 = 24.0;
const PANEL_W: i32 = 540;
const PANEL_H: i32 = 380;
const LEGEND_ROW: i32 = 30;
const NOTE_ROW: i32 = 22;

/// Renders the panels as one figure and writes it to `path` as a PNG (atomically).
pub fn curves_png(path: &Path, title: &str, panels: &[CurvePanel]) -> Result<(), ReportError> {
    let bytes = curves_png_bytes(title, panels)?;
    write_atomic(path, &bytes)
}

/// Renders the panels into PNG bytes (what [`curves_png`] writes).
pub fn curves_png_bytes(title: &str, panels: &[CurvePanel]) -> Result<Vec<u8>, ReportError> {
    validate(panels)?;
    let names = legend_names(panels);
    let l = Layout::new(title, panels, &names);
    let mut canvas = Canvas::new(l.width as u32 * SS as u32, l.height as u32 * SS as u32)?;
    canvas.draw(|root| draw(root, title, panels, &names, &l))?;
    canvas.downsample(SS as u32).to_png()
}

/// The pixel size `curves_png` gives a figure of these panels.
pub fn curves_dimensions(title: &str, panels: &[CurvePanel]) -> Result<(u32, u32), ReportError> {
    validate(panels)?;
    let l = Layout::new(title, panels, &legend_names(panels));
    Ok((l.width as u32, l.height as u32))
}

fn usable(p: &CurvePanel, (x, y): (f64, f64)) -> bool {
    x.is_finite() && y.is_finite() && (!p.log_y || y > 0.0)
}

fn validate(panels: &[CurvePanel]) -> Result<(), ReportError> {
    if panels.is_empty() {
        return Err(ReportError::Invalid("curves: no panels to draw".into()));
    }
    let any = panels.iter().any(|p| {
        p.curves
            .iter()
            .any(|c| c.points.iter().any(|pt| usable(p, *pt)))
    });
    if !any {
        return Err(ReportError::Invalid(
            "curves: no finite points in any panel (all NaN, empty, or non-positive on a log axis)"
                .into(),
        ));
    }
    for c in panels.iter().flat_map(|p| &p.curves) {
        if !c.intervals.is_empty() && c.intervals.len() != c.points.len() {
            return Err(ReportError::Invalid(format!(
                "curves: curve '{}' has {} error bars for {} points",
                c.name,
                c.intervals.len(),
                c.points.len()
            )));
        }
        if let Some((lo, hi)) = c.intervals.iter().find(|(lo, hi)| lo > hi) {
            return Err(ReportError::Invalid(format!(
                "curves: curve '{}' has an error bar whose low end {lo} is above its high end {hi}",
                c.name
            )));
        }
    }
    Ok(())
}

/// Curve names in order of first appearance; the index picks the colour.
fn legend_names(panels: &[CurvePanel]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for c in panels.iter().flat_map(|p| &p.curves) {
        if !names.contains(&c.name) {
            names.push(c.name.clone());
        }
    }
    names
}

struct Layout {
    width: i32,
    height: i32,
    cols: i32,
    title_h: i32,
    /// Legend entries' rows: (entry index, x offset within the row, row width).
    legend: Vec<Vec<(usize, i32)>>,
    legend_widths: Vec<i32>,
    /// How to read smoothed curves, when any curve is smoothed.
    note: Option<String>,
}

const LEGEND_FONT: f64 = 16.0;
const SWATCH: i32 = 30;

impl Layout {
    fn new(title: &str, panels: &[CurvePanel], names: &[String]) -> Self {
        let n = panels.len();
        let smoothed = panels.iter().any(|p| {
            p.curves
                .iter()
                .any(|c| c.points.iter().filter(|pt| usable(p, **pt)).count() >= SMOOTH_FROM)
        });
        let note = smoothed.then(|| {
            "faint lines: every logged iteration · solid lines: centred moving average".to_string()
        });
        let cols = match n {
            0..=3 => n.max(1),
            4 => 2,
            5 | 6 | 9 => 3,
            _ => 4,
        } as i32;
        let rows = (n as i32 + cols - 1) / cols;
        let title_h = if title.is_empty() {
            0
        } else {
            (TITLE * 1.6) as i32
        };
        let title_w = text_width(title, TITLE, true) as i32;
        let width = (cols * PANEL_W + 2 * MARGIN).max(title_w + 2 * MARGIN);
        // Legend entries flow into rows as wide as the figure.
        let avail = width - 2 * MARGIN;
        let mut legend: Vec<Vec<(usize, i32)>> = vec![];
        let mut widths = vec![];
        let mut x = 0;
        for (i, name) in names.iter().enumerate() {
            let w = SWATCH + 8 + text_width(name, LEGEND_FONT, false) as i32 + 28;
            if legend.is_empty() || (x + w > avail && x > 0) {
                if !legend.is_empty() {
                    widths.push(x);
                }
                legend.push(vec![]);
                x = 0;
            }
            legend.last_mut().expect("a row").push((i, x));
            x += w;
        }
        if !legend.is_empty() {
            widths.push(x);
        }
        let note_h = if note.is_some() { NOTE_ROW } else { 0 };
        let height = MARGIN
            + title_h
            + legend.len() as i32 * LEGEND_ROW
            + note_h
            + 8
            + rows * PANEL_H
            + MARGIN;
        Layout {
            width,
            height,
            cols,
            title_h,
            legend,
            legend_widths: widths,
            note,
        }
    }
}

fn draw(
    root: &Area<'_>,
    title: &str,
    panels: &[CurvePanel],
    names: &[String],
    l: &Layout,
) -> Result<(), ReportError> {
    let k = SS;
    let kf = k as f64;
    root.fill(&WHITE).map_err(draw_err)?;
    let mut y = MARGIN;
    if !title.is_empty() {
        text(
            root,
            title,
            (l.width / 2 * k, (y + l.title_h / 2) * k),
            TITLE * kf,
            true,
            INK,
            Align::Center,
        )?;
        y += l.title_h;
    }
    let colour_of: HashMap<&str, RGBColor> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), PALETTE[i % PALETTE.len()]))
        .collect();
    for (row, w) in l.legend.iter().zip(&l.legend_widths) {
        let x0 = (l.width - w) / 2 + 14;
        let yc = y + LEGEND_ROW / 2;
        for (i, dx) in row {
            let x = x0 + dx;
            let c = colour_of[names[*i].as_str()];
            root.draw(&PathElement::new(
                vec![(x * k, yc * k), ((x + SWATCH) * k, yc * k)],
                c.stroke_width(3 * k as u32),
            ))
            .map_err(draw_err)?;
            text(
                root,
                &names[*i],
                ((x + SWATCH + 8) * k, yc * k),
                LEGEND_FONT * kf,
                false,
                INK,
                Align::Left,
            )?;
        }
        y += LEGEND_ROW;
    }
    if let Some(note) = &l.note {
        text(
            root,
            note,
            (l.width / 2 * k, (y + NOTE_ROW / 2) * k),
            14.0 * kf,
            false,
            GREY,
            Align::Center,
        )?;
        y += NOTE_ROW;
    }
    y += 8;
    for (i, p) in panels.iter().enumerate() {
        let (r, c) = (i as i32 / l.cols, i as i32 % l.cols);
        let px = MARGIN + c * PANEL_W;
        let py = y + r * PANEL_H;
        draw_panel(root, p, (px, py), &colour_of)?;
    }
    Ok(())
}

/// Tick values and labels for an axis over [lo, hi] (log10 space when `log`).
fn axis_ticks(lo: f64, hi: f64, log: bool) -> Vec<(f64, String)> {
    if !log {
        let (t, step) = nice_ticks(lo, hi, 5);
        return t
            .into_iter()
            .filter(|v| *v >= lo - step * 1e-6 && *v <= hi + step * 1e-6)
            .map(|v| (v, fmt_tick(v, step)))
            .collect();
    }
    // lo, hi are log10 values. Whole decades when the range spans several; 1-2-5 inside a
    // decade or two; 1..9 inside a narrow range.
    let span = hi - lo;
    let mantissas: &[f64] = if span > 2.5 {
        &[1.0]
    } else if span > 0.8 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    };
    let step = if span > 8.0 {
        (span / 5.0).ceil() as i32
    } else {
        1
    };
    let mut out = vec![];
    let mut d = lo.floor() as i32;
    while d as f64 <= hi.ceil() {
        if step == 1 || d % step == 0 {
            for m in mantissas {
                let v = m * 10f64.powi(d);
                let lv = v.log10();
                if lv >= lo - 1e-9 && lv <= hi + 1e-9 {
                    out.push((lv, fmt_value(v)));
                }
            }
        }
        d += 1;
    }
    if out.len() < 2 && span < 0.8 {
        // A very narrow range: fall back to linear ticks in value space.
        let (a, b) = (10f64.powf(lo), 10f64.powf(hi));
        let (t, s) = nice_ticks(a, b, 4);
        out = t
            .into_iter()
            .filter(|v| *v >= a && *v <= b && *v > 0.0)
            .map(|v| (v.log10(), fmt_tick(v, s)))
            .collect();
    }
    out
}

fn draw_panel(
    root: &Area<'_>,
    p: &CurvePanel,
    (px, py): (i32, i32),
    colour_of: &HashMap<&str, RGBColor>,
) -> Result<(), ReportError> {
    let k = SS;
    let kf = k as f64;
    const CAPTION: f64 = 19.0;
    const TICK: f64 = 15.0;
    const AXIS: f64 = 16.0;
    let (left, right, top, bottom) = (84, 22, 40, 58);
    let (x0, y0) = (px + left, py + top);
    let (w, h) = (PANEL_W - left - right, PANEL_H - top - bottom);

    text(
        root,
        &p.title,
        ((px + left + w / 2) * k, (py + 18) * k),
        CAPTION * kf,
        true,
        INK,
        Align::Center,
    )?;

    // Data range over the usable points.
    let pts: Vec<Vec<(f64, f64)>> = p
        .curves
        .iter()
        .map(|c| {
            c.points
                .iter()
                .copied()
                .filter(|pt| usable(p, *pt))
                .map(|(x, y)| (x, if p.log_y { y.log10() } else { y }))
                .collect()
        })
        .collect();
    // Error bars (x, low, high) of the usable points, in the plotted space.
    let bars: Vec<Vec<(f64, f64, f64)>> = p
        .curves
        .iter()
        .map(|c| {
            c.points
                .iter()
                .zip(&c.intervals)
                .filter(|(pt, (lo, hi))| {
                    usable(p, **pt) && usable(p, (pt.0, *lo)) && usable(p, (pt.0, *hi))
                })
                .map(|((x, _), (lo, hi))| {
                    let t = |v: f64| if p.log_y { v.log10() } else { v };
                    (*x, t(*lo), t(*hi))
                })
                .collect()
        })
        .collect();
    let mut all: Vec<(f64, f64)> = pts.iter().flatten().copied().collect();
    if !all.is_empty() {
        all.extend(
            bars.iter()
                .flatten()
                .flat_map(|(x, lo, hi)| [(*x, *lo), (*x, *hi)]),
        );
    }
    let frame = |root: &Area<'_>| {
        root.draw(&Rectangle::new(
            [(x0 * k, y0 * k), ((x0 + w) * k, (y0 + h) * k)],
            GREY.stroke_width(k as u32),
        ))
        .map_err(draw_err)
    };
    if all.is_empty() {
        frame(root)?;
        text(
            root,
            "no data",
            ((x0 + w / 2) * k, (y0 + h / 2) * k),
            AXIS * kf,
            false,
            GREY,
            Align::Center,
        )?;
        return Ok(());
    }
    let (mut xlo, mut xhi) = (f64::MAX, f64::MIN);
    let (mut ylo, mut yhi) = (f64::MAX, f64::MIN);
    for (x, y) in &all {
        xlo = xlo.min(*x);
        xhi = xhi.max(*x);
        ylo = ylo.min(*y);
        yhi = yhi.max(*y);
    }
    if xhi <= xlo {
        xlo -= 1.0;
        xhi += 1.0;
    }
    // Iterations start at 1 (or 10); show the axis from 0 rather than from the first log line.
    if xlo > 0.0 && xlo < 0.1 * (xhi - xlo) {
        xlo = 0.0;
    }
    // Whiskers at the first and last points would sit on the frame: leave them room.
    if bars.iter().any(|b| !b.is_empty()) {
        let d = (xhi - xlo) * 0.04;
        xlo -= d;
        xhi += d;
    }
    if yhi <= ylo {
        let d = if p.log_y {
            0.3
        } else {
            (ylo.abs() * 0.1).max(1e-9)
        };
        ylo -= d;
        yhi += d;
    }
    let pad = (yhi - ylo) * 0.05;
    let (ylo, yhi) = (ylo - pad, yhi + pad);
    let mx = |x: f64| x0 as f64 + (x - xlo) / (xhi - xlo) * w as f64;
    let my = |y: f64| (y0 + h) as f64 - (y - ylo) / (yhi - ylo) * h as f64;

    // Grid lines and ticks.
    let yt = axis_ticks(ylo, yhi, p.log_y);
    let xt = axis_ticks(xlo, xhi, false);
    for (v, s) in &yt {
        let ty = (my(*v) * kf).round() as i32;
        root.draw(&PathElement::new(
            vec![(x0 * k, ty), ((x0 + w) * k, ty)],
            LIGHT.stroke_width(k as u32),
        ))
        .map_err(draw_err)?;
        root.draw(&PathElement::new(
            vec![((x0 - 5) * k, ty), (x0 * k, ty)],
            GREY.stroke_width(k as u32),
        ))
        .map_err(draw_err)?;
        text(
            root,
            s,
            ((x0 - 8) * k, ty),
            TICK * kf,
            false,
            INK,
            Align::Right,
        )?;
    }
    for (v, s) in &xt {
        let tx = (mx(*v) * kf).round() as i32;
        root.draw(&PathElement::new(
            vec![(tx, y0 * k), (tx, (y0 + h) * k)],
            LIGHT.stroke_width(k as u32),
        ))
        .map_err(draw_err)?;
        root.draw(&PathElement::new(
            vec![(tx, (y0 + h) * k), (tx, (y0 + h + 5) * k)],
            GREY.stroke_width(k as u32),
        ))
        .map_err(draw_err)?;
        text(
            root,
            s,
            (tx, (y0 + h + 16) * k),
            TICK * kf,
            false,
            INK,
            Align::Center,
        )?;
    }
    frame(root)?;
    let ytw = max_width(yt.iter().map(|(_, s)| s.as_str()), TICK, false) as i32;
    let y_label = if p.log_y {
        format!("{} (log scale)", p.y_label)
    } else {
        p.y_label.clone()
    };
    text_up(
        root,
        &y_label,
        ((x0 - 8 - ytw - 14) * k, (y0 + h / 2) * k),
        AXIS * kf,
        false,
        INK,
        Align::Center,
    )?;
    text(
        root,
        p.x_label.as_deref().unwrap_or("iteration"),
        ((x0 + w / 2) * k, (y0 + h + 40) * k),
        AXIS * kf,
        false,
        INK,
        Align::Center,
    )?;

    // The curves, in the order given (later ones on top).
    for ((c, pts), bars) in p.curves.iter().zip(&pts).zip(&bars) {
        let col = colour_of
            .get(c.name.as_str())
            .copied()
            .unwrap_or(PALETTE[0]);
        let px: Vec<(i32, i32)> = pts
            .iter()
            .map(|(x, y)| ((mx(*x) * kf).round() as i32, (my(*y) * kf).round() as i32))
            .collect();
        if px.len() == 1 {
            root.draw(&Circle::new(px[0], 4 * k, col.filled()))
                .map_err(draw_err)?;
        } else if px.len() >= SMOOTH_FROM {
            // Noisy per-batch values: faint as logged, solid as a centred moving average.
            root.draw(&PathElement::new(
                px.clone(),
                col.mix(0.28).stroke_width(k as u32),
            ))
            .map_err(draw_err)?;
            let sm: Vec<(i32, i32)> = moving_average(pts)
                .iter()
                .map(|(x, y)| ((mx(*x) * kf).round() as i32, (my(*y) * kf).round() as i32))
                .collect();
            root.draw(&PathElement::new(sm, col.stroke_width(2 * k as u32)))
                .map_err(draw_err)?;
        } else if !px.is_empty() {
            // Few points: segment by segment, so that a sharp zig-zag (points nearly on one
            // vertical) cannot grow a mitre spike out of the panel.
            for w in px.windows(2) {
                root.draw(&PathElement::new(
                    w.to_vec(),
                    col.stroke_width(2 * k as u32),
                ))
                .map_err(draw_err)?;
            }
        }
        // Error bars: a whisker with caps from low to high, and the point marked on it.
        for &(x, lo, hi) in bars {
            let tx = (mx(x) * kf).round() as i32;
            let (tlo, thi) = ((my(lo) * kf).round() as i32, (my(hi) * kf).round() as i32);
            let cap = 5 * k;
            for seg in [
                vec![(tx, tlo), (tx, thi)],
                vec![(tx - cap, tlo), (tx + cap, tlo)],
                vec![(tx - cap, thi), (tx + cap, thi)],
            ] {
                root.draw(&PathElement::new(seg, col.stroke_width(2 * k as u32)))
                    .map_err(draw_err)?;
            }
        }
        if !bars.is_empty() {
            for &pt in &px {
                root.draw(&Circle::new(pt, 4 * k, col.filled()))
                    .map_err(draw_err)?;
            }
        }
    }
    Ok(())
}

/// Curves with at least this many points are drawn smoothed over the raw values.
const SMOOTH_FROM: usize = 40;

/// The centred moving average's window for `n` points (odd, about n/25).
fn smooth_window(n: usize) -> usize {
    ((n / 25).max(3)) | 1
}

/// Centred moving average (a shrinking window at the ends), in the plotted (possibly log) space.
fn moving_average(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let half = smooth_window(pts.len()) / 2;
    (0..pts.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(pts.len()));
            let m = pts[a..b].iter().map(|p| p.1).sum::<f64>() / (b - a) as f64;
            (pts[i].0, m)
        })
        .collect()
}
