//! The terminal explorer's UI state: the command line (the kit's [`LineEditor`]), the mode, the
//! overlay, and the latest [`SessionView`] received from the session's worker thread. Keys
//! become command lines through the kit's key table ([`keys::BINDINGS`]); the lines go through
//! the session's one parser and one `apply`, on the worker thread; this module never changes the
//! session itself.
//!
//! Besides the table's keys, the app has the panel keys of [`PANEL_KEYS`] (focus, maximise) and
//! the mouse ([`App::on_mouse`]): a click focuses a panel, a click on a codebook bar submits
//! `code N` and a click on the skill timeline `frame N` (lines a script could hold), the wheel
//! scrolls the log and the help.

use super::help;
use super::layout::{layout, Panel};
use super::panels::{codebook_bars, shown_skills, skills_strip};
use super::views::Overlay;
use super::widgets::{bar_at, timeline_at};
use lcsd::frontend::editor::{HistoryFile, LineEditor};
use lcsd::frontend::keys::{self, Action, Front, Key};
use lcsd::session::{
    complete, FrameView, Outcome, Progress, Session, SessionView, Worker, WorkerEvent,
};
use ratatui::crossterm::event::{
    KeyCode, KeyEvent, KeyEventKind, KeyModifiers, MouseButton, MouseEvent, MouseEventKind,
};
use ratatui::layout::Rect;
use std::time::{Duration, Instant};

/// Whether keys are shortcuts or typing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Single keys run frequent commands (the TUI's rows of [`lcsd::frontend::keys::BINDINGS`]).
    Normal,
    /// Keys edit the command line.
    Command,
}

/// The TUI's own keys and mouse actions, outside the kit's table (they change only what is
/// shown, not the session): (keys, what they do), for the help overlay.
pub const PANEL_KEYS: &[(&str, &str)] = &[
    ("Tab Shift+Tab", "focus the next / previous panel"),
    ("z", "maximise the focused panel; z again restores"),
    (
        "click",
        "focus a panel; a codebook bar runs `code N`, the timeline `frame N`",
    ),
    (
        "wheel",
        "scroll the log (over it), frames (over grid or timeline)",
    ),
    ("↑ ↓ PgUp PgDn Home End", "scroll this help (the wheel too)"),
];

/// Lines the mouse wheel scrolls.
const WHEEL_LINES: usize = 3;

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
    /// Help lines scrolled past.
    pub help_scroll: usize,
    /// The focused panel, and whether it fills the screen.
    pub focus: Panel,
    pub maximised: bool,
    /// The code chosen last with `code N` (a click on its bar, or typed).
    pub selected_code: Option<u32>,
    /// The screen the layout was last drawn on (where the mouse's clicks land).
    pub screen: Rect,
    /// The file the command history is kept in, and the last problem saving it.
    pub history: Option<HistoryFile>,
    pub notice: Option<String>,
    /// The full view open over the panels (`embedding`, `compare`), if any.
    pub overlay: Option<Overlay>,
    /// Playing the frames (Space), and when the last `frame +1` was sent.
    pub playing: bool,
    pub play_last: Option<Instant>,
    pub quit: bool,
    worker: Worker,
}

impl App {
    /// Starts the session's worker thread, with no history file.
    #[cfg(test)]
    pub fn new(session: Session) -> App {
        App::with_history(session, None)
    }

