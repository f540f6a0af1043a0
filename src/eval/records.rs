//! The records of an evaluation: one [`EpisodeRecord`] per episode (`episodes.jsonl`), the
//! figures of the whole ([`EvalSummary`], `summary.json`: success with Wilson intervals under
//! the level's and LISA's step caps, outcomes, codebook usage, the skill-word map), and the
//! writers (atomic) and readers (bounded, `FILE:LINE: problem` errors) of both files.

use super::error::{EvalError, Result};
use super::rephrase::Rephrase;
use super::stats::{
    codebook_stats, count_codes, wilson, CodebookStats, SkillWordMap, StopWords, Z_95,
};
use super::step::Outcome;
use crate::checkpoint::Checkpoint;
use crate::data::Dataset;
use crate::env::babyai::Level;
use crate::model::{SamplerSpec, SkillId};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `summary.json`'s `format`.
pub const SUMMARY_FORMAT: &str = "lcsd-eval";
/// Its version.
pub const SUMMARY_VERSION: u32 = 1;
/// File names inside an evaluation's output folder.
pub const EPISODES_FILE: &str = "episodes.jsonl";
pub const SUMMARY_FILE: &str = "summary.json";

/// One line of `episodes.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeRecord {
    /// Position in the evaluation (0-based).
    pub index: usize,
    /// Level seed.
    pub seed: u64,
    /// The level's mission (what the verifier judges).
    pub instruction: String,
    /// What the policy was given instead, under `--rephrase` (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rephrased: Option<String>,
    pub success: bool,
    pub outcome: Outcome,
    /// Actions taken.
    pub steps: usize,
    /// The episode's return (BabyAI: `1 − 0.9 · steps / max_steps` on success, else 0).
    #[serde(rename = "return")]
    pub ret: f64,
    /// The level's step limit.
    pub max_steps: u32,
    /// The skill in force at every step (empty for methods without skills).
    pub skills: Vec<SkillId>,
    /// The action taken at every step (MiniGrid indices).
    pub actions: Vec<u8>,
}

/// Counts of each [`Outcome`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutcomeCounts {
    pub success: usize,
    pub failure: usize,
    pub truncated: usize,
}

/// LISA's step cap of an evaluation and where it came from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LisaCap {
    /// The cap in steps.
    pub steps: u32,
    /// The longest training demonstration, when the cap was derived from the dataset.
    pub longest_demo: Option<u32>,
    /// `"--lisa-cap"` or `"dataset"`.
    pub source: String,
    /// For people: which file or flag gave it.
    pub note: String,
}

/// Success under one step cap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CapResult {
    /// `"level"` (the level's own limit) or `"lisa"` (2 × the longest training demonstration).
    pub cap: String,
    /// The cap in steps; `None` for the level's limit (per episode, `max_steps`).
    pub steps: Option<u32>,
    pub successes: usize,
    pub episodes: usize,
    pub success_rate: f64,
    /// 95% Wilson score interval.
    pub ci95: [f64; 2],
    /// Mean length of the episodes that count as successes under this cap.
    pub mean_steps_success: Option<f64>,
}

/// Success of `records` under a step cap: an episode counts if it succeeded within
/// `min(max_steps, cap)` steps (`cap = None`: the level's limit).
pub fn cap_result(records: &[EpisodeRecord], cap: Option<u32>) -> CapResult {
    let ok: Vec<&EpisodeRecord> = records
        .iter()
        .filter(|r| r.success && cap.is_none_or(|c| r.steps <= c as usize))
        .collect();
    let n = records.len();
    let k = ok.len();
    let (lo, hi) = wilson(k as u64, n as u64, Z_95);
    CapResult {
        cap: if cap.is_some() { "lisa" } else { "level" }.into(),
        steps: cap,
        successes: k,
        episodes: n,
        success_rate: if n == 0 { 0.0 } else { k as f64 / n as f64 },
        ci95: [lo, hi],
        mean_steps_success: (k > 0)
            .then(|| ok.iter().map(|r| r.steps as f64).sum::<f64>() / k as f64),
    }
}

