//! A fitted model: one GP per condition (section II), the classifier's training poses and
//! kernel (section III), the decision parameters and the similarity, in one versioned file.

pub mod memory;

use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cancel::{Cancel, Cancelled};
use crate::classify::calibrate::{
    Calibration, DEFAULT_TARGET_PRECISION, Method as CalibrationMethod, calibrate_until,
};
use crate::classify::{Classifier, ConditionIndex, DecisionParams, Similarity, TrajectoryIndex};
use crate::dataset::{Condition, TrainingSet};
use crate::final_pose::{DEFAULT_LAG_S, FinalPose, FinalPoseEstimator, Observed};
use crate::geometry::{PackedPose, Pose, d_arc, mean_orientation};
use crate::gp::{
    ConditionGp, FitOptions, GpError, Hyperparameters, KernelKind, fit_conditions_until,
};

/// Version of the model file format; a file of another version is refused with a clear error.
pub const FORMAT_VERSION: u32 = 1;

/// Spread of a condition's training final poses: mean distance to their centroid (metres) and
/// mean rotation angle to their mean orientation (degrees). The yardstick of the paper's
/// "within the normal variation of human movement".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseSpread {
    pub position_m: f64,
    pub rotation_deg: f64,
}

/// One condition of a fitted model.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ConditionModel {
    pub label: String,
    pub gp: ConditionGp,
    /// Kernel and hyperparameters the paper similarity uses (SPEC 6 step 2).
    pub classifier_kernel: KernelKind,
    pub classifier_hyper: Hyperparameters,
    pub final_pose_spread: PoseSpread,
    pub trajectory_ids: Vec<String>,
    /// Training poses `[w, x, y, z, px, py, pz]` per trajectory, for the closest-pose search.
    pub trajectories: Vec<Vec<PackedPose>>,
    /// Time stamps of those poses (seconds), for the kinematic similarity's velocities.
    pub times: Vec<Vec<f64>>,
    /// The final-pose regression on the observed motion ([`crate::final_pose`]); absent in
    /// model files written before it existed, where the rollout's endpoint stands in.
    #[serde(default)]
    pub final_pose: Option<FinalPoseEstimator>,
}

impl ConditionModel {
    /// The predicted final pose for an observation of this condition, when the model has an
    /// estimator.
    pub fn predict_final(&self, observed: &Observed) -> Option<FinalPose> {
        self.final_pose.as_ref().map(|e| e.predict(observed))
    }
}

/// Everything that decides how a model is fitted and classifies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelOptions {
    pub fit: FitOptions,
    pub similarity: Similarity,
    /// Decision defaults of the model's sessions (after calibration: the chosen ones).
    pub decision: DecisionParams,
    /// Choose `decision` (and for `auto` the similarity) by cross-validation on held-out
    /// halves of the training set ([`crate::classify::calibrate`]).
    pub calibrate: bool,
    /// Calibration picks the earliest setting whose Wilson lower bound of nomination
    /// precision reaches this.
    pub target_precision: f64,
    /// How calibration holds out and chooses; not part of the file or API (the default is the
    /// measured best, the others are kept for measuring them: `--calibration-method`).
    #[serde(skip)]
    pub calibration_method: CalibrationMethod,
}

impl Default for ModelOptions {
    fn default() -> Self {
        Self {
            fit: FitOptions::default(),
            similarity: Similarity::KINEMATIC_DEFAULT,
            decision: DecisionParams::default(),
            calibrate: true,
            target_precision: DEFAULT_TARGET_PRECISION,
            calibration_method: CalibrationMethod::default(),
        }
    }
}

/// Most GP inputs a model may condition on ([`crate::gp::MAX_POINTS`], which a GP file is
/// checked against).
pub const MAX_MODEL_POINTS: usize = crate::gp::MAX_POINTS;
/// Most optimiser starts and iterations per output.
pub const MAX_STARTS: usize = 16;
pub const MAX_ITER: usize = 10_000;

