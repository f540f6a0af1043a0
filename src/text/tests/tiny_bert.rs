//! The BERT loader on a tiny random BERT in Hugging Face format.

use super::*;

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