/// The longest episode of a dataset, in steps (0 for an empty one).
pub fn longest_episode(ds: &Dataset) -> u32 {
    ds.episode_offsets()
        .windows(2)
        .map(|w| (w[1] - w[0]) as u32)
        .max()
        .unwrap_or(0)
}

/// LISA's cap for a checkpoint: `explicit` if given, else twice the longest demonstration of
/// its training data. The dataset is looked for at the path the checkpoint records, as given
/// and relative to the run folder and its parents, and must be the one trained on (same data
/// hash). `Err(why)` when no cap can be had.
pub fn lisa_cap_for(
    ck: &Checkpoint,
    explicit: Option<u32>,
) -> std::result::Result<LisaCap, String> {
    if let Some(n) = explicit {
        return Ok(LisaCap {
            steps: n,
            longest_demo: None,
            source: "--lisa-cap".into(),
            note: format!("given: --lisa-cap {n}"),
        });
    }
    let recorded = PathBuf::from(&ck.meta.data.dir);
    let mut candidates = vec![recorded.clone()];
    if recorded.is_relative() {
        // The run folder is ck.dir's parent (ck.dir is RUN/ckpt).
        candidates.extend(
            ck.dir
                .ancestors()
                .skip(1)
                .take(5)
                .map(|a| a.join(&recorded)),
        );
    }
    let mut why = Vec::new();
    for c in candidates {
        if !c.join(crate::data::MANIFEST_FILE).exists() {
            continue;
        }
        match Dataset::open_unverified(&c) {
            Ok(ds) if ds.data_sha256() == ck.meta.data.sha256 => {
                let longest = longest_episode(&ds);
                return Ok(LisaCap {
                    steps: longest.saturating_mul(2),
                    longest_demo: Some(longest),
                    source: "dataset".into(),
                    note: format!(
                        "2 x {longest} steps: the longest of the {} demonstrations in {}, the checkpoint's training data",
                        ds.len_episodes(),
                        c.display()
                    ),
                });
            }
            Ok(_) => why.push(format!("{} holds other data (another hash)", c.display())),
            Err(e) => why.push(format!("{}: {e}", c.display())),
        }
    }
    Err(format!(
        "the checkpoint's training data {} was not found{}; give --lisa-cap N (2 x its longest demonstration)",
        ck.meta.data.dir,
        if why.is_empty() {
            String::new()
        } else {
            format!(" ({})", why.join("; "))
        }
    ))
}

/// `summary.json`: the figures of one evaluation. `records` (the episodes) is not part of the
/// JSON; it travels in `episodes.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    pub format: String,
    pub version: u32,
    /// The checkpoint folder.
    pub checkpoint: String,
    pub method: String,
    /// Optimizer steps of the checkpoint.
    pub train_iteration: u64,
    /// The evaluated level (written as its gym id).
    pub level: Level,
    /// Level of the training data (written as its gym id).
    pub trained_level: Level,
    pub episodes: usize,
    /// Evaluation seed S.
    pub seed: u64,
    /// Level seeds `first_seed .. first_seed + episodes`.
    pub first_seed: u64,
    /// How the level seeds were chosen.
    pub seed_rule: String,
    pub sampler: SamplerSpec,
    /// `DDIM-10`, `DDPM-50`.
    pub sampler_name: String,
    /// Environments per lockstep chunk.
    pub chunk: usize,
    /// Worker threads used (the results do not depend on it).
    pub threads: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// 95% Wilson score interval of the success rate.
    pub ci95: [f64; 2],
    pub outcomes: OutcomeCounts,
    pub mean_return: f64,
    /// Mean episode length in steps.
    pub mean_steps: f64,
    /// Mean length of the successful episodes (`None` without successes).
    pub mean_steps_success: Option<f64>,
    /// LISA's step cap (`None`: unknown; see `lisa_cap_missing`).
    #[serde(default)]
    pub lisa_cap: Option<LisaCap>,
    /// Why there is no LISA cap, when there is none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lisa_cap_missing: Option<String>,
    /// Success under each step cap: the level's limit, then LISA's (when known). Empty in
    /// summaries written before the caps were reported.
    #[serde(default)]
    pub caps: Vec<CapResult>,
    /// The rephrase table the policy's instructions went through (`None`: the missions as
    /// they are).
    #[serde(default)]
    pub rephrase: Option<Rephrase>,
    /// Episodes whose instruction the table changed.
    #[serde(default)]
    pub rephrased_episodes: Option<usize>,
    /// Usage of the skills chosen during the evaluation (`None`: not applicable).
    pub codebook: Option<CodebookStats>,
    /// Plug-in MI between the selected code and instruction words, bits (`None`: not
    /// applicable).
    pub skill_word_mi_bits: Option<f64>,
    /// LISA's skill-word map of the evaluation (`None`: not applicable).
    pub skill_word_map: Option<SkillWordMap>,
    pub stop_words: Vec<String>,
    /// Why the skill statistics are absent, when they are.
    pub not_applicable: Option<String>,
    pub elapsed_s: f64,
    pub episodes_per_s: f64,
    pub steps_per_s: f64,
    pub lcsd_version: String,
    /// The episodes (also in `episodes.jsonl`).
    #[serde(skip)]
    pub records: Vec<EpisodeRecord>,
}

