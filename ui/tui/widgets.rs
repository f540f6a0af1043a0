//! The explorer's drawing primitives that the mouse also needs: the codebook's bars and the skill
//! timeline are laid out by one function each ([`bar_slots`], [`timeline_cells`]), which both
//! the drawing and the hit test ([`bar_at`], [`timeline_at`]) read, so a click lands on what is
//! drawn under it. The grid and the skill-colour legend are drawn here too.

use super::theme::{skill_color, BAD, DIM, SEEN_BG, UNSEEN_BG};
use lcsd::env::grid::{DoorState, ObjType};
use lcsd::frontend::style;
use lcsd::session::{heading_arrow, CellView, FrameView};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};

/// The glyph (2 columns) and style of a cell.
fn cell_look(c: &CellView, seen: bool) -> (String, Style) {
    let bg = if seen { SEEN_BG } else { UNSEEN_BG };
    let fg = c
        .color
        .map(super::theme::minigrid_color)
        .unwrap_or(Color::White);
    let s = Style::new().bg(bg);
    let rgb = super::theme::rgb;
    match c.kind {
        ObjType::Wall => ("██".into(), Style::new().fg(rgb(style::GRID_LINE)).bg(bg)),
        ObjType::Door => match c.door {
            Some(DoorState::Open) => ("░░".into(), s.fg(fg)),
            Some(DoorState::Locked) => ("▓▓".into(), s.fg(fg)),
            _ => ("██".into(), s.fg(fg)),
        },
        ObjType::Key => ("k ".into(), s.fg(fg).add_modifier(Modifier::BOLD)),
        ObjType::Ball => ("● ".into(), s.fg(fg)),
        ObjType::Box => ("□ ".into(), s.fg(fg).add_modifier(Modifier::BOLD)),
        ObjType::Goal => ("██".into(), s.fg(rgb(style::GOAL))),
        ObjType::Lava => ("~~".into(), s.fg(rgb(style::LAVA))),
        ObjType::Floor => ("··".into(), s.fg(fg)),
        _ => ("  ".into(), s),
    }
}

/// Draws a grid into `area`: 2 columns per cell when it fits, else 1; cropped around the agent
/// when the area is smaller than the grid.
pub fn render_grid(buf: &mut Buffer, area: Rect, g: &FrameView) {
    if area.width == 0 || area.height == 0 || g.width == 0 || g.height == 0 {
        return;
    }
    let cw: usize = if area.width as usize >= g.width * 2 {
        2
    } else {
        1
    };
    let cols = (area.width as usize / cw).min(g.width);
    let rows = (area.height as usize).min(g.height);
    let start = |n: usize, shown: usize, at: i32| -> usize {
        if shown >= n {
            0
        } else {
            (at.max(0) as usize)
                .saturating_sub(shown / 2)
                .min(n - shown)
        }
    };
    let x0 = start(g.width, cols, g.agent.0);
    let y0 = start(g.height, rows, g.agent.1);
    let pad_x = (area.width as usize - cols * cw) / 2;
    for ry in 0..rows {
        for rx in 0..cols {
            let (x, y) = (x0 + rx, y0 + ry);
            let Some(c) = g.cell(x, y) else { continue };
            let seen = g.visible[y * g.width + x];
            let (mut glyph, mut style) = cell_look(c, seen);
            if (x as i32, y as i32) == g.agent {
                glyph = format!("{} ", heading_arrow(g.agent_dir));
                style = Style::new()
                    .fg(Color::Rgb(255, 60, 60))
                    .bg(if seen { SEEN_BG } else { UNSEEN_BG })
                    .add_modifier(Modifier::BOLD);
            }
            let glyph: String = glyph.chars().take(cw).collect();
            let px = area.x + (pad_x + rx * cw) as u16;
            buf.set_string(px, area.y + ry as u16, glyph, style);
        }
    }
}

/// How the bars of `m` codes sit in `width` columns: (columns per code, codes shown, every
/// how many codes a number is written under the bars). Numbers are spaced so that each is
/// followed by at least one blank column (no "1011" run-togethers).
pub fn bar_slots(width: u16, m: usize) -> (usize, usize, usize) {
    if width == 0 || m == 0 {
        return (1, 0, 1);
    }
    let slot = (width as usize / m).clamp(1, 6);
    let shown = (width as usize / slot).min(m);
    let label_w = (m - 1).to_string().len();
    let every = [
        1usize, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 10_000, 100_000,
    ]
    .into_iter()
    .find(|&k| k * slot > label_w)
    .unwrap_or(m);
    (slot, shown, every)
}

