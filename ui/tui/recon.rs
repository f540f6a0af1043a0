//! The reconstruction panel: the verdict and the rank against chance first, then what was
//! decoded (steps, frame, groups, the skill runs with long lists collapsed), the score, and the
//! nearest instructions with their cosine deltas. Lines are cut at the panel's edge rather than
//! wrapped, so the most telling ones stay in view at any size; the session decodes again as the
//! frame is scrubbed, so the panel follows it.

use super::app::App;
use super::theme::{panel, skill_color, BAD, DIM, OK, WARN};
use lcsd::session::{collapsed, ReconReport, ReconScope, Verdict};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Paragraph, Widget, Wrap};

/// Runs shown at each end of a long run list.
const RUN_ENDS: usize = 3;

/// The verdict's mark and colour.
fn verdict_style(v: Verdict) -> (&'static str, Color) {
    match v {
        Verdict::Identifies => ("✓", OK),
        Verdict::Close => ("≈", WARN),
        Verdict::NotIdentified => ("✗", BAD),
        Verdict::Unranked => ("·", DIM),
    }
}

/// What a folded reconstruction panel says on its title row: the verdict's mark, the rank of
/// the number of candidates and the chance rank (`≈ 3/89, chance 45`).
pub fn folded_note(app: &App) -> Option<String> {
    let r = app.view.recon.as_ref()?;
    let (mark, _) = verdict_style(r.verdict);
    Some(match &r.ranking {
        Some(k) => format!(
            "{mark} {}/{}, chance {}",
            k.rank,
            k.candidates,
            k.chance.rank_text()
        ),
        None => format!("{mark} cosine {:.3}", r.cosine),
    })
}

/// The verdict in a word or two.
fn verdict_word(v: Verdict) -> &'static str {
    match v {
        Verdict::Identifies => "identifies it",
        Verdict::Close => "close",
        Verdict::NotIdentified => "not identified",
        Verdict::Unranked => "not ranked",
    }
}

/// The panel's lines for report `r`, the most telling first (a small panel shows the verdict,
/// the rank against chance, what was decoded and the nearest five): then the verdict in full,
/// the chance figures, the runs, the target and the score.
pub fn recon_lines(r: &ReconReport) -> Vec<Line<'static>> {
    let dim = Style::new().fg(DIM);
    let (mark, colour) = verdict_style(r.verdict);
    let bold = Style::new().fg(colour).add_modifier(Modifier::BOLD);
    let mut first = vec![Span::styled(
        format!("{mark} {}", verdict_word(r.verdict)),
        bold,
    )];
    if let Some(k) = &r.ranking {
        first.push(Span::raw(format!(" · rank {} of {}", k.rank, k.candidates)));
        first.push(Span::styled(
            format!(" · chance rank {}", k.chance.rank_text()),
            dim,
        ));
    }
    let mut lines = vec![Line::from(first)];
    lines.push(Line::styled(
        format!(
            "{} · steps {}..{} of {}{} · {}",
            r.source,
            r.first_step,
            r.last_step,
            r.total_steps,
            match r.scope {
                ReconScope::Frame => format!(" · frame {}", r.frame),
                ReconScope::All => " · all".to_string(),
            },
            r.runs_and_groups()
        ),
        dim,
    ));
    if let Some(k) = &r.ranking {
        for n in &k.nearest {
            let own = n.text == r.target;
            lines.push(Line::from(vec![
                Span::styled(format!(" {:.3} {:+.3}  ", n.cosine, n.delta), dim),
                Span::styled(
                    n.text.clone(),
                    if own {
                        Style::new().fg(OK).add_modifier(Modifier::BOLD)
                    } else {
                        Style::new()
                    },
                ),
            ]));
        }
        lines.push(Line::styled(
            "(nearest: cosine, Δ to the instruction's)",
            dim,
        ));
    }
    lines.push(Line::styled(format!("verdict: {}", r.verdict_line()), bold));
    if let Some(k) = &r.ranking {
        lines.push(Line::styled(
            format!("chance among {}: {}", k.candidates, k.chance.text()),
            dim,
        ));
    }
    let (head, hidden, tail) = collapsed(&r.sequence, RUN_ENDS);
    let mut runs = vec![Span::styled("skills ", dim)];
    let push = |spans: &mut Vec<Span<'static>>, k: u32| {
        if spans.len() > 1 {
            spans.push(Span::styled(" → ", dim));
        }
        spans.push(Span::styled(
            format!("z{k}"),
            Style::new().fg(skill_color(k)).add_modifier(Modifier::BOLD),
        ));
    };
    for &k in head {
        push(&mut runs, k);
    }
    if hidden > 0 {
        runs.push(Span::styled(format!(" → … {hidden} more …"), dim));
        for &k in tail {
            push(&mut runs, k);
        }
    }
    lines.push(Line::from(runs));
    lines.push(Line::from(vec![
        Span::styled("vs ", dim),
        Span::styled(r.target.clone(), Style::new().fg(WARN)),
    ]));
    lines.push(Line::from(vec![
        Span::raw("cosine "),
        Span::styled(format!("{:.3}", r.cosine), bold),
        Span::styled(
            format!(
                " · MSE {:.5}{}",
                r.mse,
                if r.groups.len() > 1 {
                    " · the mean of the groups' decodings"
                } else {
                    ""
                }
            ),
            dim,
        ),
    ]));
    lines
}

/// Draws the reconstruction panel.
pub fn draw_recon(buf: &mut Buffer, area: Rect, app: &App, focused: bool) {
    if area.is_empty() {
        return;
    }
    let block = panel("Reconstruction", focused);
    let inner = block.inner(area);
    block.render(area, buf);
    match &app.view.recon {
        None => Paragraph::new(Line::styled(
            "press d (or type `recon`, `recon all`) to decode the skills up to the frame back to language",
            Style::new().fg(DIM),
        ))
        .wrap(Wrap { trim: true })
        .render(inner, buf),
        Some(r) => Paragraph::new(recon_lines(r)).render(inner, buf),
    }
}

/// A report of a rollout decoded up to frame 40 in 3 groups, ranked close (for tests).
#[cfg(test)]
pub fn sample_report() -> ReconReport {
    use lcsd::model::DecoderInput;
    use lcsd::session::{Chance, Nearest, Ranking, ReconGroup};
    let near = |text: &str, cosine: f64| Nearest {
        text: text.into(),
        cosine,
        delta: cosine - 0.93,
    };
    ReconReport {
        source: "rollout".into(),
        scope: ReconScope::Frame,
        frame: 40,
        first_step: 0,
        last_step: 40,
        total_steps: 60,
        sequence: vec![3, 7, 3, 12, 4, 9, 4, 12, 7],
        options: 3,
        decoder_input: DecoderInput::FirstRuns,
        groups: [(0, 10), (11, 30), (31, 40)]
            .into_iter()
            .map(|(first_step, last_step)| ReconGroup {
                first_step,
                last_step,
                codes: vec![3, 7, 3],
                cosine: 0.9,
            })
            .collect(),
        target: "go to the red ball".into(),
        mse: 0.001,
        cosine: 0.93,
        ranking: Some(Ranking {
            rank: 2,
            candidates: 89,
            chance: Chance::of(89),
            nearest: vec![
                near("go to a ball", 0.95),
                near("go to the red ball", 0.93),
                near("go to the red key", 0.9),
            ],
        }),
        verdict: Verdict::Close,
    }
}
