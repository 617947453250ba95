//! Held-out splits of a training set by trajectory, per condition:
//!
//! - [`Split::Folds`]: seeded k-fold cross-validation, stratified by condition;
//! - [`Split::Ordered`]: time-ordered, the first `train_fraction` of each condition's
//!   trajectories in id order train and the rest test. Recordings made later are further from
//!   the training ones than random neighbours are (another day, another block), so this is the
//!   split that looks like unseen data.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

use crate::dataset::{Condition, TrainingSet, Trajectory, id_order};

/// How a training set is split into training and test parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Split {
    /// `folds` parts, shuffled with `seed`; each is the test part once.
    Folds { folds: usize, seed: u64 },
    /// One part: per condition the first `round(train_fraction x n)` trajectories in id order
    /// (at least 1, at most `n - 1`) train, the rest test.
    Ordered { train_fraction: f64 },
}

/// The default training fraction of [`Split::Ordered`].
pub const DEFAULT_TRAIN_FRACTION: f64 = 0.6;

/// Part `part` of `how`: `(train, test)`. A condition left with fewer than 2 training
/// trajectories keeps them anyway; the caller's fit decides whether that is enough.
pub fn split(set: &TrainingSet, how: Split, part: usize) -> (TrainingSet, TrainingSet) {
    // One generator over all conditions, in order (the ordered split does not use it).
    let mut rng = StdRng::seed_from_u64(match how {
        Split::Folds { seed, .. } => seed,
        Split::Ordered { .. } => 0,
    });
    let mut train = Vec::new();
    let mut test = Vec::new();
    for c in &set.conditions {
        let n = c.trajectories.len();
        let (tr, te): (Vec<Trajectory>, Vec<Trajectory>) = match how {
            Split::Folds { folds, .. } => {
                let mut order: Vec<usize> = (0..n).collect();
                order.shuffle(&mut rng);
                let (mut tr, mut te) = (Vec::new(), Vec::new());
                for (rank, &i) in order.iter().enumerate() {
                    let traj = c.trajectories[i].clone();
                    if rank % folds == part {
                        te.push(traj)
                    } else {
                        tr.push(traj)
                    }
                }
                (tr, te)
            }
            Split::Ordered { train_fraction } => {
                let ids: Vec<&str> = c.trajectories.iter().map(|t| t.id.as_str()).collect();
                let order = id_order(&ids);
                let k = ordered_train_count(n, train_fraction);
                let pick = |range: &[usize]| -> Vec<Trajectory> {
                    range.iter().map(|&i| c.trajectories[i].clone()).collect()
                };
                (pick(&order[..k]), pick(&order[k..]))
            }
        };
        train.push(Condition {
            label: c.label.clone(),
            trajectories: tr,
        });
        test.push(Condition {
            label: c.label.clone(),
            trajectories: te,
        });
    }
    let suffix = match how {
        Split::Folds { .. } => format!("fold{part}"),
        Split::Ordered { .. } => "ordered".to_string(),
    };
    let named = |what: &str, conditions| TrainingSet {
        name: format!("{}-{what}-{suffix}", set.name),
        conditions,
    };
    (named("train", train), named("test", test))
}

/// Trajectories of a time-ordered training part out of `n`: `round(fraction x n)`, kept in
/// `1..=n-1` when `n >= 2`.
pub fn ordered_train_count(n: usize, fraction: f64) -> usize {
    let k = (fraction * n as f64).round() as usize;
    if n < 2 { n } else { k.clamp(1, n - 1) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ordered_training_part_is_sixty_percent_and_never_empty_or_everything() {
        assert_eq!(ordered_train_count(17, 0.6), 10);
        assert_eq!(ordered_train_count(19, 0.6), 11);
        assert_eq!(ordered_train_count(2, 0.6), 1);
        assert_eq!(ordered_train_count(3, 0.99), 2);
        assert_eq!(ordered_train_count(3, 0.01), 1);
    }
}
