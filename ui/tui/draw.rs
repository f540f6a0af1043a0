//! Drawing the explorer: the header, the panels where [`layout`] puts them (folded ones as a
//! title row, the focused one framed bright), the command line with the running command's
//! progress or the last outcome, Tab's candidates, the footer and the help overlay. Everything
//! here reads the [`App`] and writes into the frame's buffer; nothing changes state. Every part
//! copes with any size, down to nothing at all.

use super::app::{App, Mode};
use super::layout::{layout, Panel};
use super::panels::draw_panel;
use super::theme::{ACCENT, BAD, DIM, OK, WARN};
use lcsd::frontend::keys;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, BorderType, Clear, Widget};
use ratatui::Frame;

/// Draws the whole explorer.
pub fn draw(f: &mut Frame, app: &App) {
    let area = f.area();
    if area.width == 0 || area.height == 0 {
        return;
    }
    let a = layout(area, app);
    let buf = f.buffer_mut();
    draw_header(buf, a.header, app);
    for &(p, r, folded) in &a.panels {
        if r.is_empty() {
            continue;
        }
        let focused = p == app.focus;
        if folded {
            let note = (p == Panel::Recon)
                .then(|| super::recon::folded_note(app))
                .flatten();
            draw_folded(buf, r, p, focused, note.as_deref());
        } else {
            draw_panel(buf, r, app, p, focused);
            if focused {
                zoom_tag(buf, r, app.maximised);
            }
        }
    }
    if let Some(o) = app.overlay {
        let top = a.header.y + a.header.height;
        let body = Rect::new(area.x, top, area.width, a.command.y.saturating_sub(top));
        super::views::draw(buf, body, app, o);
    }
    let cursor = draw_command(buf, a.command, app);
    draw_footer(buf, a.footer, app);
    if app.mode == Mode::Command {
        draw_candidates(buf, area, a.command, app);
    }
    if app.help {
        super::help::draw(buf, area, app.help_scroll);
    }
    if let (Some(pos), false) = (cursor, app.help) {
        f.set_cursor_position(pos);
    }
}

/// A panel with no room: its title on one row, so it can be found, focused and maximised.
/// `note` (the reconstruction's verdict) takes the place of "(folded)".
fn draw_folded(buf: &mut Buffer, r: Rect, p: Panel, focused: bool, note: Option<&str>) {
    let style = if focused {
        Style::new().fg(Color::Black).bg(ACCENT)
    } else {
        Style::new().fg(DIM)
    };
    let text = match (focused, note) {
        (true, _) => format!("▶ {} · folded: z maximises ", p.title()),
        (false, Some(n)) => format!("▸ {} {n} ", p.title()),
        (false, None) => format!("▸ {} (folded) ", p.title()),
    };
    let fill = "─".repeat(r.width as usize);
    buf.set_stringn(r.x, r.y, &fill, r.width as usize, Style::new().fg(DIM));
    buf.set_stringn(r.x, r.y, &text, r.width as usize, style);
}

/// The focused panel's tag on its top border: how to maximise it, or that it is maximised.
fn zoom_tag(buf: &mut Buffer, r: Rect, maximised: bool) {
    let tag = if maximised {
        " maximised · z restores "
    } else {
        " z maximises "
    };
    let w = tag.chars().count() as u16;
    if r.width < w + 24 || r.height < 2 {
        return;
    }
    buf.set_string(
        r.x + r.width - w - 1,
        r.y,
        tag,
        Style::new().fg(Color::Black).bg(ACCENT),
    );
}

fn spinner(t: f64) -> char {
    const S: [char; 10] = ['⠋', '⠙', '⠹', '⠸', '⠼', '⠴', '⠦', '⠧', '⠇', '⠏'];
    S[((t * 12.0) as usize) % S.len()]
}

