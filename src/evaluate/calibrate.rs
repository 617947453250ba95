//! Choosing a model's decision thresholds from its own training data (leave one trajectory out).
//!
//! Every training trajectory is streamed through a classifier built from all the *other*
//! trajectories, with the rules switched off, and the per-sample log-scores of every condition
//! are recorded. The decision rules only see those scores (renormalised over the conditions
//! still active), so the recording can be re-run offline under every candidate
//! [`DecisionParams`] of a grid without touching the search again. The chosen parameters are
//! those with the best leave-one-out accuracy and, among equals, the earliest mean nomination.
//!
//! For `paper` the classifier kernel's hyperparameters come from the GP fitted on all
//! trajectories (refitting per held-out trajectory would cost a full fit each); the search and
//! the similarity of the held-out trajectory never see it.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::FRACTIONS;
use crate::classify::similarity::normalise;
use crate::classify::{
    Classifier, ConditionIndex, Decision, DecisionParams, RuleState, Similarity, sharpen,
};

/// What calibration chose and how the choice scored, stored in the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The thresholds chosen (also the model's decision defaults).
    pub params: DecisionParams,
    /// Leave-one-out accuracy and mean nomination fraction with the chosen thresholds.
    pub loo_accuracy: f64,
    pub loo_mean_nomination_fraction: f64,
    /// The same two numbers with the built-in defaults, for comparison.
    pub default_loo_accuracy: f64,
    pub default_loo_mean_nomination_fraction: f64,
    /// Held-out trajectories (conditions with a single trajectory cannot be held out).
    pub trajectories: usize,
    /// Candidate parameter sets tried.
    pub candidates: usize,
}

/// One held-out trajectory's recorded log-scores, `len x n` row-major.
#[derive(Debug, Clone)]
pub struct Recording {
    pub truth: usize,
    pub len: usize,
    pub log_scores: Vec<f64>,
}

/// The answer and nomination a parameter set gives on one recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Simulated {
    pub answer: usize,
    /// 1-based step of the nomination.
    pub nomination_step: Option<usize>,
    /// Answer after `ceil(f T)` samples for each of [`FRACTIONS`].
    pub answers_at: [usize; 5],
}

/// Streams every trajectory of `conditions` (that can be held out) through a classifier of the
/// remaining trajectories and records its log-scores. Runs in parallel over trajectories.
pub fn record_leave_one_out(
    conditions: &[ConditionIndex],
    similarity: Similarity,
) -> Vec<Recording> {
    let held_out: Vec<(usize, usize)> = conditions
        .iter()
        .enumerate()
        .filter(|(_, c)| c.trajectories.len() >= 2)
        .flat_map(|(n, c)| (0..c.trajectories.len()).map(move |j| (n, j)))
        .collect();
    let silent = DecisionParams {
        warmup: usize::MAX,
        ..DecisionParams::default()
    };
    held_out
        .par_iter()
        .map(|&(n, j)| {
            let mut rest = conditions.to_vec();
            let held = rest[n].trajectories.remove(j);
            let classifier = Classifier::new(rest, similarity, silent);
            let mut stream = classifier.stream(silent);
            let mut decisions = Vec::new();
            let k = conditions.len();
            let mut log_scores = Vec::with_capacity(held.len() * k);
            for (pose, &t) in held.poses().iter().zip(held.times()) {
                classifier.update(&mut stream, pose, t, &mut decisions);
                log_scores.extend_from_slice(stream.log_scores());
            }
            Recording {
                truth: n,
                len: held.len(),
                log_scores,
            }
        })
        .collect()
}

