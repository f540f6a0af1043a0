//! Codebook statistics: the mutual information of SPEC.md §6 (LISA's definition), perplexity,
//! codes used and dead codes.
//!
//! `p(z | x) = softmax_z(−‖x − z‖² / 2)` over the codebook for each encoder output x;
//! `MI = H(Z) − H(Z | X)` with `H(Z)` the entropy of the batch-mean assignment and `H(Z | X)`
//! the mean per-sample entropy, in bits.

/// Soft assignments (B · M, row-major), `softmax(−‖x_i − z_k‖² / 2)` computed stably in f64.
pub fn soft_assignment(x: &[f32], codes: &[f32], dim: usize) -> Vec<f64> {
    soft_assignment_tau(x, codes, dim, 1.0)
}

/// Soft assignments with temperature `tau`: `softmax(−‖x_i − z_k‖² / (2 tau))` (`tau = 1` is
/// SPEC.md §6's definition).
pub fn soft_assignment_tau(x: &[f32], codes: &[f32], dim: usize, tau: f64) -> Vec<f64> {
    let m = codes.len() / dim;
    let scale = 0.5 / tau;
    let mut out = Vec::with_capacity(x.len() / dim * m);
    for xi in x.chunks_exact(dim) {
        let logits: Vec<f64> = codes
            .chunks_exact(dim)
            .map(|c| {
                -scale
                    * xi.iter()
                        .zip(c)
                        .map(|(a, b)| {
                            let d = *a as f64 - *b as f64;
                            d * d
                        })
                        .sum::<f64>()
            })
            .collect();
        let mx = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = logits.iter().map(|l| (l - mx).exp()).collect();
        let s: f64 = e.iter().sum();
        out.extend(e.iter().map(|v| v / s));
    }
    out
}

/// Entropy in bits of a probability vector (zeros contribute nothing).
pub fn entropy_bits(p: &[f64]) -> f64 {
    p.iter().filter(|&&v| v > 0.0).map(|&v| -v * v.log2()).sum()
}

/// `H(Z) − H(Z|X)` in bits for encoder outputs `x` (B · d) and `codes` (M · d); 0 for an empty
/// batch.
pub fn mutual_information_bits(x: &[f32], codes: &[f32], dim: usize) -> f64 {
    mutual_information_bits_tau(x, codes, dim, 1.0)
}

