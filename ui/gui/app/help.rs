//! The help window: every key of the shared table ([`keys::BINDINGS`]) in a grid of key,
//! command and what it does (the GUI's own keys first, then the text boxes' and the mouse's, then
//! the keys only the terminal explorer has), and every command of the session's table
//! ([`COMMANDS`]) as usage and summary. Nothing is reflowed text: each cell is its own label.

use egui::{RichText, Ui};
use lcsd::frontend::keys::{self, Action, Applies, Front};
use lcsd::session::COMMANDS;

/// The part of the help a row belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Section {
    /// The GUI's keys outside text boxes (from the key table).
    Keys,
    /// Keys inside the command line and the instruction box.
    TextBoxes,
    /// Clicks and hovers.
    Mouse,
    /// Keys of the table that only the terminal explorer has.
    TerminalOnly,
}

impl Section {
    pub const ALL: [Section; 4] = [
        Section::Keys,
        Section::TextBoxes,
        Section::Mouse,
        Section::TerminalOnly,
    ];

    pub fn title(self) -> &'static str {
        match self {
            Section::Keys => "Keys (outside text boxes)",
            Section::TextBoxes => "In the command line and the instruction box",
            Section::Mouse => "Mouse",
            Section::TerminalOnly => "Only in the terminal explorer (lcsd explore)",
        }
    }
}

/// One row of the key help.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HelpRow {
    pub section: Section,
    /// The keys (or the gesture), as help writes them.
    pub keys: String,
    /// The command line it runs ("" when it runs none).
    pub command: String,
    pub help: String,
}

/// The rows of the table's bindings that `pick` keeps, one per action, aliases in one row
/// ("? F1"), in table order.
fn table_rows(section: Section, pick: impl Fn(&keys::Binding) -> bool) -> Vec<HelpRow> {
    let mut out: Vec<(Action, HelpRow)> = Vec::new();
    for b in keys::BINDINGS.iter().filter(|b| pick(b)) {
        match out.iter_mut().find(|(a, _)| *a == b.action) {
            Some((_, r)) => {
                r.keys.push_str("  ");
                r.keys.push_str(&b.key.label());
            }
            None => out.push((
                b.action,
                HelpRow {
                    section,
                    keys: b.key.label(),
                    command: b.action.command().to_string(),
                    help: b.help.to_string(),
                },
            )),
        }
    }
    out.into_iter().map(|(_, r)| r).collect()
}

fn row(section: Section, keys: &str, command: &str, help: &str) -> HelpRow {
    HelpRow {
        section,
        keys: keys.into(),
        command: command.into(),
        help: help.into(),
    }
}

/// Every row of the key help, in the order drawn.
pub fn rows() -> Vec<HelpRow> {
    let mut out = table_rows(Section::Keys, |b| b.applies.to(Front::Gui));
    out.extend([
        row(
            Section::TextBoxes,
            "Enter",
            "",
            "run the line (the instruction box: instr)",
        ),
        row(
            Section::TextBoxes,
            "↑  ↓",
            "",
            "the previous and next lines of the history",
        ),
        row(
            Section::TextBoxes,
            "Tab  Shift+Tab",
            "",
            "complete the word; again for the next candidate",
        ),
        row(
            Section::TextBoxes,
            "Esc",
            "",
            "leave the text box (the keys above work again)",
        ),
        row(
            Section::Mouse,
            "click a bar or zK",
            "",
            "select the code: its instructions and dataset steps",
        ),
        row(
            Section::Mouse,
            "click a map row",
            "",
            "select the row's code",
        ),
        row(
            Section::Mouse,
            "click a map word",
            "",
            "select the word: the codes where it is strongest",
        ),
        row(
            Section::Mouse,
            "click a step",
            "frame N",
            "show that frame (timeline)",
        ),
        row(
            Section::Mouse,
            "click a step run",
            "episode K",
            "open the episode at that step (code panel)",
        ),
        row(
            Section::Mouse,
            "hover",
            "",
            "a cell's content, a map cell's values, a step's action",
        ),
    ]);
    out.extend(table_rows(Section::TerminalOnly, |b| {
        b.applies == Applies::Tui
    }));
    out
}

/// Draws the help window while `open`.
pub fn window(ctx: &egui::Context, open: &mut bool) {
    egui::Window::new("Help")
        .open(open)
        .default_width(820.0)
        .default_height(560.0)
        .resizable(true)
        .show(ctx, |ui| {
            egui::ScrollArea::vertical()
                .auto_shrink([false, false])
                .show(ui, body);
        });
}

fn body(ui: &mut Ui) {
    let rows = rows();
    for section in Section::ALL {
        ui.label(RichText::new(section.title()).strong());
        egui::Grid::new(("help-keys", section as u8))
            .num_columns(3)
            .striped(true)
            .spacing([18.0, 4.0])
            .show(ui, |ui| {
                for h in ["Key", "Command", "What it does"] {
                    ui.label(RichText::new(h).underline());
                }
                ui.end_row();
                for r in rows.iter().filter(|r| r.section == section) {
                    ui.label(RichText::new(&r.keys).monospace().strong());
                    ui.label(RichText::new(&r.command).monospace());
                    ui.label(&r.help);
                    ui.end_row();
                }
            });
        ui.add_space(8.0);
    }
    ui.label(
        RichText::new("Commands (type them in the command line; `help COMMAND` explains one)")
            .strong(),
    );
    egui::Grid::new("help-commands")
        .num_columns(2)
        .striped(true)
        .spacing([18.0, 4.0])
        .show(ui, |ui| {
            for h in ["Usage", "What it does"] {
                ui.label(RichText::new(h).underline());
            }
            ui.end_row();
            for c in COMMANDS {
                for f in c.forms {
                    ui.label(RichText::new(f.usage).monospace());
                    ui.label(f.summary);
                    ui.end_row();
                }
            }
        });
}
