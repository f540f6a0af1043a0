//! The Decision-Transformer presets end to end on the bundled GoToSeq sample: `lcsd train
//! --method lang-dt|lisa|lisa-init|lcsd-dt` trains and `lcsd eval` evaluates the checkpoint,
//! `--resume` continues exactly, a checkpoint written before the DT presets, whose `lisa`
//! was the diffusion model, still opens as `diffusion-lisa` and never as the DT LISA, and a DT
//! `lisa` checkpoint written before LISA's option selector (an MLP skill encoder) is refused.

mod common;

use common::{lcsd, p, rehash_weights, root, text};
use lcsd::checkpoint::{read_checkpoint, Checkpoint};
use lcsd::model::Method;
use lcsd::train::{train, TrainConfig, TrainOptions};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn sample() -> PathBuf {
    root().join("sample_data/gotoseq-100")
}

fn train_cli(run: &Path, method: &str, iterations: &str) {
    let o = lcsd(&[
        "train",
        "--data",
        p(&sample()),
        "--method",
        method,
        "--iterations",
        iterations,
        "--out",
        p(run),
    ]);
    assert!(o.status.success(), "{method}: {}", text(&o));
}

#[test]
fn dt_presets_train_and_evaluate_end_to_end_item4() {
    let dir = tempfile::tempdir().unwrap();
    for m in Method::DT {
        let run = dir.path().join(m.name());
        train_cli(&run, m.name(), "3");
        let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
        let last: serde_json::Value =
            serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
        assert!(last["action_ce"].as_f64().unwrap() > 0.0, "{m}: {last}");
        assert_eq!(last["ddpm"], 0.0, "{m}");
        let ck = Checkpoint::open(&run).unwrap();
        assert_eq!(ck.config().method, m);
        assert!(ck.policy.is_dt());
        let o = lcsd(&[
            "eval",
            "--checkpoint",
            p(&run),
            "--level",
            "GoToLocal",
            "--episodes",
            "2",
            "--json",
        ]);
        assert!(o.status.success(), "{m}: {}", text(&o));
        let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(s["episodes"], 2, "{m}: {s}");
        assert_eq!(s["method"], m.name(), "{m}: {s}");
    }
}

/// `lcsd eval` on a DT checkpoint names the DT's action choice (the most likely action), not a
/// diffusion sampler, in its text and its JSON, and refuses `--sampler`.
#[test]
fn a_dt_evaluation_names_its_argmax_and_refuses_a_sampler_item6() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("lang-dt");
    train_cli(&run, "lang-dt", "2");
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--checkpoint", p(&run), "--episodes", "1"];
        args.extend_from_slice(extra);
        lcsd(&args)
    };
    let o = eval(&["--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["sampler_name"], "argmax (DT)", "{s}");
    let o = eval(&[]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("\nargmax (DT): 1 episodes"),
        "{}",
        text(&o)
    );
    let o = eval(&["--sampler", "ddpm"]);
    assert!(!o.status.success());
    let e = text(&o);
    assert!(
        e.contains("--sampler") && e.contains("Decision-Transformer"),
        "{e}"
    );
}

fn losses(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("elapsed_s");
            v
        })
        .collect()
}

#[test]
fn lisa_trains_its_option_selector_and_resumes_exactly_item2() {
    let dir = tempfile::tempdir().unwrap();
    let go = |out: &Path, iterations: u64, resume: bool| {
        let mut c = TrainConfig::babyai(Method::Lisa);
        c.max_iterations = Some(iterations);
        c.log_every = 1;
        train(
            &TrainOptions {
                data: sample(),
                out: out.to_path_buf(),
                config: c,
                resume,
                overwrite: false,
            },
            &mut |_| {},
        )
        .unwrap();
    };
    let a = dir.path().join("straight");
    go(&a, 4, false);
    let b = dir.path().join("resumed");
    go(&b, 2, false);
    go(&b, 4, true);
    let la = losses(&a);
    assert_eq!(la.len(), 4);
    assert_eq!(la, losses(&b));
    assert!(
        la.iter().all(|l| l["commit"].as_f64().unwrap() > 0.0),
        "{la:?}"
    );
    let (_, tensors) = read_checkpoint(&a.join("ckpt").join("model.safetensors")).unwrap();
    assert!(tensors.contains_key("skill.selector.head.weight"));
    assert!(!tensors.keys().any(|k| k.starts_with("skill.encoder.")));
}

