//! The full evaluation of a fitted model on labelled test trajectories: classification
//! (SPEC 7), one-step velocity error and the rollout's final-pose error after nomination.
//!
//! - velocity RMSE in `d_mag` (paper: 0.0029): for every sample after nomination, `d_mag`
//!   between the true next pose and the pose reached by applying the nominated GP's predicted
//!   velocity for the true sample period to the true pose;
//! - final pose error: the product's predicted final pose at nomination against the true final
//!   pose (position in metres, rotation in degrees), next to the spread of the true condition's
//!   training final poses. The predicted final pose is the nominated condition's
//!   [`crate::final_pose`] regression on the observed motion (the rollout's endpoint for model
//!   files without one); the endpoint of the GP rollout from the pose at nomination over the
//!   phase-estimated horizon (the predicted trajectory) is reported beside it as
//!   `rollout_final_*`.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::baseline::{Baselines, Labelled, dtw_1nn_answers, metrics as baseline_metrics};
use super::folds::{Split, split};
use super::{
    ConditionMetrics, FRACTIONS, ReplayOutcome, Timing, classification_metrics, replay, timing,
};
use crate::cancel::{Cancel, Cancelled};
use crate::classify::kinematics::trajectory_velocities;
use crate::classify::{DecisionParams, Similarity};
use crate::dataset::TrainingSet;
use crate::final_pose::observed_at;
use crate::geometry::{PackedPose, Pose, d_mag, rollout_step};
use crate::model::ConditionModel;
use crate::model::{Model, ModelError, ModelOptions, PoseSpread, rotation_error_deg};
use crate::predict::{Outlook, PredictedPose, RolloutScratch, StdStride, predict_into};

/// A recorded trajectory as the evaluation replays it, with the velocities the final-pose
/// regression observes (the model's one lag, [`Model::final_pose_lag`]).
#[derive(Debug)]
pub struct Recorded<'a> {
    poses: &'a [Pose],
    packed: &'a [PackedPose],
    t: &'a [f64],
    velocities: Vec<[f64; 6]>,
}

impl<'a> Recorded<'a> {
    pub fn new(model: &Model, poses: &'a [Pose], packed: &'a [PackedPose], t: &'a [f64]) -> Self {
        Self {
            poses,
            packed,
            t,
            velocities: trajectory_velocities(packed, t, model.final_pose_lag()),
        }
    }

    /// What the service predicts for `condition` after sample `from` (0-based) at `phase`
    /// over `horizon` steps: the same [`predict_into`] a session runs, from what a session
    /// fed samples `0..=from` observes. Variances are not computed (they change neither the
    /// rollout nor the final pose).
    pub fn prediction(
        &self,
        condition: &ConditionModel,
        from: usize,
        horizon: usize,
        phase: f64,
        scratch: &mut RolloutScratch,
        out: &mut Vec<PredictedPose>,
    ) -> Outlook {
        let observed = observed_at(self.packed, self.t, &self.velocities, from, phase);
        predict_into(
            condition,
            &self.poses[from],
            self.t[from],
            horizon,
            Some(&observed),
            StdStride(0),
            scratch,
            out,
        )
    }
}

/// Settings an evaluation ran with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// Kernel of each condition's GP (`auto` resolves per condition).
    pub kernel: Vec<String>,
    pub similarity: Similarity,
    /// Decision thresholds of the (first) model evaluated.
    pub thresholds: DecisionParams,
    /// Whether the thresholds were chosen by leave-one-out calibration.
    pub calibrated: bool,
    pub max_points: Option<usize>,
    /// Held-out evaluation of a training set only: how it was split (`"folds"` or
    /// `"ordered"`), then the number of folds and their seed, or the training fraction.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub split: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub train_fraction: Option<f64>,
    /// Cross-validation only: number of folds, seed, and each fold model's thresholds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub folds: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub fold_thresholds: Vec<DecisionParams>,
}

