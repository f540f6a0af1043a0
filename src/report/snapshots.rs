//! Success against training length: the evaluations of a run's weight snapshots
//! (`RUN/snapshots/iter-N/eval/summary.json`, written by `lcsd train --snapshot-every` and
//! `lcsd eval --out`) as curves over optimizer steps and over training wall-clock minutes (from
//! the run's `metrics.jsonl`). The figure that chooses a training budget (issue 9's pilot).

use super::{Curve, CurvePanel, ReportError};
use std::path::{Path, PathBuf};

/// One evaluated snapshot.
#[derive(Clone, Debug, PartialEq)]
pub struct SnapshotPoint {
    pub iteration: u64,
    /// Training wall-clock seconds when the snapshot was taken (None: not in the log).
    pub elapsed_s: Option<f64>,
    /// Transitions trained on up to the snapshot, estimated from the logged batches (the mean
    /// logged batch size up to it times its iteration; None: not in the log).
    pub transitions: Option<f64>,
    pub success_rate: f64,
    pub episodes: u64,
    /// The Wilson 95% interval of the success rate (the summary's `successes` of `episodes`;
    /// None: the summary does not say how many episodes it ran).
    pub ci95: Option<(f64, f64)>,
}

fn parse_err(path: &Path, msg: impl Into<String>) -> ReportError {
    ReportError::Parse {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

/// The evaluated snapshots of one run, in iteration order (snapshots without an evaluation are
/// skipped; a run with none is an error naming it).
pub fn run_snapshots(run: &Path) -> Result<Vec<SnapshotPoint>, ReportError> {
    let root = run.join("snapshots");
    let entries = std::fs::read_dir(&root).map_err(|err| ReportError::Read {
        path: root.clone(),
        err,
    })?;
    let mut elapsed = std::collections::HashMap::new();
    // (iteration, batch transitions) of every logged line, in log order.
    let mut batches: Vec<(u64, f64)> = Vec::new();
    let log = run.join("metrics.jsonl");
    // Read one line at a time, each bounded (a long run's log is hundreds of MB); a missing or
    // unreadable log only leaves the times out, a line over the limit is refused.
    if let Ok(file) = std::fs::File::open(&log) {
        use crate::limits::{read_line_bounded, LineRead, MAX_LINE_BYTES};
        let mut reader = std::io::BufReader::new(file);
        let mut buf = Vec::new();
        // `elapsed_s` restarts from 0 when a run is resumed: add up the sittings.
        let (mut offset, mut prev) = (0.0, 0.0);
        for no in 1.. {
            match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES) {
                Ok(LineRead::Line { .. }) => {}
                Ok(LineRead::Eof) | Err(_) => break,
                Ok(LineRead::TooLong) => {
                    return Err(parse_err(
                        &log,
                        format!(
                            "line {no}: {}",
                            crate::limits::line_too_long("a metrics log")
                        ),
                    ));
                }
            }
            if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&buf) {
                if let (Some(i), Some(e)) = (v["iteration"].as_u64(), v["elapsed_s"].as_f64()) {
                    if e < prev {
                        offset += prev;
                    }
                    prev = e;
                    elapsed.insert(i, offset + e);
                }
                if let (Some(i), Some(t)) = (v["iteration"].as_u64(), v["transitions"].as_f64()) {
                    batches.push((i, t));
                }
            }
        }
    }
    let transitions_at = |it: u64| -> Option<f64> {
        let seen: Vec<f64> = batches
            .iter()
            .filter(|(i, _)| *i <= it)
            .map(|(_, t)| *t)
            .collect();
        (!seen.is_empty()).then(|| seen.iter().sum::<f64>() / seen.len() as f64 * it as f64)
    };
    let mut out = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(it) = name
            .strip_prefix("iter-")
            .and_then(|n| n.parse::<u64>().ok())
        else {
            continue;
        };
        let summary = e.path().join("eval").join("summary.json");
        let text = match crate::limits::read_json_file_bounded(&summary) {
            Ok(t) => t,
            Err(err) if err.kind() == std::io::ErrorKind::FileTooLarge => {
                return Err(parse_err(&summary, err.to_string()))
            }
            Err(_) => continue,
        };
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|err| parse_err(&summary, format!("not a JSON evaluation summary: {err}")))?;
        let rate = v["success_rate"]
            .as_f64()
            .filter(|r| (0.0..=1.0).contains(r))
            .ok_or_else(|| parse_err(&summary, "no `success_rate` in [0, 1]"))?;
        let episodes = v["episodes"].as_u64().unwrap_or(0);
        // Successes as counted, else as the rate implies (older summaries).
        let successes = v["successes"]
            .as_u64()
            .unwrap_or_else(|| (rate * episodes as f64).round() as u64);
        if successes > episodes && episodes > 0 {
            return Err(parse_err(
                &summary,
                format!("`successes` {successes} is more than `episodes` {episodes}"),
            ));
        }
        out.push(SnapshotPoint {
            iteration: it,
            elapsed_s: elapsed.get(&it).copied(),
            transitions: transitions_at(it),
            success_rate: rate,
            episodes,
            ci95: (episodes > 0)
                .then(|| crate::eval::stats::wilson(successes, episodes, crate::eval::stats::Z_95)),
        });
    }
    if out.is_empty() {
        return Err(parse_err(
            &root,
            "no evaluated snapshot (run `lcsd eval --checkpoint SNAPSHOT --out SNAPSHOT/eval`)",
        ));
    }
    out.sort_by_key(|p| p.iteration);
    Ok(out)
}