/// Runs the decision rules with `params` over a recording, exactly as a live stream would.
pub fn simulate(recording: &Recording, n: usize, params: DecisionParams) -> Simulated {
    let len = recording.len;
    let checkpoints = FRACTIONS.map(|f| ((f * len as f64).ceil() as usize).clamp(1, len));
    let mut rules = RuleState::new(n, params);
    let mut p = vec![0.0; n];
    let mut decisions = Vec::new();
    let mut answers_at = [0; 5];
    let mut nomination_step = None;
    for step in 0..len {
        if rules.nominated().is_none() {
            let row = &recording.log_scores[step * n..(step + 1) * n];
            sharpen(row, rules.active(), params.sharpness, &mut p);
            normalise(&mut p, rules.active());
            decisions.clear();
            rules.update(&mut p, &mut decisions);
            if decisions
                .iter()
                .any(|d| matches!(d, Decision::Nominated { .. }))
            {
                nomination_step = Some(step + 1);
            }
        }
        for (c, &at) in checkpoints.iter().enumerate() {
            if at == step + 1 {
                answers_at[c] = rules.answer();
            }
        }
    }
    Simulated {
        answer: rules.answer(),
        nomination_step,
        answers_at,
    }
}

/// Accuracy and mean nomination fraction (never nominated counts as 1) of `params`.
pub fn score(recordings: &[Recording], n: usize, params: DecisionParams) -> (f64, f64) {
    let count = recordings.len().max(1) as f64;
    let (mut correct, mut fraction) = (0.0, 0.0);
    for r in recordings {
        let s = simulate(r, n, params);
        correct += (s.answer == r.truth) as u8 as f64;
        fraction += s.nomination_step.map_or(1.0, |k| k as f64 / r.len as f64);
    }
    (correct / count, fraction / count)
}

/// The candidate grid: every combination of a few values per parameter, plus `base`.
pub fn grid(base: DecisionParams) -> Vec<DecisionParams> {
    let mut out = vec![base];
    for sharpness in [1.0, 2.0, 4.0, 8.0, 16.0] {
        for warmup in [5, 15] {
            for window in [10, 20, 40] {
                for theta_nom in [0.6, 0.75, 0.9, 0.97] {
                    for rho_nom in [2.0, 3.0, 5.0] {
                        for theta_elim in [0.0, 0.02, 0.05] {
                            for rho_elim in [0.0, 0.1, 0.3] {
                                out.push(DecisionParams {
                                    warmup,
                                    window,
                                    theta_nom,
                                    rho_nom,
                                    theta_elim,
                                    rho_elim,
                                    sharpness,
                                });
                            }
                        }
                    }
                }
            }
        }
    }
    out
}

