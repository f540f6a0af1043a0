//! Tests of the dataset layer: round trips, every validation error, writer rules, and seeds.

use std::path::{Path, PathBuf};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use sha2::{Digest, Sha256};

use super::*;

pub(super) const LEVEL: &str = "BabyAI-GoToSeq-v0";

pub(super) fn image(ep: usize, t: usize) -> Image {
    let mut im = [0u8; IMAGE_BYTES];
    for (k, b) in im.iter_mut().enumerate() {
        *b = ((ep * 31 + t * 7 + k) % 251) as u8;
    }
    im
}

pub(super) fn episode(
    ep: usize,
    seed: u64,
    instruction: &str,
    len: usize,
    success: bool,
) -> Episode {
    Episode {
        level: LEVEL.to_string(),
        seed,
        instruction: instruction.to_string(),
        images: (0..len).map(|t| image(ep, t)).collect(),
        directions: (0..len).map(|t| ((ep * 3 + t) % 4) as u8).collect(),
        actions: (0..len).map(|t| ((ep + t) % 7) as u8).collect(),
        success,
        max_steps: 64 + ep as u32,
    }
}

/// Five episodes: lengths 3, 5, 1, 4, 2 (15 steps); seeds 0, 1, 2, 10, 11; one repeated
/// instruction and one non-ASCII instruction.
pub(super) fn sample() -> Vec<Episode> {
    vec![
        episode(
            0,
            0,
            "go to the red ball, then pick up a blue key on your left",
            3,
            true,
        ),
        episode(
            1,
            1,
            "pick up a key and go to the purple ball behind you",
            5,
            false,
        ),
        episode(
            2,
            2,
            "go to the red ball, then pick up a blue key on your left",
            1,
            true,
        ),
        episode(
            3,
            10,
            "put the grey box next to a door after you open the yellow door",
            4,
            true,
        ),
        episode(4, 11, "aller à la boule rouge", 2, false),
    ]
}

pub(super) fn write_sample(dir: &Path) -> DatasetSummary {
    let mut meta = DatasetMeta::new(LEVEL, "expert-bot");
    meta.seed_note = "seeds 0..3 and 10..12".into();
    meta.note = "synthetic".into();
    meta.extra = serde_json::json!({ "bot": "test" });
    write_dataset(dir, &meta, &sample()).unwrap()
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn err_of(r: Result<Dataset, DataError>) -> DataError {
    match r {
        Ok(ds) => panic!("expected an error, opened {ds:?}"),
        Err(e) => e,
    }
}

/// Asserts that `e`'s message contains every one of `parts`, and returns the message.
fn assert_msg(e: &DataError, parts: &[&str]) -> String {
    let msg = e.to_string();
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} lacks {p:?}");
    }
    msg
}

type Tensor = (String, Dtype, Vec<usize>, Vec<u8>);

fn read_tensors(dir: &Path) -> Vec<Tensor> {
    let bytes = std::fs::read(dir.join(DATA_FILE)).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut v: Vec<Tensor> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_FILE);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// Replaces the data file with raw `bytes` and makes the manifest's size and hash match, so that
/// only the content problem is left to detect.
fn replace_data(dir: &Path, bytes: &[u8]) {
    std::fs::write(dir.join(DATA_FILE), bytes).unwrap();
    let hash = super::format::hex(&Sha256::digest(bytes));
    let len = bytes.len();
    edit_manifest(dir, |m| {
        m["data_bytes"] = len.into();
        m["data_sha256"] = hash.into();
    });
}

/// Rewrites the data file with the official safetensors serializer after `f` edits the tensors.
fn rewrite_tensors(dir: &Path, f: impl FnOnce(&mut Vec<Tensor>)) {
    let mut tensors = read_tensors(dir);
    f(&mut tensors);
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    let bytes = safetensors::serialize(views, None).unwrap();
    replace_data(dir, &bytes);
}

fn tensor_mut<'a>(tensors: &'a mut [Tensor], name: &str) -> &'a mut Tensor {
    tensors.iter_mut().find(|t| t.0 == name).unwrap()
}

