//! Tests of the experiment: protocols and their hash, cells and filters, the results file, the
//! tables, the first session's format, the bounded reads and the random floor.

use super::common::*;
use super::run::TrainDone;
use super::*;
use crate::env::babyai::Level;
use crate::eval::{self, cap_result, CapResult, LisaCap};
use crate::model::{Method, SamplerSpec};
use std::path::Path;

const PROTO: &str = r#"
name = "test-proto"
levels = ["GoToSeq", "BossLevel"]
demos = 100
encoder = "builtin"
eval_episodes = 50
samplers = ["ddpm", "ddim:10"]
heldout = 20
random_floor = true

[[methods]]
method = "lcsd"
seeds = 5

[[methods]]
method = "lang-diffusion"
seeds = 3

[[methods]]
method = "lcsd-no-decoder"
seeds = 3
levels = ["BossLevel"]

[train]
max_iterations = 300
log_every = 10
"#;

fn plan(text: &str) -> Plan {
    Protocol::from_toml(text)
        .unwrap()
        .resolve(Path::new("."), "test.toml")
        .unwrap()
}

fn l(s: &str) -> Level {
    Level::from_name(s).unwrap()
}

fn cap(cap: &str, k: usize, n: usize) -> CapResult {
    let (lo, hi) = eval::wilson(k as u64, n as u64, eval::Z_95);
    CapResult {
        cap: cap.into(),
        steps: (cap == "lisa").then_some(100),
        successes: k,
        episodes: n,
        success_rate: k as f64 / n as f64,
        ci95: [lo, hi],
        mean_steps_success: Some(20.0),
    }
}

fn row(plan: &Plan, level: &str, method: &str, seed: u64, k_level: usize, k_lisa: usize) -> Row {
    let lv = l(level);
    let fig = |sampler: &str, name: &str| SamplerFigures {
        sampler: sampler.into(),
        name: name.into(),
        episodes: 100,
        seconds: 10.0,
        caps: vec![cap("level", k_level, 100), cap("lisa", k_lisa, 100)],
        mean_steps: 30.0,
        mean_return: 0.4,
        codes_used: (method != "lang-diffusion").then_some(12),
        perplexity: (method != "lang-diffusion").then_some(8.0),
        collapsed: None,
        mi_bits: (method != "lang-diffusion").then_some(0.1),
    };
    Row {
        format: ROW_FORMAT.into(),
        version: ROW_VERSION,
        level: lv,
        method: method.into(),
        seed,
        protocol: plan.protocol.name.clone(),
        protocol_hash: plan.hash(lv),
        commit: "abc".into(),
        commit_dirty: Some(false),
        lcsd_version: "0".into(),
        timestamp: rfc3339(0),
        unix_s: 0,
        run_dir: None,
        train: Some(TrainFigures {
            seconds: 100.0,
            seconds_approximate: false,
            iterations: 300,
            transitions: 76_800,
            transitions_estimated: false,
            stopped_by: "max_iterations".into(),
        }),
        eval_seconds: 20.0,
        lisa_cap: LisaCap {
            steps: 100,
            longest_demo: Some(50),
            source: "dataset".into(),
            note: String::new(),
        },
        eval: vec![fig("ddpm-50", "DDPM-50"), fig("ddim-10", "DDIM-10")],
        heldout: (method == "lcsd").then(|| HeldoutFigures {
            episodes: 20,
            instructions: 18,
            retrieval_top1: Some(0.1),
            retrieval_top5: Some(0.3),
            chance_top1: 1.0 / 18.0,
            chance_top5: 5.0 / 18.0,
            recon_cosine: Some(0.8),
            mi_bits: Some(0.2),
            codes_used: Some(12),
            perplexity: Some(8.0),
            collapsed: Some(false),
        }),
        mean_run_length: Some(2.5),
    }
}

