//! The CLIP text tower from a Hugging Face folder (the paper's text encoder).

use std::path::Path;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Linear, VarBuilder};
use candle_transformers::models::clip::text_model::{
    Activation, ClipTextConfig, ClipTextTransformer,
};
use serde_json::Value;
use sha2::{Digest, Sha256};
use tokenizers::Tokenizer;

use super::builtin::hex;
use super::hf::{self, ConfigReader};
use super::{l2_normalize, TextEncoder, TextError};

/// Sentences per forward pass.
const BATCH: usize = 32;

/// The CLIP text encoder: tokenize with `tokenizer.json` (start- and end-of-text tokens added by its
/// post-processor, truncated to `max_position_embeddings` tokens keeping the end token), run the
/// causal text transformer (`candle_transformers::models::clip::text_model`), take the
/// final-layer-normed hidden state at the end-of-text token (the last token of each sequence), multiply
/// by `text_projection` and L2-normalise: `CLIPModel.get_text_features` of `transformers`,
/// normalised as CLIP does before its cosine logits. Because attention is causal, padding after
/// the end token cannot change the result.
///
/// Files read from the folder:
/// * `config.json` with `model_type` `clip` (a full CLIP model; the text settings are read from
///   `text_config`, or `text_config_dict` in old files, and `projection_dim` from the top level) or
///   `clip_text_model` (a `CLIPTextModelWithProjection`; all keys at the top level). Keys read,
///   with the `transformers` defaults when missing: `vocab_size` (49408), `hidden_size` (512),
///   `intermediate_size` (2048), `num_hidden_layers` (12), `num_attention_heads` (8),
///   `max_position_embeddings` (77), `projection_dim` (512), `hidden_act` (must be `quick_gelu`, the
///   only activation candle's CLIP implements) and `layer_norm_eps` (must be 1e-5, the value candle
///   uses). Other keys (dropouts, token ids, the vision settings) are ignored.
/// * `tokenizer.json` (its padding and truncation settings are replaced);
/// * `model.safetensors` with `text_model.embeddings.*`, `text_model.encoder.*`,
///   `text_model.final_layer_norm.*` and `text_projection.weight`; the vision tower, if present, is
///   ignored (and is not part of the fingerprint).
///
/// The output dimension is `projection_dim` (512 for `openai/clip-vit-base-patch32`). The paper used
/// CLIP ResNet-50, whose text tower has the same architecture (width 512, 12 layers) with a 1024-d
/// projection, but OpenAI publishes it only as a TorchScript file; converted to this folder format it
/// would load the same way.
pub struct ClipTextEncoder {
    model: ClipTextTransformer,
    projection: Linear,
    tokenizer: Tokenizer,
    name: String,
    fingerprint: String,
    dim: usize,
    max_len: usize,
    device: Device,
}

