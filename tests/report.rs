//! The report figures through the public API: each PNG function writes a decodable PNG of the
//! size it announces, bad input is an error (never a panic), and `run_curves` reads a
//! hand-written metrics log.

mod common;

use common::{eval_summary_json, lcsd};
use lcsd::report::input::{read_counts_json, read_matrix_json};
use lcsd::report::{
    codebook_dimensions, codebook_png, codebook_png_bytes, curves_dimensions, curves_png,
    heatmap_dimensions, heatmap_png, heatmap_png_bytes, run_curves, CodebookChart, Curve,
    CurvePanel, Heatmap, ReportError,
};
use std::path::Path;

/// Decodes a PNG: (width, height, RGB(A) bytes).
fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = dec.read_info().expect("a PNG header");
    let mut buf = vec![0; reader.output_buffer_size().expect("a size")];
    let info = reader.next_frame(&mut buf).expect("PNG image data");
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn decode_file(path: &Path) -> (u32, u32, Vec<u8>) {
    decode(&std::fs::read(path).expect("the PNG was written"))
}

fn has_colour(rgb: &[u8], c: [u8; 3]) -> bool {
    rgb.chunks_exact(3).any(|p| p == c)
}

fn heatmap(rows: usize, cols: usize) -> Heatmap {
    Heatmap {
        title: "LCSD · GoToSeq · raw counts\nsubtitle line".into(),
        row_label: "skill code".into(),
        col_label: "instruction word".into(),
        rows: (0..rows).map(|i| format!("z{i}")).collect(),
        cols: (0..cols).map(|j| format!("word{j}")).collect(),
        values: (0..rows)
            .map(|i| (0..cols).map(|j| ((i * 7 + j * 3) % 11) as f64).collect())
            .collect(),
        value_label: "count".into(),
    }
}

#[test]
fn heatmap_writes_a_png_of_its_size() {
    let dir = tempfile::tempdir().unwrap();
    let h = heatmap(16, 30);
    let path = dir.path().join("map.png");
    heatmap_png(&path, &h).unwrap();
    let (w, ht, rgb) = decode_file(&path);
    assert_eq!((w, ht), heatmap_dimensions(&h).unwrap());
    // The colour map's ends appear (the minimum 0 and the maximum 10 are both in the matrix).
    assert!(has_colour(&rgb, [68, 1, 84]), "viridis low end drawn");
    assert!(has_colour(&rgb, [253, 231, 37]), "viridis high end drawn");
    // The bytes function renders the same picture; no temporary file is left behind.
    assert_eq!(
        std::fs::read(&path).unwrap(),
        heatmap_png_bytes(&h).unwrap()
    );
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(left.len(), 1);
    // More rows and columns: a bigger figure.
    let (w2, h2) = heatmap_dimensions(&heatmap(32, 40)).unwrap();
    assert!(w2 > w || h2 > ht);
}

#[test]
fn heatmap_small_and_probability_grids() {
    let mut h = heatmap(3, 4);
    h.values = vec![
        vec![0.5, 0.25, 0.25, 0.0],
        vec![0.0, 1.0, 0.0, 0.0],
        vec![0.1, 0.2, 0.3, 0.4],
    ];
    h.value_label = "P(word | code)".into();
    let (w, ht, _) = decode(&heatmap_png_bytes(&h).unwrap());
    assert_eq!((w, ht), heatmap_dimensions(&h).unwrap());
}

#[test]
fn heatmap_bad_input_is_an_error() {
    let mut h = heatmap(3, 4);
    h.values[1][2] = f64::NAN;
    let e = heatmap_png_bytes(&h).unwrap_err().to_string();
    assert!(
        e.contains("NaN") && e.contains("z1") && e.contains("word2"),
        "{e}"
    );

    let mut h = heatmap(3, 4);
    h.values.clear();
    h.rows.clear();
    let e = heatmap_png_bytes(&h).unwrap_err().to_string();
    assert!(e.contains("empty"), "{e}");

    let mut h = heatmap(3, 4);
    h.values[2].pop();
    let e = heatmap_png_bytes(&h).unwrap_err().to_string();
    assert!(e.contains("row 2"), "{e}");

    let mut h = heatmap(3, 4);
    h.rows.pop();
    assert!(matches!(
        heatmap_png_bytes(&h),
        Err(ReportError::Invalid(_))
    ));
}

