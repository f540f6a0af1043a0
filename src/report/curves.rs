//! Training curves: a grid of panels (losses, codes used, perplexity, MI) with one line per run
//! and one legend for the figure; [`run_curves`] builds the panels from run folders'
//! `metrics.jsonl` logs (the keys `src/train/trainer.rs` writes).
//!
//! Panels are drawn by hand rather than with plotters' chart builder so that log axes get ticks
//! inside narrow ranges (plotters' log axis only ticks at whole decades) and text sits exactly on
//! its ticks. The figure is drawn at twice its size and box-filtered down, which anti-aliases
//! the lines.

use super::render::{
    draw_err, fmt_tick, fmt_value, max_width, nice_ticks, text, text_up, text_width, write_atomic,
    Align, Area, Canvas, GREY, INK, LIGHT, PALETTE,
};
use super::{Curve, CurvePanel, ReportError};
use plotters::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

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

// ---------------------------------------------------------------------------------------------
// metrics.jsonl

/// The panels of a training-curves figure: (title, y label, log y, keys whose values are plotted).
const PANELS: &[(&str, &str, bool, &str)] = &[
    ("total loss", "loss", true, "loss"),
    ("diffusion loss (DDPM)", "MSE", true, "ddpm"),
    ("language reconstruction loss", "MSE", true, "recon"),
    ("VQ loss (codebook = commitment)", "MSE", true, "codebook"),
    ("codes used per batch", "codes", false, "codes_used"),
    ("codebook perplexity", "exp H(z)", false, "perplexity"),
    ("MI(Z; X), soft assignment τ = 1", "bits", false, "mi_bits"),
    (
        "MI(Z; X), τ relative to code spread",
        "bits",
        false,
        "mi_relative_bits",
    ),
];

/// The legend name of a run folder: its name, with the method in brackets when the name does
/// not already say it (`ckpt/checkpoint.json`'s or `config.toml`'s method).
pub fn run_label(dir: &Path) -> String {
    let name = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    match run_method(dir) {
        Some(m) if !name.contains(&m) => format!("{name} ({m})"),
        _ => name,
    }
}

fn run_method(dir: &Path) -> Option<String> {
    if let Ok(s) = crate::limits::read_json_file_bounded(
        &dir.join(crate::checkpoint::layout::CKPT)
            .join(crate::checkpoint::layout::META_FILE),
    ) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&s) {
            if let Some(m) = v.get("method").and_then(|m| m.as_str()) {
                return Some(m.to_string());
            }
        }
    }
    let s = crate::limits::read_to_string_bounded(
        &dir.join("config.toml"),
        crate::limits::MAX_CONFIG_FILE_BYTES,
        "MAX_CONFIG_FILE_BYTES",
    )
    .ok()?;
    let v: toml::Value = toml::from_str(&s).ok()?;
    v.get("model")?.get("method")?.as_str().map(str::to_string)
}

/// One logged iteration: its number and its keys.
type MetricsRow = (f64, serde_json::Map<String, serde_json::Value>);

/// One run's log: rows of (iteration, key -> value). The log is read one line at a time, each
/// at most [`crate::limits::MAX_LINE_BYTES`] (a log of a million iterations reads; a corrupt
/// line or a device without end is refused, naming the file, the line and the limit).
fn read_metrics(path: &Path) -> Result<Vec<MetricsRow>, ReportError> {
    use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
    let read_err = |err| ReportError::Read {
        path: path.to_path_buf(),
        err,
    };
    let parse = |line: usize, msg: String| ReportError::Parse {
        path: path.to_path_buf(),
        msg: format!("line {line}: {msg}"),
    };
    let mut reader = std::io::BufReader::new(std::fs::File::open(path).map_err(read_err)?);
    let mut buf = Vec::new();
    let mut rows = vec![];
    for no in 1.. {
        let newline =
            match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES).map_err(read_err)? {
                LineRead::Eof => break,
                LineRead::Line { newline } => newline,
                LineRead::TooLong => {
                    return Err(parse(no, crate::limits::line_too_long("a metrics log")));
                }
            };
        // A run still training may have half-written its last line.
        let partial = !newline;
        let line = match std::str::from_utf8(&buf) {
            Ok(l) => l,
            Err(_) if partial => break,
            Err(_) => return Err(parse(no, "not UTF-8 text".into())),
        };
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<serde_json::Value>(line) {
            Ok(serde_json::Value::Object(mut m)) => {
                let it = m
                    .get("iteration")
                    .and_then(|v| v.as_f64())
                    .unwrap_or((rows.len() + 1) as f64);
                // Only what a panel plots is kept: a long log holds a million rows.
                m.retain(|k, _| k == "commit" || PANELS.iter().any(|p| p.3 == k));
                rows.push((it, m));
            }
            Err(_) if partial => {}
            Ok(_) => return Err(parse(no, "expected a JSON object".into())),
            Err(e) => return Err(parse(no, e.to_string())),
        }
    }
    if rows.is_empty() {
        return Err(ReportError::Invalid(format!(
            "{}: no logged iterations (is the run just starting?)",
            path.display()
        )));
    }
    Ok(rows)
}

