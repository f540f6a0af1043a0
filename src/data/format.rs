//! Writing datasets: the tensor schema of `data.safetensors` and the atomic [`DatasetWriter`].
//!
//! A write goes: write `data.safetensors` to a temporary file in the dataset directory while
//! hashing it, fsync; the same for `manifest.json`; only then (if overwriting) remove the old
//! `manifest.json`, rename the data file and then the manifest into place, fsyncing the
//! directory. The manifest is the commit point: a directory without one is not a dataset, and a
//! crash at any point leaves either the old dataset, or (only within the final renames) no
//! manifest, never a manifest that describes a half-written data file. A write that fails (disk
//! full, killed) before the final renames leaves the old dataset as it was.

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use safetensors::tensor::TensorInfo;
use safetensors::Dtype;
use sha2::{Digest, Sha256};

use super::episode::{images_as_bytes, Episode, EpisodeView, IMAGE_BYTES};
use super::episode::{NUM_ACTIONS, NUM_DIRECTIONS};
use super::error::DataError;
use super::manifest::{EvalSeedPolicy, Manifest, SeedSet, TensorSpec};
use super::manifest::{DATA_FILE, FORMAT_NAME, FORMAT_VERSION, MANIFEST_FILE};
use crate::env::babyai::Level;
use crate::tmpfile::TempFile;

/// Tensor `observations`: `U8 (N, 7, 7, 3)`.
pub const T_OBSERVATIONS: &str = "observations";
/// Tensor `directions`: `U8 (N)`.
pub const T_DIRECTIONS: &str = "directions";
/// Tensor `actions`: `U8 (N)`.
pub const T_ACTIONS: &str = "actions";
/// Tensor `episode_offsets`: `I64 (E + 1)` (`U64` is also read).
pub const T_EPISODE_OFFSETS: &str = "episode_offsets";
/// Tensor `episode_seeds`: `U64 (E)`.
pub const T_EPISODE_SEEDS: &str = "episode_seeds";
/// Tensor `episode_success`: `U8 (E)`, 0 or 1 (`BOOL` is also read).
pub const T_EPISODE_SUCCESS: &str = "episode_success";
/// Tensor `episode_max_steps`: `U32 (E)`.
pub const T_EPISODE_MAX_STEPS: &str = "episode_max_steps";
/// Tensor `instructions`: `U8 (L)`, all instructions' UTF-8 bytes concatenated.
pub const T_INSTRUCTIONS: &str = "instructions";
/// Tensor `instruction_offsets`: `I64 (E + 1)` (`U64` is also read).
pub const T_INSTRUCTION_OFFSETS: &str = "instruction_offsets";

/// The manifest-level description of a dataset to write; the writer fills in counts, seeds,
/// hashes and shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetMeta {
    /// Level of every episode.
    pub level: Level,
    /// What produced the demonstrations, e.g. `"expert-bot"`.
    pub generator: String,
    /// Note stored as `seeds.note` (how the seeds were chosen).
    pub seed_note: String,
    /// Note stored as the manifest's `note`.
    pub note: String,
    /// Evaluation seed range; training seeds must lie outside it.
    pub eval_seed_policy: EvalSeedPolicy,
    /// Free-form JSON stored as the manifest's `extra`.
    pub extra: serde_json::Value,
}

impl DatasetMeta {
    /// Meta with empty notes, the default evaluation policy and an empty `extra` object.
    pub fn new(level: Level, generator: impl Into<String>) -> Self {
        DatasetMeta {
            level,
            generator: generator.into(),
            seed_note: String::new(),
            note: String::new(),
            eval_seed_policy: EvalSeedPolicy::default(),
            extra: serde_json::Value::Object(Default::default()),
        }
    }
}

/// What a finished write produced.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSummary {
    /// The dataset directory.
    pub dir: PathBuf,
    /// The manifest written (with counts, seeds and the data hash).
    pub manifest: Manifest,
}

