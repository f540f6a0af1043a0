//! The `lcsd` binary as a user runs it: replay, snapshot, gen, data info, and bad input.

mod common;

use common::{lcsd, lcsd_command, limit_file_size, rehash_weights, root, text, KillOnDrop};
use std::path::{Path, PathBuf};
use std::process::Output;

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures/snapshots").join(name)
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

/// Issue 10 item 4: a `gen --overwrite` that fails while writing (here: the file size limit, as
/// a full disk would; once as an error, once as a kill by SIGXFSZ) leaves the old dataset whole.
#[test]
fn failed_gen_overwrite_keeps_the_old_dataset_item4() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    let gen = |episodes: &str, limit: Option<(u64, bool)>| {
        let mut c = lcsd_command();
        c.args(["gen", "--level", "GoToLocal", "--episodes", episodes])
            .args(["--threads", "1", "--overwrite", "--out"])
            .arg(&ds)
            .current_dir(dir.path());
        if let Some((bytes, kill)) = limit {
            limit_file_size(&mut c, bytes, kill);
        }
        c.output().expect("run lcsd")
    };
    let o = gen("5", None);
    assert!(o.status.success(), "{}", text(&o));
    let manifest = std::fs::read(ds.join("manifest.json")).unwrap();
    let data = std::fs::read(ds.join("data.safetensors")).unwrap();
    assert!(data.len() > 2000 && manifest.len() < 16_000);
    for kill in [false, true] {
        // 200 episodes are far more than 16 kB: the new data file cannot be written.
        let o = gen("200", Some((16_000, kill)));
        assert!(!o.status.success(), "kill={kill}: {}", text(&o));
        assert_eq!(std::fs::read(ds.join("manifest.json")).unwrap(), manifest);
        assert_eq!(std::fs::read(ds.join("data.safetensors")).unwrap(), data);
        lcsd::data::Dataset::open(&ds).expect("the old dataset still opens, hash verified");
        if !kill {
            let t = text(&o);
            assert!(t.contains("data.safetensors"), "{t}");
            let left: Vec<_> = std::fs::read_dir(&ds)
                .unwrap()
                .map(|e| e.unwrap().file_name())
                .filter(|n| n.to_string_lossy().contains(".tmp"))
                .collect();
            assert!(left.is_empty(), "temporary files left: {left:?}");
        }
    }
    // And an overwrite that succeeds replaces it.
    let o = gen("7", None);
    assert!(o.status.success(), "{}", text(&o));
    assert_ne!(std::fs::read(ds.join("manifest.json")).unwrap(), manifest);
    let steps = lcsd::data::Dataset::open(&ds).unwrap().len_steps();
    assert!(steps > 0);
}

