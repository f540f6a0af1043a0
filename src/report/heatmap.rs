//! The skill-word heatmap: one coloured cell per (code, word), code labels on the left, word
//! labels rotated under the grid, a viridis colour bar with a scale on the right, cell values
//! printed when the cells are large enough to hold them.

use super::render::{
    draw_err, fmt_tick, ink_on, max_width, nice_ticks, text, text_up, text_width, viridis,
    write_atomic, Align, Area, Canvas, GREY, INK,
};
use super::{normalise_matrix, Heatmap, MatrixNorm, ReportError};
use crate::eval::{MapNorm, SkillWordMap};
use plotters::prelude::*;
use std::path::Path;

impl From<MapNorm> for MatrixNorm {
    fn from(n: MapNorm) -> MatrixNorm {
        match n {
            MapNorm::Raw => MatrixNorm::Raw,
            MapNorm::PerCode => MatrixNorm::PerRow,
            MapNorm::PerWord => MatrixNorm::PerCol,
            MapNorm::Lift => MatrixNorm::Lift,
            MapNorm::Pmi => MatrixNorm::Pmi,
        }
    }
}

impl Heatmap {
    /// The skill-word map's figure (the one place it is assembled): rows are the codes
    /// (`rows`, e.g. `z0`, `z1`, ...), columns the words, the values `counts[code][word]`
    /// normalised as `norm` says, the colour bar labelled for it.
    pub fn skill_words(
        title: impl Into<String>,
        rows: Vec<String>,
        words: Vec<String>,
        counts: &[Vec<f64>],
        norm: MatrixNorm,
    ) -> Heatmap {
        Heatmap {
            title: title.into(),
            row_label: "skill code".into(),
            col_label: "instruction word".into(),
            rows,
            cols: words,
            values: normalise_matrix(counts, norm),
            value_label: norm.value_label().into(),
        }
    }

    /// [`Heatmap::skill_words`] of an evaluated map: a row `z{k}` per code of the codebook.
    pub fn of_map(title: impl Into<String>, map: &SkillWordMap, norm: MapNorm) -> Heatmap {
        let counts: Vec<Vec<f64>> = map
            .counts
            .iter()
            .map(|r| r.iter().map(|&c| c as f64).collect())
            .collect();
        let rows = (0..map.num_codes).map(|k| format!("z{k}")).collect();
        Heatmap::skill_words(title, rows, map.words.clone(), &counts, norm.into())
    }

    /// Keeps the rows `rows` and the columns `cols` (indices, in the order given), e.g. the
    /// codes ever selected and the most frequent words. Select after normalising, so that
    /// P(code | word) still sums over all codes.
    pub fn select(mut self, rows: &[usize], cols: &[usize]) -> Heatmap {
        let rows: Vec<usize> = rows
            .iter()
            .copied()
            .filter(|&i| i < self.rows.len().min(self.values.len()))
            .collect();
        let cols: Vec<usize> = cols
            .iter()
            .copied()
            .filter(|&j| j < self.cols.len())
            .collect();
        let pick = |labels: &[String], keep: &[usize]| -> Vec<String> {
            keep.iter().map(|&i| labels[i].clone()).collect()
        };
        let values = rows
            .iter()
            .map(|&i| {
                let r = &self.values[i];
                cols.iter()
                    .map(|&j| r.get(j).copied().unwrap_or(0.0))
                    .collect()
            })
            .collect();
        self.rows = pick(&self.rows, &rows);
        self.cols = pick(&self.cols, &cols);
        self.values = values;
        self
    }
}

const MARGIN: i32 = 28;
const TITLE: f64 = 24.0;
const SUBTITLE: f64 = 17.0;
const AXIS: f64 = 19.0;
const TICK_MAX: f64 = 16.0;
const BAR_W: i32 = 22;

/// Renders `h` and writes it to `path` as a PNG (atomically).
pub fn heatmap_png(path: &Path, h: &Heatmap) -> Result<(), ReportError> {
    let bytes = heatmap_png_bytes(h)?;
    write_atomic(path, &bytes)
}

/// Renders `h` into PNG bytes (what [`heatmap_png`] writes).
pub fn heatmap_png_bytes(h: &Heatmap) -> Result<Vec<u8>, ReportError> {
    heatmap_canvas(h)?.to_png()
}

