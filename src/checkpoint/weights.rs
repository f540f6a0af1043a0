//! `model.safetensors`: a [`Model`]'s weights and codebook state in one safetensors file,
//! tensors named by module path (`skill.encoder.0.weight`), the configuration as JSON in the
//! file's metadata. Values are stored as they are in memory, so a save/load round trip is bit
//! for bit. (The methods are `Model`'s: `Model::save`, `Model::load`, `Model::load_weights`.)
//!
//! Loading checks everything a foreign or damaged file could get wrong (not safetensors,
//! truncated, another format, another configuration, a missing or extra tensor, a wrong shape or
//! dtype) and names the file and the tensor in the error.

use crate::model::{Model, ModelConfig, ModelError, Result};
use candle_core::{DType, Device, Tensor};
use std::collections::HashMap;
use std::path::Path;

/// The `format` metadata value of our checkpoints.
pub const CHECKPOINT_FORMAT: &str = "lcsd-model";
/// The checkpoint format version.
pub const CHECKPOINT_VERSION: &str = "1";
/// Prefix of the codebook's non-trainable state.
const BUFFER_PREFIX: &str = "skill.codebook.state.";

fn ck(path: &Path, message: impl Into<String>) -> ModelError {
    ModelError::Checkpoint {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl Model {
    /// Every tensor a checkpoint holds: weights, then the codebook's state.
    pub fn checkpoint_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out = self.named_tensors();
        if let Some(cb) = &self.codebook {
            for (name, t) in cb.buffers()? {
                out.push((format!("{BUFFER_PREFIX}{name}"), t));
            }
        }
        Ok(out)
    }

    /// Writes the checkpoint atomically (a temporary file beside `path`, then a rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let tensors = self.checkpoint_tensors()?;
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), CHECKPOINT_FORMAT.to_string());
        meta.insert("version".to_string(), CHECKPOINT_VERSION.to_string());
        meta.insert(
            "config".to_string(),
            serde_json::to_string(&self.cfg).map_err(|e| ck(path, e.to_string()))?,
        );
        let data: Vec<(&str, &Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let mut bytes = safetensors::tensor::serialize(data, Some(meta))
            .map_err(|e| ck(path, format!("serialising: {e}")))?;
        canonical_header(&mut bytes).map_err(|m| ck(path, m))?;
        crate::tmpfile::write_atomic(path, &bytes).map_err(|e| ck(path, e.to_string()))?;
        Ok(())
    }

    /// Reads a checkpoint's configuration and builds a trainable model holding its weights.
    pub fn load(path: impl AsRef<Path>) -> Result<Model> {
        let path = path.as_ref();
        let (cfg, tensors) = read_checkpoint(path)?;
        let mut model = Model::init(&cfg, 0)?;
        model.load_tensors(path, &tensors)?;
        Ok(model)
    }

    /// Loads a checkpoint's weights into this model's variables; the checkpoint's model must have
    /// the same architecture (training-only settings such as learning rates may differ).
    pub fn load_weights(&mut self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let (cfg, tensors) = read_checkpoint(path)?;
        if let Some(field) = self.cfg.architecture_difference(&cfg) {
            return Err(ck(
                path,
                format!(
                    "made by a model with another `{field}` than this one's: not loadable into it"
                ),
            ));
        }
        self.load_tensors(path, &tensors)
    }

    fn load_tensors(&mut self, path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
        let mut expected = 0;
        for (name, t) in self.named_tensors() {
            expected += 1;
            let src = tensors
                .get(&name)
                .ok_or_else(|| ck(path, missing(&name, tensors)))?;
            if src.dims() != t.dims() || src.dtype() != DType::F32 {
                return Err(ck(
                    path,
                    format!(
                        "tensor `{name}` has shape {:?} ({:?}), the model needs {:?} (F32)",
                        src.dims(),
                        src.dtype(),
                        t.dims()
                    ),
                ));
            }
            if !t.is_variable() {
                return Err(ck(
                    path,
                    format!("tensor `{name}`: the model's weight is not a variable"),
                ));
            }
            candle_core::Var::from_tensor(&t)?.set(src)?;
        }
        if let Some(cb) = &mut self.codebook {
            for (name, _) in cb.buffers()? {
                expected += 1;
                let full = format!("{BUFFER_PREFIX}{name}");
                let src = tensors
                    .get(&full)
                    .ok_or_else(|| ck(path, format!("tensor `{full}` is missing")))?;
                cb.load_buffer(name, src)
                    .map_err(|e| ck(path, e.to_string()))?;
            }
        }
        if tensors.len() != expected {
            let known: std::collections::HashSet<String> = self
                .checkpoint_tensors()?
                .into_iter()
                .map(|(n, _)| n)
                .collect();
            let mut extra: Vec<&String> = tensors.keys().filter(|k| !known.contains(*k)).collect();
            extra.sort();
            return Err(ck(
                path,
                format!("unexpected tensors {extra:?}: not a checkpoint of this model"),
            ));
        }
        Ok(())
    }
}