/// What `handover evaluate --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub n_test: usize,
    pub accuracy: f64,
    pub mean_nomination_fraction: f64,
    pub accuracy_at: std::collections::BTreeMap<String, f64>,
    pub nominated_fraction: f64,
    pub nomination_precision: f64,
    /// Nominations revoked per test trajectory (0 with revocation off).
    #[serde(default)]
    pub revocations_per_trajectory: f64,
    /// `None` when nothing was nominated.
    pub velocity_rmse_dmag: Option<f64>,
    /// Error of the predicted final pose at nomination ([`crate::final_pose`]).
    pub final_position_error_m: Option<f64>,
    pub final_rotation_error_deg: Option<f64>,
    /// Error of the GP rollout's last pose at nomination (the predicted trajectory's end).
    #[serde(default)]
    pub rollout_final_position_error_m: Option<f64>,
    #[serde(default)]
    pub rollout_final_rotation_error_deg: Option<f64>,
    /// The same position error for the prediction "the hand stays at its pose at nomination",
    /// the yardstick a rollout has to beat.
    pub stand_still_position_error_m: Option<f64>,
    /// Final position error of the prediction refreshed after `ceil(f T)` samples
    /// (trajectories nominated by then), keys as in `accuracy_at`.
    pub final_position_error_at: std::collections::BTreeMap<String, Option<f64>>,
    /// The same for the rollout's last pose.
    #[serde(default)]
    pub rollout_final_position_error_at: std::collections::BTreeMap<String, Option<f64>>,
    /// Mean training final-pose spread of the test trajectories' true conditions.
    pub final_pose_spread: PoseSpread,
    /// Fitting wall time (mean over folds in cross-validation); 0 for a model read from disk.
    pub fit_seconds: f64,
    pub classify_us_per_sample: Timing,
    pub per_condition: Vec<ConditionMetrics>,
    pub settings: Settings,
    /// Baselines on the same test trajectories against the same training trajectories
    /// (`--baselines`, `?baselines=true`); absent otherwise.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub baselines: Option<Baselines>,
}

/// A test set that cannot be evaluated against a model.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    #[error(
        "test condition {label:?} (at /conditions/{index}/label) is not in the model; the model has {known:?}"
    )]
    UnknownLabel {
        label: String,
        index: usize,
        known: Vec<String>,
    },
    #[error("the test set has no trajectories")]
    Empty,
    #[error(
        "cross-validation needs 2 to {max} folds (the smallest condition has {max} trajectories), got {folds}"
    )]
    Folds { folds: usize, max: usize },
    #[error(
        "a time-ordered split needs 2 trajectories in every condition (the smallest has {max})"
    )]
    Ordered { max: usize },
    #[error("the evaluation was cancelled")]
    Cancelled,
    #[error("fold {fold}: {source}")]
    Fit {
        fold: usize,
        #[source]
        source: ModelError,
    },
}

impl From<Cancelled> for EvaluateError {
    fn from(_: Cancelled) -> Self {
        Self::Cancelled
    }
}

/// Index of each test condition in `known` (by label), or the error naming the first unknown one.
pub fn test_indices(known: &[String], test: &TrainingSet) -> Result<Vec<usize>, EvaluateError> {
    test.conditions
        .iter()
        .enumerate()
        .map(|(index, c)| {
            known
                .iter()
                .position(|l| *l == c.label)
                .ok_or_else(|| EvaluateError::UnknownLabel {
                    label: c.label.clone(),
                    index,
                    known: known.to_vec(),
                })
        })
        .collect()
}

