use super::*;
use crate::model::Method;

/// The bundled sample checkpoint (a run's `ckpt/` folder; builtin text encoder).
fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_data/ckpt-gotoseq")
}

/// A copy of the sample checkpoint as `RUN/ckpt` under `root/name`; returns RUN.
fn copy_run(root: &Path, name: &str) -> PathBuf {
    let run = root.join(name);
    let ck = run.join(layout::CKPT);
    std::fs::create_dir_all(&ck).unwrap();
    for f in [META_FILE, MODEL_FILE] {
        std::fs::copy(sample().join(f), ck.join(f)).unwrap();
    }
    run
}

/// Records the current weights of `ck` in its `checkpoint.json` (as a matching run would).
fn rehash(ck: &Path) {
    let path = ck.join(META_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    v["weights"] = serde_json::json!([WeightFile::of(ck, MODEL_FILE).unwrap()]);
    std::fs::write(&path, v.to_string()).unwrap();
}

/// Replaces `run`'s weights by a fresh model of `cfg` and records their hash, so that only
/// the shape checks can refuse them.
fn replace_weights(run: &Path, cfg: &ModelConfig) {
    let ck = run.join("ckpt");
    Model::init(cfg, 0)
        .unwrap()
        .save(ck.join(MODEL_FILE))
        .unwrap();
    rehash(&ck);
}

fn edit_meta(ck: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = ck.join(META_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, v.to_string()).unwrap();
}

fn open_err(path: &Path) -> CheckpointError {
    match Checkpoint::open(path) {
        Ok(_) => panic!("{} opened", path.display()),
        Err(e) => e,
    }
}

#[test]
fn the_sample_checkpoint_opens_from_its_folder_and_a_run_folder_item1() {
    let c = Checkpoint::open(&sample()).unwrap();
    assert_eq!(c.dir, sample());
    assert_eq!(c.meta.method, "lcsd");
    assert_eq!(c.features.dim(), c.config().state_dim);
    assert_eq!(c.cache.dim(), c.config().text_dim);
    let tmp = tempfile::tempdir().unwrap();
    let run = copy_run(tmp.path(), "run");
    let c = Checkpoint::open(&run).unwrap();
    assert_eq!(c.dir, run.join(layout::CKPT));
}

/// Every kind of bad checkpoint is refused with its own typed error, whose message names the
/// file or folder at fault and says what is wrong.
#[test]
fn bad_checkpoints_give_typed_errors_naming_the_file_item1() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();

    let nowhere = root.join("nowhere");
    let e = open_err(&nowhere);
    assert!(matches!(e, CheckpointError::NotFound { .. }), "{e}");
    assert_eq!(e.path(), Some(nowhere.as_path()));
    assert!(e.to_string().contains("no such file or folder"), "{e}");

    let empty = root.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = open_err(&empty);
    assert!(matches!(e, CheckpointError::NotACheckpoint { .. }), "{e}");
    assert!(e.to_string().contains("no checkpoint.json"), "{e}");

    let corrupt = copy_run(root, "corrupt");
    std::fs::write(corrupt.join("ckpt").join(META_FILE), "{not json").unwrap();
    let e = open_err(&corrupt);
    assert!(matches!(e, CheckpointError::Invalid { .. }), "{e}");
    assert_eq!(
        e.path(),
        Some(corrupt.join("ckpt").join(META_FILE).as_path())
    );
    assert!(
        e.to_string()
            .contains("not a valid lcsd checkpoint description"),
        "{e}"
    );

    let version = copy_run(root, "version");
    edit_meta(&version.join("ckpt"), |v| v["version"] = 99.into());
    let e = open_err(&version);
    assert!(matches!(e, CheckpointError::Invalid { .. }), "{e}");
    assert!(e.to_string().contains("version 99"), "{e}");

    let missing = copy_run(root, "missing");
    std::fs::remove_file(missing.join("ckpt").join(MODEL_FILE)).unwrap();
    let e = open_err(&missing);
    assert!(matches!(e, CheckpointError::MissingWeights { .. }), "{e}");
    assert!(e.to_string().contains("model.safetensors: missing"), "{e}");

    // Weights changed after checkpoint.json recorded their hash.
    let changed = copy_run(root, "changed");
    let w = changed.join("ckpt").join(MODEL_FILE);
    let mut bytes = std::fs::read(&w).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&w, &bytes).unwrap();
    let e = open_err(&changed);
    assert!(matches!(e, CheckpointError::Invalid { .. }), "{e}");
    assert_eq!(e.path(), Some(w.as_path()));
    assert!(e.to_string().contains("changed or is corrupt"), "{e}");

    // Not safetensors at all (and recorded so: the hash passes, the reader refuses).
    let garbage = copy_run(root, "garbage");
    std::fs::write(garbage.join("ckpt").join(MODEL_FILE), b"garbage").unwrap();
    rehash(&garbage.join("ckpt"));
    let e = open_err(&garbage);
    assert!(matches!(e, CheckpointError::Weights(_)), "{e}");
    assert_eq!(
        e.path(),
        Some(garbage.join("ckpt").join(MODEL_FILE).as_path())
    );

    // A NaN weight.
    let nan = copy_run(root, "nan");
    let w = nan.join("ckpt").join(MODEL_FILE);
    let model = Model::load(&w).unwrap();
    let (_, t) = model.named_tensors().into_iter().next().unwrap();
    let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v[0] = f32::NAN;
    let bad = candle_core::Tensor::from_vec(v, t.dims(), &candle_core::Device::Cpu).unwrap();
    candle_core::Var::from_tensor(&t)
        .unwrap()
        .set(&bad)
        .unwrap();
    model.save(&w).unwrap();
    rehash(&nan.join("ckpt"));
    let e = open_err(&nan);
    assert!(matches!(e, CheckpointError::Weights(_)), "{e}");
    assert!(e.to_string().contains("non-finite"), "{e}");

    // Weights of another run: 64-d text input under a 384-d encoder's description.
    let shapes = copy_run(root, "shapes");
    let mut cfg = ModelConfig::babyai(Method::Lcsd);
    cfg.text_dim = 64;
    replace_weights(&shapes, &cfg);
    let e = open_err(&shapes);
    assert!(matches!(e, CheckpointError::Mismatch { .. }), "{e}");
    assert_eq!(e.path(), Some(shapes.join("ckpt").as_path()));
    assert!(e.to_string().contains("64-d text embeddings"), "{e}");

    // Another method than checkpoint.json says.
    let method = copy_run(root, "method");
    edit_meta(&method.join("ckpt"), |v| v["method"] = "lisa".into());
    let e = open_err(&method);
    assert!(matches!(e, CheckpointError::Mismatch { .. }), "{e}");
    assert!(e.to_string().contains("checkpoint.json says lisa"), "{e}");

    // A continuous-state (LORel-style) model: not BabyAI's observation space.
    let lorel = copy_run(root, "lorel");
    let mut cfg = ModelConfig::lorel(Method::Lcsd);
    cfg.text_dim = 384;
    replace_weights(&lorel, &cfg);
    let e = open_err(&lorel);
    assert!(matches!(e, CheckpointError::Mismatch { .. }), "{e}");
    let m = e.to_string();
    assert!(
        m.contains("15-d continuous state") && m.contains("MiniGrid observations"),
        "{m}"
    );

    // Another text encoder than the one it was trained with.
    let enc = copy_run(root, "encoder");
    edit_meta(&enc.join("ckpt"), |v| {
        v["text_encoder"]["fingerprint"] = "0".repeat(64).into()
    });
    let e = open_err(&enc);
    assert!(matches!(e, CheckpointError::Mismatch { .. }), "{e}");
    assert_eq!(e.path(), Some(enc.join("ckpt").join(META_FILE).as_path()));
    assert!(e.to_string().contains("fingerprint 000000000000"), "{e}");

    // A training level this build does not know: refused when checkpoint.json is read (the
    // level is typed there), naming the file and the closest level.
    let level = copy_run(root, "level");
    edit_meta(&level.join("ckpt"), |v| {
        v["data"]["level"] = "BabyAI-GoToSek-v0".into()
    });
    let e = open_err(&level);
    assert_eq!(e.path(), Some(level.join("ckpt").join(META_FILE).as_path()));
    let m = e.to_string();
    assert!(
        m.contains("BabyAI-GoToSek-v0") && m.contains("GoToSeq"),
        "{m}"
    );
}

