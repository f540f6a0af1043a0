//! What the tables print besides the figures: the paper's numbers, the methods' paper-style
//! names, and `mean ± std`.

use super::common::RANDOM;

/// The paper's success rate (SPEC.md §5, Table 1) of a level and method, as printed: LCSD,
/// Lang+Diffusion and the Decision-Transformer methods Lang+DT and LISA (`lang-dt`, `lisa`). The
/// paper has no BabyAI numbers for LISA+init, LCSD+DT or its "diffusion encoder" /
/// Diffusion-LISA ablation.
pub fn paper_success(level: &str, method: &str) -> Option<&'static str> {
    // LCSD, Lang+Diffusion, Lang+DT, LISA.
    let row: [&str; 4] = match level {
        "GoToSeq" => ["67.8 ± 8.2", "65.2", "62.1", "65.4"],
        "SynthSeq" => ["57.6 ± 2.2", "55.1", "52.1", "53.3"],
        "BossLevel" => ["60.5 ± 7.4", "55.0", "60.1", "58.0"],
        _ => return None,
    };
    match method {
        "lcsd" => Some(row[0]),
        "lang-diffusion" => Some(row[1]),
        "lang-dt" => Some(row[2]),
        "lisa" => Some(row[3]),
        _ => None,
    }
}

/// The paper-style name of a method (`LCSD`, `Lang+Diffusion`, `Diffusion-LISA`, ...).
pub fn method_label(method: &str) -> &str {
    match method {
        "lcsd" => "LCSD",
        "lang-diffusion" => "Lang+Diffusion",
        "diffusion-lisa" => "Diffusion-LISA",
        "diffusion-lisa-init" => "Diffusion-LISA+init",
        "lcsd-no-reinit" => "LCSD w/o reinit",
        "lcsd-no-decoder" => "LCSD w/o decoder",
        "lang-dt" => "Lang+DT",
        "lisa" => "LISA",
        "lisa-init" => "LISA+init",
        "lcsd-dt" => "LCSD+DT",
        RANDOM => "uniformly random actions (floor)",
        m => m,
    }
}

/// Mean and sample standard deviation (0 for one value).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// `mean ± std` of `v` at `prec` decimals; one value without the std; `-` for none.
pub(super) fn fmt_ms(v: &[f64], prec: usize) -> String {
    match v.len() {
        0 => "-".into(),
        1 => format!("{:.prec$}", v[0]),
        _ => {
            let (m, s) = mean_std(v);
            format!("{m:.prec$} ± {s:.prec$}")
        }
    }
}
