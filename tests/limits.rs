//! Issue 10 items 8 and 9 through the `lcsd` binary: sizes over `lcsd::limits` are errors naming
//! the key and the limit (exit 1 or 2, never an allocation abort), and no input is read without
//! bound.

mod common;

use common::{eval_summary_json, lcsd_command, root};
use std::io::{BufRead, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// The exit status, the output and the peak resident memory (KiB) of `child`, killed after
/// `limit` (then the test fails).
fn finish(mut child: Child, limit: Duration) -> (Option<i32>, String, u64) {
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let t_out = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = out.read_to_end(&mut s);
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = err.read_to_end(&mut s);
        s
    });
    let pid = child.id() as libc::pid_t;
    let t0 = Instant::now();
    let (status, rusage) = loop {
        let mut status = 0;
        // SAFETY: plain syscall on our own child; rusage is written by the kernel.
        let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut ru) };
        if r == pid {
            break (status, ru);
        }
        assert!(r == 0, "wait4 failed");
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("lcsd ran past {limit:?}: an unbounded read?");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let code = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
    let signal = libc::WIFSIGNALED(status).then(|| libc::WTERMSIG(status));
    let out = format!(
        "{}{}",
        String::from_utf8_lossy(&t_out.join().unwrap()),
        String::from_utf8_lossy(&t_err.join().unwrap())
    );
    assert!(signal.is_none(), "killed by signal {signal:?}: {out}");
    (code, out, rusage.ru_maxrss as u64)
}

fn run_bounded(args: &[&str], limit: Duration) -> (Option<i32>, String, u64) {
    let child = lcsd_command()
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run lcsd");
    finish(child, limit)
}

/// Refused: exit 1 or 2 (an error, not 134 from an abort), naming every needle.
fn refused(args: &[&str], needles: &[&str]) -> String {
    let (code, out, _) = run_bounded(args, Duration::from_secs(120));
    assert!(
        matches!(code, Some(1) | Some(2)),
        "{args:?}: exit {code:?}: {out}"
    );
    for n in needles {
        assert!(out.contains(n), "{args:?}: expected '{n}' in: {out}");
    }
    assert!(!out.contains("panicked"), "{out}");
    out
}

#[test]
fn train_refuses_the_issues_oversized_tomls_item8() {
    let dir = tempfile::tempdir().unwrap();
    let data = root().join("sample_data/gotoseq-100");
    for (name, toml, key, limit) in [
        (
            "codes",
            "[model]\nnum_codes = 100000000\n",
            "`num_codes`",
            "65536",
        ),
        (
            "encoder",
            "[model]\nencoder_hidden = [100000000, 100000000]\n",
            "`encoder_hidden[0]`",
            "65536",
        ),
        (
            "denoiser",
            "[model]\ndenoiser_widths = [1000000]\n",
            "`denoiser_widths[0]`",
            "65536",
        ),
        (
            "steps",
            "[model]\ndiffusion_steps = 1000000000\n",
            "`diffusion_steps`",
            "10000",
        ),
        (
            "skill",
            "[model]\nskill_dim = 50000000\n",
            "`skill_dim`",
            "65536",
        ),
        (
            "batch",
            "batch_transitions = 1048576\n",
            "`batch_transitions`",
            "16 GiB",
        ),
    ] {
        let p = dir.path().join(format!("{name}.toml"));
        std::fs::write(&p, toml).unwrap();
        let out = dir.path().join(format!("run-{name}"));
        refused(
            &[
                "train",
                "--config",
                p.to_str().unwrap(),
                "--data",
                data.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            &[key, limit, "lcsd::limits", &format!("{name}.toml")],
        );
        assert!(
            !out.exists(),
            "{name}: the refused run created {}",
            out.display()
        );
    }
    // A config file that never ends is cut at its limit.
    let zero = dir.path().join("zero.toml");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    refused(
        &[
            "train",
            "--config",
            zero.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--out",
            dir.path().join("run-zero").to_str().unwrap(),
        ],
        &["zero.toml", "MAX_CONFIG_FILE_BYTES"],
    );
}

#[test]
fn counts_and_threads_over_the_limits_are_refused_item8() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gen");
    let o = out.to_str().unwrap();
    // Refused while the arguments are parsed: nothing generated, nothing allocated.
    refused(
        &[
            "gen",
            "--level",
            "GoToSeq",
            "--episodes",
            "1000000000000000",
            "--out",
            o,
        ],
        &[
            "--episodes",
            "1000000000000000 exceeds the limit 10000000",
            "MAX_EPISODES",
        ],
    );
    assert!(!out.exists());
    let many = "1000000";
    let ckpt = root().join("sample_data/ckpt-gotoseq");
    let ck = ckpt.to_str().unwrap();
    for args in [
        vec!["gen", "--level", "GoToSeq", "--threads", many, "--out", o],
        vec!["eval", "--checkpoint", ck, "--threads", many],
        vec!["eval", "--checkpoint", ck, "--episodes", "1000000000000"],
        vec!["check", "--checkpoint", ck, "--episodes", "1000000000000"],
        vec!["experiment", "run", "--dry-run", "--threads", many],
        vec!["bench", "env", "--threads", &format!("1,{many}")],
        vec!["bench", "train", "--threads", many],
    ] {
        let s = refused(&args, &["exceeds the limit"]);
        assert!(s.contains("--threads") || s.contains("--episodes"), "{s}");
    }
}