/// Accumulates episodes into the flat arrays of the on-disk format, then writes them atomically.
///
/// Each pushed episode is validated and appended once to the flat buffers; [`finish`] streams
/// those buffers to disk without further copies.
///
/// [`finish`]: DatasetWriter::finish
#[derive(Debug)]
pub struct DatasetWriter {
    meta: DatasetMeta,
    overwrite: bool,
    observations: Vec<u8>,
    directions: Vec<u8>,
    actions: Vec<u8>,
    episode_offsets: Vec<u64>,
    seeds: Vec<u64>,
    success: Vec<u8>,
    max_steps: Vec<u32>,
    instructions: Vec<u8>,
    instruction_offsets: Vec<u64>,
}

impl DatasetWriter {
    /// An empty writer.
    pub fn new(meta: DatasetMeta) -> Self {
        Self::with_capacity(meta, 0, 0)
    }

    /// An empty writer with room for `episodes` episodes of `steps` steps in all.
    pub fn with_capacity(meta: DatasetMeta, episodes: usize, steps: usize) -> Self {
        let mut episode_offsets = Vec::with_capacity(episodes + 1);
        episode_offsets.push(0);
        let mut instruction_offsets = Vec::with_capacity(episodes + 1);
        instruction_offsets.push(0);
        DatasetWriter {
            meta,
            overwrite: false,
            observations: Vec::with_capacity(steps.saturating_mul(IMAGE_BYTES)),
            directions: Vec::with_capacity(steps),
            actions: Vec::with_capacity(steps),
            episode_offsets,
            seeds: Vec::with_capacity(episodes),
            success: Vec::with_capacity(episodes),
            max_steps: Vec::with_capacity(episodes),
            instructions: Vec::with_capacity(episodes.saturating_mul(48)),
            instruction_offsets,
        }
    }

    /// Whether [`finish`](Self::finish) may replace an existing dataset (default: no).
    pub fn overwrite(mut self, yes: bool) -> Self {
        self.overwrite = yes;
        self
    }

    /// Episodes pushed so far.
    pub fn len_episodes(&self) -> usize {
        self.seeds.len()
    }

    /// Steps pushed so far.
    pub fn len_steps(&self) -> usize {
        self.actions.len()
    }

    /// Validates and appends an episode. Its level must be the dataset's.
    pub fn push(&mut self, ep: &Episode) -> Result<(), DataError> {
        if ep.level != self.meta.level {
            return Err(DataError::InvalidEpisode {
                index: self.len_episodes(),
                reason: format!(
                    "level {:?} differs from the dataset's level {:?}",
                    ep.level.gym_id(),
                    self.meta.level.gym_id()
                ),
            });
        }
        self.push_view(&ep.view())
    }

    /// Validates and appends a borrowed episode (e.g. one read from another dataset of the same
    /// level). The view's `index` and `step_offset` are ignored.
    pub fn push_view(&mut self, ep: &EpisodeView<'_>) -> Result<(), DataError> {
        self.check(ep).map_err(|reason| DataError::InvalidEpisode {
            index: self.len_episodes(),
            reason,
        })?;
        self.observations
            .extend_from_slice(images_as_bytes(ep.images));
        self.directions.extend_from_slice(ep.directions);
        self.actions.extend_from_slice(ep.actions);
        self.episode_offsets.push(self.actions.len() as u64);
        self.seeds.push(ep.seed);
        self.success.push(u8::from(ep.success));
        self.max_steps.push(ep.max_steps);
        self.instructions
            .extend_from_slice(ep.instruction.as_bytes());
        self.instruction_offsets
            .push(self.instructions.len() as u64);
        Ok(())
    }