/// Draws vertical bars of per-code counts; dead codes get a red ✗ instead of a bar, the
/// `selected` code's number is shown reversed.
pub fn render_bars(buf: &mut Buffer, area: Rect, counts: &[u64], selected: Option<u32>) {
    let m = counts.len();
    if area.width == 0 || area.height < 2 || m == 0 {
        return;
    }
    let (slot, shown, every) = bar_slots(area.width, m);
    let bar_w = if slot >= 3 { slot - 1 } else { slot };
    let h = (area.height as usize).saturating_sub(1).max(1);
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    const EIGHTHS: [&str; 9] = [" ", "▁", "▂", "▃", "▄", "▅", "▆", "▇", "█"];
    let right = area.x + area.width;
    for (i, &c) in counts.iter().enumerate().take(shown) {
        let x = area.x + (i * slot) as u16;
        let base_y = area.y + h as u16; // label row
        let is_sel = selected == Some(i as u32);
        if c == 0 {
            buf.set_string(
                x,
                base_y - 1,
                "✗",
                Style::new().fg(BAD).add_modifier(Modifier::BOLD),
            );
        } else {
            let eighths = ((c as f64 / max) * (h * 8) as f64).round().max(1.0) as usize;
            for row in 0..h {
                let fill = eighths.saturating_sub(row * 8).min(8);
                if fill == 0 {
                    break;
                }
                let y = base_y - 1 - row as u16;
                for dx in 0..bar_w {
                    buf.set_string(
                        x + dx as u16,
                        y,
                        EIGHTHS[fill],
                        Style::new().fg(skill_color(i as u32)),
                    );
                }
            }
        }
        let lab = i.to_string();
        // Every `every`-th number, and the selected code's; a number that would be cut at
        // the right edge is left out rather than shown wrong.
        if (i % every == 0 || is_sel) && x as usize + lab.len() <= right as usize {
            let mut style = Style::new().fg(if c == 0 { BAD } else { DIM });
            if is_sel {
                style = Style::new()
                    .fg(Color::Black)
                    .bg(Color::White)
                    .add_modifier(Modifier::BOLD);
            }
            buf.set_string(x, base_y, &lab, style);
        }
    }
}

/// The code whose bar (or number) is at column `x`, row `y` of `area`.
pub fn bar_at(area: Rect, m: usize, x: u16, y: u16) -> Option<u32> {
    if area.height < 2 || !area.contains((x, y).into()) {
        return None;
    }
    let (slot, shown, _) = bar_slots(area.width, m);
    let i = (x - area.x) as usize / slot;
    (i < shown).then_some(i as u32)
}

/// How `n` steps sit in `area`: (columns per step, steps per row, the first row shown), the
/// rows chosen around `cursor` when all do not fit.
pub fn timeline_cells(area: Rect, n: usize, cursor: usize) -> (usize, usize, usize) {
    let (w, rows) = (area.width as usize, area.height as usize);
    if w == 0 || rows == 0 || n == 0 {
        return (1, 1, 0);
    }
    let scale = (1..=4usize)
        .rev()
        .find(|&s| s <= w && (n * s).div_ceil(w) <= rows)
        .unwrap_or(1);
    let per_row = (w / scale).max(1);
    let total_rows = n.div_ceil(per_row);
    let cur_row = cursor.min(n - 1) / per_row;
    let first_row = if total_rows <= rows {
        0
    } else {
        cur_row.saturating_sub(rows - 1).min(total_rows - rows)
    };
    (scale, per_row, first_row)
}

/// The step drawn at column `x`, row `y` of the timeline in `area`.
pub fn timeline_at(area: Rect, n: usize, cursor: usize, x: u16, y: u16) -> Option<usize> {
    if n == 0 || !area.contains((x, y).into()) {
        return None;
    }
    let (scale, per_row, first_row) = timeline_cells(area, n, cursor);
    let c = (x - area.x) as usize / scale;
    if c >= per_row {
        return None;
    }
    let i = (first_row + (y - area.y) as usize) * per_row + c;
    (i < n).then_some(i)
}

