//! The built-in, download-free text encoder.

use sha2::{Digest, Sha256};

use super::{TextEncoder, TextError};

/// Largest dimension `builtin:DIM` accepts.
pub(crate) const MAX_DIM: usize = 65536;

/// Default projection seed of [`HashEncoder`] (an arbitrary fixed constant).
pub const DEFAULT_SEED: u64 = 0x4c43_5344_7465_7874; // "LCSDtext"

/// Parameters of [`HashEncoder`]; all of them enter its fingerprint.
#[derive(Debug, Clone, PartialEq)]
pub struct HashEncoderConfig {
    /// Output dimension (default 384, that of all-MiniLM-L6-v2).
    pub dim: usize,
    /// Seed mixed into every feature's projection (default [`DEFAULT_SEED`]).
    pub seed: u64,
    /// Weight of each word occurrence (default 1).
    pub unigram_weight: f32,
    /// Weight of each pair of adjacent words, sentence boundaries included (default 1).
    pub bigram_weight: f32,
    /// Weight of each (word, position bucket) pair (default 1).
    pub position_weight: f32,
    /// Number of equal position buckets a sentence is cut into (default 4).
    pub position_buckets: usize,
    /// Total weight (L2) of one word's character n-grams (default 1).
    pub char_weight: f32,
    /// Smallest character n-gram length (default 3).
    pub char_ngram_min: usize,
    /// Largest character n-gram length (default 5).
    pub char_ngram_max: usize,
}

impl Default for HashEncoderConfig {
    fn default() -> Self {
        Self {
            dim: super::DEFAULT_BUILTIN_DIM,
            seed: DEFAULT_SEED,
            unigram_weight: 1.0,
            bigram_weight: 1.0,
            position_weight: 1.0,
            position_buckets: 4,
            char_weight: 1.0,
            char_ngram_min: 3,
            char_ngram_max: 5,
        }
    }
}

/// A deterministic, download-free sentence encoder: hashed n-gram features in a signed random
/// projection.
///
/// # What it computes
///
/// 1. **Tokens.** The text is lower-cased (Unicode `to_lowercase`) and cut into words, the maximal
///    runs of alphanumeric characters; everything else (spaces, commas, other punctuation) only
///    separates words. Any text is accepted; unknown words are no different from known ones.
/// 2. **Features**, each a string with a weight (repeated features add up):
///    * `w` — every word (weight `unigram_weight`);
///    * `b` — every pair of adjacent words, with the sentence boundaries `<s>` and `</s>` added at
///      both ends (weight `bigram_weight`): this is what makes word order matter;
///    * `p` — every word with its position bucket `floor(position_buckets · i / n)` for word `i`
///      of `n` (weight `position_weight`): it separates clauses given in a different order, e.g.
///      "go to the red ball after you open the door" from "open the door after you go to the red
///      ball", which have the same words and nearly the same bigrams;
///    * `c` — every character n-gram, `char_ngram_min..=char_ngram_max` characters, of each word
///      wrapped as `<word>` (fastText style), each weighted `char_weight / sqrt(k)` for a word
///      with `k` n-grams (so that one word's n-grams weigh `char_weight` in all, whatever its
///      length): it keeps inflected or misspelled forms ("balls", "yelow") close to the originals.
/// 3. **Hash.** A feature is hashed with 64-bit FNV-1a (offset basis 0xcbf29ce484222325, prime
///    0x100000001b3) over the bytes `KIND 0x1f TOKEN (0x1f TOKEN)*`, where `KIND` is the letter above
///    and the tokens are UTF-8 (for `p`, the second token is the bucket number in decimal). The
///    hash is fixed and documented, unlike std's randomly seeded hasher, so vectors are the same in
///    every process, on every machine, in every version of this crate that keeps the fingerprint.
/// 4. **Projection.** The hash XOR `seed` seeds a SplitMix64 stream; its successive 64-bit outputs,
///    least significant bit first, give a `dim`-long vector of signs (bit 1 → +1, bit 0 → −1): a
///    dense random ±1 projection of the sparse feature vector (Johnson–Lindenstrauss: cosines
///    between feature vectors are kept up to about `1/sqrt(dim)`, 0.05 at 384).
/// 5. The weighted sign vectors are summed (in f64) and L2-normalised.
///
/// **The empty text** (or one with no alphanumeric character) has no words; its only feature is the
/// bigram `<s> </s>`, so it encodes to one fixed, defined unit vector rather than an error or zero.
///
/// # Why this is enough for BabyAI
///
/// BabyAI instructions come from a small grammar over a closed vocabulary of a few dozen words
/// ("go to", "pick up", "open", "put … next to", colours, object types, locations, "and", "then",
/// "after you"). Two instructions mean different things exactly when their words or the order
/// of their clauses differ, and these features capture both: one different colour word changes
/// one unigram, two bigrams, one position feature and a word's n-grams (cosine 0.77 for "go to the
/// red/blue ball", 0.90 for "… open a door on your left/right" after a six-word clause), swapping
/// two clauses changes the boundary bigrams and most position features (cosine 0.71 for "go to the
/// red ball after you open the door" against "open the door after you go to the red ball"), and
/// unrelated instructions are near-orthogonal (0.05 for "go to the red ball" against "pick up a
/// green key"). What it lacks is
/// semantics beyond the surface (synonyms, paraphrase), which templated language does not need;
/// for free-form annotations (CALVIN, LORel) use a pretrained encoder.
pub struct HashEncoder {
    config: HashEncoderConfig,
    name: String,
    fingerprint: String,
}

