//! The terminal UI on ratatui's `TestBackend`: panels, the grid's agent, the codebook chart's
//! dead-code marks and collapse warning, any terminal size, the command line's keys, and the
//! same script typed into the UI giving the same outcomes as headless.

use super::app::{App, Mode};
use super::draw;
use super::layout::{layout, Panel};
use super::panels::{codebook_bars, skills_strip};
use super::widgets::{bar_slots, timeline_cells};
use lcsd::eval::codebook_stats;
use lcsd::frontend::editor::HistoryFile;
use lcsd::frontend::keys::{self, Action, Front, Key};
use lcsd::session::{heading_arrow, CodeSource, CodebookReport, Session};
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::{
    KeyCode, KeyEvent, KeyModifiers, MouseButton, MouseEvent, MouseEventKind,
};
use ratatui::layout::Rect;
use ratatui::Terminal;
use std::path::{Path, PathBuf};
use std::time::Duration;

pub fn render(app: &App, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| draw::draw(f, app)).unwrap();
    let buf = t.backend().buffer().clone();
    let mut out = String::new();
    for y in 0..buf.area.height {
        for x in 0..buf.area.width {
            out.push_str(buf[(x, y)].symbol());
        }
        out.push('\n');
    }
    out
}

pub fn key(c: KeyCode) -> KeyEvent {
    KeyEvent::new(c, KeyModifiers::NONE)
}

fn type_line(app: &mut App, line: &str) {
    app.on_key(key(KeyCode::Char(':')));
    for c in line.chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Enter));
}

#[test]
fn panels_and_the_agent_are_drawn() {
    let app = App::new(Session::new());
    let screen = render(&app, 160, 50);
    for title in [
        "lcsd explorer",
        "Grid",
        "Instruction",
        "Codebook",
        "Skills",
        "Reconstruction",
        "Log",
        "Command",
    ] {
        assert!(screen.contains(title), "{title} missing:\n{screen}");
    }
    let f = app.view.frame.as_ref().unwrap();
    assert_eq!(
        screen.matches(heading_arrow(f.agent_dir)).count(),
        2,
        "the agent and its legend:\n{screen}"
    );
    assert!(screen.contains(&app.view.mission), "{screen}");
    assert!(
        screen.contains("s  step") && screen.contains("q  quit"),
        "footer:\n{screen}"
    );
}

#[test]
fn the_codebook_chart_marks_dead_codes_and_warns_of_collapse() {
    let mut app = App::new(Session::new());
    let mut counts = vec![40u64, 0, 25, 0, 12, 30, 0, 8];
    app.view.codebook = Some(CodebookReport {
        source: CodeSource::Data,
        stats: codebook_stats(&counts),
    });
    let screen = render(&app, 160, 50);
    assert!(screen.contains("3 dead"), "{screen}");
    assert_eq!(
        screen.matches('✗').count(),
        4,
        "three bars and the verdict:\n{screen}"
    );
    assert!(screen.contains("5/8 used"), "{screen}");
    counts = vec![1000, 1, 0, 0, 0, 0, 0, 0, 0, 0];
    app.view.codebook = Some(CodebookReport {
        source: CodeSource::Rollout,
        stats: codebook_stats(&counts),
    });
    let screen = render(&app, 160, 50);
    assert!(screen.contains("INDEX COLLAPSE"), "{screen}");
}

fn rich_app() -> App {
    let mut app = App::new(Session::new());
    app.view.codebook = Some(CodebookReport {
        source: CodeSource::Data,
        stats: codebook_stats(&(0..20).map(|i| (i * 7 % 5) as u64).collect::<Vec<_>>()),
    });
    app.view.recon = Some(super::recon::sample_report());
    app.line
        .set("load checkpoint some/long/path/that/does/not/fit");
    app
}

#[test]
fn any_size_draws_without_panicking() {
    let mut app = rich_app();
    for (w, h) in [
        (1, 1),
        (2, 1),
        (5, 3),
        (12, 5),
        (20, 10),
        (40, 12),
        (80, 24),
        (100, 30),
        (160, 50),
        (300, 90),
    ] {
        for help in [false, true] {
            for mode in [Mode::Normal, Mode::Command] {
                app.help = help;
                app.mode = mode;
                let _ = render(&app, w, h);
            }
        }
    }
    let screen = render(&rich_app(), 160, 50);
    assert!(
        screen.contains("≈ close · rank 2 of 89 · chance rank 45"),
        "{screen}"
    );
}