/// Draws the skill timeline: each step a cell in its skill's colour (up to 4 columns wide when
/// the steps fit), a run's code written at its start where it fits with a blank column after
/// it, the shown frame marked ▼, the `selected` code's steps underlined.
pub fn render_timeline(
    buf: &mut Buffer,
    area: Rect,
    per_step: &[Option<u32>],
    cursor: usize,
    selected: Option<u32>,
) {
    let n = per_step.len();
    if area.width == 0 || area.height == 0 || n == 0 {
        return;
    }
    let (scale, per_row, first_row) = timeline_cells(area, n, cursor);
    let rows = area.height as usize;
    for r in 0..rows {
        let row_start = (first_row + r) * per_row;
        if row_start >= n {
            break;
        }
        let row_end = (row_start + per_row).min(n);
        let y = area.y + r as u16;
        let mut i = row_start;
        while i < row_end {
            // One run within this row: steps i..j with the same skill.
            let s = per_step[i];
            let mut j = i + 1;
            while j < row_end && per_step[j] == s {
                j += 1;
            }
            let cols = (j - i) * scale;
            let mut text: Vec<char> = match s {
                Some(_) => vec![' '; cols],
                None => "·".repeat(cols).chars().collect(),
            };
            let cursor_in = (i..j).contains(&cursor);
            if let Some(k) = s {
                let lab: Vec<char> = k.to_string().chars().collect();
                let cursor_col = cursor_in.then(|| (cursor - i) * scale);
                let clear_of_cursor = cursor_col.is_none_or(|c| c > lab.len());
                if lab.len() < cols && clear_of_cursor {
                    text[..lab.len()].copy_from_slice(&lab);
                }
            }
            let mut style = match s {
                Some(k) => Style::new().fg(Color::Black).bg(skill_color(k)),
                None => Style::new().fg(DIM),
            };
            if s.is_some() && s == selected {
                style = style.add_modifier(Modifier::UNDERLINED | Modifier::BOLD);
            }
            let x = area.x + ((i - row_start) * scale) as u16;
            buf.set_string(x, y, text.iter().collect::<String>(), style);
            if cursor_in {
                let cx = x + ((cursor - i) * scale) as u16;
                let mark = format!("{:<scale$}", "▼");
                buf.set_string(
                    cx,
                    y,
                    mark,
                    Style::new()
                        .fg(Color::Black)
                        .bg(Color::White)
                        .add_modifier(Modifier::BOLD),
                );
            }
            i = j;
        }
    }
}

/// The legend of the skill colours in `per_step`: a swatch and the code for each code used,
/// the most used first, as many as fit in `width` columns (then "+N more").
pub fn legend(per_step: &[Option<u32>], width: usize, selected: Option<u32>) -> Line<'static> {
    let mut counts: Vec<(u32, usize)> = Vec::new();
    for k in per_step.iter().flatten() {
        match counts.iter_mut().find(|(c, _)| c == k) {
            Some((_, n)) => *n += 1,
            None => counts.push((*k, 1)),
        }
    }
    counts.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut spans = vec![Span::styled("key ", Style::new().fg(DIM))];
    let mut used = 4usize;
    for (idx, (k, _)) in counts.iter().enumerate() {
        let text = format!(" {k} ");
        let w = 2 + text.chars().count();
        let left = counts.len() - idx;
        // Room for this entry, and for "+N more" after it unless it is the last.
        let more = if left > 1 {
            format!("+{} more", left - 1).len()
        } else {
            0
        };
        if used + w + more > width {
            spans.push(Span::styled(format!("+{left} more"), Style::new().fg(DIM)));
            break;
        }
        spans.push(Span::styled("██", Style::new().fg(skill_color(*k))));
        let mut st = Style::new();
        if selected == Some(*k) {
            st = st.add_modifier(Modifier::REVERSED | Modifier::BOLD);
        }
        spans.push(Span::styled(text, st));
        used += w;
    }
    if counts.is_empty() {
        spans.push(Span::styled(
            "no skills decoded for these steps",
            Style::new().fg(DIM),
        ));
    }
    Line::from(spans)
}
