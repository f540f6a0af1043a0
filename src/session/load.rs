//! Loading: `load checkpoint`, `load data`, and what they condition: `instr` and `sampler`.

use super::command::SamplerChoice;
use super::error::{Result as R, SessionError};
use super::reports::{InstrReport, LoadCheckpointReport, LoadDataReport, SamplerReport};
use super::state::Session;
use super::Progress;
use crate::checkpoint::Checkpoint;
use crate::data::Dataset;
use crate::model::SamplerSpec;
use std::collections::BTreeSet;
use std::path::Path;

impl Session {
    // ---- load ------------------------------------------------------------------------------

    pub(super) fn load_checkpoint(&mut self, path: &Path) -> R<LoadCheckpointReport> {
        let c = Checkpoint::open(path)?;
        if let Some(ds) = &self.data {
            c.check_dataset(ds)?;
        }
        let mut sampler_note = None;
        if let Some(SamplerSpec::Ddim { steps, .. }) = self.sampler {
            if steps > c.policy.cfg.diffusion_steps {
                sampler_note = Some(format!(
                    "note: DDIM-{steps} exceeds this model's {} diffusion steps; back to its default sampler",
                    c.policy.cfg.diffusion_steps
                ));
                self.sampler = None;
            }
        }
        self.ckpt = Some(c);
        self.invalidate_analyses();
        if !self.level_explicit {
            if let Some(l) = self.default_level() {
                self.level = l;
            }
        }
        self.fresh_rollout()?;
        self.refresh_episode_skills();
        Ok(LoadCheckpointReport {
            checkpoint: self.checkpoint_info(),
            level: self.level.short_name(),
            sampler_note,
            seed: self.seed,
            mission: self.rollout.mission().to_string(),
        })
    }

    pub(super) fn load_data(
        &mut self,
        path: &Path,
        on_progress: &mut dyn FnMut(&Progress) -> bool,
    ) -> R<LoadDataReport> {
        on_progress(&Progress::new(format!("opening {}", path.display()), 0, 1));
        let ds = Dataset::open(path)?;
        if ds.is_empty() {
            return Err(SessionError::EmptyDataset {
                path: path.to_path_buf(),
            });
        }
        // Corrupt observations are refused here, as `train` and `stats` refuse them.
        crate::model::obs::check_dataset_observations(&ds).map_err(SessionError::CorruptData)?;
        if let Some(c) = &self.ckpt {
            c.check_dataset(&ds)?;
        }
        let level = Some(ds.level());
        let mut notes = Vec::new();
        if let Some(c) = &self.ckpt {
            if c.meta.data.level != ds.level() {
                notes.push(format!(
                    "note: the checkpoint was trained on {}, the dataset is {}",
                    c.meta.data.level.gym_id(),
                    ds.level().gym_id()
                ));
            }
        }
        self.data = Some(ds);
        self.data_level = level;
        self.episode = None;
        self.invalidate_analyses();
        if !self.level_explicit && self.ckpt.is_none() {
            if let Some(l) = level {
                self.level = l;
            }
        }
        self.fresh_rollout()?;
        Ok(LoadDataReport {
            data: self.data_info(),
            level: self.level.short_name(),
            notes,
        })
    }

    pub(super) fn invalidate_analyses(&mut self) {
        self.codebook = None;
        self.recon = None;
        self.map = None;
        self.code = None;
        self.data_skills = None;
        self.embedding = None;
        self.compare = None;
    }

    // ---- instruction, sampler ----------------------------------------------------------------

    pub(super) fn set_instruction(&mut self, t: Option<String>) -> R<InstrReport> {
        let mut unknown: Vec<String> = Vec::new();
        if let Some(text) = &t {
            if let Some(c) = &self.ckpt {
                let v = c.cache.get(text).map_err(|err| SessionError::Encode {
                    encoder: c.meta.text_encoder.name.clone(),
                    text: text.clone(),
                    err: Box::new(err),
                })?;
                if !is_finite_vec(&v) {
                    return Err(SessionError::NonFinite { text: text.clone() });
                }
            }
            if let Some(ds) = &self.data {
                let vocab: BTreeSet<String> = ds
                    .instructions()
                    .iter()
                    .flat_map(|(s, _)| crate::eval::instruction_words(s).collect::<Vec<_>>())
                    .collect();
                let mut seen = BTreeSet::new();
                for w in crate::eval::instruction_words(text) {
                    if !vocab.contains(&w) && seen.insert(w.clone()) {
                        unknown.push(w);
                    }
                }
            }
        }
        self.instruction = t.clone();
        self.fresh_rollout()?;
        Ok(InstrReport {
            instruction: t,
            mission: self.rollout.mission().to_string(),
            unknown_words: unknown,
        })
    }

    pub(super) fn set_sampler(&mut self, c: Option<SamplerChoice>) -> R<SamplerReport> {
        if let Some(c) = c {
            self.sampler = match c {
                SamplerChoice::Default => None,
                SamplerChoice::Ddpm => Some(SamplerSpec::Ddpm),
                SamplerChoice::Ddim(n) => {
                    if let Some(ck) = &self.ckpt {
                        let t = ck.policy.cfg.diffusion_steps;
                        if n > t {
                            return Err(SessionError::InvalidArgument(format!(
                                "DDIM with {n} steps: the model has only {t} diffusion steps (choose 1..={t})"
                            )));
                        }
                    }
                    Some(SamplerSpec::Ddim { steps: n, eta: 0.0 })
                }
            };
        }
        Ok(SamplerReport {
            sampler: self.sampler_name(),
        })
    }
}

fn is_finite_vec(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}
