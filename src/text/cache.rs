//! A thread-safe cache that encodes each distinct instruction once, optionally backed by a file
//! per encoder so that a pretrained encoder embeds a dataset's instructions once across runs
//! (training, every evaluation, the experiment's cells).
//!
//! The file, `DIR/<encoder fingerprint>.safetensors`, holds one tensor `vectors` (N, dim) and in
//! its metadata the N texts as a JSON array and the fingerprint. It is only a cache: a file that
//! cannot be read or belongs to another encoder is ignored with a warning and rewritten, and it
//! is replaced atomically (temporary file, then rename), so a crash never leaves a torn one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};

use candle_core::{Device, Tensor};

use super::{TextEncoder, TextError};

/// How many new texts are handed to the encoder at once.
const ENCODE_CHUNK: usize = 64;

#[derive(Default)]
struct Table {
    index: HashMap<String, usize>,
    texts: Vec<String>,
    vectors: Vec<Arc<[f32]>>,
}

/// Wraps a [`TextEncoder`] and remembers the embedding of every distinct text it has seen.
///
/// Texts are keyed by their exact string (no trimming or case folding: a pretrained tokenizer may
/// or may not care, and the cache does not guess). Each distinct text gets a stable index, in order
/// of first appearance, and is encoded exactly once even when several threads ask for it at the
/// same time: encoding is serialised behind one lock, while lookups of texts already present only
/// take a shared read lock.
pub struct EmbeddingCache {
    encoder: Arc<dyn TextEncoder>,
    table: RwLock<Table>,
    encoding: Mutex<()>,
    /// The on-disk store, when persistent: its file and the embeddings it holds.
    disk: Option<Mutex<DiskStore>>,
}

struct DiskStore {
    path: PathBuf,
    vectors: HashMap<String, Arc<[f32]>>,
    /// Texts in file order (the order they are written back).
    order: Vec<String>,
    /// Texts added since the file was last written.
    dirty: usize,
}

/// New texts after which the file is rewritten at once; fewer wait for the cache's drop (so an
/// evaluation that meets one new instruction per episode does not rewrite the file each time).
const DISK_FLUSH_EVERY: usize = 256;

const DISK_FORMAT: &str = "lcsd-embedding-cache";

/// Where persistent embedding caches live: `$LCSD_CACHE_DIR/embeddings` when that variable is
/// set (an empty value turns the disk cache off), else `$HOME/.cache/lcsd/embeddings`.
pub fn default_cache_dir() -> Option<PathBuf> {
    match std::env::var_os("LCSD_CACHE_DIR") {
        Some(v) if v.is_empty() => None,
        Some(v) => Some(PathBuf::from(v).join("embeddings")),
        None => std::env::var_os("HOME")
            .filter(|h| !h.is_empty())
            .map(|h| PathBuf::from(h).join(".cache/lcsd/embeddings")),
    }
}

fn read_disk(path: &Path, fingerprint: &str, dim: usize) -> Result<DiskStore, String> {
    use crate::limits::{read_bounded, MAX_EMBEDDING_CACHE_BYTES};
    // Only a regular file is a cache this module wrote (reading a device up to the limit would
    // cost the whole limit in memory); its size is checked before it is read.
    if !std::fs::metadata(path)
        .map_err(|e| e.to_string())?
        .is_file()
    {
        return Err("not a regular file".into());
    }
    let bytes = read_bounded(path, MAX_EMBEDDING_CACHE_BYTES, "MAX_EMBEDDING_CACHE_BYTES")
        .map_err(|e| e.to_string())?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| e.to_string())?;
    let meta = meta.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(DISK_FORMAT)
        || meta.get("fingerprint").map(String::as_str) != Some(fingerprint)
    {
        return Err("not an embedding cache of this encoder".into());
    }
    let texts: Vec<String> = serde_json::from_str(meta.get("texts").map_or("", |s| s.as_str()))
        .map_err(|e| format!("texts: {e}"))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| e.to_string())?;
    let v = st.tensor("vectors").map_err(|e| e.to_string())?;
    if v.dtype() != safetensors::Dtype::F32 || v.shape() != [texts.len(), dim] {
        return Err(format!(
            "vectors of shape {:?} for {} texts of dimension {dim}",
            v.shape(),
            texts.len()
        ));
    }
    let data: Vec<f32> = v
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if data.iter().any(|x| !x.is_finite()) {
        return Err("non-finite values".into());
    }
    let mut vectors = HashMap::with_capacity(texts.len());
    for (t, row) in texts.iter().zip(data.chunks_exact(dim.max(1))) {
        vectors.insert(t.clone(), Arc::from(row));
    }
    Ok(DiskStore {
        path: path.to_path_buf(),
        vectors,
        order: texts,
        dirty: 0,
    })
}

