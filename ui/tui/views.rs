//! The terminal explorer's two full views over the panels: the embedding (`embedding`, key `e`:
//! a scatter of the encoder outputs coloured by their code with the code vectors as larger
//! marks and the dead codes crossed) and the comparison (`compare PATH`, key `v`: the two
//! checkpoints in two columns). Each opens when its command succeeds and closes with Esc or a
//! click; both fit any size, dropping detail first (code labels, marking words, bars).
//! Playing the frames (Space) is here too: [`App::tick`] sends one `frame +1` at a time.

use super::app::App;
use super::theme::{panel, skill_color, ACCENT, BAD, DIM, WARN};
use lcsd::session::{CompareReport, CompareSide, EmbeddingReport, Outcome};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::canvas::{Canvas, Points};
use ratatui::widgets::{Clear, Widget};
use std::time::{Duration, Instant};

/// Frames a second while playing.
pub const PLAY_FPS: f64 = 4.0;

/// Which full view is open.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Overlay {
    Embedding,
    Compare,
}

impl Overlay {
    /// The view a finished command opens: `embedding` and `compare` when they succeed.
    pub fn opened_by(o: &Outcome) -> Option<Overlay> {
        if !o.is_ok() {
            return None;
        }
        let name = o.command.split(' ').next().unwrap_or("");
        match name {
            "embedding" => Some(Overlay::Embedding),
            "compare" => Some(Overlay::Compare),
            _ => None,
        }
    }
}

impl App {
    /// Starts or stops playing the frames.
    pub fn toggle_play(&mut self) {
        self.playing = !self.playing;
        self.play_last = None;
    }

    /// While playing: one `frame +1` every 1/[`PLAY_FPS`] seconds when the session is idle,
    /// stopping at the last frame. Called by the event loop on every turn.
    pub fn tick(&mut self) {
        if !self.playing || self.busy() || self.running.is_some() {
            return;
        }
        if self.view.frame_index + 1 >= self.view.frame_count {
            self.playing = false;
            return;
        }
        let period = Duration::from_secs_f64(1.0 / PLAY_FPS);
        if self.play_last.is_none_or(|t| t.elapsed() >= period) {
            self.play_last = Some(Instant::now());
            self.submit("frame +1");
        }
    }
}

/// Draws the open view over `area` (the rows between the header and the command line).
pub fn draw(buf: &mut Buffer, area: Rect, app: &App, o: Overlay) {
    if area.width < 4 || area.height < 3 {
        return;
    }
    Clear.render(area, buf);
    match o {
        Overlay::Embedding => match &app.view.embedding {
            Some(r) => draw_embedding(buf, area, r),
            None => empty(
                buf,
                area,
                "Embedding",
                "no embedding: `embedding` computes one",
            ),
        },
        Overlay::Compare => match &app.view.compare {
            Some(r) => draw_compare(buf, area, r),
            None => empty(
                buf,
                area,
                "Compare",
                "no comparison: `compare PATH` makes one",
            ),
        },
    }
}

fn empty(buf: &mut Buffer, area: Rect, title: &str, text: &str) {
    let block = panel(format!("{title} · Esc closes"), true);
    let inner = block.inner(area);
    block.render(area, buf);
    buf.set_stringn(
        inner.x,
        inner.y,
        text,
        inner.width as usize,
        Style::new().fg(DIM),
    );
}

/// The legend row: what the marks mean and the projection's figures.
pub fn embedding_legend(r: &EmbeddingReport) -> Vec<Span<'static>> {
    vec![
        Span::styled("•", Style::new().fg(ACCENT)),
        Span::raw(" encoder output, coloured by its code  "),
        Span::styled("◆", Style::new().fg(ACCENT).add_modifier(Modifier::BOLD)),
        Span::raw(" code vector  "),
        Span::styled("✕", Style::new().fg(BAD).add_modifier(Modifier::BOLD)),
        Span::raw(format!(" dead code ({})  ", r.dead.len())),
        Span::styled(
            format!(
                "PC1 {:.0}% · PC2 {:.0}% · {} of {} steps",
                100.0 * r.explained[0],
                100.0 * r.explained[1],
                r.points,
                r.candidates
            ),
            Style::new().fg(DIM),
        ),
    ]
}

