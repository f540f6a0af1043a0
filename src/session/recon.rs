//! `recon [frame|all]`: what the skill decoder reads back from the shown rollout or episode.
//!
//! The skill runs of the steps up to the shown frame (`recon`) or of every step (`recon all`)
//! are cut into groups of K consecutive runs, K being the decoder's reconstruction options
//! (`recon_options`). Each group is decoded as the decoder reads a trajectory (its
//! `decoder_input` rule picks the slots), and the reconstruction is the mean of the groups'
//! decodings, so that every skill up to the frame counts and scrubbing the frames changes the
//! answer; the first group alone is what the paper's decoder reads of a whole trajectory. The
//! reconstruction is ranked by cosine among the loaded dataset's distinct instructions (plus
//! the one compared against), beside what a random ranking gives, with a verdict.

use super::command::{Focus, ReconScope};
use super::error::{Result as R, SessionError};
use super::state::Session;
use super::view::skill_runs;
use crate::model::skill_decoder::select_positions;
use crate::model::{DecoderInput, SkillId};
use crate::text::cosine64;
use serde::Serialize;
use std::fmt;

/// Nearest instructions listed.
const NEAREST: usize = 5;
/// Runs the text shows at each end of a long run list.
const RUN_ENDS: usize = 4;

/// `recon`'s figures (also what the TUI and GUI panels draw).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReconReport {
    /// `rollout` or `episode K`.
    pub source: String,
    /// The steps up to the shown frame, or all.
    pub scope: ReconScope,
    /// The frame shown when it was decoded.
    pub frame: usize,
    /// The steps decoded: `first_step..=last_step`, of `total_steps` in the sequence.
    pub first_step: usize,
    pub last_step: usize,
    pub total_steps: usize,
    /// The skill runs of the decoded steps (their codes, runs of one code collapsed).
    pub sequence: Vec<u32>,
    /// K: runs per group, the decoder's slots (the model's `recon_options`).
    pub options: usize,
    /// Which runs of a group fill the decoder's slots.
    pub decoder_input: DecoderInput,
    /// The groups decoded, in order.
    pub groups: Vec<ReconGroup>,
    /// The text compared against.
    pub target: String,
    /// Of the reconstruction (the groups' mean) to the target's embedding.
    pub mse: f64,
    pub cosine: f64,
    /// Where the target ranks among the dataset's instructions (`None` without a dataset).
    pub ranking: Option<Ranking>,
    pub verdict: Verdict,
}

/// One group of K consecutive skill runs, decoded on its own.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReconGroup {
    pub first_step: usize,
    pub last_step: usize,
    /// The codes in the decoder's filled slots, in slot order (unfilled slots take the
    /// decoder's padding).
    pub codes: Vec<u32>,
    /// Of this group's decoding to the target's embedding.
    pub cosine: f64,
}

/// The target's rank among the candidates (the dataset's distinct instructions, plus the target
/// when it is not one of them).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Ranking {
    /// 1 = the nearest; ties share the better rank.
    pub rank: usize,
    pub candidates: usize,
    pub chance: Chance,
    /// The nearest candidates, nearest first.
    pub nearest: Vec<Nearest>,
}

/// What a uniformly random ranking of `n` candidates gives.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Chance {
    /// The expected rank, (n + 1) / 2.
    pub rank: f64,
    /// P(rank 1) = 1 / n and P(rank <= 5) = min(5, n) / n.
    pub top1: f64,
    pub top5: f64,
}

impl Chance {
    /// The expected rank in words: whole, or to one decimal.
    pub fn rank_text(&self) -> String {
        if self.rank.fract() == 0.0 {
            format!("{:.0}", self.rank)
        } else {
            format!("{:.1}", self.rank)
        }
    }

    /// `rank R, top-1 P%, top-5 Q%`.
    pub fn text(&self) -> String {
        format!(
            "rank {}, top-1 {:.1}%, top-5 {:.1}%",
            self.rank_text(),
            100.0 * self.top1,
            100.0 * self.top5
        )
    }

    pub fn of(n: usize) -> Chance {
        let n = n.max(1) as f64;
        Chance {
            rank: (n + 1.0) / 2.0,
            top1: 1.0 / n,
            top5: n.min(NEAREST as f64) / n,
        }
    }
}

/// A candidate instruction near the reconstruction.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Nearest {
    pub text: String,
    pub cosine: f64,
    /// `cosine` minus the target's cosine (> 0: nearer than the target).
    pub delta: f64,
}