/// Issue 10 item 10: the terminal UI, killed by SIGTERM or SIGHUP, gives the terminal back
/// (raw mode off, main screen) and exits 128 + the signal. Run on a pseudo-terminal.
#[cfg(feature = "tui")]
#[test]
fn tui_restores_the_terminal_on_sigterm_and_sighup_item10() {
    use std::io::Read;
    use std::os::fd::FromRawFd;
    use std::os::unix::process::{CommandExt, ExitStatusExt};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    for sig in [libc::SIGTERM, libc::SIGHUP] {
        let (mut master, mut slave) = (0, 0);
        let ws = libc::winsize {
            ws_row: 40,
            ws_col: 120,
            ws_xpixel: 0,
            ws_ypixel: 0,
        };
        // SAFETY: out-pointers to locals; no termios given (the kernel's cooked default).
        let r = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                &ws,
            )
        };
        assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
        // Not inherited by the processes other tests start meanwhile.
        for fd in [master, slave] {
            // SAFETY: setting a flag on descriptors we own.
            unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
        }
        let cooked = |fd: i32| {
            // SAFETY: tcgetattr into a zeroed termios of a descriptor we own.
            let mut t: libc::termios = unsafe { std::mem::zeroed() };
            assert_eq!(unsafe { libc::tcgetattr(fd, &mut t) }, 0);
            t.c_lflag & (libc::ICANON | libc::ECHO) == (libc::ICANON | libc::ECHO)
        };
        assert!(cooked(slave));
        // SAFETY: fresh close-on-exec duplicates, owned by the Stdio (dup2'd onto 0 and 1 in
        // the child, which clears the flag there).
        let stdio = || unsafe {
            std::process::Stdio::from_raw_fd(libc::fcntl(slave, libc::F_DUPFD_CLOEXEC, 0))
        };
        let mut cmd = lcsd_command();
        cmd.current_dir(dir.path())
            .env("TERM", "xterm")
            .stdin(stdio())
            .stdout(stdio())
            .stderr(std::process::Stdio::piped());
        // SAFETY: setsid and ioctl are async-signal-safe; the pty becomes the controlling
        // terminal, as in a terminal emulator.
        unsafe {
            cmd.pre_exec(|| {
                libc::setsid();
                libc::ioctl(0, libc::TIOCSCTTY, 0);
                Ok(())
            });
        }
        // Kills the UI if the test fails before it exits.
        let mut child = KillOnDrop(cmd.spawn().unwrap());
        drop(cmd); // closes the parent's copies of the slave
        let screen = Arc::new(Mutex::new(Vec::<u8>::new()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let reader = {
            let (screen, stop) = (screen.clone(), stop.clone());
            // SAFETY: the master descriptor is moved into the File, closed by it alone.
            let mut m = unsafe { std::fs::File::from_raw_fd(master) };
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                loop {
                    let mut p = libc::pollfd {
                        fd: master,
                        events: libc::POLLIN,
                        revents: 0,
                    };
                    // SAFETY: one pollfd of a descriptor this thread owns.
                    let ready = unsafe { libc::poll(&mut p, 1, 100) };
                    if ready <= 0 {
                        if stop.load(std::sync::atomic::Ordering::SeqCst) {
                            break;
                        }
                        continue;
                    }
                    match m.read(&mut buf) {
                        Ok(n) if n > 0 => screen.lock().unwrap().extend_from_slice(&buf[..n]),
                        _ => break,
                    }
                }
            })
        };
        let has = |s: &[u8], pat: &[u8]| s.windows(pat.len()).any(|w| w == pat);
        let t0 = Instant::now();
        while !has(&screen.lock().unwrap(), b"\x1b[?1049h") {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the UI never opened"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(300));
        assert!(
            !cooked(slave),
            "the UI did not put the terminal in raw mode"
        );
        // SAFETY: signalling our own child.
        unsafe { libc::kill(child.0.id() as i32, sig) };
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = child.0.try_wait().unwrap() {
                break s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the UI did not exit on signal {sig}"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut err = String::new();
        child
            .0
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        assert_eq!(
            (status.code(), status.signal()),
            (Some(128 + sig), None),
            "signal {sig}: {err}"
        );
        assert!(
            cooked(slave),
            "signal {sig}: the terminal was left in raw mode"
        );
        // SAFETY: closing our slave descriptor ends the reader (EIO on the master).
        unsafe { libc::close(slave) };
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
        reader.join().unwrap();
        let out = screen.lock().unwrap().clone();
        let entered = out.windows(8).position(|w| w == b"\x1b[?1049h").unwrap();
        assert!(
            has(&out[entered..], b"\x1b[?1049l"),
            "signal {sig}: the alternate screen was not left"
        );
    }
}

/// Issue 10 item 6: `lcsd check` without `--data` fails (non-zero, the loader's message) on a
/// checkpoint with a NaN weight (naming the tensor) and on one whose weights do not match the
/// SHA-256 its checkpoint.json records; the intact copy passes.
#[test]
fn check_refuses_corrupt_weights_item6() {
    let dir = tempfile::tempdir().unwrap();
    let sample = root().join("sample_data/ckpt-gotoseq");
    let ck = dir.path().join("ck");
    std::fs::create_dir(&ck).unwrap();
    for f in ["checkpoint.json", "model.safetensors"] {
        std::fs::copy(sample.join(f), ck.join(f)).unwrap();
    }
    let weights = ck.join("model.safetensors");
    let healthy = std::fs::read(&weights).unwrap();
    let ck_s = ck.to_str().unwrap();
    let check = || lcsd(&["check", "--checkpoint", ck_s, "--episodes", "1"]);

    // Record the weights' hash, as a checkpoint written now does: the intact copy passes.
    rehash_weights(&ck);
    let meta_path = ck.join("checkpoint.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    let o = check();
    assert!(o.status.success(), "{}", text(&o));

    // One flipped exponent bit: refused by the hash.
    let header = u64::from_le_bytes(healthy[..8].try_into().unwrap()) as usize;
    let mut flipped = healthy.clone();
    flipped[8 + header + 3] ^= 0x40;
    std::fs::write(&weights, &flipped).unwrap();
    let o = check();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("model.safetensors is ") && text(&o).contains("changed or is corrupt"),
        "{}",
        text(&o)
    );

    // A NaN weight in an old-style checkpoint (no hash): refused naming the tensor.
    meta.as_object_mut().unwrap().remove("weights");
    std::fs::write(&meta_path, serde_json::to_vec_pretty(&meta).unwrap()).unwrap();
    std::fs::write(&weights, &healthy).unwrap();
    let model = lcsd::model::Model::load(&weights).unwrap();
    let (name, t) = model.named_tensors().into_iter().next().unwrap();
    let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v[3] = f32::NAN;
    let bad = candle_core::Tensor::from_vec(v, t.dims(), &candle_core::Device::Cpu).unwrap();
    candle_core::Var::from_tensor(&t)
        .unwrap()
        .set(&bad)
        .unwrap();
    model.save(&weights).unwrap();
    let o = check();
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("tensor `{name}`")) && text(&o).contains("non-finite"),
        "{}",
        text(&o)
    );
}