fn i64_bytes(v: &[i64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn data_path(dir: &Path) -> PathBuf {
    dir.join(DATA_FILE)
}

#[test]
fn round_trip_every_field() {
    let d = tmp();
    let summary = write_sample(d.path());
    let eps = sample();

    let m = &summary.manifest;
    assert_eq!(m.format, FORMAT_NAME);
    assert_eq!(m.version, FORMAT_VERSION);
    assert_eq!(m.level, LEVEL);
    assert_eq!(m.generator, "expert-bot");
    assert_eq!((m.num_episodes, m.num_steps, m.num_successes), (5, 15, 3));
    assert_eq!(m.seeds.ranges, vec![[0, 3], [10, 12]]);
    assert!(m.seeds.explicit.is_empty());
    assert_eq!(m.seeds.count, 5);
    assert_eq!(m.seeds.note, "seeds 0..3 and 10..12");
    assert_eq!(m.eval_seed_policy, EvalSeedPolicy::default());
    assert_eq!(m.tool_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(m.note, "synthetic");
    assert_eq!(m.extra, serde_json::json!({ "bot": "test" }));
    let file = std::fs::read(data_path(d.path())).unwrap();
    assert_eq!(m.data_bytes, file.len() as u64);
    assert_eq!(m.data_sha256, super::format::hex(&Sha256::digest(&file)));
    assert_eq!(
        m.tensors[T_OBSERVATIONS],
        TensorSpec {
            dtype: "U8".into(),
            shape: vec![15, 7, 7, 3]
        }
    );
    assert_eq!(m.tensors[T_EPISODE_SEEDS].dtype, "U64");
    assert_eq!(m.tensors[T_EPISODE_OFFSETS].shape, vec![6]);

    for ds in [
        Dataset::open(d.path()).unwrap(),
        Dataset::open_unverified(d.path()).unwrap(),
    ] {
        assert_eq!(ds.manifest(), m);
        assert_eq!(ds.level(), LEVEL);
        assert_eq!(ds.data_sha256(), m.data_sha256);
        assert_eq!(ds.len_episodes(), 5);
        assert_eq!(ds.len_steps(), 15);
        assert_eq!(ds.episode_offsets(), &[0, 3, 8, 9, 13, 15]);
        assert_eq!(ds.seeds(), &[0, 1, 2, 10, 11]);
        for (i, ep) in eps.iter().enumerate() {
            let v = ds.episode(i);
            assert_eq!(v.index, i);
            assert_eq!(v.step_offset, ds.episode_offsets()[i]);
            assert_eq!(v.seed, ep.seed);
            assert_eq!(v.instruction, ep.instruction);
            assert_eq!(v.images, &ep.images[..]);
            assert_eq!(v.directions, &ep.directions[..]);
            assert_eq!(v.actions, &ep.actions[..]);
            assert_eq!(v.success, ep.success);
            assert_eq!(v.max_steps, ep.max_steps);
            assert_eq!(&v.to_episode(ds.level()), ep);
            assert_eq!(ds.instruction(i), Some(ep.instruction.as_str()));
        }
        assert!(ds.get(5).is_none());
        assert_eq!(ds.iter().len(), 5);
        assert_eq!(ds.iter().map(|v| v.len()).sum::<usize>(), 15);
        assert_eq!((&ds).into_iter().count(), 5);
        assert_eq!(ds.observations().len(), 15);
        assert_eq!(ds.observations()[3], image(1, 0));
        assert_eq!(
            ds.instructions(),
            vec![
                (
                    "go to the red ball, then pick up a blue key on your left",
                    2
                ),
                ("aller à la boule rouge", 1),
                ("pick up a key and go to the purple ball behind you", 1),
                (
                    "put the grey box next to a door after you open the yellow door",
                    1
                ),
            ]
        );
        assert_eq!(ds.episode_of_step(0), Some(0));
        assert_eq!(ds.episode_of_step(2), Some(0));
        assert_eq!(ds.episode_of_step(3), Some(1));
        assert_eq!(ds.episode_of_step(8), Some(2));
        assert_eq!(ds.episode_of_step(14), Some(4));
        assert_eq!(ds.episode_of_step(15), None);
    }
    assert!(Dataset::open(d.path()).unwrap().hash_verified());
    assert!(!Dataset::open_unverified(d.path()).unwrap().hash_verified());

    // Nothing but the two dataset files is left in the directory.
    let mut names: Vec<String> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, vec![DATA_FILE, MANIFEST_FILE]);
}

#[test]
fn data_hash_is_deterministic() {
    let (a, b) = (tmp(), tmp());
    let sa = write_sample(a.path());
    let sb = write_sample(b.path());
    assert_eq!(sa.manifest.data_sha256, sb.manifest.data_sha256);
}

#[test]
fn official_serializer_output_opens() {
    // A file written by the safetensors crate (different tensor order and header) reads the same.
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |_| {});
    let ds = Dataset::open(d.path()).unwrap();
    for (v, ep) in ds.iter().zip(sample()) {
        assert_eq!(v.to_episode(LEVEL), ep);
    }
}

#[test]
fn u64_offsets_and_bool_success_are_read() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        for name in [T_EPISODE_OFFSETS, T_INSTRUCTION_OFFSETS] {
            tensor_mut(ts, name).1 = Dtype::U64;
        }
        tensor_mut(ts, T_EPISODE_SUCCESS).1 = Dtype::BOOL;
    });
    edit_manifest(d.path(), |m| {
        m["tensors"][T_EPISODE_OFFSETS]["dtype"] = "U64".into();
        m["tensors"][T_INSTRUCTION_OFFSETS]["dtype"] = "U64".into();
        m["tensors"][T_EPISODE_SUCCESS]["dtype"] = "BOOL".into();
    });
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.episode_offsets(), &[0, 3, 8, 9, 13, 15]);
    assert_eq!(ds.successes(), &[true, false, true, true, false]);
}

