//! The one table of the explorer's keys: which key does what, where, and how help describes it.
//! The TUI's key handler, its footer and help overlay, the GUI's buttons, shortcuts and help
//! window all read [`BINDINGS`]; none of them lists keys of its own.

/// A key, as both front ends can name it (each maps its toolkit's key events onto these).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Key {
    /// A printable character, case as typed (`'S'` is Shift+s).
    Char(char),
    /// A character with Ctrl held.
    Ctrl(char),
    Left,
    Right,
    Home,
    End,
    PageUp,
    PageDown,
    Enter,
    Esc,
    /// A function key (F1 is 1).
    F(u8),
}

impl Key {
    /// How help and hints write the key.
    pub fn label(self) -> String {
        match self {
            Key::Char(' ') => "Space".into(),
            Key::Char(c) => c.to_string(),
            Key::Ctrl(c) => format!("Ctrl+{}", c.to_ascii_uppercase()),
            Key::Left => "←".into(),
            Key::Right => "→".into(),
            Key::Home => "Home".into(),
            Key::End => "End".into(),
            Key::PageUp => "PgUp".into(),
            Key::PageDown => "PgDn".into(),
            Key::Enter => "Enter".into(),
            Key::Esc => "Esc".into(),
            Key::F(n) => format!("F{n}"),
        }
    }
}

/// What a key does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Submits this command line, as typed in a script.
    Line(&'static str),
    /// Opens the command line holding this text, for the user to finish.
    Edit(&'static str),
    /// Stops the running command (a `run` keeps the steps taken).
    Cancel,
    /// Shows the help.
    Help,
    /// Plays the shown frames (one `frame +1` at a time, stopping at the last), or pauses.
    PlayPause,
    /// Scrolls the log back (towards older lines).
    ScrollBack,
    /// Scrolls the log forward (towards the newest line).
    ScrollForward,
    /// Stops the running command and closes the explorer.
    Quit,
}

impl Action {
    /// The command line the action submits or starts, as help shows it ("" when none).
    pub fn command(self) -> &'static str {
        match self {
            Action::Line(l) | Action::Edit(l) => l,
            _ => "",
        }
    }
}

/// The front ends a binding applies to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Applies {
    /// The terminal explorer only (e.g. vi-style aliases, and keys the GUI has widgets for).
    Tui,
    /// Both the terminal explorer and the GUI.
    Both,
}

/// A front end, to ask which bindings it has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Front {
    Tui,
    Gui,
}

impl Applies {
    pub fn to(self, front: Front) -> bool {
        matches!(
            (self, front),
            (Applies::Both, _) | (Applies::Tui, Front::Tui)
        )
    }
}

/// Where the GUI shows a binding's button.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Row {
    /// Under the grid, beside the frame slider.
    Frames,
    /// The frequent commands' row.
    Commands,
}

/// A GUI button for a binding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Button {
    pub label: &'static str,
    pub row: Row,
}

/// One key of the explorer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Binding {
    pub key: Key,
    pub action: Action,
    /// What it does, in a few words (help and tooltips).
    pub help: &'static str,
    pub applies: Applies,
    /// The GUI button that does the same, if any.
    pub button: Option<Button>,
    /// The TUI footer's word for it, if the footer shows it; neighbours with the same word are
    /// shown as one hint ("p/n episode").
    pub hint: Option<&'static str>,
}

const fn bind(key: Key, action: Action, help: &'static str, applies: Applies) -> Binding {
    Binding {
        key,
        action,
        help,
        applies,
        button: None,
        hint: None,
    }
}

impl Binding {
    const fn button(mut self, label: &'static str, row: Row) -> Binding {
        self.button = Some(Button { label, row });
        self
    }

    const fn hint(mut self, word: &'static str) -> Binding {
        self.hint = Some(word);
        self
    }
}

use Action::*;
use Applies::{Both, Tui};