/// Per-code usage and the skill-word map of evaluated episodes. The codebook has `num_codes`
/// codes; a record selecting a skill outside it (from another checkpoint, or edited) is an
/// error naming the episode, the step, the skill and `num_codes`, never silently left out.
pub fn skill_stats(
    records: &[EpisodeRecord],
    num_codes: usize,
    stop: &StopWords,
) -> Result<(CodebookStats, SkillWordMap)> {
    for r in records {
        if let Some((t, s)) = r
            .skills
            .iter()
            .enumerate()
            .find(|(_, s)| s.0 as usize >= num_codes)
        {
            return Err(EvalError::Invalid(format!(
                "episode {} (seed {}) selects skill {} at step {t}, but the codebook has num_codes = {num_codes} codes (skills 0..={}); the episodes are not from a checkpoint of this codebook size",
                r.index,
                r.seed,
                s.0,
                num_codes.saturating_sub(1)
            )));
        }
    }
    let mut counts = vec![0u64; num_codes];
    for r in records {
        for (c, k) in counts.iter_mut().zip(count_codes(&r.skills, num_codes)) {
            *c += k;
        }
    }
    let map = SkillWordMap::build(
        records
            .iter()
            .map(|r| (r.instruction.as_str(), r.skills.as_slice())),
        num_codes,
        stop,
    );
    Ok((codebook_stats(&counts), map))
}

/// Writes `bytes` to `path` atomically: a temporary file beside it (removed again if anything
/// fails), fsync, rename, fsync of the folder ([`crate::tmpfile::write_atomic`]).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::tmpfile::write_atomic(path, bytes).map_err(|e| EvalError::io(e.path, e.action)(e.err))
}

/// Creates an evaluation's output folder and checks that files can be written there, before
/// any rollout; removes the temporary files a killed evaluation left in it.
pub(crate) fn prepare_output(dir: &Path) -> Result<()> {
    crate::tmpfile::check_writable_dir(dir).map_err(|e| EvalError::io(e.path, e.action)(e.err))?;
    crate::tmpfile::sweep_stale(dir);
    Ok(())
}

/// Writes `DIR/episodes.jsonl` (one [`EpisodeRecord`] per line) and `DIR/summary.json`, each
/// atomically, the summary last.
pub fn write_outputs(dir: &Path, summary: &EvalSummary) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(EvalError::io(dir, "creating the output folder"))?;
    let mut lines = Vec::new();
    for r in &summary.records {
        serde_json::to_writer(&mut lines, r)
            .map_err(|e| EvalError::Invalid(format!("serialising episode {}: {e}", r.index)))?;
        lines.push(b'\n');
    }
    write_atomic(&dir.join(EPISODES_FILE), &lines)?;
    let json = serde_json::to_vec_pretty(summary)
        .map_err(|e| EvalError::Invalid(format!("serialising the summary: {e}")))?;
    write_atomic(&dir.join(SUMMARY_FILE), &json)
}