#[test]
fn empty_dataset_round_trip() {
    let d = tmp();
    let s = write_dataset(d.path(), &DatasetMeta::new(LEVEL, "expert-bot"), &[]).unwrap();
    assert_eq!((s.manifest.num_episodes, s.manifest.num_steps), (0, 0));
    let ds = Dataset::open(d.path()).unwrap();
    assert!(ds.is_empty());
    assert_eq!(ds.len_steps(), 0);
    assert_eq!(ds.iter().count(), 0);
    assert_eq!(ds.episode_of_step(0), None);
    let info = DatasetInfo::compute(&ds);
    assert_eq!(info.length.max, 0);
    assert_eq!(info.success_rate, 0.0);
    let _ = info.to_string();
}

#[test]
fn missing_manifest() {
    let d = tmp();
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "missing dataset manifest"]);
}

#[test]
fn missing_data_file() {
    let d = tmp();
    write_sample(d.path());
    std::fs::remove_file(data_path(d.path())).unwrap();
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    assert_msg(&e, &[DATA_FILE, "missing tensor file"]);
}

#[test]
fn manifest_not_json() {
    let d = tmp();
    write_sample(d.path());
    std::fs::write(d.path().join(MANIFEST_FILE), "{ not json").unwrap();
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::ManifestJson { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "invalid manifest JSON"]);
}

#[test]
fn manifest_missing_field() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| {
        m.as_object_mut().unwrap().remove("data_sha256");
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::ManifestJson { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "data_sha256"]);
}

#[test]
fn wrong_format_name() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["format"] = "babyai-demos".into());
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::WrongFormat { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            MANIFEST_FILE,
            "`format`",
            "\"babyai-demos\"",
            "\"lcsd-dataset\"",
        ],
    );
}

#[test]
fn unsupported_version() {
    let d = tmp();
    write_sample(d.path());
    // A newer version may change fields: it must be reported as a version, not a parse error.
    edit_manifest(d.path(), |m| {
        m["version"] = 2.into();
        m.as_object_mut().unwrap().remove("tensors");
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::UnsupportedVersion { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            MANIFEST_FILE,
            "unsupported dataset version 2",
            "reads version 1",
        ],
    );

    edit_manifest(d.path(), |m| m["version"] = "1".into());
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::UnsupportedVersion { .. }), "{e:?}");
}

