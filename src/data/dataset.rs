//! Reading datasets: [`Dataset`] memory-maps `data.safetensors`, validates it against the
//! schema and the manifest, and hands out zero-copy [`EpisodeView`]s.

use std::collections::{BTreeMap, HashMap};
#[cfg(not(target_arch = "wasm32"))]
use std::fs::File;
use std::ops::Range;
use std::path::{Path, PathBuf};

#[cfg(not(target_arch = "wasm32"))]
use memmap2::Mmap;
/// The web build has no files to map: the data file's bytes as fetched over HTTP (`crate::vfs`).
#[cfg(target_arch = "wasm32")]
type Mmap = std::sync::Arc<[u8]>;
use safetensors::tensor::{Metadata, TensorInfo};
use safetensors::{Dtype, SafeTensorError, SafeTensors};

use super::episode::{as_images, EpisodeView, Image, IMAGE_BYTES, NUM_ACTIONS, NUM_DIRECTIONS};
use super::error::DataError;
use super::format::{dtype_name, sha256_hex};
use super::format::{
    T_ACTIONS, T_DIRECTIONS, T_EPISODE_MAX_STEPS, T_EPISODE_OFFSETS, T_EPISODE_SEEDS,
    T_EPISODE_SUCCESS, T_INSTRUCTIONS, T_INSTRUCTION_OFFSETS, T_OBSERVATIONS,
};
use super::manifest::{in_intervals, Manifest, SeedSet, TensorSpec, DATA_FILE, MANIFEST_FILE};
use crate::env::babyai::Level;

/// A dataset opened read-only: the manifest plus a validated memory map of `data.safetensors`.
///
/// Step arrays (`observations`, `directions`, `actions`, `instructions`) are served straight from
/// the map; the small per-episode arrays are decoded once on open. The map stays valid while the
/// file is replaced by a new write (writers rename a new file into place), but a dataset file must
/// never be modified in place while open.
pub struct Dataset {
    dir: PathBuf,
    manifest: Manifest,
    mmap: Mmap,
    observations: Range<usize>,
    directions: Range<usize>,
    actions: Range<usize>,
    instructions: Range<usize>,
    episode_offsets: Vec<usize>,
    instruction_offsets: Vec<usize>,
    seeds: Vec<u64>,
    success: Vec<bool>,
    max_steps: Vec<u32>,
    hash_verified: bool,
}

impl std::fmt::Debug for Dataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dataset")
            .field("dir", &self.dir)
            .field("level", &self.manifest.level)
            .field("episodes", &self.len_episodes())
            .field("steps", &self.len_steps())
            .field("data_sha256", &self.manifest.data_sha256)
            .field("hash_verified", &self.hash_verified)
            .finish()
    }
}

impl Dataset {
    /// Opens and fully validates the dataset in `dir`, including the SHA-256 of the data file
    /// against the manifest.
    pub fn open(dir: impl AsRef<Path>) -> Result<Dataset, DataError> {
        Self::open_with(dir, true)
    }

    /// Opens and validates the dataset in `dir` without hashing the data file (every structural
    /// check still runs, and the file size must match the manifest).
    pub fn open_unverified(dir: impl AsRef<Path>) -> Result<Dataset, DataError> {
        Self::open_with(dir, false)
    }

