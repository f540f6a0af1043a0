//! The terminal explorer's UI state: the command line (history, completion), the mode, the
//! overlay, and the latest [`SessionView`] received from the session's worker thread. Keys
//! become command lines that go through the session's one parser and one `apply`, on the worker
//! thread; this module never changes the session itself.

use lcsd::session::{
    complete, FrameView, Outcome, Progress, Session, SessionView, Worker, WorkerEvent,
};
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use std::time::{Duration, Instant};

/// Whether keys are shortcuts or typing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Single keys run frequent commands (see [`KEYS`]).
    Normal,
    /// Keys edit the command line.
    Command,
}

/// The shortcut keys of normal mode: (key, command line or action, description).
pub const KEYS: &[(&str, &str, &str)] = &[
    ("s", "step", "one step"),
    ("S", "step 10", "ten steps"),
    ("r", "run", "run to the end"),
    ("x", "reset", "reset the rollout"),
    ("n", "episode next", "next dataset episode"),
    ("p", "episode prev", "previous dataset episode"),
    ("←/→", "frame -1 / frame +1", "previous / next frame"),
    (
        "Home/End",
        "frame first / frame last",
        "first / latest frame",
    ),
    ("c", "codebook", "code usage"),
    ("k", "skills", "skill timeline"),
    ("d", "recon", "decode the skills"),
    ("m", "map", "skill-word map"),
    ("i", "instr …", "type an instruction"),
    (": /", "", "type a command"),
    ("Esc", "", "cancel a running command"),
    ("PgUp/PgDn", "", "scroll the log"),
    ("?", "", "this help"),
    ("q", "", "quit"),
];

/// The explorer's UI state.
pub struct App {
    /// The state to draw (after the last finished command).
    pub view: SessionView,
    pub mode: Mode,
    /// The command line and the cursor in it (a char index).
    pub input: String,
    pub cursor: usize,
    pub history: Vec<String>,
    history_pos: Option<usize>,
    /// Completions offered for the line as it was before Tab, and which one is shown.
    pub completions: Vec<String>,
    completion_base: Option<String>,
    completion_index: usize,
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
            input: String::new(),
            cursor: 0,
            history: Vec::new(),
            history_pos: None,
            completions: Vec::new(),
            completion_base: None,
            completion_index: 0,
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

    /// Handles one key press.
    pub fn on_key(&mut self, k: KeyEvent) {
        if k.kind == KeyEventKind::Release {
            return;
        }
        let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
        if ctrl && matches!(k.code, KeyCode::Char('c') | KeyCode::Char('q')) {
            self.worker.cancel();
            self.quit = true;
            return;
        }
        if self.help {
            self.help = false;
            return;
        }
        match self.mode {
            Mode::Normal => self.normal_key(k),
            Mode::Command => self.command_key(k),
        }
    }

    fn open_command_line(&mut self, text: &str) {
        self.mode = Mode::Command;
        self.input = text.to_string();
        self.cursor = self.input.chars().count();
        self.history_pos = None;
        self.reset_completion();
    }

    fn normal_key(&mut self, k: KeyEvent) {
        let line = match k.code {
            KeyCode::Char('s') => "step",
            KeyCode::Char('S') => "step 10",
            KeyCode::Char('r') => "run",
            KeyCode::Char('x') | KeyCode::Char('R') => "reset",
            KeyCode::Char('n') => "episode next",
            KeyCode::Char('p') => "episode prev",
            KeyCode::Left | KeyCode::Char('h') => "frame -1",
            KeyCode::Right | KeyCode::Char('l') => "frame +1",
            KeyCode::Home => "frame first",
            KeyCode::End => "frame last",
            KeyCode::Char('c') => "codebook",
            KeyCode::Char('k') => "skills",
            KeyCode::Char('d') => "recon",
            KeyCode::Char('m') => "map",
            KeyCode::Char('i') => {
                self.open_command_line("instr ");
                return;
            }
            KeyCode::Char(':') | KeyCode::Char('/') | KeyCode::Enter => {
                self.open_command_line("");
                return;
            }
            KeyCode::Char('?') | KeyCode::F(1) => {
                self.help = true;
                return;
            }
            KeyCode::Char('q') => {
                self.worker.cancel();
                self.quit = true;
                return;
            }
            KeyCode::Esc => {
                self.worker.cancel();
                return;
            }
            KeyCode::PageUp => {
                self.log_scroll += 5;
                return;
            }
            KeyCode::PageDown => {
                self.log_scroll = self.log_scroll.saturating_sub(5);
                return;
            }
            _ => return,
        };
        self.submit(line);
    }

