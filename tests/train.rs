//! Training end to end on a small GoToLocal dataset made by our own bot: losses go down, the same
//! seed gives the same losses, `--resume` continues exactly, and bad input is a clear error.

mod common;

use common::{copy_dir, lcsd_command};
use lcsd::data::{generate_demos, DatasetMeta, DatasetWriter, GenConfig};
use lcsd::env::babyai::Level;
use lcsd::model::Method;
use lcsd::train::{train, TrainConfig, TrainError, TrainOptions};
use std::path::{Path, PathBuf};

fn dataset(dir: &Path, episodes: u64) -> PathBuf {
    let out = generate_demos(
        &GenConfig {
            level: Level::GoToLocal,
            episodes,
            seed: 0,
            threads: 1,
        },
        &|| {},
    )
    .unwrap();
    let mut w = DatasetWriter::new(DatasetMeta::new(Level::GoToLocal, "expert-bot"));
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
            overwrite: false,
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
    DatasetWriter::new(DatasetMeta::new(Level::GoToLocal, "expert-bot"))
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
    let out = lcsd_command()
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
    let out = lcsd_command()
        .args(["bench", "train", "--workload", "huge"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--workload"));
}

/// Issue 9: a 500-step demonstration is trained whole (alone in its batch, never cut), and the
/// reinitialisation schedule given as a fraction of the run ends where it says: no code is
/// reset after it, while codes are reset before it.
#[test]
fn a_500_step_demo_is_trained_whole_and_the_reinit_schedule_ends() {
    let dir = tempfile::tempdir().unwrap();
    let gen = generate_demos(
        &GenConfig {
            level: Level::GoToLocal,
            episodes: 30,
            seed: 0,
            threads: 1,
        },
        &|| {},
    )
    .unwrap();
    let mut w = DatasetWriter::new(DatasetMeta::new(Level::GoToLocal, "expert-bot"));
    for e in &gen.episodes {
        w.push(e).unwrap();
    }
    // A long demonstration: a real one's steps repeated to 500.
    let src = &gen.episodes[0];
    let mut long = src.clone();
    long.images = (0..500).map(|i| src.images[i % src.len()]).collect();
    long.directions = (0..500).map(|i| src.directions[i % src.len()]).collect();
    long.actions = (0..500).map(|i| src.actions[i % src.len()]).collect();
    long.seed = 10_000;
    long.max_steps = 1000;
    w.push(&long).unwrap();
    let data = dir.path().join("data");
    w.finish(&data).unwrap();

    let out = dir.path().join("run");
    let mut c = cfg(Method::Lcsd, 60);
    c.batch_transitions = 256;
    c.model.reinit.every = 5;
    c.model.reinit.until_fraction = Some(0.25); // the first 15 of 60 steps
    run(&data, &out, c, false).unwrap();
    let log = losses(&out);
    assert_eq!(log.len(), 60);
    let sizes: Vec<u64> = log
        .iter()
        .map(|l| l["transitions"].as_u64().unwrap())
        .collect();
    assert!(sizes.contains(&500), "no whole 500-step batch: {sizes:?}");
    assert!(sizes.iter().all(|&s| s <= 256 || s == 500), "{sizes:?}");
    let resets: Vec<u64> = log
        .iter()
        .filter(|l| !l["reinit"].as_array().unwrap().is_empty())
        .map(|l| l["iteration"].as_u64().unwrap())
        .collect();
    assert!(!resets.is_empty(), "no code was ever reset");
    assert!(
        resets.iter().all(|&i| i <= 15),
        "resets after the schedule's end: {resets:?}"
    );
    assert!(log
        .iter()
        .all(|l| l["mean_run_length"].as_f64().unwrap() >= 1.0));

    // The paper's unit: 4 whole trajectories per batch, 31 episodes = 8 batches per epoch.
    let out = dir.path().join("traj");
    let mut c = cfg(Method::Lcsd, 9);
    c.batch_trajectories = Some(4);
    run(&data, &out, c, false).unwrap();
    let log = losses(&out);
    assert_eq!(log[7]["epoch"].as_u64(), Some(0));
    assert_eq!(log[8]["epoch"].as_u64(), Some(1));
}

fn iteration_of(ckpt: &Path) -> u64 {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ckpt.join("checkpoint.json")).unwrap())
            .unwrap();
    v["iteration"].as_u64().unwrap()
}

fn entries(run: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(run)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("ckpt"))
        .collect();
    v.sort();
    v
}