/// An option a model cannot be fitted with: its RFC 6901 pointer below the options object
/// (e.g. `/similarity/temperature`) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("option {pointer}: {message}")]
pub struct InvalidOption {
    pub pointer: String,
    pub message: String,
}

impl ModelOptions {
    /// Checks every range a fit relies on; the first offending option is reported.
    pub fn validate(&self) -> Result<(), InvalidOption> {
        let bad = |pointer: &str, message: String| {
            Err(InvalidOption {
                pointer: pointer.to_string(),
                message,
            })
        };
        let fit = &self.fit;
        for (pointer, value) in [
            ("/fit/max_points", fit.max_points),
            ("/fit/hyper_points", fit.hyper_points),
        ] {
            if let Some(n) = value
                && !(2..=MAX_MODEL_POINTS).contains(&n)
            {
                return bad(
                    pointer,
                    format!("{n} is not in 2..={MAX_MODEL_POINTS} (null: every input)"),
                );
            }
        }
        if fit.max_points.is_none() {
            return bad(
                "/fit/max_points",
                format!("must be set (at most {MAX_MODEL_POINTS}) so that a fit stays bounded"),
            );
        }
        if let Some(hz) = fit.resample_hz
            && !(hz.is_finite() && hz > 0.0 && hz <= 10_000.0)
        {
            return bad("/fit/resample_hz", format!("{hz} is not in (0, 10000] Hz"));
        }
        if let Some(sparse) = &fit.sparse {
            use crate::gp::sparse::{MAX_INDUCING, MAX_TRAINING_POINTS};
            if !(2..=MAX_INDUCING).contains(&sparse.inducing) {
                return bad(
                    "/fit/sparse/inducing",
                    format!("{} is not in 2..={MAX_INDUCING}", sparse.inducing),
                );
            }
            if !(2..=MAX_TRAINING_POINTS).contains(&sparse.training_points) {
                return bad(
                    "/fit/sparse/training_points",
                    format!(
                        "{} is not in 2..={MAX_TRAINING_POINTS}",
                        sparse.training_points
                    ),
                );
            }
        }
        if !(1..=MAX_STARTS).contains(&fit.starts) {
            return bad(
                "/fit/starts",
                format!("{} is not in 1..={MAX_STARTS}", fit.starts),
            );
        }
        if !(1..=MAX_ITER).contains(&fit.max_iter) {
            return bad(
                "/fit/max_iter",
                format!("{} is not in 1..={MAX_ITER}", fit.max_iter),
            );
        }
        match self.similarity {
            Similarity::Softmax { temperature } | Similarity::Dtw { temperature }
                if !(temperature.is_finite() && temperature > 0.0) =>
            {
                return bad(
                    "/similarity/temperature",
                    format!("{temperature} must be finite and > 0"),
                );
            }
            Similarity::Kinematic { weight_s, .. }
                if !(weight_s.is_finite() && weight_s >= 0.0) =>
            {
                return bad(
                    "/similarity/weight_s",
                    format!("{weight_s} must be finite and >= 0"),
                );
            }
            Similarity::Kinematic { lag_s, .. }
                if !(lag_s.is_finite() && lag_s > 0.0 && lag_s <= 10.0) =>
            {
                return bad("/similarity/lag_s", format!("{lag_s} is not in (0, 10] s"));
            }
            _ => {}
        }
        if !(self.target_precision > 0.0 && self.target_precision <= 1.0) {
            return bad(
                "/target_precision",
                format!("{} is not in (0, 1]", self.target_precision),
            );
        }
        self.decision.validate().map_err(|e| InvalidOption {
            pointer: format!("/decision/{}", e.field),
            message: format!("{} {}", e.value, e.reason),
        })
    }
}

