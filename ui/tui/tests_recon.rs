//! Issue 12 item 2 in the terminal UI: the reconstruction panel on the sample checkpoint and
//! dataset at 120x40 and 80x24 shows the verdict, the rank against chance and the nearest
//! instructions with their deltas, collapses the run list, and follows the frame.

use super::app::App;
use super::layout::{layout, Panel};
use super::recon::sample_report;
use super::tests::{key, render};
use lcsd::session::{Session, Verdict};
use ratatui::crossterm::event::KeyCode;
use ratatui::layout::Rect;
use std::time::Duration;

fn sample(p: &str) -> String {
    lcsd::session::quote(&format!(
        "{}/../sample_data/{p}",
        env!("CARGO_MANIFEST_DIR")
    ))
}

/// The explorer on the sample data, `lines` applied, on a `w`×`h` screen.
fn app_with(lines: &[&str], w: u16, h: u16) -> App {
    let mut app = App::new(Session::new());
    app.screen = Rect::new(0, 0, w, h);
    app.submit(&format!("load checkpoint {}", sample("ckpt-gotoseq")));
    app.submit(&format!("load data {}", sample("gotoseq-100")));
    for l in lines {
        app.submit(l);
    }
    assert!(app.wait_idle(Duration::from_secs(300)));
    assert!(app.outcomes.iter().all(|o| o.is_ok()), "{:?}", app.outcomes);
    app
}

/// The text inside panel `p` (its frame included), row by row.
fn panel_text(app: &App, w: u16, h: u16, p: Panel) -> String {
    let screen = render(app, w, h);
    let r = layout(Rect::new(0, 0, w, h), app).rect(p);
    screen
        .lines()
        .skip(r.y as usize)
        .take(r.height as usize)
        .map(|l| {
            l.chars()
                .skip(r.x as usize)
                .take(r.width as usize)
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn verdict_words(v: Verdict) -> &'static str {
    match v {
        Verdict::Identifies => "✓ identifies it",
        Verdict::Close => "≈ close",
        Verdict::NotIdentified => "✗ not identified",
        Verdict::Unranked => "· not ranked",
    }
}

#[test]
fn the_recon_panel_reads_and_follows_the_frame_at_120x40_item2() {
    let (w, h) = (120, 40);
    let mut app = app_with(&["episode 0", "frame 60", "recon"], w, h);
    let r = app.view.recon.clone().expect("a report");
    let k = r.ranking.clone().expect("ranked");
    let text = panel_text(&app, w, h, Panel::Recon);
    // The panel's seven rows: verdict and rank against chance, what was decoded, the nearest
    // five with their deltas (cut at the panel's edge).
    let mut want = vec![
        format!(
            "{} · rank {} of 89 · chance rank 45",
            verdict_words(r.verdict),
            k.rank
        ),
        format!("episode 0 · steps 0..60 of {} · frame 60 · ", r.total_steps),
    ];
    for n in &k.nearest {
        want.push(format!(
            " {:.3} {:+.3}  {}",
            n.cosine,
            n.delta,
            &n.text[..20]
        ));
    }
    for want in want {
        assert!(text.contains(&want), "{want:?} missing:\n{text}");
    }
    // Scrubbing on (the right arrow moves a frame) decodes again: the panel follows.
    app.on_key(key(KeyCode::Right));
    assert!(app.wait_idle(Duration::from_secs(60)));
    assert_eq!(app.view.frame_index, 61);
    let text = panel_text(&app, w, h, Panel::Recon);
    assert!(text.contains("steps 0..61 of"), "{text}");
    assert!(text.contains("frame 61"), "{text}");
}

#[test]
fn the_folded_recon_panel_keeps_the_verdict_at_80x24_item2() {
    let (w, h) = (80, 24);
    let mut app = app_with(&["episode 0", "recon all"], w, h);
    let r = app.view.recon.clone().expect("a report");
    let k = r.ranking.clone().expect("ranked");
    let a = layout(Rect::new(0, 0, w, h), &app);
    assert!(a.folded(Panel::Recon), "80x24 folds the reconstruction");
    let mark = verdict_words(r.verdict).split(' ').next().unwrap();
    let strip = panel_text(&app, w, h, Panel::Recon);
    let want = format!("▸ Reconstruction {mark} {}/89, chance 45", k.rank);
    assert!(strip.contains(&want), "{want:?} missing:\n{strip}");
    // Focused and maximised (z), the whole panel shows, the run list collapsed.
    while app.focus != Panel::Recon {
        app.on_key(key(KeyCode::Tab));
    }
    app.on_key(key(KeyCode::Char('z')));
    let text = panel_text(&app, w, h, Panel::Recon);
    assert!(text.contains(verdict_words(r.verdict)), "{text}");
    assert!(text.contains("· all · "), "{text}");
    assert!(text.contains(&format!("rank {} of 89", k.rank)), "{text}");
    assert!(
        text.contains(&format!("{} more …", r.sequence.len() - 6)),
        "{text}"
    );
    assert!(text.contains(&k.nearest[0].text[..20]), "{text}");
}

#[test]
fn a_constructed_report_draws_at_every_size_item2() {
    let mut app = App::new(Session::new());
    app.view.recon = Some(sample_report());
    let text = panel_text(&app, 200, 60, Panel::Recon);
    for want in [
        "≈ close · rank 2 of 89 · chance rank 45",
        "rollout · steps 0..40 of 60 · frame 40 · 9 runs in 3 groups of K=3",
        " 0.950 +0.020  go to a ball",
        " 0.930 +0.000  go to the red ball",
        "verdict: close (rank 2 of 89, in the top 5; chance top-5 5.6%)",
        "chance among 89: rank 45, top-1 1.1%, top-5 5.6%",
        "skills z3 → z7 → z3 → … 3 more … → z4 → z12 → z7",
        "vs go to the red ball",
        "cosine 0.930 · MSE 0.00100 · the mean of the groups' decodings",
    ] {
        assert!(text.contains(want), "{want:?} missing:\n{text}");
    }
    for (w, h) in [(1, 1), (20, 6), (80, 24), (100, 30), (200, 60)] {
        render(&app, w, h);
    }
}
