//! `lcsd experiment run` and `lcsd experiment table` end to end on a tiny protocol (GoToLocal,
//! 30 demonstrations, 3 optimizer steps, 4 evaluation episodes): rows appended per cell,
//! finished cells skipped, `--only` and `--dry-run`, a changed protocol hash, the table and the
//! README block, and a torn last line in the results file.

mod common;

use common::{lcsd, p, text};
use std::path::Path;
use std::process::Output;

fn ok(args: &[&str]) -> Output {
    let o = lcsd(args);
    assert!(o.status.success(), "{args:?}\n{}", text(&o));
    o
}

const PROTOCOL: &str = r#"
name = "tiny"
levels = ["GoToLocal"]
demos = 30
encoder = "builtin"
eval_episodes = 4
eval_seed = 3
samplers = ["ddim:2", "ddpm"]
heldout = 10
random_floor = true

[[methods]]
method = "lcsd"
seeds = 1

[[methods]]
method = "lang-diffusion"
seeds = 1

[train]
max_iterations = 3
log_every = 1
checkpoint_every = 2

[train.model]
diffusion_steps = 10
"#;

fn rows(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn cells_land_as_rows_and_are_not_redone() {
    let dir = tempfile::tempdir().unwrap();
    let proto = dir.path().join("protocol.toml");
    std::fs::write(&proto, PROTOCOL).unwrap();
    let results = dir.path().join("results.jsonl");
    let work = dir.path().join("work");
    let base = [
        "experiment",
        "run",
        "--protocol",
        p(&proto),
        "--results",
        p(&results),
        "--out",
        p(&work),
        "--threads",
        "2",
    ];
    let with = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = base.iter().map(|s| s.to_string()).collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let run = |extra: &[&'static str]| {
        let v = with(extra);
        let a: Vec<&str> = v.iter().map(String::as_str).collect();
        ok(&a)
    };

    // Dry run: the three cells, nothing written.
    let o = run(&["--dry-run"]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    let listed: Vec<&str> = out.lines().map(|l| l.split('\t').next().unwrap()).collect();
    assert_eq!(
        listed,
        [
            "GoToLocal:lcsd:0",
            "GoToLocal:lang-diffusion:0",
            "GoToLocal:random:0"
        ],
        "{}",
        text(&o)
    );
    assert!(!results.exists() && !work.exists());

    // One cell.
    let o = run(&["--only", "GoToLocal:lcsd:0"]);
    assert!(text(&o).contains("1 rows appended"), "{}", text(&o));
    let r = rows(&results);
    assert_eq!(r.len(), 1);
    let row = &r[0];
    assert_eq!(row["format"], "lcsd-experiment-row");
    assert_eq!(
        (
            row["level"].as_str(),
            row["method"].as_str(),
            row["seed"].as_u64()
        ),
        (Some("GoToLocal"), Some("lcsd"), Some(0))
    );
    assert_eq!(row["protocol"], "tiny");
    assert_eq!(row["protocol_hash"].as_str().unwrap().len(), 64);
    assert!(!row["commit"].as_str().unwrap().is_empty());
    assert_eq!(row["train"]["iterations"], 3);
    assert_eq!(row["train"]["stopped_by"], "max_iterations");
    assert!(row["train"]["transitions"].as_u64().unwrap() > 0);
    assert!(row["train"]["seconds"].as_f64().unwrap() > 0.0);
    assert!(row["eval_seconds"].as_f64().unwrap() > 0.0);
    // LISA's cap from the level's training data.
    let ds = lcsd::data::Dataset::open(work.join("data/GoToLocal-30")).unwrap();
    let longest = lcsd::eval::longest_episode(&ds) as u64;
    assert_eq!(row["lisa_cap"]["steps"], 2 * longest);
    let evals = row["eval"].as_array().unwrap();
    let samplers: Vec<&str> = evals
        .iter()
        .map(|e| e["sampler"].as_str().unwrap())
        .collect();
    assert_eq!(samplers, ["ddim-2", "ddpm-10"]);
    for e in evals {
        assert_eq!(e["episodes"], 4);
        let caps = e["caps"].as_array().unwrap();
        assert_eq!(caps.len(), 2);
        assert_eq!(
            (caps[0]["cap"].as_str(), caps[1]["cap"].as_str()),
            (Some("level"), Some("lisa"))
        );
        assert!(caps[1]["successes"].as_u64() <= caps[0]["successes"].as_u64());
        assert!(e["codes_used"].as_u64().is_some() && e["mi_bits"].as_f64().is_some());
    }
    let h = &row["heldout"];
    assert_eq!(h["episodes"], 10);
    let n = h["instructions"].as_f64().unwrap();
    assert!((h["chance_top1"].as_f64().unwrap() - 1.0 / n).abs() < 1e-12);
    assert!(h["retrieval_top5"].as_f64().is_some() && h["recon_cosine"].as_f64().is_some());
    assert!(h["mi_bits"].as_f64().is_some());
    let run_dir = work.join(row["run_dir"].as_str().unwrap());
    assert!(run_dir.join("ckpt/checkpoint.json").exists());
    assert!(run_dir.join("eval/ddpm-10/summary.json").exists());

    // The rest: the finished cell is skipped.
    let o = run(&[]);
    assert!(text(&o).contains("2 rows appended"), "{}", text(&o));
    assert!(
        text(&o).contains("1 cells of the selection were done already"),
        "{}",
        text(&o)
    );
    let r = rows(&results);
    assert_eq!(r.len(), 3);
    let ld = r.iter().find(|x| x["method"] == "lang-diffusion").unwrap();
    assert!(ld["heldout"]["retrieval_top1"].is_null());
    assert!(ld["eval"][0]["codes_used"].is_null());
    let floor = r.iter().find(|x| x["method"] == "random").unwrap();
    assert!(floor["train"].is_null());
    assert_eq!(floor["eval"][0]["sampler"], "random");
    assert!(r.iter().all(|x| x["protocol_hash"] == row["protocol_hash"]));

    // Nothing left: a rerun appends nothing.
    let before = std::fs::read(&results).unwrap();
    let o = run(&[]);
    assert!(text(&o).contains("0 rows appended"), "{}", text(&o));
    assert_eq!(std::fs::read(&results).unwrap(), before);

    // The table, into a README block.
    let readme = dir.path().join("README.md");
    std::fs::write(
        &readme,
        "# x\n<!-- experiment-table:begin -->\nold\n<!-- experiment-table:end -->\ntail\n",
    )
    .unwrap();
    let o = ok(&[
        "experiment",
        "table",
        "--results",
        p(&results),
        "--protocol",
        p(&proto),
        "--readme",
        p(&readme),
    ]);
    let t = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(t.contains("All 3 cells done."), "{t}");
    assert!(t.contains("| GoToLocal | LCSD | - |"), "{t}");
    assert!(
        t.contains("DDIM-2, level limit | DDIM-2, LISA cap | DDPM-10, level limit"),
        "{t}"
    );
    assert!(t.contains("| 1/1 | 4 |"), "{t}");
    let md = std::fs::read_to_string(&readme).unwrap();
    assert!(
        md.starts_with("# x\n<!-- experiment-table:begin -->\nProtocol `tiny`"),
        "{md}"
    );
    assert!(
        md.ends_with("<!-- experiment-table:end -->\ntail\n"),
        "{md}"
    );
    assert!(!md.contains("old\n"));

    // Another evaluation setting: another hash; the old rows no longer count.
    let proto2 = dir.path().join("protocol2.toml");
    std::fs::write(
        &proto2,
        PROTOCOL.replace("eval_episodes = 4", "eval_episodes = 5"),
    )
    .unwrap();
    let o = ok(&[
        "experiment",
        "run",
        "--protocol",
        p(&proto2),
        "--results",
        p(&results),
        "--out",
        p(&work),
        "--dry-run",
    ]);
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).lines().count(),
        3,
        "{}",
        text(&o)
    );
    let o = ok(&[
        "experiment",
        "table",
        "--results",
        p(&results),
        "--protocol",
        p(&proto2),
    ]);
    let t = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(t.contains("**Partial: 0 of 3 cells done.**"), "{t}");
    assert!(t.contains("0/1 (partial)"), "{t}");
    assert!(
        t.contains("Not in these tables: rows of other protocols or levels: 3 of protocol `tiny`"),
        "{t}"
    );

    // A torn last line (a crash mid-write) is reported and left out.
    let mut torn = std::fs::read_to_string(&results).unwrap();
    torn.push_str("{\"format\":\"lcsd-experiment-row\",\"lev");
    std::fs::write(&results, torn).unwrap();
    let o = ok(&[
        "experiment",
        "table",
        "--results",
        p(&results),
        "--protocol",
        p(&proto),
    ]);
    assert!(
        text(&o).contains("incomplete last line ignored"),
        "{}",
        text(&o)
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("All 3 cells done."));

    // Errors: a README without markers, an unknown cell.
    std::fs::write(&readme, "no markers\n").unwrap();
    let o = lcsd(&[
        "experiment",
        "table",
        "--results",
        p(&results),
        "--protocol",
        p(&proto),
        "--readme",
        p(&readme),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("experiment-table:begin"), "{}", text(&o));
    let v = with(&["--only", "GoToLocal:diffusion-lisa:0"]);
    let a: Vec<&str> = v.iter().map(String::as_str).collect();
    let o = lcsd(&a);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("not a cell of the protocol"),
        "{}",
        text(&o)
    );
}