/// A fitted model as stored on disk and served.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Model {
    pub format_version: u32,
    pub name: String,
    pub training_set: String,
    pub options: ModelOptions,
    /// Wall time of the GP fits and, when asked for, the calibration.
    pub fit_seconds: f64,
    /// What calibration chose, when `options.calibrate` was set and possible.
    pub calibration: Option<Calibration>,
    pub conditions: Vec<ConditionModel>,
}

/// Why a model could not be fitted or read.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Gp(#[from] GpError),
    #[error(
        "model file format version {found} is not supported (this build reads {FORMAT_VERSION})"
    )]
    Version { found: u32 },
    #[error("model file is not valid: {0}")]
    Parse(#[from] serde_json::Error),
}

impl From<Cancelled> for ModelError {
    fn from(_: Cancelled) -> Self {
        Self::Gp(GpError::Cancelled)
    }
}

impl ModelError {
    /// The fit or read was cancelled ([`crate::cancel`]).
    pub fn is_cancelled(&self) -> bool {
        matches!(self, Self::Gp(GpError::Cancelled))
    }
}

/// A ready model and its classifier, built once and shared by every request and session.
#[derive(Debug)]
pub struct ReadyModel {
    pub model: Model,
    pub classifier: Classifier,
}

impl ReadyModel {
    pub fn new(model: Model) -> Self {
        let classifier = model.classifier();
        Self { model, classifier }
    }
}

impl Model {
    /// Fits every condition's GP (in parallel) and indexes the training poses.
    pub fn fit(
        set: &TrainingSet,
        name: &str,
        options: ModelOptions,
        progress: &(dyn Fn(f64) + Sync),
    ) -> Result<Self, ModelError> {
        Self::fit_until(set, name, options, progress, &Cancel::new())
    }

    /// [`Model::fit`], stopping with a cancelled error ([`ModelError::is_cancelled`]) at the
    /// next condition, output, optimiser evaluation or calibration candidate once `cancel`
    /// is cancelled.
    pub fn fit_until(
        set: &TrainingSet,
        name: &str,
        options: ModelOptions,
        progress: &(dyn Fn(f64) + Sync),
        cancel: &Cancel,
    ) -> Result<Self, ModelError> {
        let start = Instant::now();
        let gps = fit_conditions_until(set, &options.fit, progress, cancel)?;
        cancel.check()?;
        let conditions = set
            .conditions
            .iter()
            .zip(gps)
            .map(|(c, gp)| ConditionModel {
                label: c.label.clone(),
                classifier_kernel: gp.kernel,
                classifier_hyper: gp.classifier_hyper(),
                final_pose_spread: final_pose_spread(c),
                trajectory_ids: c.trajectories.iter().map(|t| t.id.clone()).collect(),
                trajectories: c
                    .trajectories
                    .iter()
                    .map(|t| t.poses.iter().map(Pose::packed).collect())
                    .collect(),
                times: c.trajectories.iter().map(|t| t.t.clone()).collect(),
                final_pose: None,
                gp,
            })
            .collect::<Vec<_>>();
        let mut conditions = conditions;
        conditions.par_iter_mut().for_each(|c| {
            c.final_pose = FinalPoseEstimator::fit(&c.trajectories, &c.times, DEFAULT_LAG_S);
        });
        let mut model = Self {
            format_version: FORMAT_VERSION,
            name: name.to_string(),
            training_set: set.name.clone(),
            options,
            fit_seconds: 0.0,
            calibration: None,
            conditions,
        };
        if model.options.calibrate {
            let indexes = model.condition_indexes();
            let ids: Vec<Vec<String>> = model
                .conditions
                .iter()
                .map(|c| c.trajectory_ids.clone())
                .collect();
            let o = &model.options;
            model.calibration = calibrate_until(
                &indexes,
                &ids,
                o.similarity,
                o.decision,
                o.calibration_method,
                o.target_precision,
                cancel,
            )?;
            if let Some(c) = &model.calibration {
                model.options.decision = c.params;
                if let Some(s) = c.similarity {
                    model.options.similarity = s;
                }
            }
        }
        // A fitted model names the similarity it runs.
        model.options.similarity = model.options.similarity.resolved();
        model.fit_seconds = start.elapsed().as_secs_f64();
        Ok(model)
    }