#[test]
fn unwritable_path_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-such-folder").join("map.png");
    let e = heatmap_png(&path, &heatmap(2, 2)).unwrap_err();
    assert!(matches!(e, ReportError::Write { .. }));
    assert!(e.to_string().contains(&path.display().to_string()), "{e}");
    let e = codebook_png(&path, &chart(vec![1, 2])).unwrap_err();
    assert!(e.to_string().contains("no-such-folder"), "{e}");
    let e = curves_png(
        &path,
        "t",
        &[panel("p", false, vec![(1.0, 1.0), (2.0, 2.0)])],
    )
    .unwrap_err();
    assert!(e.to_string().contains("no-such-folder"), "{e}");
}

fn chart(counts: Vec<u64>) -> CodebookChart {
    CodebookChart {
        title: "LISA · GoToSeq · codebook usage".into(),
        counts,
        perplexity: None,
        verdict: Some("collapsed".into()),
    }
}

#[test]
fn codebook_writes_a_png_with_dead_codes_marked() {
    let dir = tempfile::tempdir().unwrap();
    let c = chart(vec![120, 0, 40, 0, 3, 77, 0, 1, 9, 0, 0, 15, 2, 0, 60, 8]);
    let path = dir.path().join("codebook.png");
    codebook_png(&path, &c).unwrap();
    let (w, h, rgb) = decode_file(&path);
    assert_eq!((w, h), codebook_dimensions(&c).unwrap());
    // Dead codes are marked in red.
    assert!(has_colour(&rgb, [200, 30, 30]), "a red dead-code mark");
    assert_eq!(
        std::fs::read(&path).unwrap(),
        codebook_png_bytes(&c).unwrap()
    );
    // 64 codes (rotated labels) render too.
    let many = chart((0..64).map(|i| (i * 37 % 13) as u64).collect());
    let (w64, _, _) = decode(&codebook_png_bytes(&many).unwrap());
    assert_eq!(w64, codebook_dimensions(&many).unwrap().0);
}

