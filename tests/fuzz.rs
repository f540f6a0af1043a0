//! Fuzzing (issue 10): one target per parser of outside input, driven by a small mutational
//! fuzzer that runs on the stable toolchain (no cargo-fuzz/libFuzzer here).
//!
//! Each target is a `fn target_NAME(&mut state, bytes) -> Result<signature, error>` that must never
//! panic and never abort on allocation; errors are fine. The engine ([`fuzz`]) replays the
//! target's corpus (`tests/fuzz-corpus/NAME/`), then mutates it: bit flips, byte insertion and
//! deletion, chunk duplication, splicing two inputs, truncation, interesting bytes and integers,
//! huge numbers in text (`1e308`, `99999999999`, `18446744073709551616`), deep nesting
//! (`[[[[...`) and tokens of the format, with some inputs drawn from proptest strategies instead
//! (commands from the real grammar, TOML from the real keys with wild values). Distinct error
//! messages (numbers and quoted text blanked) are the coverage proxy: an input that gives one not
//! seen before joins the pool that later mutations start from.
//!
//! Environment:
//! - `LCSD_FUZZ_SECONDS` (default 0): seconds per target. 0 replays the corpus and runs a few
//!   hundred deterministic mutations per target (CI); more fuzzes that long and saves what it
//!   finds under `TARGET_DIR/fuzz-found/NAME/` (`crash-*`, and `new-*` for inputs that reached a
//!   new error message, each with a `.txt` saying what it gave).
//! - `LCSD_FUZZ_MERGE=1`: replay those `new-*` inputs, smallest first, and copy each that reaches
//!   an outcome the committed corpus does not into `tests/fuzz-corpus/NAME/found-*` (at most 30
//!   per target, those that got past parsing first); nothing is mutated.
//! - `LCSD_FUZZ_SEED` (default 0): the seed of every random choice.
//! - `LCSD_FUZZ_MEM_MB` (default 8192, 0 = none): the address-space limit the test process sets
//!   on itself (and so on the `lcsd serve` it starts), so that a huge allocation aborts with
//!   "memory allocation of N bytes failed" instead of swapping; run long sessions under a cap
//!   too, e.g. `prlimit --as=4000000000 cargo test --test fuzz`. While fuzzing long, the input
//!   being run is written to `fuzz-found/NAME/last-input` first, so an abort leaves it behind.
//!
//! Run one target for 3 minutes:
//! `LCSD_FUZZ_SECONDS=180 cargo test --test fuzz snapshot -- --nocapture --test-threads 1`.

use std::collections::{BTreeSet, HashMap};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Shutdown, TcpStream};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Proc, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, Once};
use std::time::{Duration, Instant};

use lcsd::checkpoint::Checkpoint;
use lcsd::data::{Dataset, Manifest, SeedSet, TensorSpec};
use lcsd::env::babyai::replay::{check_record, BotSource, RecordedActions};
use lcsd::env::babyai::snapshot::read_records;
use lcsd::model::{Method, Model};
use lcsd::session::{self, Command, SamplerChoice, Session};
use lcsd::train::{CheckpointMeta, TrainConfig};

// ---------------------------------------------------------------------------------------------
// The engine
// ---------------------------------------------------------------------------------------------

/// splitmix64: small, fast, and the same sequence everywhere for a given seed.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9e37_79b9_7f4a_7c15)
    }
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    /// True with probability `k / n`.
    fn chance(&mut self, k: usize, n: usize) -> bool {
        self.below(n) < k
    }
    fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[self.below(xs.len())]
    }
}

fn env_u64(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Ok(v) => v
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("{name}={v:?} is not a whole number")),
        Err(_) => default,
    }
}

fn fuzz_seconds() -> u64 {
    env_u64("LCSD_FUZZ_SECONDS", 0)
}

fn fuzz_seed() -> u64 {
    env_u64("LCSD_FUZZ_SEED", 0)
}

fn corpus_dir(target: &str) -> PathBuf {
    repo_root().join("tests/fuzz-corpus").join(target)
}

/// Where a long run saves what it finds: `TARGET_DIR/fuzz-found/NAME/`.
fn found_dir(target: &str) -> PathBuf {
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent().unwrap_or(tmp).join("fuzz-found").join(target)
}

/// The committed corpus of a target, sorted by file name (files directly in the folder).
fn corpus(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = corpus_dir(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            (name, std::fs::read(e.path()).unwrap())
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "{}: no corpus", dir.display());
    out
}

/// Sets the address-space limit once per process (see the module doc).
fn cap_memory() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let mb = env_u64("LCSD_FUZZ_MEM_MB", 8192);
        if mb == 0 {
            return;
        }
        let bytes = mb.saturating_mul(1 << 20) as libc::rlim_t;
        let mut cur = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: plain libc calls on a valid struct.
        unsafe {
            if libc::getrlimit(libc::RLIMIT_AS, &mut cur) == 0 && cur.rlim_cur > bytes {
                let new = libc::rlimit {
                    rlim_cur: bytes,
                    rlim_max: cur.rlim_max,
                };
                libc::setrlimit(libc::RLIMIT_AS, &new);
            }
        }
    });
}

/// One panic seen by the hook while a fuzz target ran.
struct PanicSeen {
    message: String,
    location: String,
    backtrace: Option<String>,
}

/// Fuzz sessions running now: while non-zero, the panic hook records panics instead of printing.
static FUZZING: AtomicUsize = AtomicUsize::new(0);
static PANICS: Mutex<Vec<PanicSeen>> = Mutex::new(Vec::new());

fn install_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        let seen_locations: Mutex<BTreeSet<String>> = Mutex::new(BTreeSet::new());
        std::panic::set_hook(Box::new(move |info| {
            if FUZZING.load(Ordering::SeqCst) == 0 {
                return default(info);
            }
            let message = panic_text(info.payload());
            let location = info
                .location()
                .map(|l| format!("{}:{}:{}", l.file(), l.line(), l.column()))
                .unwrap_or_else(|| "unknown location".into());
            // A backtrace the first time a location panics (symbolising is slow).
            let first = seen_locations
                .lock()
                .map(|mut s| s.insert(location.clone()))
                .unwrap_or(false);
            let backtrace =
                first.then(|| short_backtrace(&std::backtrace::Backtrace::force_capture()));
            if let Ok(mut p) = PANICS.lock() {
                if p.len() < 1000 {
                    p.push(PanicSeen {
                        message,
                        location,
                        backtrace,
                    });
                }
            }
        }));
    });
}

fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(a panic with a non-string payload)".into()
    }
}

/// The frames of our code in a backtrace (at most 14 lines).
fn short_backtrace(bt: &std::backtrace::Backtrace) -> String {
    let text = bt.to_string();
    let lines: Vec<&str> = text.lines().collect();
    let mut out = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        let ours = l.contains("lcsd::") || l.contains("fuzz::");
        if ours && !l.contains("fuzz::exec") && !l.contains("panic") {
            out.push(l.trim().to_string());
            if let Some(at) = lines
                .get(i + 1)
                .filter(|n| n.trim_start().starts_with("at "))
            {
                out.push(format!("    {}", at.trim()));
            }
        }
        if out.len() >= 14 {
            break;
        }
    }
    out.join("\n")
}

/// Identifiers of the crate's source (`src/`, `ui/`): a name in backticks stays in a feature
/// only if it is one of them (a field the code knows, not one the input made up).
fn src_words() -> &'static std::collections::HashSet<String> {
    static WORDS: std::sync::OnceLock<std::collections::HashSet<String>> =
        std::sync::OnceLock::new();
    WORDS.get_or_init(|| {
        fn walk(dir: &Path, out: &mut std::collections::HashSet<String>) {
            for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                let p = e.path();
                if p.is_dir() {
                    walk(&p, out);
                } else if p.extension().is_some_and(|x| x == "rs") {
                    let text = std::fs::read_to_string(&p).unwrap_or_default();
                    for w in text.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')) {
                        if !w.is_empty() && w.len() <= 32 {
                            out.insert(w.to_string());
                        }
                    }
                }
            }
        }
        let mut out = std::collections::HashSet::new();
        walk(&repo("src"), &mut out);
        walk(&repo("ui"), &mut out);
        out
    })
}

