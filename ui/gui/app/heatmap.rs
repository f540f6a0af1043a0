//! The skill-word heatmap panel (codes × words), painted cell by cell: word labels rotated
//! above the columns in a band as tall as the longest of them (never clipped), a viridis colour
//! bar with its scale on the right, hover values, a click on a row selecting its code and a click
//! on a word selecting the word and the codes where it is strongest; its PNG export.

use super::panels::section;
use super::{skill_color, LcsdApp, DIM};
use egui::{pos2, vec2, Align2, Color32, CornerRadius, FontId, Rect, RichText, Sense, Stroke, Ui};
use lcsd::eval::{MapNorm, SkillWordMap};
use lcsd::frontend::style;
use lcsd::report::Heatmap;

/// Words shown at most (the most frequent).
const MAX_WORDS: usize = 40;
/// The narrowest column: a rotated 11-point label is about this wide.
const MIN_CELL: f32 = 14.0;
/// Longer words are shown shortened with "…" (whole on hover).
const MAX_WORD_CHARS: usize = 48;
const BAR_GAP: f32 = 10.0;
const BAR_W: f32 = 14.0;
const TICK_W: f32 = 60.0;

/// The style table's viridis.
fn viridis(t: f64) -> Color32 {
    super::grid::rgb(style::viridis(t.clamp(0.0, 1.0)))
}

/// The label of a normalisation in the panel's switch.
pub fn norm_label(norm: MapNorm) -> &'static str {
    match norm {
        MapNorm::Raw => "counts",
        MapNorm::PerCode => "P(word | code)",
        MapNorm::PerWord => "P(code | word)",
        MapNorm::Lift => "lift",
        MapNorm::Pmi => "PMI (bits)",
    }
}

/// The codes where word `j` is strongest: by P(code | word), the best and every code within
/// half of it, at most three. None when no code uses the word.
pub fn strongest_codes(map: &SkillWordMap, j: usize) -> Vec<u32> {
    if j >= map.words.len() {
        return Vec::new();
    }
    let p = map.normalised(MapNorm::PerWord);
    let mut codes: Vec<(u32, f64)> = p
        .iter()
        .enumerate()
        .map(|(k, r)| (k as u32, r[j]))
        .filter(|(_, v)| *v > 0.0)
        .collect();
    codes.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let best = codes.first().map_or(0.0, |c| c.1);
    codes
        .into_iter()
        .take_while(|(_, v)| *v >= best / 2.0)
        .take(3)
        .map(|(k, _)| k)
        .collect()
}