    /// [`App::new`] with the command history kept in `history`: its lines are recalled with Up
    /// and each line submitted from the command line is saved there. A file that cannot be read
    /// leaves a warning in the session's log and an empty history.
    pub fn with_history(mut session: Session, history: Option<HistoryFile>) -> App {
        let mut line = LineEditor::new();
        if let Some(h) = &history {
            match h.load() {
                Ok(lines) => line.set_history(lines),
                Err(e) => session.note(
                    "history",
                    vec![format!("warning: {e}; the history starts empty")],
                ),
            }
        }
        let view = session.view();
        let mut worker = Worker::spawn(session);
        // The worker's first event is its initial view; it equals `view`.
        let _ = worker.recv_timeout(Duration::from_secs(5));
        App {
            view,
            mode: Mode::Normal,
            line,
            help: false,
            running: None,
            progress: None,
            live_frame: None,
            started: Instant::now(),
            outcomes: Vec::new(),
            log_scroll: 0,
            help_scroll: 0,
            focus: Panel::Grid,
            maximised: false,
            selected_code: None,
            screen: Rect::new(0, 0, 80, 24),
            history,
            notice: None,
            overlay: None,
            playing: false,
            play_last: None,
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
        self.worker.submit_line(line);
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
                if let Some(o) = Overlay::opened_by(&outcome) {
                    self.overlay = Some(o);
                }
                if let (true, Some(n)) = (outcome.is_ok(), outcome.command.strip_prefix("code ")) {
                    self.selected_code = n.trim().parse().ok();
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
            self.help_key(k.code);
            return None;
        }
        match self.mode {
            Mode::Normal => {
                match k.code {
                    KeyCode::Tab => self.focus = self.focus.cycle(false),
                    KeyCode::BackTab => self.focus = self.focus.cycle(true),
                    KeyCode::Char('z') if k.modifiers.is_empty() => {
                        self.maximised = !self.maximised
                    }
                    // Esc closes an open view (when nothing runs that it would cancel).
                    KeyCode::Esc if self.overlay.is_some() && self.running.is_none() => {
                        self.overlay = None
                    }
                    _ => {
                        let b = keys::lookup(Front::Tui, key?)?;
                        return self.perform(b.action);
                    }
                }
                None
            }
            Mode::Command => {
                self.command_key(k);
                None
            }
        }
    }

    /// A key while the help is shown: the scrolling keys scroll it, any other closes it.
    fn help_key(&mut self, code: KeyCode) {
        let (max, page) = (help::max_scroll(self.screen), help::page(self.screen));
        let at = self.help_scroll.min(max);
        self.help_scroll = match code {
            KeyCode::Up => at.saturating_sub(1),
            KeyCode::Down => (at + 1).min(max),
            KeyCode::PageUp => at.saturating_sub(page),
            KeyCode::PageDown => (at + page).min(max),
            KeyCode::Home => 0,
            KeyCode::End => max,
            _ => {
                self.help = false;
                0
            }
        };
    }

    /// Handles one mouse event on the screen last drawn ([`App::screen`]).
    pub fn on_mouse(&mut self, m: MouseEvent) {
        let (x, y) = (m.column, m.row);
        if self.help {
            let max = help::max_scroll(self.screen);
            match m.kind {
                MouseEventKind::ScrollUp => {
                    self.help_scroll = self.help_scroll.min(max).saturating_sub(WHEEL_LINES)
                }
                MouseEventKind::ScrollDown => {
                    self.help_scroll = (self.help_scroll + WHEEL_LINES).min(max)
                }
                MouseEventKind::Down(MouseButton::Left)
                    if !help::overlay(self.screen).contains((x, y).into()) =>
                {
                    self.help = false;
                    self.help_scroll = 0;
                }
                _ => {}
            }
            return;
        }
        // A click closes an open view (the panels under it are not clicked through).
        if self.overlay.is_some() && matches!(m.kind, MouseEventKind::Down(_)) {
            self.overlay = None;
            return;
        }
        let a = layout(self.screen, self);
        let over = a.panel_at(x, y);
        match m.kind {
            MouseEventKind::Down(MouseButton::Left) => {
                if a.command.contains((x, y).into()) && self.mode == Mode::Normal {
                    self.mode = Mode::Command;
                    self.line.clear();
                    return;
                }
                let Some(p) = over else { return };
                self.focus = p;
                if a.folded(p) {
                    return;
                }
                let r = a.rect(p);
                match p {
                    Panel::Codebook => {
                        let m = self
                            .view
                            .codebook
                            .as_ref()
                            .map_or(0, |c| c.stats.counts.len());
                        if let Some(k) = bar_at(codebook_bars(r), m, x, y) {
                            self.submit(&format!("code {k}"));
                        }
                    }
                    Panel::Skills => {
                        let n = shown_skills(self).len();
                        let strip = skills_strip(r);
                        if let Some(i) = timeline_at(strip, n, self.view.frame_index, x, y) {
                            self.submit(&format!("frame {i}"));
                        }
                    }
                    _ => {}
                }
            }
            MouseEventKind::ScrollUp | MouseEventKind::ScrollDown => {
                let back = m.kind == MouseEventKind::ScrollUp;
                match over {
                    Some(Panel::Log) if back => self.log_scroll += WHEEL_LINES,
                    Some(Panel::Log) => {
                        self.log_scroll = self.log_scroll.saturating_sub(WHEEL_LINES)
                    }
                    Some(Panel::Grid | Panel::Skills) => {
                        self.submit(if back { "frame -1" } else { "frame +1" })
                    }
                    _ => {}
                }
            }
            _ => {}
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
            Action::Help => {
                self.help = true;
                self.help_scroll = 0;
            }
            Action::PlayPause => self.toggle_play(),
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
                    self.save_history();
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

    /// Writes the history to its file; a failure is shown on the command row, not fatal.
    fn save_history(&mut self) {
        if let Some(h) = &self.history {
            self.notice = h.save(self.line.history()).err();
        }
    }

    /// Seconds the running command has taken.
    pub fn running_for(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}