#[test]
fn the_command_line_edits_recalls_and_completes() {
    let mut app = App::new(Session::new());
    assert_eq!(app.mode, Mode::Normal);
    app.on_key(key(KeyCode::Char(':')));
    assert_eq!(app.mode, Mode::Command);
    for c in "lo".chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Tab));
    assert_eq!(app.line.text(), "load ");
    app.on_key(key(KeyCode::Tab));
    assert_eq!(app.line.text(), "load checkpoint");
    app.on_key(key(KeyCode::Tab));
    assert_eq!(app.line.text(), "load data", "Tab cycles the candidates");
    app.on_key(key(KeyCode::Esc));
    assert_eq!((app.mode, app.line.text()), (Mode::Normal, ""));
    type_line(&mut app, "seed 5");
    type_line(&mut app, "level GoToLocal");
    assert!(app.wait_idle(Duration::from_secs(30)));
    assert_eq!(app.view.seed, 5);
    assert_eq!(app.view.level, "GoToLocal");
    app.on_key(key(KeyCode::Char(':')));
    app.on_key(key(KeyCode::Up));
    assert_eq!(app.line.text(), "level GoToLocal");
    app.on_key(key(KeyCode::Up));
    assert_eq!(app.line.text(), "seed 5");
    app.on_key(key(KeyCode::Down));
    app.on_key(key(KeyCode::Down));
    assert_eq!(app.line.text(), "");
    for c in "seed 9x".chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Backspace));
    app.on_key(key(KeyCode::Enter));
    assert!(app.wait_idle(Duration::from_secs(30)));
    assert_eq!(app.view.seed, 9);
    // Shortcut keys go through the same commands; an error lands in the log.
    app.on_key(key(KeyCode::Char('s')));
    assert!(app.wait_idle(Duration::from_secs(30)));
    let last = app.outcomes.last().unwrap();
    assert_eq!(last.command, "step 1");
    assert!(!last.is_ok());
    let screen = render(&app, 160, 50);
    assert!(screen.contains("no checkpoint loaded"), "{screen}");
    app.on_key(key(KeyCode::Char('?')));
    assert!(app.help);
    assert!(render(&app, 160, 50).contains("Help"));
    app.on_key(key(KeyCode::Char('x')));
    assert!(!app.help, "any key closes the help");
    app.on_key(key(KeyCode::Char('q')));
    assert!(app.quit);
}

fn tiny_checkpoint(dir: &Path) -> PathBuf {
    let mut c = lcsd::train::TrainConfig::babyai(lcsd::model::Method::Lcsd);
    c.max_iterations = Some(15);
    c.checkpoint_every = 1000;
    let out = dir.join("run");
    lcsd::train::train(
        &lcsd::train::TrainOptions {
            data: Path::new(env!("CARGO_MANIFEST_DIR")).join("../sample_data/gotoseq-100"),
            out: out.clone(),
            config: c,
            resume: false,
            overwrite: false,
        },
        &mut |_| {},
    )
    .unwrap();
    out.join("ckpt")
}