/// What stays of a message when what varies between inputs that reach the same check is
/// dropped: quoted text (`"..."`, `'...'`), words of the input that the code does not use itself
/// (typed text echoed back), one-letter words and punctuation; numbers become `N`, names in backticks stay
/// (`num_codes`); at most 24 words. What is left is a coverage feature.
fn normalize(msg: &str, tmp: &str, input: &[u8]) -> String {
    let msg = if tmp.is_empty() {
        msg.to_string()
    } else {
        msg.replace(tmp, "TMP")
    };
    let in_input = |w: &str| {
        let w = w.as_bytes();
        input.len() >= w.len() && input.windows(w.len()).any(|x| x == w)
    };
    let mut words: Vec<String> = Vec::new();
    let push = |w: String, words: &mut Vec<String>| {
        if words.last() != Some(&w) && words.len() < 24 {
            words.push(w);
        }
    };
    let mut chars = msg.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '0'..='9' => {
                while chars
                    .peek()
                    .is_some_and(|d| d.is_ascii_digit() || *d == '.')
                {
                    chars.next();
                }
                push("N".into(), &mut words);
            }
            '"' | '`' | '\'' => {
                let mut inner = String::new();
                while let Some(d) = chars.next() {
                    match d {
                        '\\' if c == '"' => {
                            chars.next();
                        }
                        d if d == c => break,
                        d => inner.push(d),
                    }
                }
                let name = c == '`'
                    && (1..=32).contains(&inner.len())
                    && inner.split(['.', '[', ']']).all(|w| {
                        w.is_empty()
                            || w.bytes().all(|b| b.is_ascii_digit())
                            || src_words().contains(w)
                    });
                push(
                    if name {
                        format!("`{inner}`")
                    } else {
                        "…".into()
                    },
                    &mut words,
                );
            }
            c if c.is_ascii_alphabetic() => {
                let mut w = c.to_string();
                while let Some(&d) = chars
                    .peek()
                    .filter(|d| d.is_ascii_alphanumeric() || **d == '_' || **d == '-')
                {
                    w.push(d);
                    chars.next();
                }
                // A word the input made up goes; the code's own words stay even when typed.
                let typed = in_input(&w) && !src_words().contains(&w);
                if w.len() >= 2 && w.len() <= 20 && !typed {
                    let mut squashed = String::new();
                    for d in w.chars() {
                        if !d.is_ascii_digit() {
                            squashed.push(d);
                        } else if !squashed.ends_with('N') {
                            squashed.push('N');
                        }
                    }
                    push(squashed, &mut words);
                }
            }
            _ => {}
        }
    }
    words.join(" ")
}

/// What a target's run gave: `Ok` with a short description of what passed, or the error. Both
/// may hold several `\n`-separated features (an error is one); in an `Ok`, a feature starting with `! ` is an
/// error met on the way (a later stage refused what an earlier one accepted).
type Verdict = Result<String, String>;

/// A target function with its state.
type TargetFn = Box<dyn FnMut(&[u8]) -> Verdict>;

/// A structured input generator (a proptest strategy drawn with the engine's RNG).
type Generator = Box<dyn FnMut(&mut Rng) -> Vec<u8>>;

/// How inputs are made for one target.
struct Spec {
    name: &'static str,
    /// Tokens of the format (the corpus's words are added).
    dict: &'static [&'static str],
    /// Inputs longer than this are cut.
    max_len: usize,
    /// Mutated inputs run when `LCSD_FUZZ_SECONDS` is 0.
    quick_runs: usize,
    /// The safetensors file layout: mutate the JSON header and fix its length prefix.
    safetensors: bool,
    /// JSON (or JSON Lines) text: half the mutations edit the parsed document instead of bytes.
    json: bool,
    /// Inputs from a structured generator (a proptest strategy), used for a share of the runs.
    generator: Option<Generator>,
    /// Extra seeds made from code (default configurations and the like).
    seeds: Vec<(String, Vec<u8>)>,
}

impl Spec {
    fn new(name: &'static str, dict: &'static [&'static str]) -> Spec {
        Spec {
            name,
            dict,
            max_len: 256 * 1024,
            quick_runs: 300,
            safetensors: false,
            json: false,
            generator: None,
            seeds: Vec::new(),
        }
    }
}

const NUMBERS: &[&str] = &[
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "7",
    "255",
    "256",
    "65535",
    "65536",
    "65537",
    "2147483647",
    "2147483648",
    "4294967295",
    "4294967296",
    "99999999999",
    "9223372036854775807",
    "9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "-9223372036854775809",
    "1e8",
    "1e9",
    "1e15",
    "1e308",
    "-1e308",
    "1e309",
    "1e-308",
    "5e-324",
    "0.0",
    "-0.0",
    "0.5",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "Infinity",
    "1.7976931348623157e308",
    "00000000000000000000000000000001",
];

const INTERESTING_U64: &[u64] = &[
    0,
    1,
    7,
    8,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    u64::MAX - 7,
    100_000_000,
];

/// Words of the corpus: runs of `[A-Za-z0-9_.-]` of 2 to 32 characters, most frequent first.
fn corpus_words(inputs: &[(String, Vec<u8>)]) -> Vec<Vec<u8>> {
    let mut counts: HashMap<Vec<u8>, usize> = HashMap::new();
    for (_, bytes) in inputs {
        for w in bytes.split(|b| !(b.is_ascii_alphanumeric() || b"_.-".contains(b))) {
            if (2..=32).contains(&w.len()) {
                *counts.entry(w.to_vec()).or_default() += 1;
            }
        }
    }
    let mut v: Vec<(Vec<u8>, usize)> = counts.into_iter().collect();
    v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    v.into_iter().take(400).map(|(w, _)| w).collect()
}

/// `[u64 length][JSON header][data]` split, if `bytes` has that shape.
fn split_safetensors(bytes: &[u8]) -> Option<(&[u8], &[u8])> {
    let n = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?);
    let end = 8usize.checked_add(usize::try_from(n).ok()?)?;
    Some((bytes.get(8..end)?, &bytes[end..]))
}

fn join_safetensors(header: &[u8], data: &[u8]) -> Vec<u8> {
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header);
    out.extend_from_slice(data);
    out
}

struct Mutator {
    dict: Vec<Vec<u8>>,
    max_len: usize,
}

impl Mutator {
    fn token(&self, rng: &mut Rng) -> Vec<u8> {
        if rng.chance(1, 3) {
            rng.pick(NUMBERS).as_bytes().to_vec()
        } else {
            rng.pick(&self.dict).clone()
        }
    }

    /// [`Mutator::mutate`], or for JSON text half the time [`Mutator::mutate_json`].
    fn mutate_doc(&self, rng: &mut Rng, input: &[u8], other: &[u8], json: bool) -> Vec<u8> {
        if json && rng.chance(1, 2) {
            if let Some(v) = self.mutate_json(rng, input, other) {
                return v;
            }
        }
        self.mutate(rng, input, other)
    }

    /// Edits the parsed JSON document (or one line of JSON Lines): 1 to 4 nodes replaced by wild
    /// values or by nodes of `other`, keys removed, array elements repeated. `None` when no
    /// line parses.
    fn mutate_json(&self, rng: &mut Rng, input: &[u8], other: &[u8]) -> Option<Vec<u8>> {
        let text = std::str::from_utf8(input).ok()?;
        let lines: Vec<&str> = text.split('\n').collect();
        let (k, mut doc) = if let Ok(v) = serde_json::from_str::<serde_json::Value>(text) {
            (None, v)
        } else {
            let candidates: Vec<usize> = (0..lines.len())
                .filter(|&i| !lines[i].trim().is_empty())
                .collect();
            if candidates.is_empty() {
                return None;
            }
            let i = *rng.pick(&candidates);
            (Some(i), serde_json::from_str(lines[i]).ok()?)
        };
        let donor: Option<serde_json::Value> = std::str::from_utf8(other).ok().and_then(|t| {
            t.lines()
                .find_map(|l| serde_json::from_str(l).ok())
                .or_else(|| serde_json::from_str(t).ok())
        });
        for _ in 0..1 + rng.below(4) {
            self.json_edit(rng, &mut doc, donor.as_ref());
        }
        let out = serde_json::to_string(&doc).ok()?;
        Some(match k {
            None => out.into_bytes(),
            Some(i) => {
                let mut lines: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
                lines[i] = out;
                lines.join("\n").into_bytes()
            }
        })
    }

