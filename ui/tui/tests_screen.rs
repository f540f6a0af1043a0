//! Issue 12 in the terminal UI, on ratatui's `TestBackend`: the layout at 80x24, 100x30 and
//! 160x48 (the footer's `?` and `q`, every panel present, codebook numbers apart), the help
//! overlay's scrolling, panel focus and maximise with the keys and the mouse, the skill
//! timeline's spaced numbers and colour legend, and no stale fields while a command runs.

use super::app::{App, Mode};
use super::layout::{layout, Panel};
use super::panels::{codebook_bars, skills_strip};
use super::tests::{key, render};
use super::theme::skill_color;
use super::widgets::{bar_slots, legend, render_timeline, timeline_at};
use lcsd::env::grid::Action as GAction;
use lcsd::eval::codebook_stats;
use lcsd::session::{CodeSource, CodebookReport, Progress, Session, StepRecord};
use ratatui::buffer::Buffer;
use ratatui::crossterm::event::{KeyCode, KeyModifiers, MouseButton, MouseEvent, MouseEventKind};
use ratatui::layout::Rect;

const SIZES: [(u16, u16); 3] = [(80, 24), (100, 30), (160, 48)];

/// An app with a 20-code codebook chart and a 60-step rollout of two-digit codes.
fn busy_app() -> App {
    let mut app = App::new(Session::new());
    app.view.codebook = Some(CodebookReport {
        source: CodeSource::Data,
        stats: codebook_stats(&(0..20).map(|i| 1 + (i * 7 % 5) as u64).collect::<Vec<_>>()),
    });
    app.view.rollout_steps = (0..60)
        .map(|i| StepRecord {
            action: GAction::Forward,
            skill: Some(10 + (i / 2) as u32 % 6),
            reward: 0.0,
        })
        .collect();
    app.view.frame_count = 61;
    app.view.frame_index = 7;
    app
}

fn row(screen: &str, y: u16) -> String {
    screen.lines().nth(y as usize).unwrap_or("").to_string()
}

/// The text of `r` on a rendered screen, row by row.
fn cut(screen: &str, r: Rect) -> Vec<String> {
    (r.y..r.y + r.height)
        .map(|y| {
            row(screen, y)
                .chars()
                .skip(r.x as usize)
                .take(r.width as usize)
                .collect()
        })
        .collect()
}

fn mouse(app: &mut App, kind: MouseEventKind, x: u16, y: u16) {
    app.on_mouse(MouseEvent {
        kind,
        column: x,
        row: y,
        modifiers: KeyModifiers::NONE,
    });
}

#[test]
fn the_layout_keeps_the_footer_keys_and_every_panel_item3() {
    for (w, h) in SIZES {
        let mut app = busy_app();
        app.screen = Rect::new(0, 0, w, h);
        let screen = render(&app, w, h);
        let footer = row(&screen, h - 1);
        assert!(
            footer.contains(" ? ") && footer.contains(" help"),
            "{w}x{h}: footer {footer:?}"
        );
        assert!(
            footer.contains(" q ") && footer.contains(" quit"),
            "{w}x{h}: footer {footer:?}"
        );
        let a = layout(app.screen, &app);
        for p in Panel::ALL {
            let r = a.rect(p);
            assert!(r.height >= 1, "{w}x{h}: {p:?} has no row");
            let top = &cut(&screen, r)[0];
            assert!(top.contains(p.title()), "{w}x{h}: {p:?} title in {top:?}");
        }
        // The skills keep their timeline at these sizes (80x24 used to lose the panel).
        assert!(!a.folded(Panel::Skills), "{w}x{h}");
        assert!(skills_strip(a.rect(Panel::Skills)).height >= 1, "{w}x{h}");
        // The codebook's numbers: each one under its own bar, never two run together.
        let bars = codebook_bars(a.rect(Panel::Codebook));
        let labels = &cut(&screen, bars)[bars.height as usize - 1];
        let (slot, _, _) = bar_slots(bars.width, 20);
        let mut last = None;
        for (col, word) in words(labels) {
            let k: usize = word
                .parse()
                .unwrap_or_else(|_| panic!("{w}x{h}: {word:?} in {labels:?}"));
            assert_eq!(
                col,
                k * slot,
                "{w}x{h}: {word} not under its bar: {labels:?}"
            );
            assert!(last < Some(k), "{w}x{h}: {labels:?}");
            last = Some(k);
        }
        assert!(last.is_some(), "{w}x{h}: no numbers in {labels:?}");
    }
    // 80x24: the reconstruction and log fold to their titles, marked as folded.
    let mut app = busy_app();
    let screen = render(&app, 80, 24);
    assert!(screen.contains("▸ Log (folded)"), "{screen}");
    // Focused (Tab) and maximised (z), a folded panel fills the body.
    app.screen = Rect::new(0, 0, 80, 24);
    while app.focus != Panel::Log {
        app.on_key(key(KeyCode::Tab));
    }
    assert!(render(&app, 80, 24).contains("▶ Log · folded: z maximises"));
    app.on_key(key(KeyCode::Char('z')));
    let screen = render(&app, 80, 24);
    assert!(screen.contains("▶ Log") && screen.contains("maximised · z restores"));
    assert!(!screen.contains("Codebook"), "{screen}");
    app.on_key(key(KeyCode::Char('z')));
    assert!(render(&app, 80, 24).contains("Codebook"));
}