/// Every key of the explorer outside its text boxes, in help order.
pub const BINDINGS: &[Binding] = &[
    bind(Key::Char('s'), Line("step"), "one step", Both)
        .button("Step", Row::Commands)
        .hint("step"),
    bind(Key::Char('S'), Line("step 10"), "ten steps", Both).button("Step 10", Row::Commands),
    bind(Key::Char('r'), Line("run"), "run to the end", Both)
        .button("Run", Row::Commands)
        .hint("run"),
    bind(Key::Char('x'), Line("reset"), "reset the rollout", Both)
        .button("Reset", Row::Commands)
        .hint("reset"),
    bind(Key::Char('R'), Line("reset"), "reset the rollout", Tui),
    bind(
        Key::Char('p'),
        Line("episode prev"),
        "previous dataset episode",
        Both,
    )
    .button("Prev episode", Row::Commands)
    .hint("episode"),
    bind(
        Key::Char('n'),
        Line("episode next"),
        "next dataset episode",
        Both,
    )
    .button("Next episode", Row::Commands)
    .hint("episode"),
    bind(Key::Home, Line("frame first"), "first frame", Both).button("|<", Row::Frames),
    bind(Key::Left, Line("frame -1"), "previous frame", Both)
        .button("<", Row::Frames)
        .hint("frame"),
    bind(Key::Char('h'), Line("frame -1"), "previous frame", Tui),
    bind(Key::Right, Line("frame +1"), "next frame", Both)
        .button(">", Row::Frames)
        .hint("frame"),
    bind(Key::Char('l'), Line("frame +1"), "next frame", Tui),
    bind(Key::End, Line("frame last"), "latest frame", Both).button(">|", Row::Frames),
    bind(Key::Char(' '), PlayPause, "play / pause the frames", Both),
    bind(Key::Char('c'), Line("codebook"), "code usage", Tui).hint("codebook"),
    bind(Key::Char('k'), Line("skills"), "skill timeline", Tui),
    bind(Key::Char('d'), Line("recon"), "decode the skills", Tui).hint("recon"),
    bind(Key::Char('m'), Line("map"), "skill-word map", Tui).hint("map"),
    bind(
        Key::Char('e'),
        Line("embedding"),
        "embedding view: codes and encoder outputs (PCA)",
        Both,
    )
    .button("Embedding", Row::Commands)
    .hint("embedding"),
    bind(
        Key::Char('w'),
        Line("context"),
        "the Decision Transformer's context window at the frame",
        Both,
    )
    .button("DT context", Row::Commands),
    bind(
        Key::Char('v'),
        Edit("compare "),
        "compare with a second checkpoint (PATH)",
        Both,
    ),
    bind(Key::Char('i'), Edit("instr "), "type an instruction", Tui).hint("instr"),
    bind(Key::Char(':'), Edit(""), "type a command", Tui).hint("command"),
    bind(Key::Char('/'), Edit(""), "type a command", Tui),
    bind(Key::Enter, Edit(""), "type a command", Tui),
    bind(Key::Esc, Cancel, "cancel a running command", Both),
    bind(Key::PageUp, ScrollBack, "scroll the log back", Tui),
    bind(Key::PageDown, ScrollForward, "scroll the log forward", Tui),
    bind(Key::Char('?'), Help, "this help", Tui).hint("help"),
    bind(Key::F(1), Help, "this help", Tui),
    bind(Key::Char('q'), Quit, "quit", Tui).hint("quit"),
    bind(Key::Ctrl('c'), Quit, "quit", Tui),
    bind(Key::Ctrl('q'), Quit, "quit", Tui),
];

/// The binding of `key` in `front`, if it has one.
pub fn lookup(front: Front, key: Key) -> Option<&'static Binding> {
    BINDINGS
        .iter()
        .find(|b| b.key == key && b.applies.to(front))
}

/// The bindings of `front`, in table order.
pub fn bindings(front: Front) -> impl Iterator<Item = &'static Binding> {
    BINDINGS.iter().filter(move |b| b.applies.to(front))
}

/// The GUI's buttons of one row, in table order.
pub fn buttons(row: Row) -> impl Iterator<Item = (Button, &'static Binding)> {
    bindings(Front::Gui).filter_map(move |b| b.button.filter(|x| x.row == row).map(|x| (x, b)))
}