    fn json_edit(
        &self,
        rng: &mut Rng,
        doc: &mut serde_json::Value,
        donor: Option<&serde_json::Value>,
    ) {
        use serde_json::Value;
        fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
            if out.len() > 20_000 {
                return;
            }
            match v {
                Value::Object(m) => {
                    for (k, x) in m {
                        pointers(
                            x,
                            format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")),
                            out,
                        );
                    }
                }
                Value::Array(a) => {
                    for (i, x) in a.iter().enumerate() {
                        pointers(x, format!("{at}/{i}"), out);
                    }
                }
                _ => {}
            }
            out.push(at);
        }
        let mut ps = Vec::new();
        pointers(doc, String::new(), &mut ps);
        let p = rng.pick(&ps).clone();
        let wild = |rng: &mut Rng| -> Value {
            match rng.below(12) {
                0 => Value::Null,
                1 => Value::Bool(rng.chance(1, 2)),
                2 => serde_json::json!(*rng.pick(INTERESTING_U64)),
                3 => serde_json::json!(*rng.pick(&[-1i64, i64::MIN, -2_147_483_649, -7])),
                4 => serde_json::json!(
                    *rng.pick(&[1e308, -1e308, 1e-308, 0.5, -0.0, 1e15, 2.5e9, 1e19])
                ),
                5 => Value::String(String::from_utf8_lossy(&self.token(rng)).into_owned()),
                6 => Value::String("x".repeat(*rng.pick(&[0usize, 1, 200, 70_000]))),
                7 => Value::Array(Vec::new()),
                8 => Value::Object(Default::default()),
                9 => {
                    let mut v = Value::from(0);
                    for _ in 0..*rng.pick(&[10usize, 126, 127, 128, 129, 300]) {
                        v = Value::Array(vec![v]);
                    }
                    v
                }
                10 => Value::Array(vec![
                    Value::from(*rng.pick(&[0u64, 1, 255, 7]));
                    *rng.pick(&[3usize, 7, 8, 147, 10_000])
                ]),
                _ => serde_json::json!(rng.below(10)),
            }
        };
        match rng.below(6) {
            // A node replaced by a node of the other document (or of this one).
            0 => {
                let source = donor.unwrap_or(doc);
                let mut qs = Vec::new();
                pointers(source, String::new(), &mut qs);
                let q = rng.pick(&qs);
                if let Some(x) = source.pointer(q).cloned() {
                    if let Some(slot) = doc.pointer_mut(&p) {
                        *slot = x;
                    }
                }
            }
            // A key removed, or an element of an array.
            1 => {
                if let Some((parent, last)) = p.rsplit_once('/') {
                    let last = last.replace("~1", "/").replace("~0", "~");
                    match doc.pointer_mut(parent) {
                        Some(Value::Object(m)) => {
                            m.remove(&last);
                        }
                        Some(Value::Array(a)) => {
                            if let Ok(i) = last.parse::<usize>() {
                                if i < a.len() {
                                    a.remove(i);
                                }
                            }
                        }
                        _ => {}
                    }
                }
            }
            // An array element repeated.
            2 => {
                if let Some(Value::Array(a)) = doc.pointer_mut(&p) {
                    if !a.is_empty() {
                        let x = a[rng.below(a.len())].clone();
                        let n = *rng.pick(&[1usize, 2, 50, 1000]);
                        for _ in 0..n {
                            a.push(x.clone());
                        }
                    }
                }
            }
            // A new key with a wild value.
            3 => {
                let v = wild(rng);
                let key = String::from_utf8_lossy(&self.token(rng)).into_owned();
                if let Some(Value::Object(m)) = doc.pointer_mut(&p) {
                    m.insert(key, v);
                }
            }
            // A node replaced by a wild value.
            _ => {
                let v = wild(rng);
                if let Some(slot) = doc.pointer_mut(&p) {
                    *slot = v;
                }
            }
        }
    }

    /// 1 to 8 stacked mutations of `input` (`other` is a second pool input to splice with).
    fn mutate(&self, rng: &mut Rng, input: &[u8], other: &[u8]) -> Vec<u8> {
        let mut v = input.to_vec();
        let most = if rng.chance(1, 4) { 8 } else { 3 };
        let n = 1 + rng.below(most);
        for _ in 0..n {
            self.mutate_once(rng, &mut v, other);
        }
        v.truncate(self.max_len);
        v
    }

    fn mutate_once(&self, rng: &mut Rng, v: &mut Vec<u8>, other: &[u8]) {
        let len = v.len();
        let pos = |rng: &mut Rng| rng.below(len + 1);
        match rng.below(16) {
            // Flip a bit.
            0 if len > 0 => {
                let i = rng.below(len);
                v[i] ^= 1 << rng.below(8);
            }
            // An interesting byte.
            1 if len > 0 => {
                let i = rng.below(len);
                v[i] = *rng.pick(b"\0\xff\x7f\x80 \"'{}[]\n\r\t\\,:=#0-.");
            }
            // Small arithmetic on a byte.
            2 if len > 0 => {
                let i = rng.below(len);
                let d = 1 + rng.below(35) as u8;
                v[i] = if rng.chance(1, 2) {
                    v[i].wrapping_add(d)
                } else {
                    v[i].wrapping_sub(d)
                };
            }
            // Insert random bytes.
            3 => {
                let at = pos(rng);
                let k = 1 + rng.below(8);
                let bytes: Vec<u8> = (0..k).map(|_| rng.next() as u8).collect();
                v.splice(at..at, bytes);
            }
            // Delete a range.
            4 if len > 0 => {
                let at = rng.below(len);
                let most = if rng.chance(1, 4) { 4096 } else { 32 };
                let k = 1 + rng.below((len - at).min(most));
                v.drain(at..at + k);
            }
            // Duplicate a chunk, sometimes many times.
            5 if len > 0 => {
                let at = rng.below(len);
                let k = 1 + rng.below((len - at).min(256));
                let chunk = v[at..at + k].to_vec();
                let times = if rng.chance(1, 8) {
                    1 + rng.below(1000)
                } else {
                    1
                };
                let to = pos(rng);
                let mut rep = Vec::with_capacity(chunk.len() * times);
                for _ in 0..times {
                    rep.extend_from_slice(&chunk);
                }
                v.splice(to..to, rep);
            }
            // Splice with another input.
            6 if !other.is_empty() => {
                let a = pos(rng);
                let b = rng.below(other.len());
                v.truncate(a);
                v.extend_from_slice(&other[b..]);
            }
            // Truncate.
            7 if len > 0 => v.truncate(rng.below(len)),
            // A token of the format or an interesting number, inserted or overwriting.
            8 | 9 => {
                let t = self.token(rng);
                let at = pos(rng);
                if rng.chance(1, 2) {
                    v.splice(at..at, t);
                } else {
                    let end = (at + t.len()).min(len);
                    v.splice(at..end, t);
                }
            }
            // Replace a number of the text by an interesting one.
            10 => {
                let starts: Vec<usize> = (0..len)
                    .filter(|&i| v[i].is_ascii_digit() && (i == 0 || !v[i - 1].is_ascii_digit()))
                    .collect();
                if starts.is_empty() {
                    return;
                }
                let s = *rng.pick(&starts);
                let mut e = s;
                while e < len && (v[e].is_ascii_digit() || v[e] == b'.') {
                    e += 1;
                }
                let n = rng.pick(NUMBERS).as_bytes().to_vec();
                v.splice(s..e, n);
            }
            // Replace a quoted string's content.
            11 => {
                let quotes: Vec<usize> = (0..len).filter(|&i| v[i] == b'"').collect();
                if quotes.len() < 2 {
                    return;
                }
                let k = rng.below(quotes.len() - 1);
                let (s, e) = (quotes[k] + 1, quotes[k + 1]);
                let t = match rng.below(4) {
                    0 => Vec::new(),
                    1 => vec![b'x'; 1 + rng.below(100_000)],
                    2 => b"\\u0000\\ud800\\\"".to_vec(),
                    _ => self.token(rng),
                };
                v.splice(s..e, t);
            }
            // Deep nesting.
            12 => {
                let depth = *rng.pick(&[64usize, 129, 200, 1000, 20_000]);
                let units: [&[u8]; 5] = [b"[", b"{\"a\":", b"a=[", b"[[", b"{"];
                let unit = *rng.pick(&units);
                let at = pos(rng);
                let mut rep = Vec::with_capacity(unit.len() * depth);
                for _ in 0..depth {
                    rep.extend_from_slice(unit);
                }
                v.splice(at..at, rep);
            }
            // An interesting integer in binary (1, 2, 4 or 8 bytes, little-endian).
            13 if len > 0 => {
                let x = *rng.pick(INTERESTING_U64);
                let w = *rng.pick(&[1usize, 2, 4, 8]);
                let at = if w == 8 && rng.chance(1, 3) {
                    0
                } else {
                    rng.below(len)
                };
                let bytes = x.to_le_bytes();
                for (k, b) in bytes.iter().take(w).enumerate() {
                    if let Some(slot) = v.get_mut(at + k) {
                        *slot = *b;
                    }
                }
            }
            // Swap two chunks.
            14 if len > 2 => {
                let a = rng.below(len / 2);
                let b = len / 2 + rng.below(len - len / 2);
                let k = 1 + rng.below((len / 2 - a).min(b.saturating_sub(len / 2) + 1).min(64));
                if b + k <= len && a + k <= b {
                    let (x, y) = v.split_at_mut(b);
                    x[a..a + k].swap_with_slice(&mut y[..k]);
                }
            }
            // A long line of one byte (a line-length or size limit).
            15 => {
                let at = pos(rng);
                let k = *rng.pick(&[4096usize, 65_537, 200_000]);
                v.splice(at..at, std::iter::repeat_n(*rng.pick(b"a \"0[\n"), k));
            }
            _ => {}
        }
    }
}

/// A crash: the input and what the panic said.
struct Crash {
    input: Vec<u8>,
    origin: String,
    message: String,
    location: String,
    backtrace: String,
    saved: Option<PathBuf>,
}