#[test]
fn truncated_data_file() {
    let d = tmp();
    let s = write_sample(d.path());
    let full = std::fs::read(data_path(d.path())).unwrap();
    std::fs::write(data_path(d.path()), &full[..full.len() - 100]).unwrap();
    let e = err_of(Dataset::open_unverified(d.path()));
    assert!(matches!(e, DataError::SizeMismatch { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            DATA_FILE,
            &format!("{} bytes", full.len() - 100),
            &format!("records {} bytes", s.manifest.data_bytes),
            "truncated",
        ],
    );

    // With a manifest that agrees on the size, the safetensors structure itself is checked.
    replace_data(d.path(), &full[..full.len() - 100]);
    let e = err_of(Dataset::open_unverified(d.path()));
    assert!(matches!(e, DataError::SafeTensors { .. }), "{e:?}");
    assert_msg(
        &e,
        &[DATA_FILE, "not a valid safetensors file", "truncated"],
    );

    replace_data(d.path(), &full[..40]);
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::SafeTensors { .. }), "{e:?}");
    assert_msg(&e, &[DATA_FILE, "header length exceeds the file size"]);

    replace_data(d.path(), &full[..4]);
    let e = err_of(Dataset::open(d.path()));
    assert_msg(&e, &[DATA_FILE, "shorter than the 8-byte header"]);

    replace_data(d.path(), &[]);
    let e = err_of(Dataset::open(d.path()));
    assert_msg(&e, &[DATA_FILE, "0 bytes"]);
}

#[test]
fn garbage_header() {
    let d = tmp();
    write_sample(d.path());
    let mut bytes = 16u64.to_le_bytes().to_vec();
    bytes.extend_from_slice(b"this is not json");
    replace_data(d.path(), &bytes);
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::SafeTensors { .. }), "{e:?}");
    assert_msg(&e, &[DATA_FILE, "header is not valid JSON"]);
}

#[test]
fn missing_tensor() {
    for name in [
        T_OBSERVATIONS,
        T_DIRECTIONS,
        T_ACTIONS,
        T_EPISODE_OFFSETS,
        T_EPISODE_SEEDS,
        T_EPISODE_SUCCESS,
        T_EPISODE_MAX_STEPS,
        T_INSTRUCTIONS,
        T_INSTRUCTION_OFFSETS,
    ] {
        let d = tmp();
        write_sample(d.path());
        rewrite_tensors(d.path(), |ts| ts.retain(|t| t.0 != name));
        let e = err_of(Dataset::open(d.path()));
        assert!(matches!(e, DataError::MissingTensor { .. }), "{e:?}");
        assert_msg(
            &e,
            &[DATA_FILE, &format!("missing tensor `{name}`"), "expected"],
        );
    }
}

#[test]
fn wrong_dtype() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        let t = tensor_mut(ts, T_EPISODE_MAX_STEPS);
        t.1 = Dtype::I32;
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::WrongDtype { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            DATA_FILE,
            "`episode_max_steps`",
            "dtype I32",
            "expected U32",
        ],
    );

    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        let t = tensor_mut(ts, T_EPISODE_OFFSETS);
        t.1 = Dtype::F64;
    });
    let e = err_of(Dataset::open(d.path()));
    assert_msg(
        &e,
        &["`episode_offsets`", "dtype F64", "expected I64 or U64"],
    );
}

#[test]
fn wrong_shape_observations() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        tensor_mut(ts, T_OBSERVATIONS).2 = vec![15, 147]
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::WrongShape { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            DATA_FILE,
            "`observations`",
            "[15, 147]",
            "expected (N, 7, 7, 3)",
        ],
    );

    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        tensor_mut(ts, T_OBSERVATIONS).2 = vec![15, 3, 7, 7]
    });
    let e = err_of(Dataset::open(d.path()));
    assert_msg(&e, &["`observations`", "[15, 3, 7, 7]"]);
}

