//! Every validation error of the reader: a missing, malformed, truncated or inconsistent
//! dataset is refused with an error naming the file and the problem.

use super::*;

#[test]
fn missing_manifest() {
    let d = tmp();
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "missing dataset manifest"]);
}

/// The level is typed when the manifest is read (issue 11): an unknown name is refused there,
/// naming the file, the name and the closest level, not later by whoever re-parses a string.
#[test]
fn manifest_with_an_unknown_level_item3() {
    let d = tmp();
    write_sample(d.path());
    edit_manifest(d.path(), |m| m["level"] = "BabyAI-GoToSeqq-v0".into());
    let e = err_of(Dataset::open(d.path()));
    assert!(matches!(e, DataError::ManifestJson { .. }), "{e:?}");
    assert_msg(&e, &[MANIFEST_FILE, "BabyAI-GoToSeqq-v0", "GoToSeq"]);
    // The short name is read too, and written back as the gym id.
    edit_manifest(d.path(), |m| m["level"] = "GoToSeq".into());
    assert_eq!(Dataset::open_unverified(d.path()).unwrap().level(), LEVEL);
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