/// The same lines typed into the UI and run headless give the same outcomes.
#[test]
fn typed_commands_match_the_headless_run() {
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(dir.path());
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sample_data/gotoseq-100");
    let q = |p: &Path| lcsd::session::quote(&p.to_string_lossy());
    let script = [
        format!("load checkpoint {}", q(&ck)),
        format!("load data {}", q(&data)),
        "seed 11".to_string(),
        "instr \"go to the blue key\"".into(),
        "step 4".into(),
        "run".into(),
        "skills".into(),
        "codebook".into(),
        "recon".into(),
        "episode 1".into(),
        "frame +2".into(),
        "map".into(),
        "stpe".into(),
        "status".into(),
    ];
    let mut headless = Session::new();
    let want: Vec<_> = script
        .iter()
        .map(|l| headless.apply_line(l).to_json())
        .collect();
    let mut app = App::new(Session::new());
    for l in &script {
        type_line(&mut app, l);
    }
    assert!(app.wait_idle(Duration::from_secs(300)));
    let got: Vec<_> = app.outcomes.iter().map(|o| o.to_json()).collect();
    assert_eq!(got, want);
    // The keys for frequent commands are those command lines too.
    let mut headless_keys = Session::new();
    let mut app = App::new(Session::new());
    for l in &script[..4] {
        headless_keys.apply_line(l);
        type_line(&mut app, l);
    }
    for (k, line) in [
        ('s', "step"),
        ('S', "step 10"),
        ('x', "reset"),
        ('r', "run"),
        ('n', "episode next"),
        ('c', "codebook"),
        ('d', "recon"),
    ] {
        app.on_key(key(KeyCode::Char(k)));
        headless_keys.apply_line(line);
    }
    assert!(app.wait_idle(Duration::from_secs(300)));
    let want: Vec<_> = headless_keys
        .log()
        .map(|e| (e.command.clone(), e.ok, e.lines.clone()))
        .collect();
    let got: Vec<_> = app
        .view
        .log
        .iter()
        .map(|e| (e.command.clone(), e.ok, e.lines.clone()))
        .collect();
    assert_eq!(got, want);
    let screen = render(&app, 160, 50);
    assert!(screen.contains("episode 0"), "{screen}");
}

/// Issue 12 item 1: started where no sample data is found, the explorer says so in its own
/// window (the log), naming where it looked and how to load.
#[test]
fn startup_without_sample_data_says_where_it_looked_item1() {
    let nowhere = tempfile::tempdir().unwrap();
    let miss = lcsd::sample_data::locate_in(&[nowhere.path().join("sample_data")]).unwrap_err();
    let (pre, notes) = crate::cli::explore::sample_preload(&Err(miss));
    assert!(pre.is_empty());
    let mut session = Session::new();
    session.note("start-up", notes);
    let app = App::new(session);
    let screen = render(&app, 200, 50);
    assert!(screen.contains("no sample data found"), "{screen}");
    assert!(screen.contains("load checkpoint PATH"), "{screen}");
    // With the repository's sample found, the same start-up loads both.
    let found = lcsd::sample_data::locate_in(&[
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sample_data")
    ]);
    let (pre, notes) = crate::cli::explore::sample_preload(&found);
    assert_eq!(pre.len(), 2, "{pre:?}");
    assert!(notes.is_empty(), "{notes:?}");
}

/// The terminal event a user makes for a key of the table.
fn event_of(k: Key) -> KeyEvent {
    match k {
        Key::Char(c) if c.is_uppercase() => KeyEvent::new(KeyCode::Char(c), KeyModifiers::SHIFT),
        Key::Char(c) => key(KeyCode::Char(c)),
        Key::Ctrl(c) => KeyEvent::new(KeyCode::Char(c), KeyModifiers::CONTROL),
        Key::Left => key(KeyCode::Left),
        Key::Right => key(KeyCode::Right),
        Key::Home => key(KeyCode::Home),
        Key::End => key(KeyCode::End),
        Key::PageUp => key(KeyCode::PageUp),
        Key::PageDown => key(KeyCode::PageDown),
        Key::Enter => key(KeyCode::Enter),
        Key::Esc => key(KeyCode::Esc),
        Key::F(n) => key(KeyCode::F(n)),
    }
}