/// Issue 10 item 3: a diverging run never writes a checkpoint from the diverging update on,
/// and names the last checkpoint written before it (or says there is none); `optim.eps = 0`
/// is refused.
#[test]
fn poisoned_checkpoint_is_never_written_item3() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    // The tester's reproduction: every iteration checkpointed, learning rates of 1e6.
    let mut c = cfg(Method::Lcsd, 10);
    c.checkpoint_every = 1;
    c.model.optim.lr_policy = 1e6;
    c.model.optim.lr_skill = 1e6;
    let r = dir.path().join("diverge");
    let e = run(&data, &r, c, false).unwrap_err();
    match &e {
        TrainError::NonFinite { checkpoint, .. } => assert_eq!(checkpoint, &None),
        other => panic!("expected NonFinite, got {other}"),
    }
    let msg = e.to_string();
    assert!(msg.contains("no checkpoint was written"), "{msg}");
    assert!(
        entries(&r).is_empty(),
        "a checkpoint was written: {:?}",
        entries(&r)
    );

    // A healthy run of 3 iterations checkpointed, then a diverging update (AdamW moments
    // blown up to huge finite values, or to NaN) on resuming with a checkpoint every iteration:
    // the checkpoint of iteration 3 stays the last one and is named.
    for (poison, what) in [
        (1e30f64, "loss of the weights to be checkpointed"),
        (f64::NAN, "weight "),
    ] {
        let r = dir.path().join(format!("good-then-bad-{poison}"));
        run(&data, &r, cfg(Method::Lcsd, 3), false).unwrap();
        let meta_path = r.join("ckpt/checkpoint.json");
        let mut meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
        meta["config"]["checkpoint_every"] = 1.into();
        // The optimizer file is rewritten below: drop its recorded hash (an old-style
        // checkpoint.json), so that resuming reaches the diverging update.
        meta.as_object_mut().unwrap().remove("weights");
        std::fs::write(&meta_path, serde_json::to_vec_pretty(&meta).unwrap()).unwrap();
        let opt_path = r.join("ckpt/optimizer.safetensors");
        let st = candle_core::safetensors::load(&opt_path, &candle_core::Device::Cpu).unwrap();
        let st: std::collections::HashMap<String, candle_core::Tensor> = st
            .into_iter()
            .map(|(k, t)| {
                if k.ends_with(".m") {
                    let p = (t.ones_like().unwrap() * poison).unwrap();
                    (k, p)
                } else {
                    (k, t)
                }
            })
            .collect();
        candle_core::safetensors::save(&st, &opt_path).unwrap();
        let weights = std::fs::read(r.join("ckpt/model.safetensors")).unwrap();
        let e = run(&data, &r, cfg(Method::Lcsd, 10), true).unwrap_err();
        match &e {
            TrainError::NonFinite { checkpoint, .. } => {
                assert_eq!(checkpoint, &Some((r.join("ckpt"), 3)), "{e}")
            }
            other => panic!("expected NonFinite, got {other}"),
        }
        let msg = e.to_string();
        assert!(
            msg.contains(&r.join("ckpt").display().to_string())
                && msg.contains("(iteration 3)")
                && msg.contains(what),
            "{msg}"
        );
        assert_eq!(entries(&r), ["ckpt"]);
        assert_eq!(iteration_of(&r.join("ckpt")), 3);
        assert_eq!(
            std::fs::read(r.join("ckpt/model.safetensors")).unwrap(),
            weights
        );
    }

    // A zero epsilon divides by zero in AdamW: refused by validation.
    let mut c = cfg(Method::Lcsd, 1);
    c.model.optim.eps = 0.0;
    let e = run(&data, &dir.path().join("eps"), c, false).unwrap_err();
    assert!(e.to_string().contains("optim.eps"), "{e}");
}

