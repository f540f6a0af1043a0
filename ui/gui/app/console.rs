//! The console at the bottom of the window: the command line (history, Tab completion, the
//! candidates as buttons) and the log of every command's outcome.

use super::{LcsdApp, ACCENT, BAD, DIM};
use egui::{Color32, Key, RichText, Ui};
use lcsd::session::complete;

impl LcsdApp {
    /// The log and the command line.
    pub(super) fn console(&mut self, ui: &mut Ui) {
        ui.add_space(4.0);
        let label = ui.label(RichText::new("Command").strong());
        let mut submit = false;
        let mut tab = None;
        ui.horizontal(|ui| {
            let r = ui
                .add(
                    egui::TextEdit::singleline(self.command.text_mut())
                        .id_salt("command-line")
                        .font(egui::TextStyle::Monospace)
                        .lock_focus(true)
                        .hint_text("any command: load, level, seed, instr, step, run, codebook, map, export … (help)")
                        .desired_width(ui.available_width() - 70.0),
                )
                .labelled_by(label.id);
            if r.changed() {
                self.command.edited();
            }
            if r.has_focus() {
                let (up, down, t) = ui.input(|i| {
                    (
                        i.key_pressed(Key::ArrowUp),
                        i.key_pressed(Key::ArrowDown),
                        i.key_pressed(Key::Tab).then_some(i.modifiers.shift),
                    )
                });
                if up {
                    self.command.history_prev();
                }
                if down {
                    self.command.history_next();
                }
                tab = t;
            }
            if r.lost_focus() && ui.input(|i| i.key_pressed(Key::Enter)) {
                submit = true;
                r.request_focus();
            }
            if ui.button("Run it").clicked() {
                submit = true;
            }
        });
        if let Some(back) = tab {
            self.command.tab(complete, back);
        }
        if self.command.completions().len() > 1 {
            ui.horizontal_wrapped(|ui| {
                ui.label(RichText::new("completions:").color(DIM));
                let mut pick = None;
                for c in self.command.completions().iter().take(24) {
                    if ui.small_button(c.as_str()).clicked() {
                        pick = Some(c.clone());
                    }
                }
                if let Some(c) = pick {
                    self.command.pick(&c);
                }
            });
        }
        if submit {
            self.submit_command_line();
        }
        ui.separator();
        egui::ScrollArea::vertical()
            .id_salt("log")
            .auto_shrink([false, false])
            .stick_to_bottom(true)
            .show(ui, |ui| {
                for e in &self.view.log {
                    let head = if e.ok { ACCENT } else { BAD };
                    ui.label(RichText::new(format!("> {}", e.command)).monospace().color(head));
                    for l in &e.lines {
                        let c = if e.ok { Color32::from_gray(210) } else { BAD };
                        ui.label(RichText::new(format!("  {l}")).monospace().color(c));
                    }
                }
                if self.view.log.is_empty() {
                    ui.label(
                        RichText::new("The log of every command shows here. Try: step, run, codebook, map, recon, help.")
                            .color(DIM),
                    );
                }
            });
    }
}