#[test]
fn first_session_results_render_with_their_protocol() {
    let v1 = common::root().join("docs/experiment/v1");
    let o = ok(&[
        "experiment",
        "table",
        "--results",
        p(&v1.join("results.jsonl")),
        "--protocol",
        p(&v1.join("experiment.json")),
    ]);
    let t = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(t.contains("Protocol (v1)"), "{t}");
    assert!(
        t.contains("| LCSD | 63.0 ± 2.6 (n=3) | 67.8 ± 8.2 |"),
        "{t}"
    );
}

#[test]
fn an_interrupted_training_run_resumes_from_its_checkpoint() {
    use lcsd::experiment::Protocol;
    use lcsd::model::Method;
    let dir = tempfile::tempdir().unwrap();
    let proto = dir.path().join("protocol.toml");
    std::fs::write(&proto, PROTOCOL).unwrap();
    let results = dir.path().join("results.jsonl");
    let work = dir.path().join("work");
    let run = |only: &str| {
        ok(&[
            "experiment",
            "run",
            "--protocol",
            p(&proto),
            "--results",
            p(&results),
            "--out",
            p(&work),
            "--only",
            only,
        ])
    };
    // The floor's cell makes the level's data.
    run("GoToLocal:random:0");
    // A training run of the lcsd cell stopped after 2 of its 3 steps, where the cell keeps it.
    let plan = Protocol::load(&proto).unwrap();
    let level = lcsd::env::babyai::Level::from_name("GoToLocal").unwrap();
    let run_dir = work
        .join("runs")
        .join(&plan.hash(level)[..12])
        .join("GoToLocal/lcsd/seed0");
    let mut cfg = plan.train_config(Method::Lcsd, 0);
    cfg.max_iterations = Some(2);
    let s = lcsd::train::train(
        &lcsd::train::TrainOptions {
            data: work.join("data/GoToLocal-30"),
            out: run_dir.clone(),
            config: cfg,
            resume: false,
            overwrite: false,
        },
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(s.iterations, 2);
    let o = run("GoToLocal:lcsd:0");
    assert!(
        text(&o).contains("GoToLocal:lcsd:0: training (resuming at iteration 2)"),
        "{}",
        text(&o)
    );
    let r = rows(&results);
    let row = r.iter().find(|x| x["method"] == "lcsd").unwrap();
    assert_eq!(row["train"]["iterations"], 3);
    assert_eq!(row["train"]["seconds_approximate"], true);
    assert_eq!(
        work.join(row["run_dir"].as_str().unwrap()),
        run_dir,
        "the row names the run folder"
    );
}

/// Issue 13 item 4: a Decision-Transformer cell trains like the others and is evaluated once
/// (it acts by argmax, whatever the protocol's samplers): one evaluation under the slug
/// `argmax`, named "argmax (DT)", shown in the first sampler's columns of the table, none in
/// the second's.
#[test]
fn a_decision_transformer_cell_is_evaluated_once_item4() {
    let dir = tempfile::tempdir().unwrap();
    let proto = dir.path().join("protocol.toml");
    let dt = PROTOCOL
        .replace("random_floor = true", "random_floor = false")
        .replace("method = \"lang-diffusion\"", "method = \"lang-dt\"");
    std::fs::write(&proto, dt).unwrap();
    let results = dir.path().join("results.jsonl");
    let work = dir.path().join("work");
    let o = ok(&[
        "experiment",
        "run",
        "--protocol",
        p(&proto),
        "--results",
        p(&results),
        "--out",
        p(&work),
        "--threads",
        "2",
        "--only",
        "GoToLocal:lang-dt:0",
    ]);
    assert!(text(&o).contains("argmax (DT)"), "{}", text(&o));
    let r = rows(&results);
    assert_eq!(r.len(), 1);
    assert_eq!(r[0]["method"], "lang-dt");
    let evals = r[0]["eval"].as_array().unwrap();
    assert_eq!(evals.len(), 1, "{evals:?}");
    assert_eq!(evals[0]["sampler"], "argmax");
    assert_eq!(evals[0]["name"], "argmax (DT)");
    assert_eq!(evals[0]["episodes"], 4);
    assert!(evals[0]["codes_used"].is_null());

    let o = ok(&[
        "experiment",
        "table",
        "--results",
        p(&results),
        "--protocol",
        p(&proto),
    ]);
    let t = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        t.contains("act by the argmax of their logits")
            && t.contains("shown in the DDIM-2 columns"),
        "{t}"
    );
    let line = t
        .lines()
        .find(|l| l.starts_with("| GoToLocal | Lang+DT |"))
        .unwrap_or_else(|| panic!("no Lang+DT row in\n{t}"));
    let cells: Vec<&str> = line.split('|').map(str::trim).collect();
    // level, method, paper, DDIM-2 level / LISA cap, DDPM-10 level / LISA cap, seeds, episodes.
    let pct = |c: &str| c.parse::<f64>().ok();
    assert!(pct(cells[4]).is_some() && pct(cells[5]).is_some(), "{line}");
    assert_eq!((cells[6], cells[7]), ("-", "-"), "{line}");
    assert_eq!(cells[8], "1/1", "{line}");
}