#[test]
fn codebook_bad_input_is_an_error() {
    let e = codebook_png_bytes(&chart(vec![])).unwrap_err().to_string();
    assert!(e.contains("no codes"), "{e}");
    let e = codebook_png_bytes(&chart(vec![0, 0, 0]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("zero selections"), "{e}");
    let mut c = chart(vec![1, 2]);
    c.perplexity = Some(f64::NAN);
    assert!(codebook_png_bytes(&c)
        .unwrap_err()
        .to_string()
        .contains("NaN"));
}

fn panel(title: &str, log_y: bool, points: Vec<(f64, f64)>) -> CurvePanel {
    CurvePanel {
        x_label: None,
        title: title.into(),
        y_label: "loss".into(),
        log_y,
        curves: vec![Curve {
            name: "run-a".into(),
            points,
            intervals: vec![],
        }],
    }
}

#[test]
fn curves_write_a_png_of_their_size() {
    let dir = tempfile::tempdir().unwrap();
    let loss: Vec<(f64, f64)> = (1..=60)
        .map(|i| (i as f64 * 10.0, 5.0 / (i as f64).sqrt()))
        .collect();
    let mut p = panel("total loss", true, loss.clone());
    p.curves.push(Curve {
        name: "run-b".into(),
        points: loss.iter().map(|(x, y)| (*x, y * 1.3)).collect(),
        intervals: vec![],
    });
    let panels = vec![
        p,
        panel(
            "codes used",
            false,
            (1..=60)
                .map(|i| (i as f64 * 10.0, (i % 17) as f64))
                .collect(),
        ),
        panel(
            "with a NaN",
            false,
            vec![(1.0, 1.0), (2.0, f64::NAN), (3.0, 2.0)],
        ),
    ];
    let path = dir.path().join("curves.png");
    curves_png(&path, "LCSD vs LISA · GoToSeq", &panels).unwrap();
    let (w, h, rgb) = decode_file(&path);
    assert_eq!(
        (w, h),
        curves_dimensions("LCSD vs LISA · GoToSeq", &panels).unwrap()
    );
    assert!(
        rgb.chunks_exact(3).any(|p| p[0] < 100 && p[2] > 150),
        "a blue curve"
    );
}

#[test]
fn curves_bad_input_is_an_error() {
    let e = curves_png(Path::new("unused.png"), "t", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("no panels"), "{e}");
    let all_nan = panel("nan", false, vec![(1.0, f64::NAN), (f64::NAN, 2.0)]);
    let e = curves_png(Path::new("unused.png"), "t", &[all_nan])
        .unwrap_err()
        .to_string();
    assert!(e.contains("no finite points"), "{e}");
    let non_positive_log = panel("log", true, vec![(1.0, 0.0), (2.0, -1.0)]);
    assert!(curves_png(Path::new("unused.png"), "t", &[non_positive_log]).is_err());
    assert!(!Path::new("unused.png").exists());
}

#[test]
fn run_curves_reads_metrics_logs() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("lcsd-seed0");
    let b = dir.path().join("other");
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(b.join("ckpt")).unwrap();
    std::fs::write(
        b.join("ckpt").join("checkpoint.json"),
        r#"{"method": "lisa"}"#,
    )
    .unwrap();
    std::fs::write(
        a.join("metrics.jsonl"),
        concat!(
            r#"{"iteration":1,"loss":5.0,"ddpm":1.0,"recon":0.01,"codebook":0.004,"commit":0.004,"codes_used":9,"perplexity":5.3,"mi_bits":0.1}"#,
            "\n",
            r#"{"iteration":10,"loss":null,"ddpm":0.9,"recon":0.008,"codebook":0.002,"commit":0.002,"codes_used":12,"perplexity":7.0,"mi_bits":0.2}"#,
            "\n",
            r#"{"iteration":20,"loss":4.0,"ddpm":0.8,"codebook":0.001,"commit":0.001,"codes_used":14,"perplexity":8.0,"mi_bits":0.3}"#,
            "\n",
        ),
    )
    .unwrap();
    // The second run's recon is 0 (no decoder): dropped from the log-scale panel. Its log ends
    // in a half-written line, as while training.
    std::fs::write(
        b.join("metrics.jsonl"),
        concat!(
            r#"{"iteration":1,"loss":6.0,"ddpm":1.1,"recon":0.0,"codes_used":3}"#,
            "\n",
            r#"{"iteration":10,"loss":5.5,"ddpm":1.0,"recon":0.0,"codes_used":4}"#,
            "\n",
            r#"{"iteration":20,"loss":5."#,
        ),
    )
    .unwrap();
    let panels = run_curves(&[a.clone(), b.clone()]).unwrap();
    let titles: Vec<&str> = panels.iter().map(|p| p.title.as_str()).collect();
    assert_eq!(
        titles,
        [
            "total loss",
            "diffusion loss (DDPM)",
            "language reconstruction loss",
            "VQ loss (codebook = commitment)",
            "codes used per batch",
            "codebook perplexity",
            "MI(Z; X), soft assignment τ = 1",
        ]
    );
    let total = &panels[0];
    assert!(total.log_y);
    assert_eq!(total.curves.len(), 2);
    assert_eq!(total.curves[0].name, "lcsd-seed0");
    assert_eq!(
        total.curves[0].points,
        vec![(1.0, 5.0), (20.0, 4.0)],
        "null skipped"
    );
    assert_eq!(total.curves[1].name, "other (lisa)");
    assert_eq!(
        total.curves[1].points,
        vec![(1.0, 6.0), (10.0, 5.5)],
        "torn last line skipped"
    );
    let recon = &panels[2];
    assert_eq!(recon.curves.len(), 1, "zero recon dropped on a log axis");
    assert_eq!(panels[4].curves[1].points, vec![(1.0, 3.0), (10.0, 4.0)]);
    // The panels draw.
    curves_png(&dir.path().join("c.png"), "runs", &panels).unwrap();

    // A malformed line that is not the last is an error naming the file and line.
    std::fs::write(
        b.join("metrics.jsonl"),
        "{\"iteration\":1,\"loss\":1}\nnot json\n{\"iteration\":2}\n",
    )
    .unwrap();
    let e = run_curves(std::slice::from_ref(&b))
        .unwrap_err()
        .to_string();
    assert!(e.contains("metrics.jsonl") && e.contains("line 2"), "{e}");
    // A missing log names the path.
    let e = run_curves(&[dir.path().join("nope")])
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope") && e.contains("metrics.jsonl"), "{e}");
    assert!(run_curves(&[]).is_err());
}