#[test]
fn protocol_resolves_into_cells() {
    let p = plan(PROTO);
    // GoToSeq: 5 + 3 + random; BossLevel: 5 + 3 + 3 + random.
    assert_eq!(p.cells.len(), 9 + 12);
    assert_eq!(p.planned_seeds(l("BossLevel"), "lcsd-no-decoder"), 3);
    assert_eq!(p.planned_seeds(l("GoToSeq"), "lcsd-no-decoder"), 0);
    assert_eq!(p.base.max_iterations, Some(300));
    assert_eq!(p.samplers, vec![SamplerSpec::Ddpm, SamplerSpec::default()]);
    let tc = p.train_config(Method::LangDiffusion, 2);
    assert_eq!((tc.model.method, tc.seed), (Method::LangDiffusion, 2));
    assert_eq!(p.cells[0].key(), "GoToSeq:lcsd:0",);
    assert!(p.cells.iter().any(|c| c.key() == "BossLevel:random:0"));
    // `lisa` is LISA as published (a Decision-Transformer policy), no longer an old name of
    // diffusion-lisa.
    let q = plan(&PROTO.replace("\"lcsd-no-decoder\"", "\"lisa\""));
    assert_eq!(q.planned_seeds(l("BossLevel"), "lisa"), 3);
    assert_eq!(q.planned_seeds(l("BossLevel"), "diffusion-lisa"), 0);
    assert_eq!(q.train_config(Method::Lisa, 0).model.method, Method::Lisa);
}

#[test]
fn bad_protocols_are_refused() {
    let cases = [
        (
            PROTO.replace("\"GoToSeq\", ", "\"NoSuchLevel\", "),
            "NoSuchLevel",
        ),
        (PROTO.replace("\"lang-diffusion\"", "\"dt\""), "dt"),
        (
            PROTO.replace(
                "seeds = 3\n\n[[methods]]\nmethod = \"lcsd-no",
                "seeds = 0\n\n[[methods]]\nmethod = \"lcsd-no",
            ),
            "at least 1",
        ),
        (
            PROTO.replace("levels = [\"BossLevel\"]", "levels = [\"SynthSeq\"]"),
            "not one of the protocol's levels",
        ),
        (PROTO.replace("\"ddim:10\"", "\"ddim:99\""), "DDIM steps"),
        (PROTO.replace("\"ddim:10\"", "\"ddpm\""), "twice"),
        (
            PROTO.replace("max_iterations = 300", "batch_size = 3"),
            "batch_size",
        ),
        (
            PROTO.replace("eval_episodes = 50", "eval_episodes = 0"),
            "eval_episodes",
        ),
        (
            PROTO.replace("name = \"test-proto\"", "name = \"x\"\ncolour = 3"),
            "colour",
        ),
        (format!("{PROTO}\n"), ""),
    ];
    for (text, want) in cases {
        let r = Protocol::from_toml(&text)
            .map_err(ExperimentError::Config)
            .and_then(|p| p.resolve(Path::new("."), "t"));
        if want.is_empty() {
            assert!(r.is_ok());
            continue;
        }
        let e = r.expect_err(want).to_string();
        assert!(e.contains(want), "{want}: {e}");
    }
    // Both [train] and train_file.
    let e = Protocol::from_toml(&PROTO.replace(
        "random_floor = true",
        "random_floor = true\ntrain_file = \"t.toml\"",
    ))
    .unwrap()
    .resolve(Path::new("."), "t")
    .unwrap_err()
    .to_string();
    assert!(e.contains("not both"), "{e}");
}

#[test]
fn train_file_is_relative_to_the_protocol() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("train.toml"),
        "max_iterations = 300\nlog_every = 10\n",
    )
    .unwrap();
    let text = PROTO.split("[train]").next().unwrap().replace(
        "random_floor = true",
        "random_floor = true\ntrain_file = \"train.toml\"",
    );
    let path = dir.path().join("p.toml");
    std::fs::write(&path, text).unwrap();
    let p = Protocol::load(&path).unwrap();
    assert_eq!(p.base.max_iterations, Some(300));
    // Same resolved training configuration as the inline one: same hash.
    assert_eq!(p.hash(l("GoToSeq")), plan(PROTO).hash(l("GoToSeq")));
}