#[test]
fn report_refuses_a_huge_codebook_before_allocating_item8() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).display().to_string();
    let s = d("summary.json");
    std::fs::write(
        &s,
        eval_summary_json(|v| v["skill_word_map"]["num_codes"] = 1_000_000_000u64.into())
            .to_string(),
    )
    .unwrap();
    for what in ["heatmap", "codebook"] {
        let (code, out, rss) = run_bounded(
            &["report", what, "--summary", &s, "-o", &d("x.png")],
            Duration::from_secs(60),
        );
        assert!(matches!(code, Some(1) | Some(2)), "{out}");
        assert!(
            out.contains("skill_word_map.num_codes` = 1000000000 exceeds the limit 65536"),
            "{out}"
        );
        assert!(rss < 200 * 1024, "{what}: peak RSS {rss} KiB");
    }
    // From episodes: a codebook size from --num-codes or from the skill ids.
    let line = |skills: &[u32]| {
        serde_json::json!({
            "index": 0, "seed": 1_000_000_000u64, "instruction": "go to the red ball",
            "success": true, "outcome": "success", "steps": skills.len(), "return": 0.5,
            "max_steps": 64, "skills": skills, "actions": vec![2u8; skills.len()],
        })
        .to_string()
            + "\n"
    };
    std::fs::create_dir_all(dir.path().join("a")).unwrap();
    std::fs::write(dir.path().join("a/episodes.jsonl"), line(&[0, 1])).unwrap();
    refused(
        &[
            "report",
            "heatmap",
            "--episodes",
            &d("a/episodes.jsonl"),
            "--num-codes",
            "1000000000",
            "-o",
            &d("x.png"),
        ],
        &["--num-codes` = 1000000000 exceeds the limit 65536"],
    );
    std::fs::create_dir_all(dir.path().join("b")).unwrap();
    std::fs::write(
        dir.path().join("b/episodes.jsonl"),
        line(&[0, 4_000_000_000]),
    )
    .unwrap();
    refused(
        &[
            "report",
            "codebook",
            "--episodes",
            &d("b/episodes.jsonl"),
            "-o",
            &d("x.png"),
        ],
        &["the largest skill id + 1` = 4000000001 exceeds the limit 65536"],
    );
}