/// Issue 10 item 2: every intermediate state of an interrupted checkpoint swap is resumed from
/// its newest complete checkpoint (exactly, as if never interrupted), and a fresh run refuses
/// it; `--resume` into a missing folder is an error that creates nothing.
#[test]
fn interrupted_swap_is_resumed_not_overwritten_item2() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    let straight = dir.path().join("straight");
    run(&data, &straight, cfg(Method::Lcsd, 8), false).unwrap();
    let want: Vec<_> = losses(&straight).iter().map(strip_time).collect();

    let copy = |from: &Path, to: &Path| {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    };
    let r = dir.path().join("r");
    run(&data, &r, cfg(Method::Lcsd, 2), false).unwrap();
    let at2 = dir.path().join("at2");
    copy(&r.join("ckpt"), &at2);
    // (state, how to make it from a run whose ckpt/ is at `from`, iterations after resuming)
    type Make<'a> = Box<dyn Fn(&Path) + 'a>;
    let states: Vec<(&str, Make, u64)> = vec![
        (
            "only ckpt.old",
            Box::new(|r: &Path| std::fs::rename(r.join("ckpt"), r.join("ckpt.old")).unwrap()),
            4,
        ),
        (
            "only a complete ckpt.new",
            Box::new(|r: &Path| std::fs::rename(r.join("ckpt"), r.join("ckpt.new")).unwrap()),
            6,
        ),
        (
            "ckpt.old (older) and a complete ckpt.new",
            Box::new(|r: &Path| {
                std::fs::rename(r.join("ckpt"), r.join("ckpt.new")).unwrap();
                copy(&at2, &r.join("ckpt.old"));
            }),
            8,
        ),
    ];
    for (name, make, to) in states {
        let before = iteration_of(&r.join("ckpt"));
        make(&r);
        let left = entries(&r);
        let e = run(&data, &r, cfg(Method::Lcsd, to), false).unwrap_err();
        assert!(e.to_string().contains("--resume"), "{name}: {e}");
        assert_eq!(
            entries(&r),
            left,
            "{name}: the refused fresh run changed it"
        );
        let s = run(&data, &r, cfg(Method::Lcsd, to), true).unwrap();
        assert_eq!(s.iterations, to, "{name}: resumed from {before}");
        assert_eq!(entries(&r), ["ckpt"], "{name}");
        assert_eq!(iteration_of(&r.join("ckpt")), to, "{name}");
    }
    let got: Vec<_> = losses(&r).iter().map(strip_time).collect();
    assert_eq!(
        got, want,
        "the resumed runs differ from an uninterrupted one"
    );

    let missing = dir.path().join("missing");
    let e = run(&data, &missing, cfg(Method::Lcsd, 2), true).unwrap_err();
    assert!(e.to_string().contains("does not exist"), "{e}");
    assert!(!missing.exists(), "--resume created the folder");
    // An existing folder without a checkpoint: a clear error, not "file not found".
    std::fs::create_dir_all(&missing).unwrap();
    let e = run(&data, &missing, cfg(Method::Lcsd, 2), true).unwrap_err();
    assert!(e.to_string().contains("holds no checkpoint"), "{e}");
}

/// Issue 10 item 5: metrics lines survive a kill mid-line (resume cuts the log back to the
/// checkpoint's iteration), a fresh run into a failed run's folder starts a new log, and a run
/// folder in use by another training is locked.
#[test]
fn metrics_log_and_lock_survive_kills_item5() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    let straight = dir.path().join("straight");
    run(&data, &straight, cfg(Method::Lcsd, 5), false).unwrap();
    let want: Vec<_> = losses(&straight).iter().map(strip_time).collect();

    // Killed after the checkpoint of iteration 2, having logged iteration 3 and half of 4.
    let r = dir.path().join("r");
    run(&data, &r, cfg(Method::Lcsd, 2), false).unwrap();
    let log = r.join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&log).unwrap();
    text.push_str(&want[2].to_string());
    text.push('\n');
    text.push_str("{\"iteration\":4,\"lo");
    std::fs::write(&log, text).unwrap();
    run(&data, &r, cfg(Method::Lcsd, 5), true).unwrap();
    let got: Vec<_> = losses(&r).iter().map(strip_time).collect();
    assert_eq!(got, want);

    // A failed run's folder (no checkpoint): the next fresh run's log is its own.
    let f = dir.path().join("failed");
    std::fs::create_dir_all(&f).unwrap();
    std::fs::write(f.join("metrics.jsonl"), "{\"iteration\":99}\n{\"itera").unwrap();
    run(&data, &f, cfg(Method::Lcsd, 5), false).unwrap();
    let got: Vec<_> = losses(&f).iter().map(strip_time).collect();
    assert_eq!(got, want);

    // Two trainings into one folder: the second is refused while the first holds the lock.
    let l = dir.path().join("locked");
    std::fs::create_dir_all(&l).unwrap();
    let lock = lcsd::train::rundir::RunLock::acquire(&l).unwrap();
    let e = run(&data, &l, cfg(Method::Lcsd, 2), false).unwrap_err();
    assert!(e.to_string().contains("another process"), "{e}");
    assert!(!l.join("metrics.jsonl").exists() && entries(&l).is_empty());
    drop(lock);
    run(&data, &l, cfg(Method::Lcsd, 2), false).unwrap();
    assert!(!l.join(".lock").exists(), "the lock outlived the run");
}