#[test]
fn hash_is_stable_and_tracks_what_matters() {
    // The committed protocol keeps the hash its rows were run under (a new configuration field
    // at its default, such as the DT sizes, must not orphan them).
    let committed = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/experiment/protocol.toml");
    let text = std::fs::read_to_string(committed).unwrap();
    let real = Protocol::from_toml(&text)
        .unwrap()
        .resolve(Path::new("."), committed)
        .unwrap();
    assert!(
        real.hash(l("BossLevel")).starts_with("666912a36dbb"),
        "{}",
        real.hash(l("BossLevel"))
    );
    let a = plan(PROTO);
    let h = a.hash(l("GoToSeq"));
    assert_eq!(h.len(), 64);
    assert_eq!(h, plan(PROTO).hash(l("GoToSeq")));
    // Formatting, name, description, seeds, methods, levels, the logging cadence and the
    // sampler order do not change it.
    let same = [
        PROTO.replace(
            "max_iterations = 300\n",
            "max_iterations    =    300 # budget\n",
        ),
        PROTO.replace(
            "name = \"test-proto\"",
            "name = \"renamed\"\ndescription = \"x\"",
        ),
        PROTO.replace("seeds = 5", "seeds = 7"),
        PROTO.replace(
            "\"GoToSeq\", \"BossLevel\"",
            "\"GoToSeq\", \"BossLevel\", \"SynthSeq\"",
        ),
        PROTO.replace("log_every = 10", "log_every = 1\ncheckpoint_every = 7"),
        PROTO.replace("[\"ddpm\", \"ddim:10\"]", "[\"ddim:10\", \"ddpm\"]"),
        PROTO.replace("random_floor = true", "random_floor = false"),
        PROTO.replace("max_iterations = 300", "max_iterations = 300\nseed = 9"),
    ];
    for t in &same {
        assert_eq!(plan(t).hash(l("GoToSeq")), h, "{t}");
    }
    // A training field, the data, the encoder or an evaluation setting changes it.
    let differ = [
        PROTO.replace("max_iterations = 300", "max_iterations = 301"),
        PROTO.replace(
            "max_iterations = 300",
            "max_iterations = 300\nbatch_transitions = 128",
        ),
        format!("{PROTO}[train.model]\nw_rec = 0.5\n"),
        PROTO.replace("demos = 100", "demos = 101"),
        PROTO.replace("encoder = \"builtin\"", "encoder = \"builtin:64\""),
        PROTO.replace("eval_episodes = 50", "eval_episodes = 51"),
        PROTO.replace("heldout = 20", "heldout = 21"),
        PROTO.replace(
            "samplers = [\"ddpm\", \"ddim:10\"]",
            "samplers = [\"ddpm\"]",
        ),
        PROTO.replace("random_floor = true", "random_floor = true\neval_seed = 1"),
        format!("{PROTO}[train.model.dt]\ncontext = 8\n"),
    ];
    for t in &differ {
        assert_ne!(plan(t).hash(l("GoToSeq")), h, "{t}");
    }
    // Per-level demos change that level's hash only.
    let p = plan(&PROTO.replace(
        "random_floor = true",
        "random_floor = true\n[level_demos]\nBossLevel = 7",
    ));
    assert_eq!(p.hash(l("GoToSeq")), h);
    assert_ne!(p.hash(l("BossLevel")), a.hash(l("BossLevel")));
    // The canonical text sorts keys.
    let v = serde_json::json!({"b": 1, "a": {"d": [1, {"z": 0, "y": null}], "c": "x"}});
    assert_eq!(
        canonical_json(&v),
        r#"{"a":{"c":"x","d":[1,{"y":null,"z":0}]},"b":1}"#
    );
}

