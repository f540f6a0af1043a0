//! GUI tests of issue 12: the help grid, the heatmap's labels, colour bar and exports, fields that
//! follow a running rollout, and the linked views (a code's steps, a word's codes, the legend,
//! spaced numbers, playing the frames).

use super::app::heatmap::strongest_codes;
use super::app::help::{self, Section};
use super::app::{absolute_path, Backend, Event, LcsdApp};
use super::tests::{
    click, harness, harness_sized, harness_with, preload, reference, row_drawn, settle,
};
use egui::accesskit::Role;
use egui::Rect;
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use lcsd::eval::MapNorm;
use lcsd::frontend::keys::{self, Applies, Front};
use lcsd::report::Heatmap;
use lcsd::session::{Progress, WorkerEvent, COMMANDS};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

fn overlap(a: &Rect, b: &Rect) -> bool {
    a.intersect(*b).is_positive()
}

fn press(h: &Harness<'static, LcsdApp>, p: egui::Pos2) {
    for pressed in [true, false] {
        h.event(egui::Event::PointerButton {
            pos: p,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers: Default::default(),
        });
    }
}

#[test]
fn the_help_is_a_grid_of_every_key_and_command_item8() {
    let mut h = harness(&[]);
    click(&mut h, "Help");
    h.step();
    h.step();
    let rows = help::rows();
    // Every entry of the shared key table is in the help, in its section, with its command and
    // what it does.
    for b in keys::BINDINGS {
        let section = if b.applies.to(Front::Gui) {
            Section::Keys
        } else {
            assert_eq!(b.applies, Applies::Tui);
            Section::TerminalOnly
        };
        let label = b.key.label();
        let r = rows
            .iter()
            .find(|r| r.section == section && r.keys.split("  ").any(|k| k == label))
            .unwrap_or_else(|| panic!("{label} is not in the help's {section:?}"));
        assert_eq!(r.command, b.action.command(), "{label}");
        assert_eq!(r.help, b.help, "{label}");
    }
    // Each row is drawn as cells of a grid (not text reflowed into one label).
    for r in &rows {
        assert!(row_drawn(&h, r), "{r:?} is not drawn as one row");
    }
    for s in Section::ALL {
        h.get_by_label(s.title());
    }
    // And every command form of the session's table, usage beside summary.
    for c in COMMANDS {
        for f in c.forms {
            let usage: Vec<Rect> = h.query_all_by_label(f.usage).map(|n| n.rect()).collect();
            let summary: Vec<Rect> = h.query_all_by_label(f.summary).map(|n| n.rect()).collect();
            assert!(
                usage.iter().any(|u| summary
                    .iter()
                    .any(|s| (u.center().y - s.center().y).abs() < 2.0 && u.max.x < s.min.x)),
                "{} | {} is not one row",
                f.usage,
                f.summary
            );
        }
    }
}

