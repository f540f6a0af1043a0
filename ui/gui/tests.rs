//! GUI interaction tests without a display (egui_kittest: AccessKit node queries, clicks,
//! typing). Each test drives the app as a user would and checks that the session changed
//! exactly as the same command line applied with `Session::apply_line` changes it: the same
//! outcome text and the same view.

use super::app::backend::{Inline, Threaded};
use super::app::help::{self, Section};
use super::app::{egui_key, Backend, Event, LcsdApp};
use egui::accesskit::Role;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use lcsd::frontend::keys::{self, Action, Front, Key, Row};
use lcsd::session::{code_usage, Session, WorkerEvent};
use std::cell::RefCell;
use std::rc::Rc;
use std::time::{Duration, Instant};

pub(super) fn sample(p: &str) -> String {
    format!("{}/../../sample_data/{p}", env!("CARGO_MANIFEST_DIR"))
}

pub(super) fn preload() -> Vec<String> {
    vec![
        format!("load checkpoint {}", sample("ckpt-gotoseq")),
        format!("load data {}", sample("gotoseq-100")),
    ]
}

/// A session with the same lines applied, to compare against.
pub(super) fn reference(lines: &[String]) -> Session {
    let mut s = Session::new();
    for l in lines {
        assert!(s.apply_line(l).is_ok(), "{l}");
    }
    s
}

pub(super) fn harness_with(app: LcsdApp, size: egui::Vec2) -> Harness<'static, LcsdApp> {
    Harness::builder()
        .with_size(size)
        .build_ui_state(|ui, app: &mut LcsdApp| app.ui(ui), app)
}

/// The app on an inline session (deterministic: one job per frame) with `pre` queued, in a
/// window of `size`.
pub(super) fn harness_sized(pre: &[String], size: egui::Vec2) -> Harness<'static, LcsdApp> {
    let mut app = LcsdApp::new(Box::new(Inline::new(Session::new())));
    for l in pre {
        app.submit(l);
    }
    let mut h = harness_with(app, size);
    settle(&mut h);
    h
}

/// As [`harness_sized`], in the desktop window's default size.
pub(super) fn harness(pre: &[String]) -> Harness<'static, LcsdApp> {
    harness_sized(pre, egui::vec2(1400.0, 900.0))
}

/// Steps frames until nothing is queued or running (at most 30 s).
pub(super) fn settle(h: &mut Harness<'static, LcsdApp>) {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        h.step();
        if !h.state().busy() && h.state().running.is_none() {
            break;
        }
        assert!(Instant::now() < until, "the session did not become idle");
        std::thread::sleep(Duration::from_millis(2));
    }
    h.step();
}

/// Clicks the button labelled `label` as a user would: at its centre.
pub(super) fn click(h: &mut Harness<'static, LcsdApp>, label: &str) {
    h.get_by_role_and_label(Role::Button, label).click();
    h.step();
}

/// The last outcome equals `apply_line(line)` on `reference`, and so do the views.
pub(super) fn assert_same(h: &Harness<'static, LcsdApp>, reference: &mut Session, line: &str) {
    let want = reference.apply_line(line);
    let got = h.state().outcomes.last().expect("an outcome");
    assert_eq!(got.text(), want.text(), "outcome of {line:?}");
    assert_eq!(got.command, want.command);
    let a = serde_json::to_value(&h.state().view).unwrap();
    let b = serde_json::to_value(reference.view()).unwrap();
    assert_eq!(a, b, "the view after {line:?}");
}

#[test]
fn the_panels_show_the_loaded_session() {
    let h = harness(&preload());
    assert_eq!(h.state().outcomes.len(), 2);
    assert!(h.state().outcomes.iter().all(|o| o.is_ok()));
    for label in [
        "Mission",
        "Instruction",
        "Command",
        "Codebook usage",
        "Skill timeline (rollout)",
        "Reconstruction",
        "Skill-word map",
    ] {
        h.get_by_label(label);
    }
    for (button, _) in keys::buttons(Row::Commands).chain(keys::buttons(Row::Frames)) {
        h.get_by_role_and_label(Role::Button, button.label);
    }
    // The mission is shown as typed by the level.
    let mission = h.state().view.mission.clone();
    h.get_by_label(&mission);
    h.check_accessibility();
}

