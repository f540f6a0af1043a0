//! The help overlay: the key table (every TUI key), the panel and mouse controls, and the
//! command language's help, word-wrapped to the overlay's width and scrolled with Up/Down,
//! PgUp/PgDn, Home/End or the mouse wheel. When it does not all fit, a scroll bar and a
//! "lines a–b of n" tag say so: the help is never cut without a sign.

use super::app::PANEL_KEYS;
use super::panels::wrap;
use super::theme::{panel, ACCENT, DIM, WARN};
use lcsd::frontend::keys::{self, Front};
use ratatui::buffer::Buffer;
use ratatui::layout::{Margin, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{
    Clear, Paragraph, Scrollbar, ScrollbarOrientation, ScrollbarState, StatefulWidget, Widget,
};

/// The overlay's rectangle on a screen of `area`.
pub fn overlay(area: Rect) -> Rect {
    let w = area.width.min(124);
    let h = area.height.min(52);
    Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    )
}

/// Where the text goes inside the overlay (its frame, and a column for the scroll bar).
fn text_area(r: Rect) -> Rect {
    let inner = r.inner(Margin::new(1, 1));
    Rect {
        width: inner.width.saturating_sub(1),
        ..inner
    }
}

/// The column where a command help line's summary starts (after the usage and its gap).
fn hang(line: &str) -> usize {
    let body = line.trim_start();
    let lead = line.len() - body.len();
    match body.find("  ") {
        Some(i) => lead + i + body[i..].len() - body[i..].trim_start().len(),
        None => lead + 2,
    }
}

/// Every line of the help for a text width of `w` columns.
pub fn lines(w: usize) -> Vec<Line<'static>> {
    let heading = |s: &str| {
        Line::styled(
            s.to_string(),
            Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
        )
    };
    let mut out = vec![heading("keys (when not typing)")];
    let rows = keys::help(Front::Tui);
    // The key column fits its widest entry ("q Ctrl+C Ctrl+Q") plus a space.
    let key_w = rows
        .iter()
        .map(|l| l.keys.join(" ").chars().count() + 1)
        .max()
        .unwrap_or(0)
        .max(10);
    let help_w = rows
        .iter()
        .map(|l| l.help.chars().count() + 1)
        .max()
        .unwrap_or(0);
    let key_row = |keys: &str, help: &str, command: &str, out: &mut Vec<Line<'static>>| {
        // The columns widen for a row wider than the table's (the panel keys).
        let (kw, hw) = (
            key_w.max(keys.chars().count() + 1),
            help_w.max(help.chars().count() + 1),
        );
        if 2 + kw + hw + command.chars().count() <= w {
            out.push(Line::from(vec![
                Span::styled(format!("  {keys:<kw$}"), Style::new().fg(WARN)),
                Span::raw(format!("{help:<hw$}")),
                Span::styled(command.to_string(), Style::new().fg(DIM)),
            ]));
            return;
        }
        // Too narrow for one row: the keys, then what they do and the command below them.
        for l in wrap(&format!("  {keys}"), w, 4) {
            out.push(Line::styled(l, Style::new().fg(WARN)));
        }
        let text = if command.is_empty() {
            format!("      {help}")
        } else {
            format!("      {help} · {command}")
        };
        for l in wrap(&text, w, 6) {
            out.push(Line::raw(l));
        }
    };
    for l in &rows {
        key_row(&l.keys.join(" "), l.help, l.command, &mut out);
    }
    out.push(Line::raw(""));
    out.push(heading("panels and mouse"));
    for (keys, help) in PANEL_KEYS {
        key_row(keys, help, "", &mut out);
    }
    out.push(Line::raw(""));
    out.push(heading(
        "commands (typed after :, or one per line in `lcsd explore --script`)",
    ));
    for l in lcsd::session::help_text(None).into_iter().skip(1) {
        // The summaries in a column; on a narrow screen the column moves left and a usage too
        // long for it takes a row of its own.
        let at = hang(&l).min(l.len());
        let (usage, summary) = l.split_at(at);
        let usage = usage.trim_end();
        let col = at.min(w / 2);
        let text = if usage.chars().count() + 2 <= col {
            format!("{usage:<col$}{summary}")
        } else {
            out.extend(wrap(usage, w, 4).into_iter().map(Line::raw));
            format!("{}{summary}", " ".repeat(col))
        };
        out.extend(wrap(&text, w, col).into_iter().map(Line::raw));
    }
    out
}

/// The largest useful scroll offset of the help on a screen of `area`.
pub fn max_scroll(area: Rect) -> usize {
    let t = text_area(overlay(area));
    lines(t.width as usize)
        .len()
        .saturating_sub(t.height as usize)
}

/// Rows the help moves for PgUp/PgDn on a screen of `area`.
pub fn page(area: Rect) -> usize {
    (text_area(overlay(area)).height as usize)
        .saturating_sub(1)
        .max(1)
}

/// Draws the help over the screen `area`, scrolled down by `scroll` lines (clamped).
pub fn draw(buf: &mut Buffer, area: Rect, scroll: usize) {
    let r = overlay(area);
    if r.width < 10 || r.height < 5 {
        return;
    }
    let t = text_area(r);
    let all = lines(t.width as usize);
    let h = t.height as usize;
    let max = all.len().saturating_sub(h);
    let at = scroll.min(max);
    Clear.render(r, buf);
    let mut block = panel("Help · any other key closes", false);
    if max > 0 {
        let end = (at + h).min(all.len());
        let more = match (at > 0, end < all.len()) {
            (true, true) => "↑↓ more",
            (false, true) => "↓ more",
            _ => "↑ more",
        };
        block = block.title_bottom(Span::styled(
            format!(
                " lines {}–{end} of {} · {more} · ↑/↓ PgUp/PgDn Home/End, wheel ",
                at + 1,
                all.len()
            ),
            Style::new().fg(WARN).add_modifier(Modifier::BOLD),
        ));
    }
    block.render(r, buf);
    Paragraph::new(all[at..(at + h).min(all.len())].to_vec()).render(t, buf);
    if max > 0 {
        let mut state = ScrollbarState::new(max + 1).position(at);
        let bar = Rect {
            x: t.x + t.width,
            width: 1,
            ..t
        };
        Scrollbar::new(ScrollbarOrientation::VerticalRight)
            .begin_symbol(Some("▲"))
            .end_symbol(Some("▼"))
            .render(bar, buf, &mut state);
    }
}
