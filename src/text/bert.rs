//! BERT-family sentence encoders (all-MiniLM-L6-v2) from a Hugging Face folder.

use std::path::Path;

use candle_core::{DType, Device, IndexOp, Tensor};
use candle_nn::VarBuilder;
use candle_transformers::models::bert::{BertModel, Config, HiddenAct, PositionEmbeddingType};
use serde_json::Value;
use sha2::{Digest, Sha256};
use tokenizers::Tokenizer;

use super::builtin::hex;
use super::hf::{self, ConfigReader};
use super::{l2_normalize, TextEncoder, TextError};

/// Sentences per forward pass.
const BATCH: usize = 32;

/// How token states become one sentence vector (sentence-transformers' `Pooling` module).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pooling {
    /// Mean over the tokens of the attention mask (`pooling_mode_mean_tokens`; all-MiniLM-L6-v2).
    Mean,
    /// The first (`[CLS]`) token's state (`pooling_mode_cls_token`).
    Cls,
}

/// A BERT-family sentence encoder loaded from a Hugging Face-format folder, computing what
/// sentence-transformers computes for all-MiniLM-L6-v2: tokenize with `tokenizer.json` (special
/// tokens added, truncated to `max_seq_length` word pieces), run the BERT encoder
/// (`candle_transformers::models::bert`) on the padded batch with its attention mask, pool the
/// last hidden states (mean over the mask, or CLS, per `1_Pooling/config.json`) and L2-normalise.
///
/// Files read from the folder:
/// * `config.json` — `model_type` must be `bert` (or absent); read keys (Hugging Face defaults when
///   missing): `vocab_size`, `hidden_size`, `num_hidden_layers`, `num_attention_heads`,
///   `intermediate_size`, `hidden_act` (`gelu`, `gelu_new`/`gelu_pytorch_tanh`, `relu`),
///   `max_position_embeddings`, `type_vocab_size`, `layer_norm_eps`, `pad_token_id`,
///   `position_embedding_type` (`absolute` only);
/// * `tokenizer.json` — its own padding and truncation settings are replaced;
/// * `model.safetensors` — tensors `embeddings.*` and `encoder.*`, optionally under a `bert.`
///   prefix (other tensors, such as the pooler or an `embeddings.position_ids` buffer, are ignored
///   and are not part of the fingerprint), any float dtype (computed in f32);
/// * optional `sentence_bert_config.json` — `max_seq_length` (else 512), `do_lower_case`;
/// * optional `modules.json` / `1_Pooling/config.json` — pooling mode (mean when absent).
///
/// The output dimension is `hidden_size`. Embeddings are always L2-normalised (for all-MiniLM-L6-v2
/// this is its `2_Normalize` module; for other models it changes no cosine).
pub struct BertEncoder {
    model: BertModel,
    tokenizer: Tokenizer,
    name: String,
    fingerprint: String,
    dim: usize,
    max_len: usize,
    lowercase: bool,
    pooling: Pooling,
    pad_id: u32,
    device: Device,
}

impl BertEncoder {
    /// Loads the model in folder `dir` onto `device`.
    pub fn load(dir: impl AsRef<Path>, device: &Device) -> Result<Self, TextError> {
        let dir = dir.as_ref();
        let (config_path, config_value) = hf::read_config(dir)?;
        match hf::model_type(&config_value) {
            None | Some("bert") => {}
            Some(other) => {
                return Err(TextError::UnknownModelType {
                    path: config_path,
                    model_type: other.to_string(),
                    expected: "\"bert\" for a bert: encoder (use clip: for CLIP)".to_string(),
                })
            }
        }
        let config = parse_config(&config_path, &config_value)?;

        let st_path = dir.join("sentence_bert_config.json");
        let st_config = hf::read_optional_json(&st_path)?.unwrap_or(Value::Null);
        let st = ConfigReader {
            path: &st_path,
            value: &st_config,
        };
        let max_len = st
            .positive("max_seq_length", 512)?
            .min(config.max_position_embeddings);
        let lowercase = st.bool("do_lower_case", false)?;
        let pooling = read_pooling(dir)?;

        let (tokenizer, tokenizer_digest) = hf::load_tokenizer(dir, max_len, config.vocab_size)?;

        let weights = hf::load_weights(dir, device, &|names| {
            let suffix = "embeddings.word_embeddings.weight";
            let prefix = if names.iter().any(|n| n == suffix) {
                String::new()
            } else if let Some(n) = names.iter().find(|n| n.ends_with(&format!(".{suffix}"))) {
                n[..n.len() - suffix.len()].to_string()
            } else {
                return Err(format!(
                    "no tensor {suffix} (nor bert.{suffix}): not a BERT checkpoint"
                ));
            };
            Ok(Box::new(move |name: &str| {
                let rest = name.strip_prefix(prefix.as_str())?;
                // `embeddings.position_ids`, a buffer in older exports, is not a weight.
                let used = rest.starts_with("embeddings.") || rest.starts_with("encoder.");
                (used && !rest.ends_with("position_ids")).then(|| rest.to_string())
            }))
        })?;
        let mut tensors = weights.tensors;
        hf::pretranspose_linear(&mut tensors, &|n| n.starts_with("encoder."))
            .map_err(|e| hf::weights_error(&weights.path, e))?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        let model =
            BertModel::load(vb, &config).map_err(|e| hf::weights_error(&weights.path, e))?;

        let desc = format!(
            "lcsd bert v1\nconfig={}\nmax_len={max_len}\nlowercase={lowercase}\npooling={pooling:?}\n\
             normalize=l2\ntokenizer={tokenizer_digest}\nweights={}\n",
            canonical_config(&config),
            weights.digest
        );
        let fingerprint = hex(&Sha256::digest(desc.as_bytes()));
        let name = hf::encoder_name(dir, &weights.digest, "bert");
        Ok(Self {
            model,
            tokenizer,
            name,
            fingerprint,
            dim: config.hidden_size,
            max_len,
            lowercase,
            pooling,
            pad_id: config.pad_token_id as u32,
            device: device.clone(),
        })
    }

