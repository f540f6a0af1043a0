//! GUI tests of the embedding and comparison windows (issue 12): the Embedding button opens the
//! scatter, hovering a dot names its instruction and step through `nearest_point`, the
//! comparison window shows both checkpoints' columns; a typed `code N` selects N as a click
//! does, and Space plays and pauses the frames.

use super::app::embedding::point_text;
use super::app::LcsdApp;
use super::tests::{click, harness, preload, sample, settle};
use egui_kittest::kittest::Queryable;
use egui_kittest::Harness;
use egui_plot::PlotPoint;
use lcsd::session::Command;

fn type_line(h: &mut Harness<'static, LcsdApp>, line: &str) {
    h.state_mut().submit(line);
    settle(h);
}

#[test]
fn the_embedding_window_names_the_hovered_point_item12emb() {
    let mut h = harness(&preload());
    click(&mut h, "Embedding");
    settle(&mut h);
    assert!(
        h.state().views.embedding_open,
        "a successful embedding opens it"
    );
    // A new window is laid out unseen in its first frame.
    h.step();
    h.step();
    h.get_by_label("Codebook and encoder outputs (PCA)");
    let r = h.state().view.embedding.clone().expect("the view holds it");
    h.get_by_label(&format!("codes used {} of {}", r.used, r.codes));
    let t = h
        .state()
        .views
        .embedding_transform
        .expect("the plot was drawn");
    // A point well away from its neighbours' hover radius is not needed: whichever the
    // pointer lands on, the window names the nearest one, as `nearest_point` finds it.
    let p = &r.embedding.points[r.embedding.points.len() / 2];
    let at = t.position_from_point(&PlotPoint::new(p.x, p.y));
    h.hover_at(at);
    h.step();
    h.step();
    let here = t.value_from_position(at);
    let want = r.embedding.nearest_point(here.x, here.y).unwrap();
    let text = h.state().views.hovered.clone().expect("over a dot");
    assert_eq!(text, point_text(want));
    assert!(text.contains(&want.instruction) && text.contains(&format!("step {}", want.step)));
    assert!(
        h.query_all_by_label(&text).count() >= 1,
        "the window shows it"
    );
    // Away from every dot, nothing is named.
    let rect = *t.frame();
    let corner = rect.left_top() + egui::vec2(2.0, 2.0);
    let v = t.value_from_position(corner);
    let near = r.embedding.nearest_point(v.x, v.y).unwrap();
    if t.position_from_point(&PlotPoint::new(near.x, near.y))
        .distance(corner)
        > 20.0
    {
        h.hover_at(corner);
        h.step();
        assert_eq!(h.state().views.hovered, None);
    }
}

#[test]
fn the_compare_window_shows_two_columns_item12cmp() {
    let mut h = harness(&preload());
    let other = sample("ckpt-gotoseq");
    type_line(
        &mut h,
        &Command::Compare(std::path::PathBuf::from(&other)).to_string(),
    );
    assert!(h.state().outcomes.last().unwrap().is_ok());
    assert!(h.state().views.compare_open);
    assert_eq!(
        h.state().views.compare_path,
        other,
        "the box holds the compared path"
    );
    h.step();
    h.step();
    let r = h.state().view.compare.clone().unwrap();
    assert_eq!(r.columns.len(), 2);
    for (label, c) in ["A", "B"].iter().zip(&r.columns) {
        h.get_by_label(&format!("{label}: lcsd · iteration {}", c.iteration));
    }
    let usage = r.columns[0].usage_line();
    assert_eq!(
        h.query_all_by_label(&usage).count(),
        2,
        "{usage} in each column"
    );
    // A failed comparison keeps the window's last one and says why in the log.
    type_line(&mut h, "compare /nowhere/at/all");
    assert!(!h.state().outcomes.last().unwrap().is_ok());
    assert_eq!(h.state().view.compare.as_ref().unwrap().columns.len(), 2);
}

#[test]
fn a_typed_code_selects_it_as_a_click_does_item12emb() {
    let mut h = harness(&preload());
    assert_eq!(h.state().selected_code, None);
    type_line(&mut h, "code 3");
    assert_eq!(h.state().selected_code, Some(3));
    let u = h.state().code_usage.clone().expect("its usage is listed");
    assert_eq!(u.map(|u| u.code), Ok(3));
    assert!(h.state().highlighted_codes().contains(&3));
    // A failing `code N` selects nothing new.
    type_line(&mut h, "code 999");
    assert_eq!(h.state().selected_code, Some(3));
}

#[test]
fn space_plays_and_pauses_the_frames_item12emb() {
    let mut pre = preload();
    pre.push("step 6".into());
    pre.push("frame 0".into());
    let mut h = harness(&pre);
    assert_eq!(h.state().view.frame_index, 0);
    h.key_press(egui::Key::Space);
    h.step();
    assert!(h.state().playing, "Space plays");
    settle(&mut h);
    assert!(h.state().view.frame_index > 0, "a frame +1 went out");
    h.key_press(egui::Key::Space);
    h.step();
    assert!(!h.state().playing, "Space again pauses");
}