/// `lcsd ARGS` in `cwd` with the file size limit set to `bytes`, as a full disk would stop a
/// write: SIGXFSZ ignored (the write fails, an error) or not (the process is killed).
fn lcsd_limited(cwd: &Path, args: &[&str], bytes: u64, kill: bool) -> Output {
    let mut c = lcsd_command();
    c.args(args).current_dir(cwd);
    limit_file_size(&mut c, bytes, kill);
    c.output().expect("run lcsd")
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Issue 10 item 11: a `gen` killed while writing leaves its hidden temporary data file; the
/// next `gen` into that folder removes it (the process is gone) and says so. A `gen` whose
/// write fails (the disk is full) removes its own temporary file before reporting the error.
#[test]
fn killed_gen_leftovers_are_removed_by_the_next_gen_item11() {
    let dir = tempfile::tempdir().unwrap();
    let gen = [
        "gen",
        "--level",
        "GoToLocal",
        "--threads",
        "1",
        "--out",
        "ds",
    ];
    let with = |n: &'static str| {
        let mut v = gen.to_vec();
        v.extend(["--episodes", n]);
        v
    };
    let ds = dir.path().join("ds");
    // Killed by SIGXFSZ part-way through the data file.
    let o = lcsd_limited(dir.path(), &with("200"), 16_000, true);
    assert!(!o.status.success(), "{}", text(&o));
    let left = names(&ds);
    assert_eq!(left.len(), 1, "{left:?}");
    assert!(left[0].starts_with(".data.safetensors.tmp."), "{left:?}");
    // An error instead of a kill: nothing is left, not even a 0-byte file.
    std::fs::remove_file(ds.join(&left[0])).unwrap();
    let o = lcsd_limited(dir.path(), &with("200"), 16_000, false);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("data.safetensors"), "{}", text(&o));
    assert!(names(&ds).is_empty(), "{:?}", names(&ds));
    // Killed again, then a gen that completes: the leftover is removed and reported.
    lcsd_limited(dir.path(), &with("200"), 16_000, true);
    let stale = names(&ds);
    assert_eq!(stale.len(), 1, "{stale:?}");
    let o = lcsd_command()
        .args(with("5"))
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains(&format!("removed ds/{}", stale[0])) && t.contains("no longer runs"),
        "{t}"
    );
    assert_eq!(names(&ds), ["data.safetensors", "manifest.json"]);
}

/// Issue 10 item 11: a checkpoint save that fails (the disk is full) leaves no partial
/// `ckpt.new/` and no temporary file; `--resume` into a folder that does not exist is an
/// error that creates nothing.
#[test]
fn failed_checkpoint_save_leaves_no_partial_ckpt_new_item11() {
    let dir = tempfile::tempdir().unwrap();
    let data = root().join("sample_data/gotoseq-100");
    let data_s = data.to_str().unwrap();
    // The weights (megabytes) cannot be written; config.toml and the log can.
    let args = [
        "train",
        "--data",
        data_s,
        "--out",
        "run",
        "--iterations",
        "1",
    ];
    let o = lcsd_limited(dir.path(), &args, 200_000, false);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("ckpt.new"), "{}", text(&o));
    let left = names(&dir.path().join("run"));
    assert_eq!(left, ["config.toml", "metrics.jsonl"], "{}", text(&o));
    let o = lcsd(&[
        "train",
        "--data",
        data_s,
        "--resume",
        "--iterations",
        "1",
        "--out",
        dir.path().join("missing").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("does not exist"), "{}", text(&o));
    assert!(!dir.path().join("missing").exists());
}

