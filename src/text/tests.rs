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

// ---------------------------------------------------------------------------------------------
// Built-in encoder

#[test]
fn builtin_is_deterministic_across_calls_and_instances() {
    let a = HashEncoder::default();
    let b = HashEncoder::new(384);
    let first = a.encode_batch(SENTENCES).unwrap();
    assert_eq!(first, a.encode_batch(SENTENCES).unwrap());
    assert_eq!(first, b.encode_batch(SENTENCES).unwrap());
    assert_eq!(a.fingerprint(), b.fingerprint());
    assert_eq!(a.name(), "builtin-hash-384");
    assert_eq!(a.dim(), 384);
    assert!(is_hex64(&a.fingerprint()));
    // Batch and one-by-one agree.
    for (s, v) in SENTENCES.iter().zip(&first) {
        assert_eq!(&a.encode(s).unwrap(), v);
    }
}

#[test]
fn builtin_is_pinned() {
    // Guards the promise that vectors (and the fingerprint) do not change across versions: a
    // change to the algorithm must change the fingerprint's version string and these values.
    let e = HashEncoder::default();
    let v = e.embed("go to the red ball");
    let head: Vec<f32> = v[..4].to_vec();
    let expected = PINNED_HEAD;
    assert!(
        max_abs_diff(&head, &expected) < 1e-6,
        "head {head:?} vs pinned {expected:?}"
    );
    assert_eq!(e.fingerprint(), PINNED_FINGERPRINT);
}

const PINNED_HEAD: [f32; 4] = [0.05143215, 0.04340041, 0.030765425, -0.050695222];
const PINNED_FINGERPRINT: &str = "1a99e97ef275a373358e97dfb4755c96113d1ba185837ba0e74b640eb0a8589e";

#[test]
fn builtin_unit_norm_and_any_text() {
    let e = HashEncoder::default();
    let texts = [
        "go to the red ball",
        "",
        "   ",
        ",.;!",
        "flibbertigibbet zorp qux",
        "Gehe zur roten Kugel, bitte — ünïcödé 東京",
        "a",
        "the the the the",
    ];
    assert_unit(&e.encode_batch(&texts).unwrap(), 384);
}

#[test]
fn builtin_empty_text_is_one_defined_vector() {
    let e = HashEncoder::default();
    let empty = e.embed("");
    assert_eq!(empty, e.embed("   "));
    assert_eq!(empty, e.embed(" , . "));
    assert!((norm(&empty) - 1.0).abs() < 1e-6);
    for s in SENTENCES {
        assert!(cosine(&empty, &e.embed(s)) < 0.5);
    }
}

#[test]
fn builtin_ignores_case_and_punctuation() {
    let e = HashEncoder::default();
    assert_eq!(
        e.embed("Go to the RED ball."),
        e.embed("go to the red ball")
    );
    assert_eq!(
        e.embed("go  to\tthe red ball"),
        e.embed("go to the red ball")
    );
}

#[test]
fn builtin_separates_colour_words_and_clause_order() {
    let e = HashEncoder::default();
    let c = |a: &str, b: &str| cosine(&e.embed(a), &e.embed(b));
    let colour = c("go to the red ball", "go to the blue ball");
    let colour_long = c(
        "pick up the blue key, then open a door on your left",
        "pick up the blue key, then open a door on your right",
    );
    let order = c(
        "go to the red ball after you open the door",
        "open the door after you go to the red ball",
    );
    let and_order = c(
        "open the red door and pick up the blue key",
        "pick up the blue key and open the red door",
    );
    let unrelated = c("go to the red ball", "pick up a green key");
    println!("colour {colour:.3} colour_long {colour_long:.3} order {order:.3} and_order {and_order:.3} unrelated {unrelated:.3}");
    assert!(colour < 0.85, "{colour}");
    assert!(colour_long < 0.92, "{colour_long}");
    assert!(order < 0.8, "{order}");
    assert!(and_order < 0.8, "{and_order}");
    assert!(unrelated.abs() < 0.35, "{unrelated}");
    // Related instructions stay closer than unrelated ones.
    assert!(colour > unrelated + 0.2);
    // All eight reference sentences are pairwise clearly distinct.
    let vs = e.encode_batch(SENTENCES).unwrap();
    for i in 0..vs.len() {
        for j in 0..i {
            assert!(
                cosine(&vs[i], &vs[j]) < 0.85,
                "{} / {}",
                SENTENCES[i],
                SENTENCES[j]
            );
        }
    }
}

