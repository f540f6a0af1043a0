//! Reading Hugging Face-format model folders: files, JSON configuration, tokenizer, weights.

use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

use candle_core::safetensors::Load;
use candle_core::{Device, Tensor};
use serde_json::Value;
use sha2::{Digest, Sha256};
use tokenizers::{Tokenizer, TruncationDirection, TruncationParams, TruncationStrategy};

use super::builtin::hex;
use super::TextError;

pub(crate) const CONFIG_FILE: &str = "config.json";
pub(crate) const TOKENIZER_FILE: &str = "tokenizer.json";
pub(crate) const WEIGHTS_FILE: &str = "model.safetensors";

/// Canonical weight digests (see [`load_weights`]) of models we can name.
const KNOWN_MODELS: &[(&str, &str)] = &[(
    "4c114241f3f5ce88f4eb84c8859949b4e82fda0c8e4958ccea26ef6111b40e85",
    "all-MiniLM-L6-v2",
)];

pub(crate) enum Family {
    Bert,
    Clip,
}

/// Reads a whole file (bounded by [`crate::limits::MAX_WEIGHT_FILE_BYTES`]: the encoder's
/// weights are its largest file); a missing file is [`TextError::MissingFile`].
pub(crate) fn read_bytes(path: &Path, hint: &str) -> Result<Vec<u8>, TextError> {
    match crate::limits::read_bounded(
        path,
        crate::limits::MAX_WEIGHT_FILE_BYTES,
        "MAX_WEIGHT_FILE_BYTES",
    ) {
        Ok(bytes) => Ok(bytes),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(TextError::MissingFile {
            path: path.to_path_buf(),
            hint: hint.to_string(),
        }),
        Err(err) => Err(TextError::Io {
            path: path.to_path_buf(),
            err,
        }),
    }
}

/// Parses a JSON file.
pub(crate) fn read_json(path: &Path, hint: &str) -> Result<Value, TextError> {
    let bytes = read_bytes(path, hint)?;
    serde_json::from_slice(&bytes).map_err(|e| TextError::Config {
        path: path.to_path_buf(),
        reason: format!("not valid JSON: {e}"),
    })
}

/// Parses a JSON file if it exists.
pub(crate) fn read_optional_json(path: &Path) -> Result<Option<Value>, TextError> {
    if path.exists() {
        read_json(path, "").map(Some)
    } else {
        Ok(None)
    }
}

/// Checks that `dir` is a folder and returns its `config.json`.
pub(crate) fn read_config(dir: &Path) -> Result<(PathBuf, Value), TextError> {
    if !dir.is_dir() {
        return Err(TextError::MissingFile {
            path: dir.to_path_buf(),
            hint: "expected a model folder with config.json, tokenizer.json and model.safetensors"
                .to_string(),
        });
    }
    let path = dir.join(CONFIG_FILE);
    let value = read_json(&path, "a Hugging Face model folder needs config.json")?;
    if !value.is_object() {
        return Err(TextError::Config {
            path,
            reason: "expected a JSON object".to_string(),
        });
    }
    Ok((path, value))
}

pub(crate) fn model_type(config: &Value) -> Option<&str> {
    config.get("model_type").and_then(Value::as_str)
}

/// BERT or CLIP, from `config.json`'s `model_type` (or `architectures`).
pub(crate) fn detect_family(dir: &Path) -> Result<Family, TextError> {
    let (path, config) = read_config(dir)?;
    let architectures: Vec<&str> = config
        .get("architectures")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    match model_type(&config) {
        Some("bert") => Ok(Family::Bert),
        Some("clip") | Some("clip_text_model") => Ok(Family::Clip),
        None if architectures.iter().any(|a| a.starts_with("Bert")) => Ok(Family::Bert),
        None if architectures.iter().any(|a| a.starts_with("CLIP")) => Ok(Family::Clip),
        other => Err(TextError::UnknownModelType {
            path,
            model_type: other.unwrap_or("(none)").to_string(),
            expected: "\"bert\", \"clip\" or \"clip_text_model\"".to_string(),
        }),
    }
}

/// Typed access to a JSON configuration object, with defaults for missing keys.
pub(crate) struct ConfigReader<'a> {
    pub path: &'a Path,
    pub value: &'a Value,
}