/// Reads an `episodes.jsonl`. A line that is not a complete record (a truncated or corrupt
/// file) is an error `FILE:LINE: problem`; so is an empty file. The file is read one line at a
/// time and each line is bounded ([`crate::limits::MAX_LINE_BYTES`]), as is the number of
/// records ([`crate::limits::MAX_EPISODES`]), so a corrupt file or a device (a symlink to
/// `/dev/zero`) is refused after at most that much, not read without end.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRecord>> {
    use crate::limits::{read_line_bounded, LineRead, MAX_EPISODES, MAX_LINE_BYTES};
    let file =
        std::fs::File::open(path).map_err(EvalError::io(path, "reading the episodes file"))?;
    let mut reader = std::io::BufReader::new(file);
    let corrupt = |line: usize, message: String| EvalError::Corrupt {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut out = Vec::new();
    let mut buf = Vec::new();
    // The first blank line before any record: an error once a record follows it (a file of
    // blank lines only is an empty file).
    let mut blank = None;
    for no in 1.. {
        let newline = match read_line_bounded(&mut reader, &mut buf, MAX_LINE_BYTES)
            .map_err(EvalError::io(path, "reading the episodes file"))?
        {
            LineRead::Eof => break,
            LineRead::Line { newline } => newline,
            LineRead::TooLong => {
                return Err(corrupt(
                    no,
                    crate::limits::line_too_long("an episodes file"),
                ));
            }
        };
        if no as u64 > MAX_EPISODES {
            return Err(corrupt(
                no,
                format!(
                    "more than {MAX_EPISODES} lines, the most episodes one evaluation holds (MAX_EPISODES in lcsd::limits)"
                ),
            ));
        }
        let Ok(line) = std::str::from_utf8(&buf) else {
            return Err(corrupt(
                no,
                "not UTF-8 text: not an episodes file, or a corrupt one".into(),
            ));
        };
        if line.trim().is_empty() {
            if !out.is_empty() {
                return Err(corrupt(
                    no,
                    "empty line where an episode record was expected".into(),
                ));
            }
            blank.get_or_insert(no);
            continue;
        }
        if let Some(b) = blank {
            return Err(corrupt(
                b,
                "empty line where an episode record was expected".into(),
            ));
        }
        let r: EpisodeRecord = serde_json::from_str(line).map_err(|e| {
            if !newline {
                corrupt(
                    no,
                    format!(
                        "incomplete last record ({e}): the file is truncated; rerun the evaluation"
                    ),
                )
            } else {
                corrupt(no, format!("not a valid episode record: {e}"))
            }
        })?;
        if r.actions.len() != r.steps || (!r.skills.is_empty() && r.skills.len() != r.steps) {
            return Err(corrupt(
                no,
                format!(
                    "episode {} has {} steps but {} actions and {} skills",
                    r.index,
                    r.steps,
                    r.actions.len(),
                    r.skills.len()
                ),
            ));
        }
        if !r.ret.is_finite() {
            return Err(corrupt(
                no,
                format!("episode {}: non-finite return", r.index),
            ));
        }
        out.push(r);
    }
    if out.is_empty() {
        return Err(corrupt(
            1,
            "the file holds no episode records (an empty evaluation file); rerun `lcsd eval --out`"
                .into(),
        ));
    }
    Ok(out)
}