    fn byte_at(&self, char_index: usize) -> usize {
        self.input
            .char_indices()
            .nth(char_index)
            .map_or(self.input.len(), |(i, _)| i)
    }

    fn reset_completion(&mut self) {
        self.completions.clear();
        self.completion_base = None;
        self.completion_index = 0;
    }

    fn command_key(&mut self, k: KeyEvent) {
        let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
        if k.code != KeyCode::Tab && k.code != KeyCode::BackTab {
            self.reset_completion();
        }
        match k.code {
            KeyCode::Enter => {
                let line = std::mem::take(&mut self.input);
                self.cursor = 0;
                self.mode = Mode::Normal;
                let t = line.trim();
                if !t.is_empty() {
                    if self.history.last().map(String::as_str) != Some(t) {
                        self.history.push(t.to_string());
                    }
                    self.history_pos = None;
                    self.submit(t);
                }
            }
            KeyCode::Esc => {
                self.input.clear();
                self.cursor = 0;
                self.mode = Mode::Normal;
            }
            KeyCode::Tab | KeyCode::BackTab => {
                if self.completion_base.is_none() {
                    let base = self.input.clone();
                    self.completions = complete(&base);
                    self.completion_base = Some(base);
                    self.completion_index = 0;
                    if let Some(c) = self.completions.first().cloned() {
                        let only = self.completions.len() == 1;
                        self.set_input(&c, only);
                        if only {
                            // Done with this word: the next Tab completes the next one.
                            self.reset_completion();
                        }
                    }
                } else if !self.completions.is_empty() {
                    let n = self.completions.len();
                    self.completion_index = if k.code == KeyCode::BackTab {
                        (self.completion_index + n - 1) % n
                    } else {
                        (self.completion_index + 1) % n
                    };
                    let c = self.completions[self.completion_index].clone();
                    self.set_input(&c, false);
                }
            }
            KeyCode::Up => self.history_move(-1),
            KeyCode::Down => self.history_move(1),
            KeyCode::Left => self.cursor = self.cursor.saturating_sub(1),
            KeyCode::Right => self.cursor = (self.cursor + 1).min(self.input.chars().count()),
            KeyCode::Home => self.cursor = 0,
            KeyCode::End => self.cursor = self.input.chars().count(),
            KeyCode::Char('a') if ctrl => self.cursor = 0,
            KeyCode::Char('e') if ctrl => self.cursor = self.input.chars().count(),
            KeyCode::Char('u') if ctrl => {
                let b = self.byte_at(self.cursor);
                self.input.replace_range(..b, "");
                self.cursor = 0;
            }
            KeyCode::Char('w') if ctrl => {
                let b = self.byte_at(self.cursor);
                let head = self.input[..b].trim_end();
                let start = head.rfind(' ').map_or(0, |i| i + 1);
                self.input.replace_range(start..b, "");
                self.cursor = self.input[..start].chars().count();
            }
            KeyCode::Backspace => {
                if self.cursor > 0 {
                    let b0 = self.byte_at(self.cursor - 1);
                    let b1 = self.byte_at(self.cursor);
                    self.input.replace_range(b0..b1, "");
                    self.cursor -= 1;
                } else if self.input.is_empty() {
                    self.mode = Mode::Normal;
                }
            }
            KeyCode::Delete if self.cursor < self.input.chars().count() => {
                let b0 = self.byte_at(self.cursor);
                let b1 = self.byte_at(self.cursor + 1);
                self.input.replace_range(b0..b1, "");
            }
            KeyCode::Char(c) if !ctrl => {
                let b = self.byte_at(self.cursor);
                self.input.insert(b, c);
                self.cursor += 1;
            }
            _ => {}
        }
    }

    /// Replaces the line (after Tab); a single completion gets a trailing space unless it is a
    /// folder, so that the next word can follow.
    fn set_input(&mut self, line: &str, only: bool) {
        self.input = line.to_string();
        if only && !line.ends_with('/') {
            self.input.push(' ');
        }
        self.cursor = self.input.chars().count();
    }

    fn history_move(&mut self, d: i64) {
        if self.history.is_empty() {
            return;
        }
        let n = self.history.len() as i64;
        let pos = match self.history_pos {
            None if d < 0 => n - 1,
            None => return,
            Some(p) => p as i64 + d,
        };
        if pos >= n {
            self.history_pos = None;
            self.input.clear();
        } else {
            let p = pos.max(0) as usize;
            self.history_pos = Some(p);
            self.input = self.history[p].clone();
        }
        self.cursor = self.input.chars().count();
    }

    /// Seconds the running command has taken.
    pub fn running_for(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}
