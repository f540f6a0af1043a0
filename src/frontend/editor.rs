//! The one command-line editor of the explorer's front ends: the text and a cursor in it,
//! insertion and deletion, the history of submitted lines (Up/Down) and Tab completion through
//! a hook (the session's `complete`). The TUI drives every edit through it; the GUI lets its
//! text box edit [`LineEditor::text_mut`] and uses the history, completion and submission.
//!
//! The history outlives the explorer in a [`HistoryFile`] (one line per entry, oldest first,
//! at most [`MAX_HISTORY`] entries, rewritten atomically after each submitted line).

use std::path::{Path, PathBuf};

/// The most lines the history keeps (in memory and in its file); older ones are dropped.
pub const MAX_HISTORY: usize = 1000;

/// The largest history file read: [`MAX_HISTORY`] lines of the longest script line.
const MAX_HISTORY_FILE_BYTES: u64 = 4 << 20;

/// The file the command history is kept in between runs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HistoryFile {
    pub path: PathBuf,
}

impl HistoryFile {
    /// Where the history lives: `$LCSD_HISTORY` (a file path) if set, else
    /// `$XDG_STATE_HOME/lcsd/history`, else `~/.local/state/lcsd/history`; `None` when none of
    /// these variables is set.
    pub fn default_location() -> Option<HistoryFile> {
        let var = |k: &str| {
            std::env::var_os(k)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        };
        Self::locate(var("LCSD_HISTORY"), var("XDG_STATE_HOME"), var("HOME"))
    }

    /// [`HistoryFile::default_location`] from the variables' values.
    pub fn locate(
        lcsd_history: Option<PathBuf>,
        xdg_state_home: Option<PathBuf>,
        home: Option<PathBuf>,
    ) -> Option<HistoryFile> {
        let path = lcsd_history
            .or_else(|| xdg_state_home.map(|d| d.join("lcsd/history")))
            .or_else(|| home.map(|h| h.join(".local/state/lcsd/history")))?;
        Some(HistoryFile { path })
    }

