//! `lcsd eval` and `lcsd stats` end to end on tiny checkpoints trained on the bundled GoToSeq
//! sample: the JSON fields, the same episodes for the same seed whatever the thread count,
//! several samplers and both step caps, rephrased instructions, refused seed overlaps and
//! observation spaces, and clear errors on damaged evaluation files.

use lcsd::eval::{evaluate, read_episodes, EvalError, EvalOptions};
use lcsd::model::{Method, Model, ModelConfig};
mod common;

use common::{lcsd, p, rehash_weights, root, text};
use std::path::{Path, PathBuf};

fn sample() -> PathBuf {
    root().join("sample_data/gotoseq-100")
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
    rehash_weights(&run.join("ckpt"));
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
    let run = tiny_run(dir.path(), "diffusion-lisa");
    let mut opts = EvalOptions::new(&run, 5, 1);
    opts.level = Some("GoToLocal".parse().unwrap());
    opts.threads = 2;
    let mut last = (0, 0);
    let s = evaluate(&opts, &mut |d, t| last = (d, t)).unwrap();
    assert_eq!(last, (5, 5));
    assert_eq!(s.records.len(), 5);
    assert_eq!(s.method, "diffusion-lisa");
    // LISA holds a skill for `horizon` (10) steps.
    for r in &s.records {
        for w in r.skills.chunks(10) {
            assert!(w.iter().all(|k| *k == w[0]), "{:?}", r.skills);
        }
    }
    let e = evaluate(&EvalOptions::new(&run, 0, 1), &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("at least 1"), "{e}");
}

