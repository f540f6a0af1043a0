//! The explorer's panels: the grid, the instruction, the codebook, the skills, the
//! reconstruction and the log. Each reads the [`App`] and draws into its rectangle; nothing here
//! changes state, and every panel copes with any size.

use super::app::App;
use super::layout::Panel;
use super::theme::{panel, skill_color, ACCENT, BAD, DIM, OK, WARN};
use super::widgets::{legend, render_bars, render_grid, render_timeline};
use lcsd::eval::Outcome;
use lcsd::session::{heading_arrow, CellView, SkillRun};
use ratatui::buffer::Buffer;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Widget, Wrap};

/// Draws panel `p` into `area`.
pub fn draw_panel(buf: &mut Buffer, area: Rect, app: &App, p: Panel, focused: bool) {
    match p {
        Panel::Grid => draw_grid_panel(buf, area, app, focused),
        Panel::Instruction => draw_instruction(buf, area, app, focused),
        Panel::Codebook => draw_codebook(buf, area, app, focused),
        Panel::Skills => draw_skills(buf, area, app, focused),
        Panel::Recon => super::recon::draw_recon(buf, area, app, focused),
        Panel::Log => draw_log(buf, area, app, focused),
    }
}

fn obj_name(c: &CellView) -> String {
    match c.color {
        Some(col) => format!("{} {}", col.name(), c.kind.name()),
        None => c.kind.name().to_string(),
    }
}