#[test]
fn builtin_similar_words_share_char_ngrams() {
    let e = HashEncoder::default();
    let c = |a: &str, b: &str| cosine(&e.embed(a), &e.embed(b));
    // Without char n-grams "balls" would be as far from "ball" as "box" is.
    assert!(
        c("go to the red ball", "go to the red balls")
            > c("go to the red ball", "go to the red box") + 0.02
    );
}

#[test]
fn builtin_parameters_change_output_and_fingerprint() {
    let base = HashEncoder::default();
    let small = HashEncoder::new(64);
    assert_eq!(small.dim(), 64);
    assert_eq!(small.name(), "builtin-hash-64");
    assert_eq!(small.embed("go to the red ball").len(), 64);
    assert_ne!(small.fingerprint(), base.fingerprint());
    let seeded = HashEncoder::with_config(HashEncoderConfig {
        seed: 1,
        ..HashEncoderConfig::default()
    });
    assert_ne!(seeded.fingerprint(), base.fingerprint());
    assert_ne!(seeded.embed("go"), base.embed("go"));
    let weighted = HashEncoder::with_config(HashEncoderConfig {
        char_weight: 0.0,
        ..HashEncoderConfig::default()
    });
    assert_ne!(weighted.fingerprint(), base.fingerprint());
    // Dimension 1 still gives unit vectors.
    let one = HashEncoder::new(1);
    assert_unit(&one.encode_batch(&["go", ""]).unwrap(), 1);
}

#[test]
fn builtin_hash_is_fnv1a() {
    // FNV-1a 64 of the single byte "a" is 0xaf63dc4c8601ec8c.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    h ^= b'a' as u64;
    h = h.wrapping_mul(0x100_0000_01b3);
    assert_eq!(h, 0xaf63_dc4c_8601_ec8c);
    // Our framing: kind byte, 0x1f, token bytes.
    let mut g: u64 = 0xcbf2_9ce4_8422_2325;
    for b in [b'w', 0x1f, b'g', b'o'] {
        g ^= b as u64;
        g = g.wrapping_mul(0x100_0000_01b3);
    }
    assert_eq!(builtin::fnv1a(b'w', &["go"]), g);
}

// ---------------------------------------------------------------------------------------------
// Embedding cache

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

#[test]
fn cache_encodes_each_distinct_text_once() {
    let enc = counting(16);
    let cache = EmbeddingCache::new(enc.clone());
    assert!(cache.is_empty());
    let texts = [
        "go to the red ball",
        "open the door",
        "go to the red ball",
        "open the door",
    ];
    let idx = cache.intern(&texts).unwrap();
    assert_eq!(idx, vec![0, 1, 0, 1]);
    assert_eq!(enc.texts.load(Ordering::SeqCst), 2);
    assert_eq!(enc.calls.load(Ordering::SeqCst), 1);
    let a = cache.get("go to the red ball").unwrap();
    let b = cache.get("go to the red ball").unwrap();
    assert!(Arc::ptr_eq(&a, &b));
    assert_eq!(&a[..], &enc.inner.embed("go to the red ball")[..]);
    assert_eq!(cache.index_of("pick up a key").unwrap(), 2);
    assert_eq!(enc.texts.load(Ordering::SeqCst), 3);
    assert_eq!(cache.len(), 3);
    assert_eq!(
        cache.texts(),
        vec!["go to the red ball", "open the door", "pick up a key"]
    );
    assert_eq!(cache.embedding(1).unwrap().len(), 16);
    assert!(cache.embedding(3).is_none());
    assert_eq!(cache.dim(), 16);
    assert_eq!(cache.fingerprint(), enc.inner.fingerprint());
}

