//! Issue 12 item 2 in the GUI (egui_kittest): after a long rollout the reconstruction panel
//! shows the verdict, the rank against chance and the nearest instructions with their deltas,
//! its run list collapsed, and follows the frame; no label of the window (the log included)
//! lists hundreds of skill runs.

use super::app::LcsdApp;
use super::tests::{assert_same, harness, preload, reference, settle};
use egui::accesskit::Role;
use egui_kittest::kittest::{NodeT, Queryable};
use egui_kittest::Harness;

/// Scrolls the button labelled `label` into view and clicks it at its centre.
fn click(h: &mut Harness<'static, LcsdApp>, label: &str) {
    h.get_by_role_and_label(Role::Button, label).scroll_to_me();
    h.step();
    h.get_by_role_and_label(Role::Button, label).click();
    h.step();
}

/// Skill runs a label may join with arrows (the longest collapsed list has 16).
const MAX_ARROWS: usize = 24;

#[test]
fn the_recon_panel_shows_the_verdict_and_no_label_lists_hundreds_of_runs_item2() {
    let mut pre = preload();
    pre.push("run".into());
    let mut r = reference(&pre);
    let mut h = harness(&pre);
    click(&mut h, "Decode all (recon all)");
    settle(&mut h);
    assert_same(&h, &mut r, "recon all");
    let rep = h.state().view.recon.clone().expect("a report");
    assert!(
        rep.sequence.len() > 200,
        "a long rollout: {}",
        rep.sequence.len()
    );
    let k = rep.ranking.clone().expect("ranked");
    h.get_by_label(&format!("Verdict: {}", rep.verdict_line()));
    h.get_by_label(&format!(
        "rank {} of {} · chance rank 45, top-1 1.1%, top-5 5.6%",
        k.rank, k.candidates
    ));
    // The panel's run list: four runs at each end, the count left out between.
    let z = |v: &[u32]| v.iter().map(|k| format!("z{k}")).collect::<Vec<_>>();
    let n = rep.sequence.len();
    let mut runs = z(&rep.sequence[..4]);
    runs.push(format!("… {} more …", n - 8));
    runs.extend(z(&rep.sequence[n - 4..]));
    h.get_by_label(&format!("skills {}", runs.join(" → ")));
    for n in &k.nearest {
        let delta = format!("{:+.3}", n.delta);
        assert!(h.query_all_by_label(&delta).next().is_some(), "{delta}");
    }
    let long: Vec<String> = h
        .query_all_by(|n| {
            n.label()
                .is_some_and(|l| l.matches('→').count() > MAX_ARROWS)
        })
        .filter_map(|n| n.accesskit_node().label())
        .collect();
    assert!(long.is_empty(), "labels listing many runs: {long:?}");
    // Decoding up to the frame, then scrubbing: the panel follows the frame.
    h.get_by_role_and_label(Role::Button, "Decode up to the frame (recon)");
    h.state_mut().submit("recon");
    settle(&mut h);
    assert_same(&h, &mut r, "recon");
    h.state_mut().submit("frame 10");
    settle(&mut h);
    assert_same(&h, &mut r, "frame 10");
    let rep = h.state().view.recon.clone().expect("followed");
    assert_eq!((rep.frame, rep.last_step), (10, 10));
    h.get_by_label_contains(&format!(
        "steps 0..10 of {} · up to frame 10",
        rep.total_steps
    ));
}
