//! Analyses of the skills: `codebook`, `recon` and `map` (the skill-word map).

use super::browse::episode_skill_ids;
use super::command::{CodeSource, Focus};
use super::error::{Result as R, SessionError};
use super::reports::{CodeWords, MapSummary};
use super::state::{abbreviate, Session};
use super::state::{CodebookReport, MapReport, ReconReport};
use super::view::skill_runs;
use super::Progress;
use crate::checkpoint::Checkpoint;
use crate::eval::{codebook_stats, count_codes, SkillWordMap, StopWords};
use crate::model::SkillId;
use crate::text::cosine;
use std::fmt;
use std::sync::Arc;

/// Nearest dataset instructions listed by `recon`.
const NEAREST: usize = 5;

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

    pub(super) fn recon(&mut self) -> R<ReconReport> {
        let c = self.skill_checkpoint("recon")?;
        if !c.policy.cfg.method.uses_decoder() {
            return Err(SessionError::NoDecoder {
                method: c.policy.cfg.method,
            });
        }
        let (source, per_step, target) = match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => (
                format!("episode {}", e.index),
                e.skills.clone().unwrap_or_default(),
                e.instruction.clone(),
            ),
            _ => (
                "rollout".to_string(),
                self.rollout.steps.iter().filter_map(|s| s.skill).collect(),
                self.conditioning_text().to_string(),
            ),
        };
        if per_step.is_empty() {
            return Err(SessionError::NoSkillsYet { of: source });
        }
        let sequence: Vec<u32> = skill_runs(&per_step.iter().map(|&k| Some(k)).collect::<Vec<_>>())
            .iter()
            .map(|r| r.skill)
            .collect();
        let k = c.policy.cfg.recon_options;
        let decoded: Vec<u32> = sequence.iter().take(k).copied().collect();
        let ids: Vec<SkillId> = sequence.iter().map(|&s| SkillId(s)).collect();
        let rec = c.policy.reconstruct(&[ids])?;
        let rec: Vec<f32> = rec.flatten_all()?.to_vec1::<f32>()?;
        let emb = c.cache.get(&target)?;
        if rec.len() != emb.len() {
            return Err(SessionError::Mismatch(format!(
                "the decoder gives {} values but the text encoder {}",
                rec.len(),
                emb.len()
            )));
        }
        let mse = rec
            .iter()
            .zip(emb.iter())
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / rec.len().max(1) as f64;
        let cos = cosine(&rec, &emb) as f64;
        let mut nearest = Vec::new();
        let mut rank = None;
        let mut candidates = 0;
        if let Some(ds) = &self.data {
            let mut texts: Vec<String> = ds
                .instructions()
                .iter()
                .map(|(s, _)| s.to_string())
                .collect();
            if !texts.contains(&target) {
                texts.push(target.clone());
            }
            let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
            let idx = c.cache.intern(&refs)?;
            let mut scored: Vec<(String, f64)> = texts
                .iter()
                .zip(&idx)
                .filter_map(|(t, &i)| {
                    c.cache
                        .embedding(i)
                        .map(|e| (t.clone(), cosine(&rec, &e) as f64))
                })
                .collect();
            scored.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
            candidates = scored.len();
            let own = scored.iter().find(|(t, _)| *t == target).map(|(_, s)| *s);
            rank = own.map(|s| scored.iter().filter(|(_, x)| *x > s).count());
            nearest = scored.into_iter().take(NEAREST).collect();
        }
        let report = ReconReport {
            source,
            sequence,
            decoded,
            target,
            mse,
            cosine: cos,
            nearest,
            rank,
            candidates,
            options: k,
        };
        self.recon = Some(report.clone());
        Ok(report)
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

/// `recon`'s lines.
impl fmt::Display for ReconReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names = |v: &[u32]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        write!(
            f,
            "recon of the {}'s skills {} (decoder reads the first {}: {})",
            self.source,
            abbreviate(&names(&self.sequence), 12, " → "),
            self.options,
            names(&self.decoded).join(" → ")
        )?;
        write!(
            f,
            "\nvs {:?}: MSE {:.5}, cosine {:.3}",
            self.target, self.mse, self.cosine
        )?;
        if let Some(r) = self.rank {
            write!(
                f,
                "\nrank of the instruction: {} of {} (1 = nearest)",
                r + 1,
                self.candidates
            )?;
        }
        if self.nearest.is_empty() {
            return write!(f, "\n(load data to list the nearest dataset instructions)");
        }
        write!(f, "\nnearest dataset instructions:")?;
        for (t, s) in &self.nearest {
            write!(
                f,
                "\n  {s:.3}  {t}{}",
                if *t == self.target { "  ◀" } else { "" }
            )?;
        }
        Ok(())
    }
}