/// Whether the reconstruction identifies the instruction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    /// The target ranks first.
    Identifies,
    /// The target is in the top 5.
    Close,
    /// The target ranks below 5.
    NotIdentified,
    /// No dataset is loaded: nothing to rank against.
    Unranked,
}

impl Verdict {
    /// The verdict on a rank (1 = nearest; `None`: not ranked).
    pub fn of(rank: Option<usize>) -> Verdict {
        match rank {
            None => Verdict::Unranked,
            Some(1) => Verdict::Identifies,
            Some(r) if r <= NEAREST => Verdict::Close,
            Some(_) => Verdict::NotIdentified,
        }
    }
}

/// `items` with at most `ends` at each end: (head, how many are left out, tail). Nothing is left
/// out when leaving out fewer than two would not shorten the list.
pub fn collapsed<T>(items: &[T], ends: usize) -> (&[T], usize, &[T]) {
    if items.len() <= 2 * ends + 1 {
        return (items, 0, &[]);
    }
    (
        &items[..ends],
        items.len() - 2 * ends,
        &items[items.len() - ends..],
    )
}

impl ReconReport {
    /// The verdict in words, with the rank against chance.
    pub fn verdict_line(&self) -> String {
        let Some(r) = &self.ranking else {
            return "not ranked: load data to rank it among the dataset's instructions".into();
        };
        let (k, n, c) = (r.rank, r.candidates, &r.chance);
        match self.verdict {
            Verdict::Identifies => format!(
                "identifies the instruction (rank 1 of {n}; chance top-1 {:.1}%)",
                100.0 * c.top1
            ),
            Verdict::Close => format!(
                "close (rank {k} of {n}, in the top 5; chance top-5 {:.1}%)",
                100.0 * c.top5
            ),
            _ => format!(
                "does not identify it (rank {k} of {n}, chance {}){}",
                c.rank_text(),
                if k as f64 > c.rank {
                    ", worse than chance"
                } else {
                    ""
                }
            ),
        }
    }

    /// `44 runs in 15 groups of K=3`.
    pub fn runs_and_groups(&self) -> String {
        let (r, g) = (self.sequence.len(), self.groups.len());
        format!(
            "{r} run{} in {g} group{} of K={}",
            if r == 1 { "" } else { "s" },
            if g == 1 { "" } else { "s" },
            self.options
        )
    }

    /// What was decoded, in words: the sequence, the steps, the frame and the groups.
    fn scope_line(&self) -> String {
        format!(
            "{}, steps {}..{} of {}{}: {} ({})",
            if self.source == "rollout" {
                "the rollout"
            } else {
                &self.source
            },
            self.first_step,
            self.last_step,
            self.total_steps,
            match self.scope {
                ReconScope::Frame => format!(" (up to frame {})", self.frame),
                ReconScope::All => " (all)".to_string(),
            },
            self.runs_and_groups(),
            self.decoder_input_name()
        )
    }

    fn decoder_input_name(&self) -> &'static str {
        match self.decoder_input {
            DecoderInput::FirstRuns => "first-runs",
            DecoderInput::EvenRuns => "even-runs",
            DecoderInput::MostUsed => "most-used",
        }
    }
}

impl Session {
    /// `recon [frame|all]`.
    pub(super) fn recon(&mut self, scope: ReconScope) -> R<ReconReport> {
        let r = self.decode(scope)?;
        self.recon = Some(r.clone());
        Ok(r)
    }

    /// Decodes a kept `recon` again for the frame, episode or rollout now shown (after `frame`,
    /// `episode`, `show`, `step` or `run`), so that the panels follow the frame; a kept report
    /// that no longer applies (no skills yet) is dropped.
    pub(super) fn follow_recon(&mut self, scope: Option<ReconScope>) {
        if let Some(s) = scope {
            self.recon = self.decode(s).ok();
        }
    }