#[test]
fn every_key_of_the_table_works_and_is_in_the_help_item4() {
    let mut app = App::new(Session::new());
    let mut reference = Session::new();
    let mut n = 0;
    for b in keys::bindings(Front::Tui) {
        app.mode = Mode::Normal;
        app.line.clear();
        app.quit = false;
        app.help = false;
        app.playing = false;
        app.log_scroll = 5;
        let before = app.outcomes.len();
        assert_eq!(app.on_key(event_of(b.key)), Some(b.action), "{:?}", b.key);
        assert!(app.wait_idle(Duration::from_secs(30)));
        match b.action {
            Action::Line(line) => {
                assert_eq!(
                    app.outcomes.len(),
                    before + 1,
                    "{:?} runs one command",
                    b.key
                );
                let want = reference.apply_line(line);
                assert_eq!(app.outcomes[before].command, want.command, "{:?}", b.key);
            }
            Action::Edit(text) => {
                assert_eq!((app.mode, app.line.text()), (Mode::Command, text));
            }
            Action::Help => assert!(app.help),
            Action::Quit => assert!(app.quit),
            Action::ScrollBack => assert_eq!(app.log_scroll, 10),
            Action::ScrollForward => assert_eq!(app.log_scroll, 0),
            // Nothing runs to be cancelled; the handler reached it (checked above).
            Action::Cancel => {}
            Action::PlayPause => assert!(app.playing),
        }
        if !matches!(b.action, Action::Line(_)) {
            assert_eq!(app.outcomes.len(), before, "{:?} runs no command", b.key);
        }
        n += 1;
    }
    assert_eq!(
        n,
        keys::BINDINGS.len(),
        "every key of the table is the TUI's"
    );
    // The help overlay lists every key with what it does.
    app.mode = Mode::Normal;
    app.help = true;
    let screen = render(&app, 160, 50);
    for l in keys::help(Front::Tui) {
        // The keys, then at least one space, then what they do (the widest keys,
        // "q Ctrl+C Ctrl+Q", once ran into "quit").
        let keys = format!("  {} ", l.keys.join(" "));
        let found = screen.lines().any(|line| {
            line.find(&keys).is_some_and(|at| {
                let rest = &line[at + keys.len()..];
                rest.trim_start().starts_with(l.help)
            })
        });
        assert!(
            found,
            "{keys:?} then {:?} not in the help:\n{screen}",
            l.help
        );
    }
    for b in keys::BINDINGS {
        let listed = keys::help(Front::Tui)
            .into_iter()
            .find(|l| l.help == b.help && l.command == b.action.command())
            .map(|l| l.keys);
        assert!(
            listed.is_some_and(|k| k.contains(&b.key.label())),
            "{:?} is in the help",
            b.key
        );
    }
    // The footer's hints come from the table too.
    app.help = false;
    let screen = render(&app, 160, 50);
    assert!(screen.contains(" p/n  episode"), "{screen}");
}

fn click(app: &mut App, x: u16, y: u16) {
    app.on_mouse(MouseEvent {
        kind: MouseEventKind::Down(MouseButton::Left),
        column: x,
        row: y,
        modifiers: KeyModifiers::NONE,
    });
}

