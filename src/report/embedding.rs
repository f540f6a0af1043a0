//! The embedding view's data: a sample of the skill encoder's outputs and the codebook's vectors
//! projected to 2-D by principal component analysis ([`pca`]), each point carrying its code,
//! episode, step and instruction, each code its uses and whether it is dead. Plain data, so the
//! PNG writer ([`super::embedding_png`]), the TUI and the GUI draw the same projection.
//!
//! The principal axes are fitted on the sampled outputs and the code vectors together, so that
//! codes far from every output (dead ones, typically) stay in the picture.

use super::ReportError;
use crate::eval::EncoderSample;
use serde::{Deserialize, Serialize};

/// The first two principal axes of a set of points.
#[derive(Clone, Debug, PartialEq)]
pub struct Pca {
    /// The points' mean.
    pub mean: Vec<f64>,
    /// Unit vectors of the first and second principal axes (the second is all zero for 1-D
    /// data); each has its largest-magnitude entry positive, so the result is deterministic.
    pub axes: [Vec<f64>; 2],
    /// The variance along each axis.
    pub variance: [f64; 2],
    /// The total variance (the covariance's trace).
    pub total_variance: f64,
}

impl Pca {
    /// The point's coordinates on the two axes.
    pub fn project(&self, p: &[f64]) -> [f64; 2] {
        let c = |a: &[f64]| -> f64 {
            p.iter()
                .zip(&self.mean)
                .zip(a)
                .map(|((x, m), v)| (x - m) * v)
                .sum()
        };
        [c(&self.axes[0]), c(&self.axes[1])]
    }

    /// The fraction of the total variance along each axis (0 for constant data).
    pub fn explained(&self) -> [f64; 2] {
        if self.total_variance > 0.0 {
            self.variance.map(|v| v / self.total_variance)
        } else {
            [0.0, 0.0]
        }
    }
}

/// Eigen-decomposition of a symmetric matrix by cyclic Jacobi rotations: (eigenvalues,
/// eigenvectors as columns `v[i][k]`). Deterministic; accurate to rounding for the small
/// matrices (the skill dimension) it is used on.
fn jacobi(mut a: Vec<Vec<f64>>) -> (Vec<f64>, Vec<Vec<f64>>) {
    let n = a.len();
    let mut v: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..n)
            .map(|i| a[i][i] * a[i][i])
            .sum::<f64>()
            .max(f64::MIN_POSITIVE);
        if off <= 1e-30 * scale {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if a[p][q] == 0.0 {
                    continue;
                }
                // The rotation that zeroes a[p][q] (Golub & Van Loan, Algorithm 8.4.1).
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                // signum(0) is 1: a 45° rotation for equal diagonal entries.
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let new_p: Vec<f64> = a[p].iter().zip(&a[q]).map(|(x, y)| c * x - s * y).collect();
                let new_q: Vec<f64> = a[p].iter().zip(&a[q]).map(|(x, y)| s * x + c * y).collect();
                a[p] = new_p;
                a[q] = new_q;
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i][i]).collect(), v)
}