    fn decode(&self, scope: ReconScope) -> R<ReconReport> {
        let c = self.skill_checkpoint("recon")?;
        let cfg = &c.policy.cfg;
        if !cfg.method.uses_decoder() {
            return Err(SessionError::NoDecoder { method: cfg.method });
        }
        let (source, target) = match (self.focus, &self.episode) {
            (Focus::Episode, Some(e)) => (format!("episode {}", e.index), e.instruction.clone()),
            _ => ("rollout".to_string(), self.conditioning_text().to_string()),
        };
        let per_step = self.focused_skills();
        let frame = self.frame_index();
        let upto = match scope {
            ReconScope::Frame => (frame + 1).min(per_step.len()),
            ReconScope::All => per_step.len(),
        };
        let runs = skill_runs(&per_step[..upto]);
        if runs.is_empty() {
            return Err(SessionError::NoSkillsYet { of: source });
        }
        let k = cfg.recon_options.max(1);
        let spans: Vec<(usize, usize)> = runs
            .chunks(k)
            .map(|g| {
                let last = g.last().expect("chunks are not empty");
                (g[0].start, last.start + last.len - 1)
            })
            .collect();
        let seqs: Vec<Vec<SkillId>> = spans
            .iter()
            .map(|&(a, b)| {
                per_step[a..=b]
                    .iter()
                    .flatten()
                    .map(|&s| SkillId(s))
                    .collect()
            })
            .collect();
        let rows = c.policy.reconstruct(&seqs)?.to_vec2::<f32>()?; // (groups, text_dim)
        let emb = c.cache.get(&target)?;
        if let Some(r) = rows.iter().find(|r| r.len() != emb.len()) {
            return Err(SessionError::Mismatch(format!(
                "the decoder gives {} values but the text encoder {}",
                r.len(),
                emb.len()
            )));
        }
        let mut rec = vec![0f32; emb.len()];
        for r in &rows {
            for (a, b) in rec.iter_mut().zip(r) {
                *a += b / rows.len() as f32;
            }
        }
        let groups = spans
            .iter()
            .zip(&seqs)
            .zip(&rows)
            .map(|((&(first_step, last_step), seq), row)| {
                let codes: Vec<u32> = seq.iter().map(|s| s.0).collect();
                ReconGroup {
                    first_step,
                    last_step,
                    codes: select_positions(&codes, k, cfg.decoder_input)
                        .into_iter()
                        .flatten()
                        .map(|i| codes[i])
                        .collect(),
                    cosine: cosine64(row, &emb),
                }
            })
            .collect();
        let mse = rec
            .iter()
            .zip(emb.iter())
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / rec.len().max(1) as f64;
        let cosine = cosine64(&rec, &emb);
        let ranking = self.rank(&rec, &target, cosine)?;
        let verdict = Verdict::of(ranking.as_ref().map(|r| r.rank));
        Ok(ReconReport {
            source,
            scope,
            frame,
            first_step: spans[0].0,
            last_step: spans[spans.len() - 1].1,
            total_steps: per_step.len(),
            sequence: runs.iter().map(|r| r.skill).collect(),
            options: k,
            decoder_input: cfg.decoder_input,
            groups,
            target,
            mse,
            cosine,
            ranking,
            verdict,
        })
    }