fn draw_header(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let v = &app.view;
    let sep = Span::styled(" │ ", Style::new().fg(DIM));
    let mut spans = vec![Span::styled(
        " lcsd explorer ",
        Style::new()
            .fg(Color::Black)
            .bg(ACCENT)
            .add_modifier(Modifier::BOLD),
    )];
    spans.push(Span::raw(" "));
    match &v.checkpoint {
        Some(c) => spans.push(Span::raw(format!(
            "{} · it {} · {}",
            c.method, c.iteration, c.path
        ))),
        None => spans.push(Span::styled("no checkpoint", Style::new().fg(WARN))),
    }
    spans.push(sep.clone());
    match &v.data {
        Some(d) => spans.push(Span::raw(format!("{} ({} ep)", d.path, d.episodes))),
        None => spans.push(Span::styled("no data", Style::new().fg(DIM))),
    }
    spans.push(sep.clone());
    spans.push(Span::raw(format!("{} seed {}", v.level, v.seed)));
    spans.push(sep);
    spans.push(Span::raw(v.sampler.clone()));
    buf.set_line(area.x, area.y, &Line::from(spans), area.width);
}

/// The running command, its progress and how to stop it (`None` when nothing runs).
pub fn running_status(app: &App) -> Option<String> {
    let run = app.running.as_ref()?;
    let mut s = format!("{} {}", spinner(app.running_for()), run);
    if let Some(p) = &app.progress {
        if p.total > 0 {
            let w = 12usize;
            let filled = ((p.fraction() * w as f64).round() as usize).min(w);
            s.push_str(&format!(
                " · {} {}/{} {}{}",
                p.task,
                p.done,
                p.total,
                "█".repeat(filled),
                "░".repeat(w - filled)
            ));
        } else {
            s.push_str(&format!(" · {}", p.task));
        }
    }
    let queued = app.pending().saturating_sub(1);
    if queued > 0 {
        s.push_str(&format!(" · {queued} queued"));
    }
    s.push_str(" · Esc cancels");
    Some(s)
}

/// The command line's row when not typing: the running command, else the last outcome (an
/// error in red), else a hint.
fn status_line(app: &App) -> Line<'static> {
    if let Some(s) = running_status(app) {
        return Line::styled(s, Style::new().fg(Color::Black).bg(WARN));
    }
    if let Some(n) = &app.notice {
        return Line::styled(format!("✗ {n}"), Style::new().fg(BAD));
    }
    match app.outcomes.last() {
        Some(o) => {
            let first = o.lines.first().map(String::as_str).unwrap_or("");
            let (mark, color) = if o.is_ok() { ("✓", OK) } else { ("✗", BAD) };
            Line::from(vec![
                Span::styled(format!("{mark} {}", o.command), Style::new().fg(color)),
                Span::styled(format!(": {first}"), Style::new().fg(DIM)),
            ])
        }
        None => Line::styled(
            "› press : to type a command, i for an instruction, ? for help",
            Style::new().fg(DIM),
        ),
    }
}

/// Draws the command line (framed at 3 rows, bare at 1); returns where the cursor goes.
fn draw_command(buf: &mut Buffer, area: Rect, app: &App) -> Option<(u16, u16)> {
    if area.is_empty() {
        return None;
    }
    let typing = app.mode == Mode::Command;
    let inner = if area.height >= 3 {
        let mut block = Block::bordered()
            .border_type(BorderType::Rounded)
            .border_style(Style::new().fg(if typing { ACCENT } else { DIM }))
            .title(Span::styled(
                if typing {
                    " Command · typing "
                } else {
                    " Command "
                },
                Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
            ));
        if let (true, Some(s)) = (typing, running_status(app)) {
            block = block.title_bottom(Span::styled(
                format!(" {s} "),
                Style::new().fg(Color::Black).bg(WARN),
            ));
        }
        let inner = block.inner(area);
        block.render(area, buf);
        inner
    } else {
        area
    };
    if inner.width < 3 || inner.height == 0 {
        return None;
    }
    if !typing {
        buf.set_line(inner.x, inner.y, &status_line(app), inner.width);
        return None;
    }
    let prompt = "› ";
    let avail = inner.width as usize - prompt.chars().count();
    let chars: Vec<char> = app.line.text().chars().collect();
    let cursor = app.line.cursor();
    let start = cursor.saturating_sub(avail.saturating_sub(1));
    let shown: String = chars.iter().skip(start).take(avail).collect();
    buf.set_string(
        inner.x,
        inner.y,
        prompt,
        Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
    );
    buf.set_string(inner.x + 2, inner.y, &shown, Style::new().fg(Color::White));
    Some((inner.x + 2 + (cursor - start) as u16, inner.y))
}