    /// Reads a model file, refusing other format versions before decoding the rest.
    pub fn from_json(bytes: &[u8]) -> Result<Self, ModelError> {
        let predates_sparse = Self::read_header(bytes)?;
        let mut model: Self = serde_json::from_slice(bytes)?;
        // A file from before sparse predictors reads its fit options with the default sparse
        // predictor; what it was fitted with, and serves, is the exact GP.
        if predates_sparse {
            model.options.fit.sparse = None;
            for c in &mut model.conditions {
                c.gp.forget_sparse_option();
            }
        }
        Ok(model)
    }

    /// [`Model::from_json`], stopping with a cancelled error ([`ModelError::is_cancelled`])
    /// before the next condition's or output's factors are rebuilt once `cancel` is cancelled.
    pub fn from_json_until(bytes: &[u8], cancel: &Cancel) -> Result<Self, ModelError> {
        let read = cancel.scope(|| Self::from_json(bytes));
        match read {
            Err(_) if cancel.is_cancelled() => Err(Cancelled.into()),
            read => read,
        }
    }

    /// Refuses a model file of another format version (reads only the header).
    pub fn check_version(bytes: &[u8]) -> Result<(), ModelError> {
        Self::read_header(bytes).map(|_| ())
    }

    /// Reads `format_version` and whether the fit options predate sparse predictors (they have
    /// no `sparse` key), refusing another format version.
    fn read_header(bytes: &[u8]) -> Result<bool, ModelError> {
        #[derive(Deserialize)]
        struct Header {
            format_version: u32,
            options: Option<HeaderOptions>,
        }
        #[derive(Deserialize)]
        struct HeaderOptions {
            fit: Option<serde_json::Map<String, serde_json::Value>>,
        }
        let header: Header = serde_json::from_slice(bytes)?;
        if header.format_version != FORMAT_VERSION {
            return Err(ModelError::Version {
                found: header.format_version,
            });
        }
        Ok(header
            .options
            .and_then(|o| o.fit)
            .is_some_and(|fit| !fit.contains_key("sparse")))
    }

    /// The model as it will be stored and served: its file, and the model read back from that
    /// file through [`Model::from_json`] and [`Model::check`] (`self` is dropped first, so the
    /// two never coexist). A model that does not read back (a non-finite number is written
    /// as `null`, an extreme one may not factor again) is refused with the reason, so that
    /// nothing is served that a restart or an import could not load.
    pub fn into_stored(self) -> Result<(Vec<u8>, Model), String> {
        let bytes = serde_json::to_vec(&self).map_err(|e| format!("cannot encode: {e}"))?;
        drop(self);
        let back = Model::from_json(&bytes)
            .map_err(|e| format!("the model file would not read back: {e}"))?;
        back.check()
            .map_err(|e| format!("the model file would not read back: {e}"))?;
        Ok((bytes, back))
    }