fn hex16(bytes: &[u8]) -> String {
    use sha2::Digest;
    let h = sha2::Sha256::digest(bytes);
    h.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

fn preview(bytes: &[u8]) -> String {
    let s = String::from_utf8_lossy(&bytes[..bytes.len().min(600)]);
    let mut t: String = s.escape_debug().collect();
    if bytes.len() > 600 {
        t.push_str(&format!("… ({} bytes)", bytes.len()));
    }
    t
}

/// Runs a target on one input, catching panics.
fn exec(target: &mut dyn FnMut(&[u8]) -> Verdict, input: &[u8]) -> Result<Verdict, PanicSeen> {
    if let Ok(mut p) = PANICS.lock() {
        p.clear();
    }
    match catch_unwind(AssertUnwindSafe(|| target(input))) {
        Ok(v) => Ok(v),
        Err(payload) => {
            let message = panic_text(payload.as_ref());
            let seen = PANICS.lock().ok().and_then(|mut p| {
                let i = p
                    .iter()
                    .position(|s| s.message == message)
                    .or(p.len().checked_sub(1))?;
                Some(p.swap_remove(i))
            });
            Err(seen.unwrap_or(PanicSeen {
                message,
                location: "unknown location".into(),
                backtrace: None,
            }))
        }
    }
}

/// Replays the corpus of `spec`, then mutates it (see the module doc); fails the test on any
/// crash, listing each with its input.
fn fuzz(mut spec: Spec, tmp: &str, target: &mut dyn FnMut(&[u8]) -> Verdict) {
    cap_memory();
    install_hook();
    let seconds = fuzz_seconds();
    let long = seconds > 0;
    let mut inputs = corpus(spec.name);
    inputs.append(&mut spec.seeds);
    let mut dict: Vec<Vec<u8>> = spec.dict.iter().map(|t| t.as_bytes().to_vec()).collect();
    dict.extend(corpus_words(&inputs));
    let mutator = Mutator {
        dict,
        max_len: spec.max_len,
    };
    let found = found_dir(spec.name);
    if long {
        std::fs::create_dir_all(&found).unwrap();
    }
    let mut rng =
        Rng::new(fuzz_seed() ^ u64::from_str_radix(&hex16(spec.name.as_bytes()), 16).unwrap());

    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut crashes: Vec<Crash> = Vec::new();
    let mut crash_keys: BTreeSet<String> = BTreeSet::new();
    let mut pool: Vec<Vec<u8>> = Vec::new();
    let (mut execs, mut new_inputs, mut generated) = (0u64, 0usize, 0u64);
    let mut slowest = (Duration::ZERO, Vec::new());
    let start = Instant::now();
    let deadline = start + Duration::from_secs(seconds);

    FUZZING.fetch_add(1, Ordering::SeqCst);
    let mut run = |input: Vec<u8>,
                   origin: String,
                   pool: &mut Vec<Vec<u8>>,
                   seen: &mut HashMap<String, usize>,
                   crashes: &mut Vec<Crash>| {
        if long {
            let _ = std::fs::write(found.join("last-input"), &input);
        }
        let t0 = Instant::now();
        let r = exec(target, &input);
        let dt = t0.elapsed();
        execs += 1;
        if dt > slowest.0 {
            slowest = (dt, input.clone());
        }
        match r {
            Ok(verdict) => {
                let (kind, text) = match &verdict {
                    Ok(s) => ("ok", s),
                    Err(e) => ("err", e),
                };
                let mut new = false;
                // An error is one feature; a success may list several.
                let features: Vec<&str> = match &verdict {
                    Ok(s) => s.lines().collect(),
                    Err(e) => vec![e.as_str()],
                };
                for feature in features {
                    let key = match feature.strip_prefix("! ") {
                        Some(rest) => format!("{kind}: ! {}", normalize(rest, tmp, &input)),
                        None => format!("{kind}: {}", normalize(feature, tmp, &input)),
                    };
                    let n = seen.entry(key).or_default();
                    new |= *n == 0;
                    *n += 1;
                }
                let from_corpus = origin.starts_with("corpus");
                if new && !from_corpus && new_inputs < 300 {
                    new_inputs += 1;
                    if long {
                        let name = format!("new-{}", hex16(&input));
                        let _ = std::fs::write(found.join(format!("{name}.bin")), &input);
                        let _ = std::fs::write(
                            found.join(format!("{name}.txt")),
                            format!("{kind}: {text}\n"),
                        );
                    }
                }
                if new || from_corpus {
                    pool.push(input);
                }
            }
            Err(p) => {
                let key = format!("{} {}", p.location, normalize(&p.message, tmp, &input));
                if crash_keys.insert(key) {
                    let name = format!("crash-{}.bin", hex16(&input));
                    let saved = std::fs::create_dir_all(&found)
                        .and_then(|_| std::fs::write(found.join(&name), &input))
                        .ok()
                        .map(|_| found.join(&name));
                    crashes.push(Crash {
                        input,
                        origin,
                        message: p.message,
                        location: p.location,
                        backtrace: p.backtrace.unwrap_or_default(),
                        saved,
                    });
                }
            }
        }
    };

    for (name, input) in &inputs {
        run(
            input.clone(),
            format!("corpus {name}"),
            &mut pool,
            &mut seen,
            &mut crashes,
        );
    }
    if pool.is_empty() {
        pool.extend(inputs.iter().map(|(_, b)| b.clone()));
    }
    // LCSD_FUZZ_MERGE: what a long run found (`fuzz-found/NAME/new-*.bin`), smallest first, joins
    // the committed corpus when it reaches an outcome the corpus does not (at most 30 inputs of
    // at most 32 KiB per target; those that got past parsing first); nothing is mutated.
    let merge = std::env::var_os("LCSD_FUZZ_MERGE").is_some();
    if merge {
        let mut candidates: Vec<(bool, u64, PathBuf)> = std::fs::read_dir(&found)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                let n = p.file_name().unwrap_or_default().to_string_lossy();
                n.starts_with("new-") && n.ends_with(".bin")
            })
            .map(|p| {
                // Inputs that got past parsing (their `.txt` starts with "ok") first.
                let note = std::fs::read_to_string(p.with_extension("txt")).unwrap_or_default();
                let shallow = !note.starts_with("ok");
                (shallow, p.metadata().map_or(u64::MAX, |m| m.len()), p)
            })
            .collect();
        candidates.sort();
        let mut added = 0;
        for (_, len, path) in candidates {
            if len > 32 * 1024 || added >= 30 {
                continue;
            }
            let input = std::fs::read(&path).unwrap();
            let before = seen.len();
            run(
                input.clone(),
                format!("merge {}", path.display()),
                &mut pool,
                &mut seen,
                &mut crashes,
            );
            if seen.len() > before {
                let ext = match spec.name {
                    "snapshot" if input.starts_with(&[0x1f, 0x8b]) => "jsonl.gz",
                    "snapshot" => "jsonl",
                    "manifest" | "checkpoint" => "json",
                    "safetensors" => "safetensors",
                    "toml" => "toml",
                    _ => "txt",
                };
                let to = corpus_dir(spec.name).join(format!("found-{}.{ext}", hex16(&input)));
                std::fs::write(&to, &input).unwrap();
                added += 1;
            }
        }
        println!(
            "fuzz {}: merged {added} inputs into {}",
            spec.name,
            corpus_dir(spec.name).display()
        );
    }
    let mut i = 0usize;
    while if merge {
        false
    } else if long {
        Instant::now() < deadline
    } else {
        i < spec.quick_runs
    } {
        i += 1;
        let (child, origin) = match &mut spec.generator {
            Some(g) if rng.chance(1, 3) => {
                generated += 1;
                let mut v = g(&mut rng);
                if rng.chance(1, 3) {
                    v = mutator.mutate(&mut rng, &v, &[]);
                }
                (v, format!("generated #{i}"))
            }
            _ => {
                let parent = rng.below(pool.len());
                let other = rng.below(pool.len());
                let json = spec.json;
                let child = if spec.safetensors && rng.chance(2, 3) {
                    match split_safetensors(&pool[parent]) {
                        Some((h, d)) => {
                            let other_h = split_safetensors(&pool[other]).map_or(&[][..], |x| x.0);
                            join_safetensors(&mutator.mutate_doc(&mut rng, h, other_h, true), d)
                        }
                        None => mutator.mutate(&mut rng, &pool[parent], &pool[other]),
                    }
                } else {
                    mutator.mutate_doc(&mut rng, &pool[parent], &pool[other], json)
                };
                (child, format!("mutation #{i}"))
            }
        };
        run(child, origin, &mut pool, &mut seen, &mut crashes);
    }
    FUZZING.fetch_sub(1, Ordering::SeqCst);

    let secs = start.elapsed().as_secs_f64();
    let errors = seen
        .keys()
        .filter(|k| k.starts_with("err") || k.starts_with("ok: ! "))
        .count();
    println!(
        "fuzz {}: {execs} executions in {secs:.1} s ({:.0}/s; {} corpus inputs, {generated} generated), \
         {} distinct outcomes ({errors} distinct error messages), {new_inputs} new inputs kept, {} crashes; \
         slowest {:.3} s ({} bytes)",
        spec.name,
        execs as f64 / secs.max(1e-9),
        inputs.len(),
        seen.len(),
        crashes.len(),
        slowest.0.as_secs_f64(),
        slowest.1.len(),
    );
    if std::env::var_os("LCSD_FUZZ_VERBOSE").is_some() {
        let mut keys: Vec<(&String, &usize)> = seen.iter().collect();
        keys.sort();
        for (k, n) in keys {
            println!("  {n:>7}  {k}");
        }
    }
    if !crashes.is_empty() {
        let mut report = format!("fuzz {}: {} crash(es)\n", spec.name, crashes.len());
        for c in &crashes {
            report.push_str(&format!(
                "- {} ({}), saved as {}:\n  panicked at {}: {}\n  input: {}\n{}\n",
                c.origin,
                c.input.len(),
                c.saved
                    .as_ref()
                    .map_or("(not saved)".into(), |p| p.display().to_string()),
                c.location,
                c.message,
                preview(&c.input),
                c.backtrace
                    .lines()
                    .map(|l| format!("    {l}"))
                    .collect::<Vec<_>>()
                    .join("\n"),
            ));
        }
        panic!("{report}");
    }
}