#[test]
fn replay_stops_at_a_line_longer_than_the_limit_item9() {
    // The issue's case: a small .jsonl.gz whose first line is hundreds of MB of garbage.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("long.jsonl.gz");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut gz = flate2::write::GzEncoder::new(f, flate2::Compression::best());
        let chunk = vec![b'x'; 1 << 20];
        for _ in 0..400 {
            gz.write_all(&chunk).unwrap();
        }
        gz.write_all(b"\n").unwrap();
        gz.finish().unwrap();
    }
    assert!(std::fs::metadata(&p).unwrap().len() < 1 << 20);
    let (code, out, rss) = run_bounded(
        &["babyai", "replay", p.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert!(matches!(code, Some(1) | Some(2)), "{out}");
    assert!(
        out.contains("long.jsonl.gz:1: line longer than 16777216 bytes"),
        "{out}"
    );
    // Before: the whole 400 MB line was held (890 MB peak); now at most the limit.
    assert!(rss < 120 * 1024, "peak RSS {rss} KiB");
    // A plain file: the same.
    let p = dir.path().join("long.jsonl");
    std::fs::write(&p, vec![b'{'; 17 << 20]).unwrap();
    let (code, out, _) = run_bounded(
        &["babyai", "replay", p.to_str().unwrap()],
        Duration::from_secs(60),
    );
    assert!(matches!(code, Some(1) | Some(2)), "{out}");
    assert!(
        out.contains("long.jsonl:1: line longer than 16777216 bytes"),
        "{out}"
    );
}

/// Copies the files of `src` into a new folder `dst`, with `name` a symlink to /dev/zero.
fn copy_with_zero(src: &Path, dst: &Path, name: &str) -> PathBuf {
    std::fs::create_dir_all(dst).unwrap();
    for e in std::fs::read_dir(src).unwrap() {
        let e = e.unwrap();
        if e.file_name() != name {
            std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
        }
    }
    std::os::unix::fs::symlink("/dev/zero", dst.join(name)).unwrap();
    dst.to_path_buf()
}

#[test]
fn json_files_that_never_end_are_refused_quickly_item9() {
    let dir = tempfile::tempdir().unwrap();
    let data = copy_with_zero(
        &root().join("sample_data/gotoseq-100"),
        &dir.path().join("data"),
        "manifest.json",
    );
    let ckpt = copy_with_zero(
        &root().join("sample_data/ckpt-gotoseq"),
        &dir.path().join("ckpt"),
        "checkpoint.json",
    );
    let (d, c) = (data.to_str().unwrap(), ckpt.to_str().unwrap());
    for (args, file) in [
        (vec!["data", "info", d], "manifest.json"),
        (
            vec![
                "train",
                "--data",
                d,
                "--out",
                dir.path().join("r").to_str().unwrap(),
            ],
            "manifest.json",
        ),
        (
            vec!["eval", "--checkpoint", c, "--episodes", "1"],
            "checkpoint.json",
        ),
        (
            vec!["explore", "--script", "-", "--checkpoint", c],
            "checkpoint.json",
        ),
    ] {
        let (code, out, rss) = run_bounded(&args, Duration::from_secs(60));
        assert!(
            matches!(code, Some(1) | Some(2)),
            "{args:?}: {code:?} {out}"
        );
        assert!(
            out.contains(file) && out.contains("64 MiB") && out.contains("MAX_JSON_FILE_BYTES"),
            "{args:?}: {out}"
        );
        assert!(rss < 400 * 1024, "{args:?}: peak RSS {rss} KiB");
    }
}

#[test]
fn a_script_on_stdin_runs_each_line_as_it_arrives_item9() {
    let mut child = lcsd_command()
        .args(["explore", "--script", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            if tx.send(line.unwrap()).is_err() {
                break;
            }
        }
    });
    stdin.write_all(b"help\n").unwrap();
    stdin.flush().unwrap();
    // The first command's output comes while standard input is still open.
    let first = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("no output before stdin was closed: the script is read whole first");
    assert_eq!(first, "> help");
    stdin.write_all(b"quit\n").unwrap();
    drop(stdin);
    let status = child.wait().unwrap();
    assert!(status.success());
    reader.join().unwrap();

    // A line that never ends is refused at its limit, naming the line.
    let mut child = lcsd_command()
        .args(["explore", "--script", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(b"help\n");
        let _ = stdin.write_all(&vec![b'x'; 1 << 20]);
    });
    let (code, out, _) = finish(child, Duration::from_secs(60));
    writer.join().unwrap();
    assert_eq!(code, Some(1), "{out}");
    assert!(
        out.contains("-:2: line longer than 65536 bytes (MAX_SCRIPT_LINE_BYTES"),
        "{out}"
    );
}