fn draw_embedding(buf: &mut Buffer, area: Rect, r: &EmbeddingReport) {
    let title = format!(
        "Embedding (PCA) · {} of {} codes used · Esc closes",
        r.used, r.codes
    );
    let block = panel(title, true);
    let inner = block.inner(area);
    block.render(area, buf);
    if inner.height < 2 || inner.width < 8 {
        return;
    }
    let plot = Rect::new(inner.x, inner.y, inner.width, inner.height - 1);
    let legend_y = inner.y + inner.height - 1;
    buf.set_line(
        inner.x,
        legend_y,
        &Line::from(embedding_legend(r)),
        inner.width,
    );
    let (xb, yb) = r.embedding.view_bounds();
    let off = r.embedding.outside((xb, yb));
    if off > 0 {
        let note = format!(" {off} outliers off the view ");
        let w = note.chars().count() as u16;
        if inner.width > w + 2 {
            buf.set_string(
                inner.x + inner.width - w - 1,
                inner.y,
                note,
                Style::new().fg(DIM),
            );
        }
    }
    let e = r.embedding.clone();
    // Code labels where there is room for them beside their marks, and only where they do not
    // run into an earlier label (marks of nearby codes would merge into "◆◆197").
    let labels = plot.width >= 60 && plot.height >= 12;
    let cell = |x: f64, y: f64| -> (i64, i64) {
        let cx = ((x - xb[0]) / (xb[1] - xb[0]) * f64::from(plot.width)).floor() as i64;
        let cy = ((yb[1] - y) / (yb[1] - yb[0]) * f64::from(plot.height)).floor() as i64;
        (cx, cy)
    };
    // Code marks outside the frame sit on its border (dead codes in particular keep their
    // initial vectors, often far from the outputs).
    let clamp = |v: f64, b: [f64; 2]| {
        let eps = (b[1] - b[0]) * 1e-3;
        v.clamp(b[0] + eps, b[1] - eps)
    };
    Canvas::default()
        .marker(Marker::Braille)
        .x_bounds(xb)
        .y_bounds(yb)
        .paint(move |ctx| {
            for c in &e.codes {
                let pts: Vec<(f64, f64)> = e
                    .points
                    .iter()
                    .filter(|p| p.code == c.code)
                    .map(|p| (p.x, p.y))
                    .collect();
                if !pts.is_empty() {
                    ctx.draw(&Points {
                        coords: &pts,
                        color: skill_color(c.code),
                    });
                }
            }
            ctx.layer();
            // Live codes first, dead ones last so that their crosses stay on top.
            let mut taken: Vec<(i64, i64, i64)> = Vec::new();
            let mut order: Vec<_> = e.codes.iter().collect();
            order.sort_by_key(|c| c.dead);
            for c in order {
                let (mark, color) = if c.dead {
                    ("✕", BAD)
                } else {
                    ("◆", skill_color(c.code))
                };
                let (x, y) = (clamp(c.x, xb), clamp(c.y, yb));
                let (cx, cy) = cell(x, y);
                let label = format!("{mark}{}", c.code);
                let len = label.chars().count() as i64;
                let free = taken
                    .iter()
                    .all(|&(tx, ty, tl)| ty != cy || cx + len < tx || cx > tx + tl);
                let text = if labels && free {
                    taken.push((cx, cy, len));
                    label
                } else {
                    mark.to_string()
                };
                ctx.print(
                    x,
                    y,
                    Span::styled(text, Style::new().fg(color).add_modifier(Modifier::BOLD)),
                );
            }
        })
        .render(plot, buf);
}