/// The words of a row with the column each starts at.
fn words(s: &str) -> Vec<(usize, String)> {
    let mut out: Vec<(usize, String)> = Vec::new();
    let mut prev_space = true;
    for (i, c) in s.chars().enumerate() {
        if c.is_whitespace() {
            prev_space = true;
        } else if prev_space {
            out.push((i, c.to_string()));
            prev_space = false;
        } else if let Some((_, w)) = out.last_mut() {
            w.push(c);
        }
    }
    out
}

#[test]
fn the_help_scrolls_and_says_when_there_is_more_item3() {
    for (w, h) in [(80, 24), (160, 48)] {
        let mut app = App::new(Session::new());
        app.screen = Rect::new(0, 0, w, h);
        app.on_key(key(KeyCode::Char('?')));
        let first = render(&app, w, h);
        assert!(
            first.contains("lines 1–") && first.contains("↓ more"),
            "{first}"
        );
        assert!(first.contains("keys (when not typing)"), "{first}");
        // The summary of the last command, the help's last line.
        let last_cmd = lcsd::session::help_text(None).pop().unwrap();
        let last_words = last_cmd
            .split("  ")
            .filter(|s| !s.is_empty())
            .last()
            .unwrap();
        assert!(!first.contains(last_words), "{w}x{h}: all fits?\n{first}");
        app.on_key(key(KeyCode::End));
        let end = render(&app, w, h);
        assert!(end.contains(last_words), "{w}x{h}:\n{end}");
        assert!(end.contains("↑ more") && !end.contains("↓ more"), "{end}");
        app.on_key(key(KeyCode::Home));
        assert_eq!(app.help_scroll, 0);
        app.on_key(key(KeyCode::PageDown));
        let paged = app.help_scroll;
        assert!(paged > 1, "{paged}");
        let tag = if paged < super::help::max_scroll(app.screen) {
            "↑↓ more"
        } else {
            "↑ more"
        };
        assert!(render(&app, w, h).contains(tag), "{w}x{h}: {tag}");
        app.on_key(key(KeyCode::Up));
        assert_eq!(app.help_scroll, paged - 1);
        mouse(&mut app, MouseEventKind::ScrollDown, w / 2, h / 2);
        let max = super::help::max_scroll(app.screen);
        let wheeled = (paged + 2).min(max);
        assert_eq!(
            app.help_scroll, wheeled,
            "the wheel scrolls 3 lines, up to the end"
        );
        mouse(&mut app, MouseEventKind::ScrollUp, w / 2, h / 2);
        assert_eq!(app.help_scroll, wheeled - 3);
        assert!(app.help, "scrolling keeps the help open");
        // No help line is wider than the overlay: nothing is cut at the side.
        for l in super::help::lines(w.min(124) as usize - 3) {
            assert!(l.width() <= w.min(124) as usize - 3, "{w}: {l:?}");
        }
        app.on_key(key(KeyCode::Char('x')));
        assert!(!app.help, "another key closes it");
    }
}

#[test]
fn clicks_focus_panels_and_the_wheel_scrolls_the_log_item3() {
    let mut app = busy_app();
    app.screen = Rect::new(0, 0, 160, 48);
    let a = layout(app.screen, &app);
    let r = a.rect(Panel::Instruction);
    mouse(
        &mut app,
        MouseEventKind::Down(MouseButton::Left),
        r.x + 3,
        r.y + 2,
    );
    assert_eq!(app.focus, Panel::Instruction);
    assert!(render(&app, 160, 48).contains("▶ Instruction"));
    let log = a.rect(Panel::Log);
    mouse(&mut app, MouseEventKind::ScrollUp, log.x + 2, log.y + 2);
    assert_eq!(app.log_scroll, 3);
    mouse(&mut app, MouseEventKind::ScrollDown, log.x + 2, log.y + 2);
    assert_eq!(app.log_scroll, 0);
    // A click on the command line starts typing.
    mouse(
        &mut app,
        MouseEventKind::Down(MouseButton::Left),
        a.command.x + 5,
        a.command.y + 1,
    );
    assert_eq!(app.mode, Mode::Command);
    // The timeline's hit test finds the step drawn under the pointer.
    let strip = skills_strip(a.rect(Panel::Skills));
    let n = app.view.rollout_steps.len();
    for i in [0, 1, 33, n - 1] {
        let (scale, per_row, first) = super::widgets::timeline_cells(strip, n, 7);
        let x = strip.x + ((i % per_row) * scale) as u16;
        let y = strip.y + (i / per_row - first) as u16;
        assert_eq!(timeline_at(strip, n, 7, x, y), Some(i));
    }
}

