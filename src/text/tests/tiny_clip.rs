//! The CLIP text loader on a tiny random CLIP text model in Hugging Face format.

use super::*;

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
