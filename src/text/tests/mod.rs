//! Tests of the text encoders. The pretrained loaders are tested on tiny randomly initialised BERT and
//! CLIP text models written here in Hugging Face format; the real all-MiniLM-L6-v2 is compared with
//! sentence-transformers' output when `LCSD_MINILM_DIR` names its folder.

use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use candle_core::{Device, Module, Tensor};
use serde_json::{json, Value};

use super::*;

mod builtin_encoder;
mod embedding_cache;
mod tiny_bert;
mod tiny_clip;

// ---------------------------------------------------------------------------------------------
// Fixtures

const SPECIALS_BERT: [&str; 5] = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]"];
const WORDS: &[&str] = &[
    "go", "to", "the", "a", "red", "green", "blue", "purple", "yellow", "grey", "ball", "box",
    "key", "door", "open", "pick", "up", "put", "next", "after", "you", "then", "and", "on",
    "your", "left", "right", "of", "in", "front", "behind", ",",
];

fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Deterministic uniform values in [-scale, scale] (plus `offset`).
fn rand_tensor(shape: &[usize], seed: &mut u64, scale: f32, offset: f32) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|_| {
            let u = (splitmix(seed) >> 11) as f64 / (1u64 << 53) as f64;
            offset + scale * (2.0 * u as f32 - 1.0)
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// Vocabulary: `specials`, then the words, single letters and `##` letters (so any lower-case ASCII
/// word tokenizes), deduplicated, in that order; `tail` specials come last.
fn vocab(specials: &[&str], tail: &[&str]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut push = |s: String| {
        if !out.contains(&s) {
            out.push(s);
        }
    };
    for s in specials {
        push(s.to_string());
    }
    for w in WORDS {
        push(w.to_string());
    }
    for c in 'a'..='z' {
        push(c.to_string());
    }
    for c in 'a'..='z' {
        push(format!("##{c}"));
    }
    for s in tail {
        push(s.to_string());
    }
    out
}

/// A WordPiece tokenizer.json with a `first $A last` template.
fn tokenizer_json(vocab: &[String], specials: &[&str], first: &str, last: &str) -> Value {
    let id = |t: &str| vocab.iter().position(|v| v == t).unwrap();
    let added: Vec<Value> = specials
        .iter()
        .map(|s| {
            json!({"id": id(s), "content": s, "single_word": false, "lstrip": false,
                   "rstrip": false, "normalized": false, "special": true})
        })
        .collect();
    let map: serde_json::Map<String, Value> = vocab
        .iter()
        .enumerate()
        .map(|(i, t)| (t.clone(), json!(i)))
        .collect();
    // The file's own truncation (4 tokens) and padding (40) are deliberately wrong: the loaders must
    // replace them, as all-MiniLM-L6-v2's tokenizer.json says 128 where sentence-transformers uses 256.
    json!({
        "version": "1.0",
        "truncation": {"max_length": 4, "strategy": "LongestFirst", "stride": 0},
        "padding": {"strategy": {"Fixed": 40}, "direction": "Right", "pad_to_multiple_of": null,
                    "pad_id": 0, "pad_type_id": 0, "pad_token": specials[0]},
        "added_tokens": added,
        "normalizer": {"type": "BertNormalizer", "clean_text": true, "handle_chinese_chars": true,
                       "strip_accents": null, "lowercase": true},
        "pre_tokenizer": {"type": "BertPreTokenizer"},
        "post_processor": {
            "type": "TemplateProcessing",
            "single": [{"SpecialToken": {"id": first, "type_id": 0}},
                       {"Sequence": {"id": "A", "type_id": 0}},
                       {"SpecialToken": {"id": last, "type_id": 0}}],
            "pair": [{"SpecialToken": {"id": first, "type_id": 0}},
                     {"Sequence": {"id": "A", "type_id": 0}},
                     {"SpecialToken": {"id": last, "type_id": 0}},
                     {"Sequence": {"id": "B", "type_id": 1}},
                     {"SpecialToken": {"id": last, "type_id": 1}}],
            "special_tokens": {
                first: {"id": first, "ids": [id(first)], "tokens": [first]},
                last: {"id": last, "ids": [id(last)], "tokens": [last]}
            }
        },
        "decoder": {"type": "WordPiece", "prefix": "##", "cleanup": true},
        "model": {"type": "WordPiece", "unk_token": "[UNK]", "continuing_subword_prefix": "##",
                  "max_input_chars_per_word": 100, "vocab": map}
    })
}

fn write_json(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

const H: usize = 32;
const INTER: usize = 64;
const LAYERS: usize = 2;
const VOCAB: usize = 100;

fn bert_config() -> Value {
    json!({
        "architectures": ["BertModel"], "model_type": "bert", "vocab_size": VOCAB,
        "hidden_size": H, "num_hidden_layers": LAYERS, "num_attention_heads": 2,
        "intermediate_size": INTER, "hidden_act": "gelu", "hidden_dropout_prob": 0.1,
        "attention_probs_dropout_prob": 0.1, "max_position_embeddings": 64, "type_vocab_size": 2,
        "initializer_range": 0.02, "layer_norm_eps": 1e-12, "pad_token_id": 0,
        "position_embedding_type": "absolute"
    })
}

fn bert_weights(prefix: &str, seed: u64) -> HashMap<String, Tensor> {
    let mut s = seed;
    let mut w = HashMap::new();
    let mut put = |name: String, shape: &[usize], scale: f32, offset: f32, s: &mut u64| {
        w.insert(
            format!("{prefix}{name}"),
            rand_tensor(shape, s, scale, offset),
        );
    };
    put(
        "embeddings.word_embeddings.weight".into(),
        &[VOCAB, H],
        0.5,
        0.0,
        &mut s,
    );
    put(
        "embeddings.position_embeddings.weight".into(),
        &[64, H],
        0.5,
        0.0,
        &mut s,
    );
    put(
        "embeddings.token_type_embeddings.weight".into(),
        &[2, H],
        0.5,
        0.0,
        &mut s,
    );
    put("embeddings.LayerNorm.weight".into(), &[H], 0.1, 1.0, &mut s);
    put("embeddings.LayerNorm.bias".into(), &[H], 0.1, 0.0, &mut s);
    for l in 0..LAYERS {
        let p = format!("encoder.layer.{l}.");
        for m in [
            "attention.self.query",
            "attention.self.key",
            "attention.self.value",
        ] {
            put(format!("{p}{m}.weight"), &[H, H], 0.3, 0.0, &mut s);
            put(format!("{p}{m}.bias"), &[H], 0.1, 0.0, &mut s);
        }
        put(
            format!("{p}attention.output.dense.weight"),
            &[H, H],
            0.3,
            0.0,
            &mut s,
        );
        put(
            format!("{p}attention.output.dense.bias"),
            &[H],
            0.1,
            0.0,
            &mut s,
        );
        put(
            format!("{p}attention.output.LayerNorm.weight"),
            &[H],
            0.1,
            1.0,
            &mut s,
        );
        put(
            format!("{p}attention.output.LayerNorm.bias"),
            &[H],
            0.1,
            0.0,
            &mut s,
        );
        put(
            format!("{p}intermediate.dense.weight"),
            &[INTER, H],
            0.3,
            0.0,
            &mut s,
        );
        put(
            format!("{p}intermediate.dense.bias"),
            &[INTER],
            0.1,
            0.0,
            &mut s,
        );
        put(
            format!("{p}output.dense.weight"),
            &[H, INTER],
            0.3,
            0.0,
            &mut s,
        );
        put(format!("{p}output.dense.bias"), &[H], 0.1, 0.0, &mut s);
        put(
            format!("{p}output.LayerNorm.weight"),
            &[H],
            0.1,
            1.0,
            &mut s,
        );
        put(format!("{p}output.LayerNorm.bias"), &[H], 0.1, 0.0, &mut s);
    }
    put("pooler.dense.weight".into(), &[H, H], 0.3, 0.0, &mut s);
    put("pooler.dense.bias".into(), &[H], 0.1, 0.0, &mut s);
    w
}

/// Writes a tiny random BERT sentence encoder folder.
fn write_bert(dir: &Path, prefix: &str) {
    write_json(&dir.join("config.json"), &bert_config());
    let v = vocab(&SPECIALS_BERT, &[]);
    assert!(v.len() <= VOCAB, "{} tokens", v.len());
    write_json(
        &dir.join("tokenizer.json"),
        &tokenizer_json(&v, &SPECIALS_BERT, "[CLS]", "[SEP]"),
    );
    candle_core::safetensors::save(&bert_weights(prefix, 7), dir.join("model.safetensors"))
        .unwrap();
    write_json(
        &dir.join("sentence_bert_config.json"),
        &json!({"max_seq_length": 48, "do_lower_case": false}),
    );
}

fn tiny_bert() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_bert(dir.path(), "");
    dir
}

const CLIP_MAX_POS: usize = 16;
const CLIP_PROJ: usize = 24;

fn clip_text_config() -> Value {
    json!({
        "vocab_size": VOCAB, "hidden_size": H, "intermediate_size": INTER,
        "num_hidden_layers": LAYERS, "num_attention_heads": 2,
        "max_position_embeddings": CLIP_MAX_POS, "hidden_act": "quick_gelu",
        "layer_norm_eps": 1e-5, "projection_dim": CLIP_PROJ, "bos_token_id": 0, "eos_token_id": 2,
        "pad_token_id": 1, "dropout": 0.0
    })
}

fn clip_weights(seed: u64) -> HashMap<String, Tensor> {
    let mut s = seed;
    let mut w = HashMap::new();
    let mut put = |name: String, shape: &[usize], scale: f32, offset: f32, s: &mut u64| {
        w.insert(name, rand_tensor(shape, s, scale, offset));
    };
    let t = "text_model.";
    put(
        format!("{t}embeddings.token_embedding.weight"),
        &[VOCAB, H],
        0.5,
        0.0,
        &mut s,
    );
    put(
        format!("{t}embeddings.position_embedding.weight"),
        &[CLIP_MAX_POS, H],
        0.5,
        0.0,
        &mut s,
    );
    for l in 0..LAYERS {
        let p = format!("{t}encoder.layers.{l}.");
        for m in [
            "self_attn.q_proj",
            "self_attn.k_proj",
            "self_attn.v_proj",
            "self_attn.out_proj",
        ] {
            put(format!("{p}{m}.weight"), &[H, H], 0.3, 0.0, &mut s);
            put(format!("{p}{m}.bias"), &[H], 0.1, 0.0, &mut s);
        }
        for n in ["layer_norm1", "layer_norm2"] {
            put(format!("{p}{n}.weight"), &[H], 0.1, 1.0, &mut s);
            put(format!("{p}{n}.bias"), &[H], 0.1, 0.0, &mut s);
        }
        put(format!("{p}mlp.fc1.weight"), &[INTER, H], 0.3, 0.0, &mut s);
        put(format!("{p}mlp.fc1.bias"), &[INTER], 0.1, 0.0, &mut s);
        put(format!("{p}mlp.fc2.weight"), &[H, INTER], 0.3, 0.0, &mut s);
        put(format!("{p}mlp.fc2.bias"), &[H], 0.1, 0.0, &mut s);
    }
    put(
        format!("{t}final_layer_norm.weight"),
        &[H],
        0.1,
        1.0,
        &mut s,
    );
    put(format!("{t}final_layer_norm.bias"), &[H], 0.1, 0.0, &mut s);
    put(
        "text_projection.weight".into(),
        &[CLIP_PROJ, H],
        0.3,
        0.0,
        &mut s,
    );
    // Present in full CLIP checkpoints, ignored by the text encoder.
    put(
        "visual_projection.weight".into(),
        &[CLIP_PROJ, 8],
        0.3,
        0.0,
        &mut s,
    );
    put("logit_scale".into(), &[1], 0.0, 2.6592, &mut s);
    w
}

const CLIP_SOT: &str = "<|startoftext|>";
const CLIP_EOT: &str = "<|endoftext|>";

/// Writes a tiny random CLIP folder; `full` → a `clip` config with `text_config`, else a
/// `clip_text_model` config.
fn write_clip(dir: &Path, full: bool) {
    let config = if full {
        json!({"model_type": "clip", "architectures": ["CLIPModel"], "projection_dim": CLIP_PROJ,
               "text_config": clip_text_config(), "vision_config": {"hidden_size": 8}})
    } else {
        let mut c = clip_text_config();
        c["model_type"] = json!("clip_text_model");
        c["architectures"] = json!(["CLIPTextModelWithProjection"]);
        c
    };
    write_json(&dir.join("config.json"), &config);
    // As in OpenAI's vocabulary, the end-of-text token has the highest id.
    let v = vocab(&["[UNK]"], &[CLIP_SOT, CLIP_EOT]);
    assert!(v.len() <= VOCAB, "{} tokens", v.len());
    let mut tok = tokenizer_json(&v, &["[UNK]", CLIP_SOT, CLIP_EOT], CLIP_SOT, CLIP_EOT);
    tok["normalizer"] = json!({"type": "Lowercase"});
    write_json(&dir.join("tokenizer.json"), &tok);
    candle_core::safetensors::save(&clip_weights(11), dir.join("model.safetensors")).unwrap();
}

fn tiny_clip(full: bool) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_clip(dir.path(), full);
    dir
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn norm(v: &[f32]) -> f32 {
    v.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt() as f32
}

fn assert_unit(vs: &[Vec<f32>], dim: usize) {
    for v in vs {
        assert_eq!(v.len(), dim);
        assert!((norm(v) - 1.0).abs() < 1e-5, "norm {}", norm(v));
        assert!(v.iter().all(|x| x.is_finite()));
    }
}

fn is_hex64(s: &str) -> bool {
    s.len() == 64 && s.chars().all(|c| c.is_ascii_hexdigit())
}

const SENTENCES: &[&str] = &[
    "go to the red ball",
    "go to the blue ball",
    "open the yellow door",
    "pick up a green key",
    "put the purple box next to the grey ball",
    "go to the red ball after you open the door",
    "open the door after you go to the red ball",
    "pick up the blue key, then open a door on your left and go to the green box",
];

fn err_text<T>(r: Result<T, TextError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

/// An encoder that counts the texts and the calls it is given.
struct Counting {
    inner: HashEncoder,
    texts: AtomicUsize,
    calls: AtomicUsize,
}

impl TextEncoder for Counting {
    fn name(&self) -> &str {
        "counting"
    }
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn fingerprint(&self) -> String {
        self.inner.fingerprint()
    }
    fn encode_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, TextError> {
        self.calls.fetch_add(1, Ordering::SeqCst);
        self.texts.fetch_add(texts.len(), Ordering::SeqCst);
        std::thread::sleep(std::time::Duration::from_millis(2));
        self.inner.encode_batch(texts)
    }
}

fn counting(dim: usize) -> Arc<Counting> {
    Arc::new(Counting {
        inner: HashEncoder::new(dim),
        texts: AtomicUsize::new(0),
        calls: AtomicUsize::new(0),
    })
}

// ---------------------------------------------------------------------------------------------
// The tiny models against transformers

/// Writes the tiny fixtures to `LCSD_TEXT_FIXTURE_DIR` (to regenerate
/// `tiny_transformers_reference.json` with the script it holds).
#[test]
fn write_fixtures() {
    let Some(d) = std::env::var_os("LCSD_TEXT_FIXTURE_DIR") else {
        return;
    };
    let d = Path::new(&d);
    std::fs::create_dir_all(d.join("clip")).unwrap();
    write_clip(&d.join("clip"), false);
    std::fs::create_dir_all(d.join("bert")).unwrap();
    write_bert(&d.join("bert"), "");
}

#[test]
fn tiny_models_match_transformers() {
    let reference: Value =
        serde_json::from_str(include_str!("../tiny_transformers_reference.json")).unwrap();
    let sentences: Vec<&str> = reference["sentences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    let clip = tiny_clip(false);
    let bert = tiny_bert();
    let encoders: [(&str, Box<dyn TextEncoder>); 2] = [
        (
            "clip",
            Box::new(ClipTextEncoder::load(clip.path(), &Device::Cpu).unwrap()),
        ),
        (
            "bert",
            Box::new(BertEncoder::load(bert.path(), &Device::Cpu).unwrap()),
        ),
    ];
    for (kind, e) in encoders {
        let got = e.encode_batch(&sentences).unwrap();
        for (k, g) in got.iter().enumerate() {
            let want: Vec<f32> = reference[kind][k]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect();
            let d = max_abs_diff(g, &want);
            assert!(d < 1e-5, "{kind} {:?}: max |delta| {d}", sentences[k]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The real all-MiniLM-L6-v2 against sentence-transformers

#[test]
fn minilm_matches_sentence_transformers() {
    let Some(dir) = std::env::var_os("LCSD_MINILM_DIR") else {
        println!("skipped: set LCSD_MINILM_DIR to an all-MiniLM-L6-v2 folder to compare with sentence-transformers");
        return;
    };
    let reference: Value = serde_json::from_str(include_str!("../minilm_reference.json")).unwrap();
    let sentences: Vec<&str> = reference["sentences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    let expected: Vec<Vec<f32>> = reference["embeddings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        })
        .collect();
    let t0 = std::time::Instant::now();
    let e = load_encoder(&format!("bert:{}", dir.to_string_lossy())).unwrap();
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    assert_eq!(e.dim(), 384);
    assert_eq!(e.name(), "all-MiniLM-L6-v2");
    let batch = e.encode_batch(&sentences).unwrap();
    let (mut min_cos, mut max_delta) = (f32::MAX, 0f32);
    for (k, s) in sentences.iter().enumerate() {
        let alone = e.encode(s).unwrap();
        for v in [&batch[k], &alone] {
            let c = cosine(v, &expected[k]);
            min_cos = min_cos.min(c);
            max_delta = max_delta.max(max_abs_diff(v, &expected[k]));
            assert!(c > 0.9999, "{s}: cosine {c}");
        }
    }
    // Timing: one sentence per call.
    let reps = 5;
    let t0 = std::time::Instant::now();
    for _ in 0..reps {
        for s in &sentences {
            e.encode(s).unwrap();
        }
    }
    let per_sentence = t0.elapsed().as_secs_f64() * 1e3 / (reps * sentences.len()) as f64;
    let t0 = std::time::Instant::now();
    for _ in 0..reps {
        e.encode_batch(&sentences).unwrap();
    }
    let batched = t0.elapsed().as_secs_f64() * 1e3 / (reps * sentences.len()) as f64;
    println!(
        "all-MiniLM-L6-v2 vs sentence-transformers: min cosine {min_cos:.9}, max |delta| {max_delta:.3e}; \
         load {load_ms:.0} ms, {per_sentence:.2} ms/sentence alone, {batched:.2} ms/sentence in a batch of {} \
         (RAYON_NUM_THREADS={}); fingerprint {}",
        sentences.len(),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into()),
        e.fingerprint()
    );
}

/// Issue 9: a pretrained encoder's embeddings are computed once per dataset across runs: a
/// second persistent cache over the same directory encodes nothing it already stored, gives
/// bit-identical vectors, and a damaged cache file is ignored (with a warning) and rewritten.
#[test]
fn persistent_cache_encodes_once_across_runs() {
    let dir = tempfile::tempdir().unwrap();
    let texts = ["go to the red ball", "open the door", "pick up a key"];
    let first = counting(16);
    let a = EmbeddingCache::persistent(first.clone(), Some(dir.path()));
    let va: Vec<Vec<f32>> = texts.iter().map(|t| a.get(t).unwrap().to_vec()).collect();
    assert_eq!(first.texts.load(Ordering::SeqCst), 3);
    let path = a.disk_path().unwrap();
    drop(a); // flushes
    assert!(path.exists());

    let second = counting(16);
    let b = EmbeddingCache::persistent(second.clone(), Some(dir.path()));
    let vb: Vec<Vec<f32>> = texts.iter().map(|t| b.get(t).unwrap().to_vec()).collect();
    assert_eq!(
        second.texts.load(Ordering::SeqCst),
        0,
        "re-encoded stored texts"
    );
    assert_eq!(va, vb);
    b.get("go to the blue box").unwrap();
    assert_eq!(second.texts.load(Ordering::SeqCst), 1);
    drop(b);

    std::fs::write(&path, b"not a cache").unwrap();
    let third = counting(16);
    let c = EmbeddingCache::persistent(third.clone(), Some(dir.path()));
    assert_eq!(c.get(texts[0]).unwrap().to_vec(), va[0]);
    assert_eq!(third.texts.load(Ordering::SeqCst), 1);
    drop(c);
    // The built-in encoder is not worth a file.
    let d = EmbeddingCache::persistent(Arc::new(HashEncoder::new(8)), Some(dir.path()));
    assert!(d.disk_path().is_none());
}

#[test]
fn encoder_specs_expand_environment_variables() {
    std::env::set_var("LCSD_TEST_ENC_DIM", "12");
    assert_eq!(
        expand_env("builtin:${LCSD_TEST_ENC_DIM}").unwrap(),
        "builtin:12"
    );
    assert_eq!(
        load_encoder("builtin:${LCSD_TEST_ENC_DIM}").unwrap().dim(),
        12
    );
    assert_eq!(expand_env("bert:/a/b").unwrap(), "bert:/a/b");
    let e = load_encoder("bert:${LCSD_TEST_SURELY_UNSET_VAR}")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("LCSD_TEST_SURELY_UNSET_VAR"), "{e}");
}
