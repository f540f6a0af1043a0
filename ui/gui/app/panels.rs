//! The analysis panels: codebook usage (an egui_plot bar chart), the clicked code's instructions
//! and dataset steps, the skill timeline with its legend (the reconstruction is in
//! [`super::recon`], the skill-word heatmap in [`super::heatmap`]). They read the session's view
//! and turn clicks into command lines; none of them changes the session.

use super::{skill_color, LcsdApp, ACCENT, BAD, DIM, OK, WARN};
use egui::{pos2, vec2, Color32, CornerRadius, FontId, Rect, RichText, Sense, Stroke, Ui};
use egui_plot::{Bar, BarChart, MarkerShape, Plot, PlotPoint, Points};
use lcsd::session::{collapsed, skill_runs, Focus};

pub(super) fn section(ui: &mut Ui, title: &str, add: impl FnOnce(&mut Ui)) {
    egui::Frame::group(ui.style())
        .inner_margin(egui::Margin::same(8))
        .show(ui, |ui| {
            ui.set_width(ui.available_width());
            ui.label(RichText::new(title).strong().color(ACCENT));
            ui.add_space(2.0);
            add(ui);
        });
}

/// Codebook usage: counts per code, dead codes marked, the verdict, a collapse warning.
pub fn codebook(app: &mut LcsdApp, ui: &mut Ui) {
    let Some(cb) = app.view.codebook.clone() else {
        section(ui, "Codebook usage", |ui| {
            ui.label(RichText::new("Count how often each skill code is in force.").color(DIM));
            if ui.button("Count codes (codebook)").clicked() {
                app.submit("codebook");
            }
        });
        app.bar_rects.clear();
        return;
    };
    let s = &cb.stats;
    section(ui, "Codebook usage", |ui| {
        ui.horizontal_wrapped(|ui| {
            ui.label(format!(
                "{} of {} codes used · perplexity {:.2} · top code {} carries {:.0}% · {} {} steps",
                s.used,
                s.counts.len(),
                s.perplexity,
                s.top_code.map_or("-".into(), |c| format!("z{c}")),
                s.top_share * 100.0,
                s.total,
                cb.source.name()
            ));
        });
        if s.collapsed {
            egui::Frame::new()
                .fill(Color32::from_rgb(90, 20, 20))
                .inner_margin(egui::Margin::same(6))
                .corner_radius(CornerRadius::same(4))
                .show(ui, |ui| {
                    ui.label(
                        RichText::new(format!("INDEX COLLAPSE: {}", s.verdict))
                            .color(Color32::WHITE)
                            .strong(),
                    );
                });
        } else {
            let c = if s.dead.is_empty() { OK } else { WARN };
            ui.label(RichText::new(&s.verdict).color(c));
        }
        if !s.dead.is_empty() {
            let dead: Vec<String> = s.dead.iter().map(|d| format!("z{d}")).collect();
            ui.label(
                RichText::new(format!("dead codes (x in the chart): {}", dead.join(" ")))
                    .color(BAD),
            );
        }
        let selected = app.selected_code;
        let lit = app.highlighted_codes();
        let bars: Vec<Bar> = s
            .counts
            .iter()
            .enumerate()
            .map(|(k, &n)| {
                let mut b = Bar::new(k as f64, n as f64)
                    .width(0.8)
                    .name(format!("z{k}"))
                    .fill(skill_color(k as u32));
                if lit.contains(&(k as u32)) {
                    b = b.stroke(Stroke::new(2.5, Color32::WHITE));
                }
                b
            })
            .collect();
        let dead: Vec<[f64; 2]> = s.dead.iter().map(|&d| [d as f64, 0.0]).collect();
        let max = s.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
        let m = s.counts.len();
        let mut hovered_x = None;
        let resp = Plot::new("codebook-plot")
            .height(170.0)
            .allow_zoom(false)
            .allow_drag(false)
            .allow_scroll(false)
            .allow_boxed_zoom(false)
            .allow_double_click_reset(false)
            .show_grid([false, true])
            .include_y(0.0)
            .include_y(max * 1.08)
            .include_x(-0.7)
            .include_x(m as f64 - 0.3)
            .x_grid_spacer(egui_plot::uniform_grid_spacer(|_| [1.0, 5.0, 10.0]))
            .x_axis_formatter(move |mark, _| {
                let v = mark.value;
                if (v - v.round()).abs() < 1e-6 && v >= 0.0 && (v as usize) < m {
                    format!("z{}", v.round() as i64)
                } else {
                    String::new()
                }
            })
            .y_axis_min_width(36.0)
            .show(ui, |pu| {
                pu.bar_chart(BarChart::new("steps per code", bars));
                if !dead.is_empty() {
                    pu.points(
                        Points::new("dead codes", dead)
                            .shape(MarkerShape::Cross)
                            .color(BAD)
                            .radius(6.0),
                    );
                }
                hovered_x = pu.pointer_coordinate().map(|p| p.x);
            });
        app.bar_rects = s
            .counts
            .iter()
            .enumerate()
            .map(|(k, &n)| {
                let a = resp
                    .transform
                    .position_from_point(&PlotPoint::new(k as f64 - 0.4, n as f64));
                let b = resp
                    .transform
                    .position_from_point(&PlotPoint::new(k as f64 + 0.4, 0.0));
                (k as u32, Rect::from_two_pos(a, b))
            })
            .collect();
        if resp.response.clicked() {
            if let Some(x) = hovered_x {
                let k = x.round();
                if k >= 0.0 && (k as usize) < m {
                    app.clear_word();
                    app.select_code(k as u32);
                }
            }
        }
        ui.label(
            RichText::new("Click a bar or a code to list its instructions and steps.").color(DIM),
        );
        ui.horizontal_wrapped(|ui| {
            ui.spacing_mut().item_spacing.x = 4.0;
            for (k, &n) in s.counts.iter().enumerate() {
                let k = k as u32;
                let text =
                    RichText::new(format!("z{k}")).color(if n == 0 { BAD } else { skill_color(k) });
                if ui
                    .selectable_label(selected == Some(k) || lit.contains(&k), text)
                    .on_hover_text(format!("code z{k}: {n} steps"))
                    .clicked()
                {
                    app.clear_word();
                    app.select_code(k);
                }
            }
        });
        let mut export = false;
        ui.horizontal(|ui| {
            let label = ui.label("export to");
            ui.add(
                egui::TextEdit::singleline(&mut app.codebook_export_path)
                    .id_salt("codebook-export-path")
                    .desired_width((ui.available_width() - 160.0).max(160.0)),
            )
            .labelled_by(label.id);
            export = ui.button("Export codebook PNG").clicked();
        });
        if export {
            app.codebook_export_path = super::absolute_path(&app.codebook_export_path);
            let line = format!(
                "export codebook {}",
                lcsd::session::quote(&app.codebook_export_path)
            );
            app.submit(&line);
        }
    });
}