/// Three panels: success (%) against optimizer steps, against transitions trained on (which
/// puts batches of different units on one axis) and against training minutes, one curve per run
/// (named by [`super::run_label`]). Each point carries its Wilson 95% interval as an error bar
/// when every snapshot of the run says how many episodes it ran (a line through a few
/// evaluated points overstates a trend that their binomial error does not support).
pub fn snapshot_curves(runs: &[PathBuf]) -> Result<Vec<CurvePanel>, ReportError> {
    let mut by_steps = Vec::new();
    let mut by_transitions = Vec::new();
    let mut by_minutes = Vec::new();
    for run in runs {
        let pts = run_snapshots(run)?;
        let name = super::run_label(run);
        let all_bars = pts.iter().all(|p| p.ci95.is_some());
        let curve = |name: String, x: &dyn Fn(&SnapshotPoint) -> Option<f64>| {
            let kept: Vec<&SnapshotPoint> = pts.iter().filter(|p| x(p).is_some()).collect();
            Curve {
                name,
                points: kept
                    .iter()
                    .map(|p| (x(p).unwrap_or(f64::NAN), 100.0 * p.success_rate))
                    .collect(),
                intervals: if all_bars {
                    kept.iter()
                        .filter_map(|p| p.ci95.map(|(lo, hi)| (100.0 * lo, 100.0 * hi)))
                        .collect()
                } else {
                    Vec::new()
                },
            }
        };
        by_steps.push(curve(name.clone(), &|p| Some(p.iteration as f64)));
        by_transitions.push(curve(name.clone(), &|p| p.transitions.map(|t| t / 1e6)));
        by_minutes.push(curve(name, &|p| p.elapsed_s.map(|e| e / 60.0)));
    }
    let y_label = if by_steps.iter().any(|c| !c.intervals.is_empty()) {
        "success (%), Wilson 95% bars"
    } else {
        "success (%)"
    };
    Ok(vec![
        CurvePanel {
            title: "success vs optimizer steps".into(),
            y_label: y_label.into(),
            log_y: false,
            curves: by_steps,
            x_label: Some("optimizer steps".into()),
        },
        CurvePanel {
            title: "success vs transitions trained on".into(),
            y_label: y_label.into(),
            log_y: false,
            curves: by_transitions,
            x_label: Some("transitions (millions, from the logged batches)".into()),
        },
        CurvePanel {
            title: "success vs training time".into(),
            y_label: y_label.into(),
            log_y: false,
            curves: by_minutes,
            x_label: Some("training minutes (wall clock)".into()),
        },
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_are_read_in_order_with_their_times() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("BossLevel-lcsd");
        for (it, rate) in [(5000u64, 0.4), (2500, 0.25), (7500, 0.45)] {
            let e = run.join(format!("snapshots/iter-{it:08}/eval"));
            std::fs::create_dir_all(&e).unwrap();
            std::fs::write(
                e.join("summary.json"),
                format!("{{\"success_rate\": {rate}, \"episodes\": 200}}"),
            )
            .unwrap();
        }
        // A snapshot not evaluated yet is skipped.
        std::fs::create_dir_all(run.join("snapshots/iter-00010000")).unwrap();
        std::fs::write(
            run.join("metrics.jsonl"),
            concat!(
                "{\"iteration\":2500,\"elapsed_s\":30.0,\"transitions\":100}\n",
                // resumed after 40 s: the clock restarts
                "{\"iteration\":3000,\"elapsed_s\":40.0,\"transitions\":100}\n",
                "{\"iteration\":5000,\"elapsed_s\":20.0,\"transitions\":400}\n",
            ),
        )
        .unwrap();
        let pts = run_snapshots(&run).unwrap();
        assert_eq!(
            pts.iter().map(|p| p.iteration).collect::<Vec<_>>(),
            vec![2500, 5000, 7500]
        );
        assert_eq!(pts[1].elapsed_s, Some(60.0));
        assert_eq!(pts[2].elapsed_s, None);
        let panels = snapshot_curves(std::slice::from_ref(&run)).unwrap();
        assert_eq!(panels[0].curves[0].points[0], (2500.0, 25.0));
        // transitions: 2500 x 100 and 5000 x mean(100, 100, 400)
        assert_eq!(pts[0].transitions, Some(250_000.0));
        assert_eq!(pts[1].transitions, Some(1_000_000.0));
        assert_eq!(panels[1].curves[0].points[1], (1.0, 40.0));
        assert_eq!(panels[2].curves[0].points, vec![(0.5, 25.0), (1.0, 40.0)]);
        // Error bars: the Wilson 95% interval of 50 of 200 (older summaries: successes from the
        // rate), one per plotted point, around the point.
        let (lo, hi) = crate::eval::stats::wilson(50, 200, crate::eval::stats::Z_95);
        assert_eq!(pts[0].ci95, Some((lo, hi)));
        assert_eq!(panels[0].curves[0].intervals[0], (100.0 * lo, 100.0 * hi));
        assert!((19.5..20.0).contains(&(100.0 * lo)) && (31.0..31.7).contains(&(100.0 * hi)));
        for panel in &panels {
            let c = &panel.curves[0];
            assert_eq!(c.intervals.len(), c.points.len(), "{}", panel.title);
            for ((_, y), (lo, hi)) in c.points.iter().zip(&c.intervals) {
                assert!(lo < y && y < hi, "{} {lo} {y} {hi}", panel.title);
            }
        }
        // The figure draws (the whiskers are drawn in the curve's colour: the PNG differs from
        // the same figure without them).
        let with = crate::report::curves_png_bytes("t", &panels).unwrap();
        let mut bare = panels.clone();
        bare.iter_mut()
            .for_each(|p| p.curves.iter_mut().for_each(|c| c.intervals.clear()));
        assert_ne!(with, crate::report::curves_png_bytes("t", &bare).unwrap());
        // An impossible count is refused, naming the file.
        std::fs::write(
            run.join("snapshots/iter-00005000/eval/summary.json"),
            "{\"success_rate\": 0.4, \"episodes\": 10, \"successes\": 11}",
        )
        .unwrap();
        let e = run_snapshots(&run).unwrap_err().to_string();
        assert!(
            e.contains("iter-00005000") && e.contains("more than"),
            "{e}"
        );
        std::fs::write(
            run.join("snapshots/iter-00005000/eval/summary.json"),
            "{\"success_rate\": 0.4, \"episodes\": 200}",
        )
        .unwrap();
        // Bad input names the file.
        std::fs::write(
            run.join("snapshots/iter-00002500/eval/summary.json"),
            "{\"success_rate\": 7}",
        )
        .unwrap();
        let e = run_snapshots(&run).unwrap_err().to_string();
        assert!(
            e.contains("iter-00002500") && e.contains("success_rate"),
            "{e}"
        );
        assert!(run_snapshots(dir.path()).is_err());
    }

    /// Issue 10 item 9: the run's metrics log is read in bounded lines: a line over
    /// `MAX_LINE_BYTES` (or a log that is a symlink to `/dev/zero`) is refused quickly, naming
    /// the log, the line and the constant.
    #[test]
    fn snapshot_metrics_are_read_in_bounded_lines_item9() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let e = run.join("snapshots/iter-00000010/eval");
        std::fs::create_dir_all(&e).unwrap();
        std::fs::write(e.join("summary.json"), "{\"success_rate\": 0.5}").unwrap();
        std::os::unix::fs::symlink("/dev/zero", run.join("metrics.jsonl")).unwrap();
        let t0 = std::time::Instant::now();
        let err = run_snapshots(&run).unwrap_err().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(
            err.contains("metrics.jsonl: line 1: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"),
            "{err}"
        );
        std::fs::remove_file(run.join("metrics.jsonl")).unwrap();
        std::fs::write(
            run.join("metrics.jsonl"),
            b"{\"iteration\":10,\"elapsed_s\":3.0}\n\xff\n",
        )
        .unwrap();
        assert_eq!(run_snapshots(&run).unwrap()[0].elapsed_s, Some(3.0));
    }
}
