//! The terminal explorer (ratatui + crossterm): the grid with the agent's heading, the mission
//! and the typed instruction, the codebook usage chart, the skill timeline, the reconstruction,
//! a log and a command line with history and completion.
//!
//! State, input and drawing are kept apart: the session runs on a worker thread
//! ([`lcsd::session::Worker`]) and is only changed by command lines, the same ones a script
//! uses; [`app::App`] turns keys into those lines and keeps the latest view; [`draw`] reads the
//! app and draws it.
//!
//! The terminal is given back (raw mode off, main screen) however the UI ends: on quitting, on
//! an error, on a panic (ratatui's panic hook, installed by `ratatui::try_init`, restores it
//! before the panic message is printed) and on SIGTERM, SIGHUP, SIGINT or SIGQUIT, which are
//! caught while the UI runs so that the event loop restores the terminal and the process exits
//! with 128 + the signal's number. Mouse capture is switched on with the UI and off again on
//! each of those ways out (a panic hook that turns it off runs before ratatui's).

pub mod app;
pub mod draw;
mod help;
pub mod layout;
mod panels;
mod recon;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_recon;
#[cfg(test)]
mod tests_screen;
#[cfg(test)]
mod tests_views;
mod theme;
mod views;
mod widgets;

use anyhow::{Context, Result};
use app::App;
use lcsd::frontend::editor::HistoryFile;
use lcsd::session::Session;
use ratatui::crossterm::event::{self, DisableMouseCapture, EnableMouseCapture, Event};
use ratatui::crossterm::execute;
use ratatui::layout::Rect;
use std::process::ExitCode;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::Duration;

/// The termination signal caught while the UI runs (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    SIGNAL.store(sig, Ordering::SeqCst);
}

/// The signals that would otherwise end the process with the terminal left raw.
const CAUGHT: [libc::c_int; 4] = [libc::SIGTERM, libc::SIGHUP, libc::SIGINT, libc::SIGQUIT];

/// Routes [`CAUGHT`] to [`on_signal`]; the event loop sees [`SIGNAL`] within one poll (200 ms).
fn catch_signals() -> Result<()> {
    for sig in CAUGHT {
        // SAFETY: a zeroed sigaction with an empty mask and a handler that only stores an
        // atomic is a valid, async-signal-safe disposition.
        let r = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if r != 0 {
            return Err(std::io::Error::last_os_error())
                .with_context(|| format!("installing the handler of signal {sig}"));
        }
    }
    Ok(())
}

/// Gives [`CAUGHT`] back their default disposition.
fn release_signals() {
    for sig in CAUGHT {
        // SAFETY: restoring the default disposition.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
        }
    }
}

/// Opens the explorer on the terminal, runs `pre` (e.g. loading a checkpoint) and returns when
/// the user quits.
pub fn run(pre: Vec<String>, notes: Vec<String>) -> Result<ExitCode> {
    let mut session = Session::new();
    if !notes.is_empty() {
        session.note("start-up", notes);
    }
    let mut app = App::with_history(session, HistoryFile::default_location());
    for line in &pre {
        app.submit(line);
    }
    catch_signals()?;
    let mut terminal = match ratatui::try_init() {
        Ok(t) => t,
        Err(e) => {
            ratatui::restore();
            release_signals();
            return Err(e).context("opening the terminal UI");
        }
    };
    // After ratatui's hook (installed by `try_init`), so that this one runs first.
    let ratatui_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let _ = execute!(std::io::stdout(), DisableMouseCapture);
        ratatui_hook(info);
    }));
    let res = execute!(std::io::stdout(), EnableMouseCapture)
        .context("switching mouse capture on")
        .and_then(|()| event_loop(&mut terminal, &mut app));
    let _ = execute!(std::io::stdout(), DisableMouseCapture);
    ratatui::restore();
    release_signals();
    match res? {
        Some(sig) => {
            eprintln!("lcsd: stopped by signal {sig}; terminal restored");
            Ok(ExitCode::from((128 + sig).clamp(0, 255) as u8))
        }
        None => Ok(ExitCode::SUCCESS),
    }
}

/// Runs until the user quits (`None`) or a caught signal arrives (`Some(signal)`).
fn event_loop(terminal: &mut ratatui::DefaultTerminal, app: &mut App) -> Result<Option<i32>> {
    loop {
        let sig = SIGNAL.load(Ordering::SeqCst);
        if sig != 0 {
            return Ok(Some(sig));
        }
        app.pump();
        app.tick();
        if app.quit {
            return Ok(None);
        }
        let size = terminal.size()?;
        app.screen = Rect::new(0, 0, size.width, size.height);
        terminal.draw(|f| draw::draw(f, app))?;
        // Poll briefly so the spinner and live frames move while the worker is busy.
        let wait = if app.busy() || app.playing { 50 } else { 200 };
        if event::poll(Duration::from_millis(wait))? {
            on_event(app, event::read()?);
            // Handle a burst of events (e.g. pasted text) before drawing again.
            while event::poll(Duration::from_millis(0))? {
                on_event(app, event::read()?);
            }
        }
    }
}

/// Hands a terminal event to the app.
fn on_event(app: &mut App, e: Event) {
    match e {
        Event::Key(k) => {
            app.on_key(k);
        }
        Event::Mouse(m) => app.on_mouse(m),
        Event::Resize(w, h) => app.screen = Rect::new(0, 0, w, h),
        _ => {}
    }
}