#[test]
fn wrong_shape_directions_length() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        let t = tensor_mut(ts, T_DIRECTIONS);
        t.3.pop();
        t.2 = vec![14];
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::WrongShape { .. }), "{e:?}");
    assert_msg(&e, &[DATA_FILE, "`directions`", "[14]", "(N) = (15)"]);
}

#[test]
fn wrong_shape_per_episode() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| {
        let t = tensor_mut(ts, T_EPISODE_OFFSETS);
        t.3 = i64_bytes(&[0, 3, 8, 9, 15]);
        t.2 = vec![5];
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::WrongShape { .. }), "{e:?}");
    assert_msg(&e, &["`episode_offsets`", "[5]", "(E + 1) = (6)"]);
}

fn bad_offsets(name: &str, offsets: &[i64], parts: &[&str]) {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| tensor_mut(ts, name).3 = i64_bytes(offsets));
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::InvalidOffsets { .. }), "{e:?}");
    assert_msg(&e, &[DATA_FILE, &format!("`{name}`")]);
    assert_msg(&e, parts);
}

#[test]
fn bad_episode_offsets() {
    bad_offsets(
        T_EPISODE_OFFSETS,
        &[0, 3, 9, 8, 13, 15],
        &["not monotone", "offset[2] = 9 > offset[3] = 8"],
    );
    bad_offsets(
        T_EPISODE_OFFSETS,
        &[0, 3, 8, 9, 13, 14],
        &["last offset is 14, expected 15", "`actions`"],
    );
    bad_offsets(
        T_EPISODE_OFFSETS,
        &[0, 3, 8, 9, 13, 16],
        &["last offset is 16, expected 15"],
    );
    bad_offsets(
        T_EPISODE_OFFSETS,
        &[1, 3, 8, 9, 13, 15],
        &["first offset is 1, expected 0"],
    );
    bad_offsets(
        T_EPISODE_OFFSETS,
        &[0, -3, 8, 9, 13, 15],
        &["offset -3 at index 1 is negative"],
    );
}

#[test]
fn bad_instruction_offsets() {
    let d = tmp();
    write_sample(d.path());
    let len = read_tensors(d.path())
        .into_iter()
        .find(|t| t.0 == T_INSTRUCTIONS)
        .unwrap()
        .2[0] as i64;
    bad_offsets(
        T_INSTRUCTION_OFFSETS,
        &[0, 10, 5, 20, 30, len],
        &["not monotone"],
    );
    bad_offsets(
        T_INSTRUCTION_OFFSETS,
        &[0, 10, 15, 20, 30, len + 1],
        &["expected", "the length of `instructions`"],
    );
}

#[test]
fn action_out_of_range() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| tensor_mut(ts, T_ACTIONS).3[9] = 7);
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::InvalidValue { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            DATA_FILE,
            "`actions`",
            "value 7 at index 9",
            "expected 0..7",
        ],
    );
}

#[test]
fn direction_out_of_range() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| tensor_mut(ts, T_DIRECTIONS).3[14] = 4);
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::InvalidValue { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            DATA_FILE,
            "`directions`",
            "value 4 at index 14",
            "expected 0..4",
        ],
    );
}

#[test]
fn success_flag_out_of_range() {
    let d = tmp();
    write_sample(d.path());
    rewrite_tensors(d.path(), |ts| tensor_mut(ts, T_EPISODE_SUCCESS).3[1] = 2);
    let e = err_of(Dataset::open(d.path()));
    assert_msg(
        &e,
        &["`episode_success`", "value 2 at index 1", "expected 0..2"],
    );
}

