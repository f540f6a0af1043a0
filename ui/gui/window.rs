//! The desktop window of `lcsd gui`: the app in an eframe window drawn with OpenGL (glow), its
//! session on [`lcsd::session::Worker`]'s thread, woken to repaint after every event.

use crate::app::backend::Threaded;
use crate::app::LcsdApp;
use anyhow::{anyhow, Result};
use lcsd::session::Session;
use std::process::ExitCode;

struct Window(LcsdApp);

impl eframe::App for Window {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        self.0.ui(ui);
    }
}

/// Opens the explorer's window, runs `pre` (e.g. loading a checkpoint) and returns when the
/// window is closed or `quit` is applied.
pub fn run(pre: Vec<String>, notes: Vec<String>) -> Result<ExitCode> {
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("lcsd explorer")
            .with_inner_size([1400.0, 900.0])
            .with_min_inner_size([900.0, 600.0]),
        renderer: eframe::Renderer::Glow,
        ..Default::default()
    };
    eframe::run_native(
        "lcsd explorer",
        options,
        Box::new(move |cc| {
            let ctx = cc.egui_ctx.clone();
            let mut session = Session::new();
            if !notes.is_empty() {
                session.note("start-up", notes);
            }
            let backend = Threaded::spawn(session, move || ctx.request_repaint());
            let mut app = LcsdApp::new(Box::new(backend));
            for line in &pre {
                app.submit(line);
            }
            Ok(Box::new(Window(app)))
        }),
    )
    .map_err(|e| {
        anyhow!(
            "opening the explorer window: {e}\n(the GUI needs a display with OpenGL 2+: a desktop session, or `Xvfb :99 & DISPLAY=:99 lcsd gui`; without one use `lcsd explore` in a terminal, or `lcsd explore --script`)"
        )
    })?;
    Ok(ExitCode::SUCCESS)
}
