//! The Decision Transformer's context panel (issue 13): the last K steps its policy reads at the
//! shown frame, oldest first — each step's position, the action taken and the skill code in
//! force — with the newest step, whose action it predicts, marked. Shown only for a DT
//! checkpoint; the session recomputes the window as the frame is scrubbed, so the panel follows
//! it. Its button is the `context` command (the same lines in the console and in a script).

use super::panels::section;
use super::{skill_color, LcsdApp, ACCENT, DIM};
use egui::{RichText, Ui};

/// The panel; nothing when the loaded checkpoint has no DT policy.
pub fn panel(app: &mut LcsdApp, ui: &mut Ui) {
    let Some(c) = app.view.context.clone() else {
        return;
    };
    let mut submit = false;
    section(ui, "DT context", |ui| {
        ui.label(
            RichText::new(format!(
                "{} reads the last {} of K = {} steps (state, action, {}) and predicts the newest step's action.",
                c.method,
                c.rows.len(),
                c.k,
                c.condition
            ))
            .color(DIM),
        );
        egui::Grid::new("dt-context")
            .num_columns(3)
            .spacing([16.0, 2.0])
            .striped(true)
            .show(ui, |ui| {
                ui.label(RichText::new("t").strong());
                ui.label(RichText::new("action").strong());
                ui.label(RichText::new("skill").strong());
                ui.end_row();
                for r in &c.rows {
                    let t = RichText::new(r.t.to_string());
                    ui.label(if r.current {
                        t.strong().color(ACCENT)
                    } else {
                        t
                    });
                    let action = match (r.action, r.current) {
                        (Some(a), true) => RichText::new(format!("→ {a}")).strong().color(ACCENT),
                        (None, true) => RichText::new("→ (next)").color(ACCENT),
                        (Some(a), false) => RichText::new(a),
                        (None, false) => RichText::new("-").color(DIM),
                    };
                    // Monospace: the proportional default font has no arrow glyph.
                    ui.label(action.monospace());
                    match r.skill {
                        Some(k) => ui.label(RichText::new(format!("z{k}")).color(skill_color(k))),
                        None => ui.label(RichText::new("-").color(DIM)),
                    };
                    ui.end_row();
                }
            });
        if ui.button("List it in the console (context)").clicked() {
            submit = true;
        }
    });
    if submit {
        app.submit("context");
    }
}