    /// Replaces the display name (the fingerprint is unchanged).
    pub fn with_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// Maximum input length in word pieces, special tokens included.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// The pooling mode.
    pub fn pooling(&self) -> Pooling {
        self.pooling
    }

    fn encode_chunk(&self, ids: &[&Vec<u32>]) -> Result<Vec<Vec<f32>>, TextError> {
        let b = ids.len();
        let l = ids.iter().map(|v| v.len()).max().unwrap_or(0);
        let mut flat_ids = Vec::with_capacity(b * l);
        let mut flat_mask = Vec::with_capacity(b * l);
        for v in ids {
            flat_ids.extend_from_slice(v);
            flat_ids.extend(std::iter::repeat_n(self.pad_id, l - v.len()));
            flat_mask.extend(std::iter::repeat_n(1u32, v.len()));
            flat_mask.extend(std::iter::repeat_n(0u32, l - v.len()));
        }
        let input_ids = Tensor::from_vec(flat_ids, (b, l), &self.device)?;
        let mask = Tensor::from_vec(flat_mask, (b, l), &self.device)?;
        let type_ids = input_ids.zeros_like()?;
        let hidden = self.model.forward(&input_ids, &type_ids, Some(&mask))?;
        let pooled = match self.pooling {
            Pooling::Mean => {
                let m = mask.to_dtype(DType::F32)?.unsqueeze(2)?;
                let sum = hidden.broadcast_mul(&m)?.sum(1)?;
                let count = m.sum(1)?.clamp(1e-9f32, f32::MAX)?;
                sum.broadcast_div(&count)?
            }
            Pooling::Cls => hidden.i((.., 0))?.contiguous()?,
        };
        let mut rows = pooled.to_vec2::<f32>()?;
        for r in rows.iter_mut() {
            l2_normalize(r);
        }
        Ok(rows)
    }
}