impl DiskStore {
    /// Writes the file if anything is new, warning (not failing) when it cannot.
    fn flush(&mut self, fingerprint: &str, dim: usize) {
        if self.dirty == 0 {
            return;
        }
        match self.write(fingerprint, dim) {
            Ok(()) => self.dirty = 0,
            Err(e) => eprintln!(
                "warning: could not update the embedding cache {}: {e}",
                self.path.display()
            ),
        }
    }

    fn write(&self, fingerprint: &str, dim: usize) -> std::io::Result<()> {
        let mut flat: Vec<u8> = Vec::with_capacity(self.order.len() * dim * 4);
        for t in &self.order {
            for x in self.vectors[t].iter() {
                flat.extend_from_slice(&x.to_le_bytes());
            }
        }
        let view = safetensors::tensor::TensorView::new(
            safetensors::Dtype::F32,
            vec![self.order.len(), dim],
            &flat,
        )
        .map_err(|e| std::io::Error::other(e.to_string()))?;
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), DISK_FORMAT.to_string());
        meta.insert("fingerprint".to_string(), fingerprint.to_string());
        meta.insert(
            "texts".to_string(),
            serde_json::to_string(&self.order).map_err(std::io::Error::other)?,
        );
        let bytes = safetensors::tensor::serialize([("vectors", view)], Some(meta))
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        // A file the next start would refuse to read is not written.
        let limit = crate::limits::MAX_EMBEDDING_CACHE_BYTES;
        if bytes.len() as u64 > limit {
            return Err(std::io::Error::new(
                std::io::ErrorKind::FileTooLarge,
                format!(
                    "{} texts make {} bytes, over the limit of {} (MAX_EMBEDDING_CACHE_BYTES in lcsd::limits); not written",
                    self.order.len(),
                    bytes.len(),
                    crate::limits::format_bytes(limit)
                ),
            ));
        }
        if let Some(dir) = self.path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        // A temporary file beside it, removed again if the write fails (crate::tmpfile).
        crate::tmpfile::write_atomic(&self.path, &bytes)
            .map_err(|e| std::io::Error::new(e.err.kind(), e.to_string()))
    }
}

impl EmbeddingCache {
    /// A cache over `encoder`.
    pub fn new(encoder: Arc<dyn TextEncoder>) -> Self {
        Self {
            encoder,
            table: RwLock::new(Table::default()),
            encoding: Mutex::new(()),
            disk: None,
        }
    }

    /// A cache over `encoder` that also keeps its embeddings in `dir` (see the module docs),
    /// when `dir` is given and the encoder is [worth caching](TextEncoder::worth_caching).
    pub fn persistent(encoder: Arc<dyn TextEncoder>, dir: Option<&Path>) -> Self {
        let mut c = Self::new(encoder);
        let Some(dir) = dir.filter(|_| c.encoder.worth_caching()) else {
            return c;
        };
        let fp = c.encoder.fingerprint();
        let path = dir.join(format!("{}.safetensors", &fp[..fp.len().min(32)]));
        let store = if path.exists() {
            match read_disk(&path, &fp, c.encoder.dim()) {
                Ok(s) => s,
                Err(e) => {
                    eprintln!(
                        "warning: ignoring the embedding cache {}: {e}; it will be rewritten",
                        path.display()
                    );
                    DiskStore {
                        path,
                        vectors: HashMap::new(),
                        order: Vec::new(),
                        dirty: 0,
                    }
                }
            }
        } else {
            DiskStore {
                path,
                vectors: HashMap::new(),
                order: Vec::new(),
                dirty: 0,
            }
        };
        c.disk = Some(Mutex::new(store));
        c
    }

