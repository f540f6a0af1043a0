//! The `lcsd` binary as a user runs it: replay, snapshot, gen, data info, and bad input.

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

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/snapshots")
        .join(name)
}

#[test]
fn replay_passes_on_the_detailed_fixtures() {
    let files: Vec<String> = [
        "GoToLocal",
        "PutNextLocal",
        "Pickup",
        "GoToSeq",
        "SynthSeq",
        "BossLevel",
    ]
    .iter()
    .map(|l| {
        fixture(&format!("{l}.detailed.jsonl.gz"))
            .display()
            .to_string()
    })
    .collect();
    let mut args = vec!["babyai", "replay"];
    args.extend(files.iter().map(String::as_str));
    let o = lcsd(&args);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("BabyAI-BossLevel-v0") && t.contains("all 72 records match"),
        "{t}"
    );
}

#[test]
fn replay_reports_the_first_divergence_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let src = std::fs::read(fixture("GoToSeq.detailed.jsonl.gz")).unwrap();
    let mut s = String::new();
    use std::io::Read;
    flate2::read::GzDecoder::new(&src[..])
        .read_to_string(&mut s)
        .unwrap();
    let line = s
        .lines()
        .find(|l| l.contains("\"num_steps\": 1") || l.len() > 20_000)
        .unwrap();
    let mut v: serde_json::Value = serde_json::from_str(line).unwrap();
    // Change the 3rd recorded action (and its step) so that our bot disagrees at step 3.
    let a = v["actions"][2].as_u64().unwrap();
    let other = if a == 2 { 1 } else { 2 };
    v["actions"][2] = other.into();
    v["steps"][2]["action"] = other.into();
    let path = dir.path().join("edited.jsonl");
    std::fs::write(&path, format!("{v}\n{line}\n")).unwrap();
    let o = lcsd(&["babyai", "replay", path.to_str().unwrap()]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(1), "{t}");
    assert!(
        t.contains("edited.jsonl:1:") && t.contains("step 3: action: expected"),
        "{t}"
    );
    assert!(t.contains("1 of 2 records diverge"), "{t}");
    // With the recorded actions the environment still follows the record until the image differs.
    let o = lcsd(&[
        "babyai",
        "replay",
        "--actions",
        "recorded",
        path.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
}

#[test]
fn malformed_records_name_the_file_line_and_problem() {
    let cases = [
        ("unknown_colour.jsonl", "unknown colour 'pink'"),
        ("unknown_colour_index.jsonl", "unknown colour index 7"),
        ("agent_in_wall.jsonl", "inside a wall"),
        (
            "ragged_grid.jsonl",
            "ragged: column 3 has 7 cells, expected height 8",
        ),
        ("truncated.jsonl.gz", "truncated gzip"),
        (
            "invalid_json.jsonl",
            "invalid_json.jsonl:2: not a valid snapshot record",
        ),
        ("missing_field.jsonl", "missing field `grid_enc`"),
    ];
    for (file, needle) in cases {
        let p = fixture(&format!("bad/{file}"));
        let o = lcsd(&["babyai", "replay", p.to_str().unwrap()]);
        let t = text(&o);
        assert!(!o.status.success(), "{file}: {t}");
        assert!(
            t.contains(file),
            "{file}: message does not name the file: {t}"
        );
        assert!(t.contains(needle), "{file}: expected '{needle}' in: {t}");
        assert!(!t.contains("panicked"), "{file}: {t}");
    }
}

#[test]
fn unknown_level_is_a_clear_error() {
    let o = lcsd(&["babyai", "snapshot", "--level", "Bosslevel"]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(
        t.contains("unknown BabyAI level 'Bosslevel'; did you mean 'BossLevel'?"),
        "{t}"
    );
    let o = lcsd(&["gen", "--level", "NoSuchLevel", "--out", "/nonexistent"]);
    assert!(text(&o).contains("unknown BabyAI level 'NoSuchLevel'"));
}

#[test]
fn snapshot_writes_records_that_replay() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("boss.jsonl.gz");
    let o = lcsd(&[
        "babyai",
        "snapshot",
        "--level",
        "BossLevel",
        "--seed",
        "7",
        "--count",
        "3",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = lcsd(&["babyai", "replay", out.to_str().unwrap()]);
    assert!(text(&o).contains("all 3 records match"), "{}", text(&o));
}

#[test]
fn gen_is_deterministic_across_thread_counts_and_info_summarises() {
    let dir = tempfile::tempdir().unwrap();
    let mut hashes = Vec::new();
    for threads in ["1", "2"] {
        let out = dir.path().join(format!("ds{threads}"));
        let o = lcsd(&[
            "gen",
            "--level",
            "GoToLocal",
            "--episodes",
            "60",
            "--seed",
            "100",
            "--threads",
            threads,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(m["num_episodes"], 60);
        hashes.push(m["data_sha256"].as_str().unwrap().to_string());
    }
    assert_eq!(hashes[0], hashes[1]);
    let ds = dir.path().join("ds1");
    let o = lcsd(&["data", "info", ds.to_str().unwrap()]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("BabyAI-GoToLocal-v0") && t.contains("go to OBJ"),
        "{t}"
    );
    // A second gen into the same directory refuses without --overwrite.
    let o = lcsd(&[
        "gen",
        "--level",
        "GoToLocal",
        "--episodes",
        "5",
        "--out",
        ds.to_str().unwrap(),
    ]);
    assert!(text(&o).contains("--overwrite"), "{}", text(&o));
    // A corrupted data file is reported with the file name.
    let data = ds.join("data.safetensors");
    let mut bytes = std::fs::read(&data).unwrap();
    let n = bytes.len();
    bytes[n - 10] ^= 0xff;
    std::fs::write(&data, bytes).unwrap();
    let o = lcsd(&["data", "info", ds.to_str().unwrap()]);
    let t = text(&o);
    assert!(!o.status.success() && t.contains("data.safetensors"), "{t}");
    let o = lcsd(&["data", "info", dir.path().join("missing").to_str().unwrap()]);
    assert!(
        !o.status.success() && text(&o).contains("manifest.json"),
        "{}",
        text(&o)
    );
}