#[test]
fn invalid_utf8_instruction() {
    let d = tmp();
    write_sample(d.path());
    // Episode 1 starts right after episode 0's instruction.
    let start = sample()[0].instruction.len();
    rewrite_tensors(d.path(), |ts| {
        tensor_mut(ts, T_INSTRUCTIONS).3[start + 2] = 0xff
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(
        matches!(e, DataError::InvalidUtf8 { episode: 1, .. }),
        "{e:?}"
    );
    assert_msg(
        &e,
        &[DATA_FILE, "`instructions`", "episode 1", "not valid UTF-8"],
    );

    // Offsets that split a multi-byte character are caught the same way.
    let d = tmp();
    write_sample(d.path());
    let eps = sample();
    let ends: Vec<i64> = eps
        .iter()
        .scan(0i64, |acc, ep| {
            *acc += ep.instruction.len() as i64;
            Some(*acc)
        })
        .collect();
    let a_grave = ends[3] + "aller ".len() as i64 + 1; // inside "à"
    rewrite_tensors(d.path(), |ts| {
        tensor_mut(ts, T_INSTRUCTION_OFFSETS).3 =
            i64_bytes(&[0, ends[0], ends[1], ends[2], a_grave, ends[4]]);
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(
        matches!(e, DataError::InvalidUtf8 { episode: 3, .. }),
        "{e:?}"
    );
}

#[test]
fn hash_mismatch() {
    let d = tmp();
    let s = write_sample(d.path());
    let mut bytes = std::fs::read(data_path(d.path())).unwrap();
    let last = bytes.len() - 1; // the last byte of some tensor: same size, valid structure
    bytes[last] ^= 0x01;
    std::fs::write(data_path(d.path()), &bytes).unwrap();
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::HashMismatch { .. }), "{e:?}");
    let found = super::format::hex(&Sha256::digest(&bytes));
    assert_msg(
        &e,
        &[
            DATA_FILE,
            "SHA-256",
            &found,
            &s.manifest.data_sha256,
            "corrupted",
        ],
    );
    // The unverified open does not hash, so the flipped byte goes unnoticed if it is valid.
    let r = Dataset::open_unverified(d.path());
    if let Err(e) = r {
        assert!(!matches!(e, DataError::HashMismatch { .. }));
    }
}

#[test]
fn malformed_hash_in_manifest() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["data_sha256"] = "abc".into());
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::InvalidManifest { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "data_sha256", "64 lower-case hex"]);
}

#[test]
fn episode_count_mismatch() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["num_episodes"] = 6.into());
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::ManifestMismatch { .. }), "{e:?}");
    assert_msg(
        &e,
        &[MANIFEST_FILE, DATA_FILE, "num_episodes = 6", "5 episodes"],
    );

    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["num_steps"] = 14.into());
    let e = err_of(Dataset::open_unverified(d.path()));
    assert_msg(&e, &[MANIFEST_FILE, "num_steps = 14", "15 steps"]);

    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["num_successes"] = 4.into());
    let e = err_of(Dataset::open_unverified(d.path()));
    assert_msg(&e, &[MANIFEST_FILE, "num_successes = 4", "3 successful"]);
}

#[test]
fn seeds_mismatch() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| {
        m["seeds"]["ranges"] = serde_json::json!([[0, 3], [10, 11]]);
        m["seeds"]["explicit"] = serde_json::json!([12]);
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::ManifestMismatch { .. }), "{e:?}");
    assert_msg(
        &e,
        &[
            MANIFEST_FILE,
            "seeds",
            "seed 11 is in the data but not the manifest",
        ],
    );

    // The same set written differently is accepted.
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| {
        m["seeds"]["ranges"] = serde_json::json!([[10, 12], [1, 3]]);
        m["seeds"]["explicit"] = serde_json::json!([0, 2]);
    });
    Dataset::open(d.path()).unwrap();

    // A count that disagrees with the ranges is an invalid manifest.
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["seeds"]["count"] = 7.into());
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::InvalidManifest { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "seeds.count is 7", "5 distinct"]);
}

#[test]
fn manifest_seeds_in_eval_range() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| {
        m["eval_seed_policy"]["start"] = 10.into();
        m["eval_seed_policy"]["end"] = 20.into();
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(
        matches!(e, DataError::SeedOverlap { seed: 10, .. }),
        "{e:?}"
    );
    assert_msg(
        &e,
        &[MANIFEST_FILE, "training seed 10", "10..20", "disjoint"],
    );
}