/// Collects replays and errors over one or several (model, test set) pairs.
#[derive(Debug, Default)]
pub struct Accumulator {
    labels: Vec<String>,
    outcomes: Vec<ReplayOutcome>,
    sq_err: f64,
    n_err: usize,
    pos_err: f64,
    rot_err: f64,
    n_final: usize,
    rollout_pos_err: f64,
    rollout_rot_err: f64,
    /// Position error of "the hand stays where it is at nomination".
    still_err: f64,
    /// Position error sum and count of the rollout refreshed at each of [`FRACTIONS`].
    refreshed: [(f64, usize); 5],
    refreshed_rollout: [(f64, usize); 5],
    spread_pos: f64,
    spread_rot: f64,
    fit_seconds: Vec<f64>,
    thresholds: Vec<DecisionParams>,
    first: Option<(Vec<String>, Similarity, bool, Option<usize>)>,
    /// DTW-1NN hits per test trajectory, when baselines are asked for.
    baseline_hits: Option<Vec<[bool; 5]>>,
    /// Checked before each test trajectory (and each baseline one).
    cancel: Cancel,
}

impl Accumulator {
    /// An empty accumulator; `baselines` also runs DTW-1NN on every test set added.
    pub fn new(baselines: bool) -> Self {
        Self {
            baseline_hits: baselines.then(Vec::new),
            ..Self::default()
        }
    }

    /// Replays every trajectory of `test` through `model`'s classifier with `params`; records
    /// the one-step velocity error after nomination and the rollout's final-pose error.
    pub fn add(
        &mut self,
        model: &Model,
        test: &TrainingSet,
        params: DecisionParams,
    ) -> Result<(), EvaluateError> {
        let classifier = model.classifier();
        let known = model.labels();
        if self.first.is_none() {
            self.labels = known.clone();
            self.first = Some((
                model
                    .conditions
                    .iter()
                    .map(|c| c.gp.kernel.name().to_string())
                    .collect(),
                model.options.similarity,
                model.calibration.is_some(),
                model.options.fit.max_points,
            ));
        }
        let truths = test_indices(&known, test)?;
        // Outcomes are kept in the first model's label order.
        test_indices(&self.labels, test)?;
        let to_global = |i: usize| self.labels.iter().position(|l| *l == known[i]).unwrap_or(i);
        if let Some(hits) = &mut self.baseline_hits {
            let training: Vec<Labelled<'_>> = model
                .conditions
                .iter()
                .enumerate()
                .flat_map(|(n, c)| {
                    c.trajectories
                        .iter()
                        .map(move |poses| Labelled { truth: n, poses })
                })
                .collect();
            let packed: Vec<(usize, Vec<PackedPose>)> = test
                .conditions
                .iter()
                .zip(&truths)
                .flat_map(|(c, &truth)| {
                    c.trajectories
                        .iter()
                        .map(move |t| (truth, t.poses.iter().map(Pose::packed).collect()))
                })
                .collect();
            let labelled: Vec<Labelled<'_>> = packed
                .iter()
                .map(|(truth, poses)| Labelled {
                    truth: *truth,
                    poses,
                })
                .collect();
            let cancel = &self.cancel;
            let answers = labelled
                .par_iter()
                .map(|t| {
                    cancel.check()?;
                    Ok(dtw_1nn_answers(&training, t.poses).map(|a| a == t.truth))
                })
                .collect::<Result<Vec<_>, Cancelled>>()?;
            hits.extend(answers);
        }
        let mut rollout = Vec::new();
        for (c, &truth) in test.conditions.iter().zip(&truths) {
            for traj in &c.trajectories {
                self.cancel.check()?;
                let packed: Vec<PackedPose> = traj.poses.iter().map(Pose::packed).collect();
                let mut outcome = replay(&classifier, params, &traj.t, &packed, truth);
                let spread = model.conditions[truth].final_pose_spread;
                self.spread_pos += spread.position_m;
                self.spread_rot += spread.rotation_deg;
                if let (Some((nominated, step)), Some(horizon)) =
                    (outcome.nomination, outcome.nomination_horizon)
                {
                    let gp = &model.conditions[nominated].gp;
                    let mut scratch = gp.scratch();
                    let mut mean = [0.0; 6];
                    for k in step - 1..traj.poses.len() - 1 {
                        gp.predict_mean_into(&packed[k], &mut scratch, &mut mean);
                        let reached =
                            rollout_step(&traj.poses[k], &mean, traj.t[k + 1] - traj.t[k]);
                        self.sq_err += d_mag(&reached, &traj.poses[k + 1]).powi(2);
                        self.n_err += 1;
                    }
                    let mut rollout_scratch = RolloutScratch::new(gp);
                    let truth_final = traj.poses[traj.poses.len() - 1];
                    let recorded = Recorded::new(model, &traj.poses, &packed, &traj.t);
                    // The served prediction after sample `from` (0-based) at `phase`: its
                    // final pose and its rollout's last pose.
                    let mut predict = |from: usize, horizon: usize, phase: f64| {
                        let outlook = recorded.prediction(
                            &model.conditions[nominated],
                            from,
                            horizon,
                            phase,
                            &mut rollout_scratch,
                            &mut rollout,
                        );
                        (outlook.final_pose(), outlook.rollout_end.pose())
                    };
                    let phase = outcome.nomination_phase.unwrap_or(0.0);
                    let (predicted, rolled) = predict(step - 1, horizon, phase);
                    self.pos_err += (predicted.position - truth_final.position).norm();
                    self.rot_err +=
                        rotation_error_deg(&predicted.orientation, &truth_final.orientation);
                    self.rollout_pos_err += (rolled.position - truth_final.position).norm();
                    self.rollout_rot_err +=
                        rotation_error_deg(&rolled.orientation, &truth_final.orientation);
                    self.still_err += (traj.poses[step - 1].position - truth_final.position).norm();
                    self.n_final += 1;
                    let len = traj.poses.len();
                    for (c, f) in FRACTIONS.iter().enumerate() {
                        if let (Some(h), Some(phase)) =
                            (outcome.horizons_at[c], outcome.phases_at[c])
                        {
                            let at = ((f * len as f64).ceil() as usize).clamp(1, len);
                            let (p, rolled) = predict(at - 1, h, phase);
                            self.refreshed[c].0 += (p.position - truth_final.position).norm();
                            self.refreshed[c].1 += 1;
                            self.refreshed_rollout[c].0 +=
                                (rolled.position - truth_final.position).norm();
                            self.refreshed_rollout[c].1 += 1;
                        }
                    }
                }
                outcome.truth = to_global(outcome.truth);
                outcome.answer = to_global(outcome.answer);
                outcome.answers_at = outcome.answers_at.map(to_global);
                outcome.nomination = outcome.nomination.map(|(n, s)| (to_global(n), s));
                self.outcomes.push(outcome);
            }
        }
        self.fit_seconds.push(model.fit_seconds);
        self.thresholds.push(params);
        Ok(())
    }

