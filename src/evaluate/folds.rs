//! Seeded k-fold splits by trajectory, stratified by condition, for cross-validation.

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;

use crate::dataset::{Condition, TrainingSet};

/// Splits every condition's trajectories into `k` folds (shuffled with `seed`, then dealt
/// round-robin so fold sizes differ by at most one per condition). Returns `(train, test)` for
/// fold `fold`. A condition left with fewer than 2 training trajectories keeps them anyway; the
/// caller's fit decides whether that is enough.
pub fn split(set: &TrainingSet, k: usize, fold: usize, seed: u64) -> (TrainingSet, TrainingSet) {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut train = Vec::new();
    let mut test = Vec::new();
    for c in &set.conditions {
        let mut order: Vec<usize> = (0..c.trajectories.len()).collect();
        order.shuffle(&mut rng);
        let (mut tr, mut te) = (Vec::new(), Vec::new());
        for (rank, &i) in order.iter().enumerate() {
            let traj = c.trajectories[i].clone();
            if rank % k == fold {
                te.push(traj)
            } else {
                tr.push(traj)
            }
        }
        train.push(Condition {
            label: c.label.clone(),
            trajectories: tr,
        });
        test.push(Condition {
            label: c.label.clone(),
            trajectories: te,
        });
    }
    let named = |suffix: String, conditions| TrainingSet {
        name: format!("{}-{suffix}", set.name),
        conditions,
    };
    (
        named(format!("train{fold}"), train),
        named(format!("test{fold}"), test),
    )
}
