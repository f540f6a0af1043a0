//! Dataset statistics: [`DatasetInfo::compute`] summarises a [`Dataset`] (lengths, success,
//! actions, instructions and their templates) for a text report ([`Display`](std::fmt::Display))
//! or JSON ([`Serialize`]).

use std::collections::HashMap;
use std::fmt;

use serde::Serialize;

use super::dataset::Dataset;
use super::episode::{ACTION_NAMES, NUM_ACTIONS};
use crate::env::babyai::Level;

/// How many templates the report keeps.
pub const TOP_TEMPLATES: usize = 20;

/// About how many bins the length histogram has (at most this many).
pub const LENGTH_BINS: usize = 10;

/// The connectives counted by [`DatasetInfo`], as they appear in BabyAI missions.
pub const CONNECTIVES: [&str; 3] = [", then", " after you ", " and "];

/// Summary statistics of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetInfo {
    /// The dataset directory.
    pub dir: String,
    /// Level of every episode.
    pub level: Level,
    /// What produced the demonstrations.
    pub generator: String,
    /// Hex SHA-256 of the data file (as the manifest records it).
    pub data_sha256: String,
    /// Number of episodes.
    pub episodes: usize,
    /// Number of steps over all episodes.
    pub steps: usize,
    /// Number of successful episodes.
    pub successes: usize,
    /// `successes / episodes` (0 for an empty dataset).
    pub success_rate: f64,
    /// Number of distinct level seeds.
    pub distinct_seeds: u64,
    /// Evaluation seed range `[start, end)` from the manifest's policy.
    pub eval_seeds: [u64; 2],
    /// Episode length distribution.
    pub length: LengthStats,
    /// Number of distinct instructions.
    pub distinct_instructions: usize,
    /// Number of distinct instruction templates.
    pub distinct_templates: usize,
    /// The most frequent templates (at most [`TOP_TEMPLATES`]), most frequent first.
    pub templates: Vec<TemplateCount>,
    /// Count of each action over all steps, in action order.
    pub actions: Vec<ActionCount>,
    /// Counts of each of [`CONNECTIVES`].
    pub connectives: Vec<ConnectiveCount>,
}

/// Distribution of episode lengths (steps). Quantiles interpolate linearly between order
/// statistics (NumPy's default); all fields are 0 for an empty dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LengthStats {
    /// Shortest episode.
    pub min: usize,
    /// 10th percentile.
    pub p10: f64,
    /// Median.
    pub median: f64,
    /// Mean.
    pub mean: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Longest episode.
    pub max: usize,
    /// Equal-width bins covering `min..=max`.
    pub histogram: Vec<LengthBin>,
}

/// One histogram bin: episodes with `lo <= length <= hi`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LengthBin {
    /// Smallest length in the bin.
    pub lo: usize,
    /// Largest length in the bin (inclusive).
    pub hi: usize,
    /// Episodes in the bin.
    pub count: usize,
}

/// An instruction template and the number of episodes whose instruction has it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TemplateCount {
    /// The template, e.g. `"go to OBJ, then pick up OBJ"`.
    pub template: String,
    /// Episodes.
    pub count: usize,
}

/// How often one action was taken.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ActionCount {
    /// Action id.
    pub action: u8,
    /// MiniGrid name.
    pub name: &'static str,
    /// Steps taking this action.
    pub count: usize,
    /// `count / steps`.
    pub fraction: f64,
}

/// How often a connective occurs in the instructions.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ConnectiveCount {
    /// The connective, e.g. `", then"`.
    pub connective: &'static str,
    /// Episodes whose instruction contains it.
    pub episodes: usize,
    /// Occurrences over all episodes' instructions.
    pub occurrences: usize,
}