/// The clicked code: the dataset instructions and steps that use it, and its rollout steps.
pub fn code_details(app: &mut LcsdApp, ui: &mut Ui) {
    let Some(code) = app.selected_code else {
        return;
    };
    let mut submit: Vec<String> = Vec::new();
    section(ui, &format!("Code z{code}"), |ui| {
        let in_rollout: Vec<usize> = app
            .view
            .rollout_steps
            .iter()
            .enumerate()
            .filter(|(_, s)| s.skill == Some(code))
            .map(|(i, _)| i)
            .collect();
        if !in_rollout.is_empty() {
            ui.label(format!(
                "in the rollout: {} of {} steps (first at step {})",
                in_rollout.len(),
                app.view.rollout_steps.len(),
                in_rollout[0]
            ));
        }
        match &app.code_usage {
            None if app.view.data.is_none() => {
                ui.label(
                    RichText::new(
                        "Load a dataset (`load data PATH`) to list the instructions that use it.",
                    )
                    .color(DIM),
                );
            }
            None => {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.label("finding the dataset steps that use it…");
                });
            }
            Some(Err(e)) => {
                ui.label(RichText::new(e).color(BAD));
            }
            Some(Ok(u)) => {
                ui.label(format!(
                    "{} of {} dataset steps ({:.1}%) in {} episodes, {} distinct instructions",
                    u.steps,
                    u.total_steps,
                    100.0 * u.steps as f64 / u.total_steps.max(1) as f64,
                    u.episodes,
                    u.distinct_instructions
                ));
                if u.steps == 0 {
                    ui.label(RichText::new("a dead code: no dataset step uses it").color(BAD));
                    return;
                }
                ui.label(RichText::new("Instructions (steps in this code)").strong());
                egui::ScrollArea::vertical()
                    .id_salt(("code-instructions-scroll", code))
                    .auto_shrink([false, true])
                    .max_height(190.0)
                    .show(ui, |ui| {
                        for (text, n) in &u.instructions {
                            ui.horizontal(|ui| {
                                ui.add_sized(
                                    [34.0, 18.0],
                                    egui::Label::new(RichText::new(n.to_string()).monospace()),
                                );
                                // Long instructions end in "…" (hover shows them whole).
                                ui.add(egui::Label::new(text.as_str()).truncate());
                            });
                        }
                    });
                if u.distinct_instructions > u.instructions.len() {
                    ui.label(
                        RichText::new(format!(
                            "… and {} more instructions",
                            u.distinct_instructions - u.instructions.len()
                        ))
                        .color(DIM),
                    );
                }
                ui.add_space(4.0);
                ui.label(
                    RichText::new("Dataset steps (click to open the episode at that step)")
                        .strong(),
                );
                egui::ScrollArea::vertical()
                    .id_salt(("code-runs-scroll", code))
                    .auto_shrink([false, true])
                    .max_height(120.0)
                    .show(ui, |ui| {
                        ui.horizontal_wrapped(|ui| {
                            for r in &u.runs {
                                let label =
                                    format!("ep {} · {}..{}", r.episode, r.start, r.start + r.len);
                                if ui.small_button(label).clicked() {
                                    submit.push(format!("episode {}", r.episode));
                                    submit.push(format!("frame {}", r.start));
                                }
                            }
                        })
                    });
                if u.total_runs > u.runs.len() {
                    ui.label(RichText::new(format!("… {} runs in all", u.total_runs)).color(DIM));
                }
            }
        }
    });
    for l in submit {
        app.submit(&l);
    }
}