    /// Opens the dataset in `dir`, hashing the data file iff `verify_hash`.
    pub fn open_with(dir: impl AsRef<Path>, verify_hash: bool) -> Result<Dataset, DataError> {
        let dir = dir.as_ref();
        let manifest_path = dir.join(MANIFEST_FILE);
        let data_path = dir.join(DATA_FILE);
        let manifest = Manifest::load(&manifest_path)?;

        #[cfg(target_arch = "wasm32")]
        let (mmap, size) = match crate::vfs::read_shared(&data_path) {
            Ok(b) => {
                let n = b.len() as u64;
                (b, n)
            }
            Err(_) => {
                return Err(DataError::MissingFile {
                    path: data_path,
                    what: "tensor file (the manifest exists but its data file does not)",
                })
            }
        };
        #[cfg(not(target_arch = "wasm32"))]
        let file = match File::open(&data_path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(DataError::MissingFile {
                    path: data_path,
                    what: "tensor file (the manifest exists but its data file does not)",
                })
            }
            Err(e) => return Err(DataError::io(&data_path, "opening", e)),
        };
        #[cfg(not(target_arch = "wasm32"))]
        let size = file
            .metadata()
            .map_err(|e| DataError::io(&data_path, "reading metadata of", e))?
            .len();
        if size != manifest.data_bytes {
            return Err(DataError::SizeMismatch {
                path: data_path,
                expected: manifest.data_bytes,
                found: size,
            });
        }
        if size < 8 {
            return Err(DataError::SafeTensors {
                path: data_path,
                reason: format!("file is {size} bytes, shorter than the 8-byte header length"),
            });
        }
        // SAFETY: the map is read-only and the format's writers never modify a data file in
        // place (they rename a new file over it), so the mapped bytes do not change while mapped.
        // Everything read from the map is validated before use.
        #[cfg(not(target_arch = "wasm32"))]
        let mmap =
            unsafe { Mmap::map(&file) }.map_err(|e| DataError::io(&data_path, "mapping", e))?;
        #[cfg(not(target_arch = "wasm32"))]
        drop(file);

        let (layout, hash) = if verify_hash {
            let (l, h) = rayon::join(|| parse_layout(&mmap, &data_path), || sha256_hex(&mmap));
            (l, Some(h))
        } else {
            (parse_layout(&mmap, &data_path), None)
        };
        let layout = layout?;
        if let Some(found) = hash {
            if found != manifest.data_sha256 {
                return Err(DataError::HashMismatch {
                    path: data_path,
                    expected: manifest.data_sha256.clone(),
                    found,
                });
            }
        }
        cross_check(&manifest, &layout, &manifest_path, &data_path)?;