    fn check(&self, ep: &EpisodeView<'_>) -> Result<(), String> {
        let t = ep.actions.len();
        if ep.images.len() != t || ep.directions.len() != t {
            return Err(format!(
                "lengths differ: {} images, {} directions, {} actions",
                ep.images.len(),
                ep.directions.len(),
                t
            ));
        }
        if t == 0 {
            return Err("episode has no steps".to_string());
        }
        if t as u64 > u64::from(ep.max_steps) {
            return Err(format!(
                "episode has {t} steps but max_steps is {}",
                ep.max_steps
            ));
        }
        if let Some((i, a)) = ep
            .actions
            .iter()
            .enumerate()
            .find(|(_, &a)| usize::from(a) >= NUM_ACTIONS)
        {
            return Err(format!(
                "action {a} at step {i} is out of range 0..{NUM_ACTIONS}"
            ));
        }
        if let Some((i, d)) = ep
            .directions
            .iter()
            .enumerate()
            .find(|(_, &d)| usize::from(d) >= NUM_DIRECTIONS)
        {
            return Err(format!(
                "direction {d} at step {i} is out of range 0..{NUM_DIRECTIONS}"
            ));
        }
        let p = &self.meta.eval_seed_policy;
        if p.contains(ep.seed) {
            return Err(format!(
                "seed {} lies in the evaluation seed range {}..{}; training and evaluation \
                 seeds must be disjoint",
                ep.seed, p.start, p.end
            ));
        }
        Ok(())
    }

    /// Writes the dataset to `dir` (created if needed) atomically and returns its summary.
    pub fn finish(self, dir: impl AsRef<Path>) -> Result<DatasetSummary, DataError> {
        let dir = dir.as_ref();
        let manifest_path = dir.join(MANIFEST_FILE);
        let data_path = dir.join(DATA_FILE);
        let n = self.actions.len();
        let e = self.seeds.len();

        let seeds = SeedSet::from_seeds(self.seeds.iter().copied(), self.meta.seed_note.clone());
        let p = &self.meta.eval_seed_policy;
        if p.start > p.end {
            return Err(DataError::InvalidManifest {
                path: manifest_path,
                reason: format!(
                    "eval_seed_policy.start {} is after eval_seed_policy.end {}",
                    p.start, p.end
                ),
            });
        }
        if let Some(seed) = seeds.first_in_range(p.start, p.end) {
            return Err(DataError::SeedOverlap {
                path: dir.to_path_buf(),
                seed,
                start: p.start,
                end: p.end,
            });
        }

        std::fs::create_dir_all(dir).map_err(|e| DataError::io(dir, "creating", e))?;
        // What a killed writer left here (its whole data file, maybe) goes before we add more.
        crate::tmpfile::sweep_stale(dir);
        if std::fs::symlink_metadata(&manifest_path).is_ok() && !self.overwrite {
            return Err(DataError::AlreadyExists {
                path: dir.to_path_buf(),
            });
        }

        let le64 =
            |v: &[u64]| -> Vec<u8> { v.iter().flat_map(|&x| (x as i64).to_le_bytes()).collect() };
        let tensors: Vec<OutTensor<'_>> = vec![
            OutTensor::new(
                T_OBSERVATIONS,
                Dtype::U8,
                vec![n, 7, 7, 3],
                Cow::Borrowed(&self.observations),
            ),
            OutTensor::new(
                T_DIRECTIONS,
                Dtype::U8,
                vec![n],
                Cow::Borrowed(&self.directions),
            ),
            OutTensor::new(T_ACTIONS, Dtype::U8, vec![n], Cow::Borrowed(&self.actions)),
            OutTensor::new(
                T_EPISODE_OFFSETS,
                Dtype::I64,
                vec![e + 1],
                Cow::Owned(le64(&self.episode_offsets)),
            ),
            OutTensor::new(
                T_EPISODE_SEEDS,
                Dtype::U64,
                vec![e],
                Cow::Owned(self.seeds.iter().flat_map(|s| s.to_le_bytes()).collect()),
            ),
            OutTensor::new(
                T_EPISODE_SUCCESS,
                Dtype::U8,
                vec![e],
                Cow::Borrowed(&self.success),
            ),
            OutTensor::new(
                T_EPISODE_MAX_STEPS,
                Dtype::U32,
                vec![e],
                Cow::Owned(
                    self.max_steps
                        .iter()
                        .flat_map(|s| s.to_le_bytes())
                        .collect(),
                ),
            ),
            OutTensor::new(
                T_INSTRUCTIONS,
                Dtype::U8,
                vec![self.instructions.len()],
                Cow::Borrowed(&self.instructions),
            ),
            OutTensor::new(
                T_INSTRUCTION_OFFSETS,
                Dtype::I64,
                vec![e + 1],
                Cow::Owned(le64(&self.instruction_offsets)),
            ),
        ];
        let specs = tensors
            .iter()
            .map(|t| {
                (
                    t.name.to_string(),
                    TensorSpec {
                        dtype: dtype_name(t.dtype),
                        shape: t.shape.iter().map(|&d| d as u64).collect(),
                    },
                )
            })
            .collect();

