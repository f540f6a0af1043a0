//! The Decision-Transformer presets end to end on the bundled GoToSeq sample: `lcsd train
//! --method lang-dt|lisa|lisa-init|lcsd-dt` trains and `lcsd eval` evaluates the checkpoint,
//! `--resume` continues exactly, and a checkpoint written before the DT presets, whose `lisa`
//! was the diffusion model, still opens as `diffusion-lisa` and never as the DT LISA.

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
