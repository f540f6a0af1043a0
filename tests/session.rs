//! The explorer's session core on real (tiny) checkpoints trained here on the bundled sample
//! dataset: every command applied, determinism of scripts, bad input as clear error outcomes
//! that leave the session usable, the worker thread, `lcsd check`, and the headless CLI.

mod common;

use common::{copy_dir, rehash_weights};
use lcsd::model::{Method, Model, ModelConfig};
use lcsd::session::{check, quote, Command, Session, Worker, WorkerEvent};
use lcsd::train::{train, TrainConfig, TrainOptions};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command as Proc;
use std::sync::OnceLock;
use std::time::Duration;

fn sample_data() -> PathBuf {
    common::root().join("sample_data/gotoseq-100")
}

/// A run folder trained for a few iterations (shared by the tests of this file; retrained in a
/// fixed folder under the target directory on each run, so nothing piles up).
fn trained(method: Method, encoder: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("lcsd-session-{method}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut c = TrainConfig::babyai(method);
    c.max_iterations = Some(25);
    c.text_encoder = encoder.to_string();
    c.checkpoint_every = 1000;
    let out = dir.join("run");
    train(
        &TrainOptions {
            data: sample_data(),
            out: out.clone(),
            config: c,
            resume: false,
            overwrite: false,
        },
        &mut |_| {},
    )
    .unwrap();
    out.join("ckpt")
}

fn lcsd_ckpt() -> &'static Path {
    static C: OnceLock<PathBuf> = OnceLock::new();
    C.get_or_init(|| trained(Method::Lcsd, "builtin"))
}

fn lisa_ckpt() -> &'static Path {
    static C: OnceLock<PathBuf> = OnceLock::new();
    C.get_or_init(|| trained(Method::DiffusionLisa, "builtin"))
}

fn q(p: &Path) -> String {
    quote(&p.to_string_lossy())
}

fn ok(s: &mut Session, line: &str) -> Value {
    let o = s.apply_line(line);
    assert!(o.is_ok(), "{line}: {}", o.text());
    o.data
}

fn fails(s: &mut Session, line: &str, needle: &str) {
    let o = s.apply_line(line);
    assert!(!o.is_ok(), "{line} should fail");
    assert!(o.text().contains(needle), "{line}: {}", o.text());
}

fn loaded() -> Session {
    let mut s = Session::new();
    ok(&mut s, &format!("load checkpoint {}", q(lcsd_ckpt())));
    ok(&mut s, &format!("load data {}", q(&sample_data())));
    s
}

#[test]
fn every_command_works_on_a_real_checkpoint() {
    let out = tempfile::tempdir().unwrap();
    let mut s = loaded();
    assert_eq!(s.level().short_name(), "GoToSeq");
    let d = ok(&mut s, "instr \"go to the red ball\"");
    assert_eq!(d["instruction"], "go to the red ball");
    assert_ne!(d["mission"], "go to the red ball");
    let d = ok(&mut s, "instr go to the purple flamingo");
    assert_eq!(d["unknown_words"], serde_json::json!(["flamingo"]));
    ok(&mut s, "instr \"go to the red ball\"");
    let d = ok(&mut s, "step 3");
    assert_eq!(d["taken"], 3);
    assert_eq!(d["skills"].as_array().unwrap().len(), 3);
    assert!(d["skills"][0].is_u64());
    assert_eq!(s.rollout().steps.len(), 3);
    let v = s.view();
    assert_eq!(v.instruction.as_deref(), Some("go to the red ball"));
    assert_eq!(v.frame_index, 3);
    let d = ok(&mut s, "run");
    assert_ne!(d["status"], "running");
    assert!(s.rollout().outcome.is_some());
    fails(&mut s, "step", "the episode has ended");
    let d = ok(&mut s, "skills");
    assert_eq!(
        d["per_step"].as_array().unwrap().len(),
        s.rollout().steps.len()
    );
    let d = ok(&mut s, "codebook");
    assert_eq!(d["source"], "data");
    assert_eq!(d["stats"]["total"], 6892);
    let d = ok(&mut s, "codebook rollout");
    assert_eq!(
        d["stats"]["total"].as_u64().unwrap() as usize,
        s.rollout().steps.len()
    );
    let d = ok(&mut s, "recon");
    assert_eq!(d["target"], "go to the red ball");
    assert!(d["mse"].as_f64().unwrap() >= 0.0);
    assert_eq!(d["ranking"]["nearest"].as_array().unwrap().len(), 5);
    assert!(d["cosine"].as_f64().unwrap().abs() <= 1.0);
    let d = ok(&mut s, "map");
    assert!(d["words"].as_array().unwrap().iter().any(|w| w == "ball"));
    assert!(!d["words"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w == "the" || w == "go"));
    for (cmd, file) in [
        ("export heatmap {} raw", "raw.png"),
        ("export heatmap {}", "code.png"),
        ("export heatmap {} per-word", "word.png"),
        ("export codebook {}", "cb.png"),
    ] {
        let p = out.path().join(file);
        ok(&mut s, &cmd.replace("{}", &q(&p)));
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{file}");
    }
    let d = ok(&mut s, "episode 4");
    assert_eq!(d["episode"], 4);
    assert_eq!(
        d["diverged_at"],
        Value::Null,
        "re-simulation matches the recording"
    );
    let steps = d["steps"].as_u64().unwrap() as usize;
    assert_eq!(d["skills"].as_array().unwrap().len(), steps);
    let v = s.view();
    assert_eq!(v.frame_index, 0);
    assert_eq!(v.frame_count, steps + 1);
    ok(&mut s, "frame +2");
    assert_eq!(s.view().frame_index, 2);
    ok(&mut s, "frame last");
    assert_eq!(s.view().frame_index, steps);
    ok(&mut s, "episode next");
    assert_eq!(s.episode().unwrap().index, 5);
    let d = ok(&mut s, "recon");
    assert_eq!(d["source"], "episode 5");
    ok(&mut s, "show rollout");
    ok(&mut s, "sampler ddpm");
    ok(&mut s, "reset");
    ok(&mut s, "step 2");
    fails(&mut s, "sampler ddim 999", "only 50 diffusion steps");
    ok(&mut s, "sampler default");
    let p = out.path().join("snap.jsonl.gz");
    ok(&mut s, &format!("save snapshot {}", q(&p)));
    assert!(p.exists());
    let d = ok(&mut s, "status");
    assert_eq!(d["steps"], 2);
    fails(&mut s, &format!("episode {}", 100), "out of range");
}