/// Issue 10 item 14: every file of a checkpoint is fsynced before the swap publishes it, and
/// the run folder is fsynced after each rename of the swap (observed with strace; skipped where
/// strace cannot run).
#[test]
fn checkpoint_files_and_folders_are_fsynced_item14() {
    let probe = std::process::Command::new("strace")
        .args(["-o", "/dev/null", "true"])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        eprintln!("strace cannot run here; skipping");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    let run = dir.path().join("run");
    let log = dir.path().join("strace.txt");
    let o = std::process::Command::new("strace")
        .args([
            "-f",
            "-y",
            "-e",
            "trace=fsync,fdatasync,rename,renameat,renameat2",
            "-o",
        ])
        .arg(&log)
        .arg(env!("CARGO_BIN_EXE_lcsd"))
        .args(["train", "--iterations", "2", "--data"])
        .arg(&data)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = text.lines().collect();
    let run_s = run.display().to_string();
    let synced = |path: &str| {
        // `PREFIX*`: any file whose path starts with PREFIX (temporary files carry a pid).
        let want = match path.strip_suffix('*') {
            Some(prefix) => format!("<{prefix}"),
            None => format!("<{path}>"),
        };
        calls
            .iter()
            .position(|l| l.contains("fsync(") && l.contains(&want))
    };
    let new = format!("{run_s}/ckpt.new");
    for f in [
        "model.safetensors",
        "optimizer.safetensors",
        ".checkpoint.json.tmp.*",
    ] {
        assert!(
            synced(&format!("{new}/{f}")).is_some(),
            "{f} was not fsynced:\n{text}"
        );
    }
    assert!(synced(&new).is_some(), "ckpt.new/ was not fsynced:\n{text}");
    // The rename publishing the checkpoint, then an fsync of the run folder.
    let publish = calls
        .iter()
        .rposition(|l| l.contains("rename") && l.contains(&format!("\"{new}\"")))
        .unwrap_or_else(|| panic!("no rename of ckpt.new:\n{text}"));
    assert!(
        calls[publish..]
            .iter()
            .any(|l| l.contains("fsync(") && l.contains(&format!("<{run_s}>"))),
        "the run folder was not fsynced after publishing:\n{text}"
    );
}

