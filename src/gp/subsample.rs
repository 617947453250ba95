//! Subsets of a condition's GP inputs, for conditions too large for an exact GP.
//!
//! The paper's conditions have ~6,500 inputs (15 trajectories x ~440 samples at 240 Hz);
//! consecutive samples are nearly identical, so a well-spread subset of a few hundred loses
//! little. Both rules are deterministic and return sorted indices.
//!
//! - [`Subsample::Stride`]: `m` indices evenly spaced over the concatenated inputs
//!   (trajectory by trajectory, in time order), i.e. uniform in time within each trajectory.
//! - [`Subsample::FarthestPoint`]: greedy farthest-point sampling by `d_mag` (Gonzalez 1985):
//!   start from the first input, then repeatedly add the input farthest from the chosen set.
//!   `O(N m)` distance evaluations; spreads the subset evenly over pose space, so slow phases
//!   of a motion (many near-duplicate samples) are not over-represented.

use serde::{Deserialize, Serialize};

use crate::geometry::{PackedPose, d_mag_packed};

/// How to choose a subset of the inputs.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum Subsample {
    /// Evenly spaced indices.
    #[default]
    Stride,
    /// Greedy farthest-point sampling by `d_mag`.
    FarthestPoint,
}

/// `m` evenly spaced indices out of `n` (all of them if `m >= n`), sorted.
pub fn stride_indices(n: usize, m: usize) -> Vec<usize> {
    if m >= n {
        return (0..n).collect();
    }
    if m == 0 {
        return Vec::new();
    }
    // idx_k = floor(k n / m): strictly increasing because n > m.
    (0..m).map(|k| k * n / m).collect()
}

/// Greedy farthest-point sampling of `m` of `xs` by `d_mag`, sorted.
pub fn farthest_point_indices(xs: &[PackedPose], m: usize) -> Vec<usize> {
    let n = xs.len();
    if m >= n {
        return (0..n).collect();
    }
    if m == 0 {
        return Vec::new();
    }
    let mut nearest = vec![f64::INFINITY; n];
    let mut chosen = Vec::with_capacity(m);
    let mut next = 0;
    for _ in 0..m {
        chosen.push(next);
        let c = xs[next];
        let mut best = (f64::NEG_INFINITY, 0);
        for (i, (x, d)) in xs.iter().zip(nearest.iter_mut()).enumerate() {
            let di = d_mag_packed(x, &c);
            if di < *d {
                *d = di;
            }
            // Ties go to the lowest index: deterministic.
            if *d > best.0 {
                best = (*d, i);
            }
        }
        next = best.1;
    }
    chosen.sort_unstable();
    chosen
}

impl Subsample {
    /// Indices of at most `m` of `xs` by this rule.
    pub fn indices(self, xs: &[PackedPose], m: usize) -> Vec<usize> {
        match self {
            Subsample::Stride => stride_indices(xs.len(), m),
            Subsample::FarthestPoint => farthest_point_indices(xs, m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize) -> Vec<PackedPose> {
        (0..n)
            .map(|i| [1.0, 0.0, 0.0, 0.0, i as f64, 0.0, 0.0])
            .collect()
    }

    #[test]
    fn stride_is_even_sorted_and_unique() {
        let idx = stride_indices(10, 4);
        assert_eq!(idx, vec![0, 2, 5, 7]);
        assert_eq!(stride_indices(3, 5), vec![0, 1, 2]);
        let big = stride_indices(6500, 800);
        assert_eq!(big.len(), 800);
        assert!(big.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn farthest_point_takes_the_extremes_first() {
        let xs = line(11);
        assert_eq!(farthest_point_indices(&xs, 2), vec![0, 10]);
        assert_eq!(farthest_point_indices(&xs, 3), vec![0, 5, 10]);
        assert_eq!(Subsample::FarthestPoint.indices(&xs, 20).len(), 11);
    }

    #[test]
    fn farthest_point_ignores_duplicates_until_everything_else_is_taken() {
        let mut xs = line(4);
        xs.extend(std::iter::repeat_n([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 5));
        let idx = farthest_point_indices(&xs, 4);
        assert_eq!(idx, vec![0, 1, 2, 3]);
    }
}
