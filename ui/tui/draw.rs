//! Drawing the explorer: every panel reads the [`App`] (the latest `SessionView` and the command
//! line) and writes into the frame's buffer; nothing here changes state. Every panel copes with
//! any size, down to nothing at all.

use super::app::{App, Mode};
use lcsd::env::grid::{Color as GColor, DoorState, ObjType};
use lcsd::eval::Outcome;
use lcsd::frontend::keys::{self, Front};
use lcsd::frontend::style::{self, Rgb};
use lcsd::session::{heading_arrow, CellView, FrameView, SkillRun};
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, BorderType, Clear, Paragraph, Widget, Wrap};
use ratatui::Frame;

const ACCENT: Color = Color::Rgb(95, 175, 255);
const DIM: Color = Color::Rgb(130, 130, 140);
const OK: Color = Color::Rgb(110, 210, 110);
const WARN: Color = Color::Rgb(240, 190, 60);
const BAD: Color = Color::Rgb(240, 90, 90);
/// Floor inside the agent's view, and outside it.
const SEEN_BG: Color = Color::Rgb(48, 48, 62);
const UNSEEN_BG: Color = Color::Rgb(16, 16, 20);

/// A colour of the kit's style table.
pub fn rgb(c: Rgb) -> Color {
    Color::Rgb(c.0, c.1, c.2)
}

/// MiniGrid's `COLORS` table.
pub fn minigrid_color(c: GColor) -> Color {
    rgb(style::minigrid_rgb(c))
}

/// A colour per skill code (the kit's palette, repeated beyond 20).
pub fn skill_color(k: u32) -> Color {
    rgb(style::skill_rgb(k))
}

fn panel(title: impl Into<String>) -> Block<'static> {
    Block::bordered()
        .border_type(BorderType::Rounded)
        .border_style(Style::new().fg(DIM))
        .title(Span::styled(
            format!(" {} ", title.into()),
            Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
        ))
}

/// Draws the whole explorer.
pub fn draw(f: &mut Frame, app: &App) {
    let area = f.area();
    if area.width == 0 || area.height == 0 {
        return;
    }
    let [header, body, command, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Min(0),
        Constraint::Length(3),
        Constraint::Length(1),
    ])
    .areas(area);
    draw_header(f.buffer_mut(), header, app);
    let frame = app.live_frame.as_ref().or(app.view.frame.as_ref());
    let grid_w = frame.map_or(46, |g| (g.width as u16) * 2 + 2);
    // The top row is as tall as the grid with its legend (and at least what the right column's
    // panels need); the reconstruction and the log get the rest.
    let grid_h = frame.map_or(24, |g| g.height as u16 + 4);
    let main_h = if body.height >= 30 {
        grid_h.max(26).min(body.height - 10)
    } else {
        body.height - body.height / 3
    };
    let [main, bottom] =
        Layout::vertical([Constraint::Length(main_h), Constraint::Min(0)]).areas(body);
    let [grid_area, right] = Layout::horizontal([
        Constraint::Length(grid_w.min(main.width / 2).max(main.width.min(24))),
        Constraint::Min(0),
    ])
    .areas(main);
    draw_grid_panel(f.buffer_mut(), grid_area, app, frame);
    let [instr, codebook, skills] = Layout::vertical([
        Constraint::Length(7),
        Constraint::Length(11),
        Constraint::Min(0),
    ])
    .areas(right);
    draw_instruction(f.buffer_mut(), instr, app);
    draw_codebook(f.buffer_mut(), codebook, app);
    draw_skills(f.buffer_mut(), skills, app);
    let [recon, log] =
        Layout::horizontal([Constraint::Percentage(42), Constraint::Percentage(58)]).areas(bottom);
    draw_recon(f.buffer_mut(), recon, app);
    draw_log(f.buffer_mut(), log, app);
    if let Some(pos) = draw_command(f.buffer_mut(), command, app) {
        f.set_cursor_position(pos);
    }
    draw_footer(f.buffer_mut(), footer, app);
    if app.help {
        draw_help(f.buffer_mut(), area);
    }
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
    let left = Line::from(spans);
    buf.set_line(area.x, area.y, &left, area.width);
    if let Some(run) = &app.running {
        let mut s = format!(" {} {}", spinner(app.running_for()), run);
        if let Some(p) = &app.progress {
            if p.total > 0 {
                let w = 12usize;
                let filled = (p.fraction() * w as f64).round() as usize;
                s.push_str(&format!(
                    " {} {}/{} {}{}",
                    p.task,
                    p.done,
                    p.total,
                    "█".repeat(filled),
                    "░".repeat(w - filled.min(w))
                ));
            } else {
                s.push_str(&format!(" {}", p.task));
            }
        }
        s.push_str(" · Esc cancels ");
        let width = s.chars().count() as u16;
        let x = area.x + area.width.saturating_sub(width);
        buf.set_stringn(
            x,
            area.y,
            &s,
            area.width as usize,
            Style::new().fg(Color::Black).bg(WARN),
        );
    }
}

