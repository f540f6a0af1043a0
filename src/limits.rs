//! Every size lcsd accepts from a user or a file, in one place, and the checks that apply them.
//!
//! A configuration, a flag or a file can ask for more memory than any machine has: a TOML
//! `num_codes = 1e8`, `gen --episodes 1000000000000000`, a `manifest.json` that is a symlink to
//! `/dev/zero`, a `.jsonl.gz` whose first line decompresses to 400 MB. Without a bound the
//! allocation fails and the process aborts (exit 134), or reads until the kernel kills it. The
//! limits below are far above every real use (each constant says how far) and are checked before
//! anything is allocated; a refusal is an error naming the key or file and the limit, never an
//! abort.
//!
//! * Counts and sizes: [`check_count`] (`num_codes = 100000000 exceeds the limit 65536`).
//! * Threads: [`max_threads`], [`check_threads`], and [`parse_threads`] for `--threads` flags.
//! * Files read whole: [`read_bounded`] and [`read_to_string_bounded`] read at most the limit (a
//!   larger regular file is refused from its size, without reading it).
//! * Line-oriented input (`.jsonl`, `.jsonl.gz`, scripts): [`read_line_bounded`] and
//!   [`BoundedLines`] stop at the limit and report the line number.
//!
//! The model's parameter count and memory estimate, computed from a configuration's shapes, are
//! [`crate::model::ModelConfig::param_counts`] and
//! [`crate::model::ModelConfig::memory_estimate`]; they are checked against [`MAX_PARAMS`] and
//! [`MAX_TRAIN_MEMORY_BYTES`].

#[cfg(not(target_arch = "wasm32"))]
use std::io::Read;
use std::io::{self, BufRead};
use std::path::Path;

/// Largest width of any one layer or feature vector of the model (`state_dim`, `text_dim`,
/// `skill_dim`, `time_dim`, `time_hidden`, every entry of `encoder_hidden`, `decoder_hidden` and
/// `denoiser_widths`, the action dimension). The defaults are at most 512 and text encoders give
/// at most a few thousand (CLIP: 1024); 65536 leaves a wide margin while keeping one weight
/// matrix of two such widths (2^32 values) in reach of [`MAX_PARAMS`]' check, not of `usize`
/// overflow.
pub const MAX_WIDTH: usize = 1 << 16;

/// Most hidden layers in `encoder_hidden` and most blocks in `denoiser_widths`. The defaults
/// have 2 and 5; every layer adds weights and a per-step activation buffer.
pub const MAX_LAYERS: usize = 64;

/// Largest codebook (`num_codes`, and the codebook size a report reads from a summary or
/// `--num-codes`). The paper uses 20 to 30 codes; skill ids are `u32`, and the skill-word map and
/// heatmaps hold a row per code, so 65536 is some 2000 times the paper's sizes.
pub const MAX_NUM_CODES: usize = 1 << 16;

/// Most diffusion timesteps T (`diffusion_steps`). The paper uses 50 and 100, DDPM's original
/// 1000. The noise schedule holds 3 values per step, and DDPM sampling runs the denoiser T times
/// per action, so 10,000 is already ten times DDPM's own choice.
pub const MAX_DIFFUSION_STEPS: usize = 10_000;

/// Most scalar weights a model configuration may describe (counted from its shapes before
/// anything is built). The BabyAI default has about 1.2 million; 2^28 (268 million, 1 GiB of
/// f32 weights, 4 GiB with gradients and the two Adam moments) is 200 times that and more than
/// a CPU trainer can train in any reasonable time.
pub const MAX_PARAMS: u64 = 1 << 28;

/// Memory budget of training one configuration, estimated from its shapes before anything is
/// allocated: weights, the two Adam moments, one gradient buffer per training thread, and the
/// activations of the largest batch (see [`crate::model::ModelConfig::memory_estimate`]).
/// The default configuration needs about 100 MB at 256 transitions a batch; 16 GiB refuses
/// only what no ordinary machine can hold.
pub const MAX_TRAIN_MEMORY_BYTES: u64 = 16 << 30;

/// Most transitions (`batch_transitions`) or trajectories (`batch_trajectories`) in one training
/// batch. The defaults are 256 of either; a million steps' activations are already some 30 GB
/// at the default widths, so the memory estimate refuses such a batch well before this bound.
pub const MAX_BATCH: usize = 1 << 20;