#[test]
fn finished_cells_are_skipped_and_filters_select() {
    let p = plan(PROTO);
    let all = CellFilter::default().select(&p).unwrap();
    assert_eq!(all.len(), p.cells.len());
    let mut rows = vec![
        row(&p, "GoToSeq", "lcsd", 0, 50, 40),
        row(&p, "BossLevel", "random", 0, 5, 1),
    ];
    // A row of another protocol hash does not count.
    let mut other = row(&p, "GoToSeq", "lcsd", 1, 50, 40);
    other.protocol_hash = "0".repeat(64);
    rows.push(other);
    let todo = pending(&p, &all, &rows);
    assert_eq!(todo.len(), p.cells.len() - 2);
    assert!(!todo.iter().any(|c| c.key() == "GoToSeq:lcsd:0"));
    assert!(todo.iter().any(|c| c.key() == "GoToSeq:lcsd:1"));
    assert!(!todo.iter().any(|c| c.key() == "BossLevel:random:0"));
    // Filters.
    let f = CellFilter {
        levels: Some(vec!["BossLevel".into()]),
        methods: Some(vec!["lcsd".into(), "lcsd-no-decoder".into()]),
        seeds: Some(vec![0, 1]),
        ..Default::default()
    };
    let keys: Vec<String> = f.select(&p).unwrap().iter().map(Cell::key).collect();
    assert_eq!(
        keys,
        [
            "BossLevel:lcsd:0",
            "BossLevel:lcsd:1",
            "BossLevel:lcsd-no-decoder:0",
            "BossLevel:lcsd-no-decoder:1"
        ]
    );
    let only = CellFilter {
        only: Some(vec![
            "GoToSeq:lcsd:0".into(),
            "BabyAI-BossLevel-v0:lisa:2".into(),
        ]),
        ..Default::default()
    };
    assert!(only
        .select(&p)
        .unwrap_err()
        .to_string()
        .contains("not a cell"));
    let only = CellFilter {
        only: Some(vec![
            "GoToSeq:lcsd:0".into(),
            "BabyAI-BossLevel-v0:lcsd-no-decoder:2".into(),
        ]),
        ..Default::default()
    };
    let sel = only.select(&p).unwrap();
    assert_eq!(sel.len(), 2);
    assert_eq!(pending(&p, &sel, &rows).len(), 1);
    for bad in [
        "GoToSeq:lcsd",
        "GoToSeq:lcsd:x",
        "Nope:lcsd:0",
        "GoToSeq:dt:0",
    ] {
        let f = CellFilter {
            only: Some(vec![bad.into()]),
            ..Default::default()
        };
        assert!(f.select(&p).is_err(), "{bad}");
    }
    let f = CellFilter {
        levels: Some(vec!["SynthSeq".into()]),
        ..Default::default()
    };
    assert!(f.select(&p).is_err());
    // Time guesses from rows of the same level and method.
    assert_eq!(estimate_seconds(&todo[0], &rows), Some(120.0));
    let c = Cell {
        level: l("BossLevel"),
        method: Some(Method::LangDiffusion),
        seed: 0,
    };
    // No lang-diffusion row, no trained row on BossLevel: any trained row.
    assert_eq!(estimate_seconds(&c, &rows), Some(120.0));
    let floor = Cell {
        level: l("GoToSeq"),
        method: None,
        seed: 0,
    };
    assert_eq!(estimate_seconds(&floor, &rows), Some(120.0));
    assert_eq!(estimate_seconds(&floor, &rows[..1]), None);
}

#[test]
fn table_from_rows() {
    let p = plan(PROTO);
    let mut rows = vec![
        row(&p, "GoToSeq", "lcsd", 0, 20, 10),
        row(&p, "GoToSeq", "lcsd", 1, 40, 30),
        row(&p, "GoToSeq", "lang-diffusion", 0, 10, 5),
        row(&p, "BossLevel", "random", 0, 4, 1),
    ];
    let mut other = row(&p, "GoToSeq", "lcsd", 2, 99, 99);
    other.protocol_hash = "f".repeat(64);
    other.protocol = "old".into();
    rows.push(other);
    let t = table(&p, &rows, 36);
    // mean 30.0, sample std of (20, 40) = 14.1; LISA cap: (10, 30) -> 20.0 ± 14.1.
    assert!(
            t.contains("| GoToSeq | LCSD | 67.8 ± 8.2 | 30.0 ± 14.1 | 20.0 ± 14.1 | 30.0 ± 14.1 | 20.0 ± 14.1 | 2/5 (partial) | 100 |"),
            "{t}"
        );
    assert!(
        t.contains(
            "| GoToSeq | Lang+Diffusion | 65.2 | 10.0 | 5.0 | 10.0 | 5.0 | 1/3 (partial) | 100 |"
        ),
        "{t}"
    );
    assert!(
        t.contains("| BossLevel | LCSD w/o decoder | - | - | - | - | - | 0/3 (partial) | - |"),
        "{t}"
    );
    assert!(t.contains("| BossLevel | uniformly random actions (floor) | - | 4.0 | 1.0 | 4.0 | 1.0 | 1/1 | 100 |"), "{t}");
    assert!(t.contains("**Partial: 4 of 21 cells done.**"), "{t}");
    assert!(
        t.contains("DDPM-50, level limit | DDPM-50, LISA cap | DDIM-10, level limit"),
        "{t}"
    );
    assert!(t.contains("`max_iterations = 300`"), "{t}");
    assert!(t.contains("GoToSeq 100"), "{t}");
    // Other protocols are noted, not mixed in (99 % would show).
    assert!(!t.contains("99.0"), "{t}");
    assert!(
        t.contains("1 of protocol `old` (hash `ffffffffffff`)"),
        "{t}"
    );
    assert!(t.contains("36 in the first session's format"), "{t}");
    // Skills: retrieval with chance, n/a for methods without a decoder.
    assert!(t.contains("| GoToSeq | LCSD | 12.0 ± 0.0 | 8.00 ± 0.00 | 10.0 ± 0.0 / 30.0 ± 0.0 % (5.6 / 27.8 %) | 0.800 ± 0.000 | 0.200 ± 0.000 | 0.100 ± 0.000 | 2.50 ± 0.00 |"), "{t}");
    assert!(
        t.contains("| GoToSeq | Lang+Diffusion | n/a | n/a | n/a | n/a | n/a | n/a | n/a |"),
        "{t}"
    );
    // No Diffusion-LISA row is set against LISA's numbers.
    assert_eq!(paper_success("SynthSeq", "diffusion-lisa"), None);
    assert_eq!(paper_success("SynthSeq", "lang-diffusion"), Some("55.1"));
    // The Decision-Transformer methods meet the paper's Lang+DT and LISA columns.
    assert_eq!(paper_success("BossLevel", "lang-dt"), Some("60.1"));
    assert_eq!(paper_success("GoToSeq", "lisa"), Some("65.4"));
    assert_eq!(paper_success("GoToSeq", "lisa-init"), None);
    assert_eq!(method_label("lisa"), "LISA");
    assert_eq!(method_label("diffusion-lisa"), "Diffusion-LISA");
    // Complete.
    let mut full = Vec::new();
    for c in &p.cells {
        full.push(row(
            &p,
            c.level.short_name(),
            c.method_name(),
            c.seed,
            50,
            40,
        ));
    }
    let t = table(&p, &full, 0);
    assert!(t.contains("All 21 cells done."), "{t}");
    assert!(t.contains("| 5/5 | 100 |"), "{t}");
    assert!(!t.contains("partial"), "{t}");
    assert!(!t.contains("Not in these tables"), "{t}");
}

