//! `compare PATH` and `export compare PATH.png`: a second checkpoint beside the loaded one, both
//! measured on the loaded dataset ([`crate::eval::dataset_report_of`]): codebook usage,
//! perplexity, the words that mark each code and the reconstruction's retrieval, in two columns.
//! Pairs whose comparison would mean nothing (other levels, other text encoders) are refused
//! with [`crate::report::comparable`]'s reason.

use super::error::{Result as R, SessionError};
use super::export::check_png_path;
use super::state::Session;
use crate::checkpoint::{Checkpoint, CheckpointMeta};
use crate::env::babyai::Level;
use crate::eval::{DatasetReport, MapNorm, Retrieval};
use crate::report::CompareColumn;
use serde::Serialize;
use std::fmt;
use std::path::Path;
use std::sync::Arc;

/// Words listed per code.
const CODE_WORDS: usize = 3;
/// Codes per column the lines list (the JSON has them all).
const CODE_LINES: usize = 8;

/// The words that mark one code: the highest lift (P(word | code) / P(word)) among the words
/// seen with it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CodeMark {
    pub code: usize,
    /// Dataset steps with this code in force.
    pub steps: u64,
    /// (word, lift), highest first.
    pub words: Vec<(String, f64)>,
}

/// One checkpoint's column of a comparison.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareSide {
    pub checkpoint: String,
    pub method: String,
    pub iteration: u64,
    /// Selections of each code on the dataset.
    pub counts: Vec<u64>,
    pub codes_used: usize,
    pub perplexity: f64,
    /// Share of the steps the most used code carries.
    pub top_share: f64,
    pub dead: Vec<u32>,
    pub mi_bits: f64,
    /// The used codes, most used first, with their marking words.
    pub codes: Vec<CodeMark>,
    /// Reconstruction of every episode's instruction from its skills (`None`: no decoder).
    pub retrieval: Option<Retrieval>,
}

/// `compare PATH`: the loaded checkpoint (first column) and PATH (second) on the loaded data.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareReport {
    pub data: String,
    /// Written as the gym id.
    pub level: Level,
    pub episodes: usize,
    pub steps: usize,
    /// Distinct instructions: the retrieval candidates (chance top-1 is one in this many).
    pub instructions: usize,
    pub columns: Vec<CompareSide>,
    /// The figure's columns, for `export compare` (not in the JSON).
    #[serde(skip)]
    pub figure: Arc<Vec<CompareColumn>>,
}

impl CompareReport {
    /// Chance top-1 and top-5 retrieval among the dataset's instructions.
    pub fn chance(&self) -> (f64, f64) {
        let n = self.instructions.max(1) as f64;
        (1.0 / n, 5f64.min(n) / n)
    }
}

impl CompareSide {
    fn of(r: &DatasetReport) -> R<CompareSide> {
        let (Some(cb), Some(map)) = (&r.codebook, &r.skill_word_map) else {
            return Err(SessionError::Incomparable(format!(
                "{}: a {} checkpoint has no skills",
                r.checkpoint, r.method
            )));
        };
        let lift = map.normalised(MapNorm::Lift);
        let mut used: Vec<usize> = (0..cb.counts.len()).filter(|&k| cb.counts[k] > 0).collect();
        used.sort_by_key(|&k| std::cmp::Reverse(cb.counts[k]));
        let codes = used
            .into_iter()
            .map(|k| {
                let mut words: Vec<(String, f64)> = map
                    .words
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| map.counts.get(k).is_some_and(|row| row[j] > 0))
                    .map(|(j, w)| (w.clone(), lift.get(k).map_or(1.0, |row| row[j])))
                    .collect();
                words.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
                words.truncate(CODE_WORDS);
                CodeMark {
                    code: k,
                    steps: cb.counts[k],
                    words,
                }
            })
            .collect();
        Ok(CompareSide {
            checkpoint: r.checkpoint.clone(),
            method: r.method.clone(),
            iteration: r.train_iteration,
            counts: cb.counts.clone(),
            codes_used: cb.used,
            perplexity: cb.perplexity,
            top_share: cb.top_share,
            dead: cb.dead.clone(),
            mi_bits: r.skill_word_mi_bits.unwrap_or(0.0),
            codes,
            retrieval: r.retrieval,
        })
    }

    /// "codes used 19 of 20 · perplexity 12.26 · largest share 14% · MI 0.312 bits".
    pub fn usage_line(&self) -> String {
        format!(
            "codes used {} of {} · perplexity {:.2} · largest share {:.0}% · MI {:.3} bits",
            self.codes_used,
            self.counts.len(),
            self.perplexity,
            100.0 * self.top_share,
            self.mi_bits
        )
    }

    /// The retrieval line, against chance `(top-1, top-5)`.
    pub fn retrieval_line(&self, chance: (f64, f64)) -> String {
        match &self.retrieval {
            Some(q) => format!(
                "retrieval top-1 {:.1}%, top-5 {:.1}% (chance {:.1}%, {:.1}%) · cosine {:.3}",
                100.0 * q.top1,
                100.0 * q.top5,
                100.0 * chance.0,
                100.0 * chance.1,
                q.cosine
            ),
            None => "retrieval: no skill decoder".into(),
        }
    }
}