/// Most episodes one command generates or evaluates (`gen --episodes`, `eval --episodes`,
/// `check --episodes`). BabyAI's published demonstration sets hold 1 million episodes a level;
/// `gen` keeps every episode in memory (about 5 to 15 KB each) before writing the dataset, so
/// 10 million is ten times the largest published set and about the most a large machine holds.
pub const MAX_EPISODES: u64 = 10_000_000;

/// `--threads` may be at most this, or four times the machine's available parallelism when
/// that is more (see [`max_threads`]). Every worker thread has its own stack and, in training and
/// evaluation, its own buffers; threads beyond the cores only add memory and contention.
pub const MAX_THREADS_FLOOR: usize = 256;

/// Longest line of a JSON Lines file: snapshot records (`.jsonl` and `.jsonl.gz`), an
/// evaluation's `episodes.jsonl`, a run's `metrics.jsonl` and an experiment's `results.jsonl`.
/// These files are read one line at a time, so their length is not bounded (a metrics log of a
/// million iterations is some 500 MB), only each line's. The largest real record, a detailed
/// BossLevel snapshot in `tests/fixtures/snapshots`, is 235 KB; a detailed record of a level's
/// longest episode stays below 2 MB; an episode record (actions and skills of one episode), a
/// metrics line or a results row is a few KB. 16 MiB is a wide margin, and the most one line may
/// hold in memory before it is refused.
pub const MAX_LINE_BYTES: usize = 16 << 20;

/// Largest JSON file read whole: `manifest.json`, `checkpoint.json`, an evaluation's
/// `summary.json`, report input (`--json`, `--summary`), an experiment's cached
/// `train_done.json` and `heldout.json`, a first-session `experiment.json`. The real files are
/// a few KB (`sample_data/gotoseq-100/manifest.json`: 1.8 KB, `checkpoint.json`: 3.2 KB); a
/// summary of the largest codebook ([`MAX_NUM_CODES`] rows of word counts) stays below 64 MiB.
pub const MAX_JSON_FILE_BYTES: u64 = 64 << 20;

/// Largest safetensors header (the JSON table of tensors at the start of `data.safetensors`,
/// `model.safetensors`, `optimizer.safetensors`). A dataset's header is under 1 KB and a
/// checkpoint's, which holds the model configuration, about 5 KB; the safetensors crate's own
/// bound is 100 MB, whose JSON would take several times that in memory to parse.
pub const MAX_SAFETENSORS_HEADER_BYTES: u64 = 1 << 20;

/// Largest weight file read whole (`model.safetensors`, `optimizer.safetensors` of a checkpoint
/// that records no size for it): the f32 weights of [`MAX_PARAMS`] and the two Adam moments,
/// plus the header.
pub const MAX_WEIGHT_FILE_BYTES: u64 = 2 * 4 * MAX_PARAMS + MAX_SAFETENSORS_HEADER_BYTES;

/// Largest configuration file: `lcsd train --config` (TOML), an experiment protocol
/// (`docs/experiment/protocol.toml`) and the `train_file` it names, an `eval --rephrase` file. A complete training configuration prints to
/// about 3 KB, the protocol is 4 KB, `sample_data/rephrase-babyai.txt` under 1 KB.
pub const MAX_CONFIG_FILE_BYTES: u64 = 4 << 20;

/// Largest README that `lcsd experiment table --readme` rewrites between its marker lines (read
/// whole, written back whole). This repository's README is about 60 KB.
pub const MAX_README_BYTES: u64 = 16 << 20;

/// Largest on-disk embedding cache (`~/.cache/lcsd/embeddings/*.safetensors`, read whole when
/// an encoder starts; [`crate::text::EmbeddingCache`]): the f32 vectors of every text seen plus
/// the texts. 10,000 GoToSeq episodes have 5,130 distinct instructions, 15 MB at dimension 768;
/// 2 GiB holds some 500,000 texts at dimension 1024. A larger file is ignored with a warning (the
/// cache is rebuilt), and a cache that would grow past it is not written.
pub const MAX_EMBEDDING_CACHE_BYTES: u64 = 2 << 30;

/// Longest line of an explorer script (`lcsd explore --script FILE`, `-` for standard input). A
/// command holds at most a path or an instruction: 64 KiB is sixteen times Linux's PATH_MAX.
pub const MAX_SCRIPT_LINE_BYTES: usize = 64 << 10;

