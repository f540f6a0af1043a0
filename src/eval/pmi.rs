//! Lift and pointwise mutual information of a code-by-word count matrix: the skill-word map
//! normalised against word frequency, so that a word shows up in the codes it belongs to rather
//! than in every code (P(word | code) alone is dominated by the frequent words: every row reads
//! "and, box, ball, key").
//!
//! With `c` the count of (code k, word j), `r` code k's row total, `w` word j's column total and
//! `T` the grand total:
//!
//! * **lift** = P(word | code) / P(word) = `c·T / (r·w)`: 1 where the word is as frequent under
//!   the code as overall, 2 where twice as frequent, 0 where never seen with it.
//! * **PMI** = log₂ lift, in bits: 0 at chance, +1 bit per doubling. A zero count has PMI −∞;
//!   it is drawn at the floor [`PMI_FLOOR_BITS`] (a sixteenth of the chance rate or less).
//!
//! **Minimum count.** A code or word with few counts gives extreme, meaningless ratios (a word
//! seen a handful of times under one code has a lift of `T / r`). A row or column whose total is
//! below [`PMI_MIN_COUNT`] is treated as no evidence either way: lift 1, PMI 0.

/// Rows (codes) and columns (words) with fewer counts than this are left at chance (lift 1,
/// PMI 0): too little evidence for a ratio.
pub const PMI_MIN_COUNT: f64 = 20.0;

/// The PMI given to a zero count (and the lowest PMI drawn), in bits: −4 bits is a sixteenth of
/// the chance rate.
pub const PMI_FLOOR_BITS: f64 = -4.0;

/// Row totals, column totals and the grand total of a (possibly ragged) matrix; missing entries
/// count as zero.
fn margins(counts: &[Vec<f64>]) -> (Vec<f64>, Vec<f64>, f64) {
    let nc = counts.iter().map(Vec::len).max().unwrap_or(0);
    let rows: Vec<f64> = counts.iter().map(|r| r.iter().sum()).collect();
    let cols: Vec<f64> = (0..nc)
        .map(|j| counts.iter().filter_map(|r| r.get(j)).sum())
        .collect();
    let total = rows.iter().sum();
    (rows, cols, total)
}

/// `f(count, row total, column total, grand total)` for every cell, or `neutral` where the row or
/// column has too few counts (see the module documentation).
fn per_cell(
    counts: &[Vec<f64>],
    neutral: f64,
    f: impl Fn(f64, f64, f64, f64) -> f64,
) -> Vec<Vec<f64>> {
    let (rows, cols, total) = margins(counts);
    counts
        .iter()
        .zip(&rows)
        .map(|(r, &rt)| {
            r.iter()
                .zip(&cols)
                .map(|(&c, &ct)| {
                    if rt < PMI_MIN_COUNT || ct < PMI_MIN_COUNT {
                        neutral
                    } else {
                        f(c, rt, ct, total)
                    }
                })
                .collect()
        })
        .collect()
}

/// The lift of every cell, `P(word | code) / P(word) = c·T / (r·w)`; 1 for a row or column with
/// fewer than [`PMI_MIN_COUNT`] counts.
pub fn lift(counts: &[Vec<f64>]) -> Vec<Vec<f64>> {
    per_cell(counts, 1.0, |c, r, w, t| c * t / (r * w))
}

/// The pointwise mutual information of every cell in bits, `log₂ (c·T / (r·w))`, at least
/// [`PMI_FLOOR_BITS`] (a zero count is the floor); 0 for a row or column with fewer than
/// [`PMI_MIN_COUNT`] counts.
pub fn pmi_bits(counts: &[Vec<f64>]) -> Vec<Vec<f64>> {
    per_cell(counts, 0.0, |c, r, w, t| {
        if c <= 0.0 {
            PMI_FLOOR_BITS
        } else {
            (c * t / (r * w)).log2().max(PMI_FLOOR_BITS)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 12 item 4: on a hand-built map, "and" (in every code at its overall rate) has PMI 0
    /// and lift 1 though it is the most frequent word in every row; "red" (code 0 only) and
    /// "key" (code 1 only) are high in their code and at the floor elsewhere; a rare word is
    /// left at chance.
    #[test]
    fn pmi_separates_code_words_from_frequent_ones_item4() {
        // Words: and, red, key, rare. Code totals 200 and 200, grand total 400.
        let counts = vec![vec![100.0, 100.0, 0.0, 0.0], vec![100.0, 0.0, 95.0, 5.0]];
        let l = lift(&counts);
        let p = pmi_bits(&counts);
        // and: c = 100, r = 200, w = 200, T = 400 -> lift 1, PMI 0.
        assert_eq!(l[0][0], 1.0);
        assert_eq!(l[1][0], 1.0);
        assert_eq!(p[0][0], 0.0);
        assert_eq!(p[1][0], 0.0);
        // red under code 0: 100·400 / (200·100) = 2 -> 1 bit; never under code 1 -> floor.
        assert_eq!(l[0][1], 2.0);
        assert_eq!(p[0][1], 1.0);
        assert_eq!(l[1][1], 0.0);
        assert_eq!(p[1][1], PMI_FLOOR_BITS);
        // key under code 1: 95·400 / (200·95) = 2.
        assert!((p[1][2] - 1.0).abs() < 1e-12);
        assert_eq!(p[0][2], PMI_FLOOR_BITS);
        // rare: 5 counts in all (< PMI_MIN_COUNT): chance, not 1 bit.
        assert_eq!((l[1][3], p[1][3]), (1.0, 0.0));
        assert_eq!((l[0][3], p[0][3]), (1.0, 0.0));
        // The frequent word is below the code-specific ones in PMI though not in counts.
        assert!(p[0][1] > p[0][0] && counts[0][0] >= counts[0][1]);
    }

    #[test]
    fn a_code_with_few_counts_and_an_empty_matrix_stay_neutral_item4() {
        let counts = vec![vec![50.0, 50.0], vec![3.0, 0.0]];
        let p = pmi_bits(&counts);
        assert_eq!(p[1], [0.0, 0.0], "code 1 has 3 counts: no evidence");
        assert!(p[0][1] > 0.0 && p[0][0] < 0.0);
        assert!(pmi_bits(&[]).is_empty());
        assert_eq!(lift(&[vec![0.0, 0.0]]), [[1.0, 1.0]]);
        // A ragged matrix does not panic; the missing cells are not produced.
        assert_eq!(pmi_bits(&[vec![30.0, 30.0], vec![40.0]])[1].len(), 1);
    }
}