impl TextEncoder for BertEncoder {
    fn name(&self) -> &str {
        &self.name
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn fingerprint(&self) -> String {
        self.fingerprint.clone()
    }

    fn encode_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, TextError> {
        let ids = hf::tokenize(&self.tokenizer, texts, self.lowercase)?;
        let lens: Vec<usize> = ids.iter().map(Vec::len).collect();
        let mut out = vec![Vec::new(); texts.len()];
        for chunk in hf::length_batches(&lens, BATCH) {
            let batch: Vec<&Vec<u32>> = chunk.iter().map(|&i| &ids[i]).collect();
            for (i, v) in chunk.into_iter().zip(self.encode_chunk(&batch)?) {
                out[i] = v;
            }
        }
        Ok(out)
    }
}

fn parse_config(path: &Path, value: &Value) -> Result<Config, TextError> {
    let r = ConfigReader { path, value };
    let hidden_act = match r.str("hidden_act", "gelu")? {
        "gelu" => HiddenAct::Gelu,
        "gelu_new" | "gelu_pytorch_tanh" => HiddenAct::GeluApproximate,
        "relu" => HiddenAct::Relu,
        other => {
            return Err(r.unsupported(
                "hidden_act",
                &format!(
                    "unsupported activation {other:?} (gelu, gelu_new, gelu_pytorch_tanh, relu)"
                ),
            ))
        }
    };
    let position = r.str("position_embedding_type", "absolute")?;
    if position != "absolute" {
        return Err(r.unsupported(
            "position_embedding_type",
            &format!("unsupported {position:?} (only \"absolute\")"),
        ));
    }
    let config = Config {
        vocab_size: r.positive("vocab_size", 30522)?,
        hidden_size: r.positive("hidden_size", 768)?,
        num_hidden_layers: r.positive("num_hidden_layers", 12)?,
        num_attention_heads: r.positive("num_attention_heads", 12)?,
        intermediate_size: r.positive("intermediate_size", 3072)?,
        hidden_act,
        hidden_dropout_prob: r.f64("hidden_dropout_prob", 0.1)?,
        max_position_embeddings: r.positive("max_position_embeddings", 512)?,
        type_vocab_size: r.positive("type_vocab_size", 2)?,
        initializer_range: r.f64("initializer_range", 0.02)?,
        layer_norm_eps: r.f64("layer_norm_eps", 1e-12)?,
        pad_token_id: r.usize("pad_token_id", 0)?,
        position_embedding_type: PositionEmbeddingType::Absolute,
        use_cache: false,
        classifier_dropout: None,
        // None: the loader itself finds the tensor prefix, so candle must not retry with one.
        model_type: None,
    };
    if !config
        .hidden_size
        .is_multiple_of(config.num_attention_heads)
    {
        return Err(r.unsupported(
            "num_attention_heads",
            &format!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                config.hidden_size, config.num_attention_heads
            ),
        ));
    }
    if config.pad_token_id >= config.vocab_size {
        return Err(r.unsupported("pad_token_id", "must be below vocab_size"));
    }
    if config.layer_norm_eps.is_nan() || config.layer_norm_eps <= 0.0 {
        return Err(r.unsupported("layer_norm_eps", "must be positive"));
    }
    Ok(config)
}

fn canonical_config(c: &Config) -> String {
    format!(
        "vocab={} hidden={} layers={} heads={} intermediate={} act={:?} max_pos={} type_vocab={} \
         ln_eps={:?} pad={}",
        c.vocab_size,
        c.hidden_size,
        c.num_hidden_layers,
        c.num_attention_heads,
        c.intermediate_size,
        c.hidden_act,
        c.max_position_embeddings,
        c.type_vocab_size,
        c.layer_norm_eps,
        c.pad_token_id
    )
}

/// The pooling mode from the sentence-transformers `Pooling` module's config, mean when absent.
fn read_pooling(dir: &Path) -> Result<Pooling, TextError> {
    let modules_path = dir.join("modules.json");
    let mut pooling_dir = dir.join("1_Pooling");
    if let Some(modules) = hf::read_optional_json(&modules_path)? {
        let entry = modules.as_array().and_then(|a| {
            a.iter().find(|m| {
                m.get("type")
                    .and_then(Value::as_str)
                    .is_some_and(|t| t.ends_with("Pooling"))
            })
        });
        if let Some(p) = entry.and_then(|m| m.get("path")).and_then(Value::as_str) {
            pooling_dir = dir.join(p);
        }
    }
    let path = pooling_dir.join("config.json");
    let Some(value) = hf::read_optional_json(&path)? else {
        return Ok(Pooling::Mean);
    };
    let r = ConfigReader {
        path: &path,
        value: &value,
    };
    if let Some(mode) = value.get("pooling_mode").and_then(Value::as_str) {
        return match mode {
            "mean" => Ok(Pooling::Mean),
            "cls" => Ok(Pooling::Cls),
            other => Err(r.unsupported(
                "pooling_mode",
                &format!("unsupported pooling {other:?} (mean or cls)"),
            )),
        };
    }
    let mean = r.bool("pooling_mode_mean_tokens", false)?;
    let cls = r.bool("pooling_mode_cls_token", false)?;
    let others = [
        "pooling_mode_max_tokens",
        "pooling_mode_mean_sqrt_len_tokens",
        "pooling_mode_weightedmean_tokens",
        "pooling_mode_lasttoken",
    ];
    for key in others {
        if r.bool(key, false)? {
            return Err(r.unsupported(key, "unsupported pooling mode (mean or cls only)"));
        }
    }
    match (mean, cls) {
        (true, true) => Err(r.unsupported(
            "pooling_mode_cls_token",
            "concatenated mean and CLS pooling is not supported",
        )),
        (false, true) => Ok(Pooling::Cls),
        _ => Ok(Pooling::Mean),
    }
}