const SCRIPT: &str = "
# determinism: the same script twice gives the same JSON
level GoToSeq
seed 7
instr \"go to a red box\"
step 5
sampler ddpm
step 3
sampler ddim 4
run
skills
codebook rollout
codebook
recon
episode 2
skills
map
frame +3
status
";

fn run_script(s: &mut Session, script: &str) -> Vec<Value> {
    script
        .lines()
        .filter(|l| !lcsd::session::is_comment(l))
        .map(|l| s.apply_line(l).to_json())
        .collect()
}

#[test]
fn a_script_gives_identical_json_twice() {
    let a = run_script(&mut loaded(), SCRIPT);
    let b = run_script(&mut loaded(), SCRIPT);
    assert!(a.iter().all(|o| o["ok"] == true), "{a:#?}");
    assert_eq!(a, b);
    // The canonical command echoed back parses to the same command.
    for o in &a {
        let line = o["command"].as_str().unwrap();
        let c: Command = lcsd::session::parse(line).unwrap();
        assert_eq!(c.to_string(), line);
    }
}

#[test]
fn the_worker_gives_the_same_outcomes_as_the_session() {
    let direct = run_script(&mut loaded(), SCRIPT);
    let mut w = Worker::spawn(loaded());
    let lines: Vec<&str> = SCRIPT
        .lines()
        .filter(|l| !lcsd::session::is_comment(l))
        .collect();
    for l in &lines {
        w.submit_line(l);
    }
    let mut got = Vec::new();
    let mut saw_ready = false;
    while got.len() < lines.len() {
        match w
            .recv_timeout(Duration::from_secs(120))
            .expect("worker answers")
        {
            WorkerEvent::Ready(_) => saw_ready = true,
            WorkerEvent::Finished { outcome, view, .. } => {
                got.push(outcome.to_json());
                assert!(!view.quit);
            }
            _ => {}
        }
    }
    assert!(saw_ready);
    assert!(!w.busy());
    assert_eq!(got, direct);
}