/// The glyph (2 columns) and style of a cell.
fn cell_look(c: &CellView, seen: bool) -> (String, Style) {
    let bg = if seen { SEEN_BG } else { UNSEEN_BG };
    let fg = c.color.map(minigrid_color).unwrap_or(Color::White);
    let s = Style::new().bg(bg);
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

fn obj_name(c: &CellView) -> String {
    match c.color {
        Some(col) => format!("{} {}", col.name(), c.kind.name()),
        None => c.kind.name().to_string(),
    }
}

fn draw_grid_panel(buf: &mut Buffer, area: Rect, app: &App, frame: Option<&FrameView>) {
    if area.is_empty() {
        return;
    }
    let v = &app.view;
    let title = match v.focus {
        lcsd::session::Focus::Episode => format!(
            "Grid · episode {} · frame {}/{}",
            v.episode.as_ref().map_or(0, |e| e.index),
            v.frame_index,
            v.frame_count.saturating_sub(1)
        ),
        lcsd::session::Focus::Rollout => {
            if app.live_frame.is_some() {
                "Grid · rollout · live".to_string()
            } else {
                format!(
                    "Grid · rollout · frame {}/{}",
                    v.frame_index,
                    v.frame_count.saturating_sub(1)
                )
            }
        }
    };
    let block = panel(title);
    let inner = block.inner(area);
    block.render(area, buf);
    let Some(g) = frame else {
        Paragraph::new("no grid for this episode (its level cannot be generated here)")
            .style(Style::new().fg(DIM))
            .wrap(Wrap { trim: true })
            .render(inner, buf);
        return;
    };
    let legend_h = if inner.height as usize >= g.height + 2 {
        2
    } else {
        0
    };
    let [grid, legend] =
        Layout::vertical([Constraint::Min(0), Constraint::Length(legend_h)]).areas(inner);
    render_grid(buf, grid, g);
    if legend_h > 0 {
        let carrying = g
            .carrying
            .as_ref()
            .map(|c| format!("carrying {}", obj_name(c)))
            .unwrap_or_else(|| "carrying nothing".into());
        let lines = vec![
            Line::from(vec![
                Span::styled(
                    heading_arrow(g.agent_dir).to_string(),
                    Style::new().fg(Color::Rgb(255, 60, 60)),
                ),
                Span::styled(
                    " agent  ● ball  □ box  k key  █ door ░ open ▓ locked",
                    Style::new().fg(DIM),
                ),
            ]),
            Line::styled(
                format!("{carrying} · step {}/{}", g.step_count, g.max_steps),
                Style::new().fg(DIM),
            ),
        ];
        Paragraph::new(lines).render(legend, buf);
    }
}

fn label(s: &str) -> Span<'static> {
    Span::styled(format!("{s:<12}"), Style::new().fg(DIM))
}