    /// The rank of `target` (whose cosine to `rec` is `own`) among the dataset's instructions.
    fn rank(&self, rec: &[f32], target: &str, own: f64) -> R<Option<Ranking>> {
        let (Some(ds), Some(c)) = (&self.data, &self.ckpt) else {
            return Ok(None);
        };
        let mut texts: Vec<String> = ds
            .instructions()
            .iter()
            .map(|(s, _)| s.to_string())
            .collect();
        if !texts.iter().any(|t| t == target) {
            texts.push(target.to_string());
        }
        let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let idx = c.cache.intern(&refs)?;
        let mut scored: Vec<(String, f64)> = Vec::with_capacity(texts.len());
        for (t, &i) in texts.iter().zip(&idx) {
            let e = c
                .cache
                .embedding(i)
                .ok_or(SessionError::Internal("embedding cache lost an entry"))?;
            // The target's own score is `own`, bit for bit, so that its delta is 0.
            let s = if t == target { own } else { cosine64(rec, &e) };
            scored.push((t.clone(), s));
        }
        scored.sort_by(|a, b| b.1.total_cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        let candidates = scored.len();
        let rank = 1 + scored.iter().filter(|(_, s)| *s > own).count();
        Ok(Some(Ranking {
            rank,
            candidates,
            chance: Chance::of(candidates),
            nearest: scored
                .into_iter()
                .take(NEAREST)
                .map(|(text, cosine)| Nearest {
                    text,
                    cosine,
                    delta: cosine - own,
                })
                .collect(),
        }))
    }
}

/// `recon`'s lines: what was decoded, the score, the rank against chance, the verdict, the
/// nearest instructions with their deltas.
impl fmt::Display for ReconReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "recon of {}", self.scope_line())?;
        let (head, hidden, tail) = collapsed(&self.sequence, RUN_ENDS);
        let z = |v: &[u32]| v.iter().map(|k| format!("z{k}")).collect::<Vec<_>>();
        let mut runs = z(head);
        if hidden > 0 {
            runs.push(format!("… {hidden} more …"));
            runs.extend(z(tail));
        }
        write!(f, "\nskills {}", runs.join(" → "))?;
        if self.groups.len() > 1 {
            let best = self
                .groups
                .iter()
                .max_by(|a, b| a.cosine.total_cmp(&b.cosine))
                .expect("more than one group");
            let worst = self
                .groups
                .iter()
                .map(|g| g.cosine)
                .fold(f64::INFINITY, f64::min);
            write!(
                f,
                "\nreconstruction: the mean of the {} groups' decodings (groups' cosine {:.3} to {:.3}, best steps {}..{})",
                self.groups.len(),
                worst,
                best.cosine,
                best.first_step,
                best.last_step
            )?;
        } else if let Some(g) = self.groups.first().filter(|g| g.codes != self.sequence) {
            // (`most-used` reads a code once, however many of the group's runs it has)
            write!(f, "\nthe decoder reads {}", z(&g.codes).join(" → "))?;
        }
        write!(
            f,
            "\nvs {:?}: MSE {:.5}, cosine {:.3}",
            self.target, self.mse, self.cosine
        )?;
        write!(f, "\nverdict: {}", self.verdict_line())?;
        let Some(r) = &self.ranking else {
            return Ok(());
        };
        write!(
            f,
            "\nchance among {} instructions: {}",
            r.candidates,
            r.chance.text()
        )?;
        write!(f, "\nnearest (cosine, minus the instruction's):")?;
        for n in &r.nearest {
            write!(
                f,
                "\n  {:.3} {:+.3}  {}{}",
                n.cosine,
                n.delta,
                n.text,
                if n.text == self.target { "  ◀" } else { "" }
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(p: &str) -> String {
        format!("{}/sample_data/{p}", env!("CARGO_MANIFEST_DIR"))
    }

    fn loaded() -> Session {
        let mut s = Session::new();
        for l in [
            format!("load checkpoint {}", sample("ckpt-gotoseq")),
            format!("load data {}", sample("gotoseq-100")),
        ] {
            assert!(s.apply_line(&l).is_ok(), "{l}");
        }
        s
    }

    fn ok(s: &mut Session, line: &str) -> ReconReport {
        let o = s.apply_line(line);
        assert!(o.is_ok(), "{line}: {}", o.text());
        s.recon_report().expect("a recon report").clone()
    }

    #[test]
    fn the_answer_depends_on_the_frame_and_follows_it_item2() {
        let mut s = loaded();
        assert!(s.apply_line("episode 0").is_ok());
        let steps = s.episode().unwrap().actions.len();
        let at0 = ok(&mut s, "recon");
        assert_eq!((at0.first_step, at0.last_step, at0.frame), (0, 0, 0));
        assert_eq!((at0.scope, at0.total_steps), (ReconScope::Frame, steps));
        assert_eq!(at0.sequence.len(), 1);
        assert_eq!(at0.groups.len(), 1);
        // Scrubbing the frame decodes again: later frames have more runs and groups.
        assert!(s.apply_line("frame 120").is_ok());
        let at120 = s.recon_report().unwrap().clone();
        assert_eq!((at120.last_step, at120.frame), (120, 120));
        assert!(at120.groups.len() > 1, "{}", at120.groups.len());
        assert_ne!(
            at120.cosine, at0.cosine,
            "the answer changes with the frame"
        );
        // The followed report is what `recon` at that frame gives.
        assert_eq!(ok(&mut s, "recon"), at120);
        // The groups cut the runs K at a time, covering the steps decoded without gaps.
        let k = at120.options;
        assert_eq!(at120.groups.len(), at120.sequence.len().div_ceil(k));
        assert_eq!(at120.groups[0].first_step, 0);
        for w in at120.groups.windows(2) {
            assert_eq!(w[1].first_step, w[0].last_step + 1);
        }
        assert_eq!(at120.groups.last().unwrap().last_step, 120);
        // `recon all` decodes every step, wherever the frame is, and follows too.
        let all = ok(&mut s, "recon all");
        assert_eq!(
            (all.scope, all.first_step, all.last_step),
            (ReconScope::All, 0, steps - 1)
        );
        assert!(s.apply_line("frame 3").is_ok());
        assert_eq!(s.recon_report().unwrap().last_step, steps - 1);
        assert_eq!(s.recon_report().unwrap().frame, 3);
        // Another episode: the kept report follows it.
        assert!(s.apply_line("episode 1").is_ok());
        assert_eq!(s.recon_report().unwrap().source, "episode 1");
    }

    #[test]
    fn rank_chance_and_deltas_item2() {
        let mut s = loaded();
        assert!(s.apply_line("episode 0").is_ok());
        let r = ok(&mut s, "recon all");
        let k = r.ranking.as_ref().expect("data is loaded");
        // 89 distinct instructions: chance rank 45, top-1 1/89, top-5 5/89.
        assert_eq!(k.candidates, 89);
        assert_eq!(k.chance, Chance::of(89));
        assert_eq!(k.chance.rank, 45.0);
        assert!((k.chance.top1 - 1.0 / 89.0).abs() < 1e-12);
        assert!((k.chance.top5 - 5.0 / 89.0).abs() < 1e-12);
        assert_eq!(r.verdict, Verdict::of(Some(k.rank)));
        // The nearest are sorted, their deltas are to the instruction's cosine, and as many
        // lie above it as the rank says.
        assert_eq!(k.nearest.len(), NEAREST);
        for w in k.nearest.windows(2) {
            assert!(w[0].cosine >= w[1].cosine);
        }
        for n in &k.nearest {
            assert!((n.delta - (n.cosine - r.cosine)).abs() < 1e-12);
        }
        let above = k.nearest.iter().filter(|n| n.delta > 0.0).count();
        assert_eq!(above, (k.rank - 1).min(NEAREST));
        if k.rank <= NEAREST {
            let own = &k.nearest[k.rank - 1];
            assert_eq!((own.text.as_str(), own.delta), (r.target.as_str(), 0.0));
        }
        // The text collapses the run list and says the verdict and the chance.
        let text = r.to_string();
        let hidden = r.sequence.len() - 2 * RUN_ENDS;
        assert!(text.contains(&format!("… {hidden} more …")), "{text}");
        assert!(text.contains("verdict: "), "{text}");
        assert!(text.contains("chance among 89 instructions: rank 45, top-1 1.1%, top-5 5.6%"));
        assert!(text.lines().count() <= 13, "{text}");
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["ranking"]["chance"]["rank"], 45.0);
        assert_eq!(json["scope"], "all");
        assert_eq!(json["sequence"].as_array().unwrap().len(), r.sequence.len());
    }

    #[test]
    fn the_verdict_reads_the_rank_against_chance_item2() {
        let mut s = loaded();
        assert!(s.apply_line("step 5").is_ok());
        let mut r = ok(&mut s, "recon");
        let mut with = |rank: usize| {
            let k = r.ranking.as_mut().unwrap();
            k.rank = rank;
            r.verdict = Verdict::of(Some(rank));
            r.verdict_line()
        };
        assert_eq!(
            with(1),
            "identifies the instruction (rank 1 of 89; chance top-1 1.1%)"
        );
        assert_eq!(
            with(3),
            "close (rank 3 of 89, in the top 5; chance top-5 5.6%)"
        );
        assert_eq!(with(40), "does not identify it (rank 40 of 89, chance 45)");
        assert_eq!(
            with(68),
            "does not identify it (rank 68 of 89, chance 45), worse than chance"
        );
        assert_eq!(Verdict::of(None), Verdict::Unranked);
        assert_eq!(Verdict::of(Some(5)), Verdict::Close);
        assert_eq!(Verdict::of(Some(6)), Verdict::NotIdentified);
        assert_eq!(Chance::of(4).rank_text(), "2.5");
        assert_eq!(Chance::of(4).top5, 1.0);
    }

    #[test]
    fn long_lists_collapse_to_their_ends_item2() {
        let v: Vec<u32> = (0..10).collect();
        assert_eq!(collapsed(&v, 3), (&v[..3], 4, &v[7..]));
        assert_eq!(collapsed(&v[..7], 3), (&v[..7], 0, &[][..]));
        assert_eq!(collapsed(&v[..8], 3), (&v[..3], 2, &v[5..8]));
    }
}