/// A target ready to run: its temporary folder (and whatever the closure owns, such as a
/// server) and the function.
struct Harness {
    _dir: tempfile::TempDir,
    /// The temporary folder's path, blanked in messages.
    tmp: String,
    run: TargetFn,
}

impl Harness {
    fn new(dir: tempfile::TempDir, run: TargetFn) -> Harness {
        Harness {
            tmp: dir.path().to_string_lossy().into_owned(),
            _dir: dir,
            run,
        }
    }
}

/// The harness of a target by name (for [`replay_known`]).
fn harness(target: &str) -> Harness {
    let plain = |f: fn(&[u8]) -> Verdict| Harness::new(tempfile::tempdir().unwrap(), Box::new(f));
    match target {
        "snapshot" => snapshot_harness(),
        "manifest" => manifest_harness(),
        "safetensors" => safetensors_harness(),
        "checkpoint" => checkpoint_harness(),
        "toml" => plain(target_toml),
        "command" => plain(target_command),
        "script" => script_harness(),
        "http" => http_harness(),
        other => panic!("no fuzz target {other}"),
    }
}

/// Runs one input of `tests/fuzz-corpus/TARGET/known/` (inputs that still fail, kept out of
/// the corpus replay until fixed), failing with the panic if it still panics.
fn replay_known(target: &str, file: &str) {
    install_hook();
    let path = corpus_dir(target).join("known").join(file);
    let input = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut h = harness(target);
    FUZZING.fetch_add(1, Ordering::SeqCst);
    let r = exec(&mut *h.run, &input);
    FUZZING.fetch_sub(1, Ordering::SeqCst);
    if let Err(p) = r {
        panic!(
            "{}: panicked at {}: {}\n{}",
            path.display(),
            p.location,
            p.message,
            p.backtrace.unwrap_or_default()
        );
    }
}

/// The first line of an error, for a coverage feature.
fn first_line(e: impl std::fmt::Display) -> String {
    let s = e.to_string();
    s.lines().next().unwrap_or("").to_string()
}

/// The repository's root (these tests belong to the binary's package, `ui/`, one folder below).
fn repo_root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("ui/ has a parent")
}

fn repo(p: &str) -> PathBuf {
    repo_root().join(p)
}

// ---------------------------------------------------------------------------------------------
// 1. Snapshot records (src/env/babyai/snapshot.rs, replayed by src/env/babyai/replay.rs)
// ---------------------------------------------------------------------------------------------

/// The bytes as a `.jsonl` file and gzip-wrapped as a `.jsonl.gz` file: both read alike; each
/// record read is rebuilt and replayed with its own actions and with our bot (at most 3).
fn target_snapshot(dir: &Path, bytes: &[u8]) -> Verdict {
    let plain = dir.join("records.jsonl");
    std::fs::write(&plain, bytes).unwrap();
    let gz = dir.join("records.jsonl.gz");
    {
        let f = std::fs::File::create(&gz).unwrap();
        let mut e = flate2::write::GzEncoder::new(f, flate2::Compression::fast());
        e.write_all(bytes).unwrap();
        e.finish().unwrap();
    }
    let a = read_records(&plain);
    let b = read_records(&gz);
    // The same text reads the same, plain or compressed (unless it is gzip already).
    if !bytes.starts_with(&[0x1f, 0x8b]) {
        match (&a, &b) {
            (Ok(x), Ok(y)) => {
                let (x, y): (Vec<_>, Vec<_>) = (
                    x.iter().map(|r| (&r.record, r.line)).collect(),
                    y.iter().map(|r| (&r.record, r.line)).collect(),
                );
                assert!(x == y, "the plain and the gzip file read differently");
            }
            (Err(_), Err(_)) => {}
            (x, y) => panic!(
                "plain read {} but gzip read {}",
                x.as_ref()
                    .map_or_else(|e| e.to_string(), |r| format!("{} records", r.len())),
                y.as_ref()
                    .map_or_else(|e| e.to_string(), |r| format!("{} records", r.len())),
            ),
        }
    }
    let records = a.map_err(|e| first_line(&e))?;
    let mut features = vec![format!("read {} records", records.len().min(3))];
    for r in records.iter().take(3) {
        let rec = &r.record;
        features.push(match rec.build() {
            Ok(_) => "build ok".into(),
            Err(e) => format!("! build: {e}"),
        });
        for (what, res) in [
            (
                "recorded",
                check_record(rec, &mut RecordedActions::new(&rec.actions)),
            ),
            ("bot", check_record(rec, &mut BotSource::default())),
        ] {
            features.push(match res {
                Ok(ok) => format!("{what} replay ok (success {})", ok.success),
                Err(d) => format!("! {what} replay diverges at {}", d.field),
            });
        }
    }
    Ok(features.join("\n"))
}

fn snapshot_harness() -> Harness {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().to_path_buf();
    Harness::new(t, Box::new(move |b| target_snapshot(&dir, b)))
}

#[test]
fn fuzz_snapshot_records() {
    let mut h = snapshot_harness();
    let mut spec = Spec::new(
        "snapshot",
        &[
            "{\"kind\":\"and\",\"a\":",
            "\"steps\":[",
            "\"final\":",
            "\"carrying\":{\"type\":\"key\",\"color\":\"red\"}",
            "\"grid_enc\":[[[2,5,0]]]",
            "[10,0,0]",
            "[4,1,2]",
            "\n",
            "\r\n",
            "\u{feff}",
            "\u{1f}\u{8b}",
        ],
    );
    spec.quick_runs = 250;
    spec.json = true;
    fuzz(spec, &h.tmp, &mut *h.run);
}

// ---------------------------------------------------------------------------------------------
// 2. Dataset manifest and data file (src/data/manifest.rs, src/data/dataset.rs)
// ---------------------------------------------------------------------------------------------

fn seed_manifest() -> Manifest {
    let text = std::fs::read_to_string(corpus_dir("manifest").join("go3.json")).unwrap();
    Manifest::parse(&text, Path::new("go3.json")).unwrap()
}

/// Every accessor of an opened dataset, over every episode (what training and the explorer read).
fn walk(ds: &Dataset) -> String {
    let mut steps = 0usize;
    for i in 0..ds.len_episodes() {
        let ep = ds.episode(i);
        steps += ep.len();
        let _ = ds.instruction(i);
    }
    let _ = ds.get(ds.len_episodes());
    let _ = ds.episode_of_step(ds.len_steps().saturating_sub(1));
    let _ = ds.episode_of_step(ds.len_steps());
    let _ = ds.instructions();
    assert_eq!(
        steps,
        ds.len_steps(),
        "episode lengths do not add up to the steps"
    );
    format!("open ok ({} episodes)", ds.len_episodes().min(2))
}

/// `manifest.json` text: parsed, written back and parsed again; then a dataset folder of it and
/// the valid data file of the `go3` seed, opened.
fn target_manifest(dir: &Path, bytes: &[u8]) -> Verdict {
    let text = String::from_utf8_lossy(bytes);
    let m = Manifest::parse(&text, Path::new("manifest.json"));
    if let Ok(m) = &m {
        // What gen writes must read back the same.
        let back = serde_json::to_string(m).unwrap();
        let again = Manifest::parse(&back, Path::new("manifest.json"))
            .unwrap_or_else(|e| panic!("a parsed manifest does not read back: {e}"));
        assert!(again == *m, "a parsed manifest reads back differently");
    }
    std::fs::write(dir.join("manifest.json"), bytes).unwrap();
    let open = Dataset::open(dir).map(|ds| walk(&ds));
    let parse = m.map(|_| "parse ok".to_string()).map_err(first_line);
    match (parse, open) {
        (Ok(p), Ok(o)) => Ok(format!("{p}\n{o}")),
        (Err(e), _) => Err(e),
        (Ok(_), Err(e)) => Err(first_line(e)),
    }
}

fn manifest_harness() -> Harness {
    let t = tempfile::tempdir().unwrap();
    std::fs::copy(
        corpus_dir("safetensors").join("go3.safetensors"),
        t.path().join("data.safetensors"),
    )
    .unwrap();
    let dir = t.path().to_path_buf();
    Harness::new(t, Box::new(move |b| target_manifest(&dir, b)))
}

#[test]
fn fuzz_dataset_manifest() {
    let mut h = manifest_harness();
    let mut spec = Spec::new(
        "manifest",
        &[
            "\"explicit\":[",
            "\"ranges\":[[",
            "\"count\":",
            "\"extra\":",
            "\"shape\":[",
            "\"dtype\":\"BOOL\"",
        ],
    );
    spec.json = true;
    fuzz(spec, &h.tmp, &mut *h.run);
}