/// Issue 10 item 12: `gen` refuses a seed range past the largest u64 (it would wrap around to
/// seeds 0..), naming the seed and the number of episodes, before generating anything.
#[test]
fn gen_refuses_seeds_past_u64_max_item12() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let o = lcsd(&[
        "gen",
        "--level",
        "GoToLocal",
        "--seed",
        "18446744073709551610",
        "--episodes",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(
        t.contains("seed 18446744073709551610") && t.contains("episodes 10"),
        "{t}"
    );
    assert!(!out.exists());
    // The last seed itself is fine.
    let o = lcsd(&[
        "gen",
        "--level",
        "GoToLocal",
        "--seed",
        "18446744073709551613",
        "--episodes",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let m = lcsd::data::Dataset::open(&out).unwrap().manifest().clone();
    let seeds: Vec<u64> = m.seeds.iter().collect();
    assert_eq!(seeds, [18446744073709551613, 18446744073709551614]);
}

/// Issue 10 item 12: `babyai replay` compares a record's `outcome`, `num_steps`, `env_class`
/// and `level` with what the replay did and fails naming the field, expected and got.
#[test]
fn replay_checks_outcome_num_steps_env_class_and_level_item12() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("GoToLocal.detailed.jsonl.gz")).unwrap();
    let mut s = String::new();
    std::io::Read::read_to_string(&mut flate2::read::GzDecoder::new(&bytes[..]), &mut s).unwrap();
    let good: serde_json::Value = serde_json::from_str(s.lines().next().unwrap()).unwrap();
    let n = good["num_steps"].as_u64().unwrap();
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit, String); 5] = [
        (
            "outcome",
            |r| r["outcome"] = "truncated".into(),
            "outcome: expected \"truncated\", got \"success\"".into(),
        ),
        (
            "num_steps",
            |r| r["num_steps"] = (r["num_steps"].as_u64().unwrap() + 3).into(),
            format!("num_steps: expected {}, got {n}", n + 3),
        ),
        (
            "env_class",
            |r| r["env_class"] = "PutNextLocal".into(),
            "env_class: expected \"GoToLocal\"".into(),
        ),
        (
            "level (another layout)",
            |r| r["level"] = "BabyAI-BossLevel-v0".into(),
            "level: expected BabyAI-BossLevel-v0 (3x3 rooms of size 8)".into(),
        ),
        (
            "level (unknown)",
            |r| r["level"] = "BabyAI-Nope-v0".into(),
            "level: expected a BabyAI gym id".into(),
        ),
    ];
    let path = dir.path().join("r.jsonl");
    let p = path.to_str().unwrap();
    std::fs::write(&path, format!("{good}\n")).unwrap();
    for driver in ["bot", "recorded"] {
        let o = lcsd(&["babyai", "replay", "--actions", driver, p]);
        assert!(o.status.success(), "{}", text(&o));
    }
    for (name, edit, want) in cases {
        let mut r = good.clone();
        edit(&mut r);
        std::fs::write(&path, format!("{r}\n")).unwrap();
        for driver in ["bot", "recorded"] {
            let o = lcsd(&["babyai", "replay", "--actions", driver, p]);
            assert!(!o.status.success(), "{name} ({driver}): {}", text(&o));
            assert!(
                text(&o).contains(&want),
                "{name} ({driver}): want {want:?} in\n{}",
                text(&o)
            );
        }
    }
}

/// Issue 10 item 13: with an output that cannot be written (here a file where the folder
/// should be; a read-only folder behaves the same), `gen` and `eval` fail at once naming the
/// path, not after generating or rolling out everything.
#[test]
fn gen_and_eval_fail_at_once_on_an_unwritable_out_item13() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("file");
    std::fs::write(&file, "x").unwrap();
    let out = file.join("out");
    let out_s = out.to_str().unwrap();
    let t0 = std::time::Instant::now();
    // A million demonstrations would take minutes.
    let o = lcsd(&[
        "gen",
        "--level",
        "GoToLocal",
        "--episodes",
        "1000000",
        "--out",
        out_s,
    ]);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains(out_s), "{}", text(&o));
    assert!(t0.elapsed().as_secs() < 20, "gen failed late");
    let t0 = std::time::Instant::now();
    for samplers in ["ddim:10", "ddpm,ddim:10"] {
        let o = lcsd(&[
            "eval",
            "--checkpoint",
            "sample_data/ckpt-gotoseq",
            "--episodes",
            "100000",
            "--sampler",
            samplers,
            "--out",
            out_s,
        ]);
        assert!(!o.status.success(), "{}", text(&o));
        assert!(text(&o).contains(out_s), "{}", text(&o));
    }
    assert!(t0.elapsed().as_secs() < 40, "eval failed late");
    assert!(!file.join("out").exists());
}