#[test]
fn heatmap_labels_fit_and_a_colour_bar_shows_the_scale_item8() {
    let mut h = harness_sized(&preload(), egui::vec2(1400.0, 2000.0));
    click(&mut h, "Build the map (map)");
    settle(&mut h);
    // A word far longer than any of the sample's.
    let long = "disproportionately-long-instruction-word";
    h.state_mut().view.map.as_mut().unwrap().map.words[1] = long.into();
    for _ in 0..3 {
        h.step();
    }
    let l = h.state().heat.clone().expect("the heatmap is drawn");
    assert!(l.words.len() >= 2);
    let (_, r) = l.words.iter().find(|(w, _)| w == long).expect("shown");
    assert!(r.height() > 150.0, "the long word is drawn whole: {r:?}");
    for (i, (w, r)) in l.words.iter().enumerate() {
        assert!(
            l.area.contains_rect(*r),
            "{w:?} at {r:?} is clipped by {:?}",
            l.area
        );
        assert!(r.max.y <= l.origin.y, "{w:?} runs into the cells");
        if let Some((v, s)) = l.words.get(i + 1) {
            assert!(!overlap(r, s), "{w:?} and {v:?} overlap");
        }
    }
    // The colour bar: right of the cells, its ticks right of it, from 0 to the largest value.
    let cells_right = l.origin.x + l.cell.x * l.words.len() as f32;
    assert!(l.bar.min.x > cells_right && l.area.contains_rect(l.bar));
    let m = h.state().view.map.as_ref().unwrap().map.clone();
    let top = |norm: MapNorm| {
        let hm = Heatmap::of_map(String::new(), &m, norm);
        hm.values.iter().flatten().copied().fold(f64::MIN, f64::max)
    };
    assert_eq!(l.ticks.first().map(|t| t.0.as_str()), Some("0.00"));
    assert_eq!(
        l.ticks.last().unwrap().0,
        format!("{:.2}", top(MapNorm::PerCode))
    );
    for (t, r) in &l.ticks {
        assert!(r.min.x > l.bar.max.x && r.center().y >= l.bar.min.y - 1.0);
        assert!(
            h.query_all_by_label(t).next().is_some(),
            "tick {t} is not drawn"
        );
    }
    // In counts, the scale is the counts.
    h.get_by_role_and_label(Role::Button, "counts").click();
    for _ in 0..3 {
        h.step();
    }
    let l = h.state().heat.clone().unwrap();
    let max = top(MapNorm::Raw).round() as i64;
    assert_eq!(l.ticks.last().unwrap().0, max.to_string());
    let caption = h
        .get_by_label(&format!("colour: count, 0 (dark) to {max} (yellow)"))
        .rect();
    // What follows the map is laid out below it, not over its cells.
    assert!(
        caption.min.y >= l.area.max.y - 0.5,
        "the caption at {caption:?} overlaps the map {:?}",
        l.area
    );
}