#[test]
fn bad_checkpoints_are_clear_errors_and_the_session_stays_usable() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = loaded();
    ok(&mut s, "step 2");
    let good = lcsd_ckpt();
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(good.join("checkpoint.json")).unwrap())
            .unwrap();

    // Weights of another shape: a model with 64-d text input under a 384-d encoder's description.
    let shapes = tmp.path().join("shapes");
    copy_dir(good, &shapes);
    let mut cfg = ModelConfig::babyai(Method::Lcsd);
    cfg.text_dim = 64;
    Model::init(&cfg, 0)
        .unwrap()
        .save(shapes.join("model.safetensors"))
        .unwrap();
    rehash_weights(&shapes);
    fails(
        &mut s,
        &format!("load checkpoint {}", q(&shapes)),
        "64-d text embeddings",
    );

    // Another text encoder than the one it was trained with (fingerprint differs).
    let enc = tmp.path().join("encoder");
    copy_dir(good, &enc);
    let mut m = meta.clone();
    m["text_encoder"]["fingerprint"] = "0".repeat(64).into();
    std::fs::write(enc.join("checkpoint.json"), m.to_string()).unwrap();
    fails(
        &mut s,
        &format!("load checkpoint {}", q(&enc)),
        "fingerprint",
    );

    // A continuous-state (LORel-style) model: not BabyAI's observation space.
    let lorel = tmp.path().join("lorel");
    copy_dir(good, &lorel);
    let mut cfg = ModelConfig::lorel(Method::Lcsd);
    cfg.text_dim = 384;
    Model::init(&cfg, 0)
        .unwrap()
        .save(lorel.join("model.safetensors"))
        .unwrap();
    rehash_weights(&lorel);
    fails(
        &mut s,
        &format!("load checkpoint {}", q(&lorel)),
        "continuous state",
    );

    // Missing weights, corrupt description, not a checkpoint at all.
    let missing = tmp.path().join("missing");
    copy_dir(good, &missing);
    std::fs::remove_file(missing.join("model.safetensors")).unwrap();
    fails(
        &mut s,
        &format!("load checkpoint {}", q(&missing)),
        "model.safetensors: missing",
    );
    let corrupt = tmp.path().join("corrupt");
    copy_dir(good, &corrupt);
    std::fs::write(corrupt.join("checkpoint.json"), "{not json").unwrap();
    fails(
        &mut s,
        &format!("load checkpoint {}", q(&corrupt)),
        "checkpoint.json",
    );
    let trunc = tmp.path().join("trunc");
    copy_dir(good, &trunc);
    std::fs::write(trunc.join("model.safetensors"), b"garbage").unwrap();
    let o = s.apply_line(&format!("load checkpoint {}", q(&trunc)));
    assert!(!o.is_ok());
    fails(
        &mut s,
        &format!("load checkpoint {}", q(tmp.path())),
        "checkpoint.json",
    );

    // Bad data, unknown commands and arguments, unwritable PNG paths.
    fails(&mut s, &format!("load data {}", q(tmp.path())), "");
    fails(&mut s, "stpe", "did you mean 'step'");
    fails(
        &mut s,
        "export heatmap /nonexistent-dir/map.png",
        "/nonexistent-dir/map.png",
    );
    fails(
        &mut s,
        "export codebook /nonexistent-dir/cb.png",
        "/nonexistent-dir/cb.png",
    );
    fails(&mut s, "export heatmap map.svg", "must end in .png");

    // The good checkpoint and the rollout are still there.
    assert_eq!(s.checkpoint().unwrap().dir, good);
    assert_eq!(s.rollout().steps.len(), 2);
    ok(&mut s, "step");
    assert_eq!(s.rollout().steps.len(), 3);
}

#[test]
fn methods_without_parts_say_so() {
    let mut s = Session::new();
    ok(&mut s, &format!("load checkpoint {}", q(lisa_ckpt())));
    ok(&mut s, &format!("load data {}", q(&sample_data())));
    ok(&mut s, "step 12");
    // LISA holds a skill for 10 steps.
    let skills: Vec<Option<u32>> = s.rollout().skills();
    assert!(skills[..10].iter().all(|k| *k == skills[0]));
    fails(&mut s, "recon", "needs a skill decoder");
    ok(&mut s, "codebook");
    ok(&mut s, "map");
}

#[test]
fn check_passes_on_the_healthy_figures_and_names_failing_checks() {
    let opts = check::CheckOptions {
        checkpoint: lcsd_ckpt().to_path_buf(),
        data: Some(sample_data()),
        episodes: 2,
        first_seed: lcsd::data::DEFAULT_EVAL_SEED_START,
        min_codes_used: Some(1),
        min_perplexity: Some(1.0),
        max_recon_mse: Some(1.0),
        min_retrieval_top1: Some(0.0),
        min_success: Some(0.0),
        ..Default::default()
    };
    let r = check::run(&opts).unwrap();
    assert!(r.passed(), "{:#?}", r.lines());
    assert_eq!(r.checks.len(), 5);
    let strict = check::CheckOptions {
        min_codes_used: Some(20),
        max_recon_mse: Some(0.0),
        ..opts.clone()
    };
    let r = check::run(&strict).unwrap();
    assert!(!r.passed());
    assert_eq!(r.failures, ["codes-used", "recon-mse"]);
    let last = r.lines().pop().unwrap();
    assert!(last.contains("FAIL (codes-used, recon-mse)"), "{last}");
    // LISA has no decoder: a reconstruction threshold cannot be met.
    let lisa = check::CheckOptions {
        checkpoint: lisa_ckpt().to_path_buf(),
        min_success: None,
        ..opts.clone()
    };
    let r = check::run(&lisa).unwrap();
    let recon = r.checks.iter().find(|c| c.name == "recon-mse").unwrap();
    assert_eq!(recon.verdict, check::Verdict::Fail);
    assert!(
        recon.detail.contains("no skill decoder"),
        "{}",
        recon.detail
    );
    // Evaluation seeds must not be training seeds.
    let e = check::run(&check::CheckOptions {
        first_seed: 0,
        ..opts
    })
    .unwrap_err();
    assert!(e.to_string().contains("training seeds"), "{e}");
}

