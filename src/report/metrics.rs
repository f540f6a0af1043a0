//! Training curves from run folders: [`run_curves`] builds the panels of a curves figure
//! (drawn by [`super::curves`]) from the runs' `metrics.jsonl` logs (the keys
//! `src/train/trainer.rs` writes), one line per run, named by [`run_label`].

use super::{Curve, CurvePanel, ReportError};
use std::path::{Path, PathBuf};

/// The panels of a training-curves figure: (title, y label, log y, keys whose values are plotted).
const PANELS: &[(&str, &str, bool, &str)] = &[
    ("total loss", "loss", true, "loss"),
    ("diffusion loss (DDPM)", "MSE", true, "ddpm"),
    ("language reconstruction loss", "MSE", true, "recon"),
    ("VQ loss (codebook = commitment)", "MSE", true, "codebook"),
    ("codes used per batch", "codes", false, "codes_used"),
    ("codebook perplexity", "exp H(z)", false, "perplexity"),
    ("MI(Z; X), soft assignment τ = 1", "bits", false, "mi_bits"),
    (
        "MI(Z; X), τ relative to code spread",
        "bits",
        false,
        "mi_relative_bits",
    ),
];

/// The legend name of a run folder: its name, with the method in brackets when the name does
/// not already say it (`ckpt/checkpoint.json`'s or `config.toml`'s method).
pub fn run_label(dir: &Path) -> String {
    let name = dir
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    match run_method(dir) {
        Some(m) if !name.contains(&m) => format!("{name} ({m})"),
        _ => name,
    }
}

fn run_method(dir: &Path) -> Option<String> {
    if let Ok(s) = crate::limits::read_json_file_bounded(
        &dir.join(crate::checkpoint::layout::CKPT)
            .join(crate::checkpoint::layout::META_FILE),
    ) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&s) {
            if let Some(m) = v.get("method").and_then(|m| m.as_str()) {
                return Some(m.to_string());
            }
        }
    }
    let s = crate::limits::read_to_string_bounded(
        &dir.join("config.toml"),
        crate::limits::MAX_CONFIG_FILE_BYTES,
        "MAX_CONFIG_FILE_BYTES",
    )
    .ok()?;
    let v: toml::Value = toml::from_str(&s).ok()?;
    v.get("model")?.get("method")?.as_str().map(str::to_string)
}

/// One logged iteration: its number and its keys.
type MetricsRow = (f64, serde_json::Map<String, serde_json::Value>);

/// One run's log: rows of (iteration, key -> value). The log is read one line at a time, each
/// at most [`crate::limits::MAX_LINE_BYTES`] (a log of a million iterations reads; a corrupt
/// line or a device without end is refused, naming the file, the line and the limit).
fn read_metrics(path: &Path) -> Result<Vec<MetricsRow>, ReportError> {
    use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
    let read_err = |err| ReportError::Read {
        path: path.to_path_buf(),
        err,
    };
    let parse = |line: usize, msg: String| ReportError::Parse {
        path: path.to_path_buf(),
        msg: format!("line {line}: {msg}"),
    };
    let mut reader = std::io::BufReader::new(std::fs::File::open(path).map_err(read_err)?);
    let mut buf = Vec::new();
    let mut rows = vec![];
    for no in 1.. {
        let newline =
            match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES).map_err(read_err)? {
                LineRead::Eof => break,
                LineRead::Line { newline } => newline,
                LineRead::TooLong => {
                    return Err(parse(no, crate::limits::line_too_long("a metrics log")));
                }
            };
        // A run still training may have half-written its last line.
        let partial = !newline;
        let line = match std::str::from_utf8(&buf) {
            Ok(l) => l,
            Err(_) if partial => break,
            Err(_) => return Err(parse(no, "not UTF-8 text".into())),
        };
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<serde_json::Value>(line) {
            Ok(serde_json::Value::Object(mut m)) => {
                let it = m
                    .get("iteration")
                    .and_then(|v| v.as_f64())
                    .unwrap_or((rows.len() + 1) as f64);
                // Only what a panel plots is kept: a long log holds a million rows.
                m.retain(|k, _| k == "commit" || PANELS.iter().any(|p| p.3 == k));
                rows.push((it, m));
            }
            Err(_) if partial => {}
            Ok(_) => return Err(parse(no, "expected a JSON object".into())),
            Err(e) => return Err(parse(no, e.to_string())),
        }
    }
    if rows.is_empty() {
        return Err(ReportError::Invalid(format!(
            "{}: no logged iterations (is the run just starting?)",
            path.display()
        )));
    }
    Ok(rows)
}