#[test]
fn step_and_reset_buttons_apply_the_same_commands() {
    let pre = preload();
    let mut r = reference(&pre);
    let mut h = harness(&pre);
    click(&mut h, "Step");
    settle(&mut h);
    assert_same(&h, &mut r, "step");
    assert_eq!(h.state().view.rollout_steps.len(), 1);
    click(&mut h, "Step 10");
    settle(&mut h);
    assert_same(&h, &mut r, "step 10");
    assert_eq!(h.state().view.rollout_steps.len(), 11);
    click(&mut h, "Reset");
    settle(&mut h);
    assert_same(&h, &mut r, "reset");
    assert!(h.state().view.rollout_steps.is_empty());
}

#[test]
fn run_and_next_episode_buttons() {
    let pre = preload();
    let mut r = reference(&pre);
    let mut h = harness(&pre);
    click(&mut h, "Run");
    settle(&mut h);
    assert_same(&h, &mut r, "run");
    assert!(h.state().view.rollout_outcome.is_some());
    click(&mut h, "Next episode");
    settle(&mut h);
    assert_same(&h, &mut r, "episode next");
    assert_eq!(h.state().view.episode.as_ref().map(|e| e.index), Some(0));
    h.get_by_label("Skill timeline (dataset episode)");
}

#[test]
fn typing_into_the_command_line_runs_any_command() {
    let pre = preload();
    let mut r = reference(&pre);
    let mut h = harness(&pre);
    for line in ["step 3", "sampler ddim 5", "jump 3", "frame 1", "codebook"] {
        let input = h.get_by_label("Command");
        input.focus();
        input.type_text(line);
        h.step();
        assert_eq!(h.state().command.text(), line);
        h.key_press(egui::Key::Enter);
        settle(&mut h);
        assert_same(&h, &mut r, line);
        assert!(h.state().command.text().is_empty(), "the line is cleared");
    }
    // An unknown command is an error in the log, and the session stays usable.
    let bad = &h.state().outcomes[h.state().outcomes.len() - 3];
    assert!(
        !bad.is_ok() && bad.text().contains("jump"),
        "{}",
        bad.text()
    );
    assert_eq!(h.state().view.frame_index, 1);
    // Up recalls the previous line.
    let input = h.get_by_label("Command");
    input.focus();
    h.step();
    h.key_press(egui::Key::ArrowUp);
    h.step();
    assert_eq!(h.state().command.text(), "codebook");
}

#[test]
fn typing_an_instruction_conditions_the_policy_on_it() {
    let pre = preload();
    let mut r = reference(&pre);
    let mut h = harness(&pre);
    let text = "go to the red ball then open a door";
    let input = h.get_by_label("Instruction");
    input.focus();
    input.type_text(text);
    h.step();
    h.key_press(egui::Key::Enter);
    settle(&mut h);
    assert_same(&h, &mut r, &format!("instr \"{text}\""));
    assert_eq!(h.state().view.instruction.as_deref(), Some(text));
    h.get_by_label(&format!("conditioned on: {text}"));
    // Stepping now uses it, as the same lines do headless.
    click(&mut h, "Step");
    settle(&mut h);
    assert_same(&h, &mut r, "step");
    // Clearing the box and pressing Use goes back to the mission.
    h.get_by_label("Instruction").focus();
    h.step();
    h.key_press_modifiers(egui::Modifiers::COMMAND, egui::Key::A);
    h.key_press(egui::Key::Backspace);
    h.step();
    click(&mut h, "Use");
    settle(&mut h);
    assert_same(&h, &mut r, "instr");
}

