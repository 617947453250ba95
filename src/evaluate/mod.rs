//! Replaying labelled trajectories through the streaming classifier and the metrics of SPEC 7
//! (the paper's way of reporting, so results are comparable).
//!
//! - accuracy over held-out trajectories and the nomination point as a fraction of the
//!   trajectory length (a trajectory never nominated counts as decided at 100 %);
//! - with revocation on, the nomination counted is the one in force at the end of the
//!   trajectory, and revocations per trajectory are reported beside it;
//! - accuracy at an observed fraction `f`: the answer after the first `ceil(f T)` samples is the
//!   nominated condition if one was nominated by then, else the argmax of the integral of `p_n`
//!   over the samples seen (eq. 13 over `[0, f]`).

pub mod baseline;
pub mod folds;
pub mod report;

use std::collections::BTreeMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::classify::{Classifier, Decision, DecisionParams};
use crate::geometry::PackedPose;

/// Observed fractions at which accuracy is reported (shared with calibration).
pub use crate::classify::calibrate::FRACTIONS;

/// What happened when one labelled trajectory was streamed.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOutcome {
    /// Index of the true condition in the classifier.
    pub truth: usize,
    /// Samples in the trajectory.
    pub len: usize,
    /// Nominated condition and the 1-based step of the nomination.
    pub nomination: Option<(usize, usize)>,
    /// Rollout horizon (steps) estimated from the phase at nomination.
    pub nomination_horizon: Option<usize>,
    /// Phase of the nominated condition at nomination (SPEC 6).
    pub nomination_phase: Option<f64>,
    /// Answer after `ceil(f T)` samples for each of [`FRACTIONS`].
    pub answers_at: [usize; 5],
    /// Rollout horizon after `ceil(f T)` samples, when nominated by then.
    pub horizons_at: [Option<usize>; 5],
    /// Phase of the nominated condition after `ceil(f T)` samples, when nominated by then.
    pub phases_at: [Option<f64>; 5],
    /// Final answer: the nominated condition, else the integral's argmax over the whole trajectory.
    pub answer: usize,
    /// Wall time of each `Classifier::update` call, in nanoseconds.
    pub update_ns: Vec<u64>,
    /// Nominations revoked (the revocation rule, SPEC 6 option).
    pub revocations: usize,
}

impl ReplayOutcome {
    /// Nomination point as a fraction of the length; 1 when never nominated.
    pub fn nomination_fraction(&self) -> f64 {
        self.nomination
            .map_or(1.0, |(_, step)| step as f64 / self.len as f64)
    }
}

/// Streams one trajectory sample by sample through `classifier`, exactly as a live session does.
pub fn replay(
    classifier: &Classifier,
    params: DecisionParams,
    t: &[f64],
    poses: &[PackedPose],
    truth: usize,
) -> ReplayOutcome {
    let len = poses.len();
    let checkpoints = FRACTIONS.map(|f| ((f * len as f64).ceil() as usize).clamp(1, len));
    let mut answers_at = [0; 5];
    let mut horizons_at = [None; 5];
    let mut phases_at = [None; 5];
    let mut stream = classifier.stream(params);
    let mut decisions: Vec<Decision> = Vec::with_capacity(classifier.conditions().len() + 1);
    let mut nomination = None;
    let mut nomination_horizon = None;
    let mut nomination_phase = None;
    let mut update_ns = Vec::with_capacity(len);
    let mut revocations = 0;
    for (k, (pose, &tk)) in poses.iter().zip(t).enumerate() {
        let start = Instant::now();
        classifier.update(&mut stream, pose, tk, &mut decisions);
        update_ns.push(start.elapsed().as_nanos() as u64);
        for d in &decisions {
            match *d {
                Decision::Nominated { condition, .. } => {
                    nomination = Some((condition, k + 1));
                    nomination_horizon = Some(classifier.horizon(&stream, condition));
                    nomination_phase = Some(classifier.phase(&stream, condition));
                }
                Decision::Revoked { .. } => {
                    nomination = None;
                    nomination_horizon = None;
                    nomination_phase = None;
                    revocations += 1;
                }
                Decision::Eliminated { .. } => {}
            }
        }
        for (c, &at) in checkpoints.iter().enumerate() {
            if at == k + 1 {
                answers_at[c] = stream.rules().answer();
                horizons_at[c] = stream.nominated().map(|n| classifier.horizon(&stream, n));
                phases_at[c] = stream.nominated().map(|n| classifier.phase(&stream, n));
            }
        }
    }
    ReplayOutcome {
        truth,
        len,
        nomination,
        nomination_horizon,
        nomination_phase,
        answers_at,
        horizons_at,
        phases_at,
        answer: stream.rules().answer(),
        update_ns,
        revocations,
    }
}

