//! The tables: the Markdown results table beside the paper's numbers, and the README block
//! between [`TABLE_BEGIN`] and [`TABLE_END`].

use super::common::{file_err, parse_method, write_atomic, Result, RANDOM, TABLE_BEGIN, TABLE_END};
use super::labels::{fmt_ms, mean_std, method_label, paper_success};
use super::protocol::Plan;
use super::results::{HeldoutFigures, Row, SamplerFigures};
use crate::env::babyai::Level;
use crate::eval;
use crate::model::Method;
use crate::train::TrainConfig;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Flattened `a.b.c = value` differences between two JSON values.
fn json_diff(prefix: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                let null = serde_json::Value::Null;
                json_diff(
                    &p,
                    x.get(k).unwrap_or(&null),
                    y.get(k).unwrap_or(&null),
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("`{prefix} = {a}`")),
        _ => {}
    }
}

/// The training configuration's differences from `TrainConfig::default()` (method, seed and
/// text encoder left out), e.g. "`max_iterations = 3000`".
pub fn train_differences(plan: &Plan) -> Vec<String> {
    let blank = |tc: &TrainConfig| {
        let mut v = serde_json::to_value(tc).unwrap_or(serde_json::Value::Null);
        if let Some(t) = v.as_object_mut() {
            t.remove("seed");
            t.remove("text_encoder");
            if let Some(m) = t.get_mut("model").and_then(|m| m.as_object_mut()) {
                m.remove("method");
            }
        }
        v
    };
    let mut out = Vec::new();
    json_diff(
        "",
        &blank(&plan.base),
        &blank(&TrainConfig::default()),
        &mut out,
    );
    out
}