#[test]
fn tensor_spec_mismatch() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| {
        m["tensors"][T_ACTIONS]["shape"] = serde_json::json!([16]);
    });
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::ManifestMismatch { .. }), "{e:?}");
    assert_msg(
        &e,
        &[MANIFEST_FILE, "tensors.actions", "U8 [16]", "U8 [15]"],
    );
}

#[test]
fn writer_rejects_bad_episodes() {
    let meta = DatasetMeta::new(LEVEL, "expert-bot");
    let mut w = DatasetWriter::new(meta.clone());
    w.push(&sample()[0]).unwrap();

    let mut ep = sample()[1].clone();
    ep.actions[2] = 7;
    let e = w.push(&ep).unwrap_err();
    assert_msg(&e, &["episode 1", "action 7 at step 2"]);

    let mut ep = sample()[1].clone();
    ep.directions[0] = 4;
    assert_msg(&w.push(&ep).unwrap_err(), &["direction 4 at step 0"]);

    let mut ep = sample()[1].clone();
    ep.images.pop();
    assert_msg(
        &w.push(&ep).unwrap_err(),
        &["lengths differ: 4 images, 5 directions, 5 actions"],
    );

    let mut ep = sample()[1].clone();
    ep.level = "BabyAI-GoTo-v0".into();
    assert_msg(&w.push(&ep).unwrap_err(), &["level \"BabyAI-GoTo-v0\""]);

    let ep = episode(1, 1, "go to the red ball", 0, false);
    assert_msg(&w.push(&ep).unwrap_err(), &["no steps"]);

    let mut ep = sample()[1].clone();
    ep.max_steps = 4;
    assert_msg(&w.push(&ep).unwrap_err(), &["5 steps but max_steps is 4"]);

    let mut ep = sample()[1].clone();
    ep.seed = DEFAULT_EVAL_SEED_START + 3;
    assert_msg(
        &w.push(&ep).unwrap_err(),
        &["seed 1000000003", "evaluation seed range"],
    );

    // Failed pushes leave the writer unchanged.
    assert_eq!((w.len_episodes(), w.len_steps()), (1, 3));
}

#[test]
fn writer_refuses_existing_dataset_and_overwrites_on_request() {
    let d = tmp();
    let first = write_sample(d.path());
    let e = write_dataset(d.path(), &DatasetMeta::new(LEVEL, "x"), &sample()[..2]).unwrap_err();
    assert!(matches!(e, DataError::AlreadyExists { .. }), "{e:?}");
    assert_msg(&e, &["already exists", "refusing to overwrite"]);
    assert_eq!(Dataset::open(d.path()).unwrap().manifest(), &first.manifest);

    let mut w = DatasetWriter::new(DatasetMeta::new(LEVEL, "x")).overwrite(true);
    for ep in &sample()[..2] {
        w.push(ep).unwrap();
    }
    let second = w.finish(d.path()).unwrap();
    let ds = Dataset::open(d.path()).unwrap();
    assert_eq!(ds.manifest(), &second.manifest);
    assert_eq!(ds.len_episodes(), 2);
    assert_ne!(first.manifest.data_sha256, second.manifest.data_sha256);
}

#[test]
fn open_dataset_survives_overwrite() {
    // Writers rename a new file into place, so a dataset already open keeps its bytes.
    let d = tmp();
    write_sample(d.path());
    let old = Dataset::open(d.path()).unwrap();
    let mut w = DatasetWriter::new(DatasetMeta::new(LEVEL, "x")).overwrite(true);
    w.push(&sample()[1]).unwrap();
    w.finish(d.path()).unwrap();
    assert_eq!(old.len_episodes(), 5);
    assert_eq!(old.episode(4).to_episode(LEVEL), sample()[4]);
    assert_eq!(Dataset::open(d.path()).unwrap().len_episodes(), 1);
}

#[test]
fn writer_checks_eval_policy() {
    let d = tmp();
    let mut meta = DatasetMeta::new(LEVEL, "expert-bot");
    meta.eval_seed_policy = EvalSeedPolicy {
        start: 10,
        end: 100,
        note: String::new(),
    };
    let e = write_dataset(d.path(), &meta, &sample()).unwrap_err();
    assert_msg(
        &e,
        &[
            "episode 3",
            "seed 10 lies in the evaluation seed range 10..100",
        ],
    );
    // Nothing was written.
    assert!(!d.path().join(MANIFEST_FILE).exists());
    assert!(!d.path().join(DATA_FILE).exists());
}