/// Rewrites `run`'s weights as a `lisa` run wrote them before the option selector: the
/// selector's tensors replaced by the MLP skill encoder's (state + text -> 256 -> 256 -> 16).
fn with_old_lisa_encoder(run: &Path) {
    let ck = run.join("ckpt");
    let weights = ck.join("model.safetensors");
    let (cfg, mut tensors) = read_checkpoint(&weights).unwrap();
    tensors.retain(|k, _| !k.starts_with("skill.selector."));
    let widths = [cfg.state_dim + cfg.text_dim, 256, 256, cfg.skill_dim];
    for i in 0..3 {
        let (i_dim, o_dim) = (widths[i], widths[i + 1]);
        let dev = candle_core::Device::Cpu;
        let f = candle_core::DType::F32;
        tensors.insert(
            format!("skill.encoder.{i}.weight"),
            candle_core::Tensor::zeros((o_dim, i_dim), f, &dev).unwrap(),
        );
        tensors.insert(
            format!("skill.encoder.{i}.bias"),
            candle_core::Tensor::zeros(o_dim, f, &dev).unwrap(),
        );
    }
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), "lcsd-model".to_string());
    meta.insert("version".to_string(), "1".to_string());
    meta.insert(
        "config".to_string(),
        serde_json::to_value(&cfg).unwrap().to_string(),
    );
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    let data: Vec<(&str, &candle_core::Tensor)> =
        names.iter().map(|n| (n.as_str(), &tensors[*n])).collect();
    std::fs::write(
        &weights,
        safetensors::tensor::serialize(data, Some(meta)).unwrap(),
    )
    .unwrap();
    rehash_weights(&ck);
}

#[test]
fn a_lisa_checkpoint_with_the_old_mlp_encoder_is_refused_item2() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("old-lisa");
    train_cli(&run, "lisa", "2");
    with_old_lisa_encoder(&run);
    let e = Checkpoint::open(&run).err().unwrap().to_string();
    assert!(e.contains("model.safetensors"), "{e}");
    assert!(e.contains("skill.selector."), "{e}");
    assert!(e.contains("skill.encoder"), "{e}");
    let o = lcsd(&[
        "eval",
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "1",
    ]);
    assert!(!o.status.success());
    let msg = text(&o);
    assert!(msg.contains("skill.selector."), "{msg}");
    assert!(!msg.contains("panicked"), "{msg}");
}

#[test]
fn dt_training_resumes_exactly_item3() {
    let dir = tempfile::tempdir().unwrap();
    let go = |out: &Path, iterations: u64, resume: bool| {
        let mut c = TrainConfig::babyai(Method::LcsdDt);
        c.max_iterations = Some(iterations);
        c.log_every = 1;
        train(
            &TrainOptions {
                data: sample(),
                out: out.to_path_buf(),
                config: c,
                resume,
                overwrite: false,
            },
            &mut |_| {},
        )
        .unwrap();
    };
    let a = dir.path().join("straight");
    go(&a, 6, false);
    let b = dir.path().join("resumed");
    go(&b, 3, false);
    go(&b, 6, true);
    let la = losses(&a);
    assert_eq!(la.len(), 6);
    assert_eq!(la, losses(&b));
}

/// Rewrites `run`'s checkpoint as one written before the DT presets: method `lisa`, and (with
/// `drop_dt`) no `dt` section in either stored configuration.
fn as_old_lisa(run: &Path, drop_dt: bool) {
    let ck = run.join("ckpt");
    let weights = ck.join("model.safetensors");
    let (cfg, tensors) = read_checkpoint(&weights).unwrap();
    let mut c = serde_json::to_value(&cfg).unwrap();
    c["method"] = "lisa".into();
    if drop_dt {
        c.as_object_mut().unwrap().remove("dt");
    }
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), "lcsd-model".to_string());
    meta.insert("version".to_string(), "1".to_string());
    meta.insert("config".to_string(), c.to_string());
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    let data: Vec<(&str, &candle_core::Tensor)> =
        names.iter().map(|n| (n.as_str(), &tensors[*n])).collect();
    std::fs::write(
        &weights,
        safetensors::tensor::serialize(data, Some(meta)).unwrap(),
    )
    .unwrap();
    let path = ck.join("checkpoint.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m["method"] = "lisa".into();
    m["config"]["model"]["method"] = "lisa".into();
    if drop_dt {
        m["config"]["model"].as_object_mut().unwrap().remove("dt");
    }
    std::fs::write(&path, serde_json::to_vec_pretty(&m).unwrap()).unwrap();
    rehash_weights(&ck);
}

#[test]
fn an_old_lisa_checkpoint_opens_as_diffusion_lisa_item3() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("old");
    train_cli(&run, "diffusion-lisa", "2");
    as_old_lisa(&run, true);
    let ck = Checkpoint::open(&run).unwrap();
    assert_eq!(ck.config().method, Method::DiffusionLisa);
    assert_eq!(ck.meta.method, "diffusion-lisa");
    assert!(!ck.policy.is_dt());
    let o = lcsd(&[
        "eval",
        "--checkpoint",
        p(&run),
        "--level",
        "GoToLocal",
        "--episodes",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    // Diffusion weights under a configuration that is the DT LISA's: refused by tensor name.
    let run2 = dir.path().join("mixed");
    train_cli(&run2, "diffusion-lisa", "2");
    as_old_lisa(&run2, false);
    let e = Checkpoint::open(&run2).err().unwrap().to_string();
    assert!(e.contains("policy.dt"), "{e}");
    assert!(e.contains("model.safetensors"), "{e}");
}