/// Renders `h` onto a canvas of its own size (a figure, or a part of the comparison figure).
pub(crate) fn heatmap_canvas(h: &Heatmap) -> Result<Canvas, ReportError> {
    validate(h)?;
    let l = Layout::new(h);
    let mut canvas = Canvas::new(l.width, l.height)?;
    canvas.draw(|root| draw(root, h, &l))?;
    Ok(canvas)
}

/// The pixel size `heatmap_png` gives `h` (it grows with the number of rows and columns and the
/// length of their labels).
pub fn heatmap_dimensions(h: &Heatmap) -> Result<(u32, u32), ReportError> {
    validate(h)?;
    let l = Layout::new(h);
    Ok((l.width, l.height))
}

fn validate(h: &Heatmap) -> Result<(), ReportError> {
    let what = if h.title.is_empty() {
        "heatmap".to_string()
    } else {
        format!("heatmap \"{}\"", h.title.lines().next().unwrap_or(""))
    };
    if h.values.is_empty() || h.values.iter().all(|r| r.is_empty()) {
        return Err(ReportError::Invalid(format!(
            "{what}: the matrix is empty (no codes or no words; was anything evaluated?)"
        )));
    }
    if h.rows.len() != h.values.len() {
        return Err(ReportError::Invalid(format!(
            "{what}: {} row labels for {} rows of values",
            h.rows.len(),
            h.values.len()
        )));
    }
    for (i, r) in h.values.iter().enumerate() {
        if r.len() != h.cols.len() {
            return Err(ReportError::Invalid(format!(
                "{what}: row {i} ({}) has {} values for {} column labels",
                h.rows[i],
                r.len(),
                h.cols.len()
            )));
        }
        if let Some(j) = r.iter().position(|v| !v.is_finite()) {
            return Err(ReportError::Invalid(format!(
                "{what}: value at row {} ({}), column {} ({}) is {} (values must be finite)",
                i, h.rows[i], j, h.cols[j], r[j]
            )));
        }
    }
    Ok(())
}

/// Every position and size, computed once for sizing and drawing.
struct Layout {
    width: u32,
    height: u32,
    cell: i32,
    tick: f64,
    value_font: Option<f64>,
    title_lines: Vec<(String, f64, bool)>,
    title_h: i32,
    grid_x: i32,
    grid_y: i32,
    grid_w: i32,
    grid_h: i32,
    row_title_w: i32,
    col_labels_h: i32,
    bar_x: i32,
    bar_h: i32,
    bar_ticks: Vec<(f64, String)>,
    bar_tick_w: i32,
    vmin: f64,
    vmax: f64,
    integers: bool,
}