#[test]
fn cache_tensors() {
    let enc = counting(8);
    let cache = EmbeddingCache::new(enc.clone());
    let texts = ["b", "a", "b", "c"];
    let t = cache.tensor(&texts, &Device::Cpu).unwrap();
    assert_eq!(t.dims(), &[4, 8]);
    let rows = t.to_vec2::<f32>().unwrap();
    for (r, s) in rows.iter().zip(texts) {
        assert_eq!(r, &enc.inner.embed(s));
    }
    let table = cache.table_tensor(&Device::Cpu).unwrap();
    assert_eq!(table.dims(), &[3, 8]);
    assert_eq!(table.to_vec2::<f32>().unwrap()[1], enc.inner.embed("a"));
    let empty = cache.tensor(&[], &Device::Cpu).unwrap();
    assert_eq!(empty.dims(), &[0, 8]);
    assert_eq!(enc.texts.load(Ordering::SeqCst), 3);
}

#[test]
fn cache_is_thread_safe_and_encodes_once() {
    let enc = counting(16);
    let cache = Arc::new(EmbeddingCache::new(enc.clone()));
    let texts: Vec<String> = (0..50)
        .map(|i| format!("go to the ball number {i}"))
        .collect();
    let handles: Vec<_> = (0..8)
        .map(|t| {
            let cache = cache.clone();
            let texts = texts.clone();
            std::thread::spawn(move || {
                let mut out = HashMap::new();
                // Each thread walks the texts in its own order, one by one and in batches.
                for k in 0..texts.len() {
                    let s = &texts[(k * (t + 1) * 7) % texts.len()];
                    let i = if k % 2 == 0 {
                        cache.index_of(s).unwrap()
                    } else {
                        cache.intern(&[s.as_str(), texts[k].as_str()]).unwrap()[0]
                    };
                    out.insert(s.clone(), i);
                }
                out
            })
        })
        .collect();
    let maps: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    assert_eq!(enc.texts.load(Ordering::SeqCst), 50);
    assert_eq!(cache.len(), 50);
    for m in &maps {
        for (s, &i) in m {
            assert_eq!(cache.index_of(s).unwrap(), i);
            assert_eq!(&cache.embedding(i).unwrap()[..], &enc.inner.embed(s)[..]);
        }
    }
}

struct Broken;

impl TextEncoder for Broken {
    fn name(&self) -> &str {
        "broken"
    }
    fn dim(&self) -> usize {
        4
    }
    fn fingerprint(&self) -> String {
        String::new()
    }
    fn encode_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, TextError> {
        Ok(texts.iter().map(|_| vec![1.0; 3]).collect())
    }
}

#[test]
fn cache_rejects_wrong_dimension() {
    let cache = EmbeddingCache::from_boxed(Box::new(Broken));
    let msg = err_text(cache.get("x"));
    assert!(
        msg.contains("broken") && msg.contains("dimension 4"),
        "{msg}"
    );
    assert!(cache.is_empty());
}

// ---------------------------------------------------------------------------------------------
// load_encoder specs

#[test]
fn spec_builtin() {
    let e = load_encoder("builtin").unwrap();
    assert_eq!((e.name(), e.dim()), ("builtin-hash-384", 384));
    let e = load_encoder("builtin:96").unwrap();
    assert_eq!((e.name(), e.dim()), ("builtin-hash-96", 96));
    assert_eq!(e.fingerprint(), HashEncoder::new(96).fingerprint());
    for bad in [
        "builtin:0",
        "builtin:x",
        "builtin:",
        "builtin:100000",
        "",
        "nonsense",
        "bert:",
        "clip:",
    ] {
        let msg = err_text(load_encoder(bad));
        assert!(msg.contains("invalid text encoder spec"), "{bad}: {msg}");
    }
}

#[test]
fn spec_missing_folder_names_path() {
    let msg = err_text(load_encoder("bert:/nonexistent/minilm"));
    assert!(
        msg.contains("/nonexistent/minilm") && msg.contains("not found"),
        "{msg}"
    );
    let msg = err_text(load_encoder("clip:/nonexistent/clip"));
    assert!(msg.contains("/nonexistent/clip"), "{msg}");
}