    /// The report over everything added.
    pub fn report(self) -> Result<Report, EvaluateError> {
        let Some((kernel, similarity, calibrated, max_points)) = self.first else {
            return Err(EvaluateError::Empty);
        };
        if self.outcomes.is_empty() {
            return Err(EvaluateError::Empty);
        }
        let n = self.outcomes.len() as f64;
        let metrics = classification_metrics(&self.outcomes, &self.labels);
        let mean_or_none = |sum: f64, count: usize| (count > 0).then(|| sum / count as f64);
        Ok(Report {
            n_test: metrics.n_test,
            accuracy: metrics.accuracy,
            mean_nomination_fraction: metrics.mean_nomination_fraction,
            accuracy_at: metrics.accuracy_at,
            nominated_fraction: metrics.nominated_fraction,
            nomination_precision: metrics.nomination_precision,
            revocations_per_trajectory: metrics.revocations_per_trajectory,
            velocity_rmse_dmag: mean_or_none(self.sq_err, self.n_err).map(f64::sqrt),
            final_position_error_m: mean_or_none(self.pos_err, self.n_final),
            final_rotation_error_deg: mean_or_none(self.rot_err, self.n_final),
            rollout_final_position_error_m: mean_or_none(self.rollout_pos_err, self.n_final),
            rollout_final_rotation_error_deg: mean_or_none(self.rollout_rot_err, self.n_final),
            stand_still_position_error_m: mean_or_none(self.still_err, self.n_final),
            final_position_error_at: FRACTIONS
                .iter()
                .zip(self.refreshed)
                .map(|(f, (sum, count))| (format!("{f:.1}"), mean_or_none(sum, count)))
                .collect(),
            rollout_final_position_error_at: FRACTIONS
                .iter()
                .zip(self.refreshed_rollout)
                .map(|(f, (sum, count))| (format!("{f:.1}"), mean_or_none(sum, count)))
                .collect(),
            final_pose_spread: PoseSpread {
                position_m: self.spread_pos / n,
                rotation_deg: self.spread_rot / n,
            },
            fit_seconds: self.fit_seconds.iter().sum::<f64>() / self.fit_seconds.len() as f64,
            classify_us_per_sample: timing(&self.outcomes),
            per_condition: metrics.per_condition,
            settings: Settings {
                kernel,
                similarity,
                thresholds: self.thresholds[0],
                calibrated,
                max_points,
                split: None,
                train_fraction: None,
                folds: None,
                seed: None,
                fold_thresholds: Vec::new(),
            },
            baselines: self.baseline_hits.map(|hits| Baselines {
                dtw_1nn: baseline_metrics(&hits),
            }),
        })
    }
}