/// The Markdown tables of `plan` from `rows`: success per level and method (mean ± std over
/// training seeds, per sampler and step cap, seeds done / planned, the paper's number), then
/// the skills table. Rows of other protocols are counted in a note, never mixed in.
pub fn table(plan: &Plan, rows: &[Row], legacy_rows: usize) -> String {
    let mine: Vec<&Row> = rows.iter().filter(|r| plan.owns(r)).collect();
    let hashes: BTreeMap<Level, String> = plan.levels.iter().map(|&l| (l, plan.hash(l))).collect();
    let steps = plan.base.model.diffusion_steps;
    let slugs: Vec<String> = plan
        .samplers
        .iter()
        .map(|s| eval::sampler_slug(s, steps))
        .collect();
    let names = plan.sampler_names();
    let p = &plan.protocol;
    let mut s = String::new();

    // The protocol.
    let mut hash_list: Vec<&String> = hashes.values().collect();
    hash_list.sort();
    hash_list.dedup();
    let demos = if p.level_demos.is_empty() {
        format!(
            "{} bot demonstrations per level (level seeds 0..{})",
            p.demos,
            p.demos - 1
        )
    } else {
        let per: Vec<String> = plan
            .levels
            .iter()
            .map(|&l| format!("{} {}", l.short_name(), p.demos_for(l)))
            .collect();
        format!("bot demonstrations per level: {}", per.join(", "))
    };
    let diffs = train_differences(plan);
    let caps: Vec<String> = plan
        .levels
        .iter()
        .filter_map(|&l| {
            mine.iter()
                .find(|r| r.level == l)
                .map(|r| format!("{} {}", l.short_name(), r.lisa_cap.steps))
        })
        .collect();
    let _ = writeln!(
        s,
        "Protocol `{}` ({}; hash {}): {demos}; text encoder `{}`; training: `TrainConfig` defaults{}; {} evaluation episodes per run and sampler on level seeds {} + {} · 10⁶ + i (disjoint from training); samplers {}; success under the level's own step limit and under LISA's cap (2 × the longest training demonstration{}); {} held-out demonstrations per level for retrieval. Success % is the mean ± sample std over training seeds.",
        p.name,
        plan.source,
        hash_list
            .iter()
            .map(|h| format!("`{}`", &h[..12]))
            .collect::<Vec<_>>()
            .join(", "),
        p.encoder,
        if diffs.is_empty() {
            String::new()
        } else {
            format!(" except {}", diffs.join(", "))
        },
        p.eval_episodes,
        eval::EVAL_SEED_BASE,
        p.eval_seed,
        names.join(" and "),
        if caps.is_empty() {
            String::new()
        } else {
            format!(": {} steps", caps.join(", "))
        },
        p.heldout
    );
    if plan
        .cells
        .iter()
        .any(|c| c.method.is_some_and(Method::uses_dt))
    {
        let _ = writeln!(
            s,
            "\nDecision-Transformer policies (Lang+DT, LISA, LISA+init, LCSD+DT) act by the argmax of their logits, with no sampler: their one evaluation is shown in the {} columns.",
            names.first().map_or("first sampler's", String::as_str)
        );
    }
    let planned_cells = plan.cells.len();
    let done_cells = plan
        .cells
        .iter()
        .filter(|c| mine.iter().any(|r| r.matches(c, &hashes[&c.level])))
        .count();
    s.push('\n');
    if done_cells < planned_cells {
        let _ = writeln!(
            s,
            "**Partial: {done_cells} of {planned_cells} cells done.** Rows marked *partial* have fewer training seeds than planned.\n"
        );
    } else {
        let _ = writeln!(s, "All {planned_cells} cells done.\n");
    }

    // Success.
    let _ = write!(s, "| level | method | paper |");
    for n in &names {
        let _ = write!(s, " {n}, level limit | {n}, LISA cap |");
    }
    let _ = writeln!(s, " seeds | episodes per run |");
    let _ = write!(s, "|---|---|---|");
    for _ in &names {
        let _ = write!(s, "---|---|");
    }
    let _ = writeln!(s, "---|---|");
    let mut methods: Vec<String> = Vec::new();
    for c in &plan.cells {
        let m = c.method_name().to_string();
        if !methods.contains(&m) {
            methods.push(m);
        }
    }
    // The floor last.
    methods.sort_by_key(|m| m == RANDOM);
    let rows_of = |l: Level, m: &str| -> Vec<&Row> {
        let mut v: Vec<&Row> = mine
            .iter()
            .copied()
            .filter(|r| r.level == l && r.method == m)
            .collect();
        v.sort_by_key(|r| r.seed);
        v.dedup_by_key(|r| r.seed);
        v
    };
    for &l in &plan.levels {
        for m in &methods {
            let planned = plan.planned_seeds(l, m);
            if planned == 0 {
                continue;
            }
            let rs = rows_of(l, m);
            let _ = write!(
                s,
                "| {} | {} | {} |",
                l.short_name(),
                method_label(m),
                paper_success(l.short_name(), m).unwrap_or("-")
            );
            for (i, slug) in slugs.iter().enumerate() {
                for cap in ["level", "lisa"] {
                    let v: Vec<f64> = rs
                        .iter()
                        .filter_map(|r| {
                            if i == 0 {
                                r.first_sampler(slug)
                            } else {
                                r.sampler(slug)
                            }
                        })
                        .filter_map(|f| f.cap(cap))
                        .map(|c| 100.0 * c.success_rate)
                        .collect();
                    let _ = write!(s, " {} |", fmt_ms(&v, 1));
                }
            }
            let mut eps: Vec<usize> = rs
                .iter()
                .flat_map(|r| r.eval.iter().map(|e| e.episodes))
                .collect();
            eps.sort_unstable();
            eps.dedup();
            let eps = if eps.is_empty() {
                "-".to_string()
            } else {
                eps.iter()
                    .map(|e| e.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let seeds = if m == RANDOM {
                if rs.is_empty() { "0/1" } else { "1/1" }.to_string()
            } else if (rs.len() as u64) < planned {
                format!("{}/{planned} (partial)", rs.len())
            } else {
                format!("{}/{planned}", rs.len())
            };
            let _ = writeln!(s, " {seeds} | {eps} |");
        }
    }

    // Skills.
    let first_name = names.first().cloned().unwrap_or_default();
    let first_slug = slugs.first().cloned().unwrap_or_default();
    let _ = writeln!(
        s,
        "\nSkills (mean ± std over training seeds): codes used and perplexity of the codes chosen during the {first_name} evaluation (of {} codes); on the held-out demonstrations, retrieval of the true instruction from the decoder's reconstruction among their distinct instructions (top-1 / top-5, with chance), the reconstruction's cosine to the instruction embedding, and the plug-in MI(code; instruction word) of the skills the encoder picks; MI on the {first_name} evaluation episodes; mean skill run length in training (when logged).\n",
        plan.base.model.num_codes
    );
    let _ = writeln!(
        s,
        "| level | method | codes used | perplexity | held-out top-1 / top-5 (chance) | recon cosine | MI held-out (bits) | MI eval (bits) | run length |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for &l in &plan.levels {
        for m in &methods {
            if m == RANDOM || plan.planned_seeds(l, m) == 0 {
                continue;
            }
            let rs = rows_of(l, m);
            let ev = |f: &dyn Fn(&SamplerFigures) -> Option<f64>| -> Vec<f64> {
                rs.iter()
                    .filter_map(|r| r.first_sampler(&first_slug).and_then(f))
                    .collect()
            };
            let ho = |f: &dyn Fn(&HeldoutFigures) -> Option<f64>| -> Vec<f64> {
                rs.iter()
                    .filter_map(|r| r.heldout.as_ref().and_then(f))
                    .collect()
            };
            let na = |v: Vec<f64>, prec: usize| {
                if v.is_empty() && !rs.is_empty() {
                    "n/a".to_string()
                } else {
                    fmt_ms(&v, prec)
                }
            };
            let top1 = ho(&|h| h.retrieval_top1.map(|x| 100.0 * x));
            let top5 = ho(&|h| h.retrieval_top5.map(|x| 100.0 * x));
            let chance1 = ho(&|h| Some(100.0 * h.chance_top1));
            let chance5 = ho(&|h| Some(100.0 * h.chance_top5));
            let retr = if top1.is_empty() {
                na(Vec::new(), 1)
            } else {
                format!(
                    "{} / {} % ({:.1} / {:.1} %)",
                    fmt_ms(&top1, 1),
                    fmt_ms(&top5, 1),
                    mean_std(&chance1).0,
                    mean_std(&chance5).0
                )
            };
            // Methods without skills have no run length, whatever the log says.
            let skills = parse_method(m)
                .ok()
                .flatten()
                .is_some_and(Method::uses_skills);
            let run_len: Vec<f64> = rs
                .iter()
                .filter(|_| skills)
                .filter_map(|r| r.mean_run_length)
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                l.short_name(),
                method_label(m),
                na(ev(&|f| f.codes_used.map(|c| c as f64)), 1),
                na(ev(&|f| f.perplexity), 2),
                retr,
                na(ho(&|h| h.recon_cosine), 3),
                na(ho(&|h| h.mi_bits), 3),
                na(ev(&|f| f.mi_bits), 3),
                if !skills && !rs.is_empty() {
                    "n/a".to_string()
                } else if run_len.is_empty() {
                    "-".to_string()
                } else {
                    fmt_ms(&run_len, 2)
                },
            );
        }
    }

    // What is not in the table.
    let mut others: BTreeMap<(String, String), usize> = BTreeMap::new();
    for r in rows.iter().filter(|r| !plan.owns(r)) {
        *others
            .entry((
                r.protocol.clone(),
                r.protocol_hash.chars().take(12).collect(),
            ))
            .or_default() += 1;
    }
    if !others.is_empty() || legacy_rows > 0 {
        s.push('\n');
        let mut parts: Vec<String> = others
            .iter()
            .map(|((name, h), n)| format!("{n} of protocol `{name}` (hash `{h}`)"))
            .collect();
        if legacy_rows > 0 {
            parts.push(format!(
                "{legacy_rows} in the first session's format (no protocol hash)"
            ));
        }
        let _ = writeln!(
            s,
            "Not in these tables: rows of other protocols or levels: {}.",
            parts.join("; ")
        );
    }
    s
}

/// `text` with the lines strictly between the [`TABLE_BEGIN`] and [`TABLE_END`] marker lines
/// replaced by `block`. Errors when a marker is missing, repeated or out of order.
pub fn replace_between_markers(text: &str, block: &str) -> std::result::Result<String, String> {
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    let find = |m: &str| -> Vec<usize> {
        lines
            .iter()
            .enumerate()
            .filter(|(_, l)| l.trim() == m)
            .map(|(i, _)| i)
            .collect()
    };
    let (b, e) = (find(TABLE_BEGIN), find(TABLE_END));
    match (b.as_slice(), e.as_slice()) {
        ([b], [e]) if b < e => {
            let mut out: String = lines[..=*b].concat();
            if !out.ends_with('\n') {
                out.push('\n');
            }
            out.push_str(block);
            if !block.ends_with('\n') {
                out.push('\n');
            }
            out.push_str(&lines[*e..].concat());
            Ok(out)
        }
        ([], _) | (_, []) => Err(format!(
            "the marker lines `{TABLE_BEGIN}` and `{TABLE_END}` are not both there; add them where the table goes"
        )),
        ([_], [_]) => Err(format!("`{TABLE_END}` comes before `{TABLE_BEGIN}`")),
        _ => Err("the marker lines appear more than once".into()),
    }
}

/// Replaces the table block of the file at `path` ([`replace_between_markers`]), writing a
/// temporary file and renaming it into place.
pub fn update_readme(path: &Path, block: &str) -> Result<()> {
    let text = crate::limits::read_to_string_bounded(
        path,
        crate::limits::MAX_README_BYTES,
        "MAX_README_BYTES",
    )
    .map_err(|e| file_err(path, format!("reading: {e}")))?;
    let new = replace_between_markers(&text, block).map_err(|e| file_err(path, e))?;
    write_atomic(path, new.as_bytes())
}