/// A value over its limit: which key or flag, the value, the limit and the constant that sets it.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` = {value} exceeds the limit {limit} ({constant} in lcsd::limits)")]
pub struct LimitError {
    /// The configuration key or flag (`num_codes`, `--episodes`, `encoder_hidden[0]`).
    pub key: String,
    /// The value given, as written in the message.
    pub value: String,
    /// The largest accepted value, as written in the message.
    pub limit: String,
    /// The constant of this module that sets the limit (`MAX_NUM_CODES`).
    pub constant: &'static str,
}

impl LimitError {
    /// The message without the key (for errors that name the key themselves):
    /// `100000000 exceeds the limit 65536 (MAX_NUM_CODES in lcsd::limits)`.
    pub fn message(&self) -> String {
        format!(
            "{} exceeds the limit {} ({} in lcsd::limits)",
            self.value, self.limit, self.constant
        )
    }
}

/// `value <= max`, else an error naming `key`, the value, the limit and `constant`.
pub fn check_count(
    key: &str,
    value: u64,
    max: u64,
    constant: &'static str,
) -> Result<(), LimitError> {
    if value <= max {
        Ok(())
    } else {
        Err(LimitError {
            key: key.to_string(),
            value: value.to_string(),
            limit: max.to_string(),
            constant,
        })
    }
}

/// The most threads a `--threads` option accepts: [`MAX_THREADS_FLOOR`], or four times the
/// available parallelism when that is more.
pub fn max_threads() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    MAX_THREADS_FLOOR.max(cores.saturating_mul(4))
}

/// A thread count given under `key` (0 means all cores): at most [`max_threads`].
pub fn check_threads(key: &str, threads: usize) -> Result<(), LimitError> {
    check_count(
        key,
        threads as u64,
        max_threads() as u64,
        "max(MAX_THREADS_FLOOR, 4 x the cores)",
    )
}

/// A clap value parser for `--threads`: a whole number from 0 (all cores) to [`max_threads`].
pub fn parse_threads(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|e| format!("not a thread count: {e}"))?;
    check_threads("--threads", n).map_err(|e| e.message())?;
    Ok(n)
}

/// A clap value parser for an episode count: a whole number up to [`MAX_EPISODES`].
pub fn parse_episodes(s: &str) -> Result<u64, String> {
    let n: u64 = s
        .parse()
        .map_err(|e| format!("not an episode count: {e}"))?;
    check_count("--episodes", n, MAX_EPISODES, "MAX_EPISODES").map_err(|e| e.message())?;
    Ok(n)
}

/// [`parse_episodes`] for options held as `usize`.
pub fn parse_episodes_usize(s: &str) -> Result<usize, String> {
    parse_episodes(s).map(|n| n as usize)
}

/// Bytes in words: `64 MiB`, `235 KiB`, `17 bytes`.
pub fn format_bytes(n: u64) -> String {
    const UNITS: [(u64, &str); 3] = [(1 << 30, "GiB"), (1 << 20, "MiB"), (1 << 10, "KiB")];
    for (size, unit) in UNITS {
        if n >= size {
            let v = n as f64 / size as f64;
            return if n.is_multiple_of(size) {
                format!("{} {unit}", n / size)
            } else {
                format!("{v:.1} {unit}")
            };
        }
    }
    format!("{n} bytes")
}

fn too_large(limit: u64, constant: &str) -> io::Error {
    let why = if constant.starts_with("MAX_") {
        format!("the limit for this file ({constant} in lcsd::limits)")
    } else {
        constant.to_string()
    };
    io::Error::new(
        io::ErrorKind::FileTooLarge,
        format!(
            "the file is larger than {} ({limit} bytes), {why}; not read",
            format_bytes(limit)
        ),
    )
}

