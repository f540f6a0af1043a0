//! Unit tests of the report module's pieces that are not visible through the public API.

use super::codebook::perplexity;
use super::input::{normalise_matrix, MatrixNorm};

#[test]
fn perplexity_of_uniform_and_single() {
    assert!((perplexity(&[5, 5, 5, 5]) - 4.0).abs() < 1e-12);
    assert!((perplexity(&[7, 0, 0]) - 1.0).abs() < 1e-12);
    assert_eq!(perplexity(&[0, 0]), 0.0);
}

#[test]
fn normalisations() {
    let m = vec![vec![1.0, 3.0], vec![0.0, 0.0], vec![1.0, 1.0]];
    let r = normalise_matrix(&m, MatrixNorm::PerRow);
    assert_eq!(r, vec![vec![0.25, 0.75], vec![0.0, 0.0], vec![0.5, 0.5]]);
    let c = normalise_matrix(&m, MatrixNorm::PerCol);
    assert_eq!(c, vec![vec![0.5, 0.75], vec![0.0, 0.0], vec![0.5, 0.25]]);
    assert_eq!(normalise_matrix(&m, MatrixNorm::Raw), m);
}