/// Issue 12 item 7: impossible thresholds are usage errors before any work, the JSON carries the
/// overall verdict and the failures, success gates on the Wilson lower bound unless told
/// otherwise, rollouts report progress on stderr, and `--junit` writes a JUnit report.
#[test]
fn check_validates_thresholds_and_gates_on_the_lower_bound_item7() {
    let base = check::CheckOptions {
        checkpoint: lcsd_ckpt().to_path_buf(),
        data: Some(sample_data()),
        episodes: 6,
        first_seed: lcsd::data::DEFAULT_EVAL_SEED_START,
        ..Default::default()
    };
    let m = 20; // TrainConfig::babyai's codebook
    for (o, needle) in [
        (
            check::CheckOptions {
                min_codes_used: Some(m + 1),
                ..base.clone()
            },
            "codebook has 20 codes",
        ),
        (
            check::CheckOptions {
                min_perplexity: Some(m as f64 + 0.5),
                ..base.clone()
            },
            "at most 20",
        ),
        (
            check::CheckOptions {
                min_retrieval_top1: Some(4.0),
                ..base.clone()
            },
            "not a fraction",
        ),
        (
            check::CheckOptions {
                min_success: Some(-0.1),
                ..base.clone()
            },
            "not a fraction",
        ),
        (
            check::CheckOptions {
                max_recon_mse: Some(f64::NAN),
                ..base.clone()
            },
            "--max-recon-mse",
        ),
    ] {
        match check::run(&o) {
            Err(check::CheckError::Usage(msg)) => assert!(msg.contains(needle), "{msg}"),
            other => panic!("expected a usage error containing {needle:?}, got {other:?}"),
        }
    }
    // The success threshold: the point estimate passes where the lower bound does not.
    let point = check::CheckOptions {
        min_success: Some(0.0),
        success_bound: check::SuccessBound::Point,
        ..base.clone()
    };
    let r = check::run(&point).unwrap();
    let s = r.checks.iter().find(|c| c.name == "success").unwrap();
    let rate = s.value.unwrap();
    let n = 6.0;
    let k = (rate * n).round() as u64;
    let (lo, _) = lcsd::eval::wilson(k, 6, lcsd::eval::Z_95);
    assert!(lo < rate || rate == 0.0, "{lo} {rate}");
    if rate > 0.0 {
        // A threshold between the lower bound and the rate: point passes, lower fails.
        let t = (lo + rate) / 2.0;
        let p = check::run(&check::CheckOptions {
            min_success: Some(t),
            ..point.clone()
        })
        .unwrap();
        assert!(p.passed, "{:?}", p.lines());
        let l = check::run(&check::CheckOptions {
            min_success: Some(t),
            success_bound: check::SuccessBound::Lower,
            ..point.clone()
        })
        .unwrap();
        assert!(!l.passed && l.failures == ["success"], "{:?}", l.lines());
        let d = &l
            .checks
            .iter()
            .find(|c| c.name == "success")
            .unwrap()
            .detail;
        assert!(d.contains("lower bound"), "{d}");
    } else {
        // No success at all: any positive threshold fails under both bounds.
        let l = check::run(&check::CheckOptions {
            min_success: Some(0.01),
            ..point.clone()
        })
        .unwrap();
        assert!(!l.passed);
    }

    // The CLI: usage errors exit 2 naming the option; JSON has the verdict; progress on stderr;
    // JUnit written atomically.
    let ck = lcsd_ckpt().to_string_lossy().into_owned();
    let data = sample_data().to_string_lossy().into_owned();
    let (code, _, err) = lcsd_bin(
        &["check", "--checkpoint", &ck, "--min-retrieval-top1", "4"],
        "",
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--min-retrieval-top1") && err.contains("not a fraction"),
        "{err}"
    );
    let (code, _, err) = lcsd_bin(
        &["check", "--checkpoint", &ck, "--min-codes-used", "21"],
        "",
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--min-codes-used 21 cannot be met"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let junit = dir.path().join("check.xml");
    let (code, out, err) = lcsd_bin(
        &[
            "check",
            "--checkpoint",
            &ck,
            "--data",
            &data,
            "--episodes",
            "4",
            "--min-success",
            "0",
            "--min-perplexity",
            "20",
            "--json",
            "--junit",
            junit.to_str().unwrap(),
        ],
        "",
    );
    assert_eq!(code, 1, "{out}{err}");
    let v: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["passed"], false);
    assert_eq!(v["failures"], serde_json::json!(["perplexity"]));
    assert!(err.contains("check: rollouts 4/4 episodes"), "{err}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.starts_with("<?xml"), "{xml}");
    assert!(xml.contains("tests=\"5\" failures=\"1\""), "{xml}");
    assert!(
        xml.contains("<testcase classname=\"lcsd.check\" name=\"perplexity\"><failure"),
        "{xml}"
    );
    assert_eq!(xml.matches("<testcase").count(), 5, "{xml}");
}

fn lcsd_bin(args: &[&str], stdin: &str) -> (i32, String, String) {
    use std::io::Write;
    let mut child = Proc::new(env!("CARGO_BIN_EXE_lcsd"))
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn headless_cli_runs_scripts_and_checks() {
    let ck = lcsd_ckpt().to_string_lossy().into_owned();
    let data = sample_data().to_string_lossy().into_owned();
    // JSON lines, one per command (the pre-loads included), identical to the library's.
    let (code, out, err) = lcsd_bin(
        &[
            "explore",
            "--script",
            "-",
            "--json",
            "--checkpoint",
            &ck,
            "--data",
            &data,
        ],
        SCRIPT,
    );
    assert_eq!(code, 0, "{err}");
    let lines: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2 + run_script(&mut loaded(), SCRIPT).len());
    assert_eq!(lines[2..], run_script(&mut loaded(), SCRIPT)[..]);
    // The first failing command stops the script with a non-zero exit naming its line.
    let (code, out, err) = lcsd_bin(
        &["explore", "--script", "-", "--checkpoint", &ck],
        "step\nstpe 2\nstep\n",
    );
    assert_eq!(code, 1);
    assert!(
        err.contains("-:2") && err.contains("did you mean 'step'"),
        "{err}"
    );
    assert_eq!(out.matches("> step").count(), 1, "{out}");
    // Issue 12 item 10: in JSON the failing outcome names its script line too.
    let (code, out, _) = lcsd_bin(
        &["explore", "--script", "-", "--json", "--checkpoint", &ck],
        "step\nstpe 2\nstep\n",
    );
    assert_eq!(code, 1);
    let last: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(last["ok"], false, "{out}");
    assert_eq!(last["line"], 2, "{out}");
    assert_eq!(last["at"], "-:2", "{out}");
    let first: Value = serde_json::from_str(out.lines().nth(1).unwrap()).unwrap();
    assert!(
        first.get("line").is_none(),
        "successful outcomes stay as they were: {first}"
    );
    // Without a terminal, `explore` says how to run headless.
    let (code, _, err) = lcsd_bin(&["explore"], "");
    assert_eq!(code, 2);
    assert!(err.contains("--script"), "{err}");
    // check: a passing and a failing gate.
    let (code, out, _) = lcsd_bin(
        &[
            "check",
            "--checkpoint",
            &ck,
            "--data",
            &data,
            "--min-codes-used",
            "1",
        ],
        "",
    );
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains("PASS codes-used") && out.contains("check: PASS"),
        "{out}"
    );
    let (code, out, _) = lcsd_bin(
        &[
            "check",
            "--checkpoint",
            &ck,
            "--data",
            &data,
            "--min-perplexity",
            "20",
        ],
        "",
    );
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("FAIL perplexity") && out.contains("check: FAIL (perplexity)"),
        "{out}"
    );
}