#[test]
fn exports_default_to_absolute_paths_and_report_them_item8() {
    let cwd = std::env::current_dir().unwrap();
    assert_eq!(
        absolute_path("figs/x.png"),
        cwd.join("figs/x.png").display().to_string()
    );
    let mut h = harness_sized(&preload(), egui::vec2(1400.0, 2000.0));
    let want = cwd.join("heatmap.png").display().to_string();
    assert_eq!(h.state().export_path, want);
    assert_eq!(
        h.state().codebook_export_path,
        cwd.join("codebook.png").display().to_string()
    );
    click(&mut h, "Build the map (map)");
    settle(&mut h);
    click(&mut h, "Count codes (codebook)");
    settle(&mut h);
    // The boxes show their whole paths.
    let boxes: Vec<String> = h
        .query_all_by_role(Role::TextInput)
        .filter_map(|n| n.value())
        .collect();
    assert!(boxes.contains(&want), "{boxes:?}");
    assert!(boxes.contains(&h.state().codebook_export_path), "{boxes:?}");
    let dir = std::env::temp_dir().join(format!("lcsd-gui-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let heat = dir.join("map.png").display().to_string();
    let bars = dir.join("codes.png").display().to_string();
    h.state_mut().export_path = heat.clone();
    h.state_mut().codebook_export_path = bars.clone();
    h.step();
    click(&mut h, "Export heatmap PNG");
    settle(&mut h);
    let o = h.state().outcomes.last().unwrap().clone();
    assert!(o.is_ok() && o.text().contains(&heat), "{}", o.text());
    click(&mut h, "Export codebook PNG");
    settle(&mut h);
    let o = h.state().outcomes.last().unwrap().clone();
    assert!(o.is_ok() && o.text().contains(&bars), "{}", o.text());
    assert!(std::fs::metadata(&heat).unwrap().len() > 0);
    assert!(std::fs::metadata(&bars).unwrap().len() > 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A backend that reports what a test scripts and runs nothing.
struct Scripted {
    events: Rc<RefCell<VecDeque<Event>>>,
}

impl Backend for Scripted {
    fn submit(&mut self, _: String) {}
    fn poll(&mut self) -> Vec<Event> {
        self.events.borrow_mut().drain(..).collect()
    }
    fn cancel(&mut self) {}
    fn pending(&self) -> usize {
        0
    }
}

fn has_label(h: &Harness<'static, LcsdApp>, text: &str) -> bool {
    h.query_all_by_label_contains(text).next().is_some()
}

#[test]
fn frame_fields_follow_a_running_rollout_item6() {
    let pre = preload();
    let mut s = reference(&pre);
    let events = Rc::new(RefCell::new(VecDeque::new()));
    events
        .borrow_mut()
        .push_back(Event::Session(WorkerEvent::Ready(Box::new(s.view()))));
    let app = LcsdApp::new(Box::new(Scripted {
        events: events.clone(),
    }));
    let mut h = harness_with(app, egui::vec2(1400.0, 900.0));
    h.step();
    assert!(has_label(&h, "frame 0, the start (no steps yet)"));
    assert!(!has_label(&h, "frame 0 of 0"));
    // A run streams its grid: the fields follow it, not the view from before it.
    let mut live = s.view().frame.unwrap();
    live.step_count = 7;
    events.borrow_mut().extend([
        Event::Session(WorkerEvent::Started { line: "run".into() }),
        Event::Session(WorkerEvent::Progress(Progress {
            task: "stepping".into(),
            done: 7,
            total: 64,
            frame: Some(live),
        })),
    ]);
    h.step();
    h.step();
    assert!(has_label(&h, "step 7 (running)"));
    assert!(has_label(&h, "running · step 7 of at most"));
    assert!(
        has_label(&h, "running: step 7"),
        "the timeline shows the steps so far"
    );
    assert!(!has_label(&h, "frame 0"));
    // When it ends, the view's frames.
    let outcome = s.apply_line("step 7");
    events
        .borrow_mut()
        .push_back(Event::Session(WorkerEvent::Finished {
            line: "step 7".into(),
            outcome,
            view: Box::new(s.view()),
        }));
    h.step();
    h.step();
    assert!(has_label(&h, "frame 7 of 7"));
    assert!(!has_label(&h, "(running)"));
}

#[test]
fn play_advances_the_frames_and_pause_stops_item5() {
    let mut h = harness(&preload());
    click(&mut h, "Step 10");
    settle(&mut h);
    click(&mut h, "|<");
    settle(&mut h);
    assert_eq!(h.state().view.frame_index, 0);
    click(&mut h, "Play");
    assert!(h.state().playing);
    // 4 frames a second, a harness step is a quarter of a second.
    for _ in 0..4 {
        h.step();
    }
    let f = h.state().view.frame_index;
    assert!(f >= 2, "playing advanced only to frame {f}");
    click(&mut h, "Pause");
    settle(&mut h);
    let f = h.state().view.frame_index;
    for _ in 0..12 {
        h.step();
    }
    assert_eq!(h.state().view.frame_index, f, "pause stops");
    assert!(!h.state().playing);
    // Faster, it plays to the last frame and stops there.
    h.state_mut().play_fps = 30.0;
    click(&mut h, "Play");
    for _ in 0..200 {
        h.step();
        if !h.state().playing {
            break;
        }
    }
    assert!(!h.state().playing);
    assert_eq!(h.state().view.frame_index, 10);
}

#[test]
fn the_legend_selects_a_code_and_timeline_numbers_never_touch_item5() {
    let mut h = harness_sized(&preload(), egui::vec2(1400.0, 1600.0));
    click(&mut h, "Run");
    settle(&mut h);
    let skills: Vec<u32> = h
        .state()
        .view
        .rollout_steps
        .iter()
        .filter_map(|s| s.skill)
        .collect();
    assert!(skills.len() > 10);
    let mut codes = skills.clone();
    codes.sort();
    codes.dedup();
    // The legend: every code of the rollout with its steps.
    for &k in &codes {
        let n = skills.iter().filter(|&&s| s == k).count();
        h.get_by_label(&format!("z{k} · {n}"));
    }
    // Numbers and run labels are spaced apart.
    let labels = h.state().timeline_labels.clone();
    assert!(labels.iter().any(|(t, _)| t == "0"));
    assert!(labels
        .iter()
        .any(|(t, _)| t == "10" || t == "20" || t == "50"));
    for (i, (a, ra)) in labels.iter().enumerate() {
        for (b, rb) in &labels[i + 1..] {
            assert!(!overlap(ra, rb), "{a:?} {ra:?} and {b:?} {rb:?} touch");
        }
    }
    // Clicking a legend entry selects the code (as a bar does) and lights it everywhere.
    let k = codes[codes.len() / 2];
    let n = skills.iter().filter(|&&s| s == k).count();
    click(&mut h, &format!("z{k} · {n}"));
    settle(&mut h);
    assert_eq!(h.state().selected_code, Some(k));
    assert_eq!(h.state().highlighted_codes(), vec![k]);
    // Its cells on the grid: where the agent was at the steps it was in force, as `frame N`
    // shows them headless.
    let mut r = reference(&[preload(), vec!["run".to_string()]].concat());
    let mut want = Vec::new();
    for (i, s) in skills.iter().enumerate() {
        if *s == k {
            assert!(r.apply_line(&format!("frame {i}")).is_ok());
            let a = r.view().frame.unwrap().agent;
            if !want.contains(&a) {
                want.push(a);
            }
        }
    }
    assert!(!want.is_empty());
    assert_eq!(h.state().lit_cells(), want);
    // In a dataset episode too.
    click(&mut h, "Next episode");
    settle(&mut h);
    let e = h.state().view.episode.clone().unwrap();
    let ks = e.skills.clone().unwrap();
    let k = ks[0];
    h.state_mut().selected_code = Some(k);
    assert!(r.apply_line("episode 0").is_ok());
    let mut want = Vec::new();
    for (i, s) in ks.iter().enumerate() {
        if *s == k {
            assert!(r.apply_line(&format!("frame {i}")).is_ok());
            let a = r.view().frame.unwrap().agent;
            if !want.contains(&a) {
                want.push(a);
            }
        }
    }
    assert_eq!(h.state().lit_cells(), want);
}

#[test]
fn clicking_a_word_selects_the_codes_where_it_is_strongest_item4() {
    let mut h = harness_sized(&preload(), egui::vec2(1400.0, 2000.0));
    click(&mut h, "Build the map (map)");
    settle(&mut h);
    let m = h.state().view.map.as_ref().unwrap().map.clone();
    let l = h.state().heat.clone().unwrap();
    let j = 2;
    let (word, rect) = l.words[j].clone();
    assert_eq!(word, m.words[j]);
    h.hover_at(rect.center());
    h.step();
    press(&h, rect.center());
    settle(&mut h);
    // Independently: P(code | word) over the codes, the best and those within half of it.
    let col: Vec<f64> = (0..m.num_codes).map(|k| m.counts[k][j] as f64).collect();
    let sum: f64 = col.iter().sum();
    let best = col.iter().copied().fold(0.0, f64::max) / sum;
    let want = strongest_codes(&m, j);
    assert!(!want.is_empty() && want.len() <= 3);
    assert_eq!(col[want[0] as usize] / sum, best);
    for k in 0..m.num_codes as u32 {
        let p = col[k as usize] / sum;
        if want.contains(&k) {
            assert!(p >= best / 2.0);
        } else if want.len() < 3 {
            assert!(p < best / 2.0, "z{k} ({p}) is as strong as the chosen ones");
        }
    }
    assert_eq!(h.state().selected_word.as_deref(), Some(word.as_str()));
    assert_eq!(h.state().word_codes, want);
    assert_eq!(h.state().selected_code, Some(want[0]));
    let mut lit = h.state().highlighted_codes();
    lit.sort();
    let mut w = want.clone();
    w.sort();
    assert_eq!(lit, w);
    assert!(has_label(
        &h,
        &format!("word \"{word}\": strongest in z{}", want[0])
    ));
    // Clicking a code in the codebook's list forgets the word.
    click(&mut h, "Count codes (codebook)");
    settle(&mut h);
    click(&mut h, &format!("z{}", want[0]));
    assert!(h.state().selected_word.is_none());
}