#[test]
fn spec_autodetects_folders() {
    let bert = tiny_bert();
    let clip = tiny_clip(true);
    let b = load_encoder(bert.path().to_str().unwrap()).unwrap();
    assert_eq!(b.dim(), H);
    let b2 = load_encoder(&format!("bert:{}", bert.path().display())).unwrap();
    assert_eq!(b.fingerprint(), b2.fingerprint());
    let c = load_encoder(clip.path().to_str().unwrap()).unwrap();
    assert_eq!(c.dim(), CLIP_PROJ);
    let c2 = load_encoder(&format!("clip:{}", clip.path().display())).unwrap();
    assert_eq!(c.fingerprint(), c2.fingerprint());
    assert_ne!(b.fingerprint(), c.fingerprint());
    // Wrong family named explicitly.
    let msg = err_text(load_encoder(&format!("bert:{}", clip.path().display())));
    assert!(
        msg.contains("config.json") && msg.contains("\"clip\""),
        "{msg}"
    );
    let msg = err_text(load_encoder(&format!("clip:{}", bert.path().display())));
    assert!(
        msg.contains("config.json") && msg.contains("\"bert\""),
        "{msg}"
    );
    // Unknown model type.
    let mut cfg = bert_config();
    cfg["model_type"] = json!("gpt2");
    cfg["architectures"] = json!(["GPT2Model"]);
    write_json(&bert.path().join("config.json"), &cfg);
    let msg = err_text(load_encoder(bert.path().to_str().unwrap()));
    assert!(msg.contains("config.json") && msg.contains("gpt2"), "{msg}");
    let msg = err_text(load_encoder(&format!("bert:{}", bert.path().display())));
    assert!(msg.contains("unknown model type \"gpt2\""), "{msg}");
}

// ---------------------------------------------------------------------------------------------
// Tiny BERT

#[test]
fn bert_tiny_shapes_norm_determinism() {
    let dir = tiny_bert();
    let e = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(e.dim(), H);
    assert_eq!(e.max_len(), 48);
    assert_eq!(e.pooling(), Pooling::Mean);
    assert!(is_hex64(&e.fingerprint()));
    assert!(!e.name().is_empty());
    let mut texts: Vec<&str> = SENTENCES.to_vec();
    texts.push("");
    texts.push("zyzzyva quux");
    let v = e.encode_batch(&texts).unwrap();
    assert_eq!(v.len(), texts.len());
    assert_unit(&v, H);
    assert_eq!(v, e.encode_batch(&texts).unwrap());
    let again = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(again.fingerprint(), e.fingerprint());
    assert_eq!(v, again.encode_batch(&texts).unwrap());
    for i in 0..SENTENCES.len() {
        for j in 0..i {
            assert!(cosine(&v[i], &v[j]) < 0.9999, "{} / {}", texts[i], texts[j]);
        }
    }
}

#[test]
fn bert_tiny_padding_invariance() {
    let dir = tiny_bert();
    let e = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    let short = "go to the red ball";
    let long = SENTENCES[7];
    let alone = e.encode(short).unwrap();
    let batch = e.encode_batch(&[long, short, "open"]).unwrap();
    let d = max_abs_diff(&alone, &batch[1]);
    assert!(d < 1e-5, "{d}");
    assert!(max_abs_diff(&e.encode(long).unwrap(), &batch[0]) < 1e-5);
    // More sentences than one forward batch, in mixed order.
    let many: Vec<String> = (0..70)
        .map(|i| format!("go to the {} ball", ["red", "blue", "grey"][i % 3]).repeat(1 + i % 4))
        .collect();
    let refs: Vec<&str> = many.iter().map(String::as_str).collect();
    let out = e.encode_batch(&refs).unwrap();
    for k in [0, 5, 33, 69] {
        assert!(max_abs_diff(&out[k], &e.encode(refs[k]).unwrap()) < 1e-5);
    }
}

