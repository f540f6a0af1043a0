//! The terminal UI's embedding and comparison views (issue 12) on ratatui's `TestBackend`, on
//! the bundled sample checkpoint and dataset: `e` opens the scatter (outputs in their code's
//! colour, code marks, dead codes crossed, a legend) at 80x24 and 160x48, Esc and a click close
//! it, `compare PATH` opens two columns, and Space plays the frames.

use super::app::App;
use super::draw;
use super::tests::key;
use super::theme::{skill_color, BAD};
use super::views::Overlay;
use lcsd::session::Session;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::crossterm::event::{KeyCode, KeyModifiers, MouseButton, MouseEvent, MouseEventKind};
use ratatui::Terminal;
use std::time::Duration;

fn sample(p: &str) -> String {
    format!("{}/../sample_data/{p}", env!("CARGO_MANIFEST_DIR"))
}

fn loaded() -> App {
    let mut s = Session::new();
    for l in [
        format!("load checkpoint {}", sample("ckpt-gotoseq")),
        format!("load data {}", sample("gotoseq-100")),
    ] {
        assert!(s.apply_line(&l).is_ok(), "{l}");
    }
    App::new(s)
}

fn buffer(app: &App, w: u16, h: u16) -> Buffer {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| draw::draw(f, app)).unwrap();
    t.backend().buffer().clone()
}

fn text(b: &Buffer) -> String {
    let mut out = String::new();
    for y in 0..b.area.height {
        for x in 0..b.area.width {
            out.push_str(b[(x, y)].symbol());
        }
        out.push('\n');
    }
    out
}

fn type_line(app: &mut App, line: &str) {
    app.on_key(key(KeyCode::Char(':')));
    for c in line.chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Enter));
    assert!(app.wait_idle(Duration::from_secs(120)));
}

#[test]
fn e_opens_the_embedding_view_at_80x24_and_160x48_item12emb() {
    let mut app = loaded();
    app.on_key(key(KeyCode::Char('e')));
    assert!(app.wait_idle(Duration::from_secs(120)));
    assert!(app.outcomes.last().unwrap().is_ok(), "{:?}", app.outcomes);
    assert_eq!(app.overlay, Some(Overlay::Embedding));
    let r = app.view.embedding.clone().unwrap();
    for (w, h) in [(80, 24), (160, 48)] {
        let b = buffer(&app, w, h);
        let screen = text(&b);
        assert!(screen.contains("Embedding (PCA)"), "{w}x{h}:\n{screen}");
        assert!(screen.contains("Esc closes"), "{w}x{h}:\n{screen}");
        assert!(screen.contains("◆"), "code marks at {w}x{h}:\n{screen}");
        // The footer's `?` and `q` stay.
        let footer = screen.lines().last().unwrap();
        assert!(footer.contains(" ? ") && footer.contains(" q "), "{footer}");
        // The outputs are drawn in their codes' colours (braille dots), the code marks too.
        let colours: Vec<_> = (0..b.area.height)
            .flat_map(|y| (0..b.area.width).map(move |x| (x, y)))
            .filter(|&(x, y)| {
                b[(x, y)]
                    .symbol()
                    .chars()
                    .all(|c| ('\u{2801}'..='\u{28ff}').contains(&c))
            })
            .map(|(x, y)| b[(x, y)].fg)
            .collect();
        let used: Vec<u32> = r
            .embedding
            .codes
            .iter()
            .filter(|c| !c.dead)
            .map(|c| c.code)
            .collect();
        assert!(
            colours
                .iter()
                .all(|c| used.iter().any(|&k| skill_color(k) == *c)),
            "every dot in a used code's colour"
        );
        let distinct: std::collections::BTreeSet<String> =
            colours.iter().map(|c| format!("{c:?}")).collect();
        assert!(distinct.len() >= 3, "several codes' colours: {distinct:?}");
        if !r.dead.is_empty() {
            let crossed = (0..b.area.height)
                .flat_map(|y| (0..b.area.width).map(move |x| (x, y)))
                .any(|(x, y)| b[(x, y)].symbol() == "✕" && b[(x, y)].fg == BAD);
            assert!(crossed, "a dead code is a red cross at {w}x{h}:\n{screen}");
        }
        let legend = format!("dead code ({})", r.dead.len());
        assert!(screen.contains(&legend), "{w}x{h}:\n{screen}");
    }
    // Code numbers beside their marks where there is room.
    let wide = text(&buffer(&app, 160, 48));
    assert!(
        r.embedding
            .codes
            .iter()
            .any(|c| !c.dead && wide.contains(&format!("◆{}", c.code))),
        "{wide}"
    );
    // Esc closes it (nothing runs); a click closes it too.
    app.on_key(key(KeyCode::Esc));
    assert_eq!(app.overlay, None);
    assert!(!text(&buffer(&app, 80, 24)).contains("Embedding (PCA)"));
    app.overlay = Some(Overlay::Embedding);
    app.screen = ratatui::layout::Rect::new(0, 0, 80, 24);
    let before = app.outcomes.len();
    app.on_mouse(MouseEvent {
        kind: MouseEventKind::Down(MouseButton::Left),
        column: 10,
        row: 8,
        modifiers: KeyModifiers::NONE,
    });
    assert_eq!(app.overlay, None);
    assert!(app.wait_idle(Duration::from_secs(5)));
    assert_eq!(
        app.outcomes.len(),
        before,
        "the click runs nothing under the view"
    );
}