fn draw_instruction(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let v = &app.view;
    let block = panel("Instruction");
    let inner = block.inner(area);
    block.render(area, buf);
    let mut lines = Vec::new();
    match (v.focus, &v.episode) {
        (lcsd::session::Focus::Episode, Some(e)) => {
            lines.push(Line::from(vec![
                label("episode"),
                Span::raw(format!(
                    "{} of {} · seed {} · {} steps · demo {}",
                    e.index,
                    e.of,
                    e.seed,
                    e.actions.len(),
                    if e.success { "succeeded" } else { "failed" }
                )),
            ]));
            lines.push(Line::from(vec![
                label("instruction"),
                Span::styled(
                    e.instruction.clone(),
                    Style::new().fg(WARN).add_modifier(Modifier::BOLD),
                ),
            ]));
            if let Some(d) = e.diverged_at {
                lines.push(Line::styled(
                    format!("re-simulation differs from the recording from step {d}"),
                    Style::new().fg(BAD),
                ));
            }
        }
        _ => {
            lines.push(Line::from(vec![
                label("mission"),
                Span::raw(v.mission.clone()),
            ]));
            lines.push(Line::from(vec![
                label("instruction"),
                match &v.instruction {
                    Some(t) => Span::styled(
                        t.clone(),
                        Style::new().fg(WARN).add_modifier(Modifier::BOLD),
                    ),
                    None => Span::styled("(the mission)", Style::new().fg(DIM)),
                },
            ]));
            let (status, color) = match v.rollout_outcome {
                None => ("running".to_string(), ACCENT),
                Some(Outcome::Success) => ("SUCCESS".to_string(), OK),
                Some(Outcome::Failure) => ("FAILURE".to_string(), BAD),
                Some(Outcome::Truncated) => ("TRUNCATED (step limit)".to_string(), WARN),
            };
            lines.push(Line::from(vec![
                label("status"),
                Span::styled(status, Style::new().fg(color).add_modifier(Modifier::BOLD)),
                Span::raw(format!(
                    " · step {} / {} · reward {:.3}",
                    v.rollout_steps.len(),
                    v.max_steps,
                    v.rollout_reward
                )),
            ]));
        }
    }
    let mut frame_line = vec![
        label("frame"),
        Span::raw(format!(
            "{}/{}",
            v.frame_index,
            v.frame_count.saturating_sub(1)
        )),
    ];
    if let Some(a) = &v.frame_action {
        frame_line.push(Span::raw(format!(" → {a}")));
    }
    if let Some(k) = v.frame_skill {
        frame_line.push(Span::raw(" · "));
        frame_line.push(Span::styled(
            format!("skill {k}"),
            Style::new().fg(skill_color(k)).add_modifier(Modifier::BOLD),
        ));
    }
    lines.push(Line::from(frame_line));
    Paragraph::new(lines)
        .wrap(Wrap { trim: false })
        .render(inner, buf);
}

/// Draws vertical bars of per-code counts; dead codes get a red ✗ instead of a bar.
pub fn render_bars(buf: &mut Buffer, area: Rect, counts: &[u64]) {
    let m = counts.len();
    if area.width == 0 || area.height < 2 || m == 0 {
        return;
    }
    // Columns per code (bar + gap) and whether labels fit under the bars.
    let slot = (area.width as usize / m).clamp(1, 6);
    let bar_w = if slot >= 3 { slot - 1 } else { slot };
    let shown = (area.width as usize / slot).min(m);
    let label_rows = 1;
    let h = (area.height as usize).saturating_sub(label_rows).max(1);
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    const EIGHTHS: [&str; 9] = [" ", "▁", "▂", "▃", "▄", "▅", "▆", "▇", "█"];
    for (i, &c) in counts.iter().enumerate().take(shown) {
        let x = area.x + (i * slot) as u16;
        let base_y = area.y + h as u16; // label row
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
        // Code numbers under the bars; every fifth only when they do not fit.
        let lab = i.to_string();
        if lab.len() <= slot || i % 5 == 0 {
            let style = Style::new().fg(if c == 0 { BAD } else { DIM });
            buf.set_stringn(x, base_y, &lab, (area.x + area.width - x) as usize, style);
        }
    }
}

fn draw_codebook(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let Some(r) = &app.view.codebook else {
        let block = panel("Codebook");
        let inner = block.inner(area);
        block.render(area, buf);
        Paragraph::new(vec![
            Line::styled(
                "press c (or type `codebook`) to count code usage",
                Style::new().fg(DIM),
            ),
            Line::styled(
                "over the dataset's steps, or `codebook rollout`",
                Style::new().fg(DIM),
            ),
        ])
        .wrap(Wrap { trim: true })
        .render(inner, buf);
        return;
    };
    let s = &r.stats;
    let block = panel(format!(
        "Codebook · {} · {}/{} used · perplexity {:.1}",
        r.source.name(),
        s.used,
        s.counts.len(),
        s.perplexity
    ));
    let inner = block.inner(area);
    block.render(area, buf);
    let [head, bars] = Layout::vertical([Constraint::Length(1), Constraint::Min(0)]).areas(inner);
    let verdict = if s.collapsed {
        Line::from(vec![
            Span::styled(
                " ⚠ INDEX COLLAPSE ",
                Style::new()
                    .fg(Color::Black)
                    .bg(BAD)
                    .add_modifier(Modifier::BOLD),
            ),
            Span::styled(format!(" {}", s.verdict), Style::new().fg(BAD)),
        ])
    } else if !s.dead.is_empty() {
        Line::from(vec![
            Span::styled(format!("✗ {} dead", s.dead.len()), Style::new().fg(BAD)),
            Span::styled(format!(" · {}", s.verdict), Style::new().fg(WARN)),
        ])
    } else {
        Line::styled(format!("✓ {}", s.verdict), Style::new().fg(OK))
    };
    if !head.is_empty() {
        buf.set_line(head.x, head.y, &verdict, head.width);
    }
    render_bars(buf, bars, &s.counts);
}