/// One column's lines: the checkpoint, its figures, and a row per used code (most used first:
/// its bar, its steps and, where they fit, its marking words), then the dead codes.
pub fn compare_lines(
    side: &CompareSide,
    label: &str,
    chance: (f64, f64),
    width: usize,
) -> Vec<Line<'static>> {
    let mut out = vec![
        Line::from(vec![
            Span::styled(
                format!(" {label} "),
                Style::new()
                    .fg(Color::Black)
                    .bg(ACCENT)
                    .add_modifier(Modifier::BOLD),
            ),
            Span::styled(
                format!(" {} · it {}", side.method, side.iteration),
                Style::new().add_modifier(Modifier::BOLD),
            ),
        ]),
        Line::styled(side.checkpoint.clone(), Style::new().fg(DIM)),
        Line::raw(format!(
            "codes used {} of {} · perplexity {:.2}",
            side.codes_used,
            side.counts.len(),
            side.perplexity
        )),
        Line::raw(format!(
            "largest share {:.0}% · MI {:.3} bits",
            100.0 * side.top_share,
            side.mi_bits
        )),
        match &side.retrieval {
            Some(q) => Line::raw(format!(
                "retrieval top-1 {:.1}% top-5 {:.1}% (chance {:.1}%, {:.1}%)",
                100.0 * q.top1,
                100.0 * q.top5,
                100.0 * chance.0,
                100.0 * chance.1
            )),
            None => Line::styled("retrieval: no skill decoder", Style::new().fg(WARN)),
        },
    ];
    let top = side.codes.first().map_or(1, |c| c.steps.max(1));
    let bar_w = (width / 4).clamp(4, 16);
    for c in &side.codes {
        let filled = ((c.steps as f64 / top as f64) * bar_w as f64).ceil() as usize;
        let words: Vec<&str> = c.words.iter().map(|(w, _)| w.as_str()).collect();
        out.push(Line::from(vec![
            Span::styled(
                format!("z{:<3}", c.code),
                Style::new().fg(skill_color(c.code as u32)),
            ),
            Span::styled(
                format!("{:<bar_w$}", "█".repeat(filled.min(bar_w))),
                Style::new().fg(skill_color(c.code as u32)),
            ),
            Span::raw(format!(" {:>6} ", c.steps)),
            Span::styled(words.join(", "), Style::new().fg(DIM)),
        ]));
    }
    if !side.dead.is_empty() {
        let dead: Vec<String> = side.dead.iter().map(|d| d.to_string()).collect();
        out.push(Line::styled(
            format!("dead: {}", dead.join(" ")),
            Style::new().fg(BAD),
        ));
    }
    out
}

fn draw_compare(buf: &mut Buffer, area: Rect, r: &CompareReport) {
    let title = format!(
        "Compare on {} · {} episodes · Esc closes",
        r.level.short_name(),
        r.episodes
    );
    let block = panel(title, true);
    let inner = block.inner(area);
    block.render(area, buf);
    if inner.width < 8 || inner.height == 0 {
        return;
    }
    let n = r.columns.len().max(1) as u16;
    let col_w = inner.width / n;
    for (i, (side, label)) in r.columns.iter().zip(["A", "B"]).enumerate() {
        let x = inner.x + i as u16 * col_w;
        let w = if i as u16 + 1 == n {
            inner.width - i as u16 * col_w
        } else {
            col_w.saturating_sub(1)
        };
        let lines = compare_lines(side, label, r.chance(), w as usize);
        let rows = inner.height as usize;
        let more = lines.len().saturating_sub(rows);
        for (j, line) in lines.iter().take(rows).enumerate() {
            let y = inner.y + j as u16;
            if more > 0 && j + 1 == rows {
                buf.set_stringn(
                    x,
                    y,
                    format!("… {} more rows", more + 1),
                    w as usize,
                    Style::new().fg(DIM),
                );
            } else {
                buf.set_line(x, y, line, w);
            }
        }
        if i as u16 + 1 < n {
            for y in inner.y..inner.y + inner.height {
                buf.set_string(x + col_w - 1, y, "│", Style::new().fg(DIM));
            }
        }
    }
}