#[test]
fn no_arguments_without_a_terminal_explains_the_headless_forms() {
    let (code, out, _) = lcsd_bin(&[], "");
    assert_eq!(code, 0);
    assert!(
        out.contains("explore --script") && out.contains("lcsd check"),
        "{out}"
    );
}

/// The CPU features that decide which float kernels run (candle's matmul and our fused kernels
/// dispatch on them at run time), as the golden transcript records them.
fn cpu_fingerprint() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        let f = [
            ("avx512f", std::is_x86_feature_detected!("avx512f")),
            ("avx2", std::is_x86_feature_detected!("avx2")),
            ("fma", std::is_x86_feature_detected!("fma")),
            ("f16c", std::is_x86_feature_detected!("f16c")),
        ];
        let on: Vec<&str> = f.iter().filter(|(_, on)| *on).map(|(n, _)| *n).collect();
        format!("x86_64 {}", on.join(" "))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH.to_string()
    }
}

/// Issue 11's safety net: the headless transcript of every read-only explorer command on the
/// bundled sample checkpoint and dataset is byte-identical to the committed golden file, so a
/// restructuring cannot change behaviour unseen. Floats depend on the CPU's kernels: on a CPU
/// with the features the golden was recorded with the comparison is exact; elsewhere every
/// command must still succeed with the same outcome kind and the same keys, and the exact check
/// is reported as not applicable. `LCSD_BLESS=1` rewrites the golden files (review the diff).
#[test]
fn golden_headless_transcript_on_the_sample_data() {
    let root = common::root();
    let dir = root.join("tests/fixtures/golden");
    let out = Proc::new(env!("CARGO_BIN_EXE_lcsd"))
        .current_dir(root)
        .args([
            "explore",
            "--script",
            "tests/fixtures/golden/explore-sample.script",
            "--json",
            "--checkpoint",
            "sample_data/ckpt-gotoseq",
            "--data",
            "sample_data/gotoseq-100",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = String::from_utf8(out.stdout).unwrap();
    let cpu = cpu_fingerprint();
    if std::env::var_os("LCSD_BLESS").is_some() {
        std::fs::write(dir.join("explore-sample.jsonl"), &got).unwrap();
        std::fs::write(dir.join("explore-sample.cpu"), format!("{cpu}\n")).unwrap();
        return;
    }
    let want = std::fs::read_to_string(dir.join("explore-sample.jsonl")).unwrap();
    let want_cpu = std::fs::read_to_string(dir.join("explore-sample.cpu")).unwrap();
    let parse = |t: &str| -> Vec<Value> {
        t.lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let (g, w) = (parse(&got), parse(&want));
    assert_eq!(g.len(), w.len(), "number of outcomes");
    for (a, b) in g.iter().zip(&w) {
        assert_eq!(a["command"], b["command"]);
        assert_eq!(a["ok"], b["ok"], "{}", a["command"]);
        let keys = |v: &Value| -> Vec<String> {
            v["data"]
                .as_object()
                .map(|o| o.keys().cloned().collect())
                .unwrap_or_default()
        };
        assert_eq!(keys(a), keys(b), "{}", a["command"]);
    }
    if want_cpu.trim() == cpu {
        if got != want {
            let first = g
                .iter()
                .zip(&w)
                .position(|(a, b)| a != b)
                .unwrap_or(g.len());
            panic!(
                "the headless transcript changed at outcome {first} ({}):\n got  {}\n want {}",
                w[first]["command"], g[first], w[first]
            );
        }
    } else {
        eprintln!(
            "golden transcript: exact comparison not applicable on this CPU ({cpu}; recorded on \
             {}); outcomes and keys matched",
            want_cpu.trim()
        );
    }
}

/// `code N` in a headless script (what a click on a code in the GUI sends) on the bundled sample
/// checkpoint and dataset: its report agrees with `codebook data` and with the dataset itself,
/// text and JSON; a code the checkpoint does not have is an error naming the range.
#[test]
fn a_script_asks_where_the_dataset_uses_a_code_item3() {
    let root = common::root();
    let ck = root.join("sample_data/ckpt-gotoseq");
    let mut s = Session::new();
    ok(&mut s, &format!("load checkpoint {}", q(&ck)));
    ok(&mut s, &format!("load data {}", q(&sample_data())));
    let counts: Vec<u64> =
        serde_json::from_value(ok(&mut s, "codebook data")["stats"]["counts"].clone()).unwrap();
    let top = (0..counts.len()).max_by_key(|&k| counts[k]).unwrap() as u32;
    // What the dataset says, counted here from the per-step skills.
    let skills = s.dataset_skill_ids(&mut |_| true).unwrap();
    let ds = s.dataset().unwrap();
    let mut per_instr = std::collections::BTreeMap::<String, u64>::new();
    let mut episodes = 0;
    for (ep, ks) in ds.iter().zip(&skills) {
        let n = ks.iter().filter(|&&k| k == top).count() as u64;
        if n > 0 {
            episodes += 1;
            *per_instr.entry(ep.instruction.to_string()).or_default() += n;
        }
    }
    let (ck_arg, data_arg) = (
        ck.to_string_lossy().into_owned(),
        sample_data().to_string_lossy().into_owned(),
    );
    let args = [
        "explore",
        "--script",
        "-",
        "--json",
        "--checkpoint",
        &ck_arg,
        "--data",
        &data_arg,
    ];
    let (code, out, err) = lcsd_bin(&args, &format!("code {top}\ncode 999\n"));
    assert_eq!(code, 1, "the last line fails: {err}");
    let lines: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let o = &lines[2];
    assert_eq!(o["command"], format!("code {top}"));
    assert_eq!(o["ok"], true, "{o}");
    let d = &o["data"];
    assert_eq!(d["code"], top);
    assert_eq!(
        d["steps"], counts[top as usize],
        "the steps `codebook data` counts"
    );
    assert_eq!(d["total_steps"], counts.iter().sum::<u64>());
    assert_eq!(d["episodes"], episodes);
    assert_eq!(d["distinct_instructions"], per_instr.len());
    let listed: Vec<(String, u64)> = serde_json::from_value(d["instructions"].clone()).unwrap();
    assert!(!listed.is_empty());
    for (text, n) in &listed {
        assert_eq!(per_instr.get(text), Some(n), "{text}");
    }
    assert!(
        listed.windows(2).all(|w| w[0].1 >= w[1].1),
        "most steps first"
    );
    let runs: Vec<(usize, usize, usize)> = d["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let u = |k: &str| r[k].as_u64().unwrap() as usize;
            (u("episode"), u("start"), u("len"))
        })
        .collect();
    for &(e, start, len) in &runs {
        assert!(len > 0 && skills[e][start..start + len].iter().all(|&k| k == top));
    }
    if d["total_runs"] == runs.len() {
        assert_eq!(
            runs.iter().map(|r| r.2 as u64).sum::<u64>(),
            counts[top as usize]
        );
    }
    // The text says the same.
    let text: Vec<&str> = o["lines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap())
        .collect();
    assert!(
        text[0].starts_with(&format!(
            "code {top}: {} of {} dataset steps",
            counts[top as usize],
            counts.iter().sum::<u64>()
        )),
        "{text:?}"
    );
    assert!(text.iter().any(|l| l.ends_with(&listed[0].0)), "{text:?}");
    // The same report through the library and the view.
    let lib = ok(&mut s, &format!("code {top}"));
    assert_eq!(&lib, d);
    assert_eq!(s.view().code.map(|u| u.code), Some(top));
    let bad = &lines[3];
    assert_eq!(bad["ok"], false);
    let msg = bad["data"]["error"].as_str().unwrap();
    assert!(
        msg.contains("code 999 does not exist") && msg.contains(&format!("{} codes", counts.len())),
        "{msg}"
    );
}

/// `embedding` on the bundled sample checkpoint and dataset: a seeded sample projected with
/// PCA, its figures in the lines and the JSON, the projection in the view, the same sample
/// again for the same count, and `export embedding` writing the PNG; the errors name what is
/// missing.
#[test]
fn embedding_projects_a_seeded_sample_and_exports_it_item12emb() {
    let root = common::root();
    let mut s = Session::new();
    fails(&mut s, "embedding", "embedding needs a checkpoint");
    ok(
        &mut s,
        &format!(
            "load checkpoint {}",
            q(&root.join("sample_data/ckpt-gotoseq"))
        ),
    );
    fails(&mut s, "embedding", "embedding needs a dataset");
    ok(&mut s, &format!("load data {}", q(&sample_data())));
    let d = ok(&mut s, "embedding 300");
    assert_eq!(d["points"], 300);
    assert_eq!(d["codes"], 20);
    let used = d["used"].as_u64().unwrap();
    let dead = d["dead"].as_array().unwrap().len() as u64;
    assert_eq!(used + dead, 20);
    assert!(used >= 2, "{d}");
    let ex: Vec<f64> = d["explained"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        ex[0] >= ex[1] && ex[1] > 0.0 && ex[0] + ex[1] <= 1.0 + 1e-9,
        "{ex:?}"
    );
    let v = s.view();
    let e = &v.embedding.as_ref().expect("the view holds it").embedding;
    assert_eq!(e.points.len(), 300);
    assert_eq!(e.codes.iter().filter(|c| c.dead).count() as u64, dead);
    // Every sampled point's code is one the dataset uses.
    assert!(e.points.iter().all(|p| !e.codes[p.code as usize].dead));
    let first = e.clone();
    assert_eq!(ok(&mut s, "embedding 300"), d, "seeded: the same sample");
    assert_eq!(*s.embedding_report().unwrap().embedding, *first);
    assert_ne!(
        s.apply_line("embedding 50").data["points"],
        d["points"],
        "the count is the sample's size"
    );
    let text = s.apply_line("embedding 300").text();
    assert!(
        text.contains("PC1") && text.contains("codes used"),
        "{text}"
    );

    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("emb.png");
    let x = ok(&mut s, &format!("export embedding {}", q(&png)));
    assert_eq!(x["points"], 300);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    fails(
        &mut s,
        &format!("export embedding {}", q(&tmp.path().join("emb.txt"))),
        "must end in .png",
    );
    fails(&mut s, "embedding 0", "between 1 and");
    // A new checkpoint forgets the projection.
    ok(
        &mut s,
        &format!(
            "load checkpoint {}",
            q(&root.join("sample_data/ckpt-gotoseq"))
        ),
    );
    assert!(s.view().embedding.is_none());
}

/// `compare PATH`: the loaded LCSD checkpoint beside a Diffusion-LISA one on the loaded data, in
/// two columns (codes used, perplexity, marking words, retrieval for the one with a decoder),
/// `export compare` writing the PNG, and clear errors for what cannot be compared: a missing
/// folder, a checkpoint of another level, one of another observation space, and an export
/// before any comparison.
#[test]
fn compare_puts_two_checkpoints_side_by_side_item12cmp() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = loaded();
    fails(
        &mut s,
        &format!("export compare {}", q(&tmp.path().join("c.png"))),
        "`compare PATH` first",
    );
    let d = ok(&mut s, &format!("compare {}", q(lisa_ckpt())));
    let cols = d["columns"].as_array().unwrap();
    assert_eq!(cols.len(), 2);
    assert_eq!(cols[0]["method"], "lcsd");
    assert_eq!(cols[1]["method"], "diffusion-lisa");
    for c in cols {
        let counts = c["counts"].as_array().unwrap();
        let used = counts.iter().filter(|n| n.as_u64().unwrap() > 0).count();
        assert_eq!(c["codes_used"].as_u64().unwrap() as usize, used);
        let total: u64 = counts.iter().map(|n| n.as_u64().unwrap()).sum();
        assert_eq!(total, d["steps"].as_u64().unwrap(), "every step is counted");
        assert_eq!(c["codes"].as_array().unwrap().len(), used);
        let p = c["perplexity"].as_f64().unwrap();
        assert!(p >= 1.0 && p <= used as f64 + 1e-9, "{p}");
    }
    assert!(
        cols[0]["retrieval"]["top1"].is_number(),
        "LCSD has a decoder"
    );
    assert!(cols[1]["retrieval"].is_null(), "Diffusion-LISA has none");
    let text = s.apply_line(&format!("compare {}", q(lisa_ckpt()))).text();
    assert!(
        text.contains("A: lcsd") && text.contains("B: diffusion-lisa"),
        "{text}"
    );
    assert!(
        text.contains("retrieval: no skill decoder") && text.contains("chance"),
        "{text}"
    );
    assert_eq!(s.view().compare.as_ref().unwrap().columns.len(), 2);
    let png = tmp.path().join("c.png");
    ok(&mut s, &format!("export compare {}", q(&png)));
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");

    // What cannot be compared is refused, naming the file or the difference; the last
    // comparison stays.
    let missing = tmp.path().join("nowhere");
    let o = s.apply_line(&format!("compare {}", q(&missing)));
    assert!(!o.is_ok());
    assert!(o.text().contains("nowhere"), "{}", o.text());
    let boss = tmp.path().join("boss");
    copy_dir(lisa_ckpt(), &boss);
    let mut m: Value =
        serde_json::from_str(&std::fs::read_to_string(boss.join("checkpoint.json")).unwrap())
            .unwrap();
    m["data"]["level"] = "BabyAI-BossLevel-v0".into();
    std::fs::write(boss.join("checkpoint.json"), m.to_string()).unwrap();
    let o = s.apply_line(&format!("compare {}", q(&boss)));
    assert!(
        o.text().contains("cannot compare") && o.text().contains("BossLevel"),
        "{}",
        o.text()
    );
    let lorel = tmp.path().join("lorel");
    copy_dir(lisa_ckpt(), &lorel);
    let mut cfg = ModelConfig::lorel(Method::DiffusionLisa);
    cfg.text_dim = 384;
    Model::init(&cfg, 0)
        .unwrap()
        .save(lorel.join("model.safetensors"))
        .unwrap();
    rehash_weights(&lorel);
    fails(
        &mut s,
        &format!("compare {}", q(&lorel)),
        "continuous state",
    );
    assert_eq!(s.view().compare.as_ref().unwrap().columns.len(), 2);
    // Without data there is nothing to measure both on.
    let mut bare = Session::new();
    ok(&mut bare, &format!("load checkpoint {}", q(lcsd_ckpt())));
    fails(
        &mut bare,
        &format!("compare {}", q(lisa_ckpt())),
        "compare needs a dataset",
    );
}

/// Issue 13 item 1: the explorer shows the context window a Decision Transformer reads: the
/// last K steps up to the shown frame, following the frame as it is scrubbed, in the view and
/// as the `context` command; the sampler line names the DT's action choice; a diffusion
/// checkpoint answers `context` with an error naming its method.
#[test]
fn the_dt_context_window_follows_the_frame_item13() {
    static C: OnceLock<PathBuf> = OnceLock::new();
    let dt = C.get_or_init(|| trained(Method::LcsdDt, "builtin"));
    let mut s = Session::new();
    ok(&mut s, &format!("load checkpoint {}", q(dt)));
    ok(&mut s, &format!("load data {}", q(&sample_data())));
    assert_eq!(s.view().sampler, "argmax (DT)");
    ok(&mut s, "step 14");
    let v = ok(&mut s, "context");
    assert_eq!(v["k"], 10);
    assert_eq!(v["frame"], 14);
    let rows = v["rows"].as_array().unwrap();
    let ts: Vec<u64> = rows.iter().map(|r| r["t"].as_u64().unwrap()).collect();
    assert_eq!(ts, (5..=14).collect::<Vec<u64>>());
    // The newest step is the shown frame, whose action is not taken yet; the others hold the
    // rollout's own actions and skills.
    assert_eq!(rows[9]["current"], true);
    assert!(rows[9]["action"].is_null());
    let steps = s.rollout().steps.clone();
    for r in &rows[..9] {
        let t = r["t"].as_u64().unwrap() as usize;
        assert_eq!(r["action"], steps[t].action.name(), "{r}");
        assert_eq!(r["skill"], steps[t].skill.unwrap(), "{r}");
    }
    // Scrubbing moves the window; near the start it is shorter than K.
    ok(&mut s, "frame 3");
    let w = s
        .view()
        .context
        .expect("a DT checkpoint has a context view");
    assert_eq!(
        (w.frame, w.rows.len(), w.rows[0].t, w.rows[3].action),
        (3, 4, 0, Some(steps[3].action.name()))
    );
    let text = s.apply_line("context").text();
    assert!(text.contains("lcsd-dt context at frame 3"), "{text}");

    // A diffusion checkpoint has no context window.
    let mut s = loaded();
    assert!(s.view().context.is_none());
    fails(
        &mut s,
        "context",
        "a lcsd checkpoint has a diffusion policy",
    );
}