impl Layout {
    fn new(h: &Heatmap) -> Self {
        let (nr, nc) = (h.values.len() as i32, h.cols.len() as i32);
        // Square cells sized so a typical map (16-64 codes, 20-40 words) is about 1100x750 px of
        // grid, never so small that a 14 px label cannot sit in a row or column.
        let cell = (1100 / nc).min(720 / nr).clamp(22, 64);
        let tick = TICK_MAX.min((cell as f64 * 0.68).floor());

        let title_lines: Vec<(String, f64, bool)> = h
            .title
            .lines()
            .enumerate()
            .map(|(i, s)| {
                if i == 0 {
                    (s.to_string(), TITLE, true)
                } else {
                    (s.to_string(), SUBTITLE, false)
                }
            })
            .collect();
        let title_h: i32 = title_lines
            .iter()
            .map(|(_, s, _)| (s * 1.45).round() as i32)
            .sum::<i32>()
            + if title_lines.is_empty() { 0 } else { 14 };
        let title_w = title_lines
            .iter()
            .map(|(t, s, b)| text_width(t, *s, *b))
            .max()
            .unwrap_or(0) as i32;

        let (mut vmin, mut vmax) = (0f64, f64::MIN);
        for v in h.values.iter().flatten() {
            vmin = vmin.min(*v);
            vmax = vmax.max(*v);
        }
        if vmax <= vmin {
            vmax = vmin + 1.0;
        }
        let integers = h.values.iter().flatten().all(|v| v.fract() == 0.0);
        let (ticks, step) = nice_ticks(vmin, vmax, 5);
        let bar_ticks: Vec<(f64, String)> = ticks
            .into_iter()
            .filter(|t| *t >= vmin - 1e-12 && *t <= vmax + 1e-12)
            .map(|t| (t, fmt_tick(t, step)))
            .collect();
        let bar_tick_w =
            max_width(bar_ticks.iter().map(|(_, s)| s.as_str()), TICK_MAX, false) as i32;

        // Values in cells only where every one of them fits with a margin, at 10 px or more.
        let value_font = {
            let texts: Vec<String> = h
                .values
                .iter()
                .flatten()
                .map(|v| cell_text(*v, integers))
                .collect();
            let mut f = (cell as f64 * 0.34).clamp(10.0, 14.0);
            loop {
                let widest = max_width(texts.iter().map(String::as_str), f, false) as i32;
                if widest + 6 <= cell && f <= cell as f64 * 0.6 {
                    break Some(f);
                }
                if f <= 10.0 {
                    break None;
                }
                f -= 0.5;
            }
        };

        let row_w = max_width(h.rows.iter().map(String::as_str), tick, false) as i32;
        let col_h = max_width(h.cols.iter().map(String::as_str), tick, false) as i32;
        let axis_h = (AXIS * 1.3).round() as i32;

        let grid_x = MARGIN + axis_h + 10 + row_w + 10;
        let grid_y = MARGIN + title_h;
        let (grid_w, grid_h) = (nc * cell, nr * cell);
        let col_labels_h = 10 + col_h + 12;
        // Axis titles longer than a small grid overhang it (centred); keep the colour bar and
        // the figure's edges clear of them.
        let col_title_w = text_width(&h.col_label, AXIS, false) as i32;
        let row_title_w = text_width(&h.row_label, AXIS, false) as i32;
        let bar_x = grid_x + grid_w / 2 + grid_w.max(col_title_w) / 2 + 28;
        let bar_h = grid_h.max(180);
        let right = bar_x + BAR_W + 8 + bar_tick_w + 16 + axis_h + MARGIN;
        let width = right.max(title_w + 2 * MARGIN);
        let bottom = (grid_y + grid_h + col_labels_h + axis_h + MARGIN)
            .max(grid_y + bar_h + MARGIN)
            .max(grid_y + row_title_w + MARGIN);
        Layout {
            width: width as u32,
            height: bottom as u32,
            cell,
            tick,
            value_font,
            title_lines,
            title_h,
            grid_x,
            grid_y,
            grid_w,
            grid_h,
            row_title_w,
            col_labels_h,
            bar_x,
            bar_h,
            bar_ticks,
            bar_tick_w,
            vmin,
            vmax,
            integers,
        }
    }

    fn t(&self, v: f64) -> f64 {
        (v - self.vmin) / (self.vmax - self.vmin)
    }
}

/// The text printed in a cell: counts as integers (thousands as `12.3k`, millions as `4.5M`, so
/// large counts fit a cell), anything else with two decimals; nothing for an exact zero.
fn cell_text(v: f64, integers: bool) -> String {
    let a = v.abs();
    if v == 0.0 {
        String::new()
    } else if !integers {
        format!("{v:.2}")
    } else if a >= 9.95e6 {
        format!("{:.0}M", v / 1e6)
    } else if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 9.95e3 {
        format!("{:.0}k", v / 1e3)
    } else if a >= 1e3 {
        format!("{:.1}k", v / 1e3)
    } else {
        format!("{v:.0}")
    }
}

