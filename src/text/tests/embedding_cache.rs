//! The embedding cache (each distinct text encoded once, thread safety, dimension checks) and
//! `load_encoder` specs.

use super::*;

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