#[test]
fn clicking_a_code_lists_its_instructions_and_steps() {
    let pre = preload();
    let r = reference(&pre);
    // Tall enough for the code's whole panel.
    let mut h = harness_sized(&pre, egui::vec2(1400.0, 1600.0));
    click(&mut h, "Count codes (codebook)");
    settle(&mut h);
    let counts = h
        .state()
        .view
        .codebook
        .as_ref()
        .unwrap()
        .stats
        .counts
        .clone();
    // The most used code, clicked in the list of codes.
    let top = (0..counts.len()).max_by_key(|&k| counts[k]).unwrap() as u32;
    click(&mut h, &format!("z{top}"));
    settle(&mut h);
    let skills = r.dataset_skill_ids(&mut |_| true).unwrap();
    let want = code_usage(r.dataset().unwrap(), &skills, top);
    let got = h
        .state()
        .code_usage
        .clone()
        .expect("an answer")
        .expect("usage");
    assert_eq!(got, want);
    assert!(want.steps > 0 && !want.instructions.is_empty());
    assert_eq!(
        want.steps, counts[top as usize],
        "the same counts as `codebook`"
    );
    h.get_by_label(&format!("Code z{top}"));
    h.get_by_label(&want.instructions[0].0);
    // A step run opens its episode at that step.
    let run = want.runs[0];
    click(
        &mut h,
        &format!(
            "ep {} · {}..{}",
            run.episode,
            run.start,
            run.start + run.len
        ),
    );
    settle(&mut h);
    let v = &h.state().view;
    assert_eq!(v.episode.as_ref().map(|e| e.index), Some(run.episode));
    assert_eq!(v.frame_index, run.start);
    assert_eq!(v.frame_skill, Some(top));

    // Another code, clicked on its bar in the chart.
    let other = (0..counts.len() as u32)
        .filter(|&k| k != top && counts[k as usize] > 0)
        .max_by_key(|&k| counts[k as usize])
        .unwrap();
    let rect = h
        .state()
        .bar_rects
        .iter()
        .find(|(k, _)| *k == other)
        .unwrap()
        .1;
    let p = rect.center();
    h.hover_at(p);
    h.step();
    h.event(egui::Event::PointerButton {
        pos: p,
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: Default::default(),
    });
    h.event(egui::Event::PointerButton {
        pos: p,
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: Default::default(),
    });
    settle(&mut h);
    assert_eq!(h.state().selected_code, Some(other));
    let got = h.state().code_usage.clone().unwrap().unwrap();
    assert_eq!(got, code_usage(r.dataset().unwrap(), &skills, other));
}

#[test]
fn scrubbers_move_over_frames_and_episodes() {
    let pre = preload();
    let mut r = reference(&pre);
    let mut h = harness(&pre);
    click(&mut h, "Step 10");
    settle(&mut h);
    assert_same(&h, &mut r, "step 10");
    h.get_by_role_and_label(Role::Slider, "frame")
        .set_value_accesskit(4.0);
    settle(&mut h);
    assert_same(&h, &mut r, "frame 4");
    h.get_by_role_and_label(Role::Slider, "dataset episode")
        .set_value_accesskit(7.0);
    settle(&mut h);
    assert_same(&h, &mut r, "episode 7");
    h.get_by_role_and_label(Role::Slider, "frame")
        .set_value_accesskit(3.0);
    settle(&mut h);
    assert_same(&h, &mut r, "frame 3");
    click(&mut h, ">|");
    settle(&mut h);
    assert_same(&h, &mut r, "frame last");
}

#[test]
fn the_heatmap_shows_values_on_hover() {
    let pre = preload();
    let mut r = reference(&pre);
    // Tall enough for the whole right column.
    let mut h = harness_sized(&pre, egui::vec2(1400.0, 1800.0));
    click(&mut h, "Build the map (map)");
    settle(&mut h);
    assert_same(&h, &mut r, "map");
    let m = h.state().view.map.as_ref().unwrap().map.clone();
    assert!(!m.words.is_empty());
    // Hover a cell of the busiest code's row: its values show in a tooltip.
    let k = (0..m.num_codes)
        .max_by_key(|&k| m.counts[k].iter().sum::<u64>())
        .unwrap();
    let j = (0..m.words.len().min(40))
        .max_by_key(|&j| m.counts[k][j])
        .unwrap();
    let want = format!("z{k} × \"{}\"\ncount {}", m.words[j], m.counts[k][j]);
    let (origin, cell) = h
        .state()
        .heat
        .as_ref()
        .map(|l| (l.origin, l.cell))
        .expect("the heatmap is drawn");
    let p = origin + egui::vec2((j as f32 + 0.5) * cell.x, (k as f32 + 0.5) * cell.y);
    h.hover_at(p);
    for _ in 0..8 {
        h.step();
    }
    assert!(
        h.query_all_by_label_contains(&want).next().is_some(),
        "no tooltip with {want:?}"
    );
    // Clicking a row selects its code.
    h.event(egui::Event::PointerButton {
        pos: p,
        button: egui::PointerButton::Primary,
        pressed: true,
        modifiers: Default::default(),
    });
    h.event(egui::Event::PointerButton {
        pos: p,
        button: egui::PointerButton::Primary,
        pressed: false,
        modifiers: Default::default(),
    });
    settle(&mut h);
    assert_eq!(h.state().selected_code, Some(k as u32));
}