        // The new files are written beside the old dataset, which stays whole until both are.
        let data_tmp = write_staged(&data_path, |w| write_safetensors(w, &tensors, &data_path))?;
        let (data_bytes, data_sha256) = (data_tmp.bytes, data_tmp.sha256.clone());
        drop(tensors);

        let manifest = Manifest {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            level: self.meta.level,
            generator: self.meta.generator,
            num_episodes: e as u64,
            num_steps: n as u64,
            num_successes: self.success.iter().filter(|&&s| s != 0).count() as u64,
            seeds,
            eval_seed_policy: self.meta.eval_seed_policy,
            tool: env!("CARGO_PKG_NAME").to_string(),
            tool_version: env!("CARGO_PKG_VERSION").to_string(),
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            data_bytes,
            data_sha256,
            tensors: specs,
            note: self.meta.note,
            extra: self.meta.extra,
        };
        manifest.check(&manifest_path)?;
        let json = serde_json::to_vec_pretty(&manifest).map_err(|err| DataError::ManifestJson {
            path: manifest_path.clone(),
            err,
        })?;
        let manifest_tmp = write_staged(&manifest_path, |w| {
            w.write_all(&json)
                .and_then(|()| w.write_all(b"\n"))
                .map_err(|e| DataError::io(&manifest_path, "writing", e))
        })?;
        if std::fs::symlink_metadata(&manifest_path).is_ok() {
            // Uncommit the old dataset first, so that no manifest ever describes the new data
            // file before its hash is known (or the new manifest the old data file).
            std::fs::remove_file(&manifest_path)
                .map_err(|e| DataError::io(&manifest_path, "removing", e))?;
            sync_dir(dir)?;
        }
        data_tmp.commit(dir, &data_path)?;
        manifest_tmp.commit(dir, &manifest_path)?;
        Ok(DatasetSummary {
            dir: dir.to_path_buf(),
            manifest,
        })
    }
}

/// Writes `episodes` as a dataset in `dir` (which must not already hold one).
pub fn write_dataset(
    dir: impl AsRef<Path>,
    meta: &DatasetMeta,
    episodes: &[Episode],
) -> Result<DatasetSummary, DataError> {
    let steps = episodes.iter().map(Episode::len).sum();
    let mut w = DatasetWriter::with_capacity(meta.clone(), episodes.len(), steps);
    for ep in episodes {
        w.push(ep)?;
    }
    w.finish(dir)
}

/// The safetensors spelling of a dtype (`"U8"`, `"I64"`, ...).
pub(crate) fn dtype_name(d: Dtype) -> String {
    format!("{d:?}")
}

struct OutTensor<'a> {
    name: &'static str,
    dtype: Dtype,
    shape: Vec<usize>,
    data: Cow<'a, [u8]>,
}

impl<'a> OutTensor<'a> {
    fn new(name: &'static str, dtype: Dtype, shape: Vec<usize>, data: Cow<'a, [u8]>) -> Self {
        debug_assert_eq!(
            shape.iter().product::<usize>() * dtype.bitsize() / 8,
            data.len(),
            "{name}"
        );
        OutTensor {
            name,
            dtype,
            shape,
            data,
        }
    }
}