/// The training-curve panels of some runs, overlaid (one curve per run in each panel; legend =
/// [`run_label`], made unique with the parent folder when two runs share a name). Reads each
/// `RUN/metrics.jsonl`; missing keys and NaN values are skipped, and a panel no run has data for
/// is left out. The commitment loss gets its own panel only when it differs from the codebook
/// loss (the trainer logs both, equal in value for the standard VQ losses).
pub fn run_curves(run_dirs: &[PathBuf]) -> Result<Vec<CurvePanel>, ReportError> {
    run_curves_of(run_dirs, None)
}

/// The metric keys that [`run_curves`] can draw, in panel order.
pub fn curve_keys() -> Vec<&'static str> {
    let mut k: Vec<&str> = PANELS.iter().map(|p| p.3).collect();
    k.insert(4, "commit");
    k
}

/// [`run_curves`], keeping only the panels of the given metric keys (in [`curve_keys`]'s order)
/// when `keys` is given: for a figure of one quantity across runs, such as the MI curves.
pub fn run_curves_of(
    run_dirs: &[PathBuf],
    keys: Option<&[String]>,
) -> Result<Vec<CurvePanel>, ReportError> {
    if let Some(keys) = keys {
        let known = curve_keys();
        if keys.is_empty() {
            return Err(ReportError::Invalid(format!(
                "curves: no panel keys given (known: {})",
                known.join(", ")
            )));
        }
        if let Some(bad) = keys.iter().find(|k| !known.contains(&k.as_str())) {
            return Err(ReportError::Invalid(format!(
                "curves: unknown panel key {bad:?} (known: {})",
                known.join(", ")
            )));
        }
    }
    if run_dirs.is_empty() {
        return Err(ReportError::Invalid("curves: no run folders given".into()));
    }
    let mut labels: Vec<String> = run_dirs.iter().map(|d| run_label(d)).collect();
    for i in 0..labels.len() {
        if labels.iter().filter(|l| **l == labels[i]).count() > 1 {
            let d = &run_dirs[i];
            let parent = d
                .parent()
                .and_then(|p| p.file_name())
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            labels[i] = format!("{parent}/{}", labels[i]);
        }
    }
    for i in 0..labels.len() {
        if labels[..i].contains(&labels[i]) {
            labels[i] = format!("{} #{}", labels[i], i + 1);
        }
    }
    let runs: Vec<_> = run_dirs
        .iter()
        .map(|d| read_metrics(&d.join("metrics.jsonl")))
        .collect::<Result<_, _>>()?;

    let series = |rows: &[MetricsRow], key: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|(it, m)| m.get(key).and_then(|v| v.as_f64()).map(|v| (*it, v)))
            .filter(|(_, v)| v.is_finite())
            .collect()
    };
    let commit_differs = runs.iter().any(|rows| {
        rows.iter().any(|(_, m)| {
            match (
                m.get("codebook").and_then(|v| v.as_f64()),
                m.get("commit").and_then(|v| v.as_f64()),
            ) {
                (Some(a), Some(b)) => (a - b).abs() > 1e-9 * a.abs().max(b.abs()).max(1e-30),
                (None, Some(_)) => true,
                _ => false,
            }
        })
    });

    let mut specs: Vec<(String, String, bool, String)> = PANELS
        .iter()
        .map(|(t, y, log, key)| (t.to_string(), y.to_string(), *log, key.to_string()))
        .collect();
    if commit_differs {
        specs[3] = (
            "VQ codebook loss".into(),
            "MSE".into(),
            true,
            "codebook".into(),
        );
        specs.insert(
            4,
            (
                "VQ commitment loss".into(),
                "MSE".into(),
                true,
                "commit".into(),
            ),
        );
    }
    if let Some(keys) = keys {
        specs.retain(|s| keys.contains(&s.3));
    }
    let mut panels = vec![];
    for (title, y_label, log_y, key) in specs {
        let curves: Vec<Curve> = runs
            .iter()
            .zip(&labels)
            .map(|(rows, name)| Curve {
                name: name.clone(),
                points: series(rows, &key)
                    .into_iter()
                    .filter(|(_, v)| !log_y || *v > 0.0)
                    .collect(),
                intervals: Vec::new(),
            })
            // A series that is exactly 0 at every logged iteration is a part the method does
            // not have (the reconstruction of a method without a decoder, the codebook figures
            // of one without skills): left out, not drawn as a flat line that reads as collapse.
            .filter(|c| !c.points.is_empty() && c.points.iter().any(|(_, v)| *v != 0.0))
            .collect();
        if !curves.is_empty() {
            panels.push(CurvePanel {
                x_label: None,
                title,
                y_label,
                log_y,
                curves,
            });
        }
    }
    if panels.is_empty() {
        let wanted: Vec<String> = match keys {
            Some(k) => k.to_vec(),
            None => PANELS.iter().map(|p| p.3.to_string()).collect(),
        };
        return Err(ReportError::Invalid(format!(
            "curves: none of the runs' metrics.jsonl logs has any of the keys {}",
            wanted.join(", ")
        )));
    }
    Ok(panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 10 item 9: a run's `metrics.jsonl` is read one bounded line at a time: a long log
    /// reads, a line over `MAX_LINE_BYTES` or a symlink to `/dev/zero` is refused quickly,
    /// naming the file, the line and the constant; a half-written last line is skipped.
    #[test]
    fn metrics_are_read_in_bounded_lines_item9() {
        use crate::limits::MAX_LINE_BYTES;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.jsonl");
        let text: String = (1..=50_000)
            .map(|i| format!("{{\"iteration\":{i},\"loss\":{i}.5,\"lr\":0.1}}\n"))
            .collect();
        // Half-written, cut inside a UTF-8 character.
        let mut log = text.into_bytes();
        log.extend_from_slice(b"{\"iteration\":50001,\"lo\xc3");
        std::fs::write(&p, &log).unwrap();
        let rows = read_metrics(&p).unwrap();
        assert_eq!(rows.len(), 50_000);
        assert_eq!(rows[9].0, 10.0);
        assert_eq!(rows[9].1.get("loss").and_then(|v| v.as_f64()), Some(10.5));
        assert!(rows[9].1.get("lr").is_none(), "unplotted keys are dropped");
        // A line over the limit.
        let mut bytes = b"{\"iteration\":1,\"loss\":1}\n".to_vec();
        bytes.extend(std::iter::repeat_n(b' ', MAX_LINE_BYTES + 1));
        bytes.push(b'\n');
        std::fs::write(&p, &bytes).unwrap();
        let e = read_metrics(&p).unwrap_err().to_string();
        assert!(
            e.contains("metrics.jsonl: line 2: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"),
            "{e}"
        );
        // A device without end.
        let zero = dir.path().join("zero.jsonl");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = read_metrics(&zero).unwrap_err().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(e.contains("zero.jsonl: line 1: line longer than"), "{e}");
        // A bad line that is not the last one is still an error; a missing log too.
        std::fs::write(&p, b"{\"iteration\":1}\n\xff\n{\"iteration\":2}\n").unwrap();
        let e = read_metrics(&p).unwrap_err().to_string();
        assert!(e.contains("line 2: not UTF-8"), "{e}");
        let e = read_metrics(&dir.path().join("none.jsonl")).unwrap_err();
        assert!(matches!(e, ReportError::Read { .. }), "{e}");
    }

    /// Issue 9 item 12 (the MI figure): `--panels` keeps only the named metrics' panels, in
    /// order, and refuses unknown keys naming the known ones.
    #[test]
    fn panels_can_be_chosen_by_metric_key() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir_all(&run).unwrap();
        let log: String = (1..=20)
            .map(|i| {
                format!(
                    "{{\"iteration\":{i},\"loss\":{i}.5,\"mi_bits\":0.{i},\"mi_relative_bits\":0.{i}5}}\n"
                )
            })
            .collect();
        std::fs::write(run.join("metrics.jsonl"), log).unwrap();
        let all = run_curves(std::slice::from_ref(&run)).unwrap();
        assert_eq!(all.len(), 3);
        let keys = vec!["mi_relative_bits".to_string(), "mi_bits".to_string()];
        let mi = run_curves_of(std::slice::from_ref(&run), Some(&keys)).unwrap();
        let titles: Vec<&str> = mi.iter().map(|p| p.title.as_str()).collect();
        assert_eq!(
            titles,
            [
                "MI(Z; X), soft assignment τ = 1",
                "MI(Z; X), τ relative to code spread"
            ]
        );
        let e = run_curves_of(std::slice::from_ref(&run), Some(&["mi".to_string()]))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unknown panel key \"mi\"") && e.contains("mi_bits"),
            "{e}"
        );
        let e = run_curves_of(std::slice::from_ref(&run), Some(&["recon".to_string()]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("has any of the keys recon"), "{e}");
        // Issue 12 item 9: a method without skills logs its codebook figures as 0: that run's
        // series is left out of those panels, while its real series stay.
        let plain = dir.path().join("plain");
        std::fs::create_dir_all(&plain).unwrap();
        let log: String = (1..=20)
            .map(|i| {
                format!("{{\"iteration\":{i},\"loss\":{i}.5,\"mi_bits\":0.0,\"perplexity\":0.0}}\n")
            })
            .collect();
        std::fs::write(plain.join("metrics.jsonl"), log).unwrap();
        let both = run_curves(&[run.clone(), plain.clone()]).unwrap();
        let names = |title: &str| -> Vec<usize> {
            both.iter()
                .filter(|p| p.title == title)
                .map(|p| p.curves.len())
                .collect()
        };
        assert_eq!(names("total loss"), [2]);
        assert_eq!(names("MI(Z; X), soft assignment τ = 1"), [1]);
        assert!(both.iter().all(|p| p.title != "codebook perplexity"));
    }
}