    /// Checks what deserialisation cannot: the model is internally consistent, so serving it
    /// cannot fail on an index or a non-finite number (a model file may come from anywhere).
    /// Requires at least one condition, unique labels, trajectories with as many increasing,
    /// finite times as finite poses, valid options, and final-pose estimators (where present)
    /// that are finite, have bins and share one velocity lag.
    pub fn check(&self) -> Result<(), InvalidOption> {
        let bad = |pointer: String, message: &str| {
            Err(InvalidOption {
                pointer,
                message: message.to_string(),
            })
        };
        if self.conditions.is_empty() {
            return bad("/conditions".into(), "a model needs at least one condition");
        }
        self.options.validate().map_err(|e| InvalidOption {
            pointer: format!("/options{}", e.pointer),
            message: e.message,
        })?;
        for (c, cond) in self.conditions.iter().enumerate() {
            if self.conditions[..c].iter().any(|o| o.label == cond.label) {
                return bad(format!("/conditions/{c}/label"), "duplicate label");
            }
            if cond.trajectories.is_empty() {
                return bad(
                    format!("/conditions/{c}/trajectories"),
                    "a condition needs at least one trajectory",
                );
            }
            if cond.times.len() != cond.trajectories.len()
                || cond.trajectory_ids.len() != cond.trajectories.len()
            {
                return bad(
                    format!("/conditions/{c}/times"),
                    "trajectories, times and trajectory_ids differ in length",
                );
            }
            if let Some(e) = &cond.final_pose {
                let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
                let ok = e.lag_s.is_finite()
                    && e.lag_s > 0.0
                    && finite(&e.reference)
                    && e.reference.iter().any(|x| *x != 0.0)
                    && !e.bins.is_empty()
                    && e.bins.iter().all(|b| {
                        [&b.position, &b.rotation].iter().all(|r| {
                            finite(&r.x_mean)
                                && finite(&r.y_mean)
                                && r.x_scale.iter().all(|x| x.is_finite() && *x != 0.0)
                                && r.beta.iter().all(|row| finite(row))
                                && r.loo_rmse.is_finite()
                        })
                    });
                if !ok {
                    return bad(
                        format!("/conditions/{c}/final_pose"),
                        "the final-pose estimator has no bins, a non-finite number or a zero scale",
                    );
                }
                // One observer per stream serves every condition: one velocity lag.
                if e.lag_s.to_bits() != self.final_pose_lag().to_bits() {
                    return bad(
                        format!("/conditions/{c}/final_pose/lag_s"),
                        "every condition's final-pose estimator must use the same lag_s",
                    );
                }
            }
            for (j, (poses, times)) in cond.trajectories.iter().zip(&cond.times).enumerate() {
                if poses.is_empty() || poses.len() != times.len() {
                    return bad(
                        format!("/conditions/{c}/trajectories/{j}"),
                        "a trajectory needs poses, as many as its times",
                    );
                }
                if !poses.iter().flatten().all(|x| x.is_finite()) {
                    return bad(
                        format!("/conditions/{c}/trajectories/{j}"),
                        "non-finite pose",
                    );
                }
                if !times.iter().all(|t| t.is_finite()) || times.windows(2).any(|w| !(w[1] > w[0]))
                {
                    return bad(
                        format!("/conditions/{c}/times/{j}"),
                        "times must be finite and strictly increasing",
                    );
                }
            }
        }
        Ok(())
    }

    /// The velocity lag of the final-pose regression (seconds): the one every condition's
    /// estimator was fitted with ([`Model::check`] requires them equal), else
    /// [`DEFAULT_LAG_S`]. A session's [`crate::final_pose::Observer`] and the evaluation's
    /// recorded velocities both use it.
    pub fn final_pose_lag(&self) -> f64 {
        self.conditions
            .iter()
            .find_map(|c| c.final_pose.as_ref().map(|e| e.lag_s))
            .unwrap_or(DEFAULT_LAG_S)
    }

    pub fn labels(&self) -> Vec<String> {
        self.conditions.iter().map(|c| c.label.clone()).collect()
    }

    /// Index of a condition by label.
    pub fn condition_index(&self, label: &str) -> Option<usize> {
        self.conditions.iter().position(|c| c.label == label)
    }

    /// The streaming classifier of this model.
    pub fn classifier(&self) -> Classifier {
        Classifier::new(
            self.condition_indexes(),
            self.options.similarity,
            self.options.decision,
        )
    }