    /// The lines kept in the file, oldest first, at most [`MAX_HISTORY`] (the newest). A missing
    /// file is an empty history; an unreadable, oversized or non-UTF-8 one is an error that
    /// names the file.
    pub fn load(&self) -> Result<Vec<String>, String> {
        let text = match crate::limits::read_to_string_bounded(
            &self.path,
            MAX_HISTORY_FILE_BYTES,
            "the history file's limit of 4 MiB",
        ) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => {
                return Err(format!(
                    "{}: reading the command history: {e}",
                    self.path.display()
                ))
            }
        };
        let lines: Vec<String> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(str::to_string)
            .collect();
        Ok(lines[lines.len().saturating_sub(MAX_HISTORY)..].to_vec())
    }

    /// Writes `lines` (their newest [`MAX_HISTORY`]) atomically, creating the folder.
    pub fn save(&self, lines: &[String]) -> Result<(), String> {
        let fail = |e: &dyn std::fmt::Display| {
            format!("{}: saving the command history: {e}", self.path.display())
        };
        let dir = crate::tmpfile::parent(&self.path);
        std::fs::create_dir_all(dir).map_err(|e| fail(&e))?;
        let mut text = String::new();
        for l in &lines[lines.len().saturating_sub(MAX_HISTORY)..] {
            text.push_str(l);
            text.push('\n');
        }
        crate::tmpfile::write_atomic(&self.path, text.as_bytes()).map_err(|e| fail(&e))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// A line being typed, with the lines submitted before it.
#[derive(Clone, Debug, Default)]
pub struct LineEditor {
    text: String,
    /// A char index into `text`.
    cursor: usize,
    history: Vec<String>,
    /// The history line shown (`None`: the line being typed).
    history_pos: Option<usize>,
    /// Candidates offered for the line as it was before the first Tab, and which one is shown.
    completions: Vec<String>,
    completion_base: Option<String>,
    completion_index: usize,
}

impl LineEditor {
    pub fn new() -> LineEditor {
        LineEditor::default()
    }

    pub fn text(&self) -> &str {
        &self.text
    }

    /// The cursor, in chars from the start.
    pub fn cursor(&self) -> usize {
        self.cursor
    }

    /// The text for a widget that edits it itself; call [`LineEditor::edited`] after a change.
    pub fn text_mut(&mut self) -> &mut String {
        &mut self.text
    }

    /// Notes an edit made through [`LineEditor::text_mut`]: completion starts afresh.
    pub fn edited(&mut self) {
        self.reset_completion();
        self.cursor = self.cursor.min(self.len());
    }

    /// Submitted lines, oldest first.
    pub fn history(&self) -> &[String] {
        &self.history
    }

    /// Replaces the history (e.g. with a [`HistoryFile`]'s lines), keeping the newest
    /// [`MAX_HISTORY`] lines; browsing starts afresh.
    pub fn set_history(&mut self, lines: Vec<String>) {
        self.history = lines;
        let extra = self.history.len().saturating_sub(MAX_HISTORY);
        self.history.drain(..extra);
        self.history_pos = None;
    }

    /// Which of [`LineEditor::completions`] the line shows (`None` when none is offered).
    pub fn completion_index(&self) -> Option<usize> {
        (!self.completions.is_empty()).then_some(self.completion_index)
    }

    /// The candidates offered by the last Tab (empty when none are).
    pub fn completions(&self) -> &[String] {
        &self.completions
    }

    fn len(&self) -> usize {
        self.text.chars().count()
    }

    fn byte_at(&self, char_index: usize) -> usize {
        self.text
            .char_indices()
            .nth(char_index)
            .map_or(self.text.len(), |(i, _)| i)
    }

    fn reset_completion(&mut self) {
        self.completions.clear();
        self.completion_base = None;
        self.completion_index = 0;
    }

    /// Replaces the line, the cursor at its end; history browsing and completion start afresh.
    pub fn set(&mut self, text: &str) {
        self.text = text.to_string();
        self.cursor = self.len();
        self.history_pos = None;
        self.reset_completion();
    }

    /// Empties the line.
    pub fn clear(&mut self) {
        self.set("");
    }

    pub fn insert(&mut self, c: char) {
        self.reset_completion();
        let b = self.byte_at(self.cursor);
        self.text.insert(b, c);
        self.cursor += 1;
    }

    /// Deletes the char before the cursor; false when there was none.
    pub fn backspace(&mut self) -> bool {
        self.reset_completion();
        if self.cursor == 0 {
            return false;
        }
        let (b0, b1) = (self.byte_at(self.cursor - 1), self.byte_at(self.cursor));
        self.text.replace_range(b0..b1, "");
        self.cursor -= 1;
        true
    }

    /// Deletes the char under the cursor.
    pub fn delete(&mut self) {
        self.reset_completion();
        if self.cursor < self.len() {
            let (b0, b1) = (self.byte_at(self.cursor), self.byte_at(self.cursor + 1));
            self.text.replace_range(b0..b1, "");
        }
    }

    /// Deletes from the start of the line to the cursor (Ctrl+U).
    pub fn kill_to_start(&mut self) {
        self.reset_completion();
        let b = self.byte_at(self.cursor);
        self.text.replace_range(..b, "");
        self.cursor = 0;
    }

    /// Deletes the word before the cursor and the spaces after it (Ctrl+W).
    pub fn kill_word(&mut self) {
        self.reset_completion();
        let b = self.byte_at(self.cursor);
        let head = self.text[..b].trim_end();
        let start = head.rfind(' ').map_or(0, |i| i + 1);
        self.text.replace_range(start..b, "");
        self.cursor = self.text[..start].chars().count();
    }

    pub fn left(&mut self) {
        self.reset_completion();
        self.cursor = self.cursor.saturating_sub(1);
    }

    pub fn right(&mut self) {
        self.reset_completion();
        self.cursor = (self.cursor + 1).min(self.len());
    }

    pub fn home(&mut self) {
        self.reset_completion();
        self.cursor = 0;
    }

    pub fn end(&mut self) {
        self.reset_completion();
        self.cursor = self.len();
    }

    /// Shows the previous history line (Up).
    pub fn history_prev(&mut self) {
        self.history_move(-1);
    }

    /// Shows the next history line, or an empty line after the newest (Down).
    pub fn history_next(&mut self) {
        self.history_move(1);
    }

    fn history_move(&mut self, d: i64) {
        self.reset_completion();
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
            self.text.clear();
        } else {
            let p = pos.max(0) as usize;
            self.history_pos = Some(p);
            self.text = self.history[p].clone();
        }
        self.cursor = self.len();
    }

    /// Takes the line, trimmed (`None` when blank), and remembers it in the history unless it
    /// repeats the newest entry. The editor is left empty.
    pub fn submit(&mut self) -> Option<String> {
        let line = std::mem::take(&mut self.text);
        self.cursor = 0;
        self.history_pos = None;
        self.reset_completion();
        let t = line.trim();
        if t.is_empty() {
            return None;
        }
        if self.history.last().map(String::as_str) != Some(t) {
            self.history.push(t.to_string());
            let extra = self.history.len().saturating_sub(MAX_HISTORY);
            self.history.drain(..extra);
        }
        Some(t.to_string())
    }

    /// Tab (`back`: Shift+Tab). The first press asks `complete` for the candidates of the line
    /// and shows the first; a single candidate is taken with a space after it (unless it is a
    /// folder) so that the next word can follow. Further presses cycle through the candidates.
    pub fn tab(&mut self, complete: impl FnOnce(&str) -> Vec<String>, back: bool) {
        if self.completion_base.is_none() {
            let base = self.text.clone();
            self.completions = complete(&base);
            self.completion_base = Some(base);
            self.completion_index = 0;
            if let Some(c) = self.completions.first().cloned() {
                let only = self.completions.len() == 1;
                self.show(&c, only);
                if only {
                    // Done with this word: the next Tab completes the next one.
                    self.reset_completion();
                }
            }
        } else if !self.completions.is_empty() {
            let n = self.completions.len();
            self.completion_index = if back {
                (self.completion_index + n - 1) % n
            } else {
                (self.completion_index + 1) % n
            };
            let c = self.completions[self.completion_index].clone();
            self.show(&c, false);
        }
    }

    /// Takes one of the offered candidates as the line.
    pub fn pick(&mut self, candidate: &str) {
        self.show(candidate, false);
        self.reset_completion();
    }

    fn show(&mut self, line: &str, only: bool) {
        self.text = line.to_string();
        if only && !line.ends_with('/') {
            self.text.push(' ');
        }
        self.cursor = self.len();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn typed(s: &str) -> LineEditor {
        let mut e = LineEditor::new();
        s.chars().for_each(|c| e.insert(c));
        e
    }

    #[test]
    fn edits_at_the_cursor_in_chars_item4() {
        let mut e = typed("géo");
        e.left();
        e.insert('x');
        assert_eq!((e.text(), e.cursor()), ("géxo", 3));
        e.home();
        e.delete();
        assert_eq!(e.text(), "éxo");
        e.end();
        assert!(e.backspace());
        assert_eq!(e.text(), "éx");
        e.home();
        assert!(!e.backspace(), "nothing before the cursor");
        let mut e = typed("load data  sample");
        e.kill_word();
        assert_eq!(e.text(), "load data  ");
        e.kill_word();
        assert_eq!(e.text(), "load ");
        e.left();
        e.kill_to_start();
        assert_eq!((e.text(), e.cursor()), (" ", 0));
    }

    #[test]
    fn history_recalls_submitted_lines_item4() {
        let mut e = LineEditor::new();
        for l in ["seed 5", "  level GoToLocal ", "level GoToLocal", "   "] {
            e.set(l);
            e.submit();
        }
        assert_eq!(e.history(), ["seed 5", "level GoToLocal"]);
        e.history_prev();
        assert_eq!(e.text(), "level GoToLocal");
        e.history_prev();
        e.history_prev();
        assert_eq!(e.text(), "seed 5", "the oldest line stays");
        e.history_next();
        e.history_next();
        assert_eq!(e.text(), "", "past the newest: an empty line");
        e.history_next();
        assert_eq!(e.text(), "");
    }

    #[test]
    fn the_history_file_is_found_bounded_and_survives_bad_content_item3() {
        let p = |s: &str| Some(PathBuf::from(s));
        let at = |h: Option<HistoryFile>| h.map(|h| h.path);
        assert_eq!(
            at(HistoryFile::locate(p("/t/h"), p("/x"), p("/home/u"))),
            p("/t/h")
        );
        assert_eq!(
            at(HistoryFile::locate(None, p("/x"), p("/home/u"))),
            p("/x/lcsd/history")
        );
        assert_eq!(
            at(HistoryFile::locate(None, None, p("/home/u"))),
            p("/home/u/.local/state/lcsd/history")
        );
        assert_eq!(HistoryFile::locate(None, None, None), None);
        let dir = tempfile::tempdir().unwrap();
        let h = HistoryFile {
            path: dir.path().join("state/lcsd/history"),
        };
        assert_eq!(
            h.load().unwrap(),
            Vec::<String>::new(),
            "no file yet: empty"
        );
        let many: Vec<String> = (0..MAX_HISTORY + 5).map(|i| format!("seed {i}")).collect();
        h.save(&many).unwrap();
        let back = h.load().unwrap();
        assert_eq!(back.len(), MAX_HISTORY);
        assert_eq!(back[0], "seed 5", "the oldest lines are dropped");
        let leftovers: Vec<_> = std::fs::read_dir(h.path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(leftovers, ["history"], "no temporary file is left");
        let mut e = LineEditor::new();
        e.set_history(back);
        e.set("status");
        e.submit();
        assert_eq!(e.history().len(), MAX_HISTORY, "bounded in memory too");
        assert_eq!(e.history().last().unwrap(), "status");
        std::fs::write(&h.path, b"seed 1\n\xff\xfe broken\n").unwrap();
        let err = h.load().unwrap_err();
        assert!(err.contains("history") && err.contains("UTF-8"), "{err}");
        let folder = HistoryFile {
            path: dir.path().to_path_buf(),
        };
        assert!(folder
            .load()
            .unwrap_err()
            .contains("reading the command history"));
        assert!(
            folder.save(&many).is_err(),
            "a folder is not a history file"
        );
    }

    #[test]
    fn tab_completes_then_cycles_item4() {
        let cands = |_: &str| vec!["load checkpoint".to_string(), "load data".to_string()];
        let mut e = typed("load ");
        e.tab(cands, false);
        assert_eq!(e.text(), "load checkpoint");
        e.tab(|_| unreachable!("asked once per word"), false);
        assert_eq!(e.text(), "load data");
        e.tab(|_| unreachable!(), true);
        assert_eq!(e.text(), "load checkpoint");
        assert_eq!(e.completions().len(), 2);
        assert_eq!(e.completion_index(), Some(0));
        e.insert('x');
        assert_eq!(e.completion_index(), None);
        assert!(e.completions().is_empty(), "typing ends the cycle");
        let mut e = typed("lo");
        e.tab(|_| vec!["load".into()], false);
        assert_eq!(e.text(), "load ", "a single candidate takes a space");
        let mut e = typed("load data sample_");
        e.tab(|_| vec!["load data sample_data/".into()], false);
        assert_eq!(e.text(), "load data sample_data/", "a folder takes none");
    }
}
