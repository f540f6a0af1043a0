//! The reconstruction panel: the verdict and the rank against chance first, then what was
//! decoded (steps, frame, skill groups, the runs with long lists collapsed), the score, and the
//! five nearest instructions with their cosine deltas. The session decodes again as the frame
//! is scrubbed, so the panel follows it; its buttons are `recon` and `recon all`.

use super::panels::section;
use super::{LcsdApp, BAD, DIM, OK, WARN};
use egui::{Color32, RichText, Ui};
use lcsd::session::{collapsed, ReconReport, ReconScope, Verdict};

/// Runs shown at each end of a long run list.
const RUN_ENDS: usize = 4;

fn verdict_colour(v: Verdict) -> Color32 {
    match v {
        Verdict::Identifies => OK,
        Verdict::Close => WARN,
        Verdict::NotIdentified => BAD,
        Verdict::Unranked => DIM,
    }
}

/// The skill runs, `z3 → z7 → … 120 more … → z1`.
fn runs_text(r: &ReconReport) -> String {
    let (head, hidden, tail) = collapsed(&r.sequence, RUN_ENDS);
    let mut parts: Vec<String> = head.iter().map(|k| format!("z{k}")).collect();
    if hidden > 0 {
        parts.push(format!("… {hidden} more …"));
        parts.extend(tail.iter().map(|k| format!("z{k}")));
    }
    parts.join(" → ")
}

/// The reconstruction panel.
pub fn panel(app: &mut LcsdApp, ui: &mut Ui) {
    let mut submit = None;
    section(ui, "Reconstruction", |ui| {
        match &app.view.recon {
            None => {
                ui.label(
                    RichText::new(
                        "Decode the skills up to the shown frame (or all of them) back into the language embedding.",
                    )
                    .color(DIM),
                );
            }
            Some(r) => report(ui, r),
        }
        ui.horizontal(|ui| {
            if ui.button("Decode up to the frame (recon)").clicked() {
                submit = Some("recon");
            }
            if ui.button("Decode all (recon all)").clicked() {
                submit = Some("recon all");
            }
        });
    });
    if let Some(line) = submit {
        app.submit(line);
    }
}

fn report(ui: &mut Ui, r: &ReconReport) {
    ui.label(
        RichText::new(format!("Verdict: {}", r.verdict_line()))
            .strong()
            .color(verdict_colour(r.verdict)),
    );
    if let Some(k) = &r.ranking {
        ui.label(format!(
            "rank {} of {} · chance {}",
            k.rank,
            k.candidates,
            k.chance.text()
        ));
    }
    let g = r.groups.len();
    ui.label(
        RichText::new(format!(
            "{} · steps {}..{} of {}{} · {}",
            r.source,
            r.first_step,
            r.last_step,
            r.total_steps,
            match r.scope {
                ReconScope::Frame => format!(" · up to frame {}", r.frame),
                ReconScope::All => " · all".to_string(),
            },
            r.runs_and_groups()
        ))
        .color(DIM),
    );
    ui.add(egui::Label::new(RichText::new(format!("skills {}", runs_text(r))).monospace()).wrap());
    ui.add(egui::Label::new(format!("vs \"{}\"", r.target)).wrap());
    ui.horizontal(|ui| {
        ui.label(RichText::new(format!("cosine {:.3}", r.cosine)).strong());
        ui.label(RichText::new(format!("MSE {:.5}", r.mse)).strong());
        if g > 1 {
            ui.label(RichText::new("(the mean of the groups' decodings)").color(DIM));
        }
    });
    let Some(k) = &r.ranking else {
        return;
    };
    ui.label(RichText::new("Nearest dataset instructions (cosine, Δ to the instruction)").strong());
    for n in &k.nearest {
        ui.horizontal(|ui| {
            ui.add(
                egui::ProgressBar::new(n.cosine.clamp(0.0, 1.0) as f32)
                    .desired_width(90.0)
                    .text(format!("{:.3}", n.cosine)),
            );
            ui.label(
                RichText::new(format!("{:+.3}", n.delta))
                    .monospace()
                    .color(DIM),
            );
            let text = RichText::new(&n.text);
            let text = if n.text == r.target {
                text.color(OK).strong()
            } else {
                text
            };
            ui.add(egui::Label::new(text).wrap());
        });
    }
}