impl ConfigReader<'_> {
    fn bad(&self, key: &str, what: &str) -> TextError {
        TextError::Config {
            path: self.path.to_path_buf(),
            reason: format!("key {key:?}: {what}"),
        }
    }

    pub fn usize(&self, key: &str, default: usize) -> Result<usize, TextError> {
        match self.value.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v
                .as_u64()
                .map(|x| x as usize)
                .ok_or_else(|| self.bad(key, &format!("expected a non-negative integer, got {v}"))),
        }
    }

    pub fn positive(&self, key: &str, default: usize) -> Result<usize, TextError> {
        let x = self.usize(key, default)?;
        if x == 0 {
            return Err(self.bad(key, "must be positive"));
        }
        Ok(x)
    }

    pub fn f64(&self, key: &str, default: f64) -> Result<f64, TextError> {
        match self.value.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v
                .as_f64()
                .ok_or_else(|| self.bad(key, &format!("expected a number, got {v}"))),
        }
    }

    pub fn str<'b>(&'b self, key: &str, default: &'b str) -> Result<&'b str, TextError> {
        match self.value.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v
                .as_str()
                .ok_or_else(|| self.bad(key, &format!("expected a string, got {v}"))),
        }
    }

    pub fn bool(&self, key: &str, default: bool) -> Result<bool, TextError> {
        match self.value.get(key) {
            None | Some(Value::Null) => Ok(default),
            Some(v) => v
                .as_bool()
                .ok_or_else(|| self.bad(key, &format!("expected true or false, got {v}"))),
        }
    }

    pub fn unsupported(&self, key: &str, what: &str) -> TextError {
        self.bad(key, what)
    }
}

/// Loads `tokenizer.json`, removes its own padding and sets truncation to `max_len` tokens
/// (special tokens included). Returns it with the hex SHA-256 of its canonical serialisation
/// (before truncation is set), which ignores formatting and the file's padding/truncation settings.
pub(crate) fn load_tokenizer(
    dir: &Path,
    max_len: usize,
    vocab_size: usize,
) -> Result<(Tokenizer, String), TextError> {
    let path = dir.join(TOKENIZER_FILE);
    let bytes = read_bytes(
        &path,
        "the model folder needs the fast-tokenizer file tokenizer.json",
    )?;
    let bad = |reason: String| TextError::Tokenizer {
        path: path.clone(),
        reason,
    };
    let mut tokenizer =
        Tokenizer::from_bytes(&bytes).map_err(|e| bad(format!("cannot parse: {e}")))?;
    tokenizer.with_padding(None);
    tokenizer
        .with_truncation(None)
        .map_err(|e| bad(e.to_string()))?;
    let canonical = tokenizer
        .to_string(false)
        .map_err(|e| bad(format!("cannot serialise: {e}")))?;
    let digest = hex(&Sha256::digest(canonical.as_bytes()));
    let n = tokenizer.get_vocab_size(true);
    if n > vocab_size {
        return Err(bad(format!(
            "it has {n} tokens but config.json's vocab_size is {vocab_size}"
        )));
    }
    let added = tokenizer.get_post_processor().map_or(0, |p| {
        use tokenizers::PostProcessor;
        p.added_tokens(false)
    });
    if max_len <= added {
        return Err(bad(format!(
            "maximum length {max_len} leaves no room after {added} special tokens"
        )));
    }
    tokenizer
        .with_truncation(Some(TruncationParams {
            direction: TruncationDirection::Right,
            max_length: max_len,
            strategy: TruncationStrategy::LongestFirst,
            stride: 0,
        }))
        .map_err(|e| bad(format!("cannot set truncation to {max_len}: {e}")))?;
    Ok((tokenizer, digest))
}

/// Tokenizes each text (special tokens added, truncated); errors on an empty token sequence.
pub(crate) fn tokenize(
    tokenizer: &Tokenizer,
    texts: &[&str],
    lowercase: bool,
) -> Result<Vec<Vec<u32>>, TextError> {
    texts
        .iter()
        .map(|&text| {
            let input = if lowercase {
                text.to_lowercase()
            } else {
                text.to_string()
            };
            let enc = tokenizer
                .encode(input, true)
                .map_err(|e| TextError::Tokenize {
                    text: text.to_string(),
                    reason: e.to_string(),
                })?;
            let ids = enc.get_ids().to_vec();
            if ids.is_empty() {
                return Err(TextError::Tokenize {
                    text: text.to_string(),
                    reason: "the tokenizer produced no tokens (it adds no special tokens)"
                        .to_string(),
                });
            }
            Ok(ids)
        })
        .collect()
}

/// Orders `lens` indexes by decreasing length and cuts them into chunks of at most `batch`.
pub(crate) fn length_batches(lens: &[usize], batch: usize) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..lens.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(lens[i]));
    order.chunks(batch.max(1)).map(<[usize]>::to_vec).collect()
}

/// The selected tensors of `model.safetensors`, converted to f32 on `device`, and a digest.
pub(crate) struct Weights {
    pub path: PathBuf,
    pub tensors: HashMap<String, Tensor>,
    /// Hex SHA-256 over the selected tensors sorted by (renamed) name: for each, the name, the
    /// stored dtype, the shape and the stored bytes. It ignores the file's header metadata and
    /// tensors the encoder does not use.
    pub digest: String,
}