/// Draws the skill timeline: each step a coloured cell (up to 4 columns wide when the steps
/// fit), each run labelled with its skill, the shown frame marked ▼.
pub fn render_timeline(buf: &mut Buffer, area: Rect, per_step: &[Option<u32>], cursor: usize) {
    let (w, rows, n) = (area.width as usize, area.height as usize, per_step.len());
    if w == 0 || rows == 0 || n == 0 {
        return;
    }
    let scale = (1..=4usize)
        .rev()
        .find(|&s| s <= w && (n * s).div_ceil(w) <= rows)
        .unwrap_or(1);
    let per_row = (w / scale).max(1);
    let total_rows = n.div_ceil(per_row);
    // Rows around the shown frame when everything does not fit.
    let cur_row = cursor.min(n - 1) / per_row;
    let first_row = if total_rows <= rows {
        0
    } else {
        cur_row.saturating_sub(rows - 1).min(total_rows - rows)
    };
    for r in 0..rows.min(total_rows - first_row) {
        for c in 0..per_row {
            let i = (first_row + r) * per_row + c;
            let Some(s) = per_step.get(i) else { break };
            let x = area.x + (c * scale) as u16;
            let y = area.y + r as u16;
            let run_start = i == 0 || per_step[i - 1] != *s;
            let text: String = if i == cursor {
                format!("{:<scale$}", "▼")
            } else if scale == 1 {
                match s {
                    Some(_) => "█".into(),
                    None => "·".into(),
                }
            } else {
                match s {
                    Some(k) if run_start || c == 0 => format!("{k:<scale$}"),
                    _ => " ".repeat(scale),
                }
            };
            let text: String = text.chars().take(scale).collect();
            let style = match (i == cursor, s, scale) {
                (true, _, _) => Style::new()
                    .fg(Color::Black)
                    .bg(Color::White)
                    .add_modifier(Modifier::BOLD),
                (false, Some(k), 1) => Style::new().fg(skill_color(*k)),
                (false, Some(k), _) => Style::new().fg(Color::Black).bg(skill_color(*k)),
                (false, None, _) => Style::new().fg(DIM),
            };
            buf.set_string(x, y, text, style);
        }
    }
}

fn draw_skills(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let v = &app.view;
    let (source, per_step): (String, Vec<Option<u32>>) = match (v.focus, &v.episode) {
        (lcsd::session::Focus::Episode, Some(e)) => (
            format!("episode {}", e.index),
            match &e.skills {
                Some(s) => s.iter().map(|&k| Some(k)).collect(),
                None => vec![None; e.actions.len()],
            },
        ),
        _ => (
            "rollout".into(),
            v.rollout_steps.iter().map(|s| s.skill).collect(),
        ),
    };
    let runs: Vec<SkillRun> = lcsd::session::skill_runs(&per_step);
    let block = panel(format!(
        "Skills · {source} · {} steps · {} runs",
        per_step.len(),
        runs.len()
    ));
    let inner = block.inner(area);
    block.render(area, buf);
    if per_step.is_empty() {
        Paragraph::new(Line::styled(
            "no steps yet: s steps the policy, r runs it, n browses dataset episodes",
            Style::new().fg(DIM),
        ))
        .wrap(Wrap { trim: true })
        .render(inner, buf);
        return;
    }
    let seq_h = if inner.height >= 4 { 2 } else { 0 };
    let [strip, seq] =
        Layout::vertical([Constraint::Min(0), Constraint::Length(seq_h)]).areas(inner);
    render_timeline(buf, strip, &per_step, v.frame_index);
    if seq_h > 0 {
        let mut spans = vec![Span::styled("runs ", Style::new().fg(DIM))];
        for (i, r) in runs.iter().enumerate().take(60) {
            if i > 0 {
                spans.push(Span::styled("→", Style::new().fg(DIM)));
            }
            let t = if r.len > 1 {
                format!("{}×{}", r.skill, r.len)
            } else {
                r.skill.to_string()
            };
            spans.push(Span::styled(t, Style::new().fg(skill_color(r.skill))));
        }
        if runs.len() > 60 {
            spans.push(Span::styled(
                format!(" … {} more", runs.len() - 60),
                Style::new().fg(DIM),
            ));
        }
        Paragraph::new(Line::from(spans))
            .wrap(Wrap { trim: false })
            .render(seq, buf);
    }
}