impl DatasetInfo {
    /// Computes the statistics of `ds`.
    pub fn compute(ds: &Dataset) -> DatasetInfo {
        let m = ds.manifest();
        let episodes = ds.len_episodes();
        let steps = ds.len_steps();
        let successes = ds.successes().iter().filter(|&&s| s).count();

        let lengths: Vec<usize> = ds
            .episode_offsets()
            .windows(2)
            .map(|w| w[1] - w[0])
            .collect();

        let mut action_counts = [0usize; NUM_ACTIONS];
        for &a in ds.actions() {
            if let Some(c) = action_counts.get_mut(usize::from(a)) {
                *c += 1;
            }
        }

        let instructions = ds.instructions();
        let mut templates: HashMap<String, usize> = HashMap::new();
        let mut connectives: Vec<ConnectiveCount> = CONNECTIVES
            .iter()
            .map(|&c| ConnectiveCount {
                connective: c,
                episodes: 0,
                occurrences: 0,
            })
            .collect();
        for &(text, count) in &instructions {
            *templates.entry(instruction_template(text)).or_default() += count;
            for c in &mut connectives {
                let k = text.matches(c.connective).count();
                if k > 0 {
                    c.episodes += count;
                    c.occurrences += k * count;
                }
            }
        }
        let distinct_templates = templates.len();
        let mut templates: Vec<TemplateCount> = templates
            .into_iter()
            .map(|(template, count)| TemplateCount { template, count })
            .collect();
        templates.sort_unstable_by(|a, b| b.count.cmp(&a.count).then(a.template.cmp(&b.template)));
        templates.truncate(TOP_TEMPLATES);

        DatasetInfo {
            dir: ds.dir().display().to_string(),
            level: m.level,
            generator: m.generator.clone(),
            data_sha256: m.data_sha256.clone(),
            episodes,
            steps,
            successes,
            success_rate: ratio(successes, episodes),
            distinct_seeds: m.seeds.count,
            eval_seeds: [m.eval_seed_policy.start, m.eval_seed_policy.end],
            length: LengthStats::compute(lengths),
            distinct_instructions: instructions.len(),
            distinct_templates,
            templates,
            actions: action_counts
                .iter()
                .enumerate()
                .map(|(i, &count)| ActionCount {
                    action: i as u8,
                    name: ACTION_NAMES[i],
                    count,
                    fraction: ratio(count, steps),
                })
                .collect(),
            connectives,
        }
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

impl LengthStats {
    /// Statistics of `lengths` (any order).
    pub fn compute(mut lengths: Vec<usize>) -> LengthStats {
        lengths.sort_unstable();
        let (Some(&min), Some(&max)) = (lengths.first(), lengths.last()) else {
            return LengthStats {
                min: 0,
                p10: 0.0,
                median: 0.0,
                mean: 0.0,
                p90: 0.0,
                max: 0,
                histogram: Vec::new(),
            };
        };
        let span = max - min + 1;
        let width = span.div_ceil(LENGTH_BINS).max(1);
        let bins = span.div_ceil(width);
        let mut histogram: Vec<LengthBin> = (0..bins)
            .map(|k| LengthBin {
                lo: min + k * width,
                hi: (min + (k + 1) * width - 1).min(max),
                count: 0,
            })
            .collect();
        for &l in &lengths {
            if let Some(b) = histogram.get_mut((l - min) / width) {
                b.count += 1;
            }
        }
        LengthStats {
            min,
            p10: quantile(&lengths, 0.1),
            median: quantile(&lengths, 0.5),
            mean: lengths.iter().sum::<usize>() as f64 / lengths.len() as f64,
            p90: quantile(&lengths, 0.9),
            max,
            histogram,
        }
    }
}

/// The `q` quantile of non-empty `sorted`, interpolating linearly (NumPy's default).
fn quantile(sorted: &[usize], q: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return 0.0;
    }
    let pos = q.clamp(0.0, 1.0) * (n - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(n - 1);
    let (a, b) = (sorted[lo] as f64, sorted[hi] as f64);
    a + (pos - lo as f64) * (b - a)
}

const ARTICLES: [&str; 3] = ["the", "a", "an"];
const COLOURS: [&str; 6] = ["red", "green", "blue", "purple", "yellow", "grey"];
/// Object types; BabyAI says "object" when the type is unspecified.
const OBJECTS: [&str; 5] = ["ball", "box", "key", "door", "object"];
const LOCATIONS: [&[&str]; 4] = [
    &["in", "front", "of", "you"],
    &["behind", "you"],
    &["on", "your", "left"],
    &["on", "your", "right"],
];

/// The mission with each object phrase abstracted to `OBJ`: every
/// `the|a [colour] (ball|box|key|door|object)[ in front of you| behind you| on your left| on your right]`
/// becomes `OBJ` (punctuation after the phrase is kept).
///
/// `"go to the red ball, then pick up a blue key on your left"` becomes
/// `"go to OBJ, then pick up OBJ"`.
pub fn instruction_template(mission: &str) -> String {
    let words: Vec<&str> = mission.split(' ').collect();
    let mut out: Vec<String> = Vec::with_capacity(words.len());
    let mut i = 0;
    while i < words.len() {
        match match_object(&words[i..]) {
            Some((consumed, punct)) => {
                out.push(format!("OBJ{punct}"));
                i += consumed;
            }
            None => {
                out.push(words[i].to_string());
                i += 1;
            }
        }
    }
    out.join(" ")
}

/// Splits trailing ASCII punctuation off a word: `"ball,"` gives `("ball", ",")`.
fn split_punct(w: &str) -> (&str, &str) {
    let core = w.trim_end_matches(|c: char| c.is_ascii_punctuation());
    (core, &w[core.len()..])
}

/// If `w` starts with an object phrase: the number of words it spans and its trailing
/// punctuation.
fn match_object<'a>(w: &[&'a str]) -> Option<(usize, &'a str)> {
    if !ARTICLES.contains(w.first()?) {
        return None;
    }
    let mut j = 1;
    if w.get(j).is_some_and(|x| COLOURS.contains(x)) {
        j += 1;
    }
    let (noun, punct) = split_punct(w.get(j)?);
    if !OBJECTS.contains(&noun) {
        return None;
    }
    j += 1;
    if !punct.is_empty() {
        return Some((j, punct));
    }
    let rest = w.get(j..).unwrap_or(&[]);
    for loc in LOCATIONS {
        if let Some(p) = match_words(rest, loc) {
            return Some((j + loc.len(), p));
        }
    }
    Some((j, ""))
}

