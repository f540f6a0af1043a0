//! `lcsd eval` and `lcsd stats` end to end on tiny checkpoints trained on the bundled GoToSeq
//! sample: the JSON fields, the same episodes for the same seed whatever the thread count,
//! refused seed overlaps and observation spaces, and clear errors on damaged evaluation files.

use lcsd::eval::{evaluate, read_episodes, EvalError, EvalOptions};
use lcsd::model::{Method, Model, ModelConfig};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn lcsd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lcsd"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run lcsd")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_data/gotoseq-100")
}

/// A checkpoint of `method` after a few iterations on the sample, in `dir/run`.
fn tiny_run(dir: &Path, method: &str) -> PathBuf {
    let run = dir.join("run");
    let o = lcsd(&[
        "train",
        "--data",
        sample().to_str().unwrap(),
        "--method",
        method,
        "--iterations",
        "5",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    run
}

fn p(x: &Path) -> &str {
    x.to_str().unwrap()
}

fn eval_json(args: &[&str]) -> serde_json::Value {
    let mut a = vec!["eval", "--json"];
    a.extend_from_slice(args);
    let o = lcsd(&a);
    assert!(o.status.success(), "{}", text(&o));
    serde_json::from_slice(&o.stdout).expect("--json prints JSON")
}

#[test]
fn eval_reports_and_is_deterministic_across_threads() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // GoToLocal (64-step limit) keeps the test fast; 40 episodes make two chunks.
    let common = [
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "40",
    ];
    let mut args = common.to_vec();
    args.extend(["--seed", "3", "--threads", "1", "--out", p(&a)]);
    let s = eval_json(&args);
    let mut args = common.to_vec();
    args.extend(["--seed", "3", "--threads", "2", "--out", p(&b)]);
    let s2 = eval_json(&args);

    assert_eq!(s["format"], "lcsd-eval");
    assert_eq!(s["method"], "lcsd");
    assert_eq!(s["level"], "BabyAI-GoToLocal-v0");
    assert_eq!(s["trained_level"], "BabyAI-GoToSeq-v0");
    assert_eq!(s["episodes"], 40);
    assert_eq!(s["first_seed"], 1_003_000_000u64);
    assert_eq!(s["sampler_name"], "DDIM-10");
    let rate = s["success_rate"].as_f64().unwrap();
    let (lo, hi) = (
        s["ci95"][0].as_f64().unwrap(),
        s["ci95"][1].as_f64().unwrap(),
    );
    assert!(0.0 <= lo && lo <= rate && rate <= hi && hi <= 1.0, "{s}");
    let succ = s["successes"].as_u64().unwrap();
    assert_eq!(
        succ + s["outcomes"]["failure"].as_u64().unwrap()
            + s["outcomes"]["truncated"].as_u64().unwrap(),
        40
    );
    assert!(s["mean_steps"].as_f64().unwrap() > 0.0);
    assert!(s["mean_return"].as_f64().unwrap() >= 0.0);
    assert_eq!(s["codebook"]["counts"].as_array().unwrap().len(), 20);
    assert!(s["skill_word_mi_bits"].as_f64().unwrap() >= 0.0);
    assert!(s["codebook"]["verdict"].is_string());
    assert!(s["not_applicable"].is_null());
    assert_eq!(s2["threads"], 2);
    for k in [
        "successes",
        "mean_steps",
        "mean_return",
        "codebook",
        "skill_word_map",
    ] {
        assert_eq!(s[k], s2[k], "{k}");
    }

    let ea = std::fs::read(a.join("episodes.jsonl")).unwrap();
    let eb = std::fs::read(b.join("episodes.jsonl")).unwrap();
    assert!(ea == eb, "episodes differ between 1 and 2 threads");
    let recs = read_episodes(&a.join("episodes.jsonl")).unwrap();
    assert_eq!(recs.len(), 40);
    let mut total_steps = 0;
    for (i, r) in recs.iter().enumerate() {
        assert_eq!(r.index, i);
        assert_eq!(r.seed, 1_003_000_000 + i as u64);
        assert_eq!(r.skills.len(), r.steps);
        assert!(r.steps >= 1 && r.steps <= r.max_steps as usize);
        assert!(r.instruction.starts_with("go to "), "{}", r.instruction);
        assert_eq!(r.success, r.ret > 0.0);
        total_steps += r.steps;
    }
    assert_eq!(s["codebook"]["total"].as_u64().unwrap(), total_steps as u64);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["successes"], s["successes"]);

    // Another seed: other level seeds.
    let s4 = eval_json(&[
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "2",
        "--seed",
        "4",
    ]);
    assert_eq!(s4["first_seed"], 1_004_000_000u64);

    // Text output and `lcsd stats --eval` on the folder.
    let o = lcsd(&["stats", "--eval", p(&a)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("codebook:"), "{}", text(&o));
}

#[test]
fn overlapping_seeds_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    // The sample's demonstrations use level seeds 0..; 40 is one of them.
    let o = lcsd(&[
        "eval",
        "--checkpoint",
        p(&run),
        "--episodes",
        "3",
        "--first-seed",
        "38",
    ]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("evaluation seed 38 is one of the training seeds"),
        "{t}"
    );
    // The library says the same with a typed error.
    let mut opts = EvalOptions::new(&run, 2, 0);
    opts.first_seed = Some(10);
    let e = evaluate(&opts, &mut |_, _| {}).unwrap_err();
    assert!(matches!(e, EvalError::SeedOverlap { seed: 10, .. }), "{e}");
    // A --seed beyond the reserved range is refused too.
    let o = lcsd(&["eval", "--checkpoint", p(&run), "--seed", "1000"]);
    assert!(!o.status.success());
    assert!(text(&o).contains("S < 1000"), "{}", text(&o));
}