/// Classification metrics of one condition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConditionMetrics {
    pub label: String,
    pub n: usize,
    pub accuracy: f64,
    pub mean_nomination_fraction: f64,
}

/// Classification metrics over a set of replays (SPEC 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassificationMetrics {
    pub n_test: usize,
    pub accuracy: f64,
    pub mean_nomination_fraction: f64,
    /// Keys "0.2", "0.4", "0.6", "0.8", "1.0".
    pub accuracy_at: BTreeMap<String, f64>,
    pub per_condition: Vec<ConditionMetrics>,
    /// Fraction of trajectories that were nominated at all.
    pub nominated_fraction: f64,
    /// Among nominated trajectories, the fraction nominated correctly.
    pub nomination_precision: f64,
    /// Nominations revoked per trajectory.
    pub revocations_per_trajectory: f64,
}

/// Per-sample classification time, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub median: f64,
    pub p99: f64,
}

/// Aggregates replays; `labels` are the classifier's condition labels.
pub fn classification_metrics(
    outcomes: &[ReplayOutcome],
    labels: &[String],
) -> ClassificationMetrics {
    let n = outcomes.len().max(1) as f64;
    let correct = |o: &ReplayOutcome| (o.answer == o.truth) as usize as f64;
    let mut accuracy_at = BTreeMap::new();
    for (c, f) in FRACTIONS.iter().enumerate() {
        let hits = outcomes
            .iter()
            .filter(|o| o.answers_at[c] == o.truth)
            .count() as f64;
        accuracy_at.insert(format!("{f:.1}"), hits / n);
    }
    let per_condition = labels
        .iter()
        .enumerate()
        .filter_map(|(i, label)| {
            let mine: Vec<_> = outcomes.iter().filter(|o| o.truth == i).collect();
            (!mine.is_empty()).then(|| ConditionMetrics {
                label: label.clone(),
                n: mine.len(),
                accuracy: mine.iter().map(|o| correct(o)).sum::<f64>() / mine.len() as f64,
                mean_nomination_fraction: mine.iter().map(|o| o.nomination_fraction()).sum::<f64>()
                    / mine.len() as f64,
            })
        })
        .collect();
    let nominated: Vec<_> = outcomes
        .iter()
        .filter_map(|o| o.nomination.map(|(c, _)| (c, o.truth)))
        .collect();
    ClassificationMetrics {
        n_test: outcomes.len(),
        accuracy: outcomes.iter().map(correct).sum::<f64>() / n,
        mean_nomination_fraction: outcomes
            .iter()
            .map(|o| o.nomination_fraction())
            .sum::<f64>()
            / n,
        accuracy_at,
        per_condition,
        nominated_fraction: nominated.len() as f64 / n,
        nomination_precision: if nominated.is_empty() {
            0.0
        } else {
            nominated.iter().filter(|(c, t)| c == t).count() as f64 / nominated.len() as f64
        },
        revocations_per_trajectory: outcomes.iter().map(|o| o.revocations).sum::<usize>() as f64
            / n,
    }
}

/// Median and 99th percentile of every `update` call in `outcomes`, in microseconds.
pub fn timing(outcomes: &[ReplayOutcome]) -> Timing {
    let mut all: Vec<u64> = outcomes
        .iter()
        .flat_map(|o| o.update_ns.iter().copied())
        .collect();
    if all.is_empty() {
        return Timing {
            median: 0.0,
            p99: 0.0,
        };
    }
    all.sort_unstable();
    let at = |q: f64| all[((all.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    Timing {
        median: at(0.5),
        p99: at(0.99),
    }
}
