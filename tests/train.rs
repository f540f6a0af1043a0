//! Training end to end on a small GoToLocal dataset made by our own bot: losses go down, the same
//! seed gives the same losses, `--resume` continues exactly, and bad input is a clear error.

use lcsd::data::{generate_demos, DatasetMeta, DatasetWriter, GenConfig};
use lcsd::env::babyai::Level;
use lcsd::model::Method;
use lcsd::train::{train, TrainConfig, TrainError, TrainOptions};
use std::path::{Path, PathBuf};

fn dataset(dir: &Path, episodes: u64) -> PathBuf {
    let out = generate_demos(
        &GenConfig {
            level: Level::from_name("GoToLocal").unwrap(),
            episodes,
            seed: 0,
            threads: 1,
        },
        &|| {},
    )
    .unwrap();
    let mut w = DatasetWriter::new(DatasetMeta::new("BabyAI-GoToLocal-v0", "expert-bot"));
    for e in &out.episodes {
        w.push(e).unwrap();
    }
    let p = dir.join("data");
    w.finish(&p).unwrap();
    p
}

fn cfg(method: Method, iterations: u64) -> TrainConfig {
    let mut c = TrainConfig::babyai(method);
    c.max_iterations = Some(iterations);
    c.log_every = 1;
    c.checkpoint_every = 1000;
    c
}

fn losses(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn run(
    data: &Path,
    out: &Path,
    c: TrainConfig,
    resume: bool,
) -> Result<lcsd::train::TrainSummary, TrainError> {
    train(
        &TrainOptions {
            data: data.to_path_buf(),
            out: out.to_path_buf(),
            config: c,
            resume,
        },
        &mut |_| {},
    )
}

#[test]
fn lcsd_learns_and_is_deterministic_and_resumes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 300);
    let a = dir.path().join("a");
    let s = run(&data, &a, cfg(Method::Lcsd, 30), false).unwrap();
    assert_eq!(s.iterations, 30);
    let la = losses(&a);
    let first = la[0]["ddpm"].as_f64().unwrap();
    let last = la.last().unwrap()["ddpm"].as_f64().unwrap();
    assert!(last < 0.7 * first, "diffusion loss {first} -> {last}");
    let r0 = la[0]["recon"].as_f64().unwrap();
    let r1 = la.last().unwrap()["recon"].as_f64().unwrap();
    assert!(r1 < r0, "reconstruction loss {r0} -> {r1}");
    // Same seed, same losses.
    let b = dir.path().join("b");
    run(&data, &b, cfg(Method::Lcsd, 30), false).unwrap();
    let strip = |v: &[serde_json::Value]| v.iter().map(strip_time).collect::<Vec<_>>();
    assert_eq!(strip(&la), strip(&losses(&b)));
    // 15 + 15 resumed = 30 uninterrupted.
    let c = dir.path().join("c");
    run(&data, &c, cfg(Method::Lcsd, 15), false).unwrap();
    run(&data, &c, cfg(Method::Lcsd, 30), true).unwrap();
    assert_eq!(strip(&la), strip(&losses(&c)));
    // A second run into the same folder without --resume is refused.
    let e = run(&data, &a, cfg(Method::Lcsd, 5), false).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");
}

fn strip_time(v: &serde_json::Value) -> serde_json::Value {
    let mut v = v.clone();
    if let Some(o) = v.as_object_mut() {
        o.remove("elapsed_s");
    }
    v
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    // Not a dataset.
    let e = run(
        &dir.path().join("nothing"),
        &dir.path().join("r0"),
        cfg(Method::Lcsd, 1),
        false,
    )
    .unwrap_err();
    assert!(e.to_string().contains("manifest.json"), "{e}");
    // Empty dataset.
    let empty = dir.path().join("empty");
    DatasetWriter::new(DatasetMeta::new("BabyAI-GoToLocal-v0", "expert-bot"))
        .finish(&empty)
        .unwrap();
    let e = run(&empty, &dir.path().join("r1"), cfg(Method::Lcsd, 1), false).unwrap_err();
    assert!(e.to_string().contains("no episodes"), "{e}");
    // A truncated checkpoint on --resume names the file.
    let data = dataset(dir.path(), 20);
    let r = dir.path().join("r2");
    run(&data, &r, cfg(Method::Lcsd, 2), false).unwrap();
    let m = r.join("ckpt/model.safetensors");
    let bytes = std::fs::read(&m).unwrap();
    std::fs::write(&m, &bytes[..bytes.len() / 2]).unwrap();
    let e = run(&data, &r, cfg(Method::Lcsd, 4), true).unwrap_err();
    assert!(e.to_string().contains("model.safetensors"), "{e}");
    // Resuming on other data is refused.
    let r3 = dir.path().join("r3");
    run(&data, &r3, cfg(Method::Lcsd, 2), false).unwrap();
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    let data2 = dataset(&other, 25);
    let e = run(&data2, &r3, cfg(Method::Lcsd, 4), true).unwrap_err();
    assert!(e.to_string().contains("trained on data"), "{e}");
    // A model whose observation spec cannot read this dataset's observations: refused up front,
    // naming the dataset, with nothing written.
    let mut c = cfg(Method::Lcsd, 2);
    c.model.obs = lcsd::model::ObsSpec::State { dim: 39 };
    c.model.state_dim = 39;
    let r4 = dir.path().join("r4");
    let e = run(&data, &r4, c, false).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("MiniGrid observations") && msg.contains(&data.display().to_string()),
        "{msg}"
    );
    assert!(!r4.exists(), "nothing may be written for a refused run");
    // A state dimension that disagrees with the feature map is a config error.
    let mut c = cfg(Method::Lcsd, 2);
    c.model.state_dim = 147;
    let e = run(&data, &dir.path().join("r5"), c, false).unwrap_err();
    assert!(e.to_string().contains("state_dim"), "{e}");
}

#[test]
fn bench_train_prints_json_timings() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lcsd"))
        .args([
            "bench",
            "train",
            "--workload",
            "ref",
            "--repeats",
            "1",
            "--threads",
            "1",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["workload"], "reference");
    let train = v["train"].as_array().unwrap();
    assert_eq!(train.len(), 1);
    assert_eq!(train[0]["batch"], 256);
    let ms = train[0]["ms_per_step"]["median_ms"].as_f64().unwrap();
    assert!(ms > 0.0 && ms.is_finite(), "{ms}");
    let tps = train[0]["transitions_per_s"].as_f64().unwrap();
    assert!(
        (tps - 256.0 / (ms / 1e3)).abs() < 1e-6 * tps,
        "{tps} vs {ms}"
    );
    let samplers: Vec<String> = v["act"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| format!("{}/b{}", a["sampler"].as_str().unwrap(), a["batch"]))
        .collect();
    for want in ["DDIM-10/b1", "DDIM-10/b64", "DDPM-50/b1", "DDPM-50/b64"] {
        assert!(
            samplers.iter().any(|s| s == want),
            "{want} missing from {samplers:?}"
        );
    }
    // Bad arguments are refused.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lcsd"))
        .args(["bench", "train", "--workload", "huge"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--workload"));
}