#[test]
fn results_file_appends_and_survives_a_torn_line() {
    let p = plan(PROTO);
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("sub/results.jsonl");
    assert!(read_results(&f).unwrap().rows.is_empty());
    let (a, b, c) = (
        row(&p, "GoToSeq", "lcsd", 0, 1, 1),
        row(&p, "GoToSeq", "lcsd", 1, 2, 2),
        row(&p, "GoToSeq", "lcsd", 2, 3, 3),
    );
    assert!(append_row(&f, &a).unwrap().is_empty());
    assert!(append_row(&f, &b).unwrap().is_empty());
    let back = read_results(&f).unwrap();
    assert_eq!(back.rows, vec![a.clone(), b.clone()]);
    assert!(back.warnings.is_empty());
    // A crash in the middle of the third line.
    let full = std::fs::read_to_string(&f).unwrap();
    let third = serde_json::to_string(&c).unwrap();
    std::fs::write(&f, format!("{full}{}", &third[..third.len() / 2])).unwrap();
    let back = read_results(&f).unwrap();
    assert_eq!(back.rows.len(), 2);
    assert_eq!(back.warnings.len(), 1);
    assert!(
        back.warnings[0].contains("results.jsonl:3: incomplete last line"),
        "{:?}",
        back.warnings
    );
    // The next append removes the torn line.
    let w = append_row(&f, &c).unwrap();
    assert!(w[0].contains("removed an incomplete last line"), "{w:?}");
    let back = read_results(&f).unwrap();
    assert_eq!(back.rows, vec![a.clone(), b.clone(), c.clone()]);
    assert!(back.warnings.is_empty());
    // A complete last line without its newline gets one.
    let text = std::fs::read_to_string(&f).unwrap();
    std::fs::write(&f, text.trim_end()).unwrap();
    assert!(append_row(&f, &a).unwrap().is_empty());
    assert_eq!(read_results(&f).unwrap().rows.len(), 4);
    // A bad line in the middle is an error naming the line.
    let text = std::fs::read_to_string(&f).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[1] = "{oops";
    std::fs::write(&f, lines.join("\n") + "\n").unwrap();
    let e = read_results(&f).unwrap_err().to_string();
    assert!(e.contains("results.jsonl: line 2"), "{e}");
}