/// Sets value `index` of weight `name` of the checkpoint file `path` to NaN (metadata kept).
fn poison_weight(path: &Path, name: &str, index: usize) {
    let model = lcsd::model::Model::load(path).unwrap();
    let (_, t) = model
        .named_tensors()
        .into_iter()
        .find(|(n, _)| n == name)
        .unwrap();
    let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v[index] = f32::NAN;
    let bad = candle_core::Tensor::from_vec(v, t.dims(), &candle_core::Device::Cpu).unwrap();
    candle_core::Var::from_tensor(&t)
        .unwrap()
        .set(&bad)
        .unwrap();
    model.save(path).unwrap();
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn write_json(path: &Path, v: &serde_json::Value) {
    std::fs::write(path, serde_json::to_vec_pretty(v).unwrap()).unwrap();
}

/// Issue 10 item 6: checkpoint.json records the SHA-256 and size of each weight file and every
/// loader (evaluation, `--resume`) refuses a changed file naming it; a weight that is not finite
/// is refused naming the tensor and index, with or without a recorded hash; an old-style
/// checkpoint.json without hashes (and the bundled sample checkpoint) still loads.
#[test]
fn corrupt_weights_are_refused_item6() {
    use lcsd::checkpoint::Checkpoint;
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    let r = dir.path().join("run");
    run(&data, &r, cfg(Method::Lcsd, 3), false).unwrap();
    let ckpt = r.join("ckpt");
    let meta_path = ckpt.join("checkpoint.json");
    let healthy_meta = read_json(&meta_path);

    // The hashes recorded are those of the files.
    let weights = healthy_meta["weights"].as_array().unwrap();
    let names: Vec<&str> = weights
        .iter()
        .map(|w| w["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["model.safetensors", "optimizer.safetensors"]);
    for w in weights {
        let f = lcsd::train::WeightFile::of(&ckpt, w["name"].as_str().unwrap()).unwrap();
        assert_eq!(serde_json::to_value(&f).unwrap(), *w);
    }
    Checkpoint::open(&r).unwrap();
    let model_path = ckpt.join("model.safetensors");
    let healthy = std::fs::read(&model_path).unwrap();

    // One flipped exponent bit in the data area of model.safetensors: refused by its hash.
    let header = u64::from_le_bytes(healthy[..8].try_into().unwrap()) as usize;
    let mut flipped = healthy.clone();
    flipped[8 + header + 3] ^= 0x40;
    std::fs::write(&model_path, &flipped).unwrap();
    let e = Checkpoint::open(&r).err().expect("flipped bit loaded");
    let msg = e.to_string();
    assert!(
        msg.contains("model.safetensors is ")
            && msg.contains("but checkpoint.json records")
            && msg.contains("the file was changed or is corrupt"),
        "{msg}"
    );
    let e = run(&data, &r, cfg(Method::Lcsd, 5), true).unwrap_err();
    assert!(
        e.to_string().contains("the file was changed or is corrupt"),
        "{e}"
    );
    std::fs::write(&model_path, &healthy).unwrap();

    // A changed optimizer file is refused by --resume.
    let opt_path = ckpt.join("optimizer.safetensors");
    let opt = std::fs::read(&opt_path).unwrap();
    let mut bad = opt.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x01;
    std::fs::write(&opt_path, &bad).unwrap();
    let e = run(&data, &r, cfg(Method::Lcsd, 5), true).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("optimizer.safetensors is ") && msg.contains("changed or is corrupt"),
        "{msg}"
    );
    std::fs::write(&opt_path, &opt).unwrap();

    // A NaN weight is refused naming the tensor, even with a hash that matches it, and in an
    // old-style checkpoint.json without hashes.
    poison_weight(&model_path, "skill.encoder.0.weight", 7);
    let mut m = healthy_meta.clone();
    m["weights"][0] =
        serde_json::to_value(lcsd::train::WeightFile::of(&ckpt, "model.safetensors").unwrap())
            .unwrap();
    write_json(&meta_path, &m);
    for old_style in [false, true] {
        if old_style {
            m.as_object_mut().unwrap().remove("weights");
            write_json(&meta_path, &m);
        }
        let e = Checkpoint::open(&r).err().expect("NaN weight loaded");
        let msg = e.to_string();
        assert!(
            msg.contains("tensor `skill.encoder.0.weight`")
                && msg.contains("non-finite")
                && msg.contains("index 7"),
            "{msg}"
        );
        let e = run(&data, &r, cfg(Method::Lcsd, 5), true).unwrap_err();
        assert!(e.to_string().contains("skill.encoder.0.weight"), "{e}");
    }

    // An old-style checkpoint.json (no hashes) of healthy weights loads and resumes.
    std::fs::write(&model_path, &healthy).unwrap();
    let mut m = healthy_meta.clone();
    m.as_object_mut().unwrap().remove("weights");
    write_json(&meta_path, &m);
    Checkpoint::open(&r).unwrap();
    let s = run(&data, &r, cfg(Method::Lcsd, 4), true).unwrap();
    assert_eq!(s.iterations, 4);
    assert!(read_json(&meta_path)["weights"].is_array());

    // Snapshots record the hash of their weights.
    let mut c = cfg(Method::Lcsd, 2);
    c.snapshot_every = Some(2);
    let r2 = dir.path().join("snap");
    run(&data, &r2, c, false).unwrap();
    let snap = r2.join("snapshots/iter-00000002");
    let w = &read_json(&snap.join("checkpoint.json"))["weights"];
    assert_eq!(w.as_array().unwrap().len(), 1);
    assert_eq!(w[0]["name"], "model.safetensors");
    Checkpoint::open(&snap).unwrap();

    // The bundled sample checkpoint records its weights' hash, and it matches.
    let sample = common::root().join("sample_data/ckpt-gotoseq");
    let w = &read_json(&sample.join("checkpoint.json"))["weights"];
    assert_eq!(w[0]["name"], "model.safetensors");
    Checkpoint::open(&sample).unwrap();
}

/// Issue 10 item 12: an observation outside the MiniGrid encoding (value 255) is refused before
/// anything is written, with the message `stats` gives for it (one shared check), even when
/// training would stop before reaching that episode.
#[test]
fn train_refuses_out_of_range_observations_item12() {
    let dir = tempfile::tempdir().unwrap();
    let mut out = generate_demos(
        &GenConfig {
            level: Level::GoToLocal,
            episodes: 20,
            seed: 0,
            threads: 1,
        },
        &|| {},
    )
    .unwrap();
    let last = out.episodes.len() - 1;
    out.episodes[last].images[0][3 * 5] = 255; // object channel of cell 5
    let mut w = DatasetWriter::new(DatasetMeta::new(Level::GoToLocal, "expert-bot"));
    for e in &out.episodes {
        w.push(e).unwrap();
    }
    let data = dir.path().join("data");
    w.finish(&data).unwrap();
    let ds = lcsd::data::Dataset::open(&data).unwrap();
    let want = lcsd::model::obs::check_dataset_observations(&ds).unwrap_err();
    assert!(
        want.contains(&format!("episode {last}"))
            && want.contains("object value 255 at cell 5 is out of range"),
        "{want}"
    );
    let r = dir.path().join("r");
    let e = run(&data, &r, cfg(Method::Lcsd, 1), false).unwrap_err();
    assert_eq!(e.to_string(), want);
    assert!(!r.join("ckpt").exists() && !r.join("metrics.jsonl").exists());
}

/// Issue 10 item 12: `--resume` checks the configuration stored in checkpoint.json as a fresh
/// one is checked, before using it or writing it back to config.toml.
#[test]
fn resume_validates_the_stored_config_item12() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    let r = dir.path().join("r");
    run(&data, &r, cfg(Method::Lcsd, 2), false).unwrap();
    let ck = r.join("ckpt/checkpoint.json");
    let mut v = read_json(&ck);
    v["config"]["checkpoint_every"] = serde_json::json!(0);
    write_json(&ck, &v);
    let config_before = std::fs::read(r.join("config.toml")).unwrap();
    let e = run(&data, &r, cfg(Method::Lcsd, 4), true)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("checkpoint.json") && e.contains("checkpoint_every"),
        "{e}"
    );
    assert_eq!(
        std::fs::read(r.join("config.toml")).unwrap(),
        config_before,
        "the invalid configuration was written back"
    );
    assert_eq!(iteration_of(&r.join("ckpt")), 2);
}