#[test]
fn quit_closes_the_window() {
    let mut h = harness(&[]);
    let input = h.get_by_label("Command");
    input.focus();
    input.type_text("quit");
    h.step();
    h.key_press(egui::Key::Enter);
    settle(&mut h);
    assert!(h.state().quit_requested());
}

#[test]
fn a_threaded_session_keeps_the_window_responsive() {
    let pre = preload();
    let mut r = reference(&pre);
    let mut app = LcsdApp::new(Box::new(Threaded::spawn(Session::new(), || {})));
    for l in &pre {
        app.submit(l);
    }
    app.submit("run");
    let mut h = harness_with(app, egui::vec2(1400.0, 900.0));
    let t0 = Instant::now();
    let mut frames = 0;
    let mut saw_running = false;
    while h.state().busy() || h.state().running.is_some() {
        let f = Instant::now();
        h.step();
        frames += 1;
        // A frame never waits for the session.
        assert!(
            f.elapsed() < Duration::from_secs(2),
            "a frame took {:?}",
            f.elapsed()
        );
        saw_running |= h.state().running.is_some();
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the session did not finish"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    settle(&mut h);
    assert!(frames > 1 && saw_running);
    assert_eq!(h.state().outcomes.len(), 3);
    assert_same(&h, &mut r, "run");
}

/// What a [`Recorder`] was asked to do.
#[derive(Default)]
struct Record {
    lines: Vec<String>,
    cancels: usize,
}

/// A backend that only records what the app submits (no session runs).
struct Recorder {
    record: Rc<RefCell<Record>>,
    ready: Option<Box<lcsd::session::SessionView>>,
}

impl Backend for Recorder {
    fn submit(&mut self, line: String) {
        self.record.borrow_mut().lines.push(line);
    }
    fn poll(&mut self) -> Vec<Event> {
        self.ready
            .take()
            .map(|v| Event::Session(WorkerEvent::Ready(v)))
            .into_iter()
            .collect()
    }
    fn cancel(&mut self) {
        self.record.borrow_mut().cancels += 1;
    }
    fn pending(&self) -> usize {
        0
    }
}

#[test]
fn every_key_of_the_table_works_in_the_gui_and_its_help_item4() {
    let record = Rc::new(RefCell::new(Record::default()));
    let backend = Recorder {
        record: record.clone(),
        ready: Some(Box::new(Session::new().view())),
    };
    let mut h = harness_with(LcsdApp::new(Box::new(backend)), egui::vec2(1400.0, 900.0));
    h.step();
    assert_eq!(egui_key(Key::Char('S')), Some((egui::Key::S, true)));
    assert_eq!(egui_key(Key::Left), Some((egui::Key::ArrowLeft, false)));
    let mut n = 0;
    for b in keys::bindings(Front::Gui) {
        let (key, shift) = egui_key(b.key).expect("egui names every GUI key");
        let mods = if shift {
            egui::Modifiers::SHIFT
        } else {
            egui::Modifiers::NONE
        };
        let (lines, cancels) = (record.borrow().lines.len(), record.borrow().cancels);
        h.key_press_modifiers(mods, key);
        h.step();
        let r = record.borrow();
        match b.action {
            Action::Line(line) => {
                assert_eq!(r.lines[lines..], [line.to_string()], "{:?}", b.key);
                assert_eq!(r.cancels, cancels);
            }
            Action::Cancel => {
                assert_eq!(
                    (r.lines.len(), r.cancels),
                    (lines, cancels + 1),
                    "{:?}",
                    b.key
                );
            }
            Action::Edit(text) => {
                assert_eq!(h.state().command.text(), text, "{:?}", b.key);
                assert_eq!(r.lines.len(), lines, "{:?} runs no command", b.key);
            }
            // On a view of one frame playing stops at once, sending nothing (see
            // `space_plays_and_pauses_the_frames_item12emb`).
            Action::PlayPause => assert_eq!(r.lines.len(), lines, "{:?}", b.key),
            other => panic!("{:?}: the GUI has no {other:?} key", b.key),
        }
        n += 1;
    }
    assert!(n >= 10, "the GUI's keys: {n}");
    // Shift with a letter the table binds only lower-case does what the letter does.
    h.key_press_modifiers(egui::Modifiers::SHIFT, egui::Key::R);
    h.step();
    assert_eq!(
        record.borrow().lines.last().map(String::as_str),
        Some("run")
    );
    // Every button of the table submits its command.
    for (button, b) in keys::buttons(Row::Commands).chain(keys::buttons(Row::Frames)) {
        click(&mut h, button.label);
        assert_eq!(
            record.borrow().lines.last().map(String::as_str),
            Some(b.action.command()),
            "{}",
            button.label
        );
    }
    // The help window lists every GUI key with what it does, and the TUI's keys apart.
    click(&mut h, "Help");
    // A new window is laid out unseen in its first frame.
    h.step();
    h.step();
    let rows = help::rows();
    for l in keys::help(Front::Gui) {
        let r = rows
            .iter()
            .find(|r| r.section == Section::Keys && r.keys == l.keys.join("  "))
            .unwrap_or_else(|| panic!("no help row for {:?}", l.keys));
        assert_eq!((r.command.as_str(), r.help.as_str()), (l.command, l.help));
        assert!(row_drawn(&h, r), "{r:?} is not drawn as one row");
    }
    assert!(
        rows.iter()
            .any(|r| r.section == Section::TerminalOnly && r.command == "map"),
        "m is the TUI's"
    );
    assert!(!rows
        .iter()
        .any(|r| r.section == Section::Keys && r.command == "map"));
}

/// Whether the help window draws `r` as one row of its grid: the key, command and help cells
/// as separate labels on one line, left to right.
pub(super) fn row_drawn(h: &Harness<'static, LcsdApp>, r: &help::HelpRow) -> bool {
    let ys =
        |text: &str| -> Vec<egui::Rect> { h.query_all_by_label(text).map(|n| n.rect()).collect() };
    let keys = ys(&r.keys);
    let helps = ys(&r.help);
    let commands = if r.command.is_empty() {
        Vec::new()
    } else {
        ys(&r.command)
    };
    keys.iter().any(|k| {
        helps.iter().any(|t| {
            let same = |a: &egui::Rect, b: &egui::Rect| (a.center().y - b.center().y).abs() < 2.0;
            let row = same(k, t) && k.max.x < t.min.x;
            row && (r.command.is_empty()
                || commands
                    .iter()
                    .any(|c| same(k, c) && k.max.x < c.min.x && c.max.x < t.min.x))
        })
    })
}

#[test]
fn a_threaded_session_answers_code_commands_between_commands_item4() {
    let pre = preload();
    let r = reference(&pre);
    let skills = r.dataset_skill_ids(&mut |_| true).unwrap();
    let mut b = Threaded::spawn(Session::new(), || {});
    for l in &pre {
        b.submit(l.clone());
    }
    // Each `code N`'s report, and whether the skills were computed for it (progress seen).
    let ask = |b: &mut Threaded, code: u32| {
        b.submit(format!("code {code}"));
        let until = Instant::now() + Duration::from_secs(120);
        let mut computed = false;
        loop {
            for e in b.poll() {
                match e {
                    Event::Session(WorkerEvent::Progress(p)) => {
                        computed |= p.task.starts_with("skills of");
                    }
                    Event::Session(WorkerEvent::Finished { outcome, view, .. })
                        if outcome.command == format!("code {code}") =>
                    {
                        assert!(outcome.is_ok(), "{}", outcome.text());
                        return (view.code.expect("a code report"), computed);
                    }
                    _ => {}
                }
            }
            assert!(Instant::now() < until, "no answer");
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    let (u, computed) = ask(&mut b, 3);
    assert_eq!(u, code_usage(r.dataset().unwrap(), &skills, 3));
    assert!(computed, "the first question computes the skills");
    assert_eq!(b.pending(), 0);
    let (u, computed) = ask(&mut b, 4);
    assert_eq!(u, code_usage(r.dataset().unwrap(), &skills, 4));
    assert!(!computed, "the next one reuses them");
    // After a `load`, they are computed again.
    b.submit(pre[1].clone());
    let (u, computed) = ask(&mut b, 4);
    assert_eq!(u, code_usage(r.dataset().unwrap(), &skills, 4));
    assert!(computed, "a load drops the skills");
}