fn draw(root: &Area<'_>, h: &Heatmap, l: &Layout) -> Result<(), ReportError> {
    root.fill(&WHITE).map_err(draw_err)?;
    // Title block, centred over the figure.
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
    let _ = l.title_h;

    // Cells, with a one-pixel white seam between neighbours.
    let c = l.cell;
    for (i, row) in h.values.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let x0 = l.grid_x + j as i32 * c;
            let y0 = l.grid_y + i as i32 * c;
            let col = viridis(l.t(*v));
            root.draw(&Rectangle::new(
                [(x0, y0), (x0 + c - 2, y0 + c - 2)],
                col.filled(),
            ))
            .map_err(draw_err)?;
            if let Some(f) = l.value_font {
                let s = cell_text(*v, l.integers);
                if !s.is_empty() {
                    text(
                        root,
                        &s,
                        (x0 + c / 2 - 1, y0 + c / 2 - 1),
                        f,
                        false,
                        ink_on(col),
                        Align::Center,
                    )?;
                }
            }
        }
    }

    // Row (code) labels and column (word) labels.
    for (i, s) in h.rows.iter().enumerate() {
        let yc = l.grid_y + i as i32 * c + c / 2 - 1;
        text(
            root,
            s,
            (l.grid_x - 10, yc),
            l.tick,
            false,
            INK,
            Align::Right,
        )?;
    }
    for (j, s) in h.cols.iter().enumerate() {
        let xc = l.grid_x + j as i32 * c + c / 2 - 1;
        text_up(
            root,
            s,
            (xc, l.grid_y + l.grid_h + 10),
            l.tick,
            false,
            INK,
            Align::Right,
        )?;
    }

    // Axis titles.
    let axis_h = (AXIS * 1.3).round() as i32;
    text_up(
        root,
        &h.row_label,
        (
            MARGIN + axis_h / 2,
            l.grid_y + l.grid_h.max(l.row_title_w) / 2,
        ),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;
    text(
        root,
        &h.col_label,
        (
            l.grid_x + l.grid_w / 2,
            l.grid_y + l.grid_h + l.col_labels_h + axis_h / 2,
        ),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;

    // Colour bar: a vertical gradient, a frame, ticks and the value label.
    let (bx, by, bh) = (l.bar_x, l.grid_y, l.bar_h);
    for py in 0..bh {
        let t = 1.0 - py as f64 / (bh - 1).max(1) as f64;
        root.draw(&Rectangle::new(
            [(bx, by + py), (bx + BAR_W - 1, by + py + 1)],
            viridis(t).filled(),
        ))
        .map_err(draw_err)?;
    }
    root.draw(&Rectangle::new(
        [(bx, by), (bx + BAR_W - 1, by + bh - 1)],
        GREY.stroke_width(1),
    ))
    .map_err(draw_err)?;
    for (v, s) in &l.bar_ticks {
        let ty = by + bh - 1 - (l.t(*v) * (bh - 1) as f64).round() as i32;
        root.draw(&PathElement::new(
            vec![(bx + BAR_W - 1, ty), (bx + BAR_W + 5, ty)],
            GREY.stroke_width(1),
        ))
        .map_err(draw_err)?;
        text(
            root,
            s,
            (bx + BAR_W + 8, ty),
            TICK_MAX,
            false,
            INK,
            Align::Left,
        )?;
    }
    text_up(
        root,
        &h.value_label,
        (bx + BAR_W + 8 + l.bar_tick_w + 16 + axis_h / 2, by + bh / 2),
        AXIS,
        false,
        INK,
        Align::Center,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> SkillWordMap {
        SkillWordMap {
            num_codes: 3,
            words: vec!["red".into(), "ball".into()],
            counts: vec![vec![3, 1], vec![0, 0], vec![1, 3]],
            skipped: 0,
        }
    }

    #[test]
    fn a_map_becomes_one_heatmap_per_normalisation_item4() {
        let m = map();
        for norm in MapNorm::ALL {
            let h = Heatmap::of_map("t", &m, norm);
            assert_eq!(h.rows, ["z0", "z1", "z2"]);
            assert_eq!(h.cols, m.words);
            assert_eq!(h.values, m.normalised(norm), "{norm:?}");
            assert_eq!(h.value_label, MatrixNorm::from(norm).value_label());
            assert_eq!(
                (h.row_label.as_str(), h.col_label.as_str()),
                ("skill code", "instruction word")
            );
        }
        let h = Heatmap::of_map("t", &m, MapNorm::PerWord);
        assert_eq!(h.values[0], [0.75, 0.25]);
    }

    #[test]
    fn select_keeps_the_rows_and_columns_named_item4() {
        let h = Heatmap::of_map("t", &map(), MapNorm::PerWord).select(&[0, 2, 7], &[1]);
        assert_eq!(h.rows, ["z0", "z2"], "an index past the end is skipped");
        assert_eq!(h.cols, ["ball"]);
        assert_eq!(
            h.values,
            [[0.25], [0.75]],
            "normalised over all codes first"
        );
    }
}
