//! `embedding [N]` and `export embedding PATH.png`: the 2-D projection (PCA) of the loaded
//! checkpoint's codebook vectors and of a seeded sample of its skill encoder's outputs on the
//! loaded dataset ([`crate::eval::encoder_sample`], [`crate::report::Embedding`]), the picture of
//! index collapse: live codes amid the outputs, dead ones apart.

use super::error::{Result as R, SessionError};
use super::export::check_png_path;
use super::state::{abbreviate, Session};
use crate::report::Embedding;
use serde::Serialize;
use std::fmt;
use std::path::Path;
use std::sync::Arc;

/// Encoder outputs `embedding` samples when no count is given.
pub const EMBEDDING_SAMPLE: usize = 1000;
/// Largest `embedding N`.
pub const MAX_EMBEDDING_SAMPLE: usize = 20_000;
/// The sample's seed: the same checkpoint and data always give the same picture.
pub const EMBEDDING_SEED: u64 = 0;

/// `embedding`'s result: the figures in its lines and JSON, and the projection the views draw.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EmbeddingReport {
    pub checkpoint: String,
    pub data: String,
    /// Sampled encoder outputs (skill-choosing steps of the dataset).
    pub points: usize,
    /// Skill-choosing steps the sample was drawn from.
    pub candidates: usize,
    pub seed: u64,
    pub codes: usize,
    /// Codes chosen at least once on the whole dataset.
    pub used: usize,
    /// Codes never chosen on the dataset.
    pub dead: Vec<u32>,
    /// The fraction of the variance along the two axes.
    pub explained: [f64; 2],
    /// The projection (not in the JSON: every point is in the PNG and the views).
    #[serde(skip)]
    pub embedding: Arc<Embedding>,
}

impl fmt::Display for EmbeddingReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "embedding (PCA) of {} codes and {} encoder outputs (of {} skill-choosing steps, seed {}): PC1 {:.1}%, PC2 {:.1}% of the variance",
            self.codes,
            self.points,
            self.candidates,
            self.seed,
            100.0 * self.explained[0],
            100.0 * self.explained[1]
        )?;
        write!(f, "\ncodes used {} of {}", self.used, self.codes)?;
        if self.dead.is_empty() {
            write!(f, ", none dead")
        } else {
            let dead: Vec<String> = self.dead.iter().map(u32::to_string).collect();
            write!(f, "; dead codes: {}", abbreviate(&dead, 30, " "))
        }
    }
}

/// `export embedding PATH.png`.
#[derive(Debug, Serialize)]
pub struct EmbeddingExport {
    pub path: String,
    pub points: usize,
    pub codes: usize,
    pub dead: usize,
}

impl fmt::Display for EmbeddingExport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "wrote {} ({} points, {} codes, {} dead)",
            self.path, self.points, self.codes, self.dead
        )
    }
}

impl Session {
    /// The last `embedding` (until the next `load`).
    pub fn embedding_report(&self) -> Option<&EmbeddingReport> {
        self.embedding.as_ref()
    }

    pub(super) fn embedding(&mut self, sample: usize) -> R<EmbeddingReport> {
        let c = self.skill_checkpoint("embedding")?;
        let Some(ds) = &self.data else {
            return Err(SessionError::NeedsData { what: "embedding" });
        };
        let s = crate::eval::encoder_sample(&c.policy, ds, &c.cache, sample, EMBEDDING_SEED)?;
        let e = Embedding::project(&s)?;
        let report = EmbeddingReport {
            checkpoint: c.dir.display().to_string(),
            data: ds.dir().display().to_string(),
            points: e.points.len(),
            candidates: e.candidates,
            seed: EMBEDDING_SEED,
            codes: e.codes.len(),
            used: e.codes.iter().filter(|k| !k.dead).count(),
            dead: e.codes.iter().filter(|k| k.dead).map(|k| k.code).collect(),
            explained: e.explained,
            embedding: Arc::new(e),
        };
        self.embedding = Some(report.clone());
        Ok(report)
    }

    pub(super) fn export_embedding(&mut self, path: &Path) -> R<EmbeddingExport> {
        check_png_path(path)?;
        if self.embedding.is_none() {
            self.embedding(EMBEDDING_SAMPLE)?;
        }
        let r = self.embedding.as_ref().expect("just computed");
        let title = self
            .figure_title("embeddings (PCA)")
            .note(format!("{} sampled steps (seed {})", r.points, r.seed))
            .text();
        crate::report::embedding_png(path, &title, &r.embedding)?;
        Ok(EmbeddingExport {
            path: path.display().to_string(),
            points: r.points,
            codes: r.codes,
            dead: r.dead.len(),
        })
    }
}
