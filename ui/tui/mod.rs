//! The terminal explorer (ratatui + crossterm): the grid with the agent's heading, the mission
//! and the typed instruction, the codebook usage chart, the skill timeline, the reconstruction,
//! a log and a command line with history and completion.
//!
//! State, input and drawing are kept apart: the session runs on a worker thread
//! ([`lcsd::session::Worker`]) and is only changed by command lines, the same ones a script
//! uses; [`app::App`] turns keys into those lines and keeps the latest view; [`draw`] reads the
//! app and draws it.

pub mod app;
pub mod draw;
#[cfg(test)]
mod tests;

use anyhow::{Context, Result};
use app::App;
use lcsd::session::Session;
use ratatui::crossterm::event::{self, Event};
use std::process::ExitCode;
use std::time::Duration;

/// Opens the explorer on the terminal, runs `pre` (e.g. loading a checkpoint) and returns when
/// the user quits.
pub fn run(pre: Vec<String>) -> Result<ExitCode> {
    let mut app = App::new(Session::new());
    for line in &pre {
        app.submit(line);
    }
    let mut terminal = ratatui::try_init().context("opening the terminal UI")?;
    let res = event_loop(&mut terminal, &mut app);
    ratatui::restore();
    res?;
    Ok(ExitCode::SUCCESS)
}

fn event_loop(terminal: &mut ratatui::DefaultTerminal, app: &mut App) -> Result<()> {
    loop {
        app.pump();
        if app.quit {
            return Ok(());
        }
        terminal.draw(|f| draw::draw(f, app))?;
        // Poll briefly so the spinner and live frames move while the worker is busy.
        let wait = if app.busy() { 50 } else { 200 };
        if event::poll(Duration::from_millis(wait))? {
            match event::read()? {
                Event::Key(k) => app.on_key(k),
                Event::Resize(..) => {}
                _ => {}
            }
            // Handle a burst of keys (e.g. pasted text) before drawing again.
            while event::poll(Duration::from_millis(0))? {
                if let Event::Key(k) = event::read()? {
                    app.on_key(k);
                }
            }
        }
    }
}
