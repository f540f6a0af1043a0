//! The terminal explorer's UI state: the command line (the kit's [`LineEditor`]), the mode, the
//! overlay, and the latest [`SessionView`] received from the session's worker thread. Keys
//! become command lines through the kit's key table ([`keys::BINDINGS`]); the lines go through
//! the session's one parser and one `apply`, on the worker thread; this module never changes the
//! session itself.

use lcsd::frontend::editor::LineEditor;
use lcsd::frontend::keys::{self, Action, Front, Key};
use lcsd::session::{
    complete, FrameView, Outcome, Progress, Session, SessionView, Worker, WorkerEvent,
};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use std::time::{Duration, Instant};

/// Whether keys are shortcuts or typing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Single keys run frequent commands (the TUI's rows of [`lcsd::frontend::keys::BINDINGS`]).
    Normal,
    /// Keys edit the command line.
    Command,
}

/// The kit's name for a terminal key event (`None`: a key no binding can name).
pub fn key_of(k: &KeyEvent) -> Option<Key> {
    let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
    Some(match k.code {
        KeyCode::Char(c) if ctrl => Key::Ctrl(c.to_ascii_lowercase()),
        KeyCode::Char(c) => Key::Char(c),
        KeyCode::Left => Key::Left,
        KeyCode::Right => Key::Right,
        KeyCode::Home => Key::Home,
        KeyCode::End => Key::End,
        KeyCode::PageUp => Key::PageUp,
        KeyCode::PageDown => Key::PageDown,
        KeyCode::Enter => Key::Enter,
        KeyCode::Esc => Key::Esc,
        KeyCode::F(n) => Key::F(n),
        _ => return None,
    })
}

/// The explorer's UI state.
pub struct App {
    /// The state to draw (after the last finished command).
    pub view: SessionView,
    pub mode: Mode,
    /// The command line, its history and completion.
    pub line: LineEditor,
    pub help: bool,
    /// The command running now, its progress and its latest grid.
    pub running: Option<String>,
    pub progress: Option<Progress>,
    pub live_frame: Option<FrameView>,
    pub started: Instant,
    /// Every finished command's outcome, in order.
    pub outcomes: Vec<Outcome>,
    /// Log lines scrolled back from the newest.
    pub log_scroll: usize,
    pub quit: bool,
    worker: Worker,
}

impl App {
    /// Starts the session's worker thread.
    pub fn new(session: Session) -> App {
        let view = session.view();
        let mut worker = Worker::spawn(session);
        // The worker's first event is its initial view; it equals `view`.
        let _ = worker.recv_timeout(Duration::from_secs(5));
        App {
            view,
            mode: Mode::Normal,
            line: LineEditor::new(),
            help: false,
            running: None,
            progress: None,
            live_frame: None,
            started: Instant::now(),
            outcomes: Vec::new(),
            log_scroll: 0,
            quit: false,
            worker,
        }
    }

    /// Queues a command line on the session.
    pub fn submit(&mut self, line: &str) {
        let line = line.trim();
        if line.is_empty() {
            return;
        }
        self.worker.submit(line.to_string());
        self.log_scroll = 0;
    }

    pub fn busy(&self) -> bool {
        self.worker.busy()
    }

    /// Commands queued or running.
    pub fn pending(&self) -> usize {
        self.worker.pending()
    }

    /// Handles what the worker reported since the last call.
    pub fn pump(&mut self) {
        while let Some(e) = self.worker.try_recv() {
            self.on_event(e);
        }
    }

    /// Waits until every submitted command has finished (for tests), at most `timeout`.
    #[cfg(test)]
    pub fn wait_idle(&mut self, timeout: Duration) -> bool {
        let until = Instant::now() + timeout;
        while self.worker.busy() {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return false;
            }
            if let Some(e) = self
                .worker
                .recv_timeout(left.min(Duration::from_millis(50)))
            {
                self.on_event(e);
            }
        }
        self.pump();
        true
    }

    fn on_event(&mut self, e: WorkerEvent) {
        match e {
            WorkerEvent::Ready(v) => self.view = *v,
            WorkerEvent::Started { line } => {
                self.running = Some(line);
                self.progress = None;
                self.live_frame = None;
                self.started = Instant::now();
            }
            WorkerEvent::Progress(p) => {
                if let Some(f) = &p.frame {
                    self.live_frame = Some(f.clone());
                }
                self.progress = Some(p);
            }
            WorkerEvent::Finished { outcome, view, .. } => {
                self.view = *view;
                self.running = None;
                self.progress = None;
                self.live_frame = None;
                if self.view.quit {
                    self.quit = true;
                }
                self.outcomes.push(outcome);
            }
        }
    }

    /// Handles one key press; returns the key table's action it performed, if any.
    pub fn on_key(&mut self, k: KeyEvent) -> Option<Action> {
        if k.kind == KeyEventKind::Release {
            return None;
        }
        let key = key_of(&k);
        // Ctrl bindings (quitting) work in every mode, the help open or not.
        if let Some(b) = key
            .filter(|k| matches!(k, Key::Ctrl(_)))
            .and_then(|k| keys::lookup(Front::Tui, k))
        {
            return self.perform(b.action);
        }
        if self.help {
            self.help = false;
            return None;
        }
        match self.mode {
            Mode::Normal => {
                let b = keys::lookup(Front::Tui, key?)?;
                self.perform(b.action)
            }
            Mode::Command => {
                self.command_key(k);
                None
            }
        }
    }

    /// Does what a key of the table does.
    fn perform(&mut self, a: Action) -> Option<Action> {
        match a {
            Action::Line(line) => self.submit(line),
            Action::Edit(text) => {
                self.mode = Mode::Command;
                self.line.set(text);
            }
            Action::Cancel => self.worker.cancel(),
            Action::Help => self.help = true,
            Action::ScrollBack => self.log_scroll += 5,
            Action::ScrollForward => self.log_scroll = self.log_scroll.saturating_sub(5),
            Action::Quit => {
                self.worker.cancel();
                self.quit = true;
            }
        }
        Some(a)
    }

    fn command_key(&mut self, k: KeyEvent) {
        let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
        match k.code {
            KeyCode::Enter => {
                self.mode = Mode::Normal;
                if let Some(t) = self.line.submit() {
                    self.submit(&t);
                }
            }
            KeyCode::Esc => {
                self.line.clear();
                self.mode = Mode::Normal;
            }
            KeyCode::Tab => self.line.tab(complete, false),
            KeyCode::BackTab => self.line.tab(complete, true),
            KeyCode::Up => self.line.history_prev(),
            KeyCode::Down => self.line.history_next(),
            KeyCode::Left => self.line.left(),
            KeyCode::Right => self.line.right(),
            KeyCode::Home => self.line.home(),
            KeyCode::End => self.line.end(),
            KeyCode::Char('a') if ctrl => self.line.home(),
            KeyCode::Char('e') if ctrl => self.line.end(),
            KeyCode::Char('u') if ctrl => self.line.kill_to_start(),
            KeyCode::Char('w') if ctrl => self.line.kill_word(),
            KeyCode::Backspace => {
                // Backspace on an empty line leaves typing.
                let deleted = self.line.backspace();
                if !deleted && self.line.text().is_empty() {
                    self.mode = Mode::Normal;
                }
            }
            KeyCode::Delete => self.line.delete(),
            KeyCode::Char(c) if !ctrl => self.line.insert(c),
            _ => {}
        }
    }

    /// Seconds the running command has taken.
    pub fn running_for(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}