/// Reads a `summary.json`, and its episodes from `episodes.jsonl` beside it when that exists.
pub fn read_summary(path: &Path) -> Result<EvalSummary> {
    let text = crate::limits::read_json_file_bounded(path)
        .map_err(EvalError::io(path, "reading the summary"))?;
    let mut s: EvalSummary = serde_json::from_str(&text).map_err(|e| EvalError::Corrupt {
        path: path.to_path_buf(),
        line: e.line(),
        message: format!("not a valid evaluation summary: {e}"),
    })?;
    if s.format != SUMMARY_FORMAT || s.version != SUMMARY_VERSION {
        return Err(EvalError::Corrupt {
            path: path.to_path_buf(),
            line: 1,
            message: format!(
                "format {:?} version {} (expected {SUMMARY_FORMAT:?} version {SUMMARY_VERSION})",
                s.format, s.version
            ),
        });
    }
    let episodes = path.with_file_name(EPISODES_FILE);
    if episodes.exists() {
        s.records = read_episodes(&episodes)?;
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(i: usize) -> EpisodeRecord {
        EpisodeRecord {
            index: i,
            seed: 10 + i as u64,
            instruction: "go to the red ball".into(),
            rephrased: None,
            success: i.is_multiple_of(2),
            outcome: if i.is_multiple_of(2) {
                Outcome::Success
            } else {
                Outcome::Truncated
            },
            steps: 2,
            ret: 0.5,
            max_steps: 64,
            skills: vec![SkillId(1), SkillId(i as u32 % 3)],
            actions: vec![2, 0],
        }
    }

    #[test]
    fn episodes_roundtrip_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("episodes.jsonl");
        let mut text = String::new();
        for i in 0..3 {
            text.push_str(&serde_json::to_string(&record(i)).unwrap());
            text.push('\n');
        }
        std::fs::write(&p, &text).unwrap();
        let back = read_episodes(&p).unwrap();
        assert_eq!(back, (0..3).map(record).collect::<Vec<_>>());
        assert!(text.contains("\"return\":0.5"), "{text}");

        // Truncated in the middle of the last line.
        std::fs::write(&p, &text[..text.len() - 20]).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(
            e.contains("episodes.jsonl:3: incomplete last record"),
            "{e}"
        );
        assert!(e.contains("truncated"), "{e}");
        // A corrupt line in the middle.
        let bad = text.replacen("\"seed\":11", "\"seed\":\"x\"", 1);
        std::fs::write(&p, &bad).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(
            e.contains("episodes.jsonl:2: not a valid episode record"),
            "{e}"
        );
        // Inconsistent lengths.
        let mut r = record(0);
        r.steps = 5;
        std::fs::write(&p, serde_json::to_string(&r).unwrap() + "\n").unwrap();
        assert!(read_episodes(&p)
            .unwrap_err()
            .to_string()
            .contains(":1: episode 0 has 5 steps"));
        // Empty.
        std::fs::write(&p, "").unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains(":1: the file holds no episode records"), "{e}");
        // Missing.
        let e = read_episodes(&dir.path().join("nope.jsonl")).unwrap_err();
        assert!(matches!(e, EvalError::Io { .. }));
    }

    /// Issue 10 item 9: `episodes.jsonl` is read one bounded line at a time: a device without
    /// end (a symlink to `/dev/zero`) and a file whose second line is over the limit are refused
    /// quickly, naming the file, the line, the limit and its constant; blank lines keep their
    /// old meaning.
    #[test]
    fn episodes_file_is_read_in_bounded_lines_item9() {
        use crate::limits::MAX_LINE_BYTES;
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("zero.jsonl");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = read_episodes(&zero).unwrap_err().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(
            e.contains(
                "zero.jsonl:1: line longer than 16777216 bytes (MAX_LINE_BYTES in lcsd::limits)"
            ),
            "{e}"
        );
        let p = dir.path().join("episodes.jsonl");
        let mut text = serde_json::to_string(&record(0)).unwrap();
        text.push('\n');
        text.push_str(&" ".repeat(MAX_LINE_BYTES + 1));
        text.push('\n');
        std::fs::write(&p, &text).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(
            e.contains("episodes.jsonl:2: line longer than") && e.contains("MAX_LINE_BYTES"),
            "{e}"
        );
        // Exactly at the limit is a line like any other (here: blank after a record).
        text.truncate(text.len() - 2);
        text.push('\n');
        std::fs::write(&p, &text).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl:2: empty line"), "{e}");
        // Blank lines before a record, and a file of blank lines only.
        let one = serde_json::to_string(&record(0)).unwrap();
        std::fs::write(&p, format!("\n \n{one}\n")).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl:1: empty line"), "{e}");
        std::fs::write(&p, "\n \n").unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains(":1: the file holds no episode records"), "{e}");
        // A line that is not UTF-8, and CRLF line ends (read as before).
        let mut bytes = format!("{one}\n").into_bytes();
        bytes.extend_from_slice(b"\xff\xfe\n");
        std::fs::write(&p, &bytes).unwrap();
        let e = read_episodes(&p).unwrap_err().to_string();
        assert!(e.contains("episodes.jsonl:2: not UTF-8"), "{e}");
        std::fs::write(&p, format!("{one}\r\n{one}\r\n")).unwrap();
        assert_eq!(read_episodes(&p).unwrap().len(), 2);
    }

    #[test]
    fn caps_count_successes_within_the_cap() {
        let mut recs: Vec<EpisodeRecord> = (0..4).map(record).collect();
        // Successes: episodes 0 (2 steps) and 2; make episode 2 long.
        recs[2].steps = 50;
        recs[2].actions = vec![2; 50];
        recs[2].skills = vec![SkillId(0); 50];
        let level = cap_result(&recs, None);
        assert_eq!(
            (level.cap.as_str(), level.successes, level.episodes),
            ("level", 2, 4)
        );
        assert_eq!(level.success_rate, 0.5);
        assert_eq!(level.mean_steps_success, Some(26.0));
        assert_eq!(level.ci95, {
            let (a, b) = wilson(2, 4, Z_95);
            [a, b]
        });
        // A cap of 10 steps keeps episode 0 only; a cap equal to the length keeps both.
        let lisa = cap_result(&recs, Some(10));
        assert_eq!(
            (lisa.cap.as_str(), lisa.steps, lisa.successes),
            ("lisa", Some(10), 1)
        );
        assert_eq!(lisa.mean_steps_success, Some(2.0));
        assert_eq!(cap_result(&recs, Some(50)).successes, 2);
        assert_eq!(cap_result(&recs, Some(1)).mean_steps_success, None);
        assert_eq!(cap_result(&[], None).success_rate, 0.0);
    }

    #[test]
    fn old_records_load_and_rephrased_is_optional() {
        let r = record(0);
        let line = serde_json::to_string(&r).unwrap();
        assert!(!line.contains("rephrased"), "{line}");
        let mut r2 = record(1);
        r2.rephrased = Some("walk to the red sphere".into());
        let line2 = serde_json::to_string(&r2).unwrap();
        assert!(line2.contains("\"rephrased\":\"walk to the red sphere\""));
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&line2).unwrap(), r2);
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&line).unwrap(), r);
    }

    #[test]
    fn stats_of_records() {
        let recs: Vec<EpisodeRecord> = (0..3).map(record).collect();
        let (cs, map) = skill_stats(&recs, 4, &StopWords::for_level(Level::GoToSeq)).unwrap();
        assert_eq!(cs.counts, vec![1, 4, 1, 0]);
        assert_eq!(cs.dead, vec![3]);
        assert_eq!(map.words, vec!["ball", "red"]);
        assert_eq!(map.count(1, "red"), 4);
    }

    /// Issue 10 item 12: a skill outside the codebook is refused, naming it and num_codes.
    #[test]
    fn skills_outside_the_codebook_are_refused_item12() {
        let recs: Vec<EpisodeRecord> = (0..3).map(record).collect();
        let top = recs
            .iter()
            .flat_map(|r| r.skills.iter().map(|s| s.0 as usize))
            .max()
            .unwrap();
        let stop = StopWords::for_level(Level::GoToSeq);
        assert!(skill_stats(&recs, top + 1, &stop).is_ok());
        let e = skill_stats(&recs, top, &stop).unwrap_err().to_string();
        assert!(
            e.contains(&format!("selects skill {top}"))
                && e.contains(&format!("num_codes = {top}")),
            "{e}"
        );
    }
}