#[test]
fn seeds_overlap_finds_first_shared_seed() {
    let d = tmp();
    let s = write_sample(d.path());
    let m = &s.manifest;
    assert_eq!(seeds_overlap(m, 3..10), None);
    assert_eq!(seeds_overlap(m, [50, 11, 2].into_iter()), Some(11));
    assert_eq!(
        seeds_overlap(m, m.eval_seed_policy.seeds(1000).unwrap()),
        None
    );
    assert_eq!(seeds_overlap(m, std::iter::empty()), None);
}

/// Timing at the scale of 10k GoToSeq demos (1.5M steps, 220 MB of observations):
/// `cargo test --release --lib data::tests::large_dataset_timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn large_dataset_timing() {
    use std::time::Instant;
    let d = tmp();
    let (episodes, len) = (10_000usize, 150usize);
    let t0 = Instant::now();
    let mut w = DatasetWriter::with_capacity(
        DatasetMeta::new(LEVEL, "expert-bot"),
        episodes,
        episodes * len,
    );
    let ep = episode(
        0,
        0,
        "go to the red ball, then pick up a blue key on your left",
        len,
        true,
    );
    for i in 0..episodes {
        let mut v = ep.view();
        v.seed = i as u64;
        v.max_steps = 1000;
        w.push_view(&v).unwrap();
    }
    let t1 = Instant::now();
    let s = w.finish(d.path()).unwrap();
    let t2 = Instant::now();
    let ds = Dataset::open(d.path()).unwrap();
    let t3 = Instant::now();
    let ds2 = Dataset::open_unverified(d.path()).unwrap();
    let t4 = Instant::now();
    let info = DatasetInfo::compute(&ds);
    let t5 = Instant::now();
    let sum: u64 = ds.iter().map(|v| u64::from(v.images[v.len() - 1][5])).sum();
    let t6 = Instant::now();
    println!(
        "{} MB: push {:?}, write {:?}, open {:?}, open_unverified {:?}, info {:?}, iterate {:?} ({sum})",
        s.manifest.data_bytes >> 20,
        t1 - t0,
        t2 - t1,
        t3 - t2,
        t4 - t3,
        t5 - t4,
        t6 - t5
    );
    assert_eq!(ds2.len_steps(), episodes * len);
    assert_eq!(info.distinct_templates, 1);
}

#[test]
fn corrupted_bytes_never_panic() {
    let d = tmp();
    write_sample(d.path());
    let good = std::fs::read(data_path(d.path())).unwrap();
    let header_end = 8 + u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut errors = 0;
    for round in 0..400 {
        let mut bytes = good.clone();
        match round % 4 {
            // A random byte anywhere.
            0 => {
                let i = next() as usize % bytes.len();
                bytes[i] = next() as u8;
            }
            // A digit in the header (shapes and offsets) changed to another digit.
            1 | 2 => {
                let digits: Vec<usize> = (8..header_end)
                    .filter(|&i| bytes[i].is_ascii_digit())
                    .collect();
                let i = digits[next() as usize % digits.len()];
                bytes[i] = b'0' + (next() % 10) as u8;
            }
            // Truncation.
            _ => bytes.truncate(next() as usize % bytes.len()),
        }
        replace_data(d.path(), &bytes);
        if let Ok(ds) = Dataset::open_unverified(d.path()) {
            // Whatever opens must be internally consistent.
            let steps: usize = ds.iter().map(|v| v.len()).sum();
            assert_eq!(steps, ds.len_steps());
            let _ = DatasetInfo::compute(&ds).to_string();
        } else {
            errors += 1;
        }
    }
    assert!(errors > 100, "{errors}");
}

#[test]
fn dataset_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<Dataset>();
    check::<EpisodeView<'static>>();
    check::<DataError>();
}