#[test]
fn timeline_numbers_are_spaced_and_a_legend_names_the_colours_item5() {
    // Runs of one and two steps of two-digit codes: once drawn as "1213".
    let per_step: Vec<Option<u32>> = [12, 13, 13, 14, 12, 12, 12, 15, 16, 16, 16, 16]
        .iter()
        .map(|&k| Some(k))
        .collect();
    for w in [12u16, 20, 30, 48] {
        let area = Rect::new(0, 0, w, 2);
        let mut buf = Buffer::empty(area);
        render_timeline(&mut buf, area, &per_step, 99, None);
        let (scale, per_row, _) = super::widgets::timeline_cells(area, per_step.len(), 99);
        for y in 0..2 {
            let text: String = (0..w).map(|x| buf[(x, y)].symbol().to_string()).collect();
            for (col, word) in words(&text) {
                let i = y as usize * per_row + col / scale;
                let k = per_step[i].unwrap();
                assert_eq!(word, k.to_string(), "w {w}: {text:?} at {col}");
                assert_eq!(col % scale, 0, "a number starts its cell");
                // Followed by a blank column, so the next number cannot touch it.
                assert_eq!(
                    text.chars().nth(col + word.len()),
                    Some(' '),
                    "w {w}: {text:?}"
                );
            }
            // Each cell is painted in its skill's colour.
            for x in 0..(per_row * scale).min(w as usize) {
                let i = y as usize * per_row + x / scale;
                if let Some(Some(k)) = per_step.get(i) {
                    assert_eq!(buf[(x as u16, y)].bg, skill_color(*k), "w {w} x {x}");
                }
            }
        }
    }
    // The legend: a swatch in each code's colour beside its number, the most used first
    // (12 and 16 four times each, then 13 twice).
    let l = legend(&per_step, 80, Some(12));
    let text: String = l.spans.iter().map(|s| s.content.as_ref()).collect();
    assert!(text.starts_with("key ██ 12 ██ 16 ██ 13 "), "{text}");
    for k in [12u32, 13, 14, 15, 16] {
        let at = l
            .spans
            .iter()
            .position(|s| s.content.trim() == k.to_string())
            .unwrap_or_else(|| panic!("{k} in {text}"));
        assert_eq!(l.spans[at - 1].style.fg, Some(skill_color(k)), "{k}");
    }
    let narrow = legend(&per_step, 20, None);
    let text: String = narrow.spans.iter().map(|s| s.content.as_ref()).collect();
    assert!(
        text.contains("more") && text.chars().count() <= 20,
        "{text}"
    );
    // In the panel: the legend under the timeline at 80x24.
    let app = busy_app();
    let screen = render(&app, 80, 24);
    assert!(screen.contains("key ██ 10"), "{screen}");
}

#[test]
fn fields_follow_the_running_command_item6() {
    let mut app = busy_app();
    let mut live = app.view.frame.clone().unwrap();
    live.step_count = 452;
    live.max_steps = 576;
    app.running = Some("run".into());
    app.progress = Some(Progress::new("stepping", 452, 576));
    app.live_frame = Some(live);
    for (w, h) in SIZES {
        let screen = render(&app, w, h);
        // The instruction panel's count is the grid's, not the 60 steps of the last view.
        assert!(screen.contains("step 452 / 576"), "{w}x{h}:\n{screen}");
        assert!(!screen.contains("step 60 /"), "{w}x{h}:\n{screen}");
        // The header keeps its status (as it reads with nothing running); the spinner and
        // the progress are on the command row.
        let mut idle = busy_app();
        idle.view = app.view.clone();
        assert_eq!(row(&screen, 0), row(&render(&idle, w, h), 0), "{w}x{h}");
        let a = layout(Rect::new(0, 0, w, h), &app);
        let command = cut(&screen, a.command).join("\n");
        assert!(
            command.contains("run · stepping 452/576"),
            "{w}x{h}: {command}"
        );
    }
}