/// A value of the colour scale as its tick writes it.
fn tick_text(v: f64, counts: bool) -> String {
    if counts {
        format!("{}", v.round() as i64)
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// A word as its column label shows it.
fn shown_word(w: &str) -> String {
    if w.chars().count() <= MAX_WORD_CHARS {
        w.to_string()
    } else {
        let head: String = w.chars().take(MAX_WORD_CHARS - 1).collect();
        format!("{head}…")
    }
}

/// What the heatmap drew in the last frame (screen rectangles), for hit tests and tests.
#[derive(Clone, Debug)]
pub struct HeatLayout {
    /// The whole painted area.
    pub area: Rect,
    /// The first cell's top-left corner and a cell's size.
    pub origin: egui::Pos2,
    pub cell: egui::Vec2,
    /// Each shown word's label (rotated: tall and narrow).
    pub words: Vec<(String, Rect)>,
    /// The colour bar.
    pub bar: Rect,
    /// The scale's ticks: text and where it is drawn.
    pub ticks: Vec<(String, Rect)>,
}

/// The skill-word map panel.
pub fn heatmap(app: &mut LcsdApp, ui: &mut Ui) {
    let mut submit = None;
    let mut select = None;
    let mut pick_word = None;
    section(ui, "Skill-word map", |ui| {
        let Some(r) = &app.view.map else {
            ui.label(
                RichText::new(
                    "Which instruction words co-occur with which code, over the loaded data.",
                )
                .color(DIM),
            );
            app.heat = None;
            if ui.button("Build the map (map)").clicked() {
                submit = Some("map".to_string());
            }
            return;
        };
        let m = &r.map;
        ui.label(format!(
            "{} codes × {} words over {} episodes · MI(code; word) = {:.3} bits",
            m.num_codes,
            m.words.len(),
            r.episodes,
            r.mi_bits
        ));
        ui.horizontal_wrapped(|ui| {
            for norm in MapNorm::ALL {
                ui.selectable_value(&mut app.heat_norm, norm, norm_label(norm));
            }
        });
        if m.words.is_empty() || m.num_codes == 0 {
            ui.label(
                RichText::new("the map is empty (no words outside the stop words)").color(DIM),
            );
            app.heat = None;
            return;
        }
        let h = Heatmap::of_map(String::new(), m, app.heat_norm);
        let values = &h.values;
        let flat = || values.iter().flatten().copied().filter(|v| v.is_finite());
        let vmin = flat().fold(0.0f64, f64::min);
        let mut vmax = flat().fold(f64::MIN, f64::max);
        if vmax - vmin < 1e-12 {
            vmax = vmin + 1.0;
        }
        let font = FontId::proportional(11.0);
        let text_col = Color32::from_gray(200);
        let row_galleys: Vec<_> = h
            .rows
            .iter()
            .map(|t| {
                ui.painter()
                    .layout_no_wrap(t.clone(), FontId::monospace(11.0), text_col)
            })
            .collect();
        let label_w = row_galleys.iter().map(|g| g.size().x).fold(0.0, f32::max) + 8.0;
        let room = ui.available_width() - label_w - BAR_GAP - BAR_W - TICK_W;
        let fit = ((room / MIN_CELL).floor() as usize).max(1);
        let words = m.words.len().min(MAX_WORDS).min(fit);
        let cell = (room / words as f32).clamp(MIN_CELL, 26.0);
        let ch = cell.min(18.0);
        let word_galleys: Vec<_> = h
            .cols
            .iter()
            .take(words)
            .map(|w| {
                ui.painter()
                    .layout_no_wrap(shown_word(w), font.clone(), text_col)
            })
            .collect();
        let label_h = word_galleys.iter().map(|g| g.size().x).fold(0.0, f32::max) + 8.0;
        let rows = m.num_codes.min(values.len());
        let grid_w = cell * words as f32;
        let grid_h = ch * rows as f32;
        let size = vec2(
            label_w + grid_w + BAR_GAP + BAR_W + TICK_W,
            label_h + grid_h.max(48.0),
        );
        let (resp, painter) = ui.allocate_painter(size, Sense::click());
        let origin = resp.rect.min + vec2(label_w, label_h);
        let lit = app.highlighted_codes();
        let word_sel = app.selected_word.as_deref();
        let mut layout = HeatLayout {
            area: resp.rect,
            origin,
            cell: vec2(cell, ch),
            words: Vec::new(),
            bar: Rect::NOTHING,
            ticks: Vec::new(),
        };
        for (j, g) in word_galleys.into_iter().enumerate() {
            let x = origin.x + (j as f32 + 0.5) * cell;
            let p = pos2(x, origin.y - 4.0);
            let (gw, gh) = (g.size().x, g.size().y);
            let selected = word_sel == Some(h.cols[j].as_str());
            let col = if selected { Color32::WHITE } else { text_col };
            painter.add(
                egui::epaint::TextShape::new(p, g, col)
                    .with_angle_and_anchor(-std::f32::consts::FRAC_PI_2, Align2::LEFT_CENTER),
            );
            let rect = Rect::from_min_max(pos2(x - gh / 2.0, p.y - gw), pos2(x + gh / 2.0, p.y));
            layout.words.push((h.cols[j].clone(), rect));
        }
        for (k, row) in values.iter().enumerate().take(rows) {
            let y = origin.y + k as f32 * ch;
            let on = lit.contains(&(k as u32));
            painter.galley(
                pos2(
                    origin.x - 4.0 - row_galleys[k].size().x,
                    y + (ch - row_galleys[k].size().y) / 2.0,
                ),
                row_galleys[k].clone(),
                if on {
                    Color32::WHITE
                } else {
                    skill_color(k as u32)
                },
            );
            for (j, &v) in row.iter().enumerate().take(words) {
                let r = Rect::from_min_size(pos2(origin.x + j as f32 * cell, y), vec2(cell, ch));
                let t = (v - vmin) / (vmax - vmin);
                painter.rect_filled(r.shrink(0.5), CornerRadius::ZERO, viridis(t));
            }
            if on {
                painter.rect_stroke(
                    Rect::from_min_size(pos2(origin.x, y), vec2(grid_w, ch)),
                    CornerRadius::ZERO,
                    Stroke::new(1.5, Color32::WHITE),
                    egui::StrokeKind::Outside,
                );
            }
        }
        if let Some(j) = word_sel.and_then(|w| h.cols.iter().take(words).position(|c| c == w)) {
            painter.rect_stroke(
                Rect::from_min_size(
                    pos2(origin.x + j as f32 * cell, origin.y),
                    vec2(cell, grid_h),
                ),
                CornerRadius::ZERO,
                Stroke::new(1.5, Color32::WHITE),
                egui::StrokeKind::Outside,
            );
        }
        // The colour bar: the top is the largest value.
        let bar = Rect::from_min_size(
            pos2(origin.x + grid_w + BAR_GAP, origin.y),
            vec2(BAR_W, grid_h.max(48.0)),
        );
        let strips = 48;
        for s in 0..strips {
            let f0 = s as f32 / strips as f32;
            let r = Rect::from_min_max(
                pos2(
                    bar.min.x,
                    bar.max.y - (f0 + 1.0 / strips as f32) * bar.height(),
                ),
                pos2(bar.max.x, bar.max.y - f0 * bar.height()),
            );
            painter.rect_filled(
                r,
                CornerRadius::ZERO,
                viridis((f0 + 0.5 / strips as f32) as f64),
            );
        }
        painter.rect_stroke(
            bar,
            CornerRadius::ZERO,
            Stroke::new(1.0, DIM),
            egui::StrokeKind::Outside,
        );
        layout.bar = bar;
        let n_ticks = if bar.height() >= 120.0 { 5 } else { 3 };
        let counts = app.heat_norm == MapNorm::Raw;
        // Top tick first, bottom tick last: `ui.put` leaves the cursor below the rect it was
        // given, so the last label put must be the lowest one, or the widgets after the map
        // would be laid out over it.
        for i in (0..n_ticks).rev() {
            let f = i as f64 / (n_ticks - 1) as f64;
            let v = vmin + f * (vmax - vmin);
            let y = bar.max.y - f as f32 * bar.height();
            painter.line_segment(
                [pos2(bar.max.x, y), pos2(bar.max.x + 4.0, y)],
                Stroke::new(1.0, DIM),
            );
            let text = tick_text(v, counts);
            let rect =
                Rect::from_min_size(pos2(bar.max.x + 6.0, y - 7.0), vec2(TICK_W - 6.0, 14.0));
            ui.put(
                rect,
                egui::Label::new(RichText::new(&text).size(10.0).color(text_col)).selectable(false),
            );
            layout.ticks.push((text, rect));
        }
        layout.ticks.reverse();
        if let Some(p) = resp.hover_pos().filter(|p| layout.area.contains(*p)) {
            let j = ((p.x - layout.origin.x) / layout.cell.x).floor();
            let k = ((p.y - layout.origin.y) / layout.cell.y).floor();
            if j >= 0.0 && (j as usize) < words {
                let j = j as usize;
                if p.y < origin.y {
                    if resp.clicked() {
                        pick_word = Some(j);
                    }
                    let codes: Vec<String> = strongest_codes(m, j)
                        .iter()
                        .map(|k| format!("z{k}"))
                        .collect();
                    resp.on_hover_text_at_pointer(format!(
                        "\"{}\" (click: select its strongest codes: {})",
                        m.words[j],
                        if codes.is_empty() {
                            "none".into()
                        } else {
                            codes.join(" ")
                        }
                    ));
                } else if k >= 0.0 && (k as usize) < rows {
                    let k = k as usize;
                    let count = m.counts[k][j];
                    let per = m.normalised(MapNorm::PerCode)[k][j];
                    let per_word = m.normalised(MapNorm::PerWord)[k][j];
                    if resp.clicked() {
                        select = Some(k as u32);
                    }
                    let mut text = format!(
                        "z{k} × \"{}\"\ncount {count}\nP(word | code) {per:.3}\nP(code | word) {per_word:.3}",
                        m.words[j]
                    );
                    if matches!(app.heat_norm, MapNorm::Lift | MapNorm::Pmi) {
                        text.push_str(&format!("\n{} {:.3}", h.value_label, values[k][j]));
                    }
                    resp.on_hover_text_at_pointer(text);
                }
            }
        }
        ui.label(
            RichText::new(format!(
                "colour: {}, {} (dark) to {} (yellow)",
                h.value_label,
                tick_text(vmin, counts),
                tick_text(vmax, counts)
            ))
            .color(DIM),
        );
        if m.words.len() > words {
            ui.label(
                RichText::new(format!(
                    "the {words} most frequent of {} words",
                    m.words.len()
                ))
                .color(DIM),
            );
        }
        if let Some(w) = &app.selected_word {
            let codes: Vec<String> = app.word_codes.iter().map(|k| format!("z{k}")).collect();
            ui.label(format!(
                "word \"{w}\": strongest in {}",
                if codes.is_empty() {
                    "no code".into()
                } else {
                    codes.join(" ")
                }
            ));
        }
        app.heat = Some(layout);
        ui.horizontal(|ui| {
            let label = ui.label("export to");
            ui.add(
                egui::TextEdit::singleline(&mut app.export_path)
                    .id_salt("heatmap-export-path")
                    .desired_width((ui.available_width() - 150.0).max(160.0)),
            )
            .labelled_by(label.id);
            if ui.button("Export heatmap PNG").clicked() {
                app.export_path = super::absolute_path(&app.export_path);
                submit = Some(format!(
                    "export heatmap {} {}",
                    lcsd::session::quote(&app.export_path),
                    app.heat_norm.name()
                ));
            }
        });
    });
    if let Some(l) = submit {
        app.submit(&l);
    }
    if let Some(k) = select {
        app.clear_word();
        app.select_code(k);
    }
    if let Some(j) = pick_word {
        if let Some(m) = app.view.map.as_ref().map(|r| &r.map) {
            let codes = strongest_codes(m, j);
            app.selected_word = Some(m.words[j].clone());
            app.word_codes = codes.clone();
            if let Some(&k) = codes.first() {
                app.select_code(k);
            }
        }
    }
}
