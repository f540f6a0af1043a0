//! Rephrased instructions (`lcsd eval --rephrase FILE`): words or phrases of each instruction are
//! replaced before the policy sees it, while the level's own mission and verifier still judge
//! success. The BabyAI counterpart of the paper's LORel "unseen verb / unseen noun" columns.
//!
//! **File format.** UTF-8 text, one rule per line, `FROM => TO`:
//!
//! ```text
//! # verbs
//! pick up => grab
//! go to   => walk to
//! # nouns
//! ball    => sphere
//! ```
//!
//! * Blank lines and lines whose first non-blank character is `#` are ignored.
//! * `FROM` is one or more words (letters and digits, separated by blanks); it matches whole
//!   words of the instruction, case-insensitively, with any run of blanks between its words.
//!   `ball` matches "the red ball," but not "balls".
//! * `TO` is any non-empty text; it is inserted as written.
//! * Rules apply in one left-to-right pass, the longest `FROM` first (most words, then most
//!   characters) at each position; replaced text is not rewritten again, so `a => b` and
//!   `b => a` swap the two words.
//! * A line without `=>`, an empty side, a `FROM` with other characters than letters, digits
//!   and blanks, or the same `FROM` twice is an error `FILE:LINE: problem`; so is a file
//!   without rules.

use super::error::{EvalError, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One `FROM => TO` line.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RephraseRule {
    /// The words replaced, in lower case, single-spaced.
    pub from: String,
    /// The replacement, as written.
    pub to: String,
    /// Line of the rule in its file (1-based).
    pub line: usize,
}

/// A rephrase table (see the module documentation for the format).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rephrase {
    /// The file the table came from.
    pub file: String,
    /// The rules in file order.
    pub rules: Vec<RephraseRule>,
}

/// A word of an instruction: its byte range and lower-case text.
struct Word {
    start: usize,
    end: usize,
    lower: String,
}

fn words_of(text: &str) -> Vec<Word> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, c) in text.char_indices() {
        match (c.is_alphanumeric(), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push(Word {
                    start: s,
                    end: i,
                    lower: text[s..i].to_lowercase(),
                });
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(Word {
            start: s,
            end: text.len(),
            lower: text[s..].to_lowercase(),
        });
    }
    out
}

impl Rephrase {
    /// Reads and parses `path` (at most [`crate::limits::MAX_CONFIG_FILE_BYTES`]).
    pub fn load(path: &Path) -> Result<Rephrase> {
        let text = crate::limits::read_to_string_bounded(
            path,
            crate::limits::MAX_CONFIG_FILE_BYTES,
            "MAX_CONFIG_FILE_BYTES",
        )
        .map_err(EvalError::io(path, "reading the rephrase file"))?;
        Rephrase::parse(&text, path)
    }