/// A step number's spacing on the timeline: the smallest of 1, 2, 5, 10, 20, 50, ... steps that
/// leaves `min_px` between ticks of cells `cell` wide.
fn tick_every(cell: f32, min_px: f32) -> usize {
    let mut base = 1usize;
    loop {
        for m in [1, 2, 5] {
            if (base * m) as f32 * cell >= min_px {
                return base * m;
            }
        }
        base *= 10;
    }
}

/// The skill timeline of the shown rollout or episode: one coloured cell per step, step numbers
/// spaced below, the shown frame marked, the selected codes' steps outlined (the others dimmed),
/// a legend of the colours; clicking a step shows that frame, clicking a legend entry selects
/// its code. While a `run` is going, the steps taken since it started show as grey cells.
pub fn timeline(app: &mut LcsdApp, ui: &mut Ui) {
    let episode = app.view.focus == Focus::Episode;
    let per_step: Vec<Option<u32>> = match (&app.view.episode, episode) {
        (Some(e), true) => match &e.skills {
            Some(s) => s.iter().map(|&k| Some(k)).collect(),
            None => vec![None; e.actions.len()],
        },
        _ => app.view.rollout_steps.iter().map(|s| s.skill).collect(),
    };
    let actions: Vec<String> = match (&app.view.episode, episode) {
        (Some(e), true) => e.actions.iter().map(|a| a.to_string()).collect(),
        _ => app
            .view
            .rollout_steps
            .iter()
            .map(|s| s.action.name().to_string())
            .collect(),
    };
    // Steps of a running rollout not in the view yet.
    let pending = match (episode, app.live_step()) {
        (false, Some(n)) => n.saturating_sub(per_step.len()),
        _ => 0,
    };
    let title = if episode {
        "Skill timeline (dataset episode)"
    } else {
        "Skill timeline (rollout)"
    };
    let lit = app.highlighted_codes();
    let mut click = None;
    let mut select = None;
    let mut labels = Vec::new();
    section(ui, title, |ui| {
        let n = per_step.len() + pending;
        if n == 0 {
            ui.label(RichText::new("No steps yet: Step or Run.").color(DIM));
            return;
        }
        let runs = skill_runs(&per_step);
        let width = ui.available_width();
        let cell = (width / n as f32).clamp(2.0, 18.0);
        let per_row = ((width / cell).floor() as usize).max(1);
        let rows = n.div_ceil(per_row);
        let (h, axis) = (22.0, 14.0);
        let row_h = h + axis + 2.0;
        let (resp, painter) = ui.allocate_painter(vec2(width, rows as f32 * row_h), Sense::click());
        let at = |i: usize| {
            let (r, c) = (i / per_row, i % per_row);
            Rect::from_min_size(
                resp.rect.min + vec2(c as f32 * cell, r as f32 * row_h),
                vec2(cell, h),
            )
        };
        for i in 0..n {
            let r = at(i).shrink2(vec2(if cell > 4.0 { 0.5 } else { 0.0 }, 0.0));
            let s = per_step.get(i).copied().flatten();
            let mut c = s.map(skill_color).unwrap_or(Color32::from_gray(60));
            if i >= per_step.len() {
                c = Color32::from_gray(90);
            } else if !lit.is_empty() && !s.is_some_and(|k| lit.contains(&k)) {
                c = c.gamma_multiply(0.3);
            }
            painter.rect_filled(r, CornerRadius::ZERO, c);
        }
        // The selected codes' runs, outlined.
        for run in runs.iter().filter(|r| lit.contains(&r.skill)) {
            for i in run.start..run.start + run.len {
                let r = at(i);
                painter.line_segment(
                    [r.left_top(), r.right_top()],
                    Stroke::new(2.0, Color32::WHITE),
                );
                painter.line_segment(
                    [r.left_bottom(), r.right_bottom()],
                    Stroke::new(2.0, Color32::WHITE),
                );
            }
        }
        // Label runs wide enough to hold their code with a margin.
        let font = FontId::monospace(11.0);
        for run in &runs {
            let w = run.len as f32 * cell;
            if run.start / per_row != (run.start + run.len - 1) / per_row {
                continue;
            }
            let g = painter.layout_no_wrap(format!("z{}", run.skill), font.clone(), Color32::BLACK);
            if g.size().x + 6.0 > w {
                continue;
            }
            let r0 = at(run.start);
            let rect = Rect::from_center_size(pos2(r0.min.x + w / 2.0, r0.center().y), g.size());
            labels.push((format!("z{}", run.skill), rect));
            painter.galley(rect.min, g, Color32::BLACK);
        }
        // Step numbers under the cells, spaced so that they never touch.
        let widest = painter
            .layout_no_wrap(format!("{}", n), FontId::proportional(10.0), DIM)
            .size()
            .x;
        let every = tick_every(cell, widest + 10.0);
        for i in (0..n).step_by(every) {
            let r = at(i);
            let g = painter.layout_no_wrap(i.to_string(), FontId::proportional(10.0), DIM);
            // Each number starts at its step; one that would run past the row's end is left out.
            let x = r.min.x + 1.0;
            if x + g.size().x > resp.rect.max.x {
                continue;
            }
            let rect = Rect::from_min_size(pos2(x, r.max.y + 1.0), g.size());
            painter.line_segment(
                [r.left_bottom(), r.left_bottom() + vec2(0.0, 2.0)],
                Stroke::new(1.0, DIM),
            );
            labels.push((i.to_string(), rect));
            painter.galley(rect.min, g, DIM);
        }
        let cursor = app.view.frame_index;
        if pending == 0 && cursor < per_step.len() {
            painter.rect_stroke(
                at(cursor).expand(1.5),
                CornerRadius::ZERO,
                Stroke::new(2.0, Color32::WHITE),
                egui::StrokeKind::Outside,
            );
        } else {
            let r = at(n - 1);
            painter.line_segment(
                [r.right_top(), r.right_bottom()],
                Stroke::new(2.0, Color32::WHITE),
            );
        }
        let pick = |p: egui::Pos2| -> Option<usize> {
            let c = ((p.x - resp.rect.min.x) / cell).floor() as usize;
            let r = ((p.y - resp.rect.min.y) / row_h).floor() as usize;
            let i = r * per_row + c;
            (c < per_row && i < per_step.len()).then_some(i)
        };
        if let Some(i) = resp.hover_pos().and_then(pick) {
            let text = format!(
                "step {i}: {}{}",
                actions.get(i).map(String::as_str).unwrap_or("?"),
                per_step[i]
                    .map(|k| format!(", skill z{k}"))
                    .unwrap_or_default()
            );
            if resp.clicked() {
                click = Some(i);
            }
            resp.on_hover_text_at_pointer(text);
        }
        if pending > 0 {
            ui.label(
                RichText::new(format!(
                    "running: step {n} (grey: taken since the run started; their skills show when it ends)"
                ))
                .color(super::WARN),
            );
        }
        // The legend: each code of the sequence, its colour and its steps.
        let mut used: Vec<(u32, usize)> = Vec::new();
        for k in per_step.iter().flatten() {
            match used.iter_mut().find(|(c, _)| c == k) {
                Some((_, m)) => *m += 1,
                None => used.push((*k, 1)),
            }
        }
        used.sort();
        if !used.is_empty() {
            ui.horizontal_wrapped(|ui| {
                ui.spacing_mut().item_spacing.x = 10.0;
                ui.label(RichText::new("legend").color(DIM));
                for (k, m) in &used {
                    ui.horizontal(|ui| {
                        ui.spacing_mut().item_spacing.x = 3.0;
                        let (r, _) = ui.allocate_exact_size(vec2(12.0, 12.0), Sense::hover());
                        ui.painter()
                            .rect_filled(r, CornerRadius::same(2), skill_color(*k));
                        let on = lit.contains(k);
                        let text = RichText::new(format!("z{k} · {m}")).monospace();
                        if ui
                            .selectable_label(on, text)
                            .on_hover_text(format!("code z{k}: {m} steps here (click: select it)"))
                            .clicked()
                        {
                            select = Some(*k);
                        }
                    });
                }
            });
        }
        let distinct = used.len();
        ui.label(
            RichText::new(format!(
                "{} steps · {} runs · {} distinct skills: {}",
                per_step.len(),
                runs.len(),
                distinct,
                abbreviate(
                    &runs
                        .iter()
                        .map(|r| format!("z{}", r.skill))
                        .collect::<Vec<_>>(),
                    14
                )
            ))
            .monospace()
            .color(DIM),
        );
    });
    app.timeline_labels = labels;
    if let Some(i) = click {
        app.submit(&format!("frame {i}"));
    }
    if let Some(k) = select {
        app.clear_word();
        app.select_code(k);
    }
}

/// `items` joined by arrows, with at most `max / 2` at each end and the count left out between.
fn abbreviate(items: &[String], max: usize) -> String {
    let (head, hidden, tail) = collapsed(items, max / 2);
    if hidden == 0 {
        return head.join(" → ");
    }
    format!(
        "{} → … {hidden} more … → {}",
        head.join(" → "),
        tail.join(" → ")
    )
}
