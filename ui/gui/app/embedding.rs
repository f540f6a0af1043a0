//! The embedding window (`embedding`, key `e`, the Embedding button): an egui_plot scatter of
//! the sampled encoder outputs coloured by their code, the code vectors as larger diamonds and
//! the dead codes as red crosses; hovering shows the nearest point's instruction, episode and
//! step ([`lcsd::report::Embedding::nearest_point`]). It opens when an `embedding` succeeds; the
//! comparison window ([`super::compare`]) opens likewise on `compare PATH`.

use super::panels::section;
use super::{skill_color, LcsdApp, ACCENT, BAD, DIM};
use egui::{Color32, RichText, Ui};
use egui_plot::{MarkerShape, Plot, PlotPoint, PlotTransform, Points};
use lcsd::report::EmbeddedPoint;
use lcsd::session::{Command, Outcome};

/// Screen distance (points) within which the pointer names a sampled output.
pub const HOVER_RADIUS: f32 = 12.0;

/// The state of the two analysis windows.
#[derive(Default)]
pub struct Views {
    pub embedding_open: bool,
    pub compare_open: bool,
    /// The compare window's checkpoint box.
    pub compare_path: String,
    /// The embedding plot's transform in the last frame (tests find points on screen with it).
    pub embedding_transform: Option<PlotTransform>,
    /// What the pointer is over: the nearest sampled output's text.
    pub hovered: Option<String>,
}

/// Opens the window of a successful `embedding` or `compare`.
pub fn on_outcome(app: &mut LcsdApp, o: &Outcome) {
    if !o.is_ok() {
        return;
    }
    match lcsd::session::parse(&o.command) {
        Ok(Command::Embedding(_)) => app.views.embedding_open = true,
        Ok(Command::Compare(p)) => {
            app.views.compare_open = true;
            app.views.compare_path = p.display().to_string();
        }
        _ => {}
    }
}

/// Shows the open windows.
pub fn windows(app: &mut LcsdApp, ctx: &egui::Context) {
    let mut open = app.views.embedding_open;
    if open {
        egui::Window::new("Embedding")
            .open(&mut open)
            .default_pos([440.0, 40.0])
            .default_size([900.0, 760.0])
            .show(ctx, |ui| embedding(app, ui));
        app.views.embedding_open = open;
    }
    super::compare::window(app, ctx);
}

/// The hover text of a sampled output.
pub fn point_text(p: &EmbeddedPoint) -> String {
    format!(
        "episode {} step {} · code z{}\n{}",
        p.episode, p.step, p.code, p.instruction
    )
}

fn embedding(app: &mut LcsdApp, ui: &mut Ui) {
    let Some(r) = app.view.embedding.clone() else {
        ui.label(RichText::new("No embedding yet: `embedding` computes one.").color(DIM));
        if ui.button("Compute (embedding)").clicked() {
            app.submit("embedding");
        }
        return;
    };
    let e = r.embedding.clone();
    section(ui, "Codebook and encoder outputs (PCA)", |ui| {
        ui.label(format!(
            "{} encoder outputs of {} skill-choosing steps (seed {}) · PC1 {:.1}%, PC2 {:.1}% of the variance",
            r.points,
            r.candidates,
            r.seed,
            100.0 * r.explained[0],
            100.0 * r.explained[1]
        ));
        let dead: Vec<String> = r.dead.iter().map(|d| format!("z{d}")).collect();
        ui.horizontal_wrapped(|ui| {
            ui.label(RichText::new(format!("codes used {} of {}", r.used, r.codes)).strong());
            if dead.is_empty() {
                ui.label(RichText::new("· none dead").color(DIM));
            } else {
                ui.label(RichText::new(format!("· dead (red ×): {}", dead.join(" "))).color(BAD));
            }
        });
        ui.label(
            RichText::new(
                "diamonds (white-ringed): the code vectors in their colours · dots: encoder outputs, coloured by their code · red ×: dead codes",
            )
            .color(DIM),
        );
        let lit = app.highlighted_codes();
        let mut pointer = None;
        // Framed on the bulk of the outputs (the library's view bounds); the plot zooms out to
        // the outliers, and a double click resets to this frame.
        let (xb, yb) = e.view_bounds();
        let off = e.outside((xb, yb));
        if off > 0 {
            ui.label(
                RichText::new(format!(
                    "{off} outliers outside the first view (scroll or drag to zoom out; double click resets)"
                ))
                .color(DIM),
            );
        }
        let resp = Plot::new("embedding-plot")
            .default_x_bounds(xb[0], xb[1])
            .default_y_bounds(yb[0], yb[1])
            .height((ui.available_height() - 60.0).max(240.0))
            .data_aspect(1.0)
            .show_grid([true, true])
            .x_axis_label("PC1")
            .y_axis_label("PC2")
            .show(ui, |pu| {
                for c in &e.codes {
                    let pts: Vec<[f64; 2]> = e
                        .points
                        .iter()
                        .filter(|p| p.code == c.code)
                        .map(|p| [p.x, p.y])
                        .collect();
                    if pts.is_empty() {
                        continue;
                    }
                    let big = lit.contains(&c.code);
                    pu.points(
                        Points::new(format!("z{} outputs", c.code), pts)
                            .color(skill_color(c.code))
                            .radius(if big { 3.0 } else { 2.0 }),
                    );
                }
                let live: Vec<[f64; 2]> = e
                    .codes
                    .iter()
                    .filter(|c| !c.dead)
                    .map(|c| [c.x, c.y])
                    .collect();
                for c in e.codes.iter().filter(|c| !c.dead) {
                    pu.points(
                        Points::new(format!("z{} vector", c.code), vec![[c.x, c.y]])
                            .shape(MarkerShape::Diamond)
                            .filled(true)
                            .color(skill_color(c.code))
                            .radius(7.0),
                    );
                }
                if !live.is_empty() {
                    pu.points(
                        Points::new("code vectors", live)
                            .shape(MarkerShape::Diamond)
                            .filled(false)
                            .color(Color32::WHITE)
                            .radius(8.0),
                    );
                }
                let dead: Vec<[f64; 2]> = e
                    .codes
                    .iter()
                    .filter(|c| c.dead)
                    .map(|c| [c.x, c.y])
                    .collect();
                if !dead.is_empty() {
                    pu.points(
                        Points::new("dead codes", dead)
                            .shape(MarkerShape::Cross)
                            .color(BAD)
                            .radius(8.0),
                    );
                }
                pointer = pu.pointer_coordinate();
            });
        let t = resp.transform;
        app.views.embedding_transform = Some(t);
        app.views.hovered = pointer.and_then(|p| {
            let near = e.nearest_point(p.x, p.y)?;
            let at = t.position_from_point(&PlotPoint::new(near.x, near.y));
            let here = t.position_from_point(&p);
            (at.distance(here) <= HOVER_RADIUS).then(|| point_text(near))
        });
        match &app.views.hovered {
            Some(text) => {
                resp.response.on_hover_text_at_pointer(text.clone());
                ui.label(RichText::new(text).color(ACCENT));
            }
            None => {
                ui.label(RichText::new("Hover a dot for its instruction and step.").color(DIM));
            }
        }
    });
}
