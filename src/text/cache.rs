//! A thread-safe cache that encodes each distinct instruction once.

use std::collections::HashMap;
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
}

impl EmbeddingCache {
    /// A cache over `encoder`.
    pub fn new(encoder: Arc<dyn TextEncoder>) -> Self {
        Self {
            encoder,
            table: RwLock::new(Table::default()),
            encoding: Mutex::new(()),
        }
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
                table.index.insert(text.to_string(), i);
                table.texts.push(text.to_string());
                table.vectors.push(Arc::from(v));
            }
        }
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