/// Why tensor `name` of the model is not in a checkpoint's `tensors`: missing, and for the
/// option selector of `lisa` / `lisa-init` over the MLP skill encoder those presets had before,
/// which run wrote it.
fn missing(name: &str, tensors: &HashMap<String, Tensor>) -> String {
    let mut m = format!("tensor `{name}` is missing");
    if name.starts_with("skill.selector.")
        && tensors.keys().any(|k| k.starts_with("skill.encoder."))
    {
        m.push_str(": the checkpoint holds an MLP skill encoder (`skill.encoder.*`), as `lisa` and `lisa-init` runs wrote before these presets had LISA's option selector; retrain it");
    }
    m
}

/// Rewrites a serialised safetensors file's JSON header with its keys in sorted order, in
/// place. The safetensors crate writes the metadata from a `HashMap`, so two saves of the same
/// model differed in the order of `format`, `version` and `config` (and so in their SHA-256);
/// with sorted keys the same weights always give the same bytes. The header keeps its length
/// (the same JSON, reordered), so the tensor offsets and the padding are unchanged.
fn canonical_header(bytes: &mut [u8]) -> std::result::Result<(), String> {
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .ok_or("serialised checkpoint shorter than its header length")?;
    let header = bytes
        .get(8..8 + n)
        .ok_or("serialised checkpoint shorter than its header")?;
    // serde_json's map is ordered by key (no `preserve_order` feature), so this sorts.
    let v: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| format!("serialised header: {e}"))?;
    let sorted = serde_json::to_vec(&v).map_err(|e| format!("serialised header: {e}"))?;
    if sorted.len() > n {
        return Err("re-serialised header grew".into());
    }
    let dst = &mut bytes[8..8 + n];
    dst[..sorted.len()].copy_from_slice(&sorted);
    dst[sorted.len()..].fill(b' ');
    Ok(())
}

/// The configuration and tensors of a checkpoint file.
pub fn read_checkpoint(path: &Path) -> Result<(ModelConfig, HashMap<String, Tensor>)> {
    let bytes = crate::limits::read_bounded(
        path,
        crate::limits::MAX_WEIGHT_FILE_BYTES,
        "MAX_WEIGHT_FILE_BYTES",
    )
    .map_err(|err| ModelError::Io {
        path: path.to_path_buf(),
        action: "reading the checkpoint",
        err,
    })?;
    crate::limits::check_safetensors_header(&bytes).map_err(|m| ck(path, m))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| {
        ck(
            path,
            format!("not a readable safetensors file ({e}); truncated or not a checkpoint"),
        )
    })?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| ck(path, format!("unreadable header: {e}")))?;
    let meta = header.metadata().clone().unwrap_or_default();
    match meta.get("format").map(String::as_str) {
        Some(CHECKPOINT_FORMAT) => {}
        other => {
            return Err(ck(path, format!(
                "metadata `format` is {other:?}, expected \"{CHECKPOINT_FORMAT}\": not an lcsd model checkpoint"
            )))
        }
    }
    if meta.get("version").map(String::as_str) != Some(CHECKPOINT_VERSION) {
        return Err(ck(
            path,
            format!(
                "checkpoint version {:?}, this build reads version {CHECKPOINT_VERSION}",
                meta.get("version")
            ),
        ));
    }
    let cfg = ModelConfig::from_stored_json(meta.get("config").map(String::as_str).unwrap_or(""))
        .map_err(|e| {
        ck(
            path,
            format!("metadata `config` is not a valid model configuration: {e}"),
        )
    })?;
    cfg.validate().map_err(|e| ck(path, e.to_string()))?;
    let mut tensors = HashMap::new();
    for (name, view) in st.tensors() {
        use candle_core::safetensors::Load;
        let t = view
            .load(&Device::Cpu)
            .map_err(|e| ck(path, format!("tensor `{name}`: {e}")))?;
        if let Some((i, v)) = first_non_finite(&view, &t)? {
            return Err(ck(
                path,
                format!(
                    "tensor `{name}` holds a non-finite value ({v}) at flat index {i}: the weights are corrupt (a diverged training or a damaged file)"
                ),
            ));
        }
        tensors.insert(name, t);
    }
    Ok((cfg, tensors))
}

/// The first value of a stored tensor that is not finite (flat index, value): one pass over the
/// little-endian bytes for F32, a conversion for the other float types; integers pass.
fn first_non_finite(
    view: &safetensors::tensor::TensorView<'_>,
    t: &Tensor,
) -> Result<Option<(usize, f64)>> {
    match view.dtype() {
        safetensors::Dtype::F32 => Ok(view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .enumerate()
            .find(|(_, x)| !x.is_finite())
            .map(|(i, x)| (i, x as f64))),
        _ if t.dtype().is_float() => {
            let v = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
            Ok(v.iter().position(|x| !x.is_finite()).map(|i| (i, v[i])))
        }
        _ => Ok(None),
    }
}