/// A manifest that matches `bytes` where its header can be read (so the checks after the header
/// run, and a well-formed file opens): the go3 manifest with this file's size, hash, tensor
/// specs, episode counts and seeds.
fn manifest_for(bytes: &[u8]) -> Manifest {
    let mut m = seed_manifest();
    m.data_bytes = bytes.len() as u64;
    m.data_sha256 = {
        use sha2::Digest;
        sha2::Sha256::digest(bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    let Ok(st) = safetensors::SafeTensors::deserialize(bytes) else {
        return m;
    };
    m.tensors.clear();
    for (name, view) in st.tensors() {
        m.tensors.insert(
            name.to_string(),
            TensorSpec {
                dtype: format!("{:?}", view.dtype()),
                shape: view.shape().iter().map(|&d| d as u64).collect(),
            },
        );
    }
    if let Ok(seeds) = st.tensor("episode_seeds") {
        let s: Vec<u64> = seeds
            .data()
            .chunks_exact(8)
            .map(|w| u64::from_le_bytes(w.try_into().unwrap()))
            .collect();
        m.num_episodes = s.len() as u64;
        m.seeds = SeedSet::from_seeds(s, "");
    }
    if let Ok(a) = st.tensor("actions") {
        m.num_steps = a.shape().first().copied().unwrap_or(0) as u64;
    }
    if let Ok(s) = st.tensor("episode_success") {
        m.num_successes = s.data().iter().filter(|&&b| b != 0).count() as u64;
    }
    m
}

/// `data.safetensors` bytes in a dataset folder whose manifest matches them as far as it can
/// ([`manifest_for`]): opened with and without hashing, then walked.
fn target_safetensors(dir: &Path, bytes: &[u8]) -> Verdict {
    let m = manifest_for(bytes);
    std::fs::write(dir.join("manifest.json"), serde_json::to_vec(&m).unwrap()).unwrap();
    std::fs::write(dir.join("data.safetensors"), bytes).unwrap();
    let unverified = Dataset::open_unverified(dir).map(|ds| walk(&ds));
    let verified = Dataset::open(dir).map(|ds| walk(&ds));
    assert_eq!(
        unverified.is_ok(),
        verified.is_ok(),
        "open and open_unverified disagree on a file whose hash matches"
    );
    verified.map_err(first_line)
}

fn safetensors_harness() -> Harness {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().to_path_buf();
    Harness::new(t, Box::new(move |b| target_safetensors(&dir, b)))
}

#[test]
fn fuzz_dataset_safetensors() {
    let mut h = safetensors_harness();
    let mut spec = Spec::new(
        "safetensors",
        &[
            "\"dtype\":\"BOOL\"",
            "\"dtype\":\"F32\"",
            "\"dtype\":\"I64\"",
            "\"shape\":[]",
            "\"shape\":[0]",
            "\"data_offsets\":[0,0]",
            "\"__metadata__\":{}",
            "\"observations\"",
            "\"episode_offsets\"",
        ],
    );
    spec.safetensors = true;
    fuzz(spec, &h.tmp, &mut *h.run);
}

// ---------------------------------------------------------------------------------------------
// 3. checkpoint.json (src/checkpoint/: CheckpointMeta::load, Checkpoint::open, the session's load)
// ---------------------------------------------------------------------------------------------

/// A checkpoint folder of the sample checkpoint's weights and the fuzzed `checkpoint.json`:
/// read, its stored configuration validated (as `--resume` does) and written back, the weights
/// verified against it, and loaded by the evaluator and the explorer's session.
fn target_checkpoint(run: &Path, bytes: &[u8]) -> Verdict {
    let ckpt = run.join("ckpt");
    std::fs::write(ckpt.join("checkpoint.json"), bytes).unwrap();
    let (dir, meta) = CheckpointMeta::load(run).map_err(first_line)?;
    let mut features = vec!["meta ok".to_string()];
    match meta.config.validate() {
        Ok(()) => {
            // --resume writes the stored configuration back to config.toml.
            let toml = meta.config.to_toml();
            let back = TrainConfig::from_toml(&toml).unwrap_or_else(|e| {
                panic!("a valid stored configuration does not read back from TOML: {e}\n{toml}")
            });
            assert_eq!(
                back.to_toml(),
                toml,
                "the stored configuration changes through TOML"
            );
            features.push("config ok".into());
        }
        Err(e) => features.push(format!("! config: {e}")),
    }
    features.push(match meta.verify_weight_file(&dir, "model.safetensors") {
        Ok(()) => "weights verified".into(),
        Err(e) => format!("! {}", first_line(e)),
    });
    features.push(match Checkpoint::open(run) {
        Ok(c) => format!("eval load ok ({})", c.meta.method),
        Err(e) => format!("! eval load: {}", first_line(e)),
    });
    let mut s = Session::new();
    let o = s.apply(Command::LoadCheckpoint(run.to_path_buf()));
    features.push(if o.is_ok() {
        "session load ok".to_string()
    } else {
        format!(
            "! session load: {}",
            o.lines.first().map_or("", |l| l.as_str())
        )
    });
    if o.is_ok() {
        let o = s.apply(Command::Step(1));
        features.push(format!("session step: {}", o.is_ok()));
        let _ = s.view();
    }
    Ok(features.join("\n"))
}

fn checkpoint_harness() -> Harness {
    let t = tempfile::tempdir().unwrap();
    let run = t.path().join("run");
    std::fs::create_dir_all(run.join("ckpt")).unwrap();
    std::os::unix::fs::symlink(
        repo("sample_data/ckpt-gotoseq/model.safetensors"),
        run.join("ckpt/model.safetensors"),
    )
    .unwrap();
    Harness::new(t, Box::new(move |b| target_checkpoint(&run, b)))
}

#[test]
fn fuzz_checkpoint_json() {
    let mut h = checkpoint_harness();
    let mut spec = Spec::new(
        "checkpoint",
        &[
            "\"weights\":[",
            "\"optimizer.safetensors\"",
            "\"spec\":\"builtin:8\"",
            "\"kind\":\"ddpm\"",
            "\"method\":\"lang-diffusion\"",
        ],
    );
    spec.quick_runs = 120;
    spec.json = true;
    fuzz(spec, &h.tmp, &mut *h.run);
}

// ---------------------------------------------------------------------------------------------
// 4. The TOML training configuration (src/train/config.rs)
// ---------------------------------------------------------------------------------------------

/// Parsed and validated; a valid configuration must print back to itself, and a small one must
/// build a model (errors allowed, no panic).
fn target_toml(bytes: &[u8]) -> Verdict {
    let text = String::from_utf8_lossy(bytes);
    // TOML errors: "TOML parse error at line N, column M", the line, then what is wrong.
    let cfg = TrainConfig::from_toml(&text).map_err(|e| {
        let last = e.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
        match first_line(&e) {
            first if first == last => first,
            first => format!("{first} | {last}"),
        }
    })?;
    let printed = cfg.to_toml();
    let back = TrainConfig::from_toml(&printed).unwrap_or_else(|e| {
        panic!("a valid configuration does not read back from its own TOML: {e}\n{printed}")
    });
    assert_eq!(
        back.to_toml(),
        printed,
        "a valid configuration changes through its own TOML"
    );
    let params: u64 = cfg.model.param_counts().iter().map(|p| p.params).sum();
    if params <= 3_000_000 {
        return match Model::init(&cfg.model, cfg.seed) {
            Ok(_) => Ok("valid; model built".into()),
            Err(e) => Ok(format!("! valid, but the model: {}", first_line(e))),
        };
    }
    Ok("valid (large)".into())
}

/// Dotted keys of a TOML document (`model.reinit.every`), leaves only.
fn toml_keys(t: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(inner) => {
                out.push(key.clone());
                toml_keys(inner, &key, out);
            }
            _ => out.push(key),
        }
    }
}

/// TOML made of the real keys with wild values (a proptest strategy).
fn toml_strategy() -> impl proptest::strategy::Strategy<Value = String> {
    use proptest::prelude::*;
    let mut keys = Vec::new();
    let printed = TrainConfig::default().to_toml();
    toml_keys(&toml::from_str(&printed).unwrap(), "", &mut keys);
    for extra in [
        "batch_trajectories",
        "max_minutes",
        "snapshot_every",
        "model.reinit.until_iteration",
        "model.sampler.steps",
        "model.sampler.eta",
        "model.action.n",
        "model.action.dim",
        "model.obs.dim",
    ] {
        keys.push(extra.to_string());
    }
    let number = prop_oneof![
        any::<i64>().prop_map(|x| x.to_string()),
        (0i64..70).prop_map(|x| x.to_string()),
        prop::sample::select(vec![
            "0",
            "-1",
            "1",
            "1e8",
            "100000000",
            "1000000",
            "65536",
            "65537",
            "9223372036854775807",
            "1e308",
            "-1e308",
            "5e-324",
            "nan",
            "inf",
            "-inf",
            "0.0",
            "-0.0",
            "1e-9",
            "2.5"
        ])
        .prop_map(str::to_string),
        any::<f64>().prop_map(|x| format!("{x:e}")),
    ];
    let word = prop::sample::select(vec![
        "lcsd",
        "lang-diffusion",
        "diffusion-lisa",
        "lisa",
        "lcsd-no-reinit",
        "builtin",
        "builtin:0",
        "builtin:1000000000",
        "bert:/nonexistent",
        "ddim",
        "ddpm",
        "loss",
        "ema",
        "learned",
        "zero",
        "first-runs",
        "sum",
        "mean",
        "standardised",
        "raw",
        "squaredcos-cap-v2",
        "linear",
        "discrete",
        "continuous",
        "minigrid151-unit",
        "minigrid151",
        "minigrid-onehot",
        "state",
        "",
        "\u{0}",
        "é",
    ])
    .prop_map(|w| format!("{w:?}"));
    let scalar = prop_oneof![
        number.clone(),
        word.clone(),
        Just("true".to_string()),
        Just("false".to_string())
    ];
    let value = prop_oneof![
        4 => scalar.clone(),
        2 => prop::collection::vec(number.clone(), 0..6).prop_map(|v| format!("[{}]", v.join(", "))),
        1 => (prop::sample::select(vec!["kind", "steps", "eta", "n", "dim", "mode", "every"]), scalar.clone())
                .prop_map(|(k, v)| format!("{{ kind = \"ddim\", {k} = {v} }}")),
        1 => (0usize..300).prop_map(|n| format!("{}1{}", "[".repeat(n), "]".repeat(n))),
    ];
    let line = (prop::sample::select(keys), value).prop_map(|(k, v)| format!("{k} = {v}"));
    prop::collection::vec(line, 1..8).prop_map(|lines| lines.join("\n") + "\n")
}