/// The first two principal axes of `points` (rows of one length, at least one row), from the
/// eigenvectors of their covariance (divided by the number of points).
pub fn pca(points: &[Vec<f64>]) -> Result<Pca, ReportError> {
    let Some(first) = points.first() else {
        return Err(ReportError::Invalid("PCA of no points".into()));
    };
    let d = first.len();
    if d == 0 {
        return Err(ReportError::Invalid("PCA of 0-dimensional points".into()));
    }
    if let Some((i, p)) = points.iter().enumerate().find(|(_, p)| p.len() != d) {
        return Err(ReportError::Invalid(format!(
            "PCA: point {i} has {} values, point 0 has {d}",
            p.len()
        )));
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|x| !x.is_finite())) {
        return Err(ReportError::Invalid(format!(
            "PCA: point {i} has a value that is not finite"
        )));
    }
    let n = points.len() as f64;
    let mean: Vec<f64> = (0..d)
        .map(|j| points.iter().map(|p| p[j]).sum::<f64>() / n)
        .collect();
    let mut cov = vec![vec![0.0; d]; d];
    for p in points {
        let x: Vec<f64> = p.iter().zip(&mean).map(|(v, m)| v - m).collect();
        for (row, xi) in cov.iter_mut().zip(&x) {
            for (c, xj) in row.iter_mut().zip(&x) {
                *c += xi * xj;
            }
        }
    }
    for v in cov.iter_mut().flatten() {
        *v /= n;
    }
    let total_variance = (0..d).map(|i| cov[i][i]).sum();
    let (values, vectors) = jacobi(cov);
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]).then(a.cmp(&b)));
    let axis = |k: Option<&usize>| -> (Vec<f64>, f64) {
        let Some(&k) = k else {
            return (vec![0.0; d], 0.0);
        };
        let mut v: Vec<f64> = vectors.iter().map(|row| row[k]).collect();
        let big = v
            .iter()
            .copied()
            .fold(0.0f64, |m, x| if x.abs() > m.abs() + 1e-12 { x } else { m });
        if big < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
        (v, values[k].max(0.0))
    };
    let (a0, v0) = axis(order.first());
    let (a1, v1) = axis(order.get(1));
    Ok(Pca {
        mean,
        axes: [a0, a1],
        variance: [v0, v1],
        total_variance,
    })
}

/// The share of encoder outputs [`Embedding::view_bounds`] leaves out at each end of an axis.
pub const VIEW_TAIL: f64 = 0.01;

/// One sampled encoder output in the plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EmbeddedPoint {
    pub x: f64,
    pub y: f64,
    /// The code the quantiser chose for it.
    pub code: u32,
    pub episode: usize,
    pub step: usize,
    pub instruction: String,
}

/// One codebook vector in the plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EmbeddedCode {
    pub x: f64,
    pub y: f64,
    pub code: u32,
    /// Steps of the dataset it was chosen for.
    pub uses: u64,
    /// Never chosen on the dataset.
    pub dead: bool,
}

/// The 2-D projection the embedding view draws.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Embedding {
    pub points: Vec<EmbeddedPoint>,
    pub codes: Vec<EmbeddedCode>,
    /// The fraction of the variance along each axis.
    pub explained: [f64; 2],
    /// How many steps the points were sampled from.
    pub candidates: usize,
}