fn draw_grid_panel(buf: &mut Buffer, area: Rect, app: &App, focused: bool) {
    let frame = app.live_frame.as_ref().or(app.view.frame.as_ref());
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
    let block = panel(title, focused);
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

fn draw_instruction(buf: &mut Buffer, area: Rect, app: &App, focused: bool) {
    if area.is_empty() {
        return;
    }
    let v = &app.view;
    let block = panel("Instruction", focused);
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
                None if app.live_frame.is_some() => ("stepping".to_string(), WARN),
                None => ("running".to_string(), ACCENT),
                Some(Outcome::Success) => ("SUCCESS".to_string(), OK),
                Some(Outcome::Failure) => ("FAILURE".to_string(), BAD),
                Some(Outcome::Truncated) => ("TRUNCATED (step limit)".to_string(), WARN),
            };
            lines.push(Line::from(vec![
                label("status"),
                Span::styled(status, Style::new().fg(color).add_modifier(Modifier::BOLD)),
                Span::raw(match &app.live_frame {
                    // While a command steps, the grid's count (the view's is from before it).
                    Some(g) => format!(" · step {} / {} · live", g.step_count, g.max_steps),
                    None => format!(
                        " · step {} / {} · reward {:.3}",
                        v.rollout_steps.len(),
                        v.max_steps,
                        v.rollout_reward
                    ),
                }),
            ]));
        }
    }
    let mut frame_line = vec![
        label("frame"),
        Span::raw(match &app.live_frame {
            Some(g) => format!("{} (live)", g.step_count),
            None => format!("{}/{}", v.frame_index, v.frame_count.saturating_sub(1)),
        }),
    ];
    if let (Some(a), None) = (&v.frame_action, &app.live_frame) {
        frame_line.push(Span::raw(format!(" → {a}")));
    }
    if let (Some(k), None) = (v.frame_skill, &app.live_frame) {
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

fn draw_codebook(buf: &mut Buffer, area: Rect, app: &App, focused: bool) {
    if area.is_empty() {
        return;
    }
    let Some(r) = &app.view.codebook else {
        let block = panel("Codebook", focused);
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
    let block = panel(
        format!(
            "Codebook · {} · {}/{} used · perplexity {:.1}",
            r.source.name(),
            s.used,
            s.counts.len(),
            s.perplexity
        ),
        focused,
    );
    let inner = block.inner(area);
    block.render(area, buf);
    let [head, bars] = Layout::vertical([Constraint::Length(1), Constraint::Min(0)]).areas(inner);
    debug_assert_eq!(bars, codebook_bars(area));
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
    render_bars(buf, bars, &s.counts, app.selected_code);
}

fn draw_skills(buf: &mut Buffer, area: Rect, app: &App, focused: bool) {
    if area.is_empty() {
        return;
    }
    let v = &app.view;
    let source = match (v.focus, &v.episode) {
        (lcsd::session::Focus::Episode, Some(e)) => format!("episode {}", e.index),
        _ => "rollout".to_string(),
    };
    let per_step = shown_skills(app);
    let runs: Vec<SkillRun> = lcsd::session::skill_runs(&per_step);
    let mut title = format!(
        "Skills · {source} · {} steps · {} runs",
        per_step.len(),
        runs.len()
    );
    if let (lcsd::session::Focus::Rollout, Some(g)) = (v.focus, &app.live_frame) {
        // The timeline is the view's, from before the command now stepping.
        title.push_str(&format!(" · live at step {}", g.step_count));
    }
    if let Some(c) = &v.context {
        // A Decision Transformer reads the last K steps: say which (`w` lists them).
        if let (Some(a), Some(b)) = (c.rows.first(), c.rows.last()) {
            title.push_str(&format!(" · DT t {}–{}", a.t, b.t));
        }
    }
    let block = panel(title, focused);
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
    let [strip, key, seq] = skills_parts(inner);
    render_timeline(buf, strip, &per_step, v.frame_index, app.selected_code);
    if !key.is_empty() {
        let l = legend(&per_step, key.width as usize, app.selected_code);
        buf.set_line(key.x, key.y, &l, key.width);
    }
    if !seq.is_empty() {
        let mut spans = vec![Span::styled("runs ", Style::new().fg(DIM))];
        let mut used = 5usize;
        for (i, r) in runs.iter().enumerate() {
            let t = if r.len > 1 {
                format!("{}×{}", r.skill, r.len)
            } else {
                r.skill.to_string()
            };
            let sep = usize::from(i > 0);
            let more = format!(" … {} more", runs.len() - i);
            if used + sep + t.chars().count() + more.len() > seq.width as usize
                && i + 1 < runs.len()
            {
                spans.push(Span::styled(more, Style::new().fg(DIM)));
                break;
            }
            if i > 0 {
                spans.push(Span::styled("→", Style::new().fg(DIM)));
            }
            used += sep + t.chars().count();
            spans.push(Span::styled(t, Style::new().fg(skill_color(r.skill))));
        }
        buf.set_line(seq.x, seq.y, &Line::from(spans), seq.width);
    }
}

/// The skills panel's inside: the timeline, the colour legend row and the runs row (the
/// legend and runs rows only when the timeline keeps a row).
pub fn skills_parts(inner: Rect) -> [Rect; 3] {
    let extra = match inner.height {
        0 | 1 => 0,
        2 | 3 => 1,
        _ => 2,
    };
    let [strip, key, seq] = Layout::vertical([
        Constraint::Min(0),
        Constraint::Length(extra.min(1)),
        Constraint::Length(extra.saturating_sub(1)),
    ])
    .areas(inner);
    [strip, key, seq]
}

/// Where the skill timeline of a skills panel at `area` is drawn.
pub fn skills_strip(area: Rect) -> Rect {
    skills_parts(Block::bordered().inner(area))[0]
}

/// Where the bars of a codebook panel at `area` are drawn.
pub fn codebook_bars(area: Rect) -> Rect {
    let inner = Block::bordered().inner(area);
    Layout::vertical([Constraint::Length(1), Constraint::Min(0)]).areas::<2>(inner)[1]
}

/// The steps (their skills) the skills panel shows: the browsed episode's or the rollout's.
pub fn shown_skills(app: &App) -> Vec<Option<u32>> {
    let v = &app.view;
    match (v.focus, &v.episode) {
        (lcsd::session::Focus::Episode, Some(e)) => match &e.skills {
            Some(s) => s.iter().map(|&k| Some(k)).collect(),
            None => vec![None; e.actions.len()],
        },
        _ => v.rollout_steps.iter().map(|s| s.skill).collect(),
    }
}

/// Word-wraps `s` to `w` columns; continuation lines start with `indent` spaces. Words longer
/// than a line are cut.
pub fn wrap(s: &str, w: usize, indent: usize) -> Vec<String> {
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

fn draw_log(buf: &mut Buffer, area: Rect, app: &App, focused: bool) {
    if area.is_empty() {
        return;
    }
    let block = panel(
        if app.log_scroll > 0 {
            format!("Log · {} lines up (PgDn)", app.log_scroll)
        } else {
            "Log".to_string()
        },
        focused,
    );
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