#[test]
fn bert_tiny_matches_manual_mean_pooling() {
    use candle_transformers::models::bert::{BertModel, Config};
    let dir = tiny_bert();
    let e = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    let tensors =
        candle_core::safetensors::load(dir.path().join("model.safetensors"), &Device::Cpu).unwrap();
    let vb = candle_nn::VarBuilder::from_tensors(tensors, candle_core::DType::F32, &Device::Cpu);
    let config: Config = serde_json::from_value(bert_config()).unwrap();
    let model = BertModel::load(vb, &config).unwrap();
    let tok = tokenizers::Tokenizer::from_file(dir.path().join("tokenizer.json")).unwrap();
    let mut tok = tok;
    tok.with_truncation(None).unwrap();
    tok.with_padding(None);
    let enc = tok
        .encode("put the purple box next to the grey ball", true)
        .unwrap();
    let ids = enc.get_ids();
    assert_eq!(ids[0], 2);
    assert_eq!(*ids.last().unwrap(), 3);
    let input = Tensor::new(ids, &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    let hidden = model
        .forward(&input, &input.zeros_like().unwrap(), None)
        .unwrap();
    let mut mean = hidden
        .mean(1)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    l2_normalize(&mut mean);
    let ours = e
        .encode("put the purple box next to the grey ball")
        .unwrap();
    assert!(max_abs_diff(&ours, &mean) < 1e-6);
}

#[test]
fn bert_tiny_truncates_to_max_seq_length() {
    let dir = tiny_bert();
    write_json(
        &dir.path().join("sentence_bert_config.json"),
        &json!({"max_seq_length": 8, "do_lower_case": false}),
    );
    let e = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(e.max_len(), 8);
    // [CLS] + 6 word pieces + [SEP].
    let long = e.encode("go to the red ball and open the door").unwrap();
    let cut = e.encode("go to the red ball and").unwrap();
    assert!(max_abs_diff(&long, &cut) < 1e-6);
    // Without sentence_bert_config.json: 512 capped at max_position_embeddings (64).
    std::fs::remove_file(dir.path().join("sentence_bert_config.json")).unwrap();
    let e2 = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(e2.max_len(), 64);
    let very_long = "go to the red ball ".repeat(40);
    assert_unit(&[e2.encode(&very_long).unwrap()], H);
    assert_ne!(e2.fingerprint(), e.fingerprint());
}

#[test]
fn bert_tiny_pooling_config() {
    let dir = tiny_bert();
    let mean = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    std::fs::create_dir(dir.path().join("1_Pooling")).unwrap();
    write_json(
        &dir.path().join("1_Pooling/config.json"),
        &json!({"word_embedding_dimension": H, "pooling_mode_cls_token": true,
                "pooling_mode_mean_tokens": false, "pooling_mode_max_tokens": false}),
    );
    let cls = BertEncoder::load(dir.path(), &Device::Cpu).unwrap();
    assert_eq!(cls.pooling(), Pooling::Cls);
    assert_ne!(cls.fingerprint(), mean.fingerprint());
    let a = mean.encode("go to the red ball").unwrap();
    let b = cls.encode("go to the red ball").unwrap();
    assert!(cosine(&a, &b) < 0.9999);
    assert_unit(&[b], H);
    write_json(
        &dir.path().join("1_Pooling/config.json"),
        &json!({"pooling_mode_mean_tokens": false, "pooling_mode_max_tokens": true}),
    );
    let msg = err_text(BertEncoder::load(dir.path(), &Device::Cpu));
    assert!(
        msg.contains("1_Pooling") && msg.contains("pooling_mode_max_tokens"),
        "{msg}"
    );
}

#[test]
fn bert_tiny_prefixed_weights_load_identically() {
    let plain = tiny_bert();
    let prefixed = tempfile::tempdir().unwrap();
    write_bert(prefixed.path(), "bert.");
    let a = BertEncoder::load(plain.path(), &Device::Cpu).unwrap();
    let b = BertEncoder::load(prefixed.path(), &Device::Cpu).unwrap();
    assert_eq!(a.fingerprint(), b.fingerprint());
    assert_eq!(
        a.encode_batch(SENTENCES).unwrap(),
        b.encode_batch(SENTENCES).unwrap()
    );
}

#[test]
fn bert_tiny_fingerprint_covers_weights_and_vocabulary() {
    let dir = tiny_bert();
    let base = BertEncoder::load(dir.path(), &Device::Cpu)
        .unwrap()
        .fingerprint();
    // Reformatting tokenizer.json (and its ignored padding/truncation settings) changes nothing.
    let path = dir.path().join("tokenizer.json");
    let mut tok: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    tok["truncation"] = Value::Null;
    std::fs::write(&path, serde_json::to_string(&tok).unwrap()).unwrap();
    assert_eq!(
        BertEncoder::load(dir.path(), &Device::Cpu)
            .unwrap()
            .fingerprint(),
        base
    );
    // A different vocabulary does.
    tok["model"]["vocab"]["zzz"] = json!(98);
    std::fs::write(&path, serde_json::to_string(&tok).unwrap()).unwrap();
    let vocab_changed = BertEncoder::load(dir.path(), &Device::Cpu)
        .unwrap()
        .fingerprint();
    assert_ne!(vocab_changed, base);
    // So does one weight.
    write_bert(dir.path(), "");
    let mut w = bert_weights("", 7);
    w.insert(
        "encoder.layer.1.output.dense.bias".into(),
        Tensor::zeros(H, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    candle_core::safetensors::save(&w, dir.path().join("model.safetensors")).unwrap();
    let weights_changed = BertEncoder::load(dir.path(), &Device::Cpu)
        .unwrap()
        .fingerprint();
    assert_ne!(weights_changed, base);
    // Unused tensors (the pooler) do not.
    write_bert(dir.path(), "");
    let mut w = bert_weights("", 7);
    w.remove("pooler.dense.weight");
    w.remove("pooler.dense.bias");
    candle_core::safetensors::save(&w, dir.path().join("model.safetensors")).unwrap();
    assert_eq!(
        BertEncoder::load(dir.path(), &Device::Cpu)
            .unwrap()
            .fingerprint(),
        base
    );
}

#[test]
fn bert_tiny_errors_name_files() {
    let check = |setup: &dyn Fn(&Path), needles: &[&str]| {
        let dir = tiny_bert();
        setup(dir.path());
        let msg = err_text(BertEncoder::load(dir.path(), &Device::Cpu));
        for n in needles {
            assert!(msg.contains(n), "{msg:?} lacks {n:?}");
        }
    };
    check(
        &|d| std::fs::remove_file(d.join("config.json")).unwrap(),
        &["config.json", "not found"],
    );
    check(
        &|d| std::fs::write(d.join("config.json"), "{ nope").unwrap(),
        &["config.json", "not valid JSON"],
    );
    check(
        &|d| std::fs::remove_file(d.join("tokenizer.json")).unwrap(),
        &["tokenizer.json", "not found"],
    );
    check(
        &|d| std::fs::write(d.join("tokenizer.json"), "{\"version\": 3}").unwrap(),
        &["tokenizer.json", "cannot parse"],
    );
    check(
        &|d| std::fs::remove_file(d.join("model.safetensors")).unwrap(),
        &["model.safetensors", "not found"],
    );
    check(
        &|d| {
            std::fs::remove_file(d.join("model.safetensors")).unwrap();
            std::fs::write(d.join("pytorch_model.bin"), b"x").unwrap();
        },
        &["model.safetensors", "pytorch_model.bin"],
    );
    check(
        &|d| std::fs::write(d.join("model.safetensors"), b"garbage!").unwrap(),
        &["model.safetensors", "not a valid safetensors"],
    );
    check(
        &|d| {
            let mut w = bert_weights("", 7);
            w.remove("encoder.layer.1.attention.self.key.weight");
            candle_core::safetensors::save(&w, d.join("model.safetensors")).unwrap();
        },
        &[
            "model.safetensors",
            "encoder.layer.1.attention.self.key.weight",
        ],
    );
    check(
        &|d| {
            let mut w = bert_weights("", 7);
            w.insert(
                "encoder.layer.0.intermediate.dense.weight".into(),
                Tensor::zeros((INTER, H + 1), candle_core::DType::F32, &Device::Cpu).unwrap(),
            );
            candle_core::safetensors::save(&w, d.join("model.safetensors")).unwrap();
        },
        &[
            "model.safetensors",
            "encoder.layer.0.intermediate.dense.weight",
            "shape",
        ],
    );
    check(
        &|d| {
            let mut w = bert_weights("", 7);
            w.remove("embeddings.word_embeddings.weight");
            candle_core::safetensors::save(&w, d.join("model.safetensors")).unwrap();
        },
        &[
            "model.safetensors",
            "embeddings.word_embeddings.weight",
            "not a BERT",
        ],
    );
    check(
        &|d| {
            let mut c = bert_config();
            c["num_attention_heads"] = json!(3);
            write_json(&d.join("config.json"), &c);
        },
        &["config.json", "num_attention_heads"],
    );
    check(
        &|d| {
            let mut c = bert_config();
            c["hidden_act"] = json!("swish");
            write_json(&d.join("config.json"), &c);
        },
        &["config.json", "hidden_act", "swish"],
    );
    check(
        &|d| {
            let mut c = bert_config();
            c["hidden_size"] = json!("big");
            write_json(&d.join("config.json"), &c);
        },
        &["config.json", "hidden_size"],
    );
    check(
        &|d| {
            let mut c = bert_config();
            c["vocab_size"] = json!(50);
            write_json(&d.join("config.json"), &c);
        },
        &["tokenizer.json", "vocab_size"],
    );
    check(
        &|d| {
            // The config says 48 dimensions: every weight now has the wrong shape.
            let mut c = bert_config();
            c["hidden_size"] = json!(48);
            write_json(&d.join("config.json"), &c);
        },
        &["model.safetensors", "shape"],
    );
    check(
        &|d| {
            write_json(
                &d.join("sentence_bert_config.json"),
                &json!({"max_seq_length": "long"}),
            )
        },
        &["sentence_bert_config.json", "max_seq_length"],
    );
    check(
        &|d| {
            write_json(
                &d.join("sentence_bert_config.json"),
                &json!({"max_seq_length": 2}),
            )
        },
        &["tokenizer.json", "special tokens"],
    );
}

// ---------------------------------------------------------------------------------------------
// Tiny CLIP

#[test]
fn clip_tiny_shapes_norm_determinism_padding() {
    for full in [true, false] {
        let dir = tiny_clip(full);
        let e = ClipTextEncoder::load(dir.path(), &Device::Cpu).unwrap();
        assert_eq!(e.dim(), CLIP_PROJ);
        assert_eq!(e.max_len(), CLIP_MAX_POS);
        assert!(is_hex64(&e.fingerprint()));
        let v = e.encode_batch(SENTENCES).unwrap();
        assert_unit(&v, CLIP_PROJ);
        assert_eq!(v, e.encode_batch(SENTENCES).unwrap());
        let again = ClipTextEncoder::load(dir.path(), &Device::Cpu).unwrap();
        assert_eq!(v, again.encode_batch(SENTENCES).unwrap());
        assert_eq!(again.fingerprint(), e.fingerprint());
        for (s, row) in SENTENCES.iter().zip(&v) {
            let d = max_abs_diff(&e.encode(s).unwrap(), row);
            assert!(d < 1e-5, "{s}: {d}");
        }
        for i in 0..v.len() {
            for j in 0..i {
                assert!(cosine(&v[i], &v[j]) < 0.9999);
            }
        }
        assert_unit(&e.encode_batch(&["", "qwxz"]).unwrap(), CLIP_PROJ);
    }
    // Both config layouts describe the same model.
    let a = ClipTextEncoder::load(tiny_clip(true).path(), &Device::Cpu).unwrap();
    let b = ClipTextEncoder::load(tiny_clip(false).path(), &Device::Cpu).unwrap();
    assert_eq!(a.fingerprint(), b.fingerprint());
}

#[test]
fn clip_tiny_is_projected_eos_state() {
    use candle_transformers::models::clip::text_model::{
        Activation, ClipTextConfig, ClipTextTransformer,
    };
    let dir = tiny_clip(true);
    let e = ClipTextEncoder::load(dir.path(), &Device::Cpu).unwrap();
    let tensors =
        candle_core::safetensors::load(dir.path().join("model.safetensors"), &Device::Cpu).unwrap();
    let proj = tensors["text_projection.weight"].clone();
    let vb = candle_nn::VarBuilder::from_tensors(tensors, candle_core::DType::F32, &Device::Cpu);
    let cfg = ClipTextConfig {
        vocab_size: VOCAB,
        embed_dim: H,
        activation: Activation::QuickGelu,
        intermediate_size: INTER,
        max_position_embeddings: CLIP_MAX_POS,
        pad_with: None,
        num_hidden_layers: LAYERS,
        num_attention_heads: 2,
        projection_dim: CLIP_PROJ,
    };
    let model = ClipTextTransformer::new(vb.pp("text_model"), &cfg).unwrap();
    let tok = tokenizers::Tokenizer::from_file(dir.path().join("tokenizer.json")).unwrap();
    let mut tok = tok;
    tok.with_truncation(None).unwrap();
    tok.with_padding(None);
    let text = "pick up a green key";
    let ids = tok.encode(text, true).unwrap().get_ids().to_vec();
    assert_eq!(
        *ids.last().unwrap() as usize,
        tok.token_to_id(CLIP_EOT).unwrap() as usize
    );
    let input = Tensor::new(ids.as_slice(), &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    // candle's own pooling (argmax of the ids = the end-of-text token), then the projection:
    // CLIPModel.get_text_features.
    let pooled = model.forward(&input).unwrap();
    let feat = pooled.matmul(&proj.t().unwrap()).unwrap();
    let mut expected = feat.squeeze(0).unwrap().to_vec1::<f32>().unwrap();
    l2_normalize(&mut expected);
    let ours = e.encode(text).unwrap();
    assert!(max_abs_diff(&ours, &expected) < 1e-6);
}

#[test]
fn clip_tiny_truncates_keeping_eos() {
    let dir = tiny_clip(false);
    let e = ClipTextEncoder::load(dir.path(), &Device::Cpu).unwrap();
    let words = "go to the red ball and open the door then pick up the key after you go to the box";
    assert!(words.split(' ').count() + 2 > CLIP_MAX_POS);
    let long = e.encode(words).unwrap();
    assert_unit(std::slice::from_ref(&long), CLIP_PROJ);
    // The first 14 words with start and end tokens: what the truncated input is.
    let first: Vec<&str> = words.split(' ').take(CLIP_MAX_POS - 2).collect();
    let cut = e.encode(&first.join(" ")).unwrap();
    assert!(max_abs_diff(&long, &cut) < 1e-6);
}

#[test]
fn clip_tiny_errors_name_files() {
    let check = |setup: &dyn Fn(&Path), needles: &[&str]| {
        let dir = tiny_clip(true);
        setup(dir.path());
        let msg = err_text(ClipTextEncoder::load(dir.path(), &Device::Cpu));
        for n in needles {
            assert!(msg.contains(n), "{msg:?} lacks {n:?}");
        }
    };
    let with_text = |key: &str, v: Value| {
        let key = key.to_string();
        move |d: &Path| {
            let mut t = clip_text_config();
            t[&key] = v.clone();
            write_json(
                &d.join("config.json"),
                &json!({"model_type": "clip", "projection_dim": CLIP_PROJ, "text_config": t}),
            );
        }
    };
    check(
        &|d| std::fs::remove_file(d.join("config.json")).unwrap(),
        &["config.json", "not found"],
    );
    check(
        &with_text("hidden_act", json!("gelu")),
        &["config.json", "hidden_act", "gelu"],
    );
    check(
        &with_text("layer_norm_eps", json!(1e-6)),
        &["config.json", "layer_norm_eps"],
    );
    check(
        &with_text("num_attention_heads", json!(5)),
        &["config.json", "num_attention_heads"],
    );
    check(
        &with_text("max_position_embeddings", json!(20)),
        &["model.safetensors", "position_embedding", "shape"],
    );
    check(
        &|d| {
            let mut w = clip_weights(11);
            w.remove("text_projection.weight");
            candle_core::safetensors::save(&w, d.join("model.safetensors")).unwrap();
        },
        &["model.safetensors", "text_projection.weight"],
    );
    check(
        &|d| {
            let mut w = clip_weights(11);
            w.remove("text_model.final_layer_norm.bias");
            candle_core::safetensors::save(&w, d.join("model.safetensors")).unwrap();
        },
        &["model.safetensors", "final_layer_norm.bias"],
    );
    check(
        &|d| {
            let mut c: Value =
                serde_json::from_slice(&std::fs::read(d.join("config.json")).unwrap()).unwrap();
            c["projection_dim"] = json!(30);
            write_json(&d.join("config.json"), &c);
        },
        &["model.safetensors", "text_projection", "shape"],
    );
    check(
        &|d| std::fs::write(d.join("tokenizer.json"), "[]").unwrap(),
        &["tokenizer.json"],
    );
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
        serde_json::from_str(include_str!("tiny_transformers_reference.json")).unwrap();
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
    let reference: Value = serde_json::from_str(include_str!("minilm_reference.json")).unwrap();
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