/// Reads the file at `path` whole, refusing one of more than `limit` bytes. A regular file is
/// refused from its size before anything is read; anything else (a pipe, `/dev/zero`) is read
/// through [`std::io::Read::take`] and refused after `limit + 1` bytes, so nothing reads without end.
/// `constant` names the limit in the message: a constant of this module (`MAX_JSON_FILE_BYTES`),
/// or words saying where the limit comes from.
pub fn read_bounded(path: &Path, limit: u64, constant: &str) -> io::Result<Vec<u8>> {
    #[cfg(target_arch = "wasm32")]
    {
        let bytes = crate::vfs::read(path)?;
        if bytes.len() as u64 > limit {
            return Err(too_large(limit, constant));
        }
        Ok(bytes)
    }
    #[cfg(not(target_arch = "wasm32"))]
    {
        let file = std::fs::File::open(path)?;
        let meta = file.metadata()?;
        if meta.is_file() && meta.len() > limit {
            return Err(too_large(limit, constant));
        }
        let hint = if meta.is_file() { meta.len() } else { 0 };
        let mut bytes = Vec::with_capacity(hint.min(limit) as usize);
        file.take(limit.saturating_add(1)).read_to_end(&mut bytes)?;
        if bytes.len() as u64 > limit {
            return Err(too_large(limit, constant));
        }
        Ok(bytes)
    }
}