impl HashEncoder {
    /// The default encoder with dimension `dim` (clamped to at least 1).
    pub fn new(dim: usize) -> Self {
        Self::with_config(HashEncoderConfig {
            dim: dim.max(1),
            ..HashEncoderConfig::default()
        })
    }

    /// An encoder with explicit parameters (`dim` and `position_buckets` are clamped to at least 1,
    /// `char_ngram_max` to at least `char_ngram_min`).
    pub fn with_config(mut config: HashEncoderConfig) -> Self {
        config.dim = config.dim.max(1);
        config.position_buckets = config.position_buckets.max(1);
        config.char_ngram_min = config.char_ngram_min.max(1);
        config.char_ngram_max = config.char_ngram_max.max(config.char_ngram_min);
        let name = format!("builtin-hash-{}", config.dim);
        let fingerprint = fingerprint_of(&config);
        Self {
            config,
            name,
            fingerprint,
        }
    }

    /// The parameters.
    pub fn config(&self) -> &HashEncoderConfig {
        &self.config
    }

    /// Encodes one text (never fails).
    pub fn embed(&self, text: &str) -> Vec<f32> {
        let c = &self.config;
        let words = tokenize(text);
        let mut acc = vec![0f64; c.dim];
        let mut add = |kind: u8, tokens: &[&str], weight: f32| {
            if weight != 0.0 {
                add_projection(&mut acc, fnv1a(kind, tokens) ^ c.seed, weight as f64);
            }
        };
        let n = words.len();
        for w in &words {
            add(b'w', &[w], c.unigram_weight);
        }
        let mut padded: Vec<&str> = Vec::with_capacity(n + 2);
        padded.push("<s>");
        padded.extend(words.iter().map(String::as_str));
        padded.push("</s>");
        for pair in padded.windows(2) {
            add(b'b', pair, c.bigram_weight);
        }
        for (i, w) in words.iter().enumerate() {
            let bucket = (c.position_buckets * i / n).to_string();
            add(b'p', &[w, &bucket], c.position_weight);
        }
        if c.char_weight != 0.0 {
            for w in &words {
                let chars: Vec<char> = std::iter::once('<')
                    .chain(w.chars())
                    .chain(std::iter::once('>'))
                    .collect();
                let grams: Vec<String> = (c.char_ngram_min..=c.char_ngram_max)
                    .flat_map(|len| {
                        chars
                            .windows(len)
                            .map(|g| g.iter().collect::<String>())
                            .collect::<Vec<_>>()
                    })
                    .collect();
                if grams.is_empty() {
                    continue;
                }
                let weight = c.char_weight / (grams.len() as f32).sqrt();
                for g in &grams {
                    add(b'c', &[g], weight);
                }
            }
        }
        let norm = acc.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm == 0.0 {
            // Only possible when every weight is zero: fall back to the empty-text feature.
            add_projection(&mut acc, fnv1a(b'b', &["<s>", "</s>"]) ^ c.seed, 1.0);
            let norm = acc.iter().map(|x| x * x).sum::<f64>().sqrt();
            return acc.iter().map(|x| (x / norm) as f32).collect();
        }
        acc.iter().map(|x| (x / norm) as f32).collect()
    }
}

impl Default for HashEncoder {
    fn default() -> Self {
        Self::with_config(HashEncoderConfig::default())
    }
}

impl TextEncoder for HashEncoder {
    fn name(&self) -> &str {
        &self.name
    }

    fn dim(&self) -> usize {
        self.config.dim
    }

    fn fingerprint(&self) -> String {
        self.fingerprint.clone()
    }

    fn worth_caching(&self) -> bool {
        false
    }

    fn encode_batch(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, TextError> {
        Ok(texts.iter().map(|t| self.embed(t)).collect())
    }
}

/// Lower-cased words: maximal runs of alphanumeric characters.
pub(crate) fn tokenize(text: &str) -> Vec<String> {
    let lower = text.to_lowercase();
    lower
        .split(|ch: char| !ch.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect()
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// 64-bit FNV-1a over `kind 0x1f tok0 (0x1f tok_i)*`.
pub(crate) fn fnv1a(kind: u8, tokens: &[&str]) -> u64 {
    let mut h = FNV_OFFSET;
    let mut eat = |b: u8| {
        h ^= b as u64;
        h = h.wrapping_mul(FNV_PRIME);
    };
    eat(kind);
    for t in tokens {
        eat(0x1f);
        for &b in t.as_bytes() {
            eat(b);
        }
    }
    h
}

/// SplitMix64 (Steele, Lea, Flood 2014), as in `java.util.SplittableRandom`.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn add_projection(acc: &mut [f64], seed: u64, weight: f64) {
    let mut state = seed;
    for chunk in acc.chunks_mut(64) {
        let bits = splitmix64(&mut state);
        for (j, a) in chunk.iter_mut().enumerate() {
            if (bits >> j) & 1 == 1 {
                *a += weight;
            } else {
                *a -= weight;
            }
        }
    }
}

fn fingerprint_of(c: &HashEncoderConfig) -> String {
    let desc = format!(
        "lcsd builtin-hash v1\ndim={}\nseed={:#018x}\nunigram_weight={:?}\nbigram_weight={:?}\n\
         position_weight={:?}\nposition_buckets={}\nchar_weight={:?}\nchar_ngram={}..={}\n\
         hash=fnv1a64 projection=splitmix64-signs tokens=lowercase-alphanumeric-runs\n",
        c.dim,
        c.seed,
        c.unigram_weight,
        c.bigram_weight,
        c.position_weight,
        c.position_buckets,
        c.char_weight,
        c.char_ngram_min,
        c.char_ngram_max
    );
    hex(&Sha256::digest(desc.as_bytes()))
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}
