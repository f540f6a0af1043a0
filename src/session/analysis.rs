//! Analyses of the skills: `codebook` and `map` (the skill-word map); `recon` is in `recon.rs`.

use super::browse::episode_skill_ids;
use super::command::CodeSource;
use super::error::{Result as R, SessionError};
use super::reports::{CodeWords, MapSummary};
use super::state::{abbreviate, Session};
use super::state::{CodebookReport, MapReport};
use super::Progress;
use crate::checkpoint::Checkpoint;
use crate::eval::{codebook_stats, count_codes, SkillWordMap, StopWords};
use crate::model::SkillId;
use std::fmt;
use std::sync::Arc;

impl Session {
    // ---- analyses --------------------------------------------------------------------------

    pub(super) fn skill_checkpoint(&self, what: &'static str) -> R<&Checkpoint> {
        let Some(c) = &self.ckpt else {
            return Err(SessionError::NeedsCheckpoint { what });
        };
        if !c.policy.cfg.method.uses_skills() {
            return Err(SessionError::NoSkills {
                what,
                method: c.policy.cfg.method,
            });
        }
        Ok(c)
    }

    /// The skill in force at every step of every dataset episode (cached).
    pub(super) fn dataset_skills(
        &mut self,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<Arc<Vec<Vec<SkillId>>>> {
        if let Some(s) = &self.data_skills {
            return Ok(s.clone());
        }
        let out = self.compute_dataset_skills(on_progress)?;
        let out = Arc::new(out);
        self.data_skills = Some(out.clone());
        Ok(out)
    }

    /// The skill in force at every step of every dataset episode, computed afresh (a checkpoint
    /// with skills and a dataset must be loaded); `on_progress` returning false stops early.
    pub(super) fn compute_dataset_skills(
        &self,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<Vec<Vec<SkillId>>> {
        let c = self.skill_checkpoint("counting the dataset's skills")?;
        let Some(ds) = &self.data else {
            return Err(SessionError::NoData);
        };
        let instrs: Vec<&str> = ds.iter().map(|e| e.instruction).collect();
        let idx = c.cache.intern(&instrs)?;
        let n = ds.len_episodes();
        let mut out = Vec::with_capacity(n);
        for (i, ep) in ds.iter().enumerate() {
            let emb = c
                .cache
                .embedding(idx[i])
                .ok_or(SessionError::Internal("embedding cache lost an entry"))?;
            out.push(episode_skill_ids(c, &ep, &emb)?);
            if (i % 16 == 15 || i + 1 == n)
                && !on_progress(&Progress::new(
                    "skills of the dataset's episodes",
                    i as u64 + 1,
                    n as u64,
                ))
            {
                return Err(SessionError::Cancelled);
            }
        }
        Ok(out)
    }

    pub(super) fn codebook(
        &mut self,
        src: Option<CodeSource>,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<CodebookReport> {
        let src = src.unwrap_or(if self.data.is_some() {
            CodeSource::Data
        } else {
            CodeSource::Rollout
        });
        let m = self.skill_checkpoint("codebook")?.policy.cfg.num_codes;
        let counts = match src {
            CodeSource::Data => {
                let all = self.dataset_skills(on_progress)?;
                let mut c = vec![0u64; m];
                for ep in all.iter() {
                    for (a, b) in c.iter_mut().zip(count_codes(ep, m)) {
                        *a += b;
                    }
                }
                c
            }
            CodeSource::Rollout => {
                let s: Vec<SkillId> = self
                    .rollout
                    .steps
                    .iter()
                    .filter_map(|s| s.skill.map(SkillId))
                    .collect();
                if s.is_empty() {
                    return Err(SessionError::NoRolloutSteps);
                }
                count_codes(&s, m)
            }
        };
        let r = CodebookReport {
            source: src,
            stats: codebook_stats(&counts),
        };
        self.codebook = Some(r.clone());
        Ok(r)
    }

    pub(super) fn ensure_map(&mut self, on_progress: &mut dyn FnMut(&Progress) -> bool) -> R<()> {
        if self.map.is_some() {
            return Ok(());
        }
        let m = self.skill_checkpoint("map")?.policy.cfg.num_codes;
        if self.data.is_none() {
            return Err(SessionError::NeedsData { what: "map" });
        }
        let skills = self.dataset_skills(on_progress)?;
        let ds = self.data.as_ref().expect("checked");
        let stop = StopWords::for_level(ds.level());
        let map = SkillWordMap::build(
            ds.iter()
                .zip(skills.iter())
                .map(|(e, s)| (e.instruction, s.as_slice())),
            m,
            &stop,
        );
        let mi_bits = map.mutual_information_bits();
        self.map = Some(MapReport {
            map,
            mi_bits,
            episodes: ds.len_episodes(),
            stop_words: stop.words().map(str::to_string).collect(),
        });
        Ok(())
    }

    pub(super) fn map(&mut self, on_progress: &mut dyn FnMut(&Progress) -> bool) -> R<MapSummary> {
        self.ensure_map(on_progress)?;
        let r = self.map.as_ref().expect("just built");
        let codes = (0..r.map.num_codes)
            .filter_map(|code| {
                let top = r.map.top_words(code, 4);
                (!top.is_empty()).then(|| CodeWords {
                    code,
                    count: r.map.counts[code].iter().sum(),
                    top: top.into_iter().map(|(w, p)| (w.to_string(), p)).collect(),
                })
            })
            .collect();
        Ok(MapSummary {
            episodes: r.episodes,
            mi_bits: r.mi_bits,
            words: r.map.words.clone(),
            codes,
            num_codes: r.map.num_codes,
            stop_words: r.stop_words.clone(),
        })
    }
}

/// `codebook`'s lines.
impl fmt::Display for CodebookReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.stats;
        write!(
            f,
            "codebook ({} {} steps): {} of {} codes used, perplexity {:.2}, top code {} carries {:.0}%",
            s.total,
            match self.source {
                CodeSource::Data => "dataset",
                CodeSource::Rollout => "rollout",
            },
            s.used,
            s.counts.len(),
            s.perplexity,
            s.top_code.map_or("-".into(), |c| c.to_string()),
            s.top_share * 100.0
        )?;
        if !s.dead.is_empty() {
            let dead: Vec<String> = s.dead.iter().map(|d| d.to_string()).collect();
            write!(f, "\ndead codes: {}", abbreviate(&dead, 30, " "))?;
        }
        write!(
            f,
            "\nverdict: {}{}",
            if s.collapsed { "COLLAPSED: " } else { "" },
            s.verdict
        )
    }
}
