//! The built-in hashing encoder: determinism, pinned values, normalisation, n-grams.

use super::*;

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