/// `train --overwrite`: the run in --out (checkpoints in every state of the swap, snapshots,
/// metrics) is discarded under the lock and a fresh run starts, identical to one in an empty
/// folder; without it the refusal names both --resume and --overwrite.
#[test]
fn train_overwrite_discards_the_old_run() {
    let dir = tempfile::tempdir().unwrap();
    let data = dataset(dir.path(), 20);
    let clean = dir.path().join("clean");
    run(&data, &clean, cfg(Method::Lcsd, 3), false).unwrap();
    let want: Vec<_> = losses(&clean).iter().map(strip_time).collect();
    let r = dir.path().join("r");
    let mut c = cfg(Method::Lcsd, 5);
    c.snapshot_every = Some(5);
    c.seed = 7;
    run(&data, &r, c, false).unwrap();
    assert!(r.join("snapshots/iter-00000005").exists());
    // An interrupted swap too: a complete ckpt.new beside ckpt.
    copy_dir(&r.join("ckpt"), &r.join("ckpt.new"));
    let e = run(&data, &r, cfg(Method::Lcsd, 3), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("--resume") && e.contains("--overwrite"), "{e}");
    let opts = |resume: bool| TrainOptions {
        data: data.clone(),
        out: r.clone(),
        config: cfg(Method::Lcsd, 3),
        resume,
        overwrite: true,
    };
    let e = train(&opts(true), &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("--resume") && e.contains("--overwrite"), "{e}");
    assert_eq!(
        entries(&r),
        ["ckpt", "ckpt.new"],
        "a refused run changed it"
    );
    // Held by another training: refused, nothing discarded.
    let lock = lcsd::train::rundir::RunLock::acquire(&r).unwrap();
    let e = train(&opts(false), &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("another process"), "{e}");
    assert_eq!(entries(&r), ["ckpt", "ckpt.new"]);
    drop(lock);
    let s = train(&opts(false), &mut |_| {}).unwrap();
    assert_eq!(s.iterations, 3);
    assert_eq!(entries(&r), ["ckpt"]);
    assert_eq!(iteration_of(&r.join("ckpt")), 3);
    assert!(
        !r.join("snapshots").exists(),
        "the old run's snapshots were kept"
    );
    let got: Vec<_> = losses(&r).iter().map(strip_time).collect();
    assert_eq!(got, want, "not a fresh run");
}