/// Maps a stored tensor name to the name the model loads it under, `None` to skip it.
pub(crate) type Rename = Box<dyn Fn(&str) -> Option<String>>;

/// Reads `dir/model.safetensors`. `select` looks at all stored names (to find their prefix) and
/// returns the [`Rename`] to apply, or a reason why the file is not the expected model.
pub(crate) fn load_weights(
    dir: &Path,
    device: &Device,
    select: &dyn Fn(&[String]) -> Result<Rename, String>,
) -> Result<Weights, TextError> {
    let path = dir.join(WEIGHTS_FILE);
    let hint = if dir.join("model.safetensors.index.json").exists() {
        "sharded checkpoints are not supported: merge the shards into one model.safetensors"
    } else if dir.join("pytorch_model.bin").exists() {
        "only pytorch_model.bin is present: convert it to model.safetensors"
    } else {
        "the model folder needs its weights as model.safetensors"
    };
    let bytes = read_bytes(&path, hint)?;
    let bad = |reason: String| TextError::Weights {
        path: path.clone(),
        reason,
    };
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(format!("not a valid safetensors file: {e}")))?;
    let names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
    let rename = select(&names).map_err(bad)?;
    let mut chosen: Vec<(String, String)> = names
        .iter()
        .filter_map(|n| rename(n).map(|r| (r, n.clone())))
        .collect();
    chosen.sort();
    let mut hasher = Sha256::new();
    let mut tensors = HashMap::new();
    for (renamed, stored) in &chosen {
        let view = st
            .tensor(stored)
            .map_err(|e| bad(format!("tensor {stored}: {e}")))?;
        hasher.update(renamed.as_bytes());
        hasher.update([0u8]);
        hasher.update(format!("{:?}", view.dtype()).as_bytes());
        hasher.update([0u8]);
        for &d in view.shape() {
            hasher.update((d as u64).to_le_bytes());
        }
        hasher.update([0u8]);
        hasher.update(view.data());
        let tensor = view
            .load(device)
            .and_then(|t| t.to_dtype(candle_core::DType::F32))
            .map_err(|e| bad(format!("tensor {stored}: {}", super::candle_message(&e))))?;
        tensors.insert(renamed.clone(), tensor);
    }
    Ok(Weights {
        path,
        tensors,
        digest: hex(&hasher.finalize()),
    })
}

/// Stores every selected 2-D linear weight `(out, in)` as the transpose of a contiguous `(in, out)`
/// matrix. `candle_nn::Linear` multiplies by `weight.t()`, which is then a plain row-major matrix:
/// gemm packs it much faster than the strided view of an `(out, in)` matrix, which matters for the
/// short inputs of sentence encoders (measured 3.5× on a 12×384 by 384×1536 product, one thread).
/// The values are unchanged.
pub(crate) fn pretranspose_linear(
    tensors: &mut HashMap<String, Tensor>,
    is_linear: &dyn Fn(&str) -> bool,
) -> Result<(), candle_core::Error> {
    for (name, t) in tensors.iter_mut() {
        if t.rank() == 2 && name.ends_with(".weight") && is_linear(name) {
            *t = t.t()?.contiguous()?.t()?;
        }
    }
    Ok(())
}

/// Maps a candle error met while building the model from the weights to a [`TextError::Weights`].
pub(crate) fn weights_error(path: &Path, err: candle_core::Error) -> TextError {
    TextError::Weights {
        path: path.to_path_buf(),
        reason: super::candle_message(&err),
    }
}

/// A display name: a known model's name, else the folder's (Hugging Face cache folders
/// `models--ORG--NAME/snapshots/REV` give `NAME`; a trailing `model` folder gives its parent).
pub(crate) fn encoder_name(dir: &Path, weights_digest: &str, fallback: &str) -> String {
    if let Some((_, name)) = KNOWN_MODELS.iter().find(|(d, _)| *d == weights_digest) {
        return name.to_string();
    }
    let dir = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    for comp in dir.components().rev() {
        let Component::Normal(name) = comp else {
            continue;
        };
        let name = name.to_string_lossy();
        let is_rev = name.len() == 40 && name.chars().all(|c| c.is_ascii_hexdigit());
        if is_rev || name == "snapshots" || name.eq_ignore_ascii_case("model") {
            continue;
        }
        if let Some(rest) = name.strip_prefix("models--") {
            return rest.rsplit("--").next().unwrap_or(rest).to_string();
        }
        return name.into_owned();
    }
    fallback.to_string()
}