/// The training-curve panels of some runs, overlaid (one curve per run in each panel; legend =
/// [`run_label`], made unique with the parent folder when two runs share a name). Reads each
/// `RUN/metrics.jsonl`; missing keys and NaN values are skipped, and a panel no run has data for
/// is left out. The commitment loss gets its own panel only when it differs from the codebook
/// loss (the trainer logs both, equal in value for the standard VQ losses).
pub fn run_curves(run_dirs: &[PathBuf]) -> Result<Vec<CurvePanel>, ReportError> {
    run_curves_of(run_dirs, None)
}

/// The metric keys that [`run_curves`] can draw, in panel order.
pub fn curve_keys() -> Vec<&'static str> {
    let mut k: Vec<&str> = PANELS.iter().map(|p| p.3).collect();
    k.insert(4, "commit");
    k
}

/// [`run_curves`], keeping only the panels of the given metric keys (in [`curve_keys`]'s order)
/// when `keys` is given: for a figure of one quantity across runs, such as the MI curves.
pub fn run_curves_of(
    run_dirs: &[PathBuf],
    keys: Option<&[String]>,
) -> Result<Vec<CurvePanel>, ReportError> {
    if let Some(keys) = keys {
        let known = curve_keys();
        if keys.is_empty() {
            return Err(ReportError::Invalid(format!(
                "curves: no panel keys given (known: {})",
                known.join(", ")
            )));
        }
        if let Some(bad) = keys.iter().find(|k| !known.contains(&k.as_str())) {
            return Err(ReportError::Invalid(format!(
                "curves: unknown panel key {bad:?} (known: {})",
                known.join(", ")
            )));
        }
    }
    if run_dirs.is_empty() {
        return Err(ReportError::Invalid("curves: no run folders given".into()));
    }
    let mut labels: Vec<String> = run_dirs.iter().map(|d| run_label(d)).collect();
    for i in 0..labels.len() {
        if labels.iter().filter(|l| **l == labels[i]).count() > 1 {
            let d = &run_dirs[i];
            let parent = d
                .parent()
                .and_then(|p| p.file_name())
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            labels[i] = format!("{parent}/{}", labels[i]);
        }
    }
    for i in 0..labels.len() {
        if labels[..i].contains(&labels[i]) {
            labels[i] = format!("{} #{}", labels[i], i + 1);
        }
    }
    let runs: Vec<_> = run_dirs
        .iter()
        .map(|d| read_metrics(&d.join("metrics.jsonl")))
        .collect::<Result<_, _>>()?;

    let series = |rows: &[MetricsRow], key: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|(it, m)| m.get(key).and_then(|v| v.as_f64()).map(|v| (*it, v)))
            .filter(|(_, v)| v.is_finite())
            .collect()
    };
    let commit_differs = runs.iter().any(|rows| {
        rows.iter().any(|(_, m)| {
            match (
                m.get("codebook").and_then(|v| v.as_f64()),
                m.get("commit").and_then(|v| v.as_f64()),
            ) {
                (Some(a), Some(b)) => (a - b).abs() > 1e-9 * a.abs().max(b.abs()).max(1e-30),
                (None, Some(_)) => true,
                _ => false,
            }
        })
    });

    let mut specs: Vec<(String, String, bool, String)> = PANELS
        .iter()
        .map(|(t, y, log, key)| (t.to_string(), y.to_string(), *log, key.to_string()))
        .collect();
    if commit_differs {
        specs[3] = (
            "VQ codebook loss".into(),
            "MSE".into(),
            true,
            "codebook".into(),
        );
        specs.insert(
            4,
            (
                "VQ commitment loss".into(),
                "MSE".into(),
                true,
                "commit".into(),
            ),
        );
    }
    if let Some(keys) = keys {
        specs.retain(|s| keys.contains(&s.3));
    }
    let mut panels = vec![];
    for (title, y_label, log_y, key) in specs {
        let curves: Vec<Curve> = runs
            .iter()
            .zip(&labels)
            .map(|(rows, name)| Curve {
                name: name.clone(),
                points: series(rows, &key)
                    .into_iter()
                    .filter(|(_, v)| !log_y || *v > 0.0)
                    .collect(),
                intervals: Vec::new(),
            })
            // A series that is exactly 0 at every logged iteration is a part the method does
            // not have (the reconstruction of a method without a decoder, the codebook figures
            // of one without skills): left out, not drawn as a flat line that reads as collapse.
            .filter(|c| !c.points.is_empty() && c.points.iter().any(|(_, v)| *v != 0.0))
            .collect();
        if !curves.is_empty() {
            panels.push(CurvePanel {
                x_label: None,
                title,
                y_label,
                log_y,
                curves,
            });
        }
    }
    if panels.is_empty() {
        let wanted: Vec<String> = match keys {
            Some(k) => k.to_vec(),
            None => PANELS.iter().map(|p| p.3.to_string()).collect(),
        };
        return Err(ReportError::Invalid(format!(
            "curves: none of the runs' metrics.jsonl logs has any of the keys {}",
            wanted.join(", ")
        )));
    }
    Ok(panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 10 item 9: a run's `metrics.jsonl` is read one bounded line at a time: a long log
    /// reads, a line over `MAX_LINE_BYTES` or a symlink to `/dev/zero` is refused quickly,
    /// naming the file, the line and the constant; a half-written last line is skipped.
    #[test]
    fn metrics_are_read_in_bounded_lines_item9() {
        use crate::limits::MAX_LINE_BYTES;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.jsonl");
        let text: String = (1..=50_000)
            .map(|i| format!("{{\"iteration\":{i},\"loss\":{i}.5,\"lr\":0.1}}\n"))
            .collect();
        // Half-written, cut inside a UTF-8 character.
        let mut log = text.into_bytes();
        log.extend_from_slice(b"{\"iteration\":50001,\"lo\xc3");
        std::fs::write(&p, &log).unwrap();
        let rows = read_metrics(&p).unwrap();
        assert_eq!(rows.len(), 50_000);
        assert_eq!(rows[9].0, 10.0);
        assert_eq!(rows[9].1.get("loss").and_then(|v| v.as_f64()), Some(10.5));
        assert!(rows[9].1.get("lr").is_none(), "unplotted keys are dropped");
        // A line over the limit.
        let mut bytes = b"{\"iteration\":1,\"loss\":1}\n".to_vec();
        bytes.extend(std::iter::repeat_n(b' ', MAX_LINE_BYTES + 1));
        bytes.push(b'\n');
        std::fs::write(&p, &bytes).unwrap();
        let e = read_metrics(&p).unwrap_err().to_string();
        assert!(
            e.contains("metrics.jsonl: line 2: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"),
            "{e}"
        );
        // A device without end.
        let zero = dir.path().join("zero.jsonl");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = read_metrics(&zero).unwrap_err().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(e.contains("zero.jsonl: line 1: line longer than"), "{e}");
        // A bad line that is not the last one is still an error; a missing log too.
        std::fs::write(&p, b"{\"iteration\":1}\n\xff\n{\"iteration\":2}\n").unwrap();
        let e = read_metrics(&p).unwrap_err().to_string();
        assert!(e.contains("line 2: not UTF-8"), "{e}");
        let e = read_metrics(&dir.path().join("none.jsonl")).unwrap_err();
        assert!(matches!(e, ReportError::Read { .. }), "{e}");
    }

    /// Issue 9 item 12 (the MI figure): `--panels` keeps only the named metrics' panels, in
    /// order, and refuses unknown keys naming the known ones.
    #[test]
    fn panels_can_be_chosen_by_metric_key() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir_all(&run).unwrap();
        let log: String = (1..=20)
            .map(|i| {
                format!(
                    "{{\"iteration\":{i},\"loss\":{i}.5,\"mi_bits\":0.{i},\"mi_relative_bits\":0.{i}5}}\n"
                )
            })
            .collect();
        std::fs::write(run.join("metrics.jsonl"), log).unwrap();
        let all = run_curves(std::slice::from_ref(&run)).unwrap();
        assert_eq!(all.len(), 3);
        let keys = vec!["mi_relative_bits".to_string(), "mi_bits".to_string()];
        let mi = run_curves_of(std::slice::from_ref(&run), Some(&keys)).unwrap();
        let titles: Vec<&str> = mi.iter().map(|p| p.title.as_str()).collect();
        assert_eq!(
            titles,
            [
                "MI(Z; X), soft assignment τ = 1",
                "MI(Z; X), τ relative to code spread"
            ]
        );
        let e = run_curves_of(std::slice::from_ref(&run), Some(&["mi".to_string()]))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown panel key \"mi\"") && e.contains("mi_bits"),
            "{e}"
        );
        let e = run_curves_of(std::slice::from_ref(&run), Some(&["recon".to_string()]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("has any of the keys recon"), "{e}");
        // Issue 12 item 9: a method without skills logs its codebook figures as 0: that run's
        // series is left out of those panels, while its real series stay.
        let plain = dir.path().join("plain");
        std::fs::create_dir_all(&plain).unwrap();
        let log: String = (1..=20)
            .map(|i| {
                format!("{{\"iteration\":{i},\"loss\":{i}.5,\"mi_bits\":0.0,\"perplexity\":0.0}}\n")
            })
            .collect();
        std::fs::write(plain.join("metrics.jsonl"), log).unwrap();
        let both = run_curves(&[run.clone(), plain.clone()]).unwrap();
        let names = |title: &str| -> Vec<usize> {
            both.iter()
                .filter(|p| p.title == title)
                .map(|p| p.curves.len())
                .collect()
        };
        assert_eq!(names("total loss"), [2]);
        assert_eq!(names("MI(Z; X), soft assignment τ = 1"), [1]);
        assert!(both.iter().all(|p| p.title != "codebook perplexity"));
    }
}
