//! DTW-1NN on the observed prefix: the baseline every evaluation reports beside its own numbers
//! (same model, same test trajectories, same run).
//!
//! For an observed prefix `x(1..=m)` and a training trajectory `c(1..=T)` the cost is the
//! *open-end* dynamic time warping cost (Sakoe & Chiba 1978 with a free end, as in
//! [`crate::classify`]'s `dtw` similarity):
//!
//! - `D(1, k) = sum_{l <= k} d(x_1, c_l)` (the prefix starts where the training trajectory
//!   starts),
//! - `D(i, k) = d(x_i, c_k) + min(D(i-1, k), D(i-1, k-1), D(i, k-1))`,
//! - `cost(m) = min_k D(m, k)` (the prefix may end anywhere in the training trajectory),
//!
//! with the local distance `d = d_mag` (SPEC 2, eq. 8: rotation angle plus position distance, so
//! positions and orientations both count). The answer after `ceil(f T_test)` samples is the
//! condition of the training trajectory with the smallest cost (first on ties, in model
//! order). The columns are computed once per (test, training) pair and read at each of
//! [`FRACTIONS`], so the five answers cost one DTW each.

use std::collections::BTreeMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::FRACTIONS;
use crate::classify::dtw_step;
use crate::geometry::PackedPose;

/// The baselines of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    pub dtw_1nn: BaselineMetrics,
}

/// Accuracy of a baseline after each observed fraction (keys as in the report's
/// `accuracy_at`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineMetrics {
    pub n_test: usize,
    pub accuracy_at: BTreeMap<String, f64>,
}

/// A labelled trajectory: its condition index and poses.
#[derive(Debug, Clone, Copy)]
pub struct Labelled<'a> {
    pub truth: usize,
    pub poses: &'a [PackedPose],
}

/// DTW-1NN answers of one test trajectory at each of [`FRACTIONS`]: the label of the
/// training trajectory with the smallest open-end DTW cost of the prefix.
pub fn dtw_1nn_answers(training: &[Labelled<'_>], test: &[PackedPose]) -> [usize; 5] {
    let len = test.len();
    let checkpoints = FRACTIONS.map(|f| ((f * len as f64).ceil() as usize).clamp(1, len));
    let mut best = [(f64::INFINITY, 0usize); 5];
    let mut column = Vec::new();
    for train in training {
        column.clear();
        column.resize(train.poses.len(), 0.0);
        for (i, pose) in test.iter().enumerate() {
            let (_, cost) = dtw_step(&mut column, train.poses, pose, i == 0);
            for (c, &at) in checkpoints.iter().enumerate() {
                if at == i + 1 && cost < best[c].0 {
                    best[c] = (cost, train.truth);
                }
            }
        }
    }
    best.map(|(_, label)| label)
}

/// DTW-1NN accuracy of `test` against `training`, in parallel over test trajectories.
pub fn dtw_1nn(training: &[Labelled<'_>], test: &[Labelled<'_>]) -> Vec<[bool; 5]> {
    test.par_iter()
        .map(|t| dtw_1nn_answers(training, t.poses).map(|a| a == t.truth))
        .collect()
}

/// Accuracy at each fraction over per-trajectory hits.
pub fn metrics(hits: &[[bool; 5]]) -> BaselineMetrics {
    let n = hits.len().max(1) as f64;
    BaselineMetrics {
        n_test: hits.len(),
        accuracy_at: FRACTIONS
            .iter()
            .enumerate()
            .map(|(c, f)| {
                (
                    format!("{f:.1}"),
                    hits.iter().filter(|h| h[c]).count() as f64 / n,
                )
            })
            .collect(),
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // the costs of this small case are exact sums of small numbers
mod tests {
    use super::*;

    /// Identity orientation at `(x, 0, 0)`: `d_mag` between two such poses is `|x - x'|`.
    fn at(x: f64) -> PackedPose {
        [1.0, 0.0, 0.0, 0.0, x, 0.0, 0.0]
    }

    fn poses(xs: &[f64]) -> Vec<PackedPose> {
        xs.iter().map(|&x| at(x)).collect()
    }

    #[test]
    fn open_end_dtw_cost_matches_a_hand_computed_table() {
        // Prefix x = (0, 1) against c = (0, 2, 1): d(x_1, .) = (0, 2, 1), so
        // D(1, .) = (0, 2, 3); d(x_2, .) = (1, 1, 0), so D(2, .) = (1, 1, 1): min 1.
        let c = poses(&[0.0, 2.0, 1.0]);
        let mut column = vec![0.0; 3];
        let (_, first) = dtw_step(&mut column, &c, &at(0.0), true);
        assert_eq!(column, vec![0.0, 2.0, 3.0]);
        assert_eq!(first, 0.0);
        let (_, second) = dtw_step(&mut column, &c, &at(1.0), false);
        assert_eq!(column, vec![1.0, 1.0, 1.0]);
        assert_eq!(second, 1.0);
    }

    #[test]
    fn nearest_prefix_wins_at_each_fraction() {
        // Class 0 rises 0 -> 4; class 1 starts the same way and falls back, as does the
        // test trajectory (5 samples: the fractions read after 1, 2, 3, 4, 5 samples).
        let up = poses(&[0.0, 1.0, 2.0, 3.0, 4.0]);
        let back = poses(&[0.0, 1.0, 0.0, -1.0, -2.0]);
        let training = [
            Labelled {
                truth: 0,
                poses: &up,
            },
            Labelled {
                truth: 1,
                poses: &back,
            },
        ];
        let test = poses(&[0.0, 1.0, 0.0, -1.0, -2.0]);
        // After 1 and 2 samples both cost 0 and the first training trajectory (class 0)
        // wins the tie. After 3 (x = 0, 1, 0) class 1 costs 0; class 0 cannot go back to its
        // pose 0 once it has matched pose 1: D(3, .) = (1, 1, 3, 6, 10), cost 1.
        assert_eq!(dtw_1nn_answers(&training, &test), [0, 0, 1, 1, 1]);
        let hits = dtw_1nn(
            &training,
            &[Labelled {
                truth: 1,
                poses: &test,
            }],
        );
        let m = metrics(&hits);
        assert_eq!(m.accuracy_at["0.2"], 0.0);
        assert_eq!(m.accuracy_at["0.4"], 0.0);
        assert_eq!(m.accuracy_at["0.6"], 1.0);
        assert_eq!(m.accuracy_at["1.0"], 1.0);
    }
}