/// Tab's candidates, when there are several: a list above the command line, the one in the
/// line highlighted (a window around it when they do not all fit).
fn draw_candidates(buf: &mut Buffer, screen: Rect, command: Rect, app: &App) {
    let cands = app.line.completions();
    if cands.len() < 2 || command.y <= screen.y + 1 {
        return;
    }
    let at = app.line.completion_index().unwrap_or(0);
    let room = (command.y - screen.y - 1) as usize;
    let rows = cands.len().min(10).min(room.saturating_sub(2));
    if rows == 0 {
        return;
    }
    let first = at.saturating_sub(rows - 1).min(cands.len() - rows);
    let widest = cands.iter().map(|c| c.chars().count()).max().unwrap_or(0);
    let title = format!(" Tab: {} of {} candidates ", at + 1, cands.len());
    let w = (widest.max(title.chars().count()) + 4).min(screen.width as usize) as u16;
    let h = rows as u16 + 2;
    let r = Rect::new(command.x, command.y - h, w, h);
    Clear.render(r, buf);
    let block = Block::bordered()
        .border_type(BorderType::Rounded)
        .border_style(Style::new().fg(ACCENT))
        .title(Span::styled(title, Style::new().fg(ACCENT)));
    let inner = block.inner(r);
    block.render(r, buf);
    for (row, (i, c)) in cands.iter().enumerate().skip(first).take(rows).enumerate() {
        let style = if i == at {
            Style::new()
                .fg(Color::Black)
                .bg(ACCENT)
                .add_modifier(Modifier::BOLD)
        } else {
            Style::new()
        };
        buf.set_stringn(
            inner.x,
            inner.y + row as u16,
            format!(" {c:<widest$}"),
            inner.width as usize,
            style,
        );
    }
}

/// The footer's hints (keys, word) for `app`, fitted to `width` columns: `?` help and `q` quit
/// always, the others in table order while they fit.
pub fn footer_hints(app: &App, width: usize) -> Vec<(String, &'static str)> {
    let all: Vec<(String, &'static str)> = if app.mode == Mode::Command {
        [
            ("Enter", "run"),
            ("Esc", "cancel"),
            ("Tab", "complete"),
            ("↑/↓", "history"),
            ("^U", "clear"),
        ]
        .into_iter()
        .map(|(k, d)| (k.to_string(), d))
        .collect()
    } else {
        let mut h = keys::hints();
        // The panel keys, before help and quit.
        let at = h
            .iter()
            .position(|(_, w)| *w == "help" || *w == "quit")
            .unwrap_or(h.len());
        h.insert(at, ("z".into(), "zoom"));
        h.insert(at, ("Tab".into(), "focus"));
        h
    };
    let cost = |(k, d): &(String, &str)| k.chars().count() + d.chars().count() + 5;
    let kept = |(_, d): &(String, &str)| matches!(*d, "help" | "quit" | "run" | "cancel");
    let mut left = width.saturating_sub(all.iter().filter(|h| kept(h)).map(cost).sum());
    let mut out = Vec::new();
    for h in all {
        if kept(&h) {
            out.push(h);
        } else if cost(&h) <= left {
            left -= cost(&h);
            out.push(h);
        } else {
            // Hints are dropped from the end, so the ones shown stay in table order.
            left = 0;
        }
    }
    out
}

fn draw_footer(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let mut spans = Vec::new();
    for (k, d) in footer_hints(app, area.width as usize) {
        spans.push(Span::styled(
            format!(" {k} "),
            Style::new().fg(Color::Black).bg(DIM),
        ));
        spans.push(Span::styled(format!(" {d}  "), Style::new().fg(DIM)));
    }
    buf.set_line(area.x, area.y, &Line::from(spans), area.width);
}