#[test]
fn first_session_rows_stay_readable() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/experiment/v1");
    let r = read_results(&dir.join("results.jsonl")).unwrap();
    assert_eq!((r.rows.len(), r.legacy.len()), (0, 36));
    let cfg: v1::ExperimentConfig =
        serde_json::from_str(&std::fs::read_to_string(dir.join("experiment.json")).unwrap())
            .unwrap();
    let t = v1::table(&cfg, &r.legacy);
    assert!(
        t.contains("| LCSD | 63.0 ± 2.6 (n=3) | 67.8 ± 8.2 |"),
        "{t}"
    );
    // Its `lisa` rows are Diffusion-LISA, without LISA's numbers beside them.
    assert!(
        t.contains("| Diffusion-LISA | 61.7 ± 3.1 (n=3) | - |"),
        "{t}"
    );
    // The committed protocol resolves, with the planned cells of issue 9.
    let p = Protocol::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_PROTOCOL)).unwrap();
    assert_eq!(p.planned_seeds(l("GoToSeq"), "lcsd"), 5);
    assert_eq!(p.planned_seeds(l("SynthSeq"), "diffusion-lisa-init"), 3);
    assert_eq!(p.planned_seeds(l("BossLevel"), "lcsd-no-reinit"), 3);
    assert_eq!(p.planned_seeds(l("GoToSeq"), "lcsd-no-reinit"), 0);
    assert_eq!(p.protocol.eval_episodes, 500);
}

#[test]
fn readme_block_is_replaced_between_markers() {
    let text = format!("# T\n\nbefore\n{TABLE_BEGIN}\nold table\nold line\n{TABLE_END}\nafter\n");
    let new = replace_between_markers(&text, "| new |\n").unwrap();
    assert_eq!(
        new,
        format!("# T\n\nbefore\n{TABLE_BEGIN}\n| new |\n{TABLE_END}\nafter\n")
    );
    // Idempotent, and a block without its newline gets one.
    assert_eq!(replace_between_markers(&new, "| new |").unwrap(), new);
    assert!(replace_between_markers("no markers\n", "x")
        .unwrap_err()
        .contains("not both"));
    let swapped = format!("{TABLE_END}\n{TABLE_BEGIN}\n");
    assert!(replace_between_markers(&swapped, "x")
        .unwrap_err()
        .contains("before"));
    let twice = format!("{TABLE_BEGIN}\n{TABLE_END}\n{TABLE_BEGIN}\n{TABLE_END}\n");
    assert!(replace_between_markers(&twice, "x")
        .unwrap_err()
        .contains("more than once"));
    // On a file: replaced in place; a file without markers is left alone.
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("README.md");
    std::fs::write(&f, &text).unwrap();
    update_readme(&f, "| new |\n").unwrap();
    assert_eq!(std::fs::read_to_string(&f).unwrap(), new);
    std::fs::write(&f, "plain\n").unwrap();
    assert!(update_readme(&f, "x").is_err());
    assert_eq!(std::fs::read_to_string(&f).unwrap(), "plain\n");
    assert!(!dir.path().join("README.md.tmp").exists());
}

#[test]
fn metrics_digest_sums_sessions() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("metrics.jsonl");
    std::fs::write(
        &f,
        concat!(
            "{\"iteration\":1,\"elapsed_s\":0.5,\"transitions\":200}\n",
            "{\"iteration\":10,\"elapsed_s\":5.0,\"transitions\":300}\n",
            "{\"iteration\":11,\"elapsed_s\":0.2,\"transitions\":250,\"mean_run_length\":3.5}\n",
            "{\"iteration\":20,\"elapsed_s\":4.0,\"transitions\":250}\n",
            "not json\n",
        ),
    )
    .unwrap();
    let d = metrics_digest(&f).unwrap();
    assert_eq!(d.sessions, 2);
    assert!((d.seconds - 9.0).abs() < 1e-12);
    assert_eq!(d.mean_transitions, Some(250.0));
    assert_eq!(d.transitions_total, None);
    assert_eq!(d.mean_run_length, Some(3.5));
    assert_eq!(
        metrics_digest(&dir.path().join("none")).unwrap(),
        MetricsDigest::default()
    );
}