/// Streams a safetensors file: 8-byte little-endian header length, JSON header padded with spaces
/// to a multiple of 8, then the tensors in the order the safetensors crate uses (descending
/// alignment, then name), so that 8-byte tensors are 8-byte aligned in a memory map.
fn write_safetensors(
    w: &mut dyn Write,
    tensors: &[OutTensor<'_>],
    path: &Path,
) -> Result<(), DataError> {
    let mut order: Vec<&OutTensor<'_>> = tensors.iter().collect();
    order.sort_by(|a, b| b.dtype.cmp(&a.dtype).then(a.name.cmp(b.name)));
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".to_string(),
        serde_json::json!({ "format": FORMAT_NAME, "version": FORMAT_VERSION.to_string() }),
    );
    let mut offset = 0usize;
    for t in &order {
        let info = TensorInfo {
            dtype: t.dtype,
            shape: t.shape.clone(),
            data_offsets: (offset, offset + t.data.len()),
        };
        offset += t.data.len();
        let v = serde_json::to_value(&info).map_err(|e| DataError::SafeTensors {
            path: path.to_path_buf(),
            reason: format!("serialising the header: {e}"),
        })?;
        header.insert(t.name.to_string(), v);
    }
    let mut hb = serde_json::to_vec(&header).map_err(|e| DataError::SafeTensors {
        path: path.to_path_buf(),
        reason: format!("serialising the header: {e}"),
    })?;
    hb.resize(hb.len().div_ceil(8) * 8, b' ');
    let io = |e| DataError::io(path, "writing", e);
    w.write_all(&(hb.len() as u64).to_le_bytes()).map_err(io)?;
    w.write_all(&hb).map_err(io)?;
    for t in &order {
        w.write_all(&t.data).map_err(io)?;
    }
    Ok(())
}

/// A writer that hashes what passes through it.
struct HashWriter<W> {
    inner: W,
    hasher: Sha256,
    bytes: u64,
}

impl<W: Write> Write for HashWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.bytes += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// A fsynced temporary file waiting to be renamed into place (removed if dropped before).
struct Staged {
    tmp: TempFile,
    /// Size and SHA-256 (hex) of what was written.
    bytes: u64,
    sha256: String,
}

impl Staged {
    /// Renames the file over `dest` and fsyncs `dir`.
    fn commit(self, dir: &Path, dest: &Path) -> Result<(), DataError> {
        self.tmp
            .commit(dest)
            .map_err(|e| DataError::io(&e.path, e.action, e.err))?;
        sync_dir(dir)
    }
}

/// Writes the future content of `dest`: `body` writes into a temporary file beside it, which is
/// then flushed and fsynced; [`Staged::commit`] renames it into place. On any error the
/// temporary file is removed.
// On wasm32 (the web explorer, which never writes datasets) `File` is a stub without `Drop`.
#[cfg_attr(target_arch = "wasm32", allow(clippy::drop_non_drop))]
fn write_staged(
    dest: &Path,
    body: impl FnOnce(&mut dyn Write) -> Result<(), DataError>,
) -> Result<Staged, DataError> {
    let (tmp, file) =
        TempFile::create_for(dest).map_err(|e| DataError::io(&e.path, e.action, e.err))?;
    let mut w = HashWriter {
        inner: BufWriter::with_capacity(1 << 20, file),
        hasher: Sha256::new(),
        bytes: 0,
    };
    body(&mut w)?;
    let HashWriter {
        inner,
        hasher,
        bytes,
    } = w;
    let file: File = inner
        .into_inner()
        .map_err(|e| DataError::io(tmp.path(), "writing", e.into_error()))?;
    file.sync_all()
        .map_err(|e| DataError::io(tmp.path(), "syncing", e))?;
    drop(file);
    Ok(Staged {
        tmp,
        bytes,
        sha256: hex(&hasher.finalize()),
    })
}

/// Fsyncs a directory so that renames in it are durable (a no-op where directories cannot be
/// opened as files).
fn sync_dir(dir: &Path) -> Result<(), DataError> {
    #[cfg(unix)]
    {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| DataError::io(dir, "syncing directory", e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Lower-case hex of `bytes`.
pub(crate) fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for &b in bytes {
        s.push(char::from(DIGITS[usize::from(b >> 4)]));
        s.push(char::from(DIGITS[usize::from(b & 15)]));
    }
    s
}

/// Lower-case hex SHA-256 of `bytes`.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}