#[test]
fn json_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.json");
    std::fs::write(
        &m,
        r#"{"cols": ["red", "ball"], "values": [[3, 0], [1, 5]], "title": "T"}"#,
    )
    .unwrap();
    let h = read_matrix_json(&m).unwrap();
    assert_eq!(h.rows, ["z0", "z1"]);
    assert_eq!(h.value_label, "count");
    heatmap_png_bytes(&h).unwrap();
    let c = read_counts_json(&m).unwrap();
    assert_eq!(c.counts, vec![3, 6]);

    let cf = dir.path().join("c.json");
    std::fs::write(&cf, r#"{"counts": [4, 0, 2], "verdict": "ok"}"#).unwrap();
    let c = read_counts_json(&cf).unwrap();
    assert_eq!(
        (c.counts.clone(), c.verdict.as_deref()),
        (vec![4, 0, 2], Some("ok"))
    );

    std::fs::write(&cf, r#"{"cols": ["a"], "vals": []}"#).unwrap();
    let e = read_matrix_json(&cf).unwrap_err().to_string();
    assert!(e.contains("c.json"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// `lcsd report` on the command line

fn episode_line(index: usize, instruction: &str, skills: &[u32]) -> String {
    serde_json::json!({
        "index": index, "seed": 1_000_000_000u64 + index as u64, "instruction": instruction,
        "success": true, "outcome": "success", "steps": skills.len(), "return": 0.5,
        "max_steps": 64, "skills": skills, "actions": vec![2u8; skills.len()],
    })
    .to_string()
}

#[test]
fn cli_report_commands() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).display().to_string();

    // Heatmap and codebook from an evaluation's episodes (no summary.json beside them).
    std::fs::create_dir_all(dir.path().join("eval")).unwrap();
    let eps = [
        episode_line(0, "go to the red ball", &[0, 0, 1]),
        episode_line(1, "go to a blue key and go to the red door", &[2, 2, 3, 3]),
    ]
    .join("\n")
        + "\n";
    std::fs::write(dir.path().join("eval/episodes.jsonl"), eps).unwrap();
    let o = lcsd(&[
        "report",
        "heatmap",
        "--episodes",
        &d("eval/episodes.jsonl"),
        "--norm",
        "all",
        "-o",
        &d("out/map.png"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for n in ["raw", "per-code", "per-word"] {
        let (w, h, _) = decode_file(&dir.path().join(format!("out/map-{n}.png")));
        assert!(w > 200 && h > 200);
    }
    let o = lcsd(&[
        "report",
        "codebook",
        "--episodes",
        &d("eval/episodes.jsonl"),
        "--num-codes",
        "6",
        "-o",
        &d("out/cb.png"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("6 codes, 4 used"));
    decode_file(&dir.path().join("out/cb.png"));

    // Stand-alone JSON inputs.
    std::fs::write(
        dir.path().join("m.json"),
        r#"{"cols": ["red", "ball"], "values": [[3, 0], [1, 5]]}"#,
    )
    .unwrap();
    let o = lcsd(&[
        "report",
        "heatmap",
        "--json",
        &d("m.json"),
        "--norm",
        "per-word",
        "-o",
        &d("m.png"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = lcsd(&[
        "report",
        "codebook",
        "--json",
        &d("m.json"),
        "-o",
        &d("c.png"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Curves of a run folder.
    std::fs::create_dir_all(dir.path().join("run")).unwrap();
    std::fs::write(
        dir.path().join("run/metrics.jsonl"),
        "{\"iteration\":1,\"loss\":2.0,\"codes_used\":3}\n{\"iteration\":10,\"loss\":1.0,\"codes_used\":5}\n",
    )
    .unwrap();
    let o = lcsd(&["report", "curves", &d("run"), "-o", &d("curves.png")]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("2 panels, 1 run"));

    // Bad input: a clear error naming the file, exit code 2, no panic.
    std::fs::write(
        dir.path().join("bad.json"),
        "{\"cols\": [\"a\"], \"values\": [[1, 2]",
    )
    .unwrap();
    let o = lcsd(&[
        "report",
        "heatmap",
        "--json",
        &d("bad.json"),
        "-o",
        &d("bad.png"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.json") && !err.contains("panicked"),
        "{err}"
    );
    std::fs::write(dir.path().join("empty.jsonl"), "").unwrap();
    let o = lcsd(&[
        "report",
        "heatmap",
        "--episodes",
        &d("empty.jsonl"),
        "-o",
        &d("e.png"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("empty.jsonl"));
    let o = lcsd(&[
        "report",
        "heatmap",
        "--json",
        &d("m.json"),
        "--norm",
        "sideways",
        "-o",
        &d("x.png"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("per-code"));
}

/// Issue 10 item 1: a ragged `--json` matrix and a `--summary` whose skill-word map is smaller
/// than its `num_codes`/`words` are errors naming the file (exit 2), never a panic.
#[test]
fn ragged_heatmap_inputs_are_errors_item1() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).display().to_string();
    let refused = |o: &std::process::Output, file: &str, what: &str| {
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains(file) && err.contains(what) && !err.contains("panicked"),
            "{err}"
        );
    };
    // Fewer rows of values than row labels, a row shorter than the columns, a longer one.
    for (name, json, what) in [
        (
            "short.json",
            r#"{"rows":["a","b"],"cols":["x","y"],"values":[[1,2]]}"#,
            "2 labels but \"values\" has 1 rows",
        ),
        (
            "ragged.json",
            r#"{"cols":["x","y"],"values":[[1,2],[3]]}"#,
            "row 1 has 1 values for 2 column labels",
        ),
        (
            "long.json",
            r#"{"cols":["x"],"values":[[1,2]]}"#,
            "row 0 has 2 values for 1 column labels",
        ),
    ] {
        std::fs::write(dir.path().join(name), json).unwrap();
        let e = read_matrix_json(&dir.path().join(name))
            .unwrap_err()
            .to_string();
        assert!(e.contains(name) && e.contains(what), "{e}");
        for extra in [&[][..], &["--used-codes-only"][..]] {
            let mut args = vec!["report", "heatmap", "--json"];
            let (p, o) = (d(name), d("m.png"));
            args.extend([p.as_str(), "-o", o.as_str()]);
            args.extend(extra);
            refused(&lcsd(&args), name, what);
        }
        let (p, o) = (d(name), d("c.png"));
        refused(
            &lcsd(&["report", "codebook", "--json", &p, "-o", &o]),
            name,
            what,
        );
    }

    // A summary: accepted as written, refused once its map is cut short.
    let summary = eval_summary_json(|_| {});
    let write = |v: &serde_json::Value| {
        std::fs::write(dir.path().join("summary.json"), v.to_string()).unwrap()
    };
    let (s, o) = (d("summary.json"), d("s.png"));
    let heat = || lcsd(&["report", "heatmap", "--summary", &s, "-o", &o]);
    write(&summary);
    let ok = heat();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    for (ptr, cut, what) in [
        (
            "/skill_word_map/counts",
            serde_json::json!([[3, 0]]),
            "skill_word_map.counts has 1 rows but skill_word_map.num_codes is 3",
        ),
        (
            "/skill_word_map/counts",
            serde_json::json!([[3, 0], [1], [0, 0]]),
            "skill_word_map.counts[1] has 1 counts for 2 words",
        ),
        (
            "/codebook/counts",
            serde_json::json!([3]),
            "codebook.counts has 1 entries but skill_word_map.num_codes is 3",
        ),
    ] {
        let mut bad = summary.clone();
        *bad.pointer_mut(ptr).unwrap() = cut;
        write(&bad);
        refused(&heat(), "summary.json", what);
        refused(
            &lcsd(&["report", "codebook", "--summary", &s, "-o", &o]),
            "summary.json",
            what,
        );
    }
}

/// Issue 12 item 8: the heatmap's margins are sized to its longest labels (measured with the
/// glyph backend that draws them): longer word labels make it taller, longer code labels wider,
/// by at least the extra text's width, so no label is clipped at the figure's edge; the colour
/// bar's label names the unit.
#[test]
fn heatmap_margins_grow_with_label_length_item8() {
    let base = heatmap(4, 6);
    let (w0, h0) = heatmap_dimensions(&base).unwrap();
    let mut long_words = base.clone();
    long_words.cols[2] = "counterclockwise-extraordinarily".into();
    let (w1, h1) = heatmap_dimensions(&long_words).unwrap();
    assert!(
        h1 >= h0 + 150,
        "a 32-letter word needs ~200 px more: {h0} -> {h1}"
    );
    assert_eq!(w1, w0, "word labels are rotated: the width does not change");
    let mut long_codes = base.clone();
    long_codes.rows[0] = "z0 (the code chosen most often)".into();
    let (w2, h2) = heatmap_dimensions(&long_codes).unwrap();
    assert!(w2 >= w0 + 150, "{w0} -> {w2}");
    assert_eq!(h2, h0);
    // The figure still renders at its announced size with the long labels.
    let (w, h, _) = decode(&heatmap_png_bytes(&long_words).unwrap());
    assert_eq!((w, h), (w1, h1));
    // PMI maps say their unit on the colour bar and in the title.
    let m = lcsd::eval::SkillWordMap {
        num_codes: 2,
        words: vec!["and".into(), "red".into()],
        counts: vec![vec![100, 100], vec![100, 0]],
        skipped: 0,
    };
    let h = Heatmap::of_map("t", &m, lcsd::eval::MapNorm::Pmi);
    assert_eq!(h.value_label, "PMI(code; word), bits");
    assert!(
        h.values[1][1] < 0.0 && h.values[0][1] > 0.0,
        "{:?}",
        h.values
    );
}

/// The sample checkpoint on the sample dataset: `report heatmap --norm pmi`, `report
/// embeddings` and `report compare` write their PNGs, and compare refuses (exit 2, naming the
/// checkpoint and the difference) checkpoints of other levels or text encoders.
#[test]
fn cli_pmi_embeddings_and_compare_on_sample_data_item4() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).display().to_string();
    let (ck, data) = ("sample_data/ckpt-gotoseq", "sample_data/gotoseq-100");

    let o = lcsd(&[
        "report",
        "embeddings",
        "--checkpoint",
        ck,
        "--data",
        data,
        "--sample",
        "300",
        "--seed",
        "3",
        "-o",
        &d("emb.png"),
    ]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("(300 points, "), "{out}");
    assert!(out.contains("of variance"), "{out}");
    let (w, h, _) = decode_file(&dir.path().join("emb.png"));
    assert!(w > 720 && h > 720);
    // The seed fixes the sample: the same figure again.
    let o = lcsd(&[
        "report",
        "embeddings",
        "--checkpoint",
        ck,
        "--data",
        data,
        "--sample",
        "300",
        "--seed",
        "3",
        "-o",
        &d("emb2.png"),
    ]);
    assert!(o.status.success());
    assert_eq!(
        std::fs::read(dir.path().join("emb.png")).unwrap(),
        std::fs::read(dir.path().join("emb2.png")).unwrap()
    );

    let o = lcsd(&[
        "report",
        "compare",
        "--checkpoint",
        ck,
        "--checkpoint",
        ck,
        "--data",
        data,
        "-o",
        &d("cmp.png"),
    ]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("perplexity") && out.contains("top-1"), "{out}");
    let (cw, _, _) = decode_file(&dir.path().join("cmp.png"));
    assert!(cw > 2 * 500, "two columns: {cw}");

    // A copy trained "on another level", and one with another text encoder: refused.
    let edit = |name: &str, f: &dyn Fn(&mut serde_json::Value)| {
        let to = dir.path().join(name);
        common::copy_dir(&common::root().join(ck), &to);
        let meta = to.join("checkpoint.json");
        let mut v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&meta, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
        to.display().to_string()
    };
    let boss = edit("boss", &|v| {
        v["data"]["level"] = "BabyAI-BossLevel-v0".into()
    });
    let o = lcsd(&[
        "report",
        "compare",
        "--checkpoint",
        ck,
        "--checkpoint",
        &boss,
        "--data",
        data,
        "-o",
        &d("no.png"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("cannot compare") && err.contains("boss") && err.contains("BossLevel"),
        "{err}"
    );
    let enc = edit("enc", &|v| v["text_encoder"]["fingerprint"] = "0000".into());
    let o = lcsd(&[
        "report",
        "compare",
        "--checkpoint",
        ck,
        "--checkpoint",
        &enc,
        "--data",
        data,
        "-o",
        &d("no.png"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("text encoder"), "{err}");
    let o = lcsd(&[
        "report",
        "compare",
        "--checkpoint",
        ck,
        "--data",
        data,
        "-o",
        &d("no.png"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("exactly two"));
    assert!(!dir.path().join("no.png").exists());

    // The PMI heatmap of an evaluation's episodes, and `--norm all` writes all five.
    std::fs::create_dir_all(dir.path().join("eval")).unwrap();
    let eps: String = (0..30)
        .map(|i| {
            episode_line(
                i,
                if i % 2 == 0 {
                    "go to the red ball"
                } else {
                    "open the blue door"
                },
                &[(i % 2) as u32; 4],
            ) + "\n"
        })
        .collect();
    std::fs::write(dir.path().join("eval/episodes.jsonl"), eps).unwrap();
    let o = lcsd(&[
        "report",
        "heatmap",
        "--episodes",
        &d("eval/episodes.jsonl"),
        "--norm",
        "all",
        "-o",
        &d("map.png"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for n in ["raw", "per-code", "per-word", "lift", "pmi"] {
        decode_file(&dir.path().join(format!("map-{n}.png")));
    }
}