/// [`read_bounded`] as UTF-8 text.
pub fn read_to_string_bounded(path: &Path, limit: u64, constant: &str) -> io::Result<String> {
    let bytes = read_bounded(path, limit, constant)?;
    String::from_utf8(bytes).map_err(|e| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

/// A JSON file read whole (`manifest.json`, `checkpoint.json`, `summary.json`), at most
/// [`MAX_JSON_FILE_BYTES`].
pub fn read_json_file_bounded(path: &Path) -> io::Result<String> {
    read_to_string_bounded(path, MAX_JSON_FILE_BYTES, "MAX_JSON_FILE_BYTES")
}

/// Checks the 8-byte length that starts a safetensors file (`bytes`, the whole file or a map of
/// it) against [`MAX_SAFETENSORS_HEADER_BYTES`] before the header is parsed. A file too short to
/// hold the length passes (the parser reports it).
pub fn check_safetensors_header(bytes: &[u8]) -> Result<(), String> {
    let Some(len) = bytes.get(..8) else {
        return Ok(());
    };
    let n = u64::from_le_bytes(len.try_into().expect("8 bytes"));
    if n > MAX_SAFETENSORS_HEADER_BYTES {
        return Err(format!(
            "the safetensors header is {n} bytes, over the limit of {} (MAX_SAFETENSORS_HEADER_BYTES in lcsd::limits)",
            format_bytes(MAX_SAFETENSORS_HEADER_BYTES)
        ));
    }
    Ok(())
}

/// How [`read_line_bounded`] ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineRead {
    /// Nothing left: the input ended before this line began.
    Eof,
    /// A line, ended by `\n` (`newline`) or by the end of the input.
    Line { newline: bool },
    /// The line is longer than the limit; `buf` holds its first `limit` bytes and the reader
    /// stopped inside the line.
    TooLong,
}

/// Reads one line of `r` into `buf` (cleared first; without its `\n`), reading no more than
/// `limit` bytes of it: a longer line stops the read and returns [`LineRead::TooLong`], so a
/// line without end (a 400 MB line, `/dev/zero`) costs at most `limit` bytes of memory.
pub fn read_line_bounded<R: BufRead + ?Sized>(
    r: &mut R,
    buf: &mut Vec<u8>,
    limit: usize,
) -> io::Result<LineRead> {
    buf.clear();
    let mut any = false;
    loop {
        let avail = match r.fill_buf() {
            Ok(a) => a,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if avail.is_empty() {
            return Ok(if any {
                LineRead::Line { newline: false }
            } else {
                LineRead::Eof
            });
        }
        any = true;
        let room = limit - buf.len();
        match avail.iter().position(|&b| b == b'\n') {
            Some(i) if i <= room => {
                buf.extend_from_slice(&avail[..i]);
                r.consume(i + 1);
                return Ok(LineRead::Line { newline: true });
            }
            found => {
                let take = found.unwrap_or(avail.len());
                if take > room {
                    buf.extend_from_slice(&avail[..room]);
                    r.consume(room);
                    return Ok(LineRead::TooLong);
                }
                buf.extend_from_slice(&avail[..take]);
                r.consume(take);
            }
        }
    }
}

/// What went wrong reading line `line` (1-based) of a line-oriented input.
#[derive(Debug, thiserror::Error)]
#[error("line {line}: {kind}")]
pub struct LineError {
    pub line: usize,
    pub kind: LineErrorKind,
}

/// The problem of a [`LineError`].
#[derive(Debug, thiserror::Error)]
pub enum LineErrorKind {
    /// The line goes on past the limit.
    #[error("line longer than {limit} bytes ({constant} in lcsd::limits)")]
    TooLong {
        limit: usize,
        constant: &'static str,
    },
    /// The line is not UTF-8.
    #[error("not UTF-8 text (invalid byte at column {column})")]
    NotUtf8 { column: usize },
    /// The reader failed (a disk error, corrupt gzip data).
    #[error("{0}")]
    Io(io::Error),
}

/// What a JSONL reader says of a line over [`MAX_LINE_BYTES`]: the limit, its constant, and
/// that the file is not `what` (for example "a metrics log") or a corrupt one.
pub fn line_too_long(what: &str) -> String {
    let kind = LineErrorKind::TooLong {
        limit: MAX_LINE_BYTES,
        constant: "MAX_LINE_BYTES",
    };
    format!("{kind}: not {what}, or a corrupt one")
}

/// One line of [`BoundedLines`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Line {
    /// 1-based line number.
    pub number: usize,
    /// The text, without its `\n` (a `\r` before it is kept).
    pub text: String,
    /// Whether the line ended with `\n` (false only for a last line without one).
    pub newline: bool,
}

/// The lines of a reader, each read only when asked for and at most `limit` bytes long; the
/// first error ends the iteration. Reading a script from a pipe this way runs each command as
/// it arrives, not after the writer closes the pipe.
pub struct BoundedLines<R> {
    reader: R,
    limit: usize,
    constant: &'static str,
    line: usize,
    buf: Vec<u8>,
    done: bool,
}

impl<R: BufRead> BoundedLines<R> {
    /// Lines of `reader`, each at most `limit` bytes; `constant` names the limit in messages.
    pub fn new(reader: R, limit: usize, constant: &'static str) -> Self {
        BoundedLines {
            reader,
            limit,
            constant,
            line: 0,
            buf: Vec::new(),
            done: false,
        }
    }
}

impl<R: BufRead> Iterator for BoundedLines<R> {
    type Item = Result<Line, LineError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        self.line += 1;
        let line = self.line;
        let fail = |kind| Some(Err(LineError { line, kind }));
        match read_line_bounded(&mut self.reader, &mut self.buf, self.limit) {
            Ok(LineRead::Eof) => {
                self.done = true;
                None
            }
            Ok(LineRead::Line { newline }) => match std::str::from_utf8(&self.buf) {
                Ok(s) => Some(Ok(Line {
                    number: line,
                    text: s.to_string(),
                    newline,
                })),
                Err(e) => {
                    self.done = true;
                    fail(LineErrorKind::NotUtf8 {
                        column: e.valid_up_to() + 1,
                    })
                }
            },
            Ok(LineRead::TooLong) => {
                self.done = true;
                fail(LineErrorKind::TooLong {
                    limit: self.limit,
                    constant: self.constant,
                })
            }
            Err(e) => {
                self.done = true;
                fail(LineErrorKind::Io(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_over_the_limit_name_the_key_and_the_limit_item8() {
        assert!(check_count("num_codes", 65536, 65536, "MAX_NUM_CODES").is_ok());
        let e = check_count("num_codes", 100_000_000, 65536, "MAX_NUM_CODES").unwrap_err();
        assert_eq!(
            e.to_string(),
            "`num_codes` = 100000000 exceeds the limit 65536 (MAX_NUM_CODES in lcsd::limits)"
        );
        assert!(parse_threads("0").is_ok());
        assert!(parse_threads(&max_threads().to_string()).is_ok());
        let e = parse_threads("100000").unwrap_err();
        assert!(e.contains("100000 exceeds the limit"), "{e}");
        assert!(parse_threads("-1").is_err());
        assert_eq!(parse_episodes("10000000"), Ok(MAX_EPISODES));
        let e = parse_episodes("1000000000000000").unwrap_err();
        assert!(
            e.contains("exceeds the limit 10000000 (MAX_EPISODES"),
            "{e}"
        );
    }

    #[test]
    fn bounded_reads_refuse_big_files_and_devices_quickly_item9() {
        let dir = tempfile::tempdir().unwrap();
        let small = dir.path().join("small.json");
        std::fs::write(&small, b"{\"a\": 1}").unwrap();
        assert_eq!(read_json_file_bounded(&small).unwrap(), "{\"a\": 1}");
        assert!(read_to_string_bounded(&small, 8, "X").is_ok());
        let e = read_to_string_bounded(&small, 7, "X").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::FileTooLarge);
        assert!(e.to_string().contains("larger than 7 bytes"), "{e}");
        // A sparse 1 TiB file is refused from its size, without reading.
        let big = dir.path().join("big.json");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(1 << 40)
            .unwrap();
        let t0 = std::time::Instant::now();
        let e = read_json_file_bounded(&big).unwrap_err();
        assert!(
            e.to_string().contains("64 MiB") && e.to_string().contains("MAX_JSON_FILE_BYTES"),
            "{e}"
        );
        assert!(t0.elapsed().as_secs() < 5);
        // A device without end is cut at the limit.
        let zero = dir.path().join("zero.json");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = read_json_file_bounded(&zero).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::FileTooLarge);
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
    }

    #[test]
    fn bounded_lines_stop_at_the_limit_and_number_lines_item9() {
        let text = b"one\ntwo\r\n\nfour";
        let lines: Vec<Line> = BoundedLines::new(&text[..], 4, "X")
            .collect::<Result<_, _>>()
            .unwrap();
        let got: Vec<(usize, &str, bool)> = lines
            .iter()
            .map(|l| (l.number, l.text.as_str(), l.newline))
            .collect();
        assert_eq!(
            got,
            [
                (1, "one", true),
                (2, "two\r", true),
                (3, "", true),
                (4, "four", false)
            ]
        );
        // A line of exactly the limit passes; one byte more does not, with its line number.
        let mut it = BoundedLines::new(&b"abcd\nabcde\nx\n"[..], 4, "MAX_LINE_BYTES");
        assert_eq!(it.next().unwrap().unwrap().text, "abcd");
        let e = it.next().unwrap().unwrap_err();
        assert_eq!(e.line, 2);
        assert_eq!(
            e.to_string(),
            "line 2: line longer than 4 bytes (MAX_LINE_BYTES in lcsd::limits)"
        );
        assert!(it.next().is_none(), "the first error ends the lines");
        // A line without end costs at most the limit: an endless reader is cut off.
        let mut endless = io::BufReader::new(io::repeat(b'x'));
        let mut buf = Vec::new();
        assert_eq!(
            read_line_bounded(&mut endless, &mut buf, 1 << 20).unwrap(),
            LineRead::TooLong
        );
        assert_eq!(buf.len(), 1 << 20);
        let e = BoundedLines::new(&b"ok\n\xff\xfe\n"[..], 100, "X")
            .nth(1)
            .unwrap()
            .unwrap_err();
        assert_eq!(e.line, 2);
        assert!(matches!(e.kind, LineErrorKind::NotUtf8 { column: 1 }));
    }

    /// A reader that hands out `first` and then fails: proof that a line is returned before
    /// anything after it is read (a pipe whose writer has not written the rest yet).
    struct ThenFail {
        first: Option<&'static [u8]>,
    }

    impl Read for ThenFail {
        fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
            match self.first.take() {
                Some(b) => {
                    out[..b.len()].copy_from_slice(b);
                    Ok(b.len())
                }
                None => Err(io::Error::other("read past the first line")),
            }
        }
    }

    #[test]
    fn bounded_lines_return_a_line_before_reading_the_next_item9() {
        let mut it = BoundedLines::new(
            io::BufReader::new(ThenFail {
                first: Some(b"help\n"),
            }),
            MAX_SCRIPT_LINE_BYTES,
            "MAX_SCRIPT_LINE_BYTES",
        );
        assert_eq!(it.next().unwrap().unwrap().text, "help");
        let e = it.next().unwrap().unwrap_err();
        assert!(e.to_string().contains("read past the first line"), "{e}");
    }

    #[test]
    fn bytes_in_words() {
        assert_eq!(format_bytes(MAX_JSON_FILE_BYTES), "64 MiB");
        assert_eq!(format_bytes(MAX_LINE_BYTES as u64), "16 MiB");
        assert_eq!(format_bytes(1536), "1.5 KiB");
        assert_eq!(format_bytes(17), "17 bytes");
    }
}
