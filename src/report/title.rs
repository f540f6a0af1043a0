//! The one title scheme of every PNG the project writes (the explorer's exports and
//! `lcsd report`): a bold first line saying who and what, `METHOD · LEVEL · WHAT · SCALE`, and a
//! smaller second line saying of what, `checkpoint NAME (iteration N) · data NAME · notes`.
//!
//! ```
//! use lcsd::report::FigureTitle;
//! use lcsd::eval::MapNorm;
//! let t = FigureTitle::new("skill-word map")
//!     .method("lcsd")
//!     .level("BabyAI-GoToSeq-v0")
//!     .checkpoint("sample_data/ckpt-gotoseq", Some(3000))
//!     .dataset("sample_data/gotoseq-100")
//!     .norm(MapNorm::Pmi)
//!     .note("100 episodes");
//! assert_eq!(
//!     t.text(),
//!     "LCSD · GoToSeq · skill-word map · PMI(code; word), bits\n\
//!      checkpoint ckpt-gotoseq (iteration 3000) · data gotoseq-100 · 100 episodes"
//! );
//! ```

use super::MatrixNorm;
use std::path::Path;

/// The parts a figure's title is made of; [`FigureTitle::text`] assembles them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FigureTitle {
    /// What is drawn: "skill-word map", "codebook usage", "embeddings", "training curves".
    pub what: String,
    /// The method preset as stored (`lcsd`, `diffusion-lisa`); shown by its paper name.
    pub method: Option<String>,
    /// The level, as a gym id or short name; shown short (`GoToSeq`).
    pub level: Option<String>,
    /// The checkpoint's path; its folder name is shown (the run's, for `RUN/ckpt`).
    pub checkpoint: Option<String>,
    /// The checkpoint's optimizer steps.
    pub iteration: Option<u64>,
    /// The dataset's (or evaluation's) path; its last component is shown.
    pub dataset: Option<String>,
    /// The scale of the values (a heatmap's normalisation).
    pub norm: Option<MatrixNorm>,
    /// Further facts for the second line ("100 episodes", "MI 0.41 bits").
    pub notes: Vec<String>,
}

/// A short level name: `BabyAI-GoToSeq-v0` -> `GoToSeq`.
pub fn short_level(level: &str) -> String {
    level
        .trim_start_matches("BabyAI-")
        .split("-v")
        .next()
        .unwrap_or(level)
        .to_string()
}

/// The name a path is shown by: its last component, or the folder above for a run's `ckpt`.
fn shown_name(path: &str) -> String {
    let p = Path::new(path);
    let name = |p: &Path| p.file_name().map(|s| s.to_string_lossy().into_owned());
    match name(p) {
        Some(n) if n == crate::checkpoint::layout::CKPT => p.parent().and_then(name).unwrap_or(n),
        Some(n) => n,
        None => path.to_string(),
    }
}

impl FigureTitle {
    pub fn new(what: impl Into<String>) -> Self {
        FigureTitle {
            what: what.into(),
            ..FigureTitle::default()
        }
    }

    pub fn method(mut self, m: impl Into<String>) -> Self {
        self.method = Some(m.into());
        self
    }

    pub fn level(mut self, l: impl Into<String>) -> Self {
        self.level = Some(l.into());
        self
    }

    pub fn checkpoint(mut self, path: impl Into<String>, iteration: Option<u64>) -> Self {
        self.checkpoint = Some(path.into());
        self.iteration = iteration;
        self
    }

    pub fn dataset(mut self, path: impl Into<String>) -> Self {
        self.dataset = Some(path.into());
        self
    }

    pub fn norm(mut self, n: impl Into<MatrixNorm>) -> Self {
        self.norm = Some(n.into());
        self
    }

    pub fn note(mut self, n: impl Into<String>) -> Self {
        let n = n.into();
        if !n.is_empty() {
            self.notes.push(n);
        }
        self
    }

    /// The title: `METHOD · LEVEL · WHAT · SCALE`, then (when there is any) a second line
    /// `checkpoint NAME (iteration N) · data NAME · notes...`. Absent parts are left out.
    pub fn text(&self) -> String {
        let mut head: Vec<String> = Vec::new();
        if let Some(m) = &self.method {
            head.push(crate::experiment::method_label(m).to_string());
        }
        if let Some(l) = &self.level {
            head.push(short_level(l));
        }
        head.push(self.what.clone());
        if let Some(n) = self.norm {
            head.push(n.value_label().to_string());
        }
        let mut sub: Vec<String> = Vec::new();
        if let Some(c) = &self.checkpoint {
            sub.push(match self.iteration {
                Some(i) => format!("checkpoint {} (iteration {i})", shown_name(c)),
                None => format!("checkpoint {}", shown_name(c)),
            });
        }
        if let Some(d) = &self.dataset {
            sub.push(format!("data {}", shown_name(d)));
        }
        sub.extend(self.notes.iter().cloned());
        let head = head.join(" · ");
        if sub.is_empty() {
            head
        } else {
            format!("{head}\n{}", sub.join(" · "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::MapNorm;

    /// Issue 12 item 9: one scheme, whatever is known: the explorer's export (method, level,
    /// checkpoint, data, normalisation) and a report from a bare JSON matrix (what only) read
    /// alike, absent parts leave no stray separators, and each normalisation names its unit.
    #[test]
    fn titles_follow_one_scheme_item9() {
        let t = FigureTitle::new("skill-word map")
            .method("diffusion-lisa")
            .level("BabyAI-BossLevel-v0")
            .checkpoint("runs/lisa/ckpt", Some(120))
            .dataset("/data/boss-1000/")
            .norm(MapNorm::PerCode)
            .note("")
            .note("MI 0.412 bits");
        assert_eq!(
            t.text(),
            "Diffusion-LISA · BossLevel · skill-word map · P(word | code)\n\
             checkpoint lisa (iteration 120) · data boss-1000 · MI 0.412 bits"
        );
        assert_eq!(FigureTitle::new("codebook usage").text(), "codebook usage");
        assert_eq!(
            FigureTitle::new("training curves").level("GoToSeq").text(),
            "GoToSeq · training curves"
        );
        let units: Vec<String> = MapNorm::ALL
            .iter()
            .map(|&n| FigureTitle::new("m").norm(n).text())
            .collect();
        assert_eq!(
            units,
            [
                "m · count",
                "m · P(word | code)",
                "m · P(code | word)",
                "m · lift = P(word | code) / P(word)",
                "m · PMI(code; word), bits",
            ]
        );
    }
}
