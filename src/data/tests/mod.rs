//! Tests of the dataset layer: round trips, writer rules, and seeds; every validation error is in
//! [`refused`].

use std::path::{Path, PathBuf};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use sha2::{Digest, Sha256};

use super::*;
use crate::env::babyai::Level;

mod refused;

pub(super) const LEVEL: Level = Level::GoToSeq;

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
        level: LEVEL,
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
    ep.level = Level::GoTo;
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

/// Issue 11 item 6: a seed range past `u64::MAX` (`lcsd gen --seed S --episodes N` with
/// `S + N` overflowing) is refused naming both flags, before any episode runs or anything is
/// written, by the generator itself as well as by the dataset writer; the largest range that
/// fits is accepted.
#[test]
fn gen_seed_range_past_u64_max_is_refused_naming_the_flags_item6() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let cfg = |seed: u64, episodes: u64| GenConfig {
        level: Level::GoToRedBall,
        episodes,
        seed,
        threads: 1,
    };
    let ran = AtomicUsize::new(0);
    let on_done = || {
        ran.fetch_add(1, Ordering::Relaxed);
    };
    for (seed, episodes) in [(u64::MAX, 1), (u64::MAX - 2, 5), (2, u64::MAX)] {
        let c = cfg(seed, episodes);
        let want = [
            format!("--seed {seed} + --episodes {episodes}"),
            format!("past the largest level seed {}", u64::MAX),
            "wrap around".to_string(),
        ];
        let want: Vec<&str> = want.iter().map(String::as_str).collect();
        assert_msg(&c.seed_end().unwrap_err(), &want);
        let e = generate_demos(&c, &on_done).map(|_| ()).unwrap_err();
        assert_msg(&e, &want);
        let d = tmp();
        let out = d.path().join("ds");
        let e = write_bot_dataset(&c, &out, false, &on_done)
            .map(|_| ())
            .unwrap_err();
        assert_msg(&e, &want);
        assert!(!out.exists(), "nothing is created for {seed} + {episodes}");
    }
    assert_eq!(ran.load(Ordering::Relaxed), 0, "no episode ran");
    // The range may end exactly at u64::MAX (exclusive): the last seed is u64::MAX - 1.
    assert_eq!(cfg(u64::MAX - 1, 1).seed_end().unwrap(), u64::MAX);
    assert_eq!(cfg(u64::MAX, 0).seed_end().unwrap(), u64::MAX);
    let g = generate_demos(&cfg(u64::MAX - 1, 1), &on_done).unwrap();
    assert_eq!(g.episodes.len() + g.failed.len(), 1);
    let seed = g
        .episodes
        .first()
        .map_or_else(|| g.failed[0].seed, |e| e.seed);
    assert_eq!(seed, u64::MAX - 1);
    assert_eq!(ran.load(Ordering::Relaxed), 1);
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