    /// Parses the text of a rephrase file; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Rephrase> {
        let bad = |line: usize, message: String| EvalError::Corrupt {
            path: PathBuf::from(path),
            line,
            message,
        };
        let mut rules: Vec<RephraseRule> = Vec::new();
        for (k, raw) in text.lines().enumerate() {
            let no = k + 1;
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((from, to)) = line.split_once("=>") else {
                return Err(bad(
                    no,
                    format!("'{line}': expected `WORDS => REPLACEMENT`"),
                ));
            };
            let (from, to) = (from.trim(), to.trim());
            if from.is_empty() || to.is_empty() {
                return Err(bad(
                    no,
                    format!(
                        "'{line}': the {} side of `=>` is empty",
                        if from.is_empty() { "left" } else { "right" }
                    ),
                ));
            }
            if to.contains("=>") {
                return Err(bad(no, format!("'{line}': more than one `=>`")));
            }
            if let Some(c) = from
                .chars()
                .find(|c| !(c.is_alphanumeric() || c.is_whitespace()))
            {
                return Err(bad(
                    no,
                    format!(
                        "'{from}': the left side holds '{c}'; it must be words (letters and digits) separated by blanks, matched as whole words"
                    ),
                ));
            }
            let from: String = from
                .split_whitespace()
                .map(str::to_lowercase)
                .collect::<Vec<_>>()
                .join(" ");
            if let Some(prev) = rules.iter().find(|r| r.from == from) {
                return Err(bad(
                    no,
                    format!("'{from}' already has a rule on line {}", prev.line),
                ));
            }
            rules.push(RephraseRule {
                from,
                to: to.to_string(),
                line: no,
            });
        }
        if rules.is_empty() {
            return Err(bad(
                1,
                "no rules: the file holds no `WORDS => REPLACEMENT` line".into(),
            ));
        }
        Ok(Rephrase {
            file: path.display().to_string(),
            rules,
        })
    }

    /// The rules as they are tried at each position: most words first, then the longest text,
    /// then file order.
    fn ordered(&self) -> Vec<(Vec<&str>, &RephraseRule)> {
        let mut v: Vec<(Vec<&str>, &RephraseRule)> = self
            .rules
            .iter()
            .map(|r| (r.from.split(' ').collect(), r))
            .collect();
        v.sort_by(|a, b| {
            b.0.len()
                .cmp(&a.0.len())
                .then(b.1.from.len().cmp(&a.1.from.len()))
                .then(a.1.line.cmp(&b.1.line))
        });
        v
    }

    /// `instruction` with the rules applied (see the module documentation).
    pub fn apply(&self, instruction: &str) -> String {
        let rules = self.ordered();
        let words = words_of(instruction);
        let mut out = String::with_capacity(instruction.len() + 16);
        let mut copied = 0; // bytes of `instruction` already handled
        let mut i = 0;
        'words: while i < words.len() {
            for (parts, rule) in &rules {
                let n = parts.len();
                if i + n > words.len() {
                    continue;
                }
                let matched = (0..n).all(|j| words[i + j].lower == parts[j])
                    && (1..n).all(|j| {
                        instruction[words[i + j - 1].end..words[i + j].start]
                            .chars()
                            .all(char::is_whitespace)
                    });
                if matched {
                    out.push_str(&instruction[copied..words[i].start]);
                    out.push_str(&rule.to);
                    copied = words[i + n - 1].end;
                    i += n;
                    continue 'words;
                }
            }
            i += 1;
        }
        out.push_str(&instruction[copied..]);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> Rephrase {
        Rephrase::parse(text, Path::new("r.txt")).unwrap()
    }

    fn err(text: &str) -> String {
        Rephrase::parse(text, Path::new("r.txt"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn whole_words_longest_first_case_insensitive() {
        let t = table(
            "# comment\n\npick up => grab\nball => sphere\nup => UP\n  Go   To => walk to\nbox => crate\n",
        );
        assert_eq!(t.rules.len(), 5);
        assert_eq!(t.rules[3].from, "go to");
        assert_eq!(t.rules[3].line, 6);
        assert_eq!(
            t.apply("pick up the red ball, then go to a box"),
            "grab the red sphere, then walk to a crate"
        );
        // "up" alone is its own rule; "pick up" wins where both match.
        assert_eq!(t.apply("pick up"), "grab");
        assert_eq!(t.apply("look up"), "look UP");
        // Whole words only, any case, blanks inside a phrase.
        assert_eq!(t.apply("balls and BALL"), "balls and sphere");
        assert_eq!(t.apply("Pick  Up the boxes"), "grab the boxes");
        // No match across punctuation.
        assert_eq!(t.apply("pick, up"), "pick, UP");
        // Unchanged text and the empty string.
        assert_eq!(t.apply("open the door"), "open the door");
        assert_eq!(t.apply(""), "");
    }

    #[test]
    fn one_pass_swaps() {
        let t = table("red => blue\nblue => red\n");
        assert_eq!(
            t.apply("the red key and the blue ball"),
            "the blue key and the red ball"
        );
    }

    #[test]
    fn bad_files_name_the_line() {
        assert!(err("").contains("r.txt:1: no rules"), "{}", err(""));
        assert!(err("# only a comment\n\n").contains("r.txt:1: no rules"));
        assert!(err("ball => sphere\nkey token\n").contains("r.txt:2: 'key token': expected"));
        assert!(err("\n => sphere\n").contains("r.txt:2:"));
        assert!(err("\n => sphere\n").contains("left side"));
        assert!(err("ball =>  \n").contains("r.txt:1:"));
        assert!(err("ball =>  \n").contains("right side"));
        assert!(err("a => b => c\n").contains("more than one"));
        assert!(err("ball, => x\n").contains("r.txt:1:"));
        let e = err("ball => sphere\n\nBall => orb\n");
        assert!(
            e.contains("r.txt:3: 'ball' already has a rule on line 1"),
            "{e}"
        );
        let e = Rephrase::load(Path::new("/no/such/rephrase.txt")).unwrap_err();
        assert!(matches!(e, EvalError::Io { .. }));
    }

    /// Issue 10 item 9: a rephrase file is read through a bound: a device without end is cut
    /// off, a large file refused from its size, each naming the file and the constant.
    #[test]
    fn rephrase_file_is_bounded_item9() {
        let dir = tempfile::tempdir().unwrap();
        let zero = dir.path().join("zero.txt");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let t0 = std::time::Instant::now();
        let e = Rephrase::load(&zero).unwrap_err().to_string();
        assert!(t0.elapsed().as_secs() < 10, "{:?}", t0.elapsed());
        assert!(
            e.contains("zero.txt") && e.contains("4 MiB") && e.contains("MAX_CONFIG_FILE_BYTES"),
            "{e}"
        );
        let big = dir.path().join("big.txt");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(1 << 40)
            .unwrap();
        let e = Rephrase::load(&big).unwrap_err().to_string();
        assert!(
            e.contains("big.txt") && e.contains("MAX_CONFIG_FILE_BYTES"),
            "{e}"
        );
        let ok = dir.path().join("ok.txt");
        std::fs::write(&ok, "ball => sphere\n").unwrap();
        assert_eq!(Rephrase::load(&ok).unwrap().apply("the ball"), "the sphere");
    }
}