impl Embedding {
    /// Projects `sample`'s outputs and code vectors onto the first two principal axes of all of
    /// them together.
    pub fn project(sample: &EncoderSample) -> Result<Embedding, ReportError> {
        let to64 = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| f64::from(x)).collect() };
        let codes: Vec<Vec<f64>> = sample.codes.iter().map(|c| to64(c)).collect();
        let outs: Vec<Vec<f64>> = sample.points.iter().map(|p| to64(&p.z)).collect();
        let all: Vec<Vec<f64>> = outs.iter().chain(&codes).cloned().collect();
        let fit = pca(&all)?;
        let points = sample
            .points
            .iter()
            .zip(&outs)
            .map(|(p, z)| {
                let [x, y] = fit.project(z);
                EmbeddedPoint {
                    x,
                    y,
                    code: p.code.0,
                    episode: p.episode,
                    step: p.step,
                    instruction: p.instruction.clone(),
                }
            })
            .collect();
        let codes = codes
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let [x, y] = fit.project(c);
                EmbeddedCode {
                    x,
                    y,
                    code: k as u32,
                    uses: sample.usage.get(k).copied().unwrap_or(0),
                    dead: sample.is_dead(k),
                }
            })
            .collect();
        Ok(Embedding {
            points,
            codes,
            explained: fit.explained(),
            candidates: sample.candidates,
        })
    }

    /// The part of the plane a view frames first: on each axis the encoder outputs between their
    /// 1st and 99th percentiles ([`VIEW_TAIL`]) and the live code vectors within half that
    /// range beyond it, with a 5% margin. A few far outliers (and dead codes, which keep their
    /// initial vectors) would otherwise squeeze the bulk of the points into a corner; views
    /// count what falls outside ([`Embedding::outside`]) and may zoom out to it.
    pub fn view_bounds(&self) -> ([f64; 2], [f64; 2]) {
        let span = |pts: Vec<f64>, codes: Vec<f64>| {
            let mut v: Vec<f64> = pts.into_iter().filter(|x| x.is_finite()).collect();
            v.sort_by(|a, b| a.total_cmp(b));
            let (mut lo, mut hi) = match v.len() {
                0 => (f64::INFINITY, f64::NEG_INFINITY),
                n => {
                    let k = ((n as f64) * VIEW_TAIL).floor() as usize;
                    (v[k.min(n - 1)], v[(n - 1).saturating_sub(k)])
                }
            };
            let w = (hi - lo).max(0.0);
            for c in codes.into_iter().filter(|x| x.is_finite()) {
                if v.is_empty() || (c >= lo - w / 2.0 && c <= hi + w / 2.0) {
                    lo = lo.min(c);
                    hi = hi.max(c);
                }
            }
            if !lo.is_finite() || !hi.is_finite() {
                return [-1.0, 1.0];
            }
            let pad = ((hi - lo) * 0.05).max(1e-6);
            [lo - pad, hi + pad]
        };
        let live = || self.codes.iter().filter(|c| !c.dead);
        (
            span(
                self.points.iter().map(|p| p.x).collect(),
                live().map(|c| c.x).collect(),
            ),
            span(
                self.points.iter().map(|p| p.y).collect(),
                live().map(|c| c.y).collect(),
            ),
        )
    }

    /// The encoder outputs outside `bounds` (from [`Embedding::view_bounds`]).
    pub fn outside(&self, (xb, yb): ([f64; 2], [f64; 2])) -> usize {
        self.points
            .iter()
            .filter(|p| p.x < xb[0] || p.x > xb[1] || p.y < yb[0] || p.y > yb[1])
            .count()
    }

    /// The sampled point nearest to `(x, y)` in the plane (for hover), if any.
    pub fn nearest_point(&self, x: f64, y: f64) -> Option<&EmbeddedPoint> {
        self.points.iter().min_by(|a, b| {
            let da = (a.x - x).powi(2) + (a.y - y).powi(2);
            let db = (b.x - x).powi(2) + (b.y - y).powi(2);
            da.total_cmp(&db)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::EncodedStep;
    use crate::model::SkillId;

    /// A hand-computed 2-D case: points (±3, ±3)·(1, 1)/√2-ish spread, i.e. (3, 3), (-3, -3),
    /// (1, -1), (-1, 1). Mean 0; covariance [[5, 4], [4, 5]] (sums 20, 16 over 4 points):
    /// eigenvalues 9 along (1, 1)/√2 and 1 along (1, -1)/√2; explained 0.9 and 0.1.
    #[test]
    fn pca_of_a_hand_computed_case_deliver_embeddings() {
        let pts = vec![
            vec![3.0, 3.0],
            vec![-3.0, -3.0],
            vec![1.0, -1.0],
            vec![-1.0, 1.0],
        ];
        let p = pca(&pts).unwrap();
        let r = std::f64::consts::FRAC_1_SQRT_2;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(
            close(p.variance[0], 9.0) && close(p.variance[1], 1.0),
            "{p:?}"
        );
        assert!(close(p.total_variance, 10.0));
        assert!(close(p.axes[0][0], r) && close(p.axes[0][1], r), "{p:?}");
        // Second axis ±(1, -1)/√2 with the larger-magnitude entry positive: the first (tie).
        assert!(close(p.axes[1][0].abs(), r) && close(p.axes[1][0], -p.axes[1][1]));
        let [e0, e1] = p.explained();
        assert!(close(e0, 0.9) && close(e1, 0.1));
        let [x, y] = p.project(&[3.0, 3.0]);
        assert!(close(x, 3.0 * 2f64.sqrt()) && close(y, 0.0));
        // Deterministic: the same input gives the same bits.
        assert_eq!(pca(&pts).unwrap(), p);
    }

    /// Issue 12 (embeddings): the first view frames the bulk of the outputs: 2 far outliers
    /// among 200 points and a far dead code stay outside it and are counted; a live code
    /// just beyond the bulk is kept inside; an empty plane gets a unit frame.
    #[test]
    fn the_view_frames_the_bulk_and_counts_outliers_item12emb() {
        let pt = |x: f64, y: f64| EmbeddedPoint {
            x,
            y,
            code: 0,
            episode: 0,
            step: 0,
            instruction: String::new(),
        };
        let code = |x: f64, y: f64, dead: bool| EmbeddedCode {
            x,
            y,
            code: 0,
            uses: 1,
            dead,
        };
        let mut points: Vec<EmbeddedPoint> = (0..198)
            .map(|i| pt((i % 10) as f64 / 10.0, (i / 10) as f64 / 20.0))
            .collect();
        points.push(pt(500.0, 0.5));
        points.push(pt(0.5, -400.0));
        let e = Embedding {
            points,
            codes: vec![code(1.3, 0.5, false), code(90.0, 90.0, true)],
            explained: [0.5, 0.2],
            candidates: 200,
        };
        let (xb, yb) = e.view_bounds();
        assert!(xb[0] < 0.0 && xb[1] > 1.3 && xb[1] < 2.0, "{xb:?}");
        assert!(yb[0] < 0.0 && yb[0] > -1.0 && yb[1] < 2.0, "{yb:?}");
        assert_eq!(e.outside((xb, yb)), 2);
        // Without the outliers everything is inside.
        let mut bulk = e.clone();
        bulk.points.truncate(198);
        assert_eq!(bulk.outside(bulk.view_bounds()), 0);
        let none = Embedding {
            points: vec![],
            codes: vec![],
            ..e
        };
        assert_eq!(none.view_bounds(), ([-1.0, 1.0], [-1.0, 1.0]));
    }

    #[test]
    fn pca_edge_cases_are_errors_or_zero_deliver_embeddings() {
        assert!(pca(&[]).is_err());
        assert!(pca(&[vec![1.0], vec![1.0, 2.0]]).is_err());
        assert!(pca(&[vec![f64::NAN]]).is_err());
        let p = pca(&[vec![2.0], vec![4.0]]).unwrap();
        assert_eq!(p.axes[1], [0.0], "1-D data has no second axis");
        assert_eq!(p.explained(), [1.0, 0.0]);
        let p = pca(&[vec![1.0, 1.0], vec![1.0, 1.0]]).unwrap();
        assert_eq!(p.explained(), [0.0, 0.0]);
    }

    #[test]
    fn a_sample_projects_with_codes_and_dead_marks_deliver_embeddings() {
        let step = |e: usize, k: u32, z: [f32; 3]| EncodedStep {
            episode: e,
            step: 2 * e,
            instruction: format!("go to {e}"),
            code: SkillId(k),
            z: z.to_vec(),
        };
        let s = EncoderSample {
            dim: 3,
            codes: vec![
                vec![1.0, 0.0, 0.0],
                vec![-1.0, 0.0, 0.0],
                vec![0.0, 5.0, 0.0],
            ],
            usage: vec![10, 4, 0],
            points: vec![step(0, 0, [0.9, 0.1, 0.0]), step(1, 1, [-1.1, 0.0, 0.0])],
            candidates: 14,
        };
        let e = Embedding::project(&s).unwrap();
        assert_eq!(e.points.len(), 2);
        assert_eq!(
            (e.points[1].code, e.points[1].episode, e.points[1].step),
            (1, 1, 2)
        );
        assert_eq!(e.points[1].instruction, "go to 1");
        let dead: Vec<bool> = e.codes.iter().map(|c| c.dead).collect();
        assert_eq!(dead, [false, false, true]);
        assert_eq!(e.codes[0].uses, 10);
        assert!(e.explained[0] >= e.explained[1] && e.explained[0] + e.explained[1] <= 1.0 + 1e-9);
        // The projection keeps distances on the plane of the data: code 0 and its output are close.
        let d = |a: (f64, f64), b: (f64, f64)| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
        let c0 = (e.codes[0].x, e.codes[0].y);
        assert!(d(c0, (e.points[0].x, e.points[0].y)) < d(c0, (e.points[1].x, e.points[1].y)));
        assert_eq!(e.nearest_point(c0.0, c0.1).unwrap().episode, 0);
    }
}