impl ClipTextEncoder {
    /// Loads the text tower in folder `dir` onto `device`.
    pub fn load(dir: impl AsRef<Path>, device: &Device) -> Result<Self, TextError> {
        let dir = dir.as_ref();
        let (config_path, config_value) = hf::read_config(dir)?;
        let (text_value, top_projection) =
            match hf::model_type(&config_value) {
                Some("clip") => {
                    let text = ["text_config", "text_config_dict"]
                        .iter()
                        .filter_map(|k| config_value.get(*k))
                        .find(|v| v.is_object())
                        .cloned()
                        .unwrap_or_else(|| Value::Object(Default::default()));
                    (text, config_value.get("projection_dim").cloned())
                }
                Some("clip_text_model") => (config_value.clone(), None),
                other => return Err(TextError::UnknownModelType {
                    path: config_path,
                    model_type: other.unwrap_or("(none)").to_string(),
                    expected:
                        "\"clip\" or \"clip_text_model\" for a clip: encoder (use bert: for BERT)"
                            .to_string(),
                }),
            };
        let r = ConfigReader {
            path: &config_path,
            value: &text_value,
        };
        let act = r.str("hidden_act", "quick_gelu")?;
        if act != "quick_gelu" {
            return Err(r.unsupported(
                "hidden_act",
                &format!(
                    "unsupported activation {act:?} (candle's CLIP implements quick_gelu only)"
                ),
            ));
        }
        let eps = r.f64("layer_norm_eps", 1e-5)?;
        if (eps - 1e-5).abs() > 1e-12 {
            return Err(r.unsupported(
                "layer_norm_eps",
                &format!("unsupported value {eps} (candle's CLIP uses 1e-5)"),
            ));
        }
        let projection_dim = match top_projection {
            Some(v) => ConfigReader {
                path: &config_path,
                value: &serde_json::json!({ "projection_dim": v }),
            }
            .positive("projection_dim", 512)?,
            None => r.positive("projection_dim", 512)?,
        };
        let config = ClipTextConfig {
            vocab_size: r.positive("vocab_size", 49408)?,
            embed_dim: r.positive("hidden_size", 512)?,
            activation: Activation::QuickGelu,
            intermediate_size: r.positive("intermediate_size", 2048)?,
            max_position_embeddings: r.positive("max_position_embeddings", 77)?,
            pad_with: None,
            num_hidden_layers: r.positive("num_hidden_layers", 12)?,
            num_attention_heads: r.positive("num_attention_heads", 8)?,
            projection_dim,
        };
        if !config.embed_dim.is_multiple_of(config.num_attention_heads) {
            return Err(r.unsupported(
                "num_attention_heads",
                &format!(
                    "hidden_size {} is not a multiple of num_attention_heads {}",
                    config.embed_dim, config.num_attention_heads
                ),
            ));
        }
        let max_len = config.max_position_embeddings;
        let (tokenizer, tokenizer_digest) = hf::load_tokenizer(dir, max_len, config.vocab_size)?;

        let weights = hf::load_weights(dir, device, &|names| {
            let probe = "embeddings.token_embedding.weight";
            let prefix = if names.iter().any(|n| n == &format!("text_model.{probe}")) {
                "text_model."
            } else if names.iter().any(|n| n == probe) {
                ""
            } else {
                return Err(format!(
                    "no tensor text_model.{probe}: not a CLIP text model checkpoint"
                ));
            };
            Ok(Box::new(move |name: &str| {
                if name == "text_projection.weight" {
                    return Some(name.to_string());
                }
                let rest = name.strip_prefix(prefix)?;
                let used = ["embeddings.", "encoder.", "final_layer_norm."]
                    .iter()
                    .any(|p| rest.starts_with(p));
                (used && !rest.ends_with("position_ids")).then(|| format!("text_model.{rest}"))
            }))
        })?;
        let path = weights.path.clone();
        let mut tensors = weights.tensors;
        hf::pretranspose_linear(&mut tensors, &|n| {
            n.starts_with("text_model.encoder.") || n == "text_projection.weight"
        })
        .map_err(|e| hf::weights_error(&path, e))?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
        let model = ClipTextTransformer::new(vb.pp("text_model"), &config)
            .map_err(|e| hf::weights_error(&path, e))?;
        let projection =
            candle_nn::linear_no_bias(config.embed_dim, projection_dim, vb.pp("text_projection"))
                .map_err(|e| hf::weights_error(&path, e))?;

        let desc = format!(
            "lcsd clip-text v1\nconfig=vocab={} hidden={} intermediate={} layers={} heads={} \
             max_pos={} projection={} act=quick_gelu ln_eps=1e-5\npooling=eos-last-token\n\
             normalize=l2\ntokenizer={tokenizer_digest}\nweights={}\n",
            config.vocab_size,
            config.embed_dim,
            config.intermediate_size,
            config.num_hidden_layers,
            config.num_attention_heads,
            config.max_position_embeddings,
            projection_dim,
            weights.digest
        );
        let fingerprint = hex(&Sha256::digest(desc.as_bytes()));
        let name = hf::encoder_name(dir, &weights.digest, "clip");
        Ok(Self {
            model,
            projection,
            tokenizer,
            name,
            fingerprint,
            dim: projection_dim,
            max_len,
            device: device.clone(),
        })
    }

    /// Replaces the display name (the fingerprint is unchanged).
    pub fn with_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// Maximum input length in tokens, start and end tokens included.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    fn encode_chunk(&self, ids: &[&Vec<u32>]) -> Result<Vec<Vec<f32>>, TextError> {
        let b = ids.len();
        let l = ids.iter().map(|v| v.len()).max().unwrap_or(0);
        let mut flat = Vec::with_capacity(b * l);
        let mut last = Vec::with_capacity(b);
        for (k, v) in ids.iter().enumerate() {
            flat.extend_from_slice(v);
            // Pad with the end token itself: any id would do, positions after it are masked.
            let pad = *v.last().unwrap_or(&0);
            flat.extend(std::iter::repeat_n(pad, l - v.len()));
            last.push((k * l + v.len() - 1) as u32);
        }
        let input_ids = Tensor::from_vec(flat, (b, l), &self.device)?;
        let hidden = self.model.forward_with_mask(&input_ids, usize::MAX)?;
        let h = hidden.dim(2)?;
        let last = Tensor::from_vec(last, b, &self.device)?;
        let eos = hidden.reshape((b * l, h))?.index_select(&last, 0)?;
        let projected = self.projection.forward(&eos)?;
        let mut rows = projected.to_vec2::<f32>()?;
        for r in rows.iter_mut() {
            l2_normalize(r);
        }
        Ok(rows)
    }
}

impl TextEncoder for ClipTextEncoder {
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
        let ids = hf::tokenize(&self.tokenizer, texts, false)?;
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