#[test]
fn truncated_and_empty_episode_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    let out = dir.path().join("ev");
    eval_json(&[
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "3",
        "--out",
        p(&out),
    ]);
    let f = out.join("episodes.jsonl");
    let full = std::fs::read_to_string(&f).unwrap();
    std::fs::write(&f, &full[..full.len() - 30]).unwrap();
    let o = lcsd(&["stats", "--eval", p(&out)]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("episodes.jsonl:3: incomplete last record"),
        "{t}"
    );
    assert!(t.contains("truncated"), "{t}");
    assert!(!t.contains("panicked"), "{t}");

    std::fs::write(&f, "").unwrap();
    let o = lcsd(&["stats", "--eval", p(&out)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("episodes.jsonl:1: the file holds no episode records"),
        "{}",
        text(&o)
    );
    let e = read_episodes(&f).unwrap_err();
    assert!(matches!(e, EvalError::Corrupt { line: 1, .. }), "{e}");
}

#[test]
fn a_checkpoint_for_another_observation_space_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    // Put a LORel-style model (15-d continuous state, 5-d actions) in its place.
    Model::init(&ModelConfig::lorel(Method::Lcsd), 0)
        .unwrap()
        .save(run.join("ckpt/model.safetensors"))
        .unwrap();
    let o = lcsd(&["eval", "--checkpoint", p(&run), "--episodes", "2"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(t.contains("15-d continuous state"), "{t}");
    assert!(t.contains("MiniGrid observations"), "{t}");
    let o = lcsd(&["stats", "--checkpoint", p(&run), "--data", p(&sample())]);
    assert!(!o.status.success());
    assert!(text(&o).contains("15-d continuous state"), "{}", text(&o));
}

#[test]
fn dataset_stats_and_methods_without_skills() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    let o = lcsd(&[
        "stats",
        "--checkpoint",
        p(&run),
        "--data",
        p(&sample()),
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["episodes"], 100);
    assert_eq!(r["training_data"], true);
    assert_eq!(r["retrieval"]["n"], 100);
    let top1 = r["retrieval"]["top1"].as_f64().unwrap();
    let top5 = r["retrieval"]["top5"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&top1) && top1 <= top5 && top5 <= 1.0);
    assert_eq!(
        r["codebook"]["total"].as_u64().unwrap(),
        r["steps"].as_u64().unwrap()
    );
    assert_eq!(r["stop_words"], serde_json::json!(["a", "go", "the", "to"]));
    assert!(r["skill_word_map"]["words"]
        .as_array()
        .unwrap()
        .iter()
        .all(|w| w != "go" && w != "the"));

    // lang-diffusion: no skills; eval works, the skill figures are "not applicable".
    let d2 = dir.path().join("ld");
    std::fs::create_dir(&d2).unwrap();
    let ld = tiny_run(&d2, "lang-diffusion");
    let s = eval_json(&[
        "--checkpoint",
        p(&ld),
        "--level",
        "GoToLocal",
        "--episodes",
        "2",
    ]);
    assert!(s["codebook"].is_null());
    assert!(s["not_applicable"]
        .as_str()
        .unwrap()
        .contains("has no skills"));
    let o = lcsd(&[
        "stats",
        "--checkpoint",
        p(&ld),
        "--data",
        p(&sample()),
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(r["retrieval"].is_null() && r["codebook"].is_null());
    assert_eq!(r["not_applicable"].as_array().unwrap().len(), 1);
}

#[test]
fn library_progress_reaches_the_total() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lisa");
    let mut opts = EvalOptions::new(&run, 5, 1);
    opts.level = Some("GoToLocal".parse().unwrap());
    opts.threads = 2;
    let mut last = (0, 0);
    let s = evaluate(&opts, &mut |d, t| last = (d, t)).unwrap();
    assert_eq!(last, (5, 5));
    assert_eq!(s.records.len(), 5);
    assert_eq!(s.method, "lisa");
    // LISA holds a skill for `horizon` (10) steps.
    for r in &s.records {
        for w in r.skills.chunks(10) {
            assert!(w.iter().all(|k| *k == w[0]), "{:?}", r.skills);
        }
    }
    let e = evaluate(&EvalOptions::new(&run, 0, 1), &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("at least 1"), "{e}");
}