impl CodeMark {
    /// "z8  2038 steps  red 3.1×, box 2.0×".
    pub fn line(&self) -> String {
        let words: Vec<String> = self
            .words
            .iter()
            .map(|(w, l)| format!("{w} {l:.1}×"))
            .collect();
        format!(
            "z{:<3} {:>6} steps  {}",
            self.code,
            self.steps,
            words.join(", ")
        )
    }
}

impl fmt::Display for CompareReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "compare on {} ({}, {} episodes, {} steps, {} instructions):",
            self.data, self.level, self.episodes, self.steps, self.instructions
        )?;
        for (side, c) in ["A", "B"].iter().zip(&self.columns) {
            write!(
                f,
                "\n{side}: {} {} (iteration {})",
                c.method, c.checkpoint, c.iteration
            )?;
            write!(f, "\n   {}", c.usage_line())?;
            write!(f, "\n   {}", c.retrieval_line(self.chance()))?;
            for m in c.codes.iter().take(CODE_LINES) {
                write!(f, "\n   {}", m.line())?;
            }
            if c.codes.len() > CODE_LINES {
                write!(f, "\n   … {} more codes", c.codes.len() - CODE_LINES)?;
            }
        }
        Ok(())
    }
}

/// `export compare PATH.png`.
#[derive(Debug, Serialize)]
pub struct CompareExport {
    pub path: String,
    pub columns: usize,
}

impl fmt::Display for CompareExport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "wrote {} ({} checkpoints side by side)",
            self.path, self.columns
        )
    }
}

impl Session {
    /// The last `compare` (until the next `load`).
    pub fn compare_report(&self) -> Option<&CompareReport> {
        self.compare.as_ref()
    }

    pub(super) fn compare(&mut self, other: &Path) -> R<CompareReport> {
        let Some(a) = &self.ckpt else {
            return Err(SessionError::NeedsCheckpoint { what: "compare" });
        };
        let Some(ds) = &self.data else {
            return Err(SessionError::NeedsData { what: "compare" });
        };
        let (b_dir, b_meta) = CheckpointMeta::load(other)?;
        let (na, nb) = (a.dir.display().to_string(), b_dir.display().to_string());
        if let Some(why) = crate::report::comparable((&na, &a.meta), (&nb, &b_meta), ds.level()) {
            return Err(SessionError::Incomparable(why));
        }
        let b = Checkpoint::open(other)?;
        let mut reports = Vec::with_capacity(2);
        for c in [a, &b] {
            reports.push(crate::eval::dataset_report_of(c, ds, ds.dir(), None)?);
        }
        let mut columns = Vec::with_capacity(2);
        let mut figure = Vec::with_capacity(2);
        for r in &reports {
            columns.push(CompareSide::of(r)?);
            figure.push(
                CompareColumn::of_report(r)
                    .map_err(|e| SessionError::Incomparable(e.to_string()))?,
            );
        }
        let report = CompareReport {
            data: ds.dir().display().to_string(),
            level: ds.level(),
            episodes: ds.len_episodes(),
            steps: ds.len_steps(),
            instructions: ds.instructions().len(),
            columns,
            figure: Arc::new(figure),
        };
        self.compare = Some(report.clone());
        Ok(report)
    }

    pub(super) fn export_compare(&mut self, path: &Path) -> R<CompareExport> {
        check_png_path(path)?;
        let Some(r) = &self.compare else {
            return Err(SessionError::NoCompare);
        };
        let title = crate::report::FigureTitle::new("two checkpoints compared")
            .level(r.level.gym_id())
            .dataset(r.data.clone())
            .note(format!("{} episodes, {} steps", r.episodes, r.steps))
            .text();
        crate::report::compare_png(path, &title, &r.figure)?;
        Ok(CompareExport {
            path: path.display().to_string(),
            columns: r.figure.len(),
        })
    }
}