#[test]
fn compare_opens_two_columns_item12cmp() {
    let mut app = loaded();
    type_line(&mut app, &format!("compare {}", sample("ckpt-gotoseq")));
    assert!(app.outcomes.last().unwrap().is_ok(), "{:?}", app.outcomes);
    assert_eq!(app.overlay, Some(Overlay::Compare));
    let r = app.view.compare.clone().unwrap();
    for (w, h) in [(80, 24), (160, 48)] {
        let screen = text(&buffer(&app, w, h));
        assert!(screen.contains("Compare on GoToSeq"), "{w}x{h}:\n{screen}");
        let rows: Vec<&str> = screen.lines().collect();
        // Both labels on one row: the columns sit side by side.
        assert!(
            rows.iter()
                .any(|l| l.contains(" A  lcsd") && l.contains(" B  lcsd")),
            "{w}x{h}:\n{screen}"
        );
        let usage = format!("codes used {} of", r.columns[0].codes_used);
        assert_eq!(
            rows.iter().filter(|l| l.contains(&usage)).count(),
            1,
            "{w}x{h}:\n{screen}"
        );
        assert_eq!(
            rows.iter()
                .map(|l| l.matches(&usage).count())
                .sum::<usize>(),
            2,
            "{w}x{h}:\n{screen}"
        );
        assert!(screen.contains("retrieval top-1"), "{w}x{h}:\n{screen}");
        let top = r.columns[0].codes[0].code;
        assert!(screen.contains(&format!("z{top}")), "{w}x{h}:\n{screen}");
    }
    // A failed comparison leaves the view open on the last one, the error on the command row.
    type_line(&mut app, "compare /nowhere/at/all");
    assert!(!app.outcomes.last().unwrap().is_ok());
    let screen = text(&buffer(&app, 100, 30));
    assert!(
        screen.contains("Compare on GoToSeq") && screen.contains("nowhere"),
        "{screen}"
    );
}

#[test]
fn space_plays_the_frames_to_the_last_item12emb() {
    let mut app = loaded();
    type_line(&mut app, "step 3");
    type_line(&mut app, "frame 0");
    assert_eq!(app.view.frame_index, 0);
    app.on_key(key(KeyCode::Char(' ')));
    assert!(app.playing);
    for _ in 0..20 {
        app.tick();
        assert!(app.wait_idle(Duration::from_secs(10)));
        app.play_last = None;
        if !app.playing {
            break;
        }
    }
    assert!(!app.playing, "it stops at the last frame");
    assert_eq!(app.view.frame_index + 1, app.view.frame_count);
    let plays = app
        .outcomes
        .iter()
        .filter(|o| o.command == "frame +1")
        .count();
    assert_eq!(plays, app.view.frame_count - 1, "one frame +1 per frame");
    // Space while playing pauses.
    type_line(&mut app, "frame 0");
    app.on_key(key(KeyCode::Char(' ')));
    app.on_key(key(KeyCode::Char(' ')));
    assert!(!app.playing);
    app.tick();
    assert!(app.wait_idle(Duration::from_secs(10)));
    assert_eq!(app.view.frame_index, 0);
}