    /// The classifier's view of each condition: training poses and classifier kernel.
    pub fn condition_indexes(&self) -> Vec<ConditionIndex> {
        self.conditions
            .iter()
            .map(|c| ConditionIndex {
                label: c.label.clone(),
                trajectories: c
                    .trajectories
                    .iter()
                    .zip(&c.times)
                    .map(|(p, t)| TrajectoryIndex::with_times(p.clone(), t.clone()))
                    .collect(),
                kernel: c.classifier_kernel,
                hyper: c.classifier_hyper,
            })
            .collect()
    }
}

/// Spread of a condition's final poses (see [`PoseSpread`]).
pub fn final_pose_spread(condition: &Condition) -> PoseSpread {
    let finals: Vec<Pose> = condition
        .trajectories
        .iter()
        .filter_map(|t| t.poses.last().copied())
        .collect();
    let n = finals.len().max(1) as f64;
    let centroid = finals
        .iter()
        .map(|p| p.position)
        .sum::<nalgebra::Vector3<f64>>()
        / n;
    let mean = mean_orientation(finals.iter().map(|p| &p.orientation));
    PoseSpread {
        position_m: finals
            .iter()
            .map(|p| (p.position - centroid).norm())
            .sum::<f64>()
            / n,
        rotation_deg: finals
            .iter()
            .map(|p| rotation_error_deg(&p.orientation, &mean))
            .sum::<f64>()
            / n,
    }
}