/// Evaluates one fitted model on a labelled test set with decision parameters `params`;
/// `baselines` adds DTW-1NN against the model's training trajectories.
pub fn evaluate(
    model: &Model,
    test: &TrainingSet,
    params: DecisionParams,
    baselines: bool,
) -> Result<Report, EvaluateError> {
    evaluate_until(model, test, params, baselines, &Cancel::new())
}

/// [`evaluate`], stopping with [`EvaluateError::Cancelled`] before the next test trajectory
/// once `cancel` is cancelled.
pub fn evaluate_until(
    model: &Model,
    test: &TrainingSet,
    params: DecisionParams,
    baselines: bool,
    cancel: &Cancel,
) -> Result<Report, EvaluateError> {
    let mut acc = Accumulator::new(baselines);
    acc.cancel = cancel.clone();
    acc.add(model, test, params)?;
    acc.report()
}

/// Held-out evaluation of a training set: for each train / test pair of `how` ([`Split`]),
/// fits a model with `options` on the training part (calibrating it if asked, on that part
/// only) and evaluates it on the test part with its own thresholds. `progress` gets
/// `(part, parts)` as each fit starts.
pub fn cross_validate(
    set: &TrainingSet,
    options: &ModelOptions,
    how: Split,
    baselines: bool,
    progress: &dyn Fn(usize, usize),
) -> Result<Report, EvaluateError> {
    let max = set
        .conditions
        .iter()
        .map(|c| c.trajectories.len())
        .min()
        .unwrap_or(0);
    let parts = match how {
        Split::Folds { folds, .. } if folds < 2 || folds > max => {
            return Err(EvaluateError::Folds { folds, max });
        }
        Split::Folds { folds, .. } => folds,
        Split::Ordered { .. } if max < 2 => return Err(EvaluateError::Ordered { max }),
        Split::Ordered { .. } => 1,
    };
    let mut acc = Accumulator::new(baselines);
    for part in 0..parts {
        progress(part, parts);
        let (train, test) = split(set, how, part);
        let model = Model::fit(&train, &set.name, options.clone(), &|_| {})
            .map_err(|source| EvaluateError::Fit { fold: part, source })?;
        acc.add(&model, &test, model.options.decision)?;
    }
    let thresholds = acc.thresholds.clone();
    let mut report = acc.report()?;
    let s = &mut report.settings;
    match how {
        Split::Folds { folds, seed } => {
            s.split = Some("folds".into());
            s.folds = Some(folds);
            s.seed = Some(seed);
        }
        Split::Ordered { train_fraction } => {
            s.split = Some("ordered".into());
            s.train_fraction = Some(train_fraction);
        }
    }
    s.fold_thresholds = thresholds;
    Ok(report)
}