        Ok(Dataset {
            dir: dir.to_path_buf(),
            manifest,
            mmap,
            observations: layout.observations,
            directions: layout.directions,
            actions: layout.actions,
            instructions: layout.instructions,
            episode_offsets: layout.episode_offsets,
            instruction_offsets: layout.instruction_offsets,
            seeds: layout.seeds,
            success: layout.success,
            max_steps: layout.max_steps,
            hash_verified: verify_hash,
        })
    }

    /// The dataset directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The level of every episode.
    pub fn level(&self) -> Level {
        self.manifest.level
    }

    /// Hex SHA-256 of `data.safetensors` as the manifest records it (verified iff
    /// [`hash_verified`](Self::hash_verified)).
    pub fn data_sha256(&self) -> &str {
        &self.manifest.data_sha256
    }

    /// Whether the data file was hashed and matched the manifest on open.
    pub fn hash_verified(&self) -> bool {
        self.hash_verified
    }

    /// Number of episodes `E`.
    pub fn len_episodes(&self) -> usize {
        self.seeds.len()
    }

    /// Number of steps `N`.
    pub fn len_steps(&self) -> usize {
        self.actions.len()
    }

    /// Whether the dataset has no episodes.
    pub fn is_empty(&self) -> bool {
        self.seeds.is_empty()
    }

    /// Episode `i`, or `None` if `i >= len_episodes()`.
    pub fn get(&self, i: usize) -> Option<EpisodeView<'_>> {
        let s = *self.episode_offsets.get(i)?;
        let e = *self.episode_offsets.get(i + 1)?;
        let is = *self.instruction_offsets.get(i)?;
        let ie = *self.instruction_offsets.get(i + 1)?;
        let instruction = std::str::from_utf8(self.instruction_bytes().get(is..ie)?).ok()?;
        Some(EpisodeView {
            index: i,
            step_offset: s,
            seed: *self.seeds.get(i)?,
            success: *self.success.get(i)?,
            max_steps: *self.max_steps.get(i)?,
            instruction,
            images: self.observations().get(s..e)?,
            directions: self.directions().get(s..e)?,
            actions: self.actions().get(s..e)?,
        })
    }

    /// Episode `i`.
    ///
    /// # Panics
    /// If `i >= len_episodes()` (like slice indexing; use [`get`](Self::get) otherwise).
    pub fn episode(&self, i: usize) -> EpisodeView<'_> {
        match self.get(i) {
            Some(v) => v,
            None => panic!(
                "episode index {i} out of range for a dataset of {} episodes",
                self.len_episodes()
            ),
        }
    }

    /// All episodes in order.
    pub fn iter(
        &self,
    ) -> impl ExactSizeIterator<Item = EpisodeView<'_>> + DoubleEndedIterator + '_ {
        (0..self.len_episodes()).map(move |i| self.episode(i))
    }

    /// Distinct instructions with their episode counts, most frequent first (ties by text).
    pub fn instructions(&self) -> Vec<(&str, usize)> {
        let mut counts: HashMap<&str, usize> = HashMap::new();
        for i in 0..self.len_episodes() {
            if let Some(s) = self.instruction(i) {
                *counts.entry(s).or_default() += 1;
            }
        }
        let mut v: Vec<(&str, usize)> = counts.into_iter().collect();
        v.sort_unstable_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(b.0)));
        v
    }

    /// The instruction of episode `i`.
    pub fn instruction(&self, i: usize) -> Option<&str> {
        let s = *self.instruction_offsets.get(i)?;
        let e = *self.instruction_offsets.get(i + 1)?;
        std::str::from_utf8(self.instruction_bytes().get(s..e)?).ok()
    }

    /// All observations, flat over episodes (`N` images).
    pub fn observations(&self) -> &[Image] {
        self.mmap
            .get(self.observations.clone())
            .and_then(as_images)
            .unwrap_or(&[])
    }

    /// All directions, flat over episodes (`N`).
    pub fn directions(&self) -> &[u8] {
        self.mmap.get(self.directions.clone()).unwrap_or(&[])
    }

    /// All actions, flat over episodes (`N`).
    pub fn actions(&self) -> &[u8] {
        self.mmap.get(self.actions.clone()).unwrap_or(&[])
    }

    /// Start of each episode in the flat step arrays, plus `N` at the end (`E + 1` entries).
    pub fn episode_offsets(&self) -> &[usize] {
        &self.episode_offsets
    }

    /// Level seed of each episode (`E`).
    pub fn seeds(&self) -> &[u64] {
        &self.seeds
    }

    /// Success flag of each episode (`E`).
    pub fn successes(&self) -> &[bool] {
        &self.success
    }

    /// `max_steps` of each episode (`E`).
    pub fn max_steps(&self) -> &[u32] {
        &self.max_steps
    }

    /// The episode holding flat step `step`, or `None` if `step >= len_steps()`.
    pub fn episode_of_step(&self, step: usize) -> Option<usize> {
        if step >= self.len_steps() {
            return None;
        }
        // The last episode whose start is <= step; empty episodes share a start and are skipped.
        Some(self.episode_offsets.partition_point(|&o| o <= step) - 1)
    }

    fn instruction_bytes(&self) -> &[u8] {
        self.mmap.get(self.instructions.clone()).unwrap_or(&[])
    }
}

impl<'a> IntoIterator for &'a Dataset {
    type Item = EpisodeView<'a>;
    type IntoIter = Box<dyn ExactSizeIterator<Item = EpisodeView<'a>> + 'a>;
    fn into_iter(self) -> Self::IntoIter {
        Box::new(self.iter())
    }
}

/// What `parse_layout` found in a data file.
struct Layout {
    observations: Range<usize>,
    directions: Range<usize>,
    actions: Range<usize>,
    instructions: Range<usize>,
    episode_offsets: Vec<usize>,
    instruction_offsets: Vec<usize>,
    seeds: Vec<u64>,
    success: Vec<bool>,
    max_steps: Vec<u32>,
    specs: BTreeMap<String, TensorSpec>,
}

fn describe(e: SafeTensorError) -> String {
    match e {
        SafeTensorError::HeaderTooSmall => "file is shorter than the 8-byte header length".into(),
        SafeTensorError::HeaderTooLarge => "header length is too large".into(),
        SafeTensorError::InvalidHeaderLength => {
            "header length exceeds the file size (truncated file?)".into()
        }
        SafeTensorError::InvalidHeader(_) => "header is not valid UTF-8".into(),
        SafeTensorError::InvalidHeaderDeserialization(_) => {
            "header is not valid JSON tensor metadata".into()
        }
        SafeTensorError::MetadataIncompleteBuffer => {
            "tensor data does not fill the file exactly (truncated file or trailing bytes)".into()
        }
        SafeTensorError::InvalidOffset(name) => format!("tensor `{name}` has invalid data offsets"),
        SafeTensorError::TensorInvalidInfo => {
            "a tensor's byte size does not match its dtype and shape".into()
        }
        SafeTensorError::ValidationOverflow => "a tensor's shape overflows".into(),
        other => format!("{other:?}"),
    }
}