/// Rotation angle between two orientations in degrees (`2 d_arc`).
pub fn rotation_error_deg(
    a: &nalgebra::UnitQuaternion<f64>,
    b: &nalgebra::UnitQuaternion<f64>,
) -> f64 {
    (2.0 * d_arc(a, b)).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::synth::{SynthOptions, generate};

    fn small_model() -> (TrainingSet, Model) {
        let set = TrainingSet::from_doc(generate(&SynthOptions {
            seed: 3,
            conditions: 2,
            trajectories: 3,
            rate_hz: 60.0,
        }))
        .unwrap();
        let mut options = ModelOptions::default();
        options.fit.max_points = Some(120);
        options.fit.hyper_points = Some(60);
        let model = Model::fit(&set, "small", options, &|_| {}).unwrap();
        (set, model)
    }

    #[test]
    fn a_model_file_reads_back_to_the_same_predictions_and_thresholds() {
        let (set, model) = small_model();
        let bytes = serde_json::to_vec(&model).unwrap();
        let back = Model::from_json(&bytes).unwrap();
        assert_eq!(back.options, model.options);
        assert_eq!(back.calibration, model.calibration);
        let x = set.conditions[1].trajectories[0].poses[40].packed();
        for (a, b) in model.conditions.iter().zip(&back.conditions) {
            assert_eq!(a.gp.predict(&x), b.gp.predict(&x));
            assert_eq!(a.final_pose_spread, b.final_pose_spread);
            assert!(a.final_pose.is_some());
            assert_eq!(a.final_pose, b.final_pose);
        }
    }

    #[test]
    fn a_model_file_without_final_pose_estimators_still_loads_and_falls_back_to_none() {
        let (set, model) = small_model();
        assert!(model.conditions.iter().all(|c| c.final_pose.is_some()));
        let mut value = serde_json::to_value(&model).unwrap();
        for c in value["conditions"].as_array_mut().unwrap() {
            c.as_object_mut().unwrap().remove("final_pose");
        }
        let back = Model::from_json(&serde_json::to_vec(&value).unwrap()).unwrap();
        let poses: Vec<PackedPose> = set.conditions[0].trajectories[0]
            .poses
            .iter()
            .map(Pose::packed)
            .collect();
        let observed = crate::final_pose::Observed {
            start: poses[0],
            current: poses[20],
            velocity: [0.0; 6],
            elapsed_s: 0.3,
            phase: 0.5,
        };
        assert!(back.conditions[0].predict_final(&observed).is_none());
        assert!(model.conditions[0].predict_final(&observed).is_some());
    }

    #[test]
    fn the_demo_model_file_from_before_sparse_predictors_loads_with_the_exact_gp() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo.model.json");
        let model = Model::from_json(&std::fs::read(path).unwrap()).unwrap();
        assert!(model.options.fit.sparse.is_none());
        for c in &model.conditions {
            assert!(c.gp.sparse().is_none(), "{}", c.label);
            assert!(c.gp.options.sparse.is_none(), "{}", c.label);
            let p = c.gp.predict(&c.trajectories[0][10]);
            assert!(p.mean.iter().all(|m| m.is_finite()));
            assert!(p.variance.iter().all(|v| *v >= 0.0));
        }
    }

    #[test]
    fn a_fitted_model_serves_and_stores_its_sparse_predictors() {
        let set = TrainingSet::from_doc(generate(&SynthOptions {
            seed: 4,
            conditions: 2,
            trajectories: 3,
            rate_hz: 60.0,
        }))
        .unwrap();
        let mut options = ModelOptions::default();
        options.fit.kernel = KernelKind::Product;
        options.fit.max_points = Some(200);
        options.fit.hyper_points = Some(60);
        options.fit.sparse = Some(crate::gp::SparseOptions {
            inducing: 50,
            ..Default::default()
        });
        options.calibrate = false;
        let model = Model::fit(&set, "sparse", options, &|_| {}).unwrap();
        let back = Model::from_json(&serde_json::to_vec(&model).unwrap()).unwrap();
        assert_eq!(back.options, model.options);
        let x = set.conditions[0].trajectories[1].poses[30].packed();
        for (a, b) in model.conditions.iter().zip(&back.conditions) {
            let sparse = a.gp.sparse().expect("a sparse predictor");
            assert_eq!(sparse.inducing(), 50);
            assert_eq!(sparse.training_points(), a.gp.points_total);
            assert_eq!(b.gp.sparse().map(|s| s.inducing()), Some(50));
            assert_eq!(a.gp.predict(&x), b.gp.predict(&x));
        }
    }

    #[test]
    fn a_model_file_of_another_format_version_is_refused_by_number() {
        let (_, model) = small_model();
        let mut value = serde_json::to_value(&model).unwrap();
        value["format_version"] = 99.into();
        let err = Model::from_json(&serde_json::to_vec(&value).unwrap()).unwrap_err();
        assert!(matches!(err, ModelError::Version { found: 99 }), "{err}");
        assert!(err.to_string().contains("99"));
    }

    #[test]
    fn a_model_that_would_not_read_back_is_not_storable() {
        let (_, model) = small_model();
        let (bytes, back) = model
            .clone()
            .into_stored()
            .expect("a fitted model is storable");
        assert_eq!(bytes, serde_json::to_vec(&back).unwrap());
        let mut bad = model.clone();
        bad.conditions[0].times[0][1] = f64::NAN;
        let e = bad.into_stored().unwrap_err();
        assert!(e.contains("would not read back"), "{e}");
        let mut bad = model;
        bad.fit_seconds = f64::NAN;
        let e = bad.into_stored().unwrap_err();
        assert!(e.contains("would not read back"), "{e}");
    }

    #[test]
    fn the_final_pose_spread_is_the_mean_distance_to_the_centroid() {
        let mut set = small_model().0;
        let c = &mut set.conditions[0];
        c.trajectories.truncate(2);
        let ends = [[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]];
        for (t, end) in c.trajectories.iter_mut().zip(ends) {
            let last = t.poses.len() - 1;
            t.poses[last].position = nalgebra::Vector3::from(end);
            t.poses[last].orientation = nalgebra::UnitQuaternion::identity();
        }
        c.trajectories[1].poses.last_mut().unwrap().orientation =
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2);
        let spread = final_pose_spread(c);
        approx::assert_relative_eq!(spread.position_m, 0.1, max_relative = 1e-12);
        approx::assert_relative_eq!(
            spread.rotation_deg,
            0.1f64.to_degrees(),
            max_relative = 1e-9
        );
    }
}