/// Whether `w` starts with `pattern` (the last word may carry trailing punctuation, returned).
fn match_words<'a>(w: &[&'a str], pattern: &[&str]) -> Option<&'a str> {
    let (last, init) = pattern.split_last()?;
    let words = w.get(..pattern.len())?;
    if words.iter().zip(init).any(|(a, b)| a != b) {
        return None;
    }
    let (core, punct) = split_punct(words.last()?);
    (core == *last).then_some(punct)
}

/// Width of the histogram bars in the text report.
const BAR: usize = 30;

fn bar(count: usize, max: usize) -> String {
    let n = if max == 0 {
        0
    } else {
        (count * BAR).div_ceil(max)
    };
    "#".repeat(n)
}

impl fmt::Display for DatasetInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Dataset {}", self.dir)?;
        writeln!(f, "  {:<22}{}", "level", self.level.gym_id())?;
        writeln!(f, "  {:<22}{}", "generator", self.generator)?;
        writeln!(f, "  {:<22}{}", "data sha256", self.data_sha256)?;
        writeln!(f, "  {:<22}{}", "episodes", self.episodes)?;
        writeln!(f, "  {:<22}{}", "steps", self.steps)?;
        writeln!(
            f,
            "  {:<22}{} ({:.2}%)",
            "successes",
            self.successes,
            100.0 * self.success_rate
        )?;
        writeln!(f, "  {:<22}{}", "distinct seeds", self.distinct_seeds)?;
        writeln!(
            f,
            "  {:<22}{}..{}",
            "evaluation seeds", self.eval_seeds[0], self.eval_seeds[1]
        )?;
        writeln!(
            f,
            "  {:<22}{}",
            "distinct instructions", self.distinct_instructions
        )?;
        writeln!(
            f,
            "  {:<22}{}",
            "distinct templates", self.distinct_templates
        )?;

        let l = &self.length;
        writeln!(f)?;
        writeln!(f, "Episode length (steps)")?;
        writeln!(
            f,
            "  min {}  p10 {:.1}  median {:.1}  mean {:.1}  p90 {:.1}  max {}",
            l.min, l.p10, l.median, l.mean, l.p90, l.max
        )?;
        let hmax = l.histogram.iter().map(|b| b.count).max().unwrap_or(0);
        let w = l.max.to_string().len();
        let cw = hmax.to_string().len();
        for b in &l.histogram {
            writeln!(
                f,
                "  {:>w$} - {:>w$}  {:>cw$}  {}",
                b.lo,
                b.hi,
                b.count,
                bar(b.count, hmax)
            )?;
        }

        writeln!(f)?;
        writeln!(f, "Actions")?;
        let amax = self.actions.iter().map(|a| a.count).max().unwrap_or(0);
        let cw = amax.to_string().len();
        for a in &self.actions {
            writeln!(
                f,
                "  {} {:<8} {:>cw$}  {:>6.2}%  {}",
                a.action,
                a.name,
                a.count,
                100.0 * a.fraction,
                bar(a.count, amax)
            )?;
        }

        writeln!(f)?;
        writeln!(f, "Connectives")?;
        for c in &self.connectives {
            writeln!(
                f,
                "  {:<14}{:>8} episodes {:>8} occurrences",
                format!("{:?}", c.connective),
                c.episodes,
                c.occurrences
            )?;
        }

        writeln!(f)?;
        writeln!(
            f,
            "Instruction templates (top {} of {})",
            self.templates.len(),
            self.distinct_templates
        )?;
        let cw = self
            .templates
            .first()
            .map_or(1, |t| t.count.to_string().len());
        for t in &self.templates {
            writeln!(
                f,
                "  {:>cw$}  {:>6.2}%  {}",
                t.count,
                100.0 * ratio(t.count, self.episodes),
                t.template
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{episode, write_sample, LEVEL};
    use super::super::{write_dataset, DatasetMeta};
    use super::*;

    #[test]
    fn templates_of_babyai_missions() {
        let cases = [
            (
                "go to the red ball, then pick up a blue key on your left",
                "go to OBJ, then pick up OBJ",
            ),
            (
                "put the grey box next to a door after you open the yellow door",
                "put OBJ next to OBJ after you open OBJ",
            ),
            (
                "pick up a key and go to the purple ball behind you",
                "pick up OBJ and go to OBJ",
            ),
            ("go to the red ball", "go to OBJ"),
            ("open the door on your right", "open OBJ"),
            ("go to a purple object in front of you", "go to OBJ"),
            (
                "pick up the green key behind you, then go to a box",
                "pick up OBJ, then go to OBJ",
            ),
            (
                "open a door on your left, then put the key in front of you next to a grey ball",
                "open OBJ, then put OBJ next to OBJ",
            ),
            (
                "put a ball next to the blue box and open the red door after you pick up a key on your right",
                "put OBJ next to OBJ and open OBJ after you pick up OBJ",
            ),
            // Not object phrases: left alone.
            ("go to the", "go to the"),
            ("go to the red", "go to the red"),
            ("turn on your left", "turn on your left"),
            ("", ""),
        ];
        for (mission, template) in cases {
            assert_eq!(instruction_template(mission), template, "{mission:?}");
        }
    }

    #[test]
    fn length_stats_exact() {
        let s = LengthStats::compute((1..=100).rev().collect());
        assert_eq!((s.min, s.max), (1, 100));
        assert!((s.p10 - 10.9).abs() < 1e-9, "{}", s.p10);
        assert!((s.median - 50.5).abs() < 1e-9);
        assert!((s.mean - 50.5).abs() < 1e-9);
        assert!((s.p90 - 90.1).abs() < 1e-9, "{}", s.p90);
        assert_eq!(s.histogram.len(), 10);
        assert!(s
            .histogram
            .iter()
            .all(|b| b.count == 10 && b.hi - b.lo == 9));
        assert_eq!((s.histogram[0].lo, s.histogram[9].hi), (1, 100));

        // 23 distinct lengths: bins of width 3, the last one partial.
        let s = LengthStats::compute((10..33).collect());
        assert_eq!(s.histogram.len(), 8);
        assert_eq!(
            s.histogram[7],
            LengthBin {
                lo: 31,
                hi: 32,
                count: 2
            }
        );
        assert_eq!(s.histogram.iter().map(|b| b.count).sum::<usize>(), 23);

        let s = LengthStats::compute(vec![7, 7, 7]);
        assert_eq!(
            s.histogram,
            vec![LengthBin {
                lo: 7,
                hi: 7,
                count: 3
            }]
        );
        assert_eq!((s.p10, s.median, s.p90), (7.0, 7.0, 7.0));
    }

    #[test]
    fn info_of_synthetic_dataset() {
        let d = tempfile::tempdir().unwrap();
        write_sample(d.path());
        let ds = Dataset::open(d.path()).unwrap();
        let info = DatasetInfo::compute(&ds);
        assert_eq!(info.level, Level::GoToSeq);
        assert_eq!(info.generator, "expert-bot");
        assert_eq!((info.episodes, info.steps, info.successes), (5, 15, 3));
        assert!((info.success_rate - 0.6).abs() < 1e-12);
        assert_eq!(info.distinct_seeds, 5);
        // Lengths 3, 5, 1, 4, 2.
        let l = &info.length;
        assert_eq!((l.min, l.max), (1, 5));
        assert!((l.p10 - 1.4).abs() < 1e-9);
        assert!((l.median - 3.0).abs() < 1e-9);
        assert!((l.mean - 3.0).abs() < 1e-9);
        assert!((l.p90 - 4.6).abs() < 1e-9);
        assert_eq!(l.histogram.len(), 5);
        assert!(l.histogram.iter().all(|b| b.count == 1 && b.lo == b.hi));
        // Actions (ep + t) % 7.
        let counts: Vec<usize> = info.actions.iter().map(|a| a.count).collect();
        assert_eq!(counts, vec![1, 2, 3, 2, 3, 3, 1]);
        let names: Vec<&str> = info.actions.iter().map(|a| a.name).collect();
        assert_eq!(names, ACTION_NAMES);
        assert!((info.actions[2].fraction - 0.2).abs() < 1e-12);
        assert_eq!(info.distinct_instructions, 4);
        assert_eq!(info.distinct_templates, 4);
        let t: Vec<(&str, usize)> = info
            .templates
            .iter()
            .map(|t| (t.template.as_str(), t.count))
            .collect();
        assert_eq!(
            t,
            vec![
                ("go to OBJ, then pick up OBJ", 2),
                ("aller à la boule rouge", 1),
                ("pick up OBJ and go to OBJ", 1),
                ("put OBJ next to OBJ after you open OBJ", 1),
            ]
        );
        let c: Vec<(&str, usize, usize)> = info
            .connectives
            .iter()
            .map(|c| (c.connective, c.episodes, c.occurrences))
            .collect();
        assert_eq!(
            c,
            vec![(", then", 2, 2), (" after you ", 1, 1), (" and ", 1, 1)]
        );

        let text = info.to_string();
        for part in [
            "level                 BabyAI-GoToSeq-v0",
            "episodes              5",
            "successes             3 (60.00%)",
            "min 1  p10 1.4  median 3.0  mean 3.0  p90 4.6  max 5",
            "2 forward  3   20.00%",
            "go to OBJ, then pick up OBJ",
            "\", then\"",
        ] {
            assert!(text.contains(part), "report lacks {part:?}:\n{text}");
        }

        let json = serde_json::to_value(&info).unwrap();
        assert_eq!(json["episodes"], 5);
        assert_eq!(json["length"]["histogram"][0]["count"], 1);
        assert_eq!(json["actions"][6]["name"], "done");
        assert_eq!(
            json["templates"][0]["template"],
            "go to OBJ, then pick up OBJ"
        );
    }

    #[test]
    fn templates_are_capped() {
        let d = tempfile::tempdir().unwrap();
        let eps: Vec<_> = (0..30)
            .map(|i| {
                episode(
                    i,
                    i as u64,
                    &format!("say word{i} to the red ball"),
                    1,
                    true,
                )
            })
            .collect();
        write_dataset(d.path(), &DatasetMeta::new(LEVEL, "bot"), &eps).unwrap();
        let info = DatasetInfo::compute(&Dataset::open(d.path()).unwrap());
        assert_eq!(info.distinct_templates, 30);
        assert_eq!(info.templates.len(), TOP_TEMPLATES);
        assert_eq!(info.templates[0].template, "say word0 to OBJ");
    }
}