fn draw_recon(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let block = panel("Reconstruction");
    let inner = block.inner(area);
    block.render(area, buf);
    let Some(r) = &app.view.recon else {
        Paragraph::new(Line::styled(
            "press d (or type `recon`) to decode the skill sequence back to language",
            Style::new().fg(DIM),
        ))
        .wrap(Wrap { trim: true })
        .render(inner, buf);
        return;
    };
    let seq: Vec<Span> = r
        .decoded
        .iter()
        .enumerate()
        .flat_map(|(i, &k)| {
            let mut v = Vec::new();
            if i > 0 {
                v.push(Span::styled(" → ", Style::new().fg(DIM)));
            }
            v.push(Span::styled(
                format!("skill {k}"),
                Style::new().fg(skill_color(k)).add_modifier(Modifier::BOLD),
            ));
            v
        })
        .collect();
    let mut lines = vec![
        Line::from(
            [
                vec![Span::styled(
                    format!("{}: ", r.source),
                    Style::new().fg(DIM),
                )],
                seq,
                vec![Span::styled(
                    format!(
                        "  ({} runs, decoder reads {})",
                        r.sequence.len(),
                        r.decoded.len()
                    ),
                    Style::new().fg(DIM),
                )],
            ]
            .concat(),
        ),
        Line::from(vec![
            Span::styled("vs ", Style::new().fg(DIM)),
            Span::styled(r.target.clone(), Style::new().fg(WARN)),
        ]),
        Line::from(vec![
            Span::raw(format!("MSE {:.5} · cosine ", r.mse)),
            Span::styled(
                format!("{:.3}", r.cosine),
                Style::new().fg(if r.cosine > 0.9 {
                    OK
                } else if r.cosine > 0.7 {
                    WARN
                } else {
                    BAD
                }),
            ),
            Span::raw(match r.rank {
                Some(k) => format!(" · rank {} of {}", k + 1, r.candidates),
                None => String::new(),
            }),
        ]),
    ];
    if !r.nearest.is_empty() {
        lines.push(Line::styled(
            "nearest dataset instructions",
            Style::new().fg(DIM),
        ));
        for (t, s) in &r.nearest {
            let own = *t == r.target;
            lines.push(Line::from(vec![
                Span::styled(format!(" {s:.3} "), Style::new().fg(DIM)),
                Span::styled(
                    t.clone(),
                    if own {
                        Style::new().fg(OK).add_modifier(Modifier::BOLD)
                    } else {
                        Style::new()
                    },
                ),
            ]));
        }
    }
    Paragraph::new(lines)
        .wrap(Wrap { trim: false })
        .render(inner, buf);
}

/// Word-wraps `s` to `w` columns; continuation lines start with `indent` spaces. Words longer
/// than a line are cut.
fn wrap(s: &str, w: usize, indent: usize) -> Vec<String> {
    let w = w.max(indent + 4);
    let mut out = Vec::new();
    let mut line = String::new();
    let mut len = 0usize;
    let mut fresh = true; // no word on this line yet
    for word in s.split(' ') {
        let mut chars: Vec<char> = word.chars().collect();
        if !fresh && len + 1 + chars.len() > w {
            out.push(std::mem::take(&mut line));
            line = " ".repeat(indent);
            len = indent;
            fresh = true;
        }
        if !fresh {
            line.push(' ');
            len += 1;
        }
        while len + chars.len() > w {
            let take = w - len;
            line.extend(chars.drain(..take));
            out.push(std::mem::take(&mut line));
            line = " ".repeat(indent);
            len = indent;
        }
        len += chars.len();
        line.extend(chars);
        fresh = false;
    }
    out.push(line);
    out
}