/// Issue 10 item 9: the experiment's files are read through bounds. `results.jsonl` and a
/// run's `metrics.jsonl` one line at a time (a line over `MAX_LINE_BYTES` or a symlink to
/// `/dev/zero` refused quickly, naming the file, the line and the constant); appending
/// reads only the last line; the protocol, cached JSON and the README are read whole
/// through their limits.
#[test]
fn experiment_files_are_read_through_bounds_item9() {
    use crate::limits::MAX_LINE_BYTES;
    let quick = |f: &dyn Fn() -> String| {
        let t0 = std::time::Instant::now();
        let e = f();
        assert!(t0.elapsed().as_secs() < 10, "{:?}: {e}", t0.elapsed());
        e
    };
    let dir = tempfile::tempdir().unwrap();
    let zero = dir.path().join("zero");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let e = quick(&|| read_results(&zero).unwrap_err().to_string());
    assert!(
        e.contains(
            "zero: line 1: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"
        ),
        "{e}"
    );
    let e = quick(&|| metrics_digest(&zero).unwrap_err().to_string());
    assert!(e.contains("zero: line 1: line longer than"), "{e}");
    let e = quick(&|| Protocol::load(&zero).err().unwrap().to_string());
    assert!(
        e.contains("zero") && e.contains("MAX_CONFIG_FILE_BYTES"),
        "{e}"
    );
    let e = quick(&|| update_readme(&zero, "x").unwrap_err().to_string());
    assert!(e.contains("zero") && e.contains("MAX_README_BYTES"), "{e}");
    let e = quick(&|| read_cached::<TrainDone>(&zero).unwrap_err().to_string());
    assert!(e.contains("MAX_JSON_FILE_BYTES"), "{e}");
    assert!(read_cached::<TrainDone>(&dir.path().join("none"))
        .unwrap()
        .is_none());

    // A results file whose second line is over the limit.
    let p = plan(PROTO);
    let a = row(&p, "GoToSeq", "lcsd", 0, 1, 1);
    let f = dir.path().join("results.jsonl");
    append_row(&f, &a).unwrap();
    let good = std::fs::read(&f).unwrap();
    let mut bytes = good.clone();
    bytes.extend(std::iter::repeat_n(b' ', MAX_LINE_BYTES + 1));
    bytes.push(b'\n');
    std::fs::write(&f, &bytes).unwrap();
    let e = read_results(&f).unwrap_err().to_string();
    assert!(
        e.contains("results.jsonl: line 2: line longer than") && e.contains("MAX_LINE_BYTES"),
        "{e}"
    );
    // Appending after a last line over the limit without its newline is refused, and
    // the file is left alone; one within the limit is cut off as before.
    bytes.pop();
    std::fs::write(&f, &bytes).unwrap();
    let e = append_row(&f, &a).unwrap_err().to_string();
    assert!(
        e.contains("the last line is longer than 16777216 bytes"),
        "{e}"
    );
    assert_eq!(std::fs::read(&f).unwrap(), bytes);
    let mut torn = good.clone();
    torn.extend(std::iter::repeat_n(b'x', MAX_LINE_BYTES));
    std::fs::write(&f, &torn).unwrap();
    let w = append_row(&f, &a).unwrap();
    assert!(
        w[0].contains(&format!("incomplete last line of {MAX_LINE_BYTES} bytes")),
        "{w:?}"
    );
    assert_eq!(read_results(&f).unwrap().rows, vec![a.clone(), a.clone()]);
    // A torn first line (no newline in the file at all).
    std::fs::write(&f, "{\"form").unwrap();
    let w = append_row(&f, &a).unwrap();
    assert!(w[0].contains("incomplete last line of 6 bytes"), "{w:?}");
    assert_eq!(read_results(&f).unwrap().rows, vec![a]);
}

#[test]
fn dates() {
    assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
    assert_eq!(rfc3339(951_782_400), "2000-02-29T00:00:00Z");
    assert_eq!(rfc3339(1_700_000_000), "2023-11-14T22:13:20Z");
}

#[test]
fn random_floor_is_deterministic_and_plausible() {
    let lv = l("GoToLocal");
    let a = random_rollouts(lv, 1_000_000_000, 40, 0);
    assert_eq!(a, random_rollouts(lv, 1_000_000_000, 40, 0));
    assert_eq!(a.len(), 40);
    let c = cap_result(&a, None);
    assert!(c.success_rate < 0.9, "{c:?}");
    assert!(c.ci95[0] <= c.success_rate && c.success_rate <= c.ci95[1]);
    assert!(cap_result(&a, Some(5)).successes <= c.successes);
    for r in &a {
        assert_eq!(r.actions.len(), r.steps);
        assert!(r.steps <= r.max_steps as usize);
    }
}