/// Inputs from a proptest strategy, drawn with proptest's runner seeded from the engine's RNG.
fn from_strategy<S>(s: S) -> Generator
where
    S: proptest::strategy::Strategy<Value = String> + 'static,
{
    use proptest::strategy::ValueTree;
    use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
    Box::new(move |rng| {
        let seed: Vec<u8> = (0..4).flat_map(|_| rng.next().to_le_bytes()).collect();
        let mut runner = TestRunner::new_with_rng(
            Config::default(),
            TestRng::from_seed(RngAlgorithm::ChaCha, &seed),
        );
        match s.new_tree(&mut runner) {
            Ok(t) => t.current().into_bytes(),
            Err(_) => Vec::new(),
        }
    })
}

#[test]
fn fuzz_train_config_toml() {
    let mut spec = Spec::new(
        "toml",
        &[
            "[model]\n",
            "[model.reinit]\n",
            "[model.sampler]\n",
            "[[model]]\n",
            "\"\"\"",
            "'''",
            " = ",
            "\n",
            "{ kind = \"ddim\", steps = 1 }",
            "[model.optim]\n",
        ],
    );
    for m in Method::ALL {
        spec.seeds.push((
            format!("generated {m}"),
            TrainConfig::babyai(m).to_toml().into_bytes(),
        ));
    }
    spec.generator = Some(from_strategy(toml_strategy()));
    spec.quick_runs = 400;
    fuzz(spec, "", &mut target_toml);
}

// ---------------------------------------------------------------------------------------------
// 5. The explorer's command language (src/session/command.rs) and whole headless scripts
// ---------------------------------------------------------------------------------------------

/// A parse error with the words of `line` it quotes blanked (`'…'`), so that it says which
/// check refused the line and not what was typed.
fn without_typed_words(line: &str, msg: &str) -> String {
    let mut msg = msg.to_string();
    if let Some((head, rest)) = msg.split_once("unexpected text ") {
        let tail = rest.split_once(" right after").map_or("", |x| x.1);
        msg = format!("{head}unexpected text … right after{tail}");
    }
    if let Ok(mut words) = session::tokenize(line) {
        words.sort_by_key(|w| std::cmp::Reverse(w.len()));
        for w in words {
            msg = msg.replace(&format!("'{w}'"), "'…'");
        }
    }
    msg
}

/// One line: parsed (and a parsed command prints to a line that parses back to it), tokenized,
/// completed and its help looked up.
fn target_command(bytes: &[u8]) -> Verdict {
    let line = String::from_utf8_lossy(bytes);
    let _ = session::is_comment(&line);
    let _ = session::complete(&line);
    if let Ok(words) = session::tokenize(&line) {
        let _ = session::help_text(words.first().map(String::as_str));
    }
    let cmd = session::parse(&line).map_err(|e| without_typed_words(&line, &e.to_string()))?;
    let printed = cmd.to_string();
    assert_eq!(
        session::parse(&printed).as_ref(),
        Ok(&cmd),
        "{printed:?} (the printed form of {line:?}) does not parse back to the same command"
    );
    let kind = format!("{cmd:?}");
    Ok(format!(
        "ok {}",
        kind.split(['(', ' ', '{']).next().unwrap_or("")
    ))
}

/// Command lines from the real grammar with wild arguments (a proptest strategy).
fn command_strategy() -> impl proptest::strategy::Strategy<Value = String> {
    use proptest::prelude::*;
    let mut names: Vec<String> = Vec::new();
    let mut words: Vec<String> = Vec::new();
    for c in session::COMMANDS {
        names.push(c.name.to_string());
        names.extend(c.aliases.iter().map(|a| a.to_string()));
        for f in c.forms {
            for w in f.usage.split([' ', '|', '[', ']']) {
                if !w.is_empty() && !w.chars().any(|c| c.is_ascii_uppercase()) {
                    words.push(w.to_string());
                }
            }
        }
    }
    names.sort();
    names.dedup();
    words.sort();
    words.dedup();
    let name = prop_oneof![
        4 => prop::sample::select(names.clone()),
        1 => prop::sample::select(names).prop_map(|n| n.to_uppercase()),
        1 => "[a-z]{0,8}".prop_map(|s| s),
    ];
    let arg = prop_oneof![
        3 => prop::sample::select(words),
        2 => any::<u64>().prop_map(|n| n.to_string()),
        1 => prop::sample::select(vec!["0", "-1", "+1", "-0", "+0", "1000001", "99999999999999999999999", "4294967296", "+4294967296", "-4294967296", "1e3", "0x10", "١٢"]).prop_map(str::to_string),
        1 => any::<String>().prop_map(|s| session::quote(&s)),
        1 => any::<String>().prop_map(|s| format!("\"{s}")),
        1 => prop::sample::select(vec!["GoToSeq", "BabyAI-BossLevel-v0", "gotoseq", "BabyAI-", "Go", "'a b'", "\"a\\\"b\"", "x.png", "/", "#", "\t", "''", "\"\""]).prop_map(str::to_string),
    ];
    let sep = prop::sample::select(vec![" ", "  ", "\t", " \t "]);
    (name, prop::collection::vec((sep, arg), 0..5)).prop_map(|(n, args)| {
        let mut s = n;
        for (sep, a) in args {
            s.push_str(sep);
            s.push_str(&a);
        }
        s
    })
}

#[test]
fn fuzz_session_command() {
    let mut spec = Spec::new(
        "command",
        &[
            "\"", "'", "\\", "\t", " ", "#", "+", "-", "?", "ddim", "per-word", ".png", "BabyAI-",
            "-v0",
        ],
    );
    spec.max_len = 16 * 1024;
    spec.generator = Some(from_strategy(command_strategy()));
    spec.quick_runs = 1500;
    fuzz(spec, "", &mut target_command);
}

/// Keeps a fuzzed command inside the sandbox: loads pick one of a few real folders, writes go
/// into `out`, and long-running work is cut to a few steps.
fn sandbox(cmd: Command, out: &Path, ckpt: &Path, data: &Path) -> Command {
    let choose = |p: &Path, options: &[&Path]| -> PathBuf {
        let h = p
            .to_string_lossy()
            .bytes()
            .fold(0usize, |h, b| h.wrapping_mul(31).wrapping_add(b as usize));
        options[h % options.len()].to_path_buf()
    };
    let missing = out.join("missing");
    let file = |p: &Path| {
        let name: String = p
            .file_name()
            .map(|n| {
                n.to_string_lossy()
                    .chars()
                    .filter(|c| c.is_ascii_alphanumeric() || "._-".contains(*c))
                    .take(40)
                    .collect()
            })
            .unwrap_or_default();
        out.join(if name.is_empty() || name.chars().all(|c| c == '.') {
            "x".to_string()
        } else {
            name
        })
    };
    match cmd {
        Command::LoadCheckpoint(p) => {
            Command::LoadCheckpoint(choose(&p, &[ckpt, ckpt, data, &missing]))
        }
        Command::LoadData(p) => Command::LoadData(choose(&p, &[data, data, ckpt, &missing])),
        Command::ExportHeatmap { path, norm } => Command::ExportHeatmap {
            path: file(&path),
            norm,
        },
        Command::ExportCodebook(p) => Command::ExportCodebook(file(&p)),
        Command::ExportEmbedding(p) => Command::ExportEmbedding(file(&p)),
        Command::ExportCompare(p) => Command::ExportCompare(file(&p)),
        Command::Compare(p) => Command::Compare(choose(&p, &[ckpt, ckpt, data, &missing])),
        Command::Embedding(n) => Command::Embedding(n.min(50)),
        Command::SaveSnapshot(p) => Command::SaveSnapshot(file(&p)),
        Command::Step(n) => Command::Step(n.min(6)),
        Command::Run => Command::Step(6),
        Command::Sampler(Some(SamplerChoice::Ddim(n))) => {
            Command::Sampler(Some(SamplerChoice::Ddim(n.min(12))))
        }
        other => other,
    }
}

