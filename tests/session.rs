//! The explorer's session core on real (tiny) checkpoints trained here on the bundled sample
//! dataset: every command applied, determinism of scripts, bad input as clear error outcomes
//! that leave the session usable, the worker thread, `lcsd check`, and the headless CLI.

use lcsd::model::{Method, Model, ModelConfig};
use lcsd::session::{check, quote, Command, Session, Worker, WorkerEvent};
use lcsd::train::{train, TrainConfig, TrainOptions};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command as Proc;
use std::sync::OnceLock;
use std::time::Duration;

fn sample_data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_data/gotoseq-100")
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

/// Records the current `model.safetensors` of checkpoint folder `ckpt` in its checkpoint.json,
/// as training would have: a test that swaps in other weights reaches the check after the hash.
fn rehash_weights(ckpt: &Path) {
    let path = ckpt.join("checkpoint.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["weights"] =
        serde_json::json!([lcsd::train::WeightFile::of(ckpt, "model.safetensors").unwrap()]);
    std::fs::write(&path, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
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
    assert!(s.rollout().status.is_done());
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
    assert_eq!(d["nearest"].as_array().unwrap().len(), 5);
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
        w.submit(*l);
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

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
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
        min_codes_used: Some(21),
        max_recon_mse: Some(0.0),
        ..opts.clone()
    };
    let r = check::run(&strict).unwrap();
    assert!(!r.passed());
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
    assert!(e.contains("training seeds"), "{e}");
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
            "1000",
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