/// Chooses decision thresholds for `conditions` by leave-one-out. `None` when no condition has
/// two trajectories or there is only one condition (nothing to decide).
pub fn calibrate(
    conditions: &[ConditionIndex],
    similarity: Similarity,
    base: DecisionParams,
) -> Option<Calibration> {
    let n = conditions.len();
    if n < 2 {
        return None;
    }
    let recordings = record_leave_one_out(conditions, similarity);
    if recordings.is_empty() {
        return None;
    }
    let candidates = grid(base);
    let scores: Vec<(f64, f64)> = candidates
        .par_iter()
        .map(|&params| score(&recordings, n, params))
        .collect();
    // Best accuracy first, then earliest nomination; the first candidate (the base) wins ties.
    let mut best = 0;
    for (i, &(acc, frac)) in scores.iter().enumerate() {
        let (best_acc, best_frac) = scores[best];
        if acc > best_acc + 1e-12 || ((acc - best_acc).abs() <= 1e-12 && frac < best_frac - 1e-12) {
            best = i;
        }
    }
    Some(Calibration {
        params: candidates[best],
        loo_accuracy: scores[best].0,
        loo_mean_nomination_fraction: scores[best].1,
        default_loo_accuracy: scores[0].0,
        default_loo_mean_nomination_fraction: scores[0].1,
        trajectories: recordings.len(),
        candidates: candidates.len(),
    })
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact equality is the property under test
mod tests {
    use super::*;
    use crate::classify::Decision;
    use crate::dataset::TrainingSet;
    use crate::dataset::synth::{SynthOptions, generate};
    use crate::gp::{Hyperparameters, KernelKind};

    fn conditions(similarity_seed: u64) -> Vec<ConditionIndex> {
        let set = TrainingSet::from_doc(generate(&SynthOptions {
            seed: similarity_seed,
            conditions: 4,
            trajectories: 4,
            rate_hz: 120.0,
        }))
        .unwrap();
        let hyper = Hyperparameters {
            sigma_f: 1.0,
            length_rot: 0.3,
            length_pos: 0.3,
            sigma_n: 0.05,
        };
        set.conditions
            .iter()
            .map(|c| ConditionIndex::from_condition(c, KernelKind::Product, hyper))
            .collect()
    }

    /// The live classifier on held-out trajectory `(n, j)`: answer and nomination step.
    fn live(
        all: &[ConditionIndex],
        n: usize,
        j: usize,
        similarity: Similarity,
        params: DecisionParams,
    ) -> (usize, Option<usize>) {
        let mut rest = all.to_vec();
        let held = rest[n].trajectories.remove(j);
        let classifier = Classifier::new(rest, similarity, params);
        let mut stream = classifier.stream(params);
        let mut out = Vec::new();
        let mut nominated = None;
        for (k, (pose, &t)) in held.poses().iter().zip(held.times()).enumerate() {
            classifier.update(&mut stream, pose, t, &mut out);
            if out.iter().any(|d| matches!(d, Decision::Nominated { .. })) {
                nominated = Some(k + 1);
            }
        }
        (stream.rules().answer(), nominated)
    }

    #[test]
    fn re_running_the_rules_on_recorded_scores_reproduces_the_live_stream() {
        let all = conditions(5);
        let sharp = DecisionParams {
            warmup: 5,
            theta_elim: 0.05,
            rho_elim: 0.3,
            theta_nom: 0.75,
            rho_nom: 3.0,
            window: 10,
            sharpness: 4.0,
        };
        let mut nominations = 0;
        for similarity in [
            Similarity::Nearest,
            Similarity::KINEMATIC_DEFAULT,
            Similarity::Softmax { temperature: 0.02 },
        ] {
            let recordings = record_leave_one_out(&all, similarity);
            assert_eq!(recordings.len(), 16);
            for params in [DecisionParams::default(), sharp] {
                let mut i = 0;
                for (n, c) in all.iter().enumerate() {
                    for j in 0..c.trajectories.len() {
                        let r = &recordings[i];
                        i += 1;
                        assert_eq!(r.truth, n);
                        let sim = simulate(r, all.len(), params);
                        let (answer, step) = live(&all, n, j, similarity, params);
                        assert_eq!(
                            (sim.answer, sim.nomination_step),
                            (answer, step),
                            "{similarity:?} {params:?} trajectory {n}/{j}"
                        );
                        nominations += step.is_some() as usize;
                    }
                }
            }
        }
        assert!(nominations > 0, "the comparison must cover nominations");
    }

    #[test]
    fn calibration_is_never_worse_than_the_defaults_and_stores_what_it_chose() {
        let all = conditions(6);
        let c = calibrate(
            &all,
            Similarity::KINEMATIC_DEFAULT,
            DecisionParams::default(),
        )
        .expect("four conditions of four trajectories");
        assert_eq!(c.trajectories, 16);
        assert_eq!(c.candidates, grid(DecisionParams::default()).len());
        assert!(c.loo_accuracy >= c.default_loo_accuracy);
        if c.loo_accuracy == c.default_loo_accuracy {
            assert!(c.loo_mean_nomination_fraction <= c.default_loo_mean_nomination_fraction);
        }
        let recordings = record_leave_one_out(&all, Similarity::KINEMATIC_DEFAULT);
        assert_eq!(
            score(&recordings, all.len(), c.params),
            (c.loo_accuracy, c.loo_mean_nomination_fraction)
        );
        // Nothing beats the choice on both counts.
        for p in grid(DecisionParams::default()) {
            let (acc, frac) = score(&recordings, all.len(), p);
            assert!(
                acc < c.loo_accuracy
                    || (acc == c.loo_accuracy && frac >= c.loo_mean_nomination_fraction),
                "{p:?} scores {acc}, {frac}"
            );
        }
    }

    #[test]
    fn one_condition_or_single_trajectories_leave_nothing_to_calibrate() {
        let all = conditions(7);
        assert!(calibrate(&all[..1], Similarity::Nearest, DecisionParams::default()).is_none());
        let mut single = all.clone();
        for c in &mut single {
            c.trajectories.truncate(1);
        }
        assert!(calibrate(&single, Similarity::Nearest, DecisionParams::default()).is_none());
    }
}