/// A script (at most 12 lines) run through a fresh session: every outcome an error or a
/// success, never a panic, and the view renderable after each command.
fn target_script(out: &Path, ckpt: &Path, data: &Path, bytes: &[u8]) -> Verdict {
    let text = String::from_utf8_lossy(bytes);
    let mut s = Session::new();
    let mut features = Vec::new();
    for line in text.lines().take(12) {
        if session::is_comment(line) {
            continue;
        }
        let cmd = match session::parse(line) {
            Ok(c) => sandbox(c, out, ckpt, data),
            Err(e) => {
                features.push(format!(
                    "! parse: {}",
                    without_typed_words(line, &e.message)
                ));
                continue;
            }
        };
        let o = s.apply(cmd);
        let head = o.command.split(' ').next().unwrap_or("").to_string();
        features.push(if o.is_ok() {
            format!("{head} ok")
        } else {
            // The sandbox's file names are made from the input: blanked.
            let msg = o.lines.first().map_or("", |l| l.as_str());
            let out_dir = format!("{}/", out.display());
            let msg = match msg.split_once(&out_dir) {
                Some((a, b)) => format!("{a}OUT/FILE{}", b.find(':').map_or("", |k| &b[k..])),
                None => msg.to_string(),
            };
            format!("! {head}: {msg}")
        });
        let _ = s.view();
        let _ = s.frame();
        let _ = s.skill_timeline();
        let _ = s.focused_skills();
    }
    Ok(features.join("\n"))
}

fn script_harness() -> Harness {
    let t = tempfile::tempdir().unwrap();
    let data = t.path().join("dataset");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::copy(
        corpus_dir("manifest").join("go3.json"),
        data.join("manifest.json"),
    )
    .unwrap();
    std::fs::copy(
        corpus_dir("safetensors").join("go3.safetensors"),
        data.join("data.safetensors"),
    )
    .unwrap();
    let out = t.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let ckpt = repo("sample_data/ckpt-gotoseq");
    let repo_dir = repo_root().to_str().expect("a UTF-8 repository path");
    Harness::new(
        t,
        Box::new(move |b| {
            target_script(&out, &ckpt, &data, b).map(|s| s.replace(repo_dir, "<repo>"))
        }),
    )
}

#[test]
fn fuzz_session_script() {
    let mut h = script_harness();
    let mut spec = Spec::new(
        "script",
        &[
            "\n",
            "load checkpoint c\n",
            "load data d\n",
            "episode 2\n",
            "map\n",
            "frame -1\n",
            "step 3\n",
            "quit\n",
        ],
    );
    spec.max_len = 16 * 1024;
    spec.quick_runs = 40;
    fuzz(spec, &h.tmp, &mut *h.run);
}

// ---------------------------------------------------------------------------------------------
// 6. The HTTP server of `lcsd serve` (ui/cli/serve.rs), end to end through the binary
// ---------------------------------------------------------------------------------------------

/// A file beside the served folders: its content must never be sent.
const SECRET: &[u8] = b"lcsd-fuzz-secret-4f1c9a";

struct Server {
    child: Child,
    port: u16,
    stderr: PathBuf,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `lcsd serve --port 0` on a site of `web/`, `data/` (with a link out of it) and a secret file.
fn start_server(site: &Path) -> Server {
    std::fs::create_dir_all(site.join("web")).unwrap();
    std::fs::create_dir_all(site.join("data/sub")).unwrap();
    std::fs::write(site.join("web/index.html"), "<html>lcsd</html>").unwrap();
    std::fs::write(site.join("data/a.json"), "{\"a\": 1}").unwrap();
    std::fs::write(site.join("data/sub/b.bin"), vec![7u8; 200_000]).unwrap();
    std::fs::write(site.join("secret.txt"), SECRET).unwrap();
    let _ = std::os::unix::fs::symlink(site, site.join("data/link"));
    let stderr = site.join("server.stderr");
    let mut child = Proc::new(env!("CARGO_BIN_EXE_lcsd"))
        .current_dir(site)
        .args([
            "serve",
            "--port",
            "0",
            "--web-dir",
            "web",
            "--data-dir",
            "data",
            "--timeout",
            "2",
        ])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&stderr).unwrap())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .split("http://127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"));
    Server {
        child,
        port,
        stderr,
    }
}

/// Sends `raw`, half-closes when `half_close` (so that an incomplete request ends at once: hyper
/// then closes the connection, answered or not), and reads what comes back (until close, reset
/// or 6 s).
fn exchange(port: u16, raw: &[u8], half_close: bool) -> std::io::Result<Vec<u8>> {
    let mut s = TcpStream::connect(("127.0.0.1", port))?;
    s.set_read_timeout(Some(Duration::from_secs(6)))?;
    s.set_write_timeout(Some(Duration::from_secs(6)))?;
    // The server may answer and close before it has read everything.
    let _ = s.write_all(raw);
    if half_close {
        let _ = s.shutdown(Shutdown::Write);
    }
    let mut all = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => all.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => break,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                all.extend_from_slice(b"\n<timeout>");
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(all)
}

/// Raw bytes to the server: whatever it answers must be HTTP, must not hold the secret, and the
/// server must still serve a normal GET afterwards.
fn target_http(server: &mut Server, bytes: &[u8]) -> Verdict {
    let answer =
        exchange(server.port, bytes, true).map_err(|e| format!("connection: {}", e.kind()))?;
    assert!(
        !answer.windows(SECRET.len()).any(|w| w == SECRET),
        "the server sent the content of a file outside its folders"
    );
    let text = String::from_utf8_lossy(&answer);
    let mut features: Vec<String> = text
        .split("\r\n")
        .filter(|l| l.starts_with("HTTP/"))
        .take(4)
        .map(str::to_string)
        .collect();
    if answer.is_empty() {
        features.push("no answer".into());
    } else if !answer.starts_with(b"HTTP/1.") {
        assert!(
            answer.ends_with(b"<timeout>"),
            "the server answered something that is not HTTP: {}",
            preview(&answer)
        );
        features.push("timeout".into());
    }
    // Still alive and still serving.
    if let Some(status) = server.child.try_wait().unwrap() {
        panic!(
            "the server exited ({status}): {}",
            std::fs::read_to_string(&server.stderr).unwrap_or_default()
        );
    }
    let ok = exchange(
        server.port,
        b"GET /index.html HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        false,
    )
    .unwrap_or_else(|e| panic!("the server no longer accepts a normal GET: {e}"));
    assert!(
        ok.starts_with(b"HTTP/1.1 200 OK") && ok.ends_with(b"<html>lcsd</html>"),
        "a normal GET after the input got {}",
        preview(&ok)
    );
    let log = std::fs::read_to_string(&server.stderr).unwrap_or_default();
    assert!(!log.contains("panicked"), "the server panicked: {log}");
    Ok(features.join("\n"))
}

fn http_harness() -> Harness {
    let t = tempfile::tempdir().unwrap();
    let mut server = start_server(t.path());
    Harness::new(t, Box::new(move |b| target_http(&mut server, b)))
}

#[test]
fn fuzz_serve_http() {
    let mut h = http_harness();
    let mut spec = Spec::new(
        "http",
        &[
            "GET ",
            "HEAD ",
            "POST ",
            "OPTIONS ",
            "CONNECT ",
            "PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n",
            " HTTP/1.1\r\n",
            " HTTP/1.0\r\n",
            " HTTP/2\r\n",
            "\r\n",
            "\n",
            "\r\n\r\n",
            "Host: localhost\r\n",
            "Content-Length: 99999999999\r\n",
            "Content-Length: -1\r\n",
            "Transfer-Encoding: chunked\r\n",
            "Connection: close\r\n",
            "Connection: keep-alive\r\n",
            "Upgrade: h2c\r\n",
            "Range: bytes=-1\r\n",
            "Expect: 100-continue\r\n",
            "%2e%2e/",
            "%2f",
            "%00",
            "%ff",
            "%",
            "../",
            "..",
            "//",
            "\\",
            "?",
            "#",
            "/data/",
            "/data/link/",
            "/data/sub/b.bin",
            "/secret.txt",
            "ffffffffffffffff\r\n",
            "\u{0}",
            "\u{7f}",
            "é",
        ],
    );
    spec.max_len = 96 * 1024;
    spec.quick_runs = 150;
    fuzz(spec, &h.tmp, &mut *h.run);
}

// ---------------------------------------------------------------------------------------------
// Inputs that once failed (tests/fuzz-corpus/TARGET/known/), one regression test each
// ---------------------------------------------------------------------------------------------

/// Found by `fuzz_checkpoint_json`: a stored `checkpoint_every` of 18446744073709551608 (any u64
/// over i64::MAX: `seed`, `max_iterations`, `epochs`, ... ; `lcsd train --seed` takes one too)
/// passed `TrainConfig::validate` (fixed: validate now refuses it), but TOML integers are i64, so `TrainConfig::to_toml` printed
/// "# cannot print: out-of-range value for u64 type" and `--resume` writes that as the run's
/// `config.toml`.
#[test]
fn fuzz_known_checkpoint_u64_over_i64_max() {
    replay_known("checkpoint", "u64-over-i64-max-breaks-config-toml.json");
}