    /// Writes new embeddings to the on-disk store now (also done when the cache is dropped).
    pub fn flush(&self) {
        if let Some(d) = &self.disk {
            d.lock()
                .unwrap_or_else(|e| e.into_inner())
                .flush(&self.encoder.fingerprint(), self.encoder.dim());
        }
    }

    /// The file of the on-disk store, when persistent.
    pub fn disk_path(&self) -> Option<PathBuf> {
        self.disk
            .as_ref()
            .map(|d| d.lock().unwrap_or_else(|e| e.into_inner()).path.clone())
    }

    /// A cache over a boxed encoder (as returned by [`super::load_encoder`]).
    pub fn from_boxed(encoder: Box<dyn TextEncoder>) -> Self {
        Self::new(Arc::from(encoder))
    }

    /// The wrapped encoder.
    pub fn encoder(&self) -> &Arc<dyn TextEncoder> {
        &self.encoder
    }

    /// The embedding dimension.
    pub fn dim(&self) -> usize {
        self.encoder.dim()
    }

    /// The wrapped encoder's fingerprint.
    pub fn fingerprint(&self) -> String {
        self.encoder.fingerprint()
    }

    /// Number of distinct texts cached.
    pub fn len(&self) -> usize {
        self.read().texts.len()
    }

    /// Whether nothing is cached yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The embedding of `text`, encoding it if it is new.
    pub fn get(&self, text: &str) -> Result<Arc<[f32]>, TextError> {
        let i = self.index_of(text)?;
        Ok(self.read().vectors[i].clone())
    }

    /// The stable index of `text`, encoding it if it is new.
    pub fn index_of(&self, text: &str) -> Result<usize, TextError> {
        Ok(self.intern(&[text])?[0])
    }

    /// The indexes of `texts` (duplicates allowed), encoding the new ones in batches.
    pub fn intern(&self, texts: &[&str]) -> Result<Vec<usize>, TextError> {
        if let Some(found) = self.lookup(texts) {
            return Ok(found);
        }
        let _guard = self.encoding.lock().unwrap_or_else(|e| e.into_inner());
        // Another thread may have added some of them while we waited.
        let missing: Vec<&str> = {
            let table = self.read();
            let mut seen = std::collections::HashSet::new();
            texts
                .iter()
                .copied()
                .filter(|t| !table.index.contains_key(*t) && seen.insert(*t))
                .collect()
        };
        // Texts the disk store already holds need no encoding.
        let mut disk = self
            .disk
            .as_ref()
            .map(|d| d.lock().unwrap_or_else(|e| e.into_inner()));
        let missing: Vec<&str> = match &disk {
            Some(store) => {
                let mut table = self.table.write().unwrap_or_else(|e| e.into_inner());
                let mut rest = Vec::new();
                for t in missing {
                    match store.vectors.get(t) {
                        Some(v) => {
                            let i = table.texts.len();
                            table.index.insert(t.to_string(), i);
                            table.texts.push(t.to_string());
                            table.vectors.push(v.clone());
                        }
                        None => rest.push(t),
                    }
                }
                rest
            }
            None => missing,
        };
        let encoded_new = !missing.is_empty();
        for chunk in missing.chunks(ENCODE_CHUNK) {
            let vectors = self.encoder.encode_batch(chunk)?;
            let dim = self.encoder.dim();
            if vectors.len() != chunk.len() || vectors.iter().any(|v| v.len() != dim) {
                return Err(TextError::Encoder {
                    name: self.encoder.name().to_string(),
                    reason: format!(
                        "returned {} vectors for {} texts (expected dimension {dim})",
                        vectors.len(),
                        chunk.len()
                    ),
                });
            }
            let mut table = self.table.write().unwrap_or_else(|e| e.into_inner());
            for (text, v) in chunk.iter().zip(vectors) {
                let i = table.texts.len();
                let v: Arc<[f32]> = Arc::from(v);
                table.index.insert(text.to_string(), i);
                table.texts.push(text.to_string());
                table.vectors.push(v.clone());
                if let Some(store) = disk.as_mut() {
                    store.order.push(text.to_string());
                    store.vectors.insert(text.to_string(), v);
                    store.dirty += 1;
                }
            }
        }
        if let (Some(store), true) = (disk.as_mut(), encoded_new) {
            if store.dirty >= DISK_FLUSH_EVERY {
                store.flush(&self.encoder.fingerprint(), self.encoder.dim());
            }
        }
        drop(disk);
        self.lookup(texts).ok_or_else(|| TextError::Encoder {
            name: self.encoder.name().to_string(),
            reason: "embedding cache lost an entry".to_string(),
        })
    }