/// Checked access to the tensors of a parsed header.
struct Tensors<'a> {
    bytes: &'a [u8],
    meta: Metadata,
    base: usize,
    path: &'a Path,
}

impl<'a> Tensors<'a> {
    /// The tensor `name`, with its dtype in `dtypes` and a shape that `shape_ok` accepts
    /// (`expected` describes both for messages). Returns the info and its bytes' range in the file.
    fn get(
        &self,
        name: &str,
        dtypes: &[Dtype],
        expected: &str,
        shape_ok: impl Fn(&[usize]) -> bool,
    ) -> Result<(TensorInfo, Range<usize>), DataError> {
        let dtype_list = dtypes
            .iter()
            .map(|&d| dtype_name(d))
            .collect::<Vec<_>>()
            .join(" or ");
        let info = self
            .meta
            .info(name)
            .ok_or_else(|| DataError::MissingTensor {
                path: self.path.to_path_buf(),
                tensor: name.to_string(),
                expected: format!("{dtype_list} {expected}"),
            })?
            .clone();
        if !dtypes.contains(&info.dtype) {
            return Err(DataError::WrongDtype {
                path: self.path.to_path_buf(),
                tensor: name.to_string(),
                expected: dtype_list,
                found: dtype_name(info.dtype),
            });
        }
        if !shape_ok(&info.shape) {
            return Err(DataError::WrongShape {
                path: self.path.to_path_buf(),
                tensor: name.to_string(),
                expected: expected.to_string(),
                found: info.shape.clone(),
            });
        }
        let (s, e) = info.data_offsets;
        let range = self.base.checked_add(s).zip(self.base.checked_add(e));
        match range {
            Some((s, e)) if s <= e && e <= self.bytes.len() => Ok((info, s..e)),
            _ => Err(DataError::SafeTensors {
                path: self.path.to_path_buf(),
                reason: format!("tensor `{name}` has data offsets outside the file"),
            }),
        }
    }

    fn slice(&self, r: &Range<usize>) -> &'a [u8] {
        // Ranges come from `get`, which checked them against `bytes`.
        self.bytes.get(r.clone()).unwrap_or(&[])
    }
}

/// Decodes little-endian 8-byte words (`I64` or `U64`) as offsets and checks that they start at
/// 0, never decrease, and end at `total` (the length of `of`).
fn decode_offsets(
    bytes: &[u8],
    dtype: Dtype,
    total: usize,
    tensor: &str,
    of: &str,
    path: &Path,
) -> Result<Vec<usize>, DataError> {
    let err = |reason: String| DataError::InvalidOffsets {
        path: path.to_path_buf(),
        tensor: tensor.to_string(),
        reason,
    };
    let mut out = Vec::with_capacity(bytes.len() / 8);
    for (i, word) in bytes.chunks_exact(8).enumerate() {
        let mut b = [0u8; 8];
        b.copy_from_slice(word);
        let v: u64 = if dtype == Dtype::I64 {
            let v = i64::from_le_bytes(b);
            u64::try_from(v).map_err(|_| err(format!("offset {v} at index {i} is negative")))?
        } else {
            u64::from_le_bytes(b)
        };
        let v = usize::try_from(v)
            .map_err(|_| err(format!("offset {v} at index {i} does not fit in memory")))?;
        if let Some(&prev) = out.last() {
            if v < prev {
                return Err(err(format!(
                    "offsets are not monotone: offset[{}] = {prev} > offset[{i}] = {v}",
                    i - 1
                )));
            }
        } else if v != 0 {
            return Err(err(format!("first offset is {v}, expected 0")));
        }
        out.push(v);
    }
    match out.last() {
        Some(&last) if last == total => Ok(out),
        Some(&last) => Err(err(format!(
            "last offset is {last}, expected {total} (the length of `{of}`)"
        ))),
        None => Err(err("no offsets (expected at least one, 0)".to_string())),
    }
}