/// Issue 14, item 6: `experiment plan` writes the cells as independent lines, two local
/// processes run them (as a scheduler would), and `experiment collect` merges their rows and run
/// files; collecting again changes nothing; a row of another protocol and a conflicting second
/// row of a cell are refused without writing anything.
#[test]
fn a_plan_runs_as_independent_lines_and_is_collected_item6() {
    let dir = tempfile::tempdir().unwrap();
    let proto = dir.path().join("protocol.toml");
    std::fs::write(&proto, PROTOCOL).unwrap();
    let results = dir.path().join("results.jsonl");
    let work = dir.path().join("plan-work");
    let plan_file = dir.path().join("plan.txt");
    let bin = env!("CARGO_BIN_EXE_lcsd");
    let plan_args = |extra: &[&str]| -> Output {
        let mut v = vec![
            "experiment",
            "plan",
            "--protocol",
            p(&proto),
            "--results",
            p(&results),
            "--work",
            p(&work),
            "--bin",
            bin,
        ];
        v.extend_from_slice(extra);
        ok(&v)
    };
    plan_args(&["--out", p(&plan_file)]);
    let plan = std::fs::read_to_string(&plan_file).unwrap();
    let lines: Vec<&str> = plan.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), 3, "{plan}");
    assert!(
        plan.starts_with("# lcsd experiment plan: protocol tiny"),
        "{plan}"
    );
    for (l, cell) in lines.iter().zip([
        "GoToLocal:lcsd:0",
        "GoToLocal:lang-diffusion:0",
        "GoToLocal:random:0",
    ]) {
        assert!(
            l.starts_with("RAYON_NUM_THREADS=1 ") && l.contains(&format!("--only {cell} ")),
            "{l}"
        );
    }
    // The JSON form names the same cells with their outputs.
    let o = plan_args(&["--format", "jsonl"]);
    let js: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(js.len(), 3);
    assert_eq!(js[0]["cell"], "GoToLocal:lcsd:0");
    assert!(js[0]["results"]
        .as_str()
        .unwrap()
        .ends_with("GoToLocal-lcsd-s0/results.jsonl"));
    assert_eq!(js[0]["argv"][0], bin);

    // Two processes at a time, each line through the shell, from another folder.
    let elsewhere = tempfile::tempdir().unwrap();
    for pair in lines.chunks(2) {
        let children: Vec<_> = pair
            .iter()
            .map(|l| {
                std::process::Command::new("sh")
                    .arg("-c")
                    .arg(l)
                    .current_dir(elsewhere.path())
                    .stdout(std::process::Stdio::piped())
                    .stderr(std::process::Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        for c in children {
            let o = c.wait_with_output().unwrap();
            assert!(o.status.success(), "{}", text(&o));
        }
    }
    assert!(!results.exists(), "the lines write their own results files");

    let collect_into = |from: &Path, proto: &Path, results: &Path| -> Output {
        lcsd(&[
            "experiment",
            "collect",
            p(from),
            "--protocol",
            p(proto),
            "--results",
            p(results),
        ])
    };
    let collect = || collect_into(&work, &proto, &results);
    let o = collect();
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("3 rows appended"), "{}", text(&o));
    let r = rows(&results);
    let mut cells: Vec<String> = r
        .iter()
        .map(|x| format!("{}:{}", x["method"].as_str().unwrap(), x["seed"]))
        .collect();
    cells.sort();
    assert_eq!(cells, ["lang-diffusion:0", "lcsd:0", "random:0"]);
    // The run files, in the committed layout beside the results file.
    let lcsd_row = r.iter().find(|x| x["method"] == "lcsd").unwrap();
    let run = dir.path().join(lcsd_row["run_dir"].as_str().unwrap());
    for f in [
        "config.toml",
        "metrics.jsonl",
        "heldout.json",
        "ddim-2.summary.json",
        "ddpm-10.summary.json",
    ] {
        assert!(run.join(f).is_file(), "{} missing", run.join(f).display());
    }
    // Nothing left to plan; the table renders the collected rows.
    let o = plan_args(&[]);
    let left: Vec<String> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(String::from)
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let o = ok(&[
        "experiment",
        "table",
        "--results",
        p(&results),
        "--protocol",
        p(&proto),
    ]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("| GoToLocal | LCSD |"));

    // Again: nothing changes.
    let before = std::fs::read(&results).unwrap();
    let o = collect();
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("0 rows appended") && text(&o).contains("3 already there"),
        "{}",
        text(&o)
    );
    assert_eq!(std::fs::read(&results).unwrap(), before);

    // A conflicting row of a collected cell: refused, naming the file; nothing written.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    let mut changed = lcsd_row.clone();
    changed["timestamp"] = "2000-01-01T00:00:00Z".into();
    changed["run_dir"] = serde_json::Value::Null;
    std::fs::write(
        other.join("results.jsonl"),
        format!("{}\n", serde_json::to_string(&changed).unwrap()),
    )
    .unwrap();
    let o = collect_into(&other, &proto, &results);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("duplicates a different row") && text(&o).contains("other"),
        "{}",
        text(&o)
    );
    assert_eq!(std::fs::read(&results).unwrap(), before);

    // A row of another protocol (one training field changed): refused, naming the hash.
    let proto2 = dir.path().join("protocol2.toml");
    std::fs::write(
        &proto2,
        PROTOCOL.replace("max_iterations = 3", "max_iterations = 4"),
    )
    .unwrap();
    let results2 = dir.path().join("results2.jsonl");
    let o = collect_into(&work, &proto2, &results2);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("was run under another protocol"),
        "{}",
        text(&o)
    );
    assert!(!results2.exists());
}