#[test]
fn several_samplers_and_both_step_caps_from_the_same_rollouts() {
    use lcsd::eval::{longest_episode, read_summary};
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    let common = [
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "36",
        "--seed",
        "2",
    ];
    // One sampler: the folder itself, as before.
    let mut args = common.to_vec();
    args.extend(["--sampler", "ddim:10", "--out", p(&one)]);
    let s1 = eval_json(&args);
    // Two samplers, comma-separated and repeated: one subfolder each, an array of summaries.
    let mut args = common.to_vec();
    args.extend([
        "--sampler",
        "ddim:10,ddpm",
        "--sampler",
        "ddim:3",
        "--lisa-cap",
        "12",
        "--out",
        p(&two),
        "--threads",
        "2",
    ]);
    let all = eval_json(&args);
    let all = all.as_array().expect("an array with several samplers");
    let names: Vec<&str> = all
        .iter()
        .map(|s| s["sampler_name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["DDIM-10", "DDPM-50", "DDIM-3"]);
    // The same DDIM-10 rollouts whatever else is evaluated beside them.
    assert!(
        std::fs::read(one.join("episodes.jsonl")).unwrap()
            == std::fs::read(two.join("ddim-10/episodes.jsonl")).unwrap()
    );
    assert_eq!(all[0]["successes"], s1["successes"]);

    // Default cap: 2 x the longest demonstration of the training data (found via checkpoint.json).
    let ds = lcsd::data::Dataset::open(sample()).unwrap();
    let longest = longest_episode(&ds) as u64;
    assert!(longest > 1);
    assert_eq!(s1["lisa_cap"]["source"], "dataset");
    assert_eq!(s1["lisa_cap"]["longest_demo"], longest);
    assert_eq!(s1["lisa_cap"]["steps"], 2 * longest);
    assert_eq!(all[0]["lisa_cap"]["source"], "--lisa-cap");
    assert_eq!(all[0]["lisa_cap"]["steps"], 12);

    for (s, folder) in all.iter().zip(["ddim-10", "ddpm-50", "ddim-3"]) {
        let recs = read_episodes(&two.join(folder).join("episodes.jsonl")).unwrap();
        assert_eq!(recs.len(), 36);
        let caps = s["caps"].as_array().unwrap();
        assert_eq!(caps.len(), 2);
        assert_eq!(caps[0]["cap"], "level");
        assert!(caps[0]["steps"].is_null());
        assert_eq!(caps[0]["successes"], s["successes"]);
        assert_eq!(caps[1]["cap"], "lisa");
        assert_eq!(caps[1]["steps"], 12);
        // Under the cap: successes within 12 steps, counted from the recorded episodes.
        let within: Vec<usize> = recs
            .iter()
            .filter(|r| r.success && r.steps <= 12)
            .map(|r| r.steps)
            .collect();
        assert_eq!(caps[1]["successes"].as_u64().unwrap(), within.len() as u64);
        assert!(caps[1]["successes"].as_u64() <= caps[0]["successes"].as_u64());
        assert_eq!(caps[1]["episodes"], 36);
        let rate = caps[1]["success_rate"].as_f64().unwrap();
        let (lo, hi) = (
            caps[1]["ci95"][0].as_f64().unwrap(),
            caps[1]["ci95"][1].as_f64().unwrap(),
        );
        assert!(lo <= rate && rate <= hi, "{s}");
        if within.is_empty() {
            assert!(caps[1]["mean_steps_success"].is_null());
        } else {
            let m = within.iter().sum::<usize>() as f64 / within.len() as f64;
            assert!((caps[1]["mean_steps_success"].as_f64().unwrap() - m).abs() < 1e-9);
        }
        // The summary on disk says the same and loads back.
        let back = read_summary(&two.join(folder).join("summary.json")).unwrap();
        assert_eq!(back.caps.len(), 2);
        assert_eq!(back.records.len(), 36);
    }

    // A checkpoint whose training data cannot be found: no LISA cap, with the reason.
    let ckpt = run.join("ckpt");
    let meta = std::fs::read_to_string(ckpt.join("checkpoint.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&meta).unwrap();
    v["data"]["dir"] = serde_json::json!("/nonexistent/gotoseq");
    std::fs::write(ckpt.join("checkpoint.json"), v.to_string()).unwrap();
    let s = eval_json(&[
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "2",
    ]);
    assert!(s["lisa_cap"].is_null());
    assert!(
        s["lisa_cap_missing"]
            .as_str()
            .unwrap()
            .contains("give --lisa-cap"),
        "{s}"
    );
    assert_eq!(s["caps"].as_array().unwrap().len(), 1);
    // The same sampler twice is refused.
    let o = lcsd(&[
        "eval",
        "--checkpoint",
        p(&run),
        "--episodes",
        "2",
        "--sampler",
        "ddim,ddim:10",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("twice"), "{}", text(&o));
}

#[test]
fn summaries_written_before_caps_and_rephrasing_still_load() {
    use lcsd::eval::read_summary;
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
    // Strip what this version added: the summary of an older lcsd.
    let f = out.join("summary.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&f).unwrap()).unwrap();
    for k in [
        "caps",
        "lisa_cap",
        "lisa_cap_missing",
        "rephrase",
        "rephrased_episodes",
    ] {
        v.as_object_mut().unwrap().remove(k);
    }
    std::fs::write(&f, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    let s = read_summary(&f).unwrap();
    assert!(s.caps.is_empty() && s.lisa_cap.is_none() && s.rephrase.is_none());
    assert_eq!(s.records.len(), 3);
    assert!(s.records.iter().all(|r| r.rephrased.is_none()));
    let o = lcsd(&["stats", "--eval", p(&out)]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn rephrasing_changes_the_policy_input_not_the_mission() {
    use lcsd::checkpoint::Checkpoint;
    use lcsd::env::babyai::{generate, Level};
    use lcsd::env::grid::Action;
    use lcsd::eval::{evaluate_loaded, Rephrase};
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "lcsd");
    let table = dir.path().join("rephrase.txt");
    std::fs::write(
        &table,
        "# GoToLocal: go to the COLOUR OBJECT\ngo to => walk to\nball => sphere\nbox => crate\nkey => token\n",
    )
    .unwrap();
    let rephrase = Rephrase::load(&table).unwrap();
    let ck = Checkpoint::open(&run).unwrap();
    let level: Level = "GoToLocal".parse().unwrap();
    let mut opts = EvalOptions::new(&run, 40, 5);
    opts.level = Some(level);
    opts.threads = 2;
    let plain = evaluate_loaded(&ck, &opts, &mut |_, _| {}).unwrap();
    opts.rephrase = Some(rephrase.clone());
    let reph = evaluate_loaded(&ck, &opts, &mut |_, _| {}).unwrap();

    assert_eq!(reph.rephrase.as_ref(), Some(&rephrase));
    assert_eq!(reph.rephrased_episodes, Some(40));
    let mut actions_differ = 0;
    for (a, b) in plain.records.iter().zip(&reph.records) {
        // Same level seeds, same missions.
        assert_eq!((a.seed, &a.instruction), (b.seed, &b.instruction));
        assert!(a.rephrased.is_none());
        // The policy saw the rephrased text, whose embedding differs from the mission's.
        let r = b.rephrased.as_deref().unwrap();
        assert_eq!(r, rephrase.apply(&b.instruction));
        assert!(r.starts_with("walk to "), "{r}");
        assert_ne!(r, b.instruction);
        assert!(ck.cache.get(r).unwrap()[..] != ck.cache.get(&b.instruction).unwrap()[..]);
        actions_differ += usize::from(a.actions != b.actions);
        // Success is the level's verdict on its own mission: replaying the actions in a fresh
        // env of that seed gives the same outcome.
        let mut env = generate(level, b.seed).env;
        assert_eq!(env.mission, b.instruction);
        let mut success = false;
        for (i, &act) in b.actions.iter().enumerate() {
            let st = env.step(Action::from_index(act).unwrap());
            if st.reward > 0.0 {
                success = true;
            }
            if st.reward > 0.0 || st.terminated || st.truncated {
                assert_eq!(
                    i + 1,
                    b.actions.len(),
                    "episode {} ran past its end",
                    b.index
                );
            }
        }
        assert_eq!(success, b.success, "episode {}", b.index);
    }
    // Conditioning on other text changed what the policy did.
    assert!(actions_differ > 0, "no episode changed under rephrasing");
    // A table that matches nothing leaves the input, hence the rollouts, as they were.
    let none =
        lcsd::eval::Rephrase::parse("zebra => horse\n", std::path::Path::new("n.txt")).unwrap();
    opts.rephrase = Some(none);
    let same = evaluate_loaded(&ck, &opts, &mut |_, _| {}).unwrap();
    assert_eq!(same.rephrased_episodes, Some(0));
    for (a, b) in plain.records.iter().zip(&same.records) {
        assert_eq!(a.actions, b.actions);
    }

    // Through the CLI: recorded beside the original in episodes.jsonl, the table in summary.json.
    let out = dir.path().join("ev");
    let s = eval_json(&[
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "3",
        "--rephrase",
        p(&table),
        "--out",
        p(&out),
    ]);
    assert_eq!(s["rephrase"]["rules"].as_array().unwrap().len(), 4);
    assert_eq!(s["rephrase"]["rules"][0]["from"], "go to");
    let line = std::fs::read_to_string(out.join("episodes.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
    assert!(first["instruction"].as_str().unwrap().starts_with("go to "));
    assert!(first["rephrased"].as_str().unwrap().starts_with("walk to "));
    // The shipped example parses and rephrases BabyAI's verbs and nouns.
    let shipped = Rephrase::load(&common::root().join("sample_data/rephrase-babyai.txt")).unwrap();
    assert_eq!(
        shipped.apply("pick up the red ball after you put the box next to the door"),
        "grab the red sphere once you place the crate beside the gate"
    );
    // Bad files name the line.
    std::fs::write(&table, "ball => sphere\nkey token\n").unwrap();
    let o = lcsd(&["eval", "--checkpoint", p(&run), "--rephrase", p(&table)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("rephrase.txt:2: 'key token': expected"),
        "{}",
        text(&o)
    );
    std::fs::write(&table, "# nothing\n").unwrap();
    let o = lcsd(&["eval", "--checkpoint", p(&run), "--rephrase", p(&table)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("rephrase.txt:1: no rules"),
        "{}",
        text(&o)
    );
}