fn decode_u64(bytes: &[u8]) -> Vec<u64> {
    bytes
        .chunks_exact(8)
        .map(|w| {
            let mut b = [0u8; 8];
            b.copy_from_slice(w);
            u64::from_le_bytes(b)
        })
        .collect()
}

fn decode_u32(bytes: &[u8]) -> Vec<u32> {
    bytes
        .chunks_exact(4)
        .map(|w| {
            let mut b = [0u8; 4];
            b.copy_from_slice(w);
            u32::from_le_bytes(b)
        })
        .collect()
}

/// The first element of `values` that is `>= limit`, as an error.
fn check_below(values: &[u8], limit: u8, tensor: &str, path: &Path) -> Result<(), DataError> {
    match values.iter().position(|&v| v >= limit) {
        None => Ok(()),
        Some(index) => Err(DataError::InvalidValue {
            path: path.to_path_buf(),
            tensor: tensor.to_string(),
            index,
            value: u64::from(values[index]),
            expected: format!("0..{limit}"),
        }),
    }
}

/// Parses the safetensors header of `bytes` (the whole data file) and validates every tensor of
/// the schema: presence, dtype, shape, offsets, value ranges and UTF-8.
fn parse_layout(bytes: &[u8], path: &Path) -> Result<Layout, DataError> {
    crate::limits::check_safetensors_header(bytes).map_err(|reason| DataError::SafeTensors {
        path: path.to_path_buf(),
        reason,
    })?;
    let (n, meta) = SafeTensors::read_metadata(bytes).map_err(|e| DataError::SafeTensors {
        path: path.to_path_buf(),
        reason: describe(e),
    })?;
    let t = Tensors {
        bytes,
        meta,
        base: 8 + n,
        path,
    };
    let u8s = [Dtype::U8];
    let offs = [Dtype::I64, Dtype::U64];

    let (obs_info, observations) = t.get(T_OBSERVATIONS, &u8s, "(N, 7, 7, 3)", |s| {
        s.len() == 4 && s[1..] == [7, 7, 3]
    })?;
    let n_steps = obs_info.shape[0];
    debug_assert_eq!(observations.len(), n_steps * IMAGE_BYTES);
    let by_n = format!("(N) = ({n_steps}), N from `{T_OBSERVATIONS}`");
    let is_n = |s: &[usize]| s == [n_steps];
    let (_, directions) = t.get(T_DIRECTIONS, &u8s, &by_n, is_n)?;
    let (_, actions) = t.get(T_ACTIONS, &u8s, &by_n, is_n)?;

    let (seeds_info, seeds_r) = t.get(T_EPISODE_SEEDS, &[Dtype::U64], "(E)", |s| s.len() == 1)?;
    let e = seeds_info.shape[0];
    let by_e = format!("(E) = ({e}), E from `{T_EPISODE_SEEDS}`");
    let is_e = |s: &[usize]| s == [e];
    let by_e1 = format!("(E + 1) = ({}), E from `{T_EPISODE_SEEDS}`", e + 1);
    let is_e1 = |s: &[usize]| s == [e + 1];
    let (eo_info, eo_r) = t.get(T_EPISODE_OFFSETS, &offs, &by_e1, is_e1)?;
    let (_, success_r) = t.get(T_EPISODE_SUCCESS, &[Dtype::U8, Dtype::BOOL], &by_e, is_e)?;
    let (_, max_steps_r) = t.get(T_EPISODE_MAX_STEPS, &[Dtype::U32], &by_e, is_e)?;
    let (_, instructions) = t.get(T_INSTRUCTIONS, &u8s, "(L), L bytes of UTF-8", |s| {
        s.len() == 1
    })?;
    let (io_info, io_r) = t.get(T_INSTRUCTION_OFFSETS, &offs, &by_e1, is_e1)?;

    let episode_offsets = decode_offsets(
        t.slice(&eo_r),
        eo_info.dtype,
        n_steps,
        T_EPISODE_OFFSETS,
        T_ACTIONS,
        path,
    )?;
    let instruction_offsets = decode_offsets(
        t.slice(&io_r),
        io_info.dtype,
        instructions.len(),
        T_INSTRUCTION_OFFSETS,
        T_INSTRUCTIONS,
        path,
    )?;
    check_below(t.slice(&actions), NUM_ACTIONS as u8, T_ACTIONS, path)?;
    check_below(
        t.slice(&directions),
        NUM_DIRECTIONS as u8,
        T_DIRECTIONS,
        path,
    )?;
    let success_bytes = t.slice(&success_r);
    check_below(success_bytes, 2, T_EPISODE_SUCCESS, path)?;

    let text = t.slice(&instructions);
    for (episode, w) in instruction_offsets.windows(2).enumerate() {
        let (start, end) = (w[0], w[1]);
        let ok = text
            .get(start..end)
            .is_some_and(|b| std::str::from_utf8(b).is_ok());
        if !ok {
            return Err(DataError::InvalidUtf8 {
                path: path.to_path_buf(),
                episode,
                start,
                end,
            });
        }
    }

    let mut specs = BTreeMap::new();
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
        if let Some(info) = t.meta.info(name) {
            specs.insert(
                name.to_string(),
                TensorSpec {
                    dtype: dtype_name(info.dtype),
                    shape: info.shape.iter().map(|&d| d as u64).collect(),
                },
            );
        }
    }

    Ok(Layout {
        observations,
        directions,
        actions,
        instructions,
        episode_offsets,
        instruction_offsets,
        seeds: decode_u64(t.slice(&seeds_r)),
        success: success_bytes.iter().map(|&b| b != 0).collect(),
        max_steps: decode_u32(t.slice(&max_steps_r)),
        specs,
    })
}