/// Issue 12's acceptance: a session typed into the TUI with keys and mouse clicks (load,
/// instruction, steps, a click on a codebook bar, a click on the timeline, the wheel on the
/// grid, recon) gives the same outcomes as its headless script, and the typed lines are kept
/// in the history file.
#[test]
fn a_session_of_keys_and_clicks_matches_the_headless_script_item3() {
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(dir.path());
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../sample_data/gotoseq-100");
    let q = |p: &Path| lcsd::session::quote(&p.to_string_lossy());
    let history = HistoryFile {
        path: dir.path().join("state/lcsd/history"),
    };
    let mut app = App::with_history(Session::new(), Some(history.clone()));
    app.screen = Rect::new(0, 0, 160, 48);
    let loads = [
        format!("load checkpoint {}", q(&ck)),
        format!("load data {}", q(&data)),
    ];
    for l in &loads {
        type_line(&mut app, l);
    }
    // `i` opens the command line on "instr "; the user types the text.
    app.on_key(key(KeyCode::Char('i')));
    for c in "\"go to the red ball\"".chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Enter));
    for _ in 0..3 {
        app.on_key(key(KeyCode::Char('s')));
    }
    app.on_key(key(KeyCode::Char('c')));
    assert!(app.wait_idle(Duration::from_secs(300)));
    // A click on the bar of the most used code, where the screen draws it.
    let counts = app.view.codebook.as_ref().unwrap().stats.counts.clone();
    let top = (0..counts.len()).max_by_key(|&i| counts[i]).unwrap();
    let a = layout(app.screen, &app);
    let bars = codebook_bars(a.rect(Panel::Codebook));
    let (slot, _, _) = bar_slots(bars.width, counts.len());
    click(
        &mut app,
        bars.x + (top * slot) as u16,
        bars.y + bars.height - 2,
    );
    assert!(app.wait_idle(Duration::from_secs(60)));
    // A click on the timeline's second step.
    let strip = skills_strip(layout(app.screen, &app).rect(Panel::Skills));
    let n = app.view.rollout_steps.len();
    assert_eq!(n, 3);
    let (scale, _, _) = timeline_cells(strip, n, app.view.frame_index);
    click(&mut app, strip.x + scale as u16, strip.y);
    assert!(app.wait_idle(Duration::from_secs(60)));
    assert_eq!(app.view.frame_index, 1);
    // The wheel over the grid moves a frame on; `d` decodes.
    let grid = layout(app.screen, &app).rect(Panel::Grid);
    app.on_mouse(MouseEvent {
        kind: MouseEventKind::ScrollDown,
        column: grid.x + 4,
        row: grid.y + 4,
        modifiers: KeyModifiers::NONE,
    });
    app.on_key(key(KeyCode::Char('d')));
    assert!(app.wait_idle(Duration::from_secs(300)));
    let script = [
        loads[0].clone(),
        loads[1].clone(),
        "instr \"go to the red ball\"".to_string(),
        "step".into(),
        "step".into(),
        "step".into(),
        "codebook".into(),
        format!("code {top}"),
        "frame 1".into(),
        "frame +1".into(),
        "recon".into(),
    ];
    let mut headless = Session::new();
    let want: Vec<_> = script
        .iter()
        .map(|l| headless.apply_line(l).to_json())
        .collect();
    let got: Vec<_> = app.outcomes.iter().map(|o| o.to_json()).collect();
    assert_eq!(got, want);
    assert!(
        app.outcomes.iter().all(|o| o.is_ok()),
        "{:?}",
        app.outcomes.iter().map(|o| o.text()).collect::<Vec<_>>()
    );
    assert_eq!(
        app.selected_code,
        Some(top as u32),
        "the clicked bar is selected"
    );
    assert_eq!(app.view.frame_index, 2);
    // The lines typed on the command line are kept; keys and clicks are not typed lines.
    let typed = [
        loads[0].clone(),
        loads[1].clone(),
        "instr \"go to the red ball\"".to_string(),
    ];
    assert_eq!(history.load().unwrap(), typed);
    // A new explorer recalls them with Up.
    let mut again = App::with_history(Session::new(), Some(history));
    again.on_key(key(KeyCode::Char(':')));
    again.on_key(key(KeyCode::Up));
    assert_eq!(again.line.text(), typed[2]);
}

#[test]
fn an_unreadable_history_is_a_warning_and_tab_lists_candidates_item3() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("history");
    std::fs::write(&path, b"seed 3\n\xff\xfe\n").unwrap();
    let mut app = App::with_history(Session::new(), Some(HistoryFile { path: path.clone() }));
    let screen = render(&app, 160, 48);
    assert!(
        screen.contains("warning") && screen.contains("history"),
        "{screen}"
    );
    assert!(app.line.history().is_empty());
    // Typing a line replaces the bad file with a good one.
    type_line(&mut app, "seed 4");
    assert!(app.wait_idle(Duration::from_secs(30)));
    assert_eq!(std::fs::read_to_string(&path).unwrap(), "seed 4\n");
    // Tab with several candidates lists them all above the command line.
    app.on_key(key(KeyCode::Char(':')));
    for c in "load ".chars() {
        app.on_key(key(KeyCode::Char(c)));
    }
    app.on_key(key(KeyCode::Tab));
    for (w, h) in [(80, 24), (160, 48)] {
        let screen = render(&app, w, h);
        assert!(screen.contains("Tab: 1 of 2 candidates"), "{screen}");
        assert!(
            screen.contains(" load checkpoint") && screen.contains(" load data"),
            "{screen}"
        );
    }
    app.on_key(key(KeyCode::Tab));
    assert!(render(&app, 80, 24).contains("Tab: 2 of 2 candidates"));
    // A history that cannot be saved (its path is a folder) says so on the command row.
    let mut app = App::with_history(
        Session::new(),
        Some(HistoryFile {
            path: dir.path().to_path_buf(),
        }),
    );
    type_line(&mut app, "seed 5");
    assert!(app.wait_idle(Duration::from_secs(30)));
    let screen = render(&app, 80, 24);
    assert!(screen.contains("saving the command history"), "{screen}");
}