/// One line of a key help page: the keys that do one thing, what it does and the command.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HelpLine {
    /// The keys' labels, e.g. `["x", "R"]`.
    pub keys: Vec<String>,
    pub help: &'static str,
    /// The command line it submits or starts ("" when none).
    pub command: &'static str,
}

/// The key help of `front`: one line per action, its keys in table order.
pub fn help(front: Front) -> Vec<HelpLine> {
    let mut out: Vec<(Action, HelpLine)> = Vec::new();
    for b in bindings(front) {
        match out.iter_mut().find(|(a, _)| *a == b.action) {
            Some((_, l)) => l.keys.push(b.key.label()),
            None => out.push((
                b.action,
                HelpLine {
                    keys: vec![b.key.label()],
                    help: b.help,
                    command: b.action.command(),
                },
            )),
        }
    }
    out.into_iter().map(|(_, l)| l).collect()
}

/// The TUI footer's hints: (keys, word), neighbours with the same word merged ("p/n").
pub fn hints() -> Vec<(String, &'static str)> {
    let mut out: Vec<(String, &'static str)> = Vec::new();
    for b in bindings(Front::Tui) {
        let Some(word) = b.hint else { continue };
        match out.last_mut() {
            Some((keys, w)) if *w == word => {
                keys.push('/');
                keys.push_str(&b.key.label());
            }
            _ => out.push((b.key.label(), word)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_key_is_bound_twice_in_one_front_end_item4() {
        for front in [Front::Tui, Front::Gui] {
            let keys: Vec<Key> = bindings(front).map(|b| b.key).collect();
            for (i, k) in keys.iter().enumerate() {
                assert!(!keys[..i].contains(k), "{k:?} is bound twice in {front:?}");
            }
        }
    }

    #[test]
    fn help_merges_aliases_and_hints_merge_neighbours_item4() {
        let tui = help(Front::Tui);
        let reset = tui.iter().find(|l| l.command == "reset").unwrap();
        assert_eq!(reset.keys, ["x", "R"]);
        let gui = help(Front::Gui);
        let reset = gui.iter().find(|l| l.command == "reset").unwrap();
        assert_eq!(reset.keys, ["x"]);
        assert!(gui.iter().all(|l| l.command != "map"), "m is the TUI's");
        let h = hints();
        assert!(h.contains(&("p/n".into(), "episode")), "{h:?}");
        assert!(h.contains(&("←/→".into(), "frame")), "{h:?}");
        assert_eq!(h.last(), Some(&("q".into(), "quit")));
    }

    #[test]
    fn every_button_has_a_command_and_a_gui_key_item4() {
        let labels: Vec<&str> = buttons(Row::Commands).map(|(b, _)| b.label).collect();
        assert_eq!(
            labels,
            [
                "Step",
                "Step 10",
                "Run",
                "Reset",
                "Prev episode",
                "Next episode",
                "Embedding",
                "DT context"
            ]
        );
        for b in BINDINGS.iter().filter(|b| b.button.is_some()) {
            assert!(b.applies.to(Front::Gui), "{:?}", b.key);
            assert!(!b.action.command().is_empty(), "{:?}", b.key);
        }
    }

    #[test]
    fn embedding_compare_and_play_keys_are_in_both_front_ends_item12emb() {
        for front in [Front::Tui, Front::Gui] {
            assert_eq!(
                lookup(front, Key::Char('e')).map(|b| b.action),
                Some(Action::Line("embedding")),
                "{front:?}"
            );
            assert_eq!(
                lookup(front, Key::Char('v')).map(|b| b.action),
                Some(Action::Edit("compare ")),
                "{front:?}"
            );
            let play = lookup(front, Key::Char(' ')).expect("Space plays");
            assert_eq!(play.action, Action::PlayPause);
            let h = help(front);
            assert!(
                h.iter()
                    .any(|l| l.keys == ["Space"] && l.help == "play / pause the frames"),
                "{h:?}"
            );
        }
        assert!(buttons(Row::Commands)
            .any(|(b, k)| b.label == "Embedding" && k.action == Action::Line("embedding")));
        assert!(hints().contains(&("e".into(), "embedding")));
    }
}