/// Checks that the manifest describes the data file: counts, seeds and tensor specs.
fn cross_check(
    m: &Manifest,
    l: &Layout,
    manifest_path: &Path,
    data_path: &Path,
) -> Result<(), DataError> {
    let mismatch = |field: &str, manifest: String, data: String| DataError::ManifestMismatch {
        path: manifest_path.to_path_buf(),
        data_path: data_path.to_path_buf(),
        field: field.to_string(),
        manifest,
        data,
    };
    let e = l.seeds.len() as u64;
    if m.num_episodes != e {
        return Err(mismatch(
            "num_episodes",
            m.num_episodes.to_string(),
            format!("{e} episodes"),
        ));
    }
    let n = l.directions.len() as u64;
    if m.num_steps != n {
        return Err(mismatch(
            "num_steps",
            m.num_steps.to_string(),
            format!("{n} steps"),
        ));
    }
    let s = l.success.iter().filter(|&&s| s).count() as u64;
    if m.num_successes != s {
        return Err(mismatch(
            "num_successes",
            m.num_successes.to_string(),
            format!("{s} successful episodes"),
        ));
    }
    let data_seeds = SeedSet::from_seeds(l.seeds.iter().copied(), "");
    let (data_iv, manifest_iv) = (data_seeds.intervals(), m.seeds.intervals());
    if data_iv != manifest_iv {
        let first_diff = data_seeds
            .iter()
            .find(|&x| !in_intervals(&manifest_iv, x))
            .map(|x| format!("seed {x} is in the data but not the manifest"))
            .or_else(|| {
                m.seeds
                    .iter()
                    .find(|&x| !in_intervals(&data_iv, x))
                    .map(|x| format!("seed {x} is in the manifest but not the data"))
            })
            .unwrap_or_default();
        return Err(mismatch(
            "seeds",
            format!("{} distinct seeds", m.seeds.count),
            format!("{} distinct episode seeds ({first_diff})", data_seeds.count),
        ));
    }
    for (name, spec) in &l.specs {
        match m.tensors.get(name) {
            Some(ms) if ms == spec => {}
            Some(ms) => {
                return Err(mismatch(
                    &format!("tensors.{name}"),
                    format!("{} {:?}", ms.dtype, ms.shape),
                    format!("{} {:?}", spec.dtype, spec.shape),
                ))
            }
            None => {
                return Err(mismatch(
                    &format!("tensors.{name}"),
                    "nothing".to_string(),
                    format!("{} {:?}", spec.dtype, spec.shape),
                ))
            }
        }
    }
    Ok(())
}