fn draw_log(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let block = panel(if app.log_scroll > 0 {
        format!("Log · {} lines up (PgDn)", app.log_scroll)
    } else {
        "Log".to_string()
    });
    let inner = block.inner(area);
    block.render(area, buf);
    if inner.width == 0 || inner.height == 0 {
        return;
    }
    let w = inner.width as usize;
    let mut lines: Vec<Line> = Vec::new();
    // Moving through frames is shown by the grid; its log entries would only crowd the log.
    for e in app
        .view
        .log
        .iter()
        .filter(|e| !(e.ok && e.command.starts_with("frame ")))
    {
        for c in wrap(&format!("› {}", e.command), w, 4) {
            lines.push(Line::styled(
                c,
                Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
            ));
        }
        for l in &e.lines {
            let text = if e.ok {
                format!("  {l}")
            } else {
                format!("✗ {l}")
            };
            for c in wrap(&text, w, 4) {
                lines.push(if e.ok {
                    Line::raw(c)
                } else {
                    Line::styled(c, Style::new().fg(BAD))
                });
            }
        }
    }
    if lines.is_empty() {
        lines.push(Line::styled(
            "commands and their results appear here; ? lists the keys",
            Style::new().fg(DIM),
        ));
    }
    let h = inner.height as usize;
    let end = lines
        .len()
        .saturating_sub(app.log_scroll.min(lines.len().saturating_sub(1)));
    let start = end.saturating_sub(h);
    Paragraph::new(lines[start..end].to_vec()).render(inner, buf);
}

/// Draws the command line; returns where the cursor goes (when typing).
fn draw_command(buf: &mut Buffer, area: Rect, app: &App) -> Option<(u16, u16)> {
    if area.is_empty() {
        return None;
    }
    let typing = app.mode == Mode::Command;
    let mut block = panel(if typing {
        "Command · typing"
    } else {
        "Command"
    });
    if typing {
        block = block.border_style(Style::new().fg(ACCENT));
    }
    if app.line.completions().len() > 1 {
        block = block.title_bottom(Span::styled(
            format!(" Tab: {} candidates ", app.line.completions().len()),
            Style::new().fg(DIM),
        ));
    }
    let inner = block.inner(area);
    block.render(area, buf);
    if inner.width < 3 || inner.height == 0 {
        return None;
    }
    if !typing {
        let hint = if app.busy() {
            format!(
                "busy ({} queued) · keys still queue commands · Esc cancels",
                app.pending()
            )
        } else {
            "press : to type a command, i for an instruction, ? for help".to_string()
        };
        buf.set_stringn(
            inner.x,
            inner.y,
            format!("› {hint}"),
            inner.width as usize,
            Style::new().fg(DIM),
        );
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

fn draw_footer(buf: &mut Buffer, area: Rect, app: &App) {
    if area.is_empty() {
        return;
    }
    let keys: Vec<(String, &str)> = if app.mode == Mode::Command {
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
        keys::hints()
    };
    let mut spans = Vec::new();
    for (k, d) in keys {
        spans.push(Span::styled(
            format!(" {k} "),
            Style::new().fg(Color::Black).bg(DIM),
        ));
        spans.push(Span::styled(format!(" {d}  "), Style::new().fg(DIM)));
    }
    buf.set_line(area.x, area.y, &Line::from(spans), area.width);
}

fn draw_help(buf: &mut Buffer, area: Rect) {
    let w = area.width.min(124);
    let h = area.height.min(52);
    if w < 10 || h < 5 {
        return;
    }
    let r = Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w,
        h,
    );
    Clear.render(r, buf);
    let block = panel("Help · any key closes");
    let inner = block.inner(r);
    block.render(r, buf);
    let mut lines = vec![Line::styled(
        "keys (when not typing)",
        Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
    )];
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
    for l in rows {
        lines.push(Line::from(vec![
            Span::styled(
                format!("  {:<key_w$}", l.keys.join(" ")),
                Style::new().fg(WARN),
            ),
            Span::raw(format!("{:<help_w$}", l.help)),
            Span::styled(l.command.to_string(), Style::new().fg(DIM)),
        ]));
    }
    lines.push(Line::raw(""));
    lines.push(Line::styled(
        "commands (typed after :, or one per line in `lcsd explore --script`)",
        Style::new().fg(ACCENT).add_modifier(Modifier::BOLD),
    ));
    for l in lcsd::session::help_text(None).into_iter().skip(1) {
        lines.push(Line::raw(l));
    }
    Paragraph::new(lines).render(inner, buf);
}
