//! The comparison window (`compare PATH`, key `v`): the loaded checkpoint and a second one on
//! the loaded dataset in two columns, each with its codebook usage (bars coloured by code, dead
//! codes crossed), codes used, perplexity, retrieval against chance and the words that mark its
//! most used codes. A box and a button start a comparison with another checkpoint.

use super::panels::section;
use super::{skill_color, LcsdApp, BAD, DIM, WARN};
use egui::{RichText, Ui};
use egui_plot::{Bar, BarChart, MarkerShape, Plot, Points};
use lcsd::session::{Command, CompareSide};
use std::path::PathBuf;

/// Codes whose marking words each column lists.
const WORD_ROWS: usize = 10;

/// Shows the comparison window when it is open.
pub fn window(app: &mut LcsdApp, ctx: &egui::Context) {
    let mut open = app.views.compare_open;
    if !open {
        return;
    }
    egui::Window::new("Compare")
        .open(&mut open)
        .default_pos([440.0, 40.0])
        .default_size([920.0, 640.0])
        .show(ctx, |ui| compare(app, ui));
    app.views.compare_open = open;
}

fn compare(app: &mut LcsdApp, ui: &mut Ui) {
    ui.horizontal(|ui| {
        ui.label("compare with");
        ui.add(
            egui::TextEdit::singleline(&mut app.views.compare_path)
                .hint_text("checkpoint PATH")
                .desired_width(360.0),
        );
        let path = app.views.compare_path.trim().to_string();
        if ui
            .add_enabled(!path.is_empty(), egui::Button::new("Compare"))
            .clicked()
        {
            app.submit(&Command::Compare(PathBuf::from(path)).to_string());
        }
    });
    let Some(r) = app.view.compare.clone() else {
        ui.label(
            RichText::new(
                "Load a checkpoint and a dataset, then compare a second checkpoint on that data.",
            )
            .color(DIM),
        );
        return;
    };
    ui.label(format!(
        "on {} ({}, {} episodes, {} steps, {} instructions)",
        r.data, r.level, r.episodes, r.steps, r.instructions
    ));
    let chance = r.chance();
    egui::ScrollArea::vertical()
        .id_salt("compare-scroll")
        .show(ui, |ui| {
            ui.columns(r.columns.len().max(1), |cols| {
                for (i, (side, label)) in r.columns.iter().zip(["A", "B"]).enumerate() {
                    column(&mut cols[i], i, label, side, chance);
                }
            });
        });
}

fn column(ui: &mut Ui, i: usize, label: &str, side: &CompareSide, chance: (f64, f64)) {
    section(
        ui,
        &format!("{label}: {} · iteration {}", side.method, side.iteration),
        |ui| {
            ui.label(RichText::new(&side.checkpoint).color(DIM));
            ui.label(RichText::new(side.usage_line()).strong());
            let line = side.retrieval_line(chance);
            ui.label(if side.retrieval.is_some() {
                RichText::new(line)
            } else {
                RichText::new(line).color(WARN)
            });
            let bars: Vec<Bar> = side
                .counts
                .iter()
                .enumerate()
                .map(|(k, &n)| {
                    Bar::new(k as f64, n as f64)
                        .width(0.8)
                        .name(format!("z{k}"))
                        .fill(skill_color(k as u32))
                })
                .collect();
            let dead: Vec<[f64; 2]> = side.dead.iter().map(|&d| [d as f64, 0.0]).collect();
            let max = side.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
            Plot::new(("compare-bars", i))
                .height(150.0)
                .allow_zoom(false)
                .allow_drag(false)
                .allow_scroll(false)
                .include_y(0.0)
                .include_y(max * 1.08)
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
                });
            if !side.dead.is_empty() {
                let dead: Vec<String> = side.dead.iter().map(|d| format!("z{d}")).collect();
                ui.label(RichText::new(format!("dead codes: {}", dead.join(" "))).color(BAD));
            }
            ui.label(RichText::new("most used codes and their words (highest lift)").color(DIM));
            egui::Grid::new(("compare-words", i))
                .striped(true)
                .show(ui, |ui| {
                    for m in side.codes.iter().take(WORD_ROWS) {
                        ui.label(
                            RichText::new(format!("z{}", m.code)).color(skill_color(m.code as u32)),
                        );
                        ui.label(format!("{} steps", m.steps));
                        let words: Vec<String> = m
                            .words
                            .iter()
                            .map(|(w, l)| format!("{w} {l:.1}×"))
                            .collect();
                        ui.label(words.join(", "));
                        ui.end_row();
                    }
                });
            if side.codes.len() > WORD_ROWS {
                ui.label(
                    RichText::new(format!("… {} more codes", side.codes.len() - WORD_ROWS))
                        .color(DIM),
                );
            }
        },
    );
}