/// Mean squared distance between distinct codes (0 with fewer than two codes).
pub fn mean_code_sq_distance(codes: &[f32], dim: usize) -> f64 {
    let rows: Vec<&[f32]> = codes.chunks_exact(dim).collect();
    let (mut sum, mut n) = (0.0f64, 0usize);
    for (j, a) in rows.iter().enumerate() {
        for b in &rows[j + 1..] {
            sum += a
                .iter()
                .zip(b.iter())
                .map(|(u, v)| (*u as f64 - *v as f64).powi(2))
                .sum::<f64>();
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

/// The same MI with the temperature set relative to the codebook's spread:
/// `tau = relative · mean_{j≠k} ‖z_j − z_k‖²`. With SPEC's `tau = 1` the MI is ~0 whenever codes
/// and encoder outputs sit within distance ≪ 1 of each other (as they do in BabyAI training),
/// whatever the assignment structure; this scale-free variant shows how the structure evolves.
pub fn mutual_information_bits_relative(
    x: &[f32],
    codes: &[f32],
    dim: usize,
    relative: f64,
) -> f64 {
    let spread = mean_code_sq_distance(codes, dim);
    if spread <= 0.0 || relative <= 0.0 || !spread.is_finite() {
        return 0.0;
    }
    mutual_information_bits_tau(x, codes, dim, relative * spread)
}

/// `H(Z) − H(Z|X)` in bits with soft assignments at temperature `tau`.
pub fn mutual_information_bits_tau(x: &[f32], codes: &[f32], dim: usize, tau: f64) -> f64 {
    let m = codes.len() / dim;
    let b = x.len() / dim;
    if b == 0 || m == 0 {
        return 0.0;
    }
    let p = soft_assignment_tau(x, codes, dim, tau);
    let mut mean = vec![0f64; m];
    let mut h_cond = 0.0;
    for row in p.chunks_exact(m) {
        for (a, v) in mean.iter_mut().zip(row) {
            *a += v / b as f64;
        }
        h_cond += entropy_bits(row) / b as f64;
    }
    (entropy_bits(&mean) - h_cond).max(0.0)
}

/// Selections per code.
pub fn usage_counts(indices: &[u32], num_codes: usize) -> Vec<u64> {
    let mut c = vec![0u64; num_codes];
    for &i in indices {
        if let Some(v) = c.get_mut(i as usize) {
            *v += 1;
        }
    }
    c
}

/// Entropy (bits) of the empirical code distribution.
pub fn usage_entropy_bits(counts: &[u64]) -> f64 {
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return 0.0;
    }
    let p: Vec<f64> = counts.iter().map(|&c| c as f64 / total as f64).collect();
    entropy_bits(&p)
}

/// `exp(H(z))` of the empirical code distribution (= 2^bits): the effective number of codes.
pub fn perplexity(counts: &[u64]) -> f64 {
    usage_entropy_bits(counts).exp2()
}

/// Number of codes selected at least once.
pub fn codes_used(counts: &[u64]) -> usize {
    counts.iter().filter(|&&c| c > 0).count()
}

/// Codes never selected.
pub fn dead_codes(counts: &[u64]) -> Vec<usize> {
    counts
        .iter()
        .enumerate()
        .filter(|(_, &c)| c == 0)
        .map(|(i, _)| i)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mi_extremes() {
        let m = 8;
        let d = 2;
        // codes far apart on a line
        let codes: Vec<f32> = (0..m).flat_map(|k| [100.0 * k as f32, 0.0]).collect();
        // one output exactly at each code: a perfect one-hot spread
        let mi = mutual_information_bits(&codes, &codes, d);
        assert!((mi - (m as f64).log2()).abs() < 1e-9, "{mi}");
        // identical assignments: every output the same point
        let same: Vec<f32> = (0..50).flat_map(|_| [37.0f32, 1.0]).collect();
        assert!(mutual_information_bits(&same, &codes, d).abs() < 1e-12);
        // everything at one code
        let one: Vec<f32> = (0..50).flat_map(|_| [200.0f32, 0.0]).collect();
        assert!(mutual_information_bits(&one, &codes, d) < 1e-9);
        // soft assignment rows sum to one
        let p = soft_assignment(&[1.0, 2.0], &[0.0, 0.0, 1.0, 1.0, 5.0, 5.0], 2);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(p[1] > p[0] && p[0] > p[2]);
    }

    #[test]
    fn relative_mi_is_scale_free_and_sees_structure_spec_mi_misses() {
        let (m, d) = (4, 2);
        // Codes and outputs within distance << 1: SPEC's tau = 1 sees almost nothing...
        let codes: Vec<f32> = (0..m).flat_map(|k| [0.01 * k as f32, 0.0]).collect();
        let x: Vec<f32> = (0..40)
            .flat_map(|i| [0.01 * (i % m) as f32 + 0.0005, 0.0])
            .collect();
        assert!(mutual_information_bits(&x, &codes, d) < 1e-3);
        // ...the relative temperature sees the 4 clusters (close to 2 bits).
        let rel = mutual_information_bits_relative(&x, &codes, d, 0.01);
        assert!(rel > 1.5 && rel <= 2.0 + 1e-9, "{rel}");
        // Scaling everything by 1000 changes nothing.
        let s = |v: &[f32]| v.iter().map(|a| a * 1000.0).collect::<Vec<f32>>();
        let rel2 = mutual_information_bits_relative(&s(&x), &s(&codes), d, 0.01);
        assert!((rel - rel2).abs() < 1e-6, "{rel} vs {rel2}");
        // All outputs on one code: no information.
        let one: Vec<f32> = (0..40).flat_map(|_| [0.0f32, 0.0]).collect();
        assert!(mutual_information_bits_relative(&one, &codes, d, 0.01) < 1e-6);
        // One code: 0, not NaN.
        assert_eq!(
            mutual_information_bits_relative(&x, &codes[..2], d, 0.1),
            0.0
        );
        assert!((mean_code_sq_distance(&[0.0, 0.0, 3.0, 4.0], 2) - 25.0).abs() < 1e-12);
    }

    #[test]
    fn usage_stats() {
        let c = usage_counts(&[0, 0, 1, 3, 3, 3, 9], 4);
        assert_eq!(c, vec![2, 1, 0, 3]);
        assert_eq!(codes_used(&c), 3);
        assert_eq!(dead_codes(&c), vec![2]);
        assert!((perplexity(&[5, 5, 5, 5]) - 4.0).abs() < 1e-12);
        assert!((perplexity(&[7, 0, 0]) - 1.0).abs() < 1e-12);
        assert_eq!(perplexity(&[0, 0]), 1.0);
    }
}
