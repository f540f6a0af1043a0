//! Writing files and reporting: `export heatmap`, `export codebook`, `save snapshot` and `status`.

use super::error::{Result as R, SessionError};
use super::reports::{CodebookExport, HeatmapExport, SnapshotReport, StatusReport};
use super::state::Session;
use super::Progress;
use crate::eval::{MapNorm, Outcome as EpisodeOutcome};
use std::path::Path;

impl Session {
    pub(super) fn export_heatmap(
        &mut self,
        path: &Path,
        norm: MapNorm,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<HeatmapExport> {
        check_png_path(path)?;
        self.ensure_map(on_progress)?;
        let r = self.map.as_ref().expect("just built");
        if r.map.words.is_empty() {
            return Err(SessionError::EmptyMap);
        }
        let title = self
            .figure_title("skill-word map")
            .norm(norm)
            .note(format!(
                "MI {:.3} bits over {} episodes",
                r.mi_bits, r.episodes
            ))
            .text();
        let h = crate::report::Heatmap::of_map(title, &r.map, norm);
        crate::report::heatmap_png(path, &h)?;
        Ok(HeatmapExport {
            path: path.display().to_string(),
            norm,
            codes: h.rows.len(),
            words: h.cols.len(),
        })
    }

    /// The project's one title scheme (`report::FigureTitle`) for a figure of the loaded
    /// checkpoint and dataset.
    pub(super) fn figure_title(&self, what: &str) -> crate::report::FigureTitle {
        let mut t = crate::report::FigureTitle::new(what);
        if let Some(c) = &self.ckpt {
            t = t
                .method(c.policy.cfg.method.name())
                .checkpoint(c.dir.display().to_string(), Some(c.meta.iteration));
        }
        if let Some(d) = &self.data {
            t = t
                .level(d.level().to_string())
                .dataset(d.dir().display().to_string());
        }
        t
    }

    pub(super) fn export_codebook(
        &mut self,
        path: &Path,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<CodebookExport> {
        check_png_path(path)?;
        if self.codebook.is_none() {
            self.codebook(None, on_progress)?;
        }
        let r = self.codebook.as_ref().expect("just computed");
        let title = self
            .figure_title("codebook usage")
            .note(format!("codes chosen on the {}", r.source.name()))
            .text();
        let chart = crate::report::CodebookChart {
            title,
            counts: r.stats.counts.clone(),
            perplexity: Some(r.stats.perplexity),
            verdict: Some(r.stats.verdict.clone()),
        };
        crate::report::codebook_png(path, &chart)?;
        Ok(CodebookExport {
            path: path.display().to_string(),
            source: r.source,
            used: r.stats.used,
            codes: r.stats.counts.len(),
        })
    }

    pub(super) fn save_snapshot(&mut self, path: &Path) -> R<SnapshotReport> {
        let name = path.to_string_lossy();
        if !(name.ends_with(".jsonl") || name.ends_with(".jsonl.gz")) {
            return Err(SessionError::BadPath {
                path: path.to_path_buf(),
                problem: "a snapshot file name must end in .jsonl or .jsonl.gz",
            });
        }
        let r = &self.rollout;
        let rec = crate::env::babyai::record::record_env(
            r.start.clone(),
            r.level.gym_id(),
            r.level.python_class(),
            r.seed,
            Some(r.rejected),
            false,
        );
        crate::env::babyai::snapshot::write_records(path, std::slice::from_ref(&rec)).map_err(
            |err| SessionError::Write {
                path: path.to_path_buf(),
                err,
            },
        )?;
        Ok(SnapshotReport {
            path: path.display().to_string(),
            level: r.level.gym_id(),
            seed: r.seed,
            mission: rec.mission,
            bot_outcome: rec.outcome,
            short_level: r.level.short_name(),
            bot_steps: rec.num_steps,
        })
    }

    pub(super) fn status(&self) -> StatusReport {
        StatusReport {
            checkpoint: self.checkpoint_info(),
            data: self.data_info(),
            level: self.level.short_name(),
            seed: self.seed,
            sampler: self.sampler_name(),
            mission: self.rollout.mission().to_string(),
            instruction: self.instruction.clone(),
            steps: self.rollout.steps.len(),
            status: EpisodeOutcome::name_of(self.rollout.outcome),
            reward: self.rollout.reward,
            status_line: self.status_line(),
        }
    }
}

pub(super) fn check_png_path(path: &Path) -> R<()> {
    let ok = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !ok {
        return Err(SessionError::BadPath {
            path: path.to_path_buf(),
            problem: "the file name must end in .png",
        });
    }
    Ok(())
}