    /// The embedding with index `i`, if any.
    pub fn embedding(&self, i: usize) -> Option<Arc<[f32]>> {
        self.read().vectors.get(i).cloned()
    }

    /// The cached texts, in index order.
    pub fn texts(&self) -> Vec<String> {
        self.read().texts.clone()
    }

    /// The embeddings of `texts` as an `(N, dim)` f32 tensor on `device`, row `k` for `texts[k]`,
    /// encoding the new ones.
    pub fn tensor(&self, texts: &[&str], device: &Device) -> Result<Tensor, TextError> {
        let idx = self.intern(texts)?;
        let dim = self.dim();
        let table = self.read();
        let mut flat = Vec::with_capacity(idx.len() * dim);
        for &i in &idx {
            flat.extend_from_slice(&table.vectors[i]);
        }
        Ok(Tensor::from_vec(flat, (idx.len(), dim), device)?)
    }

    /// Every cached embedding as a `(len, dim)` f32 tensor, row `i` for index `i`
    /// (a lookup table for the indexes of [`EmbeddingCache::intern`]).
    pub fn table_tensor(&self, device: &Device) -> Result<Tensor, TextError> {
        let dim = self.dim();
        let table = self.read();
        let mut flat = Vec::with_capacity(table.vectors.len() * dim);
        for v in &table.vectors {
            flat.extend_from_slice(v);
        }
        Ok(Tensor::from_vec(flat, (table.vectors.len(), dim), device)?)
    }

    fn lookup(&self, texts: &[&str]) -> Option<Vec<usize>> {
        let table = self.read();
        texts.iter().map(|t| table.index.get(*t).copied()).collect()
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Table> {
        self.table.read().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for EmbeddingCache {
    fn drop(&mut self) {
        self.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 10 item 9: the on-disk embedding cache is read through
    /// `MAX_EMBEDDING_CACHE_BYTES`: a larger file is refused from its size, naming the constant,
    /// and a device (a symlink to `/dev/zero`) is refused unread (the caller then ignores the
    /// file with a warning and rebuilds it); a real cache still reads back.
    #[test]
    fn disk_cache_is_read_through_a_bound_item9() {
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.safetensors");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(crate::limits::MAX_EMBEDDING_CACHE_BYTES + 1)
            .unwrap();
        let e = read_disk(&big, "fp", 4).err().unwrap();
        assert!(
            e.contains("2 GiB") && e.contains("MAX_EMBEDDING_CACHE_BYTES"),
            "{e}"
        );
        let zero = dir.path().join("zero.safetensors");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = read_disk(&zero, "fp", 4).err().unwrap();
        assert!(t0.elapsed().as_secs() < 5, "{:?}", t0.elapsed());
        assert_eq!(e, "not a regular file");
        // A cache written by the store reads back.
        let path = dir.path().join("ok.safetensors");
        let store = DiskStore {
            path: path.clone(),
            vectors: HashMap::from([("go to the ball".to_string(), Arc::from(&[1.0f32, 2.0][..]))]),
            order: vec!["go to the ball".to_string()],
            dirty: 1,
        };
        store.write("fp", 2).unwrap();
        let back = read_disk(&path, "fp", 2).unwrap();
        assert_eq!(&*back.vectors["go to the ball"], &[1.0, 2.0]);
    }
}