/// The explorer, the evaluator and `check` open checkpoints the same way: the same bad
/// checkpoint is refused by each with the same message.
#[test]
fn session_eval_and_check_reject_a_bad_checkpoint_alike_item1() {
    let tmp = tempfile::tempdir().unwrap();
    let lorel = copy_run(tmp.path(), "lorel");
    let mut cfg = ModelConfig::lorel(Method::Lcsd);
    cfg.text_dim = 384;
    replace_weights(&lorel, &cfg);
    let enc = copy_run(tmp.path(), "encoder");
    edit_meta(&enc.join("ckpt"), |v| {
        v["text_encoder"]["fingerprint"] = "0".repeat(64).into()
    });
    let nowhere = tmp.path().join("nowhere");
    for bad in [lorel, enc, nowhere] {
        let want = open_err(&bad).to_string();
        let mut s = crate::session::Session::new();
        let o = s.apply(crate::session::Command::LoadCheckpoint(bad.clone()));
        assert_eq!(o.lines, std::slice::from_ref(&want), "{}", bad.display());
        let e = crate::eval::evaluate(&crate::eval::EvalOptions::new(&bad, 1, 0), &mut |_, _| {})
            .expect_err("evaluated a bad checkpoint");
        assert_eq!(e.to_string(), want);
        let e = crate::session::check::run(&crate::session::check::CheckOptions {
            checkpoint: bad.clone(),
            ..Default::default()
        })
        .expect_err("checked a bad checkpoint");
        assert_eq!(e.to_string(), want);
    }
}

#[test]
fn spaces_are_checked() {
    let p = Path::new("ck");
    assert!(check_babyai_spaces(&ModelConfig::default(), p).is_ok());
    let e = check_babyai_spaces(&ModelConfig::lorel(Method::Lcsd), p).unwrap_err();
    assert!(matches!(e, CheckpointError::Mismatch { .. }));
    assert!(e.to_string().contains("15-d continuous state"), "{e}");
    let c = ModelConfig {
        action: ActionSpec::Discrete { n: 3 },
        ..Default::default()
    };
    assert!(check_babyai_spaces(&c, p).is_err());
}
